//! With the `python` feature the binary links libpython: record its folder as an rpath, so
//! `fusionservo-loop` runs without LD_LIBRARY_PATH when Python lives outside the system paths,
//! and record the interpreter PyO3 built against (a virtual environment's `python` when the build
//! ran in one), so the binary finds that environment's packages without it being activated.

fn main() {
    #[cfg(feature = "python")]
    {
        pyo3_build_config::add_libpython_rpath_link_args();
        let python = pyo3_build_config::get().executable().unwrap_or_default();
        println!("cargo:rustc-env=FUSIONSERVO_BUILD_PYTHON={python}");
    }
}
