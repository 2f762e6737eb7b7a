//! Binding of `fusionservo_sim::env`: `_core.EnvBatch`, servo episodes reset and stepped by
//! actions from Python, the whole batch in one call without the GIL (Gymnasium's environments).

use crate::convert::{array, contiguous, mat4, unsigned, value_error};
use crate::render::MeshView;
use crate::scene::Scene;
use crate::sim::Settings;
use fusionservo_core::{Mat4, Vec6};
use fusionservo_sim::env::{EnvConfig, EnvStep, Reward};
use fusionservo_sim::scene_view::SceneView;
use numpy::ndarray::{Array1, Array3, Array4, Ix1, Ix2, Ix3};
use numpy::{IntoPyArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Mutex;

/// The scene a batch keeps: a `Scene` or a `MeshView` handle (both immutable).
enum Held {
    Planar(Py<Scene>),
    Mesh(Py<MeshView>),
}

impl Held {
    fn view(&self) -> &dyn SceneView {
        match self {
            Held::Planar(s) => &s.get().inner,
            Held::Mesh(m) => &m.get().inner,
        }
    }
}

/// `n` servo episodes in one scene towards one desired pose (4×4), with the loop and robot
/// `settings` of `run_oracle_episodes`, a `reward` (`'pose'` or `'pixel'`) and the convergence
/// `tolerance` (m, rad). `reset` and `step` return the whole batch's state as a dict.
#[pyclass(frozen, module = "fusionservo._core")]
pub struct EnvBatch {
    scene: Held,
    inner: Mutex<fusionservo_sim::env::EnvBatch>,
}

/// N×4×4 float64 transforms.
fn transforms(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Mat4>> {
    let a = array::<f64, Ix3>(obj, name)?;
    if a.shape()[1..] != [4, 4] {
        return Err(value_error(format!("{name} must be N×4×4, got shape {:?}", a.shape())));
    }
    Ok(contiguous(&a, name)?.chunks_exact(16).map(Mat4::from_row_slice).collect())
}

impl EnvBatch {
    fn batch(&self) -> PyResult<std::sync::MutexGuard<'_, fusionservo_sim::env::EnvBatch>> {
        self.inner.lock().map_err(|_| value_error("the environment batch was poisoned by an earlier panic; build a new one"))
    }

    /// Every episode's latest state: `image` (N×H×W×3), `translation_error`, `rotation_error`,
    /// `pixel_mse`, `step` (N), `pose` (N×4×4); zeros for an episode never reset.
    fn state<'py>(&self, py: Python<'py>, b: &fusionservo_sim::env::EnvBatch) -> PyResult<Bound<'py, PyDict>> {
        let (n, h, w) = (b.len(), self.scene.view().height(), self.scene.view().width());
        let len = h * w * 3;
        let mut images = vec![0u8; n * len];
        b.write_images(&mut images).map_err(value_error)?;
        let last: Vec<_> = (0..n).map(|i| b.last(i)).collect();
        let column = |f: &dyn Fn(&fusionservo_sim::episode::StepRecord) -> f64| Array1::from_iter(last.iter().map(|r| r.map_or(0.0, f)));
        let mut poses = Vec::with_capacity(n * 16);
        for r in &last {
            match r {
                Some(r) => poses.extend_from_slice(r.camera_pose.transpose().as_slice()),
                None => poses.extend_from_slice(&[0.0; 16]),
            }
        }
        let d = PyDict::new(py);
        d.set_item("image", Array4::from_shape_vec((n, h, w, 3), images).map_err(value_error)?.into_pyarray(py))?;
        d.set_item("translation_error", column(&|r| r.translation_error).into_pyarray(py))?;
        d.set_item("rotation_error", column(&|r| r.rotation_error).into_pyarray(py))?;
        d.set_item("pixel_mse", column(&|r| r.pixel_mse).into_pyarray(py))?;
        d.set_item("step", Array1::from_iter(last.iter().map(|r| r.map_or(0, |r| r.step) as u64)).into_pyarray(py))?;
        d.set_item("pose", Array3::from_shape_vec((n, 4, 4), poses).map_err(value_error)?.into_pyarray(py))?;
        Ok(d)
    }
}

