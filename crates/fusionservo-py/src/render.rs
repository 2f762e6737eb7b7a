//! The RGB-D rasterizer as Python objects: `_core.Mesh` (validated once, shared by instances),
//! `_core.MeshScene` (posed meshes) and `_core.render_mesh` (batched views without the GIL).

use std::sync::Arc;

use crate::convert::{array, contiguous, mat4, value_error};
use crate::geometry::f64_2d;
use crate::vision::zeroed;
use fusionservo_core::{Mat3, Mat4, Vec3};
use fusionservo_render::mesh::Light;
use fusionservo_render::{raster, Camera, SceneObject, Texture};
use numpy::ndarray::{Array2, Array3, Array4, Ix2, Ix3};
use numpy::{IntoPyArray, PyArray2, PyArray3, PyArray4, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// A textured triangle mesh: `positions` N×3 float64 (metres, mesh frame), `texcoords` N×2
/// float64 (texel units, centre of the top-left texel at (0, 0)), `triangles` M×3 uint32 vertex
/// indices, `texture` H×W×3 uint8.
#[pyclass(frozen, module = "fusionservo._core")]
pub struct Mesh {
    inner: Arc<fusionservo_render::Mesh>,
}

#[pymethods]
impl Mesh {
    #[new]
    fn new(positions: &Bound<'_, PyAny>, texcoords: &Bound<'_, PyAny>, triangles: &Bound<'_, PyAny>, texture: &Bound<'_, PyAny>) -> PyResult<Self> {
        let positions = f64_2d(positions, "positions")?;
        let texcoords = f64_2d(texcoords, "texcoords")?;
        let triangles = array::<u32, Ix2>(triangles, "triangles")?;
        let texture = array::<u8, Ix3>(texture, "texture")?;
        for (name, shape, cols) in [("positions", positions.shape(), 3), ("texcoords", texcoords.shape(), 2), ("triangles", triangles.shape(), 3)] {
            if shape[1] != cols {
                return Err(value_error(format!("{name} must be N×{cols}, got shape {shape:?}")));
            }
        }
        let ts = texture.shape();
        if ts[2] != 3 {
            return Err(value_error(format!("texture must be H×W×3 RGB, got shape {ts:?}")));
        }
        let positions = contiguous(&positions, "positions")?.chunks_exact(3).map(Vec3::from_row_slice).collect();
        let texcoords = contiguous(&texcoords, "texcoords")?.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        let triangles = contiguous(&triangles, "triangles")?.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let texture = Texture::new(contiguous(&texture, "texture")?.to_vec(), ts[1], ts[0]).map_err(value_error)?;
        let mesh = fusionservo_render::Mesh::new(positions, texcoords, triangles, texture).map_err(value_error)?;
        Ok(Mesh { inner: Arc::new(mesh) })
    }

    /// The vertices, N×3 float64 (metres, mesh frame).
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let flat: Vec<f64> = self.inner.positions().iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        Array2::from_shape_vec((flat.len() / 3, 3), flat).expect("3 coordinates per vertex").into_pyarray(py)
    }

    /// Number of vertices.
    #[getter]
    fn n_vertices(&self) -> usize {
        self.inner.positions().len()
    }

    /// Number of triangles.
    #[getter]
    fn n_triangles(&self) -> usize {
        self.inner.triangles().len()
    }

    /// Whether every edge has two triangles (the mesh bounds a volume).
    #[getter]
    fn closed(&self) -> bool {
        self.inner.is_closed()
    }
}

/// Posed meshes: `objects` a list of `(Mesh, wTo 4×4 float64, id ≥ 1)`, `fill` the RGB of pixels
/// that see nothing, `near` the clipping distance (m), and an optional directional light
/// (`light_direction` unit 3-vector towards the light, world frame, with `ambient` ∈ [0, 1]).
#[pyclass(frozen, module = "fusionservo._core")]
pub struct MeshScene {
    inner: fusionservo_render::MeshScene,
}

#[pymethods]
impl MeshScene {
    #[new]
    #[pyo3(signature = (objects, fill, near, light_direction=None, ambient=0.3))]
    fn new(objects: Vec<(Bound<'_, Mesh>, Bound<'_, PyAny>, u16)>, fill: [u8; 3], near: f64, light_direction: Option<[f64; 3]>, ambient: f64) -> PyResult<Self> {
        let objects = objects
            .iter()
            .enumerate()
            .map(|(i, (mesh, pose, id))| {
                let pose = mat4(&f64_2d(pose, &format!("objects[{i}] pose"))?, &format!("objects[{i}] pose"))?;
                Ok(SceneObject { mesh: mesh.get().inner.clone(), pose, id: *id })
            })
            .collect::<PyResult<Vec<_>>>()?;
        let light = light_direction.map(|d| Light { direction_world: Vec3::from(d), ambient });
        Ok(MeshScene { inner: fusionservo_render::MeshScene::new(objects, fill, near, light).map_err(value_error)? })
    }
}

