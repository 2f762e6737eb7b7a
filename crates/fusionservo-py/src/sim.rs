//! Bindings of `fusionservo-sim`: UR5 kinematics (vectorized) and servo episodes with the Rust
//! oracles (batched, parallel, GIL released) or with a Python callable as the controller.

use crate::batch::{map_rows, Rows};
use crate::convert::{array, contiguous, dict, item, mat4, mat4_from_values, unsigned, value_error};
use crate::geometry::f64_2d;
use crate::scene::SceneArg;
use fusionservo_core::Mat4;
use fusionservo_pycontroller::PyController;
use fusionservo_sim::aggregate::Aggregate;
use fusionservo_sim::controller::{self, Controller, ORACLES};
use fusionservo_sim::episode::EpisodeMetrics;
use fusionservo_sim::robot::{RobotKind, Ur5Config};
use fusionservo_sim::servo_loop::{run_logged_episode, Episode, LoopConfig, McapLog};
use fusionservo_sim::ur5;
use fusionservo_sim::scene_view::SceneView;
use numpy::ndarray::{Array1, Array2, Array3, Ix3};
use numpy::{IntoPyArray, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

fn joints(row: &[f64]) -> [f64; 6] {
    let mut q = [0.0; 6];
    q.copy_from_slice(row);
    q
}

#[pyfunction]
fn ur5_forward<'py>(py: Python<'py>, q: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let q = f64_2d(q, "q")?;
    let q = Rows::new(&q, "q", &[6])?;
    map_rows(py, q.len(), "q", |i| {
        let mut out = [0.0; 16];
        out.copy_from_slice(ur5::forward(&joints(q.row(i))).transpose().as_slice());
        Ok(out)
    })
}

#[pyfunction]
fn ur5_jacobian<'py>(py: Python<'py>, q: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let q = f64_2d(q, "q")?;
    let q = Rows::new(&q, "q", &[6])?;
    map_rows(py, q.len(), "q", |i| {
        let mut out = [0.0; 36];
        out.copy_from_slice(ur5::jacobian(&joints(q.row(i))).transpose().as_slice());
        Ok(out)
    })
}

/// The keys of a settings dict, all optional (missing or `None`: the Rust default).
const SETTINGS: [&str; 10] = [
    "robot",
    "dt",
    "max_steps",
    "v_max",
    "w_max",
    "converge_twist",
    "converge_pixel_mse",
    "diverge_factor",
    "ur5_base",
    "ur5_hand_eye",
];

/// Robot and loop settings shared by every episode of a call, checked once.
pub struct Settings {
    pub robot: RobotKind,
    pub config: LoopConfig,
    pub ur5: Ur5Config,
}

impl Settings {
    /// The settings dict (keys [`SETTINGS`]) with `fusionservo-sim`'s defaults for what it omits.
    pub fn new(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        let d = dict(obj, "settings", &SETTINGS)?;
        let number = |key: &str| item::<f64>(d, "settings", key, "a number");
        let defaults = LoopConfig::default();
        let robot = match item::<String>(d, "settings", "robot", "'ur5' or 'free'")? {
            Some(name) => name.parse::<RobotKind>().map_err(value_error)?,
            None => RobotKind::default(),
        };
        let max_steps = item::<i128>(d, "settings", "max_steps", "an integer ≥ 1")?;
        let config = LoopConfig {
            dt: number("dt")?.unwrap_or(defaults.dt),
            max_steps: max_steps.map_or(Ok(defaults.max_steps), |m| unsigned(m, "settings['max_steps']"))?,
            v_max: number("v_max")?.unwrap_or(defaults.v_max),
            w_max: number("w_max")?.unwrap_or(defaults.w_max),
            converge_twist: number("converge_twist")?.unwrap_or(defaults.converge_twist),
            converge_pixel_mse: number("converge_pixel_mse")?.unwrap_or(defaults.converge_pixel_mse),
            diverge_factor: number("diverge_factor")?,
            ..defaults
        };
        config.validate().map_err(value_error)?;
        let mut ur5 = Ur5Config::default();
        let transform = |key: &str| -> PyResult<Option<Mat4>> {
            let values = item::<Vec<f64>>(d, "settings", key, "16 numbers (a 4×4 row-major transform)")?;
            values.map(|v| mat4_from_values(&v, &format!("settings['{key}']"))).transpose()
        };
        if let Some(base) = transform("ur5_base")? {
            ur5.base = base;
        }
        if let Some(hand_eye) = transform("ur5_hand_eye")? {
            ur5.hand_eye = hand_eye;
        }
        ur5.validate().map_err(value_error)?;
        Ok(Settings { robot, config, ur5 })
    }
}

