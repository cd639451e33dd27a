#!/usr/bin/env bash
# The project's test command (README: "the tests"): Rust tests in release mode, then the Python
# package built with maturin, installed and tested with pytest.
#
# It sets itself up: the Python tools (maturin, pytest, numpy, evo, OpenCV, pymavlink: pinned in
# scripts/test-requirements.txt) live in a virtual environment under target/test-venv, created
# on first use; the wheel is installed there, never into the user's own Python. Its bin/ comes
# first on PATH while the Rust tests run too, so the evo parity test finds evo_ape there.
# EDGESLAM2_TEST_PYTHON picks the interpreter that creates the environment (default python3).
set -euo pipefail
cd "$(dirname "$0")/.."
export IOX2_LOG_LEVEL="${IOX2_LOG_LEVEL:-Error}"

venv="target/test-venv"
requirements="scripts/test-requirements.txt"
stamp="$venv/.requirements"
if [ ! -x "$venv/bin/python" ] || ! cmp -s "$requirements" "$stamp"; then
    echo "== setting up $venv (Python test tools from $requirements)"
    rm -rf "$venv"
    "${EDGESLAM2_TEST_PYTHON:-python3}" -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$requirements"
    cp "$requirements" "$stamp"
fi
venv_bin="$(cd "$venv/bin" && pwd)"
export PATH="$venv_bin:$PATH"

# One build for the tests and for the binaries run below. It must select test targets: a bare
# `cargo run --bin mobile` resolves features without dev-dependencies (approx, bitflags and
# map_codec's `testing` differ), which rebuilds nalgebra and every crate above it a second time.
cargo build --workspace --release --bins --tests
cargo test --workspace --release

# A recording of a short run, read with the official `mcap` reader, every message validated
# against its channel's JSON schema (issue 26).
target/release/mobile run synthetic:warehouse-loop --frames 0..60 --quiet \
    --out target/recording-check >/dev/null
"$venv_bin/python" scripts/check_recording.py target/recording-check/run.mcap
# The same with an edge (spawned on loopback): the link's bytes and events are recorded too.
target/release/mobile run synthetic:warehouse-loop --frames 0..60 --quiet --edge spawn \
    --out target/recording-check-edge >/dev/null
"$venv_bin/python" scripts/check_recording.py --sync target/recording-check-edge/run.mcap
export EDGESLAM2_RECORDING="$PWD/target/recording-check/run.mcap"
# The binary that recording ran, for the MAVLink test (pymavlink decodes a multi-process run).
export EDGESLAM2_MOBILE="$PWD/target/release/mobile"

rm -rf target/wheels
maturin_log="target/maturin-build.log"
"$venv_bin/maturin" build --release --manifest-path pycore/Cargo.toml --out target/wheels \
    --interpreter "$venv_bin/python" 2>&1 | tee "$maturin_log"
# maturin builds pycore alone; pycore/Cargo.toml names the workspace build's features so that it
# reuses that build. More than pycore and pyo3's few crates compiled again means the list is out
# of date (it costs CI minutes, not correctness).
rebuilt="$(grep -c '^ *Compiling' "$maturin_log" || true)"
if [ "$rebuilt" -gt 6 ]; then
    echo "note: maturin compiled $rebuilt crates again; update the feature list in pycore/Cargo.toml"
fi
"$venv_bin/python" -m pip install --quiet --disable-pip-version-check --force-reinstall \
    --no-deps target/wheels/edgeslam2-*.whl
# Run from outside the source tree so `import edgeslam2` finds the installed wheel.
(cd pycore/tests && "$venv_bin/python" -m pytest -q .)
