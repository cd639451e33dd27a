#!/usr/bin/env python3
"""Issue 4's table: `mobile run` on the real sequences, median of N runs, beside ORB-SLAM3 v1.0
monocular measured on the same frames (figures from the issue: pyorbslam3 wheel, median of 5).

    cargo build --release --bin mobile
    python3 scripts/slam_vs_orbslam3.py [--runs 5] [--data ../shared/datasets] [-- extra mobile args]

Prints one row per sequence and writes target/slam_vs_orbslam3.json.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# name, spec under the data folder, features, ORB-SLAM3: ATE m, tracked, first tracked, p50/p95/p99 ms
SEQUENCES = [
    ("KITTI 07 frames 0-159", "kitti:{data}/kitti-07-first160/sequences/07", 2000,
     0.287, 0.975, 4, (18.9, 29.2, 68.7)),
    ("KITTI 06 frames 0-50", "kitti:{data}/kitti-06-first51/sequences/06", 2000,
     0.063, 0.980, 1, (20.8, 38.0, 128.6)),
    ("ICL-NUIM kt3 noisy frames 0-199", "tum:{data}/icl-nuim-livingroom-kt3-noisy-first200", 1000,
     0.112, 0.875, 25, (9.4, 17.6, 21.7)),
]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--data", default=os.environ.get(
        "EDGESLAM2_DATA", os.path.join(ROOT, "..", "shared", "datasets")))
    parser.add_argument("--mobile", default=os.path.join(ROOT, "target", "release", "mobile"))
    parser.add_argument("extra", nargs="*", help="more `mobile run` arguments (after --)")
    args = parser.parse_args()
    if not os.path.isdir(args.data):
        sys.exit(f"no datasets folder at {args.data} (--data or EDGESLAM2_DATA)")
    if not os.path.exists(args.mobile):
        sys.exit(f"{args.mobile} is missing: cargo build --release --bin mobile")

    rows = {}
    print(f"median of {args.runs} runs of `mobile run SPEC --features N {' '.join(args.extra)}`")
    print("| sequence | ATE ours / ORB-SLAM3 | tracked ours / ORB-SLAM3 | first tracked ours / ORB-SLAM3 "
          "| latency p50 / p95 / p99 ours | p95 ratio to ORB-SLAM3 (target <= 0.5) |")
    print("|---|---|---|---|---|---|")
    for name, spec, features, ate, tracked, first, latency in SEQUENCES:
        spec = spec.format(data=os.path.abspath(args.data))
        reports = []
        for run in range(args.runs):
            with tempfile.TemporaryDirectory() as out:
                command = [args.mobile, "run", spec, "--features", str(features), "--quiet",
                           "--out", out, *args.extra]
                done = subprocess.run(command, capture_output=True, text=True)
                if done.returncode != 0:
                    sys.exit(f"{' '.join(command)} failed:\n{done.stderr}")
                with open(os.path.join(out, "report.json")) as f:
                    reports.append(json.load(f))
            print(f"  {name}: run {run + 1}/{args.runs} done", file=sys.stderr)

        def median(get):
            return statistics.median(get(r) for r in reports)

        ours = {
            "ate_rmse_m": median(lambda r: r["ate_rmse_m"]),
            "tracked_fraction": median(lambda r: r["tracked_fraction"]),
            "first_tracked_frame": median(lambda r: r["first_tracked_frame"]),
            "latency_ms": {k: median(lambda r: r["latency_ms"][k]) for k in ("p50", "p95", "p99")},
            "runs": args.runs,
            "per_run": [{"ate_rmse_m": r["ate_rmse_m"], "tracked_fraction": r["tracked_fraction"],
                         "first_tracked_frame": r["first_tracked_frame"],
                         "latency_p95_ms": r["latency_ms"]["p95"]} for r in reports],
        }
        rows[name] = {"ours": ours, "orb_slam3": {
            "ate_rmse_m": ate, "tracked_fraction": tracked, "first_tracked_frame": first,
            "latency_ms": dict(zip(("p50", "p95", "p99"), latency))}}
        lat = ours["latency_ms"]
        print(f"| {name} ({features} features) | {ours['ate_rmse_m']:.3f} / {ate:.3f} m "
              f"| {100 * ours['tracked_fraction']:.1f} / {100 * tracked:.1f} % "
              f"| {ours['first_tracked_frame']:g} / {first} "
              f"| {lat['p50']:.1f} / {lat['p95']:.1f} / {lat['p99']:.1f} ms "
              f"| {lat['p95'] / latency[1]:.2f} |", flush=True)
        ates = [r["ate_rmse_m"] for r in reports]
        p95s = [r["latency_ms"]["p95"] for r in reports]
        print(f"  ({name}: ATE per run {min(ates):.3f}-{max(ates):.3f} m, "
              f"p95 per run {min(p95s):.1f}-{max(p95s):.1f} ms)", flush=True)
    os.makedirs(os.path.join(ROOT, "target"), exist_ok=True)
    with open(os.path.join(ROOT, "target", "slam_vs_orbslam3.json"), "w") as f:
        json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
