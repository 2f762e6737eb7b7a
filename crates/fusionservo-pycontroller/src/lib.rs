//! A Python callable `(current_rgb, desired_rgb) -> 6 floats` as a [`Controller`] of the Rust
//! loop. The bindings (`fusionservo._core.run_policy_episode`) and the headless binary
//! (`fusionservo-loop` with embedded Python) both drive learned policies through it, so the
//! images a policy sees and the checks on what it returns exist once.

use fusionservo_core::Vec6;
use fusionservo_sim::controller::{Controller, Observation};
use numpy::ndarray::Array3;
use numpy::IntoPyArray;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// Calls a Python callable once per step with the current and desired images as H×W×3 uint8
/// numpy arrays (the desired one built once per episode) and reads back 6 numbers.
pub struct PyController<'py> {
    callable: Bound<'py, PyAny>,
    name: String,
    desired: Option<Bound<'py, PyAny>>,
}

impl<'py> PyController<'py> {
    /// A controller named `name` for logs and tables; `callable` must be callable.
    pub fn new(callable: Bound<'py, PyAny>, name: String) -> PyResult<Self> {
        if !callable.is_callable() {
            return Err(PyValueError::new_err(format!(
                "policy must be callable (current_rgb, desired_rgb) -> 6 floats, got {}",
                callable.get_type().name()?
            )));
        }
        Ok(PyController { callable, name, desired: None })
    }

    fn image(&self, obs: &Observation<'_>, data: &[u8]) -> Result<Bound<'py, PyAny>, String> {
        let a = Array3::from_shape_vec((obs.height, obs.width, 3), data.to_vec()).map_err(|e| e.to_string())?;
        Ok(a.into_pyarray(self.callable.py()).into_any())
    }
}

impl Controller for PyController<'_> {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn command(&mut self, obs: &Observation<'_>) -> Result<Vec6, String> {
        let desired = match &self.desired {
            Some(d) => d.clone(),
            None => self.desired.insert(self.image(obs, obs.desired_image)?).clone(),
        };
        let current = self.image(obs, obs.image)?;
        let out = self.callable.call1((current, desired)).map_err(|e| format!("policy raised: {e}"))?;
        let v: Vec<f64> = out
            .call_method0("__array__")
            .and_then(|a| a.call_method1("reshape", (-1,)))
            .and_then(|a| a.call_method0("tolist"))
            .and_then(|l| l.extract())
            .or_else(|_| out.extract())
            .map_err(|_| format!("policy must return 6 numbers, got {out}"))?;
        if v.len() != 6 {
            return Err(format!("policy must return 6 numbers, got {}", v.len()));
        }
        Ok(Vec6::from_row_slice(&v))
    }
}
