//! Bindings of `fusionservo-sim::tracking` for imitation (seed 002 §VII.D): the UR5 tracking a
//! flange trajectory. The user API is `fusionservo.imitation`.

use crate::batch::Rows;
use crate::convert::{dict, item, mat4_from_values, unsigned, value_error};
use crate::geometry::f64_2d;
use fusionservo_core::{Mat4, Vec3};
use fusionservo_sim::collision::HeldBox;
use fusionservo_sim::tracking::{track, track_from, TrackingConfig};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The keys of `ur5_track`'s settings dict, all optional (missing or `None`: the Rust default).
const SETTINGS: [&str; 17] = [
    "dt",
    "retime",
    "joint_min",
    "joint_max",
    "joint_speed_max",
    "damping",
    "iterations",
    "position_tolerance",
    "rotation_tolerance",
    "min_manipulability",
    "link_radii",
    "table_height",
    "camera_half_extents",
    "margin",
    "hand_eye",
    "held_pose",
    "held_half_extents",
];

fn config(obj: &Bound<'_, PyAny>) -> PyResult<TrackingConfig> {
    let d = dict(obj, "settings", &SETTINGS)?;
    let number = |key: &str| item::<f64>(d, "settings", key, "a number");
    let six = |key: &str| item::<[f64; 6]>(d, "settings", key, "6 numbers");
    let mut c = TrackingConfig::default();
    c.dt = number("dt")?.unwrap_or(c.dt);
    c.joint_min = six("joint_min")?.unwrap_or(c.joint_min);
    c.joint_max = six("joint_max")?.unwrap_or(c.joint_max);
    c.joint_speed_max = number("joint_speed_max")?.unwrap_or(c.joint_speed_max);
    c.retime = item::<bool>(d, "settings", "retime", "a bool")?.unwrap_or(c.retime);
    c.damping = number("damping")?.unwrap_or(c.damping);
    if let Some(n) = item::<i128>(d, "settings", "iterations", "an integer ≥ 1")? {
        c.iterations = unsigned(n, "settings['iterations']")?;
    }
    c.position_tolerance = number("position_tolerance")?.unwrap_or(c.position_tolerance);
    c.rotation_tolerance = number("rotation_tolerance")?.unwrap_or(c.rotation_tolerance);
    c.min_manipulability = number("min_manipulability")?.unwrap_or(c.min_manipulability);
    c.collision.link_radii = six("link_radii")?.unwrap_or(c.collision.link_radii);
    c.collision.table_height = number("table_height")?.unwrap_or(c.collision.table_height);
    c.collision.margin = number("margin")?.unwrap_or(c.collision.margin);
    if let Some(h) = item::<[f64; 3]>(d, "settings", "camera_half_extents", "3 numbers")? {
        c.collision.camera_half_extents = Vec3::new(h[0], h[1], h[2]);
    }
    if let Some(v) = item::<Vec<f64>>(d, "settings", "hand_eye", "16 numbers (a 4×4 row-major transform)")? {
        c.hand_eye = mat4_from_values(&v, "settings['hand_eye']")?;
    }
    let held_pose = item::<Vec<f64>>(d, "settings", "held_pose", "16 numbers (flange→box centre, a 4×4 row-major transform)")?;
    let held_half = item::<[f64; 3]>(d, "settings", "held_half_extents", "3 numbers")?;
    c.collision.held = match (held_pose, held_half) {
        (Some(p), Some(h)) => Some(HeldBox { pose: mat4_from_values(&p, "settings['held_pose']")?, half_extents: Vec3::new(h[0], h[1], h[2]) }),
        (None, None) => None,
        _ => return Err(value_error("settings 'held_pose' and 'held_half_extents' go together: give both or neither")),
    };
    c.validate().map_err(value_error)?;
    Ok(c)
}

/// Tracks base→flange poses `targets` (N×16, row-major 4×4) with the UR5, from an IK start or
/// from the joints `start` (then reasons count poses from `start_index`); returns `{"joints": M×6, "times": M (s), "stop": reason or None}`
/// with `M ≤ N` the poses tracked.
#[pyfunction]
#[pyo3(signature = (targets, settings, start=None, start_index=0))]
fn ur5_track<'py>(
    py: Python<'py>,
    targets: &Bound<'py, PyAny>,
    settings: &Bound<'py, PyAny>,
    start: Option<[f64; 6]>,
    start_index: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let c = config(settings)?;
    let array = f64_2d(targets, "targets")?;
    let rows = Rows::new(&array, "targets", &[16])?;
    let poses: Vec<Mat4> = (0..array.shape()[0]).map(|i| Mat4::from_row_slice(rows.row(i))).collect();
    let tracked = py
        .detach(|| match start {
            Some(q) => track_from(&q, &poses, start_index, &c),
            None => track(&poses, &c),
        })
        .map_err(value_error)?;
    let flat: Vec<f64> = tracked.joints.iter().flatten().copied().collect();
    let joints = Array2::from_shape_vec((tracked.joints.len(), 6), flat).map_err(value_error)?;
    let out = PyDict::new(py);
    out.set_item("joints", joints.into_pyarray(py))?;
    out.set_item("times", tracked.times.into_pyarray(py))?;
    out.set_item("stop", tracked.stop)?;
    Ok(out)
}

/// Registers the imitation bindings on `_core`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(ur5_track, m)?)?;
    Ok(())
}
