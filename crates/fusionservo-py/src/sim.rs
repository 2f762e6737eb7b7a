//! Bindings of `fusionservo-sim`: UR5 kinematics (vectorized) and servo episodes with the Rust
//! oracles (batched, parallel, GIL released) or with a Python callable as the controller.

use crate::batch::{map_rows, Rows};
use crate::scene::{build_scene, mat4, SceneArgs};
use fusionservo_core::ibvs::Interaction;
use fusionservo_core::{GeometryError, Mat4};
use fusionservo_pycontroller::PyController;
use fusionservo_sim::controller::{Controller, IbvsController, PoseController, PoseLaw};
use fusionservo_sim::mcap_log::{EpisodeMeta, McapEpisodeWriter};
use fusionservo_sim::robot::{FreeCamera, Robot, Ur5Arm, Ur5Config};
use fusionservo_sim::servo_loop::{run_episode, Episode, LoopConfig};
use fusionservo_sim::ur5;
use fusionservo_vision::warp::PlanarScene;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray2, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use std::path::PathBuf;

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn joints(row: &[f64]) -> [f64; 6] {
    let mut q = [0.0; 6];
    q.copy_from_slice(row);
    q
}

#[pyfunction]
fn ur5_forward<'py>(py: Python<'py>, q: PyReadonlyArray2<'py, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let q = Rows::new(&q, "q", &[6])?;
    map_rows(py, q.len(), |i| {
        let mut out = [0.0; 16];
        out.copy_from_slice(ur5::forward(&joints(q.row(i))).transpose().as_slice());
        Ok(out)
    })
}

#[pyfunction]
fn ur5_jacobian<'py>(py: Python<'py>, q: PyReadonlyArray2<'py, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let q = Rows::new(&q, "q", &[6])?;
    map_rows(py, q.len(), |i| {
        let mut out = [0.0; 36];
        out.copy_from_slice(ur5::jacobian(&joints(q.row(i))).transpose().as_slice());
        Ok(out)
    })
}

/// Robot and loop settings shared by every episode of a call.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
struct Settings {
    robot: String,
    dt: f64,
    max_steps: usize,
    v_max: f64,
    w_max: f64,
    converge_twist: f64,
    converge_pixel_mse: f64,
    ur5_base: Option<Vec<f64>>,
    ur5_hand_eye: Option<Vec<f64>>,
}

impl Settings {
    fn loop_config(&self) -> LoopConfig {
        LoopConfig {
            dt: self.dt,
            max_steps: self.max_steps,
            v_max: self.v_max,
            w_max: self.w_max,
            converge_twist: self.converge_twist,
            converge_pixel_mse: self.converge_pixel_mse,
            ..LoopConfig::default()
        }
    }

    fn robot(&self, start: &Mat4) -> Result<Box<dyn Robot>, String> {
        match self.robot.as_str() {
            "free" => Ok(Box::new(FreeCamera::new(*start))),
            "ur5" => {
                let mut cfg = Ur5Config::default();
                if let Some(b) = &self.ur5_base {
                    cfg.base = Mat4::from_row_slice(b);
                }
                if let Some(h) = &self.ur5_hand_eye {
                    cfg.hand_eye = Mat4::from_row_slice(h);
                }
                Ok(Box::new(Ur5Arm::at_camera_pose(start, cfg)?))
            }
            other => Err(format!("robot must be 'ur5' or 'free', got '{other}'")),
        }
    }
}

/// A Rust oracle by name: `pbvs`, `label` or `ibvs` (square of `ibvs_side` m on the plane).
fn oracle(name: &str, lam: f64, scene: &PlanarScene, ibvs_side: f64, interaction: &str) -> Result<Box<dyn Controller + Send>, String> {
    match name {
        "pbvs" => Ok(Box::new(PoseController::new(PoseLaw::Pbvs, lam))),
        "label" => Ok(Box::new(PoseController::new(PoseLaw::Label, lam))),
        "ibvs" => {
            let kind: Interaction = interaction.parse().map_err(|e: GeometryError| e.to_string())?;
            Ok(Box::new(IbvsController::on_scene(scene, ibvs_side, lam, kind)))
        }
        other => Err(format!("controller must be 'pbvs', 'label', 'ibvs' or a callable, got '{other}'")),
    }
}

