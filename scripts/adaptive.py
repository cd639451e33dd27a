#!/usr/bin/env python3
"""Adaptive ORB parameters against fixed ones (issue 27 item 2): `mobile run SPEC --features MODE`
on every shared real clip and on synthetic families, ATE and tracked fraction per mode, the
parameters each adaptive run chose, and whether adaptive is worse anywhere.

    cargo build --workspace --release --bins --tests
    python3 scripts/adaptive.py                       # fixed vs adaptive, real clips + synthetic
    python3 scripts/adaptive.py --modes fixed,adaptive,adaptive-orb,adaptive-match
        [--seeds 1-3] [--frames 0..300|all] [--synthetic warehouse-loop,...] [--no-real]
        [--jobs N] [--tag T] [--reuse]

Runs go to target/adaptive/<tag>/<member>/<mode>/ (report.json, trajectories); --reuse reads
existing reports instead of running again (reprints the table). Every run is sequential local
mapping (the default, deterministic), RAYON_NUM_THREADS=1, under `nice -n 10`.
"""

import argparse
import concurrent.futures
import json
import os
import statistics
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from family import parse_seeds  # noqa: E402  (the same seed lists as the family runs)

# name, spec under the data folder, features (ORB-SLAM3's settings for the camera; as
# scripts/family.py and scripts/tail.py).
REAL = [
    ("kitti07", "kitti:{data}/kitti-07-first160/sequences/07", 2000),
    ("kitti06", "kitti:{data}/kitti-06-first51/sequences/06", 2000),
    ("icl-kt3", "tum:{data}/icl-nuim-livingroom-kt3-noisy-first200", 1000),
]
SYNTHETIC = "warehouse-loop,warehouse-figure8,warehouse-drive,yard-figure8"
# "Worse" beyond run-to-run sensitivity: ATE more than this factor above fixed's, or the tracked
# fraction more than this much below (the strict comparison is printed as well).
ATE_TOLERANCE = 1.10
TRACKED_TOLERANCE = 0.01


def safe(name):
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def run(args, member, mode):
    name, spec, count, frames = member
    out = os.path.join(args.out_root, safe(name), mode)
    report_path = os.path.join(out, "report.json")
    if not (args.reuse and os.path.exists(report_path)):
        value = f"{mode}:{count}" if count else mode
        command = ["nice", "-n", "10", args.mobile, "run", spec, "--quiet", "--record", "off",
                   "--out", out, "--features", value]
        if frames:
            command += ["--frames", frames]
        done = subprocess.run(command, capture_output=True, text=True,
                              env={**os.environ, "RAYON_NUM_THREADS": "1"})
        if done.returncode != 0:
            return {"error": (done.stderr.strip().splitlines() or ["failed"])[-1]}
    with open(report_path) as f:
        report = json.load(f)
    return {
        "ate_m": report.get("ate_rmse_m"),
        "ate_percent": report.get("ate_percent_of_path"),
        "tracked": report.get("tracked_fraction"),
        "first_tracked": report.get("first_tracked_frame"),
        "p99_ms": (report.get("latency_ms") or {}).get("p99"),
        "features": report.get("features") or {},
    }


def fmt(value, digits=3):
    return "n/a" if value is None else f"{value:.{digits}f}"


def params(r):
    f = r.get("features") or {}
    if not f:
        return "n/a"
    return (f"{f.get('scale_factor'):.2f}x{f.get('n_levels')} {f.get('n_features')} "
            f"H{f.get('match_distance_low')}/{f.get('match_distance_high')}")