/// `LoopConfig::default()` and the robot defaults as a settings dict: every key `run_*_episodes`
/// take, with the UR5's default `wTbase` and `flangeTcamera` as 16 row-major values.
#[pyfunction]
fn loop_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let (c, ur5) = (LoopConfig::default(), Ur5Config::default());
    let d = PyDict::new(py);
    d.set_item("robot", "ur5")?;
    d.set_item("dt", c.dt)?;
    d.set_item("max_steps", c.max_steps)?;
    d.set_item("v_max", c.v_max)?;
    d.set_item("w_max", c.w_max)?;
    d.set_item("converge_twist", c.converge_twist)?;
    d.set_item("converge_pixel_mse", c.converge_pixel_mse)?;
    d.set_item("diverge_factor", c.diverge_factor)?;
    d.set_item("ur5_base", flat4(&ur5.base))?;
    d.set_item("ur5_hand_eye", flat4(&ur5.hand_eye))?;
    Ok(d)
}

/// The names `run_oracle_episodes` takes as `controller`.
#[pyfunction]
fn oracle_names() -> Vec<&'static str> {
    ORACLES.to_vec()
}

/// The file stem of a controller's MCAP episode logs, as `fusionservo-loop` names them.
#[pyfunction]
fn log_file_stem(controller: &str) -> String {
    fusionservo_sim::mcap_log::log_file_stem(controller)
}

/// The aggregate of episodes' metrics (each the `metrics` JSON string of an episode dict, or that
/// JSON parsed into a dict): success rates, medians, means and stop-reason counts.
#[pyfunction]
fn aggregate_episodes<'py>(py: Python<'py>, metrics: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
    let items: Vec<Bound<'py, PyAny>> = metrics
        .extract()
        .map_err(|_| value_error("metrics must be a list of metrics JSON strings or dicts"))?;
    let dumps = py.import("json")?.getattr("dumps")?;
    let parsed = items
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let text: String = match m.extract::<String>() {
                Ok(text) => text,
                Err(_) if m.cast::<PyDict>().is_ok() => dumps
                    .call1((m,))
                    .and_then(|t| t.extract())
                    .map_err(|e| value_error(format!("metrics[{i}] is not JSON-serializable: {e}")))?,
                Err(_) => return Err(value_error(format!("metrics[{i}] must be a JSON string or a dict, got {}", m.get_type().name()?))),
            };
            serde_json::from_str::<EpisodeMetrics>(&text).map_err(|e| value_error(format!("metrics[{i}]: {e}")))
        })
        .collect::<PyResult<Vec<_>>>()?;
    let a = Aggregate::of(&parsed).map_err(value_error)?;
    let d = PyDict::new(py);
    d.set_item("episodes", a.episodes)?;
    d.set_item("success_rate", a.success_rate)?;
    d.set_item("strict_success_rate", a.strict_success_rate)?;
    d.set_item("median_final_translation_error_m", a.median_final_translation_error_m)?;
    d.set_item("median_final_rotation_error_rad", a.median_final_rotation_error_rad)?;
    d.set_item("median_final_pixel_mse", a.median_final_pixel_mse)?;
    d.set_item("mean_steps", a.mean_steps)?;
    d.set_item("median_steps_to_1cm_1deg", a.median_steps_to_1cm_1deg)?;
    d.set_item("mean_sign_changes", a.mean_sign_changes)?;
    let reasons = PyDict::new(py);
    for (reason, n) in &a.stop_reasons {
        reasons.set_item(reason.as_str(), n)?;
    }
    d.set_item("stop_reasons", reasons)?;
    Ok(d)
}

pub fn flat4(m: &Mat4) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

