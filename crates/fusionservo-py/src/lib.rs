//! `fusionservo._core`: the PyO3 bindings of the Rust crates. Thin by design: it checks array
//! shapes, layouts and finiteness at the border, releases the GIL on large batches and maps
//! every error to `ValueError` — a non-finite result and a size that cannot be allocated included.
//! The user API, with docstrings and input validation, is the Python package `fusionservo`.

mod batch;
mod convert;
mod env;
mod geometry;
mod imitation;
mod render;
mod scene;
mod sim;
mod vision;

use pyo3::prelude::*;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<scene::Scene>()?;
    geometry::register(m)?;
    vision::register(m)?;
    render::register(m)?;
    sim::register(m)?;
    imitation::register(m)?;
    env::register(m)?;
    Ok(())
}