/// A mesh scene through one camera, as the servo loop takes it: `scene` a `MeshScene`, `k` 3×3,
/// the image size, and the reference pose `wTc` (4×4) whose optical axis places the IBVS target.
#[pyclass(frozen, module = "fusionservo._core")]
pub struct MeshView {
    pub inner: fusionservo_sim::scene_view::MeshView,
}

#[pymethods]
impl MeshView {
    #[new]
    fn new(scene: &Bound<'_, MeshScene>, k: &Bound<'_, PyAny>, width: usize, height: usize, reference_pose: &Bound<'_, PyAny>) -> PyResult<Self> {
        let camera = camera(k, width, height)?;
        let pose = mat4(&f64_2d(reference_pose, "reference_pose")?, "reference_pose")?;
        let inner = fusionservo_sim::scene_view::MeshView::new(scene.get().inner.clone(), camera, &pose).map_err(value_error)?;
        Ok(MeshView { inner })
    }

    /// Image height, px.
    #[getter]
    fn height(&self) -> usize {
        self.inner.camera().height()
    }

    /// Image width, px.
    #[getter]
    fn width(&self) -> usize {
        self.inner.camera().width()
    }
}

/// A pinhole camera from a 3×3 `k` and an image size, checked.
fn camera(k: &Bound<'_, PyAny>, width: usize, height: usize) -> PyResult<Camera> {
    let k = array::<f64, Ix2>(k, "k")?;
    if k.shape() != [3, 3] {
        return Err(value_error(format!("k must be 3×3, got shape {:?}", k.shape())));
    }
    Camera::new(Mat3::from_row_slice(contiguous(&k, "k")?), width, height).map_err(value_error)
}

type Views<'py> = (Bound<'py, PyArray4<u8>>, Bound<'py, PyArray3<f32>>, Bound<'py, PyArray3<u16>>);

/// Views of a mesh scene from N world-frame camera poses (`N×16` row-major 4×4) through a
/// pinhole camera `k` (3×3) of `width × height`: `(rgb N×H×W×3 uint8, depth N×H×W float32 metres,
/// NaN where nothing is seen, mask N×H×W uint16 instance ids, 0 = background)`, views in parallel.
#[pyfunction]
fn render_mesh<'py>(py: Python<'py>, scene: &Bound<'py, MeshScene>, k: &Bound<'py, PyAny>, width: usize, height: usize, poses: &Bound<'py, PyAny>) -> PyResult<Views<'py>> {
    let camera = camera(k, width, height)?;
    let poses = f64_2d(poses, "poses")?;
    if poses.shape()[1] != 16 {
        return Err(value_error(format!("poses must be N×16 row-major 4×4, got shape {:?}", poses.shape())));
    }
    let mats: Vec<Mat4> = contiguous(&poses, "poses")?.chunks_exact(16).map(Mat4::from_row_slice).collect();
    let (n, px) = (mats.len(), width * height);
    let what = format!("{n} views of {height}×{width}");
    let mut rgb: Vec<u8> = zeroed(n.checked_mul(px * 3), &what)?;
    let mut depth: Vec<f32> = zeroed(n.checked_mul(px), &what)?;
    let mut mask: Vec<u16> = zeroed(n.checked_mul(px), &what)?;
    let scene = &scene.get().inner;
    py.detach(|| raster::render_batch(scene, &camera, &mats, &mut rgb, &mut depth, &mut mask)).map_err(value_error)?;
    Ok((
        Array4::from_shape_vec((n, height, width, 3), rgb).map_err(value_error)?.into_pyarray(py),
        Array3::from_shape_vec((n, height, width), depth).map_err(value_error)?.into_pyarray(py),
        Array3::from_shape_vec((n, height, width), mask).map_err(value_error)?.into_pyarray(py),
    ))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Mesh>()?;
    m.add_class::<MeshScene>()?;
    m.add_class::<MeshView>()?;
    m.add_function(wrap_pyfunction!(render_mesh, m)?)?;
    Ok(())
}
