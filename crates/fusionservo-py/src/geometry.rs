//! Bindings of `fusionservo-core`: every function takes N×K float64 arrays (the Python layer
//! flattens leading batch dimensions) and returns N×M arrays.

use crate::batch::{batch_len, map_rows, Rows};
use fusionservo_core::ibvs::{ibvs_velocity as ibvs, Interaction};
use fusionservo_core::se3::{self, check_rigid};
use fusionservo_core::{euler, homography, label_law, pbvs, saturation, so3, GeometryError, Mat3, Mat4, Vec3, Vec6};
use crate::convert::{array, value_error};
use numpy::ndarray::Ix2;
use numpy::{PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// `obj` as an N×K float64 array.
pub fn f64_2d<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<PyReadonlyArray2<'py, f64>> {
    array::<f64, Ix2>(obj, name)
}

fn err(name: &str, i: usize, e: GeometryError) -> String {
    format!("{name}[{i}]: {e}")
}

fn mat3(row: &[f64]) -> Mat3 {
    Mat3::from_row_slice(row)
}

fn vec3(row: &[f64]) -> Vec3 {
    Vec3::from_row_slice(row)
}

fn vec6(row: &[f64]) -> Vec6 {
    Vec6::from_row_slice(row)
}

fn rotation(row: &[f64], name: &str, i: usize) -> Result<Mat3, String> {
    let r = mat3(row);
    check_rigid(&se3::from_parts(&r, &Vec3::zeros())).map_err(|e| err(name, i, e))?;
    Ok(r)
}

/// A pose given either as a 6-vector `(x, y, z, φ, θ, ψ)` or as a row-major 4×4 transform.
fn transform(row: &[f64], name: &str, i: usize) -> Result<Mat4, String> {
    if row.len() == 6 {
        return Ok(se3::pose_to_matrix(&vec6(row)));
    }
    let t = Mat4::from_row_slice(row);
    check_rigid(&t).map_err(|e| err(name, i, e))?;
    Ok(t)
}

fn flat3(m: &Mat3) -> [f64; 9] {
    let mut out = [0.0; 9];
    out.copy_from_slice(m.transpose().as_slice());
    out
}

fn flat4(m: &Mat4) -> [f64; 16] {
    let mut out = [0.0; 16];
    out.copy_from_slice(m.transpose().as_slice());
    out
}

fn arr3(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn arr6(v: &Vec6) -> [f64; 6] {
    let mut out = [0.0; 6];
    out.copy_from_slice(v.as_slice());
    out
}

#[pyfunction]
fn euler_to_matrix<'py>(py: Python<'py>, angles: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let angles = f64_2d(angles, "angles")?;
    let a = Rows::new(&angles, "angles", &[3])?;
    map_rows(py, a.len(), "angles", |i| Ok(flat3(&euler::euler_to_matrix(&vec3(a.row(i))))))
}

#[pyfunction]
fn matrix_to_euler<'py>(py: Python<'py>, r: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let r = f64_2d(r, "R")?;
    let r = Rows::new(&r, "R", &[9])?;
    map_rows(py, r.len(), "R", |i| Ok(arr3(&euler::matrix_to_euler(&rotation(r.row(i), "R", i)?))))
}

#[pyfunction]
fn pose_to_matrix<'py>(py: Python<'py>, pose: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let pose = f64_2d(pose, "pose")?;
    let p = Rows::new(&pose, "pose", &[6])?;
    map_rows(py, p.len(), "pose", |i| Ok(flat4(&se3::pose_to_matrix(&vec6(p.row(i))))))
}

#[pyfunction]
fn matrix_to_pose<'py>(py: Python<'py>, t: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let t = f64_2d(t, "T")?;
    let t = Rows::new(&t, "T", &[16])?;
    map_rows(py, t.len(), "T", |i| Ok(arr6(&se3::matrix_to_pose(&transform(t.row(i), "T", i)?))))
}

#[pyfunction]
fn so3_exp<'py>(py: Python<'py>, theta_u: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let theta_u = f64_2d(theta_u, "theta_u")?;
    let w = Rows::new(&theta_u, "theta_u", &[3])?;
    map_rows(py, w.len(), "theta_u", |i| Ok(flat3(&so3::exp(&vec3(w.row(i))))))
}

