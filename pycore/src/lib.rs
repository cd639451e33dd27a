//! Python bindings of edgeslam2: the native module `edgeslam2._native`, wrapped by the pure-Python
//! package in `python/edgeslam2/` (which gives the public names and docstrings).
//!
//! * `sequence`: `load_sequence`, `Sequence`, `SyntheticSequence`, `write_synthetic_tum`
//!   (crates `dataset`, `synth`, `synth::open_sequence`).
//! * `evaluation`: `ate`, `tum_rows` (crate `eval`, evo-compatible).
//! * `tracking`: `Tracker`, `TrackResult` (crate `slam`: tracker plus local mapping).
//! * `direct_tracking`: `DirectTracker`, `DirectResult` (crate `direct`: photometric odometry).
//! * `features`: the `features` submodule (ORB extraction and matching).
//! * `codec`: the `codec` submodule (map codec).
//! * `recordings`: `read_recording` (crate `recording`: a run's MCAP file as numpy arrays).
//!
//! Rust errors become Python exceptions carrying the Rust error text (`errors`): ValueError for
//! bad input, FileNotFoundError / OSError for files, IndexError for frame indices. numpy images
//! are read in place when C-contiguous, else copied once. The GIL is released while Rust works.
//!
//! Each area registers its functions in its own file; `lib.rs` only wires them together.

mod arrays;
mod codec;
mod direct_tracking;
mod errors;
mod evaluation;
mod features;
mod recordings;
mod sequence;
mod tracking;

use pyo3::prelude::*;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    sequence::register(m)?;
    evaluation::register(m)?;
    tracking::register(m)?;
    direct_tracking::register(m)?;
    features::register(m)?;
    codec::register(m)?;
    recordings::register(m)?;
    Ok(())
}
