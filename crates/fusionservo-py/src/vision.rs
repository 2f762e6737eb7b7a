//! Bindings of `fusionservo-vision`: the plane renderer and its background colour, SURF
//! keypoints, Gaussian point maps and batched SURF maps.

use crate::convert::{array, contiguous, unsigned, value_error};
use crate::geometry::f64_2d;
use crate::scene::SceneArg;
use fusionservo_core::Mat4;
use fusionservo_vision::background;
use fusionservo_vision::integral::{IntegralImage, MAX_PIXELS};
use fusionservo_vision::point_map::{default_kernel_side as kernel_side, GaussianKernel};
use fusionservo_vision::surf::{self, hessian_response as response, Normalization, SurfParams};
use numpy::ndarray::{Array1, Array2, Array3, Array4, Ix2, Ix3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArray4, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use rayon::prelude::*;

fn params(hessian_threshold: f64, n_octaves: i128, n_octave_layers: i128) -> PyResult<SurfParams> {
    let p = SurfParams {
        hessian_threshold,
        n_octaves: unsigned(n_octaves, "n_octaves")?,
        n_octave_layers: unsigned(n_octave_layers, "n_octave_layers")?,
    };
    p.validate().map_err(value_error)?;
    Ok(p)
}

/// A map or image size `height × width` of at most [`MAX_PIXELS`], the detector's own limit: a
/// larger request would fail its allocation and abort the interpreter instead of raising.
fn image_size(height: i128, width: i128) -> PyResult<(usize, usize)> {
    let (height, width) = (unsigned::<usize>(height, "height")?, unsigned::<usize>(width, "width")?);
    match height.checked_mul(width) {
        Some(n) if n <= MAX_PIXELS => Ok((height, width)),
        _ => Err(value_error(format!("height × width must be at most {MAX_PIXELS} pixels, got {height}×{width}"))),
    }
}

/// The Gaussian stamp of side `f_s` and std `f_sd`; its `f_s²` pixels are bounded as an image's.
fn kernel(f_s: i128, f_sd: f64) -> PyResult<GaussianKernel> {
    let side = unsigned::<usize>(f_s, "f_s")?;
    if side.checked_mul(side).is_none_or(|n| n > MAX_PIXELS) {
        return Err(value_error(format!("f_s must be at most {} (f_s² ≤ {MAX_PIXELS} pixels), got {side}", MAX_PIXELS.isqrt())));
    }
    GaussianKernel::new(side, f_sd).map_err(value_error)
}

/// A zeroed buffer of `count` values (`None`: their count overflowed) holding `what`, or a
/// `ValueError` when it cannot be allocated: `vec!` would abort the interpreter instead.
pub fn zeroed<T: Copy + Default>(count: Option<usize>, what: &str) -> PyResult<Vec<T>> {
    let too_large = || value_error(format!("{what} do not fit in memory ({} values)", count.map_or_else(|| "over 2^64".to_string(), |n| n.to_string())));
    let n = count.ok_or_else(too_large)?;
    let mut buffer = Vec::new();
    buffer.try_reserve_exact(n).map_err(|_| too_large())?;
    buffer.resize(n, T::default());
    Ok(buffer)
}

/// The pixels of a C-contiguous H×W uint8 grey image with its width and height.
fn gray_slice<'a>(gray: &'a PyReadonlyArray2<'_, u8>) -> PyResult<(&'a [u8], usize, usize)> {
    Ok((contiguous(gray, "gray")?, gray.shape()[1], gray.shape()[0]))
}

#[pyfunction]
#[pyo3(signature = (gray, hessian_threshold=100.0, n_octaves=4, n_octave_layers=3))]
fn surf_keypoints<'py>(
    py: Python<'py>,
    gray: &Bound<'py, PyAny>,
    hessian_threshold: f64,
    n_octaves: i128,
    n_octave_layers: i128,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let p = params(hessian_threshold, n_octaves, n_octave_layers)?;
    let gray = array::<u8, Ix2>(gray, "gray")?;
    let (data, w, h) = gray_slice(&gray)?;
    let kps = py.detach(|| surf::detect(data, w, h, &p)).map_err(value_error)?;
    let flat: Vec<f64> =
        kps.iter().flat_map(|k| [k.x as f64, k.y as f64, k.size as f64, k.response as f64, k.laplacian as f64]).collect();
    Ok(Array2::from_shape_vec((kps.len(), 5), flat).map_err(value_error)?.into_pyarray(py))
}

#[pyfunction]
#[pyo3(signature = (gray, filter_size, step=1, paper_normalization=false))]
fn hessian_response<'py>(
    py: Python<'py>,
    gray: &Bound<'py, PyAny>,
    filter_size: i128,
    step: i128,
    paper_normalization: bool,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let gray = array::<u8, Ix2>(gray, "gray")?;
    let (data, w, h) = gray_slice(&gray)?;
    let integral = IntegralImage::new(data, w, h).map_err(value_error)?;
    let norm = if paper_normalization { Normalization::FilterArea } else { Normalization::LobeMean };
    let step = unsigned::<usize>(step, "step")?;
    // Past the longer side every step samples one point per axis, but the detector's scratch grows with it.
    if step > w.max(h) {
        return Err(value_error(format!("step must be at most {} (the image's longer side), got {step}", w.max(h))));
    }
    let layer = response(&integral, unsigned(filter_size, "filter_size")?, step, norm).map_err(value_error)?;
    let det = Array2::from_shape_vec((layer.rows(), layer.cols()), layer.det().to_vec()).map_err(value_error)?;
    Ok(det.into_pyarray(py))
}

