//! Checked conversions at the border. Whatever arrives wrong — an array of another dtype, rank or
//! layout, a dict with a missing or unknown key, a list of the wrong length, a negative count —
//! becomes a `ValueError` that names the argument and says what was expected; nothing panics.
//! (PyO3 would raise `TypeError` for a wrong dtype: arguments arrive as `PyAny` and are
//! converted here instead.)

use fusionservo_core::Mat4;
use numpy::ndarray::Dimension;
use numpy::{dtype, Element, PyReadonlyArray, PyReadonlyArray2, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// A `ValueError` with `e` as its message.
pub fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// `obj` as a read-only numpy array of element `T` and rank `D`.
pub fn array<'py, T: Element, D: Dimension>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<PyReadonlyArray<'py, T, D>> {
    if let Ok(a) = obj.extract::<PyReadonlyArray<'py, T, D>>() {
        return Ok(a);
    }
    let rank = D::NDIM.map_or_else(String::new, |n| format!("{n}-D "));
    let got = match obj.cast::<PyUntypedArray>() {
        Ok(a) => format!("a {}-D {} array of shape {:?}", a.ndim(), a.dtype(), a.shape()),
        Err(_) => format!("a {}", obj.get_type().name()?),
    };
    Err(PyValueError::new_err(format!("{name} must be a {rank}{} numpy array, got {got}", dtype::<T>(obj.py()))))
}

/// An integer argument that must fit `T` (a count, a size, a seed), as a `ValueError` otherwise.
pub fn unsigned<T: TryFrom<i128>>(value: i128, name: &str) -> PyResult<T> {
    T::try_from(value).map_err(|_| {
        PyValueError::new_err(format!("{name} must be an integer ≥ 0 that fits {}, got {value}", std::any::type_name::<T>()))
    })
}

/// The value of `key` in the settings-like dict `obj` named `owner`, converted to `T`; `None`
/// when the key is absent or its value is `None`.
pub fn item<'py, T: FromPyObjectOwned<'py>>(obj: &Bound<'py, PyDict>, owner: &str, key: &str, what: &str) -> PyResult<Option<T>> {
    match obj.get_item(key)? {
        None => Ok(None),
        Some(v) if v.is_none() => Ok(None),
        Some(v) => v.extract::<T>().map(Some).map_err(|_| {
            let repr = v.repr().map_or_else(|_| "?".to_string(), |r| r.to_string());
            PyValueError::new_err(format!("{owner}['{key}'] must be {what}, got {repr}"))
        }),
    }
}

/// `obj` as a dict named `name` whose keys are all in `known`.
pub fn dict<'a, 'py>(obj: &'a Bound<'py, PyAny>, name: &str, known: &[&str]) -> PyResult<&'a Bound<'py, PyDict>> {
    let d = obj
        .cast::<PyDict>()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a dict with keys {known:?}, got {}", type_name(obj))))?;
    for key in d.keys() {
        let key: String = key.extract().map_err(|_| value_error(format!("{name} keys must be strings, got {key}")))?;
        if !known.contains(&key.as_str()) {
            return Err(value_error(format!("{name} has an unknown key '{key}'; expected keys among {known:?}")));
        }
    }
    Ok(d)
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type().name().map_or_else(|_| "?".to_string(), |n| n.to_string())
}

/// A 4×4 transform from 16 row-major values.
pub fn mat4_from_values(values: &[f64], name: &str) -> PyResult<Mat4> {
    if values.len() != 16 {
        return Err(value_error(format!("{name} must have 16 values (a 4×4 row-major transform), got {}", values.len())));
    }
    Ok(Mat4::from_row_slice(values))
}

/// A 4×4 float64 array as a transform (its rigidity is checked where it is used).
pub fn mat4(a: &PyReadonlyArray2<'_, f64>, name: &str) -> PyResult<Mat4> {
    if a.shape() != [4, 4] {
        return Err(value_error(format!("{name} must be 4×4, got shape {:?}", a.shape())));
    }
    Ok(Mat4::from_row_slice(contiguous(a, name)?))
}

/// The values of a C-contiguous array, or a `ValueError` naming it. `as_slice` alone also
/// accepts Fortran order, whose values would be read transposed.
pub fn contiguous<'a, T: Element, D: Dimension>(a: &'a PyReadonlyArray<'_, T, D>, name: &str) -> PyResult<&'a [T]> {
    let strides = || value_error(format!("{name} must be C-contiguous, got strides {:?}", a.strides()));
    if !a.is_c_contiguous() {
        return Err(strides());
    }
    a.as_slice().map_err(|_| strides())
}
