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

cargo test --workspace --release

# A recording of a short run, read with the official `mcap` reader, every message validated
# against its channel's JSON schema (issue 26).
cargo run --release --quiet --bin mobile -- run synthetic:warehouse-loop --frames 0..60 --quiet \
    --out target/recording-check >/dev/null
"$venv_bin/python" scripts/check_recording.py target/recording-check/run.mcap
export EDGESLAM2_RECORDING="$PWD/target/recording-check/run.mcap"
# The binary that recording ran, for the MAVLink test (pymavlink decodes a multi-process run).
export EDGESLAM2_MOBILE="$PWD/target/release/mobile"

rm -rf target/wheels
"$venv_bin/maturin" build --release --manifest-path pycore/Cargo.toml --out target/wheels \
    --interpreter "$venv_bin/python"
"$venv_bin/python" -m pip install --quiet --disable-pip-version-check --force-reinstall \
    --no-deps target/wheels/edgeslam2-*.whl
# Run from outside the source tree so `import edgeslam2` finds the installed wheel.
(cd pycore/tests && "$venv_bin/python" -m pytest -q .)