/// The episode as a dict of numpy arrays and plain values.
fn to_dict<'py>(py: Python<'py>, e: &Episode, h: usize, w: usize, mcap: Option<PathBuf>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let n = e.records.len();
    let rows = |f: &dyn Fn(&fusionservo_sim::episode::StepRecord) -> Vec<f64>, m: usize| -> PyResult<Bound<'py, PyArray2<f64>>> {
        let flat: Vec<f64> = e.records.iter().flat_map(f).collect();
        Ok(Array2::from_shape_vec((n, m), flat).map_err(value_error)?.into_pyarray(py))
    };
    d.set_item("controller", &e.controller)?;
    d.set_item("stop_reason", e.stop_reason.as_str())?;
    d.set_item("stop_detail", &e.stop_detail)?;
    d.set_item("time", Array1::from_iter(e.records.iter().map(|r| r.time)).into_pyarray(py))?;
    d.set_item("poses", rows(&|r| flat4(&r.camera_pose), 16)?.reshape([n, 4, 4])?)?;
    d.set_item("commanded_twist", rows(&|r| r.commanded_twist.as_slice().to_vec(), 6)?)?;
    d.set_item("applied_twist", rows(&|r| r.applied_twist.as_slice().to_vec(), 6)?)?;
    d.set_item("translation_error", Array1::from_iter(e.records.iter().map(|r| r.translation_error)).into_pyarray(py))?;
    d.set_item("rotation_error", Array1::from_iter(e.records.iter().map(|r| r.rotation_error)).into_pyarray(py))?;
    d.set_item("pixel_mse", Array1::from_iter(e.records.iter().map(|r| r.pixel_mse)).into_pyarray(py))?;
    if e.records.iter().all(|r| r.joints.is_some()) {
        d.set_item("joints", rows(&|r| r.joints.unwrap_or_default().to_vec(), 6)?)?;
        d.set_item("joint_velocities", rows(&|r| r.joint_velocities.unwrap_or_default().to_vec(), 6)?)?;
    }
    let image = |data: &Vec<u8>| -> PyResult<Bound<'py, PyAny>> {
        Ok(Array3::from_shape_vec((h, w, 3), data.clone()).map_err(value_error)?.into_pyarray(py).into_any())
    };
    d.set_item("desired_image", image(&e.desired_image)?)?;
    d.set_item("initial_image", image(&e.initial_image)?)?;
    d.set_item("final_image", image(&e.final_image)?)?;
    d.set_item("metrics", serde_json::to_string(&e.metrics).map_err(value_error)?)?;
    d.set_item("mcap", mcap.map(|p| p.to_string_lossy().into_owned()))?;
    Ok(d)
}

/// One episode from `start` to `desired`; with `log` set, its MCAP log is written.
fn episode(
    scene: &dyn SceneView,
    settings: &Settings,
    controller: &mut dyn Controller,
    start: &Mat4,
    desired: &Mat4,
    log: Option<McapLog<'_>>,
) -> Result<(Episode, Option<PathBuf>), String> {
    let mut robot = settings.robot.build(start, &settings.ur5)?;
    run_logged_episode(scene, robot.as_mut(), controller, desired, &settings.config, log)
}

/// The `mcap_paths` argument: one path per episode, or None.
fn paths(obj: Option<&Bound<'_, PyAny>>, episodes: usize) -> PyResult<Option<Vec<String>>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else { return Ok(None) };
    let p: Vec<String> = obj.extract().map_err(|_| value_error("mcap_paths must be a list of path strings (or None)"))?;
    if p.len() != episodes {
        return Err(value_error(format!("mcap_paths needs {episodes} paths, one per start pose, got {}", p.len())));
    }
    Ok(Some(p))
}