def worse(base, other, tolerant):
    """Whether `other` is worse than `base` (ATE or tracked fraction)."""
    if "error" in other:
        return True
    if "error" in base:
        return False
    a, b = base.get("ate_m"), other.get("ate_m")
    if b is None and a is not None:
        return True
    factor = ATE_TOLERANCE if tolerant else 1.0
    if a is not None and b is not None and b > a * factor + 1e-12:
        return True
    margin = TRACKED_TOLERANCE if tolerant else 0.0
    ta, tb = base.get("tracked") or 0.0, other.get("tracked") or 0.0
    return tb < ta - margin - 1e-12


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modes", default="fixed,adaptive")
    parser.add_argument("--seeds", default="1-3")
    parser.add_argument("--frames", default="0..300",
                        help="frames of each synthetic member (all: whole sequences)")
    parser.add_argument("--synthetic", default=SYNTHETIC)
    parser.add_argument("--no-real", action="store_true")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--tag", default="latest")
    parser.add_argument("--reuse", action="store_true", help="read existing reports")
    parser.add_argument("--data", default=os.environ.get(
        "EDGESLAM2_DATA", os.path.join(ROOT, "..", "shared", "datasets")))
    parser.add_argument("--mobile", default=os.path.join(ROOT, "target", "release", "mobile"))
    args = parser.parse_args()
    modes = args.modes.split(",")
    if modes[0] != "fixed":
        sys.exit("--modes must start with fixed (the baseline)")
    if not os.path.exists(args.mobile):
        sys.exit(f"{args.mobile} is missing: cargo build --workspace --release --bins --tests")
    args.out_root = os.path.join(ROOT, "target", "adaptive", args.tag)
    frames = None if args.frames == "all" else args.frames

    members = []
    if not args.no_real:
        data = os.path.abspath(args.data)
        for name, spec, count in REAL:
            if not os.path.isdir(spec.format(data=data).split(":", 1)[1]):
                print(f"skipping {name}: no {spec.format(data=data)}", file=sys.stderr)
                continue
            members.append(("real", (name, spec.format(data=data), count, None)))
    for spec in args.synthetic.split(","):
        if not spec:
            continue
        for seed in parse_seeds(args.seeds):
            members.append(("synthetic", (f"{spec}-s{seed}", f"synthetic:{spec}?seed={seed}",
                                          None, frames)))

    jobs = [(kind, member, mode) for kind, member in members for mode in modes]
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = {(m[0], mode): pool.submit(run, args, m, mode) for _, m, mode in jobs}
        results = {key: f.result() for key, f in futures.items()}

    header = ["member"] + [f"{m} {c}" for m in modes for c in ("ATE m", "tracked")]
    header += [f"{m} params" for m in modes[1:]]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    ratios = {m: {"real": [], "synthetic": []} for m in modes[1:]}
    worse_strict = {m: [] for m in modes[1:]}
    worse_tolerant = {m: [] for m in modes[1:]}
    for kind, member in members:
        name = member[0]
        cells = [name]
        for mode in modes:
            r = results[(name, mode)]
            if "error" in r:
                cells += ["ERROR " + r["error"][:60], ""]
            else:
                ate = fmt(r["ate_m"], 4)
                if kind == "synthetic" and r.get("ate_percent") is not None:
                    ate += f" ({r['ate_percent']:.2f} %)"
                cells += [ate, fmt(r["tracked"], 3)]
        base = results[(name, "fixed")]
        for mode in modes[1:]:
            r = results[(name, mode)]
            cells.append(params(r) if "error" not in r else "")
            if "error" not in r and "error" not in base and base.get("ate_m") and r.get("ate_m"):
                ratios[mode][kind].append(r["ate_m"] / base["ate_m"])
            if worse(base, r, tolerant=False):
                worse_strict[mode].append(name)
            if worse(base, r, tolerant=True):
                worse_tolerant[mode].append(name)
        print("| " + " | ".join(cells) + " |")

    print()
    for mode in modes[1:]:
        for kind in ("real", "synthetic"):
            v = ratios[mode][kind]
            if v:
                print(f"{mode} / fixed ATE ratio, {kind} ({len(v)} runs): min {min(v):.3f}, "
                      f"median {statistics.median(v):.3f}, max {max(v):.3f}")
        print(f"{mode}: worse than fixed (strictly) on {len(worse_strict[mode])} of "
              f"{len(members)}: {', '.join(worse_strict[mode]) or '-'}")
        print(f"{mode}: worse than fixed (ATE > {ATE_TOLERANCE:.2f} x or tracked < "
              f"fixed - {TRACKED_TOLERANCE}) on {len(worse_tolerant[mode])} of {len(members)}: "
              f"{', '.join(worse_tolerant[mode]) or '-'}")
        verdict = "not worse anywhere" if not worse_tolerant[mode] else "worse somewhere"
        print(f"{mode}: {verdict} -> default stays "
              f"{'fixed' if worse_tolerant[mode] else 'fixed (could be ' + mode + ')'}")
    with open(os.path.join(args.out_root, "results.json"), "w") as f:
        json.dump({"modes": modes, "results": {f"{k[0]}|{k[1]}": v
                                               for k, v in results.items()}}, f, indent=1)


if __name__ == "__main__":
    main()
