//! Python bindings of edgeslam2: the native module `edgeslam2._native`, wrapped by the pure-Python
//! package in `python/edgeslam2/` (which gives the public names and docstrings).
//!
//! Each area registers its functions in its own file; `lib.rs` only wires them together.

use pyo3::prelude::*;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