/// Episodes of a Rust oracle (one of `oracle_names()`) from N start poses (N×4×4) to one desired
/// pose (4×4), run in parallel without the GIL. `scene` is a `Scene` (or its dict) or a `MeshView`, `settings` a
/// dict as `loop_defaults()` returns (missing keys take those defaults). `mcap_paths`, if given,
/// has one path per episode.
#[pyfunction]
#[pyo3(signature = (scene, settings, controller, lam, starts, desired, ibvs_side=0.2, interaction="current", mcap_paths=None, scenario="", image_every=1))]
#[allow(clippy::too_many_arguments)]
fn run_oracle_episodes<'py>(
    py: Python<'py>,
    scene: &Bound<'py, PyAny>,
    settings: &Bound<'py, PyAny>,
    controller: &str,
    lam: f64,
    starts: &Bound<'py, PyAny>,
    desired: &Bound<'py, PyAny>,
    ibvs_side: f64,
    interaction: &str,
    mcap_paths: Option<&Bound<'py, PyAny>>,
    scenario: &str,
    image_every: i128,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let scene = SceneArg::new(scene)?;
    let scene = scene.view();
    let settings = Settings::new(settings)?;
    let desired = mat4(&f64_2d(desired, "desired")?, "desired")?;
    let starts = array::<f64, Ix3>(starts, "starts")?;
    if starts.shape()[1..] != [4, 4] {
        return Err(value_error(format!("starts must be N×4×4, got shape {:?}", starts.shape())));
    }
    let starts: Vec<Mat4> = contiguous(&starts, "starts")?.chunks_exact(16).map(Mat4::from_row_slice).collect();
    let mcap_paths = paths(mcap_paths, starts.len())?;
    let image_every = unsigned(image_every, "image_every")?;
    controller::by_name(controller, lam, scene, ibvs_side, interaction).map_err(value_error)?;
    let results: Vec<Result<(Episode, Option<PathBuf>), String>> = py.detach(|| {
        starts
            .par_iter()
            .enumerate()
            .map(|(i, start)| {
                let mut c = controller::by_name(controller, lam, scene, ibvs_side, interaction)?;
                let log = mcap_paths.as_ref().map(|p| McapLog { path: Path::new(&p[i]), scenario, image_every });
                episode(scene, &settings, c.as_mut(), start, &desired, log).map_err(|e| format!("episode {i}: {e}"))
            })
            .collect()
    });
    let (h, w) = (scene.height(), scene.width());
    results.into_iter().map(|r| r.map_err(value_error).and_then(|(e, p)| to_dict(py, &e, h, w, p))).collect()
}

/// One episode with a Python callable `(current_rgb, desired_rgb) -> 6 floats` as controller,
/// from `start` to `desired` (4×4 each); `scene` and `settings` as for `run_oracle_episodes`.
#[pyfunction]
#[pyo3(signature = (scene, settings, policy, name, start, desired, mcap_path=None, scenario="", image_every=1))]
#[allow(clippy::too_many_arguments)]
fn run_policy_episode<'py>(
    py: Python<'py>,
    scene: &Bound<'py, PyAny>,
    settings: &Bound<'py, PyAny>,
    policy: Bound<'py, PyAny>,
    name: String,
    start: &Bound<'py, PyAny>,
    desired: &Bound<'py, PyAny>,
    mcap_path: Option<String>,
    scenario: &str,
    image_every: i128,
) -> PyResult<Bound<'py, PyDict>> {
    let scene = SceneArg::new(scene)?;
    let scene = scene.view();
    let settings = Settings::new(settings)?;
    let (start, desired) = (mat4(&f64_2d(start, "start")?, "start")?, mat4(&f64_2d(desired, "desired")?, "desired")?);
    let image_every = unsigned(image_every, "image_every")?;
    let mut controller = PyController::new(policy, name)?;
    let log = mcap_path.as_deref().map(|p| McapLog { path: Path::new(p), scenario, image_every });
    let (e, p) = episode(scene, &settings, &mut controller, &start, &desired, log).map_err(value_error)?;
    to_dict(py, &e, scene.height(), scene.width(), p)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(ur5_forward, m)?)?;
    m.add_function(wrap_pyfunction!(ur5_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(loop_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(oracle_names, m)?)?;
    m.add_function(wrap_pyfunction!(log_file_stem, m)?)?;
    m.add_function(wrap_pyfunction!(aggregate_episodes, m)?)?;
    m.add_function(wrap_pyfunction!(run_oracle_episodes, m)?)?;
    m.add_function(wrap_pyfunction!(run_policy_episode, m)?)?;
    Ok(())
}
