#!/usr/bin/env python3
"""Tracking tail latency (issue 23): which stage and which kind of frame makes the slowest frames,
and the per-frame latency of the process deployment with and without a saturating load.

    cargo build --release --bin mobile
    python3 scripts/tail.py                      # attribution: in-process `mobile run` per clip
    python3 scripts/tail.py --processes --load both   # the must-show table (end to end, pinned)
    python3 scripts/tail.py FRAMES.csv ...       # attribution of existing runs' frames.csv

The attribution reads `frames.csv` (the tracker's own time per frame): for the slowest 5 % of
frames it counts their kind (initialisation, relocalisation, init_check, keyframe, normal) and the
stage that took the most of each, and gives each stage's mean in the tail beside its median over
all frames. With --processes it also prints p50 / p95 / p99 / max of frame published -> pose
published (report.json's multiprocess section) and the late poses (over the tracker's deadline).
--load on|off|both runs one busy spinner per core beside the run, as `cargo bench --bench
latency_determinism` does. Writes target/tail/results.json.
"""

import argparse
import csv
import json
import multiprocessing
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# name, spec under the data folder, features
CLIPS = {
    "kitti07": ("KITTI 07 (0-159)", "kitti:{data}/kitti-07-first160/sequences/07", 2000),
    "kitti06": ("KITTI 06 (0-50)", "kitti:{data}/kitti-06-first51/sequences/06", 2000),
    "icl": ("ICL-NUIM kt3 (0-199)", "tum:{data}/icl-nuim-livingroom-kt3-noisy-first200", 1000),
}

# Exclusive stages, derived from frames.csv's columns (the parts are inside the totals: see
# tracker::StageTimings).
STAGES = ["extraction", "matching", "local_map", "pose_opt", "initialisation",
          "relocalisation", "pose_est_other", "init_check", "keyframe", "other",
          "waiting_for_next_frame"]


def stages_of(row):
    f = {k: float(row[k]) for k in (
        "extraction_ms", "matching_ms", "pose_estimation_ms", "pose_optimisation_ms", "total_ms",
        "local_map_ms", "initialisation_ms", "relocalisation_ms", "init_check_ms", "keyframe_ms")}
    s = {
        "extraction": f["extraction_ms"],
        "matching": f["matching_ms"] - f["local_map_ms"],
        "local_map": f["local_map_ms"],
        "pose_opt": f["pose_optimisation_ms"],
        "initialisation": f["initialisation_ms"],
        "relocalisation": f["relocalisation_ms"],
        "pose_est_other": f["pose_estimation_ms"] - f["initialisation_ms"] - f["relocalisation_ms"],
        "init_check": f["init_check_ms"],
        "keyframe": f["keyframe_ms"],
    }
    s["other"] = f["total_ms"] - sum(s.values())
    return {k: max(v, 0.0) for k, v in s.items()}, f["total_ms"]


def percentile(values, q):
    v = sorted(values)
    if not v:
        return float("nan")
    i = min(len(v) - 1, max(0, int(round(q / 100 * (len(v) - 1)))))
    return v[i]


def attribution(path, tail_fraction=0.05):
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if r["state"] != "" and "never arrived" not in r["note"]
                and "was restarting" not in r["note"]]
    frames = []
    for r in rows:
        stages, total = stages_of(r)
        kind = r["kind"]
        if r.get("placed_late") == "1":
            # Posed by the next frame (background initialisation): its total runs to that
            # placement, so the time beyond its stages is the wait for the next frame.
            kind = "placed_late"
            stages["waiting_for_next_frame"] = stages.pop("other")
        frames.append({"frame": int(r["frame"]), "kind": kind, "total": total,
                       "stages": stages, "missed_deadline": r.get("missed_deadline") == "1"})
    frames.sort(key=lambda x: -x["total"])
    n_tail = max(1, round(tail_fraction * len(frames)))
    tail = frames[:n_tail]
    kinds, dominant = {}, {}
    for x in tail:
        kinds[x["kind"]] = kinds.get(x["kind"], 0) + 1
        top = max(x["stages"], key=x["stages"].get)
        dominant[top] = dominant.get(top, 0) + 1
    totals = [x["total"] for x in frames]
    return {
        "frames": len(frames),
        "tail_frames": n_tail,
        "tail_from_ms": tail[-1]["total"],
        "p50": percentile(totals, 50), "p95": percentile(totals, 95),
        "p99": percentile(totals, 99), "max": max(totals),
        "missed_deadline": sum(x["missed_deadline"] for x in frames),
        "kinds": kinds,
        "dominant": dominant,
        "tail_mean": {s: statistics.mean(x["stages"].get(s, 0.0) for x in tail) for s in STAGES},
        "median": {s: statistics.median(x["stages"].get(s, 0.0) for x in frames) for s in STAGES},
        "slowest": [(x["frame"], x["kind"], round(x["total"], 2),
                     max(x["stages"], key=x["stages"].get)) for x in tail[:5]],
    }


def spin(stop, core):
    try:
        os.sched_setaffinity(0, {core})
    except OSError:
        pass
    x = 0
    while not stop.is_set():
        for _ in range(100000):
            x += 1


class Load:
    """One busy process pinned to each core (plain CPU load, normal priority)."""

    def __init__(self):
        self.stop = multiprocessing.Event()
        cores = sorted(os.sched_getaffinity(0))
        self.procs = [multiprocessing.Process(target=spin, args=(self.stop, c), daemon=True)
                      for c in cores]
        for p in self.procs:
            p.start()

    def close(self):
        self.stop.set()
        for p in self.procs:
            p.join(5)