#[pyfunction]
fn so3_log<'py>(py: Python<'py>, r: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let r = f64_2d(r, "R")?;
    let r = Rows::new(&r, "R", &[9])?;
    map_rows(py, r.len(), "R", |i| Ok(arr3(&so3::log(&rotation(r.row(i), "R", i)?))))
}

#[pyfunction]
fn se3_exp<'py>(py: Python<'py>, xi: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let xi = f64_2d(xi, "xi")?;
    let x = Rows::new(&xi, "xi", &[6])?;
    map_rows(py, x.len(), "xi", |i| Ok(flat4(&se3::exp(&vec6(x.row(i))))))
}

#[pyfunction]
fn se3_log<'py>(py: Python<'py>, t: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let t = f64_2d(t, "T")?;
    let t = Rows::new(&t, "T", &[16])?;
    map_rows(py, t.len(), "T", |i| Ok(arr6(&se3::log(&transform(t.row(i), "T", i)?))))
}

#[pyfunction]
fn integrate_twist<'py>(
    py: Python<'py>,
    t: &Bound<'py, PyAny>,
    twist: &Bound<'py, PyAny>,
    dt: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let t = f64_2d(t, "T")?;
    let twist = f64_2d(twist, "twist")?;
    let dt = f64_2d(dt, "dt")?;
    let (t, x, dt) = (Rows::new(&t, "T", &[16])?, Rows::new(&twist, "twist", &[6])?, Rows::new(&dt, "dt", &[1])?);
    let n = batch_len(&["T", "twist", "dt"], &[t.len(), x.len(), dt.len()])?;
    map_rows(py, n, "T, twist and dt", |i| {
        Ok(flat4(&se3::integrate_twist(&transform(t.row(i), "T", i)?, &vec6(x.row(i)), dt.row(i)[0])))
    })
}

/// Checks that every gain λ is > 0 (they are finite already): λ ≤ 0 stops or reverses a law.
fn check_gains(lam: &Rows<'_>) -> PyResult<()> {
    match (0..lam.len()).map(|i| lam.row(i)[0]).enumerate().find(|&(_, l)| l <= 0.0) {
        Some((i, l)) => Err(value_error(format!("lam[{i}] must be a gain > 0, got {l}"))),
        None => Ok(()),
    }
}

/// The pose-based laws share their signature: two poses and a gain give a twist.
type PoseLaw = fn(&Mat4, &Mat4, f64) -> Vec6;

fn pose_law<'py>(
    py: Python<'py>,
    law: PoseLaw,
    current: &Bound<'py, PyAny>,
    desired: &Bound<'py, PyAny>,
    lam: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (current, desired, lam) = (f64_2d(current, "current")?, f64_2d(desired, "desired")?, f64_2d(lam, "lam")?);
    let c = Rows::new(&current, "current", &[6, 16])?;
    let d = Rows::new(&desired, "desired", &[6, 16])?;
    let l = Rows::new(&lam, "lam", &[1])?;
    check_gains(&l)?;
    let n = batch_len(&["current", "desired", "lam"], &[c.len(), d.len(), l.len()])?;
    map_rows(py, n, "current, desired and lam", |i| {
        let (tc, td) = (transform(c.row(i), "current", i)?, transform(d.row(i), "desired", i)?);
        Ok(arr6(&law(&tc, &td, l.row(i)[0])))
    })
}

#[pyfunction]
#[pyo3(signature = (current, desired, lam, printed=false))]
fn label_velocity<'py>(
    py: Python<'py>,
    current: &Bound<'py, PyAny>,
    desired: &Bound<'py, PyAny>,
    lam: &Bound<'py, PyAny>,
    printed: bool,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let law: PoseLaw = if printed { label_law::label_velocity_printed } else { label_law::label_velocity };
    pose_law(py, law, current, desired, lam)
}

#[pyfunction]
fn pbvs_velocity<'py>(
    py: Python<'py>,
    current: &Bound<'py, PyAny>,
    desired: &Bound<'py, PyAny>,
    lam: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    pose_law(py, pbvs::pbvs_velocity, current, desired, lam)
}

#[pyfunction]
fn saturate<'py>(
    py: Python<'py>,
    twist: &Bound<'py, PyAny>,
    v_max: f64,
    w_max: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let twist = f64_2d(twist, "twist")?;
    saturation::saturate(&Vec6::zeros(), v_max, w_max).map_err(value_error)?;
    let x = Rows::new(&twist, "twist", &[6])?;
    map_rows(py, x.len(), "twist", |i| {
        saturation::saturate(&vec6(x.row(i)), v_max, w_max).map(|s| arr6(&s)).map_err(|e| err("twist", i, e))
    })
}

