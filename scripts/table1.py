#!/usr/bin/env python3
"""Table I on one machine: every sync policy on the same sequences over the same emulated link,
mobile + edge (spawned on loopback) + link emulator, one run each.

    cargo build --release --bin mobile --bin edge
    python3 scripts/table1.py [--link wifi] [--data ../shared/datasets] [--out target/table1]
                              [--sequences warehouse,yard,kitti07] [--policies event,periodic,mapit,none]

Prints a markdown table (bandwidth up / down MB/s over the sequence's duration, ATE online and
refined, tracking latency p50 / p95 / p99, map update delay p50 / p95) and the ratios the issue
asks for; writes OUT/table1.json and each run's outputs (report.json, bandwidth.png, ...) under
OUT/<sequence>/<policy>/.
"""

import argparse
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SEQUENCES = {
    "warehouse": ("synthetic:warehouse-loop", []),
    "yard": ("synthetic:yard-loop", []),
    "kitti07": ("kitti:{data}/kitti-07-first160/sequences/07", ["--features", "2000"]),
}


def fmt(v, digits=3):
    return "n/a" if v is None else f"{v:.{digits}f}"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--link", default="wifi")
    parser.add_argument("--data", default=os.environ.get(
        "EDGESLAM2_DATA", os.path.join(ROOT, "..", "shared", "datasets")))
    parser.add_argument("--out", default=os.path.join(ROOT, "target", "table1"))
    parser.add_argument("--sequences", default="warehouse,yard,kitti07")
    parser.add_argument("--policies", default="event,periodic,mapit,none")
    parser.add_argument("--mobile", default=os.path.join(ROOT, "target", "release", "mobile"))
    parser.add_argument("extra", nargs="*", help="more `mobile run` arguments (after --)")
    args = parser.parse_args()
    for exe in ("mobile", "edge"):
        path = os.path.join(os.path.dirname(args.mobile), exe)
        if not os.path.exists(path):
            sys.exit(f"{path} is missing: cargo build --release --bin mobile --bin edge")

    results = {}
    print(f"`mobile run SPEC --edge spawn --sync POLICY --link {args.link}` (one run each)")
    print("| sequence | policy | up MB/s | down MB/s | ATE online / refined m | tracked "
          "| latency p50 / p95 / p99 ms | map update delay p50 / p95 ms | events loop/stable/new |")
    print("|---|---|---|---|---|---|---|---|---|")
    for key in args.sequences.split(","):
        spec, extra = SEQUENCES[key]
        if "{data}" in spec:
            if not os.path.isdir(args.data):
                print(f"(skipped {key}: no datasets folder at {args.data})")
                continue
            spec = spec.format(data=os.path.abspath(args.data))
        for policy in args.policies.split(","):
            out = os.path.join(args.out, key, policy)
            # Table I compares the sync policies alone (the baselines close no loops here):
            # loop closing off, the event policy's submaps trimmed as the paper's are.
            command = [args.mobile, "run", spec, *extra, "--edge", "spawn", "--sync", policy,
                       "--link", args.link, "--loop-closing", "off", "--quiet", "--out", out,
                       *args.extra]
            done = subprocess.run(command, capture_output=True, text=True)
            if done.returncode != 0:
                sys.exit(f"{' '.join(command)} failed:\n{done.stderr[-4000:]}")
            with open(os.path.join(out, "report.json")) as f:
                report = json.load(f)
            s = report["sync"]
            lat = report["latency_ms"]
            d = s["map_update_delay_ms"]
            row = {
                "spec": spec,
                "up": s["mb_per_s_up"], "down": s["mb_per_s_down"],
                "ate_online": report.get("ate_online_rmse_m"), "ate": report.get("ate_rmse_m"),
                "tracked": report["tracked_fraction"],
                "latency": [lat["p50"], lat["p95"], lat["p99"]],
                "delay": [d["p50"], d["p95"]],
                "events": s["events"],
                "resent": s["messages_resent"],
            }
            results.setdefault(key, {})[policy] = row
            e = s["events"]
            print(f"| {key} | {policy} | {fmt(row['up'], 4)} | {fmt(row['down'], 4)} "
                  f"| {fmt(row['ate_online'])} / {fmt(row['ate'])} | {100 * row['tracked']:.1f} % "
                  f"| {fmt(lat['p50'], 1)} / {fmt(lat['p95'], 1)} / {fmt(lat['p99'], 1)} "
                  f"| {fmt(d['p50'], 0)} / {fmt(d['p95'], 0)} "
                  f"| {e['loop']}/{e['stable']}/{e['new_map']} |", flush=True)
    print()
    for key, rows in results.items():
        total = {p: r["up"] + r["down"] for p, r in rows.items()}
        if "event" not in total:
            continue
        for other in ("periodic", "mapit", "none"):
            if other in total and total[other] > 0:
                print(f"{key}: event uses {100 * total['event'] / total[other]:.1f} % of "
                      f"{other}'s bandwidth (up + down)")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "table1.json"), "w") as f:
        json.dump({"link": args.link, "results": results}, f, indent=2)
    print(f"written {os.path.join(args.out, 'table1.json')}")


if __name__ == "__main__":
    main()
