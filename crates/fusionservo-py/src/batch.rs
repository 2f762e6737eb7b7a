//! Row-wise batch evaluation shared by every vectorized binding.

use crate::convert::contiguous;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rayon::prelude::*;

/// Batches at least this large run without the GIL and on all cores.
pub const PARALLEL_MIN_ROWS: usize = 2048;

/// A C-contiguous N×K float64 array, borrowed from Python.
pub struct Rows<'a> {
    data: &'a [f64],
    width: usize,
    rows: usize,
}

impl<'a> Rows<'a> {
    /// Borrows `array`, checking that it is C-contiguous with `widths` columns (one of them) and
    /// finite: no law is defined on NaN or infinity, so none may reach one.
    pub fn new(array: &'a PyReadonlyArray2<'_, f64>, name: &str, widths: &[usize]) -> PyResult<Self> {
        let [rows, width] = [array.shape()[0], array.shape()[1]];
        if !widths.contains(&width) {
            return Err(PyValueError::new_err(format!(
                "{name} must have {widths:?} columns after flattening, got {width}"
            )));
        }
        let data = contiguous(array, name)?;
        if let Some(k) = data.iter().position(|x| !x.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "{name}[{}] must be finite, got {} in column {}",
                k / width,
                data[k],
                k % width
            )));
        }
        Ok(Rows { data, width, rows })
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows
    }

    /// Row `i` (rows of a batch of one are broadcast).
    pub fn row(&self, i: usize) -> &[f64] {
        let i = if self.len() == 1 { 0 } else { i };
        &self.data[i * self.width..(i + 1) * self.width]
    }
}

/// The common row count of several batches, where a batch of one broadcasts.
pub fn batch_len(names: &[&str], lens: &[usize]) -> PyResult<usize> {
    let n = lens.iter().copied().filter(|&l| l != 1).max().unwrap_or(1);
    for (name, &len) in names.iter().zip(lens) {
        if len != n && len != 1 {
            return Err(PyValueError::new_err(format!(
                "batch sizes do not match: {name} has {len} rows, expected {n} (or 1)"
            )));
        }
    }
    Ok(n)
}

/// Evaluates `f` on every row index into an N×M array, in parallel and without the GIL when
/// N ≥ [`PARALLEL_MIN_ROWS`]. The first error stops the batch and becomes a `ValueError`, and so
/// does a row whose result is not finite: finite input that large overflows float64 (issue 12),
/// and that row of `inputs` (the arguments' names) is reported instead of returning NaN.
pub fn map_rows<'py, const M: usize, F>(py: Python<'py>, n: usize, inputs: &str, f: F) -> PyResult<Bound<'py, PyArray2<f64>>>
where
    F: Fn(usize) -> Result<[f64; M], String> + Sync + Send,
{
    let run = || -> Result<Vec<f64>, String> {
        let mut out = vec![0.0; n * M];
        let fill = |(i, row): (usize, &mut [f64])| -> Result<(), String> {
            row.copy_from_slice(&f(i)?);
            if row.iter().any(|x| !x.is_finite()) {
                return Err(format!(
                    "row {i} of {inputs} gives a non-finite result (float64 overflows); expected values of smaller magnitude"
                ));
            }
            Ok(())
        };
        if n >= PARALLEL_MIN_ROWS {
            out.par_chunks_mut(M).enumerate().try_for_each(fill)?;
        } else {
            out.chunks_mut(M).enumerate().try_for_each(fill)?;
        }
        Ok(out)
    };
    let out = if n >= PARALLEL_MIN_ROWS { py.detach(run) } else { run() };
    let out = out.map_err(PyValueError::new_err)?;
    let array = Array2::from_shape_vec((n, M), out).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(array.into_pyarray(py))
}