def run_clip(args, key, loaded, out):
    name, spec, features = CLIPS[key]
    spec = spec.format(data=os.path.abspath(args.data))
    command = [args.mobile, "run", spec, "--features", str(features), "--quiet",
               "--record", "off", "--out", out]
    if args.processes:
        command += ["--processes", "--isolation", "isolated", "--map-access", "double_buffer",
                    "--pacing", "realtime"]
    command += args.extra
    load = Load() if loaded else None
    try:
        done = subprocess.run(command, capture_output=True, text=True)
    finally:
        if load:
            load.close()
    if done.returncode != 0:
        sys.exit(f"{' '.join(command)} failed:\n{done.stderr[-3000:]}")
    with open(os.path.join(out, "report.json")) as f:
        report = json.load(f)
    return report, attribution(os.path.join(out, "frames.csv"))


def print_attribution(label, a):
    kinds = ", ".join(f"{k} {v}" for k, v in sorted(a["kinds"].items(), key=lambda kv: -kv[1]))
    dom = ", ".join(f"{k} {v}" for k, v in sorted(a["dominant"].items(), key=lambda kv: -kv[1]))
    big = sorted(STAGES, key=lambda s: -(a["tail_mean"][s] - a["median"][s]))[:3]
    excess = ", ".join(f"{s} {a['median'][s]:.1f}->{a['tail_mean'][s]:.1f}" for s in big)
    print(f"| {label} | {a['p50']:.1f} / {a['p95']:.1f} / {a['p99']:.1f} / {a['max']:.1f} "
          f"| {a['tail_frames']} (>= {a['tail_from_ms']:.1f} ms) | {kinds} | {dom} | {excess} |",
          flush=True)


ATTRIBUTION_HEADER = (
    "| clip | tracker ms p50 / p95 / p99 / max | slowest 5 % | kind of frame | stage that took most "
    "| stages most above the median (median -> tail mean, ms) |\n|---|---|---|---|---|---|")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("csv", nargs="*", help="frames.csv files to attribute (no runs)")
    parser.add_argument("--clips", default="kitti07,kitti06,icl")
    parser.add_argument("--processes", action="store_true",
                        help="`mobile run --processes` (isolated, double buffer, real time)")
    parser.add_argument("--load", choices=["off", "on", "both"], default="off")
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--data", default=os.environ.get(
        "EDGESLAM2_DATA", os.path.join(ROOT, "..", "shared", "datasets")))
    parser.add_argument("--mobile", default=os.path.join(ROOT, "target", "release", "mobile"))
    parser.add_argument("--extra", default="", help="more `mobile run` arguments, one string")
    args = parser.parse_args()
    args.extra = args.extra.split()

    if args.csv:
        print(ATTRIBUTION_HEADER)
        for path in args.csv:
            print_attribution(path, attribution(path))
        return
    if not os.path.isdir(args.data):
        sys.exit(f"no datasets folder at {args.data} (--data or EDGESLAM2_DATA)")
    if not os.path.exists(args.mobile):
        sys.exit(f"{args.mobile} is missing: cargo build --release --bin mobile")

    loads = {"off": [False], "on": [True], "both": [False, True]}[args.load]
    results = []
    for key in args.clips.split(","):
        for run in range(args.runs):
            for loaded in loads:
                with tempfile.TemporaryDirectory() as out:
                    report, a = run_clip(args, key, loaded, out)
                mp = report.get("multiprocess") or {}
                results.append({"clip": key, "run": run, "load": loaded, "attribution": a,
                                "ate_rmse_m": report.get("ate_rmse_m"),
                                "tracked_fraction": report.get("tracked_fraction"),
                                "late_frames": report.get("late_frames", {}).get("count"),
                                "end_to_end_ms": mp.get("latency_end_to_end_ms"),
                                "late_poses": mp.get("late_poses"),
                                "deadline_ms": mp.get("deadline_ms")})
                print(f"  {key} run {run + 1} load {'on' if loaded else 'off'} done",
                      file=sys.stderr, flush=True)

    mode = "`mobile run --processes` (isolated, double buffer, real time)" if args.processes \
        else "`mobile run` (in-process, concurrent mapping)"
    print(f"\nAttribution, {mode}, tracker's own time per frame:")
    print(ATTRIBUTION_HEADER)
    for r in results:
        label = f"{CLIPS[r['clip']][0]}{' loaded' if r['load'] else ''}"
        print_attribution(label, r["attribution"])
    print("\n| clip | load | ATE m | tracked | late frames |"
          + (" end to end p50 / p95 / p99 / max ms | p99 - p50 | targets p99 <= 10, p99 - p50 <= 2 |"
             if args.processes else ""))
    print("|---|---|---|---|---|" + ("---|---|---|" if args.processes else ""))
    for r in results:
        line = (f"| {CLIPS[r['clip']][0]} | {'on' if r['load'] else 'off'} "
                f"| {r['ate_rmse_m'] if r['ate_rmse_m'] is None else round(r['ate_rmse_m'], 4)} "
                f"| {100 * (r['tracked_fraction'] or 0):.1f} % | {r['late_frames']} |")
        e = r["end_to_end_ms"]
        if args.processes and e:
            spread = e["p99"] - e["p50"]
            met = ("met" if e["p99"] <= 10 else "p99 missed") + ", " + \
                  ("met" if spread <= 2 else "spread missed")
            line += (f" {e['p50']:.2f} / {e['p95']:.2f} / {e['p99']:.2f} / {e['max']:.2f} "
                     f"| {spread:.2f} | {met} |")
        print(line, flush=True)
    os.makedirs(os.path.join(ROOT, "target", "tail"), exist_ok=True)
    with open(os.path.join(ROOT, "target", "tail", "results.json"), "w") as f:
        json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