/// The Gaussian map of N×2 pixel points `(x, y)` on a `height × width` image (seed 000 Alg. 1).
#[pyfunction]
fn point_map<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    height: i128,
    width: i128,
    f_s: i128,
    f_sd: f64,
) -> PyResult<Bound<'py, PyArray2<u8>>> {
    let (height, width) = image_size(height, width)?;
    let kernel = kernel(f_s, f_sd)?;
    let points = f64_2d(points, "points")?;
    if points.shape()[1] != 2 {
        return Err(value_error(format!("points must be N×2 pixel coordinates (x, y), got shape {:?}", points.shape())));
    }
    let pts: Vec<(f32, f32)> = points.as_array().rows().into_iter().map(|r| (r[0] as f32, r[1] as f32)).collect();
    let map = kernel.render(&pts, width, height).map_err(value_error)?;
    Ok(Array2::from_shape_vec((height, width), map).map_err(value_error)?.into_pyarray(py))
}

/// The point-map kernel side for a `width × height` image: the odd integer nearest to 10 % of
/// the shorter side, at least 3 (seed 000's f_s = 73 at 1280×730).
#[pyfunction]
fn default_kernel_side(width: i128, height: i128) -> PyResult<usize> {
    let (height, width) = image_size(height, width)?;
    Ok(kernel_side(width, height))
}

/// SURF point maps of N grey images (seed 000 Alg. 1), in parallel without the GIL.
#[pyfunction]
#[pyo3(signature = (grays, f_s, f_sd, hessian_threshold=100.0, n_octaves=4, n_octave_layers=3, max_points=None))]
#[allow(clippy::too_many_arguments)]
fn surf_maps<'py>(
    py: Python<'py>,
    grays: &Bound<'py, PyAny>,
    f_s: i128,
    f_sd: f64,
    hessian_threshold: f64,
    n_octaves: i128,
    n_octave_layers: i128,
    max_points: Option<i128>,
) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let p = params(hessian_threshold, n_octaves, n_octave_layers)?;
    let kernel = kernel(f_s, f_sd)?;
    let max_points: usize = max_points.map_or(Ok(usize::MAX), |m| unsigned(m, "max_points"))?;
    let grays = array::<u8, Ix3>(grays, "grays")?;
    let (n, h, w) = (grays.shape()[0], grays.shape()[1], grays.shape()[2]);
    if h == 0 || w == 0 {
        return Err(value_error(format!("grays must be N×H×W with H, W ≥ 1, got shape {:?}", grays.shape())));
    }
    let data = contiguous(&grays, "grays")?;
    let mut out = vec![0u8; n * h * w];
    py.detach(|| {
        out.par_chunks_mut(h * w).zip(data.par_chunks(h * w)).try_for_each(|(dst, gray)| {
            let kps = surf::detect(gray, w, h, &p).map_err(|e| e.to_string())?;
            let pts: Vec<(f32, f32)> = kps.iter().take(max_points).map(|k| (k.x, k.y)).collect();
            dst.copy_from_slice(&kernel.render(&pts, w, h).map_err(|e| e.to_string())?);
            Ok::<(), String>(())
        })
    })
    .map_err(value_error)?;
    Ok(Array3::from_shape_vec((n, h, w), out).map_err(value_error)?.into_pyarray(py))
}

/// Views of a planar scene (a `Scene` or its dict) from N world-frame camera poses (`N×16`
/// row-major 4×4), rendered in parallel without the GIL: the one renderer of the dataset
/// generator and the closed loop.
#[pyfunction]
fn render_views<'py>(py: Python<'py>, scene: &Bound<'py, PyAny>, poses: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray4<u8>>> {
    let scene = SceneArg::new(scene)?;
    let scene = scene.planar("render_views")?;
    let poses = f64_2d(poses, "poses")?;
    if poses.shape()[1] != 16 {
        return Err(value_error(format!("poses must be N×16 row-major 4×4, got shape {:?}", poses.shape())));
    }
    let mats: Vec<Mat4> = contiguous(&poses, "poses")?.chunks_exact(16).map(Mat4::from_row_slice).collect();
    let (h, w) = (scene.height(), scene.width());
    let mut out: Vec<u8> = zeroed(mats.len().checked_mul(h * w * 3), &format!("{} views of {h}×{w}×3 bytes", mats.len()))?;
    py.detach(|| scene.render_batch(&mats, &mut out)).map_err(value_error)?;
    Ok(Array4::from_shape_vec((mats.len(), h, w, 3), out).map_err(value_error)?.into_pyarray(py))
}

/// Dominant colour of an H×W×3 RGB image: centroid of the largest k-means cluster (seed 000 §3).
#[pyfunction]
fn dominant_color<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    k: i128,
    seed: i128,
    max_iter: i128,
) -> PyResult<Bound<'py, PyArray1<u8>>> {
    let (k, seed, max_iter) = (unsigned(k, "k")?, unsigned::<u64>(seed, "seed")?, unsigned(max_iter, "max_iter")?);
    let image = array::<u8, Ix3>(image, "image")?;
    if image.shape()[2] != 3 {
        return Err(value_error(format!("image must be H×W×3 uint8, got shape {:?}", image.shape())));
    }
    let data = contiguous(&image, "image")?;
    let c = py.detach(|| background::dominant_color(data, k, seed, max_iter)).map_err(value_error)?;
    Ok(Array1::from_vec(c.to_vec()).into_pyarray(py))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(render_views, m)?)?;
    m.add_function(wrap_pyfunction!(dominant_color, m)?)?;
    m.add_function(wrap_pyfunction!(surf_keypoints, m)?)?;
    m.add_function(wrap_pyfunction!(hessian_response, m)?)?;
    m.add_function(wrap_pyfunction!(point_map, m)?)?;
    m.add_function(wrap_pyfunction!(default_kernel_side, m)?)?;
    m.add_function(wrap_pyfunction!(surf_maps, m)?)?;
    Ok(())
}