#[pyfunction]
fn plane_homography<'py>(
    py: Python<'py>,
    k: &Bound<'py, PyAny>,
    c2_t_c1: &Bound<'py, PyAny>,
    n: &Bound<'py, PyAny>,
    d: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let k = f64_2d(k, "K")?;
    let c2_t_c1 = f64_2d(c2_t_c1, "c2Tc1")?;
    let n = f64_2d(n, "n")?;
    let d = f64_2d(d, "d")?;
    let (k, t) = (Rows::new(&k, "K", &[9])?, Rows::new(&c2_t_c1, "c2Tc1", &[16])?);
    let (nv, d) = (Rows::new(&n, "n", &[3])?, Rows::new(&d, "d", &[1])?);
    let len = batch_len(&["K", "c2Tc1", "n", "d"], &[k.len(), t.len(), nv.len(), d.len()])?;
    map_rows(py, len, "K, c2Tc1, n and d", |i| {
        let t = Mat4::from_row_slice(t.row(i));
        homography::plane_homography(&mat3(k.row(i)), &t, &vec3(nv.row(i)), d.row(i)[0])
            .map(|h| flat3(&h))
            .map_err(|e| err("plane_homography", i, e))
    })
}

#[pyfunction]
#[pyo3(signature = (points, desired_points, depths, desired_depths, lam, interaction))]
fn ibvs_velocity<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    desired_points: &Bound<'py, PyAny>,
    depths: &Bound<'py, PyAny>,
    desired_depths: Option<&Bound<'py, PyAny>>,
    lam: &Bound<'py, PyAny>,
    interaction: &str,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let points = f64_2d(points, "points")?;
    let desired_points = f64_2d(desired_points, "desired_points")?;
    let depths = f64_2d(depths, "depths")?;
    let lam = f64_2d(lam, "lam")?;
    let kind: Interaction = interaction.parse().map_err(|e: GeometryError| value_error(e))?;
    let n_points = depths.shape()[1];
    let s = Rows::new(&points, "points", &[2 * n_points])?;
    let sd = Rows::new(&desired_points, "desired_points", &[2 * n_points])?;
    let z = Rows::new(&depths, "depths", &[n_points])?;
    let desired_depths = desired_depths.map(|a| f64_2d(a, "desired_depths")).transpose()?;
    let zd = desired_depths.as_ref().map(|a| Rows::new(a, "desired_depths", &[n_points])).transpose()?;
    let l = Rows::new(&lam, "lam", &[1])?;
    check_gains(&l)?;
    let mut lens = vec![s.len(), sd.len(), z.len(), l.len()];
    lens.extend(zd.as_ref().map(Rows::len));
    let n = batch_len(&["points", "desired_points", "depths", "lam", "desired_depths"], &lens)?;
    let pairs = |row: &[f64]| row.chunks_exact(2).map(|p| [p[0], p[1]]).collect::<Vec<_>>();
    map_rows(py, n, "points, desired_points, depths and lam", |i| {
        let v = ibvs(&pairs(s.row(i)), &pairs(sd.row(i)), z.row(i), zd.as_ref().map(|r| r.row(i)), l.row(i)[0], kind)
            .map_err(|e| err("ibvs_velocity", i, e))?;
        Ok(arr6(&v))
    })
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(euler_to_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(matrix_to_euler, m)?)?;
    m.add_function(wrap_pyfunction!(pose_to_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(matrix_to_pose, m)?)?;
    m.add_function(wrap_pyfunction!(so3_exp, m)?)?;
    m.add_function(wrap_pyfunction!(so3_log, m)?)?;
    m.add_function(wrap_pyfunction!(se3_exp, m)?)?;
    m.add_function(wrap_pyfunction!(se3_log, m)?)?;
    m.add_function(wrap_pyfunction!(integrate_twist, m)?)?;
    m.add_function(wrap_pyfunction!(label_velocity, m)?)?;
    m.add_function(wrap_pyfunction!(pbvs_velocity, m)?)?;
    m.add_function(wrap_pyfunction!(saturate, m)?)?;
    m.add_function(wrap_pyfunction!(plane_homography, m)?)?;
    m.add_function(wrap_pyfunction!(ibvs_velocity, m)?)?;
    Ok(())
}
