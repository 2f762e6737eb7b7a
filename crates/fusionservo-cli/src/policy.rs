//! Learned policies in `fusionservo-loop`: the policy file is loaded by the `fusionservo` Python
//! package in an interpreter embedded in this process (feature `python`, on by default), and
//! each step calls it through [`fusionservo_pycontroller::PyController`] — the same path as
//! `fusionservo servo`, so both give the same episodes.

use fusionservo_sim::controller::{Controller, Observation};
use std::path::Path;

#[cfg(feature = "python")]
mod embedded {
    use super::*;
    use fusionservo_pycontroller::PyController;
    use pyo3::prelude::*;

    /// A policy loaded in the embedded interpreter.
    pub struct Policy {
        callable: Py<PyAny>,
        name: String,
    }

    /// Puts a virtual environment's packages on the path: an embedded interpreter starts from the
    /// base installation, whose site-packages lack `fusionservo` and torch. The environment is
    /// `VIRTUAL_ENV` when set, else the one this binary was built in (`build_python`'s, when it is one).
    const SITE: &std::ffi::CStr = c"
import os, site, sys
venv = os.environ.get('VIRTUAL_ENV')
built_in = os.path.dirname(os.path.dirname(build_python)) if build_python else ''
if not venv and built_in and os.path.isfile(os.path.join(built_in, 'pyvenv.cfg')):
    venv = built_in
if venv:
    site.addsitedir(os.path.join(venv, 'lib', f'python{sys.version_info[0]}.{sys.version_info[1]}', 'site-packages'))
";

    /// The interpreter PyO3 built this binary against (see build.rs).
    const BUILD_PYTHON: &str = env!("FUSIONSERVO_BUILD_PYTHON");

    impl Policy {
        /// Loads `path` with `fusionservo.servo.load_controller` and asks it for one command on
        /// `probe`, so a policy for other images fails before any episode; `name` labels its episodes.
        pub fn load(path: &Path, name: String, probe: &Observation<'_>) -> Result<Policy, String> {
            Python::attach(|py| {
                let globals = pyo3::types::PyDict::new(py);
                globals.set_item("build_python", BUILD_PYTHON).map_err(|e| format!("embedded Python: {e}"))?;
                py.run(SITE, Some(&globals), None).map_err(|e| format!("embedded Python: {e}"))?;
                let servo = py.import("fusionservo.servo").map_err(|e| {
                    let sys = py.import("sys").ok();
                    let get = |a: &str| sys.as_ref().and_then(|s| s.getattr(a).ok()).map_or_else(String::new, |v| v.to_string());
                    format!(
                        "embedded Python {} (prefix {}) cannot import fusionservo: {e}; expected the fusionservo \
                         package installed in that Python, in the virtual environment named by VIRTUAL_ENV, or in \
                         the one this binary was built in (built against {})",
                        get("version").split_whitespace().next().unwrap_or(""),
                        get("prefix"),
                        if BUILD_PYTHON.is_empty() { "an unknown interpreter" } else { BUILD_PYTHON }
                    )
                })?;
                let callable = servo
                    .getattr("load_controller")
                    .and_then(|f| f.call1((path.to_string_lossy().into_owned(),)))
                    .map_err(|e| format!("cannot load the policy {}: {e}", path.display()))?;
                PyController::new(callable.clone(), name.clone())
                    .map_err(|e| e.to_string())?
                    .command(probe)
                    .map_err(|e| format!("the policy {} cannot run on this dataset's images: {e}", path.display()))?;
                Ok(Policy { callable: callable.unbind(), name })
            })
        }

        /// Runs `episode(i, controller)` for `i` in `0..n`, one after the other with the
        /// interpreter held, each with a fresh controller around the policy.
        pub fn episodes<T>(
            &self,
            n: usize,
            mut episode: impl FnMut(usize, &mut dyn Controller) -> Result<T, String>,
        ) -> Result<Vec<T>, String> {
            Python::attach(|py| {
                (0..n)
                    .map(|i| {
                        let mut c = PyController::new(self.callable.bind(py).clone(), self.name.clone()).map_err(|e| e.to_string())?;
                        episode(i, &mut c)
                    })
                    .collect()
            })
        }
    }
}

#[cfg(not(feature = "python"))]
mod embedded {
    use super::*;

    /// Stands in for the embedded policy in a build without Python.
    pub enum Policy {}

    impl Policy {
        /// Always fails: this build has no interpreter to run `path` in.
        pub fn load(path: &Path, _name: String, _probe: &Observation<'_>) -> Result<Policy, String> {
            Err(format!(
                "this fusionservo-loop was built without the `python` feature, so it cannot run the policy {}; \
                 expected a build with default features (cargo build --release -p fusionservo-cli) or `fusionservo servo`",
                path.display()
            ))
        }

        /// Unreachable: no `Policy` value exists in this build.
        pub fn episodes<T>(&self, _n: usize, _episode: impl FnMut(usize, &mut dyn Controller) -> Result<T, String>) -> Result<Vec<T>, String> {
            match *self {}
        }
    }
}

pub use embedded::Policy;
