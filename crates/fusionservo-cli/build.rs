//! With the `python` feature the binary links libpython: record its folder as an rpath, so
//! `fusionservo-loop` runs without LD_LIBRARY_PATH when Python lives outside the system paths.

fn main() {
    #[cfg(feature = "python")]
    pyo3_build_config::add_libpython_rpath_link_args();
}
