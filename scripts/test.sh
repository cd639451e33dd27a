#!/usr/bin/env bash
# The project's test command (README: "Run the tests"): Rust tests in release mode, then the
# Python package built with maturin, installed, and tested with pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
export IOX2_LOG_LEVEL="${IOX2_LOG_LEVEL:-Error}"

cargo test --workspace --release

rm -rf target/wheels
maturin build --release --manifest-path pycore/Cargo.toml --out target/wheels
python3 -m pip install --quiet --force-reinstall --no-deps target/wheels/edgeslam2-*.whl
# Run from outside the source tree so `import edgeslam2` finds the installed wheel.
(cd pycore/tests && python3 -m pytest -q .)