fn flat4(m: &Mat4) -> Vec<f64> {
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

/// One episode from `start` to `desired`; with `mcap` set, its MCAP log is written there.
#[allow(clippy::too_many_arguments)]
fn episode(
    scene: &PlanarScene,
    settings: &Settings,
    controller: &mut dyn Controller,
    start: &Mat4,
    desired: &Mat4,
    mcap: Option<(&str, &str, usize)>,
) -> Result<(Episode, Option<PathBuf>), String> {
    let mut robot = settings.robot(start)?;
    let config = settings.loop_config();
    match mcap {
        None => Ok((run_episode(scene, robot.as_mut(), controller, desired, &config, None)?, None)),
        Some((path, scenario, image_every)) => {
            let meta = EpisodeMeta {
                controller: controller.name(),
                scenario: scenario.to_string(),
                frame_id_world: "world".into(),
                frame_id_camera: "camera".into(),
                desired_pose: *desired,
                image_every,
                dt: config.dt,
            };
            let mut writer = McapEpisodeWriter::create(std::path::Path::new(path), &meta)?;
            let ep = run_episode(scene, robot.as_mut(), controller, desired, &config, Some(&mut writer))?;
            let written = writer.finish(&ep.metrics)?;
            Ok((ep, Some(written)))
        }
    }
}

/// Episodes of a Rust oracle from N start poses (N×4×4) to one desired pose, run in parallel
/// without the GIL. `mcap_paths`, if given, has one path per episode.
#[pyfunction]
#[pyo3(signature = (scene, settings, controller, lam, starts, desired, ibvs_side=0.2, interaction="current", mcap_paths=None, scenario="", image_every=1))]
#[allow(clippy::too_many_arguments)]
fn run_oracle_episodes<'py>(
    py: Python<'py>,
    scene: SceneArgs<'py>,
    settings: Settings,
    controller: &str,
    lam: f64,
    starts: PyReadonlyArray3<'py, f64>,
    desired: PyReadonlyArray2<'py, f64>,
    ibvs_side: f64,
    interaction: &str,
    mcap_paths: Option<Vec<String>>,
    scenario: &str,
    image_every: usize,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let scene_r = build_scene(&scene)?;
    let desired = mat4(&desired, "desired")?;
    if starts.shape()[1..] != [4, 4] {
        return Err(PyValueError::new_err(format!("starts must be N×4×4, got {:?}", starts.shape())));
    }
    let starts: Vec<Mat4> = starts.as_slice().map_err(value_error)?.chunks_exact(16).map(Mat4::from_row_slice).collect();
    if let Some(p) = &mcap_paths {
        if p.len() != starts.len() {
            return Err(PyValueError::new_err(format!("mcap_paths needs {} paths, got {}", starts.len(), p.len())));
        }
    }
    oracle(controller, lam, &scene_r, ibvs_side, interaction).map_err(value_error)?;
    let results: Vec<Result<(Episode, Option<PathBuf>), String>> = py.detach(|| {
        starts
            .par_iter()
            .enumerate()
            .map(|(i, start)| {
                let mut c = oracle(controller, lam, &scene_r, ibvs_side, interaction)?;
                let mcap = mcap_paths.as_ref().map(|p| (p[i].as_str(), scenario, image_every));
                episode(&scene_r, &settings, c.as_mut(), start, &desired, mcap).map_err(|e| format!("episode {i}: {e}"))
            })
            .collect()
    });
    let (h, w) = (scene_r.height(), scene_r.width());
    results.into_iter().map(|r| r.map_err(value_error).and_then(|(e, p)| to_dict(py, &e, h, w, p))).collect()
}

/// One episode with a Python callable `(current_rgb, desired_rgb) -> 6 floats` as controller.
#[pyfunction]
#[pyo3(signature = (scene, settings, policy, name, start, desired, mcap_path=None, scenario="", image_every=1))]
#[allow(clippy::too_many_arguments)]
fn run_policy_episode<'py>(
    py: Python<'py>,
    scene: SceneArgs<'py>,
    settings: Settings,
    policy: Bound<'py, PyAny>,
    name: String,
    start: PyReadonlyArray2<'py, f64>,
    desired: PyReadonlyArray2<'py, f64>,
    mcap_path: Option<String>,
    scenario: &str,
    image_every: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let scene_r = build_scene(&scene)?;
    let (start, desired) = (mat4(&start, "start")?, mat4(&desired, "desired")?);
    let mut controller = PyController::new(policy, name)?;
    let mcap = mcap_path.as_deref().map(|p| (p, scenario, image_every));
    let (e, p) = episode(&scene_r, &settings, &mut controller, &start, &desired, mcap).map_err(value_error)?;
    to_dict(py, &e, scene_r.height(), scene_r.width(), p)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(ur5_forward, m)?)?;
    m.add_function(wrap_pyfunction!(ur5_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(run_oracle_episodes, m)?)?;
    m.add_function(wrap_pyfunction!(run_policy_episode, m)?)?;
    Ok(())
}
