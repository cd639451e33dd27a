#!/usr/bin/env bash
# Issue 24's table: each role killed (SIGKILL) once frame 100 is posed, and the tracker then
# local_ba 50 frames later in one run, against the same run without a kill; one row per run
# from its report.json, and the issue's guarantees checked (the command fails if one is not met).
#
#   scripts/kill_table.sh                 # the whole synthetic:warehouse-drive (600 frames, ~5 min)
#   scripts/kill_table.sh 'synthetic:warehouse-drive?frames=300'   # what CI runs
#
# It is tests/processes.rs's `every_role_killed` (delayed mapping, so that the run without a
# kill is reproducible and the comparison measures the kill) with the sequence given.
set -euo pipefail
cd "$(dirname "$0")/.."
export IOX2_LOG_LEVEL="${IOX2_LOG_LEVEL:-Error}"
export EDGESLAM2_KILL_SPEC="${1:-synthetic:warehouse-drive}"
cargo test --release -p system_tests --test processes -- every_role_killed