#[pymethods]
impl EnvBatch {
    #[new]
    #[pyo3(signature = (scene, settings, desired, n, reward="pose", tolerance=(0.01, std::f64::consts::PI / 180.0)))]
    fn new(scene: &Bound<'_, PyAny>, settings: &Bound<'_, PyAny>, desired: &Bound<'_, PyAny>, n: i128, reward: &str, tolerance: (f64, f64)) -> PyResult<Self> {
        let held = if let Ok(s) = scene.cast::<Scene>() {
            Held::Planar(s.clone().unbind())
        } else if let Ok(m) = scene.cast::<MeshView>() {
            Held::Mesh(m.clone().unbind())
        } else {
            return Err(value_error(format!("scene must be a _core.Scene or _core.MeshView (Scene.core_args()), got {}", scene.get_type().name()?)));
        };
        let s = Settings::new(settings)?;
        let a = array::<f64, Ix2>(desired, "desired")?;
        let desired = mat4(&a, "desired")?;
        let env = EnvConfig { robot: s.robot, ur5: s.ur5, config: s.config, reward: reward.parse::<Reward>().map_err(value_error)?, tolerance };
        let inner = fusionservo_sim::env::EnvBatch::new(held.view(), env, &desired, unsigned(n, "n")?).map_err(value_error)?;
        Ok(EnvBatch { scene: held, inner: Mutex::new(inner) })
    }

    /// Number of episodes.
    #[getter]
    fn n(&self) -> PyResult<usize> {
        Ok(self.batch()?.len())
    }

    /// The desired view, H×W×3.
    #[getter]
    fn desired_image<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let (h, w) = (self.scene.view().height(), self.scene.view().width());
        let image = self.batch()?.goal().image.clone();
        Ok(Array3::from_shape_vec((h, w, 3), image).map_err(value_error)?.into_pyarray(py).into_any())
    }

    /// Starts episodes `indices` (distinct, < n) with their cameras at `starts` (len(indices)×4×4),
    /// without the GIL; returns the batch's state (see `step`).
    fn reset<'py>(&self, py: Python<'py>, indices: Vec<i128>, starts: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
        let starts = transforms(starts, "starts")?;
        let indices = indices.into_iter().map(|i| unsigned::<usize>(i, "reset index")).collect::<PyResult<Vec<_>>>()?;
        let mut guard = self.batch()?;
        let (b, view) = (&mut *guard, self.scene.view());
        py.detach(|| b.reset(view, &indices, &starts).map(drop)).map_err(value_error)?;
        self.state(py, b)
    }

    /// Steps every episode `i` with `active[i]` by `actions[i]` (N×6 float64 camera twists), all in
    /// one call without the GIL. Returns the state (`image`, `translation_error`, `rotation_error`,
    /// `pixel_mse`, `step`, `pose`) and, per episode, `reward`, `terminated`, `truncated` (bool),
    /// `stop` (the stop reason or None) and `detail`; an inactive episode gets 0, False, None, "".
    fn step<'py>(&self, py: Python<'py>, actions: &Bound<'py, PyAny>, active: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
        let a = array::<f64, Ix2>(actions, "actions")?;
        if a.shape()[1] != 6 {
            return Err(value_error(format!("actions must be N×6 camera twists, got shape {:?}", a.shape())));
        }
        let actions: Vec<Vec6> = contiguous(&a, "actions")?.chunks_exact(6).map(Vec6::from_row_slice).collect();
        let active = array::<bool, Ix1>(active, "active")?;
        let active = contiguous(&active, "active")?.to_vec();
        let mut guard = self.batch()?;
        let (b, view) = (&mut *guard, self.scene.view());
        let steps: Vec<Option<EnvStep>> = py.detach(|| b.step(view, &actions, &active)).map_err(value_error)?;
        let d = self.state(py, b)?;
        let of = |f: &dyn Fn(&EnvStep) -> bool| Array1::from_iter(steps.iter().map(|s| s.as_ref().is_some_and(f)));
        d.set_item("reward", Array1::from_iter(steps.iter().map(|s| s.as_ref().map_or(0.0, |s| s.reward))).into_pyarray(py))?;
        d.set_item("terminated", of(&|s| s.terminated).into_pyarray(py))?;
        d.set_item("truncated", of(&|s| s.truncated).into_pyarray(py))?;
        d.set_item("stop", steps.iter().map(|s| s.as_ref().and_then(|s| s.stop).map(|r| r.as_str())).collect::<Vec<_>>())?;
        d.set_item("detail", steps.iter().map(|s| s.as_ref().map_or("", |s| s.detail.as_str())).collect::<Vec<_>>())?;
        Ok(d)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<EnvBatch>()
}
