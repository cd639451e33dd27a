#!/usr/bin/env python3
"""Loop closing across the tiers, with and without: each sequence run twice as
`mobile run SPEC --edge spawn --sync event` (loop closing on) and with `--loop-closing off`
(the baseline, same build), one run each.

    cargo build --release --bin mobile --bin edge
    python3 scripts/loops.py [--sequences synthetic:warehouse-figure8,...] [--out target/loops]
                             [--link wifi] [-- more mobile run arguments]

Prints a markdown table: ATE online / refined (Sim3-aligned RMSE) off and on, their ratio,
tracked fraction, loop candidates (device), verified / rejected / corrected (edge), verify and
correct times, and tracking latency p99 over the 30 frames around each swap of a corrected
map against the same frames of the baseline run. Writes OUT/loops.json and each run's outputs
under OUT/<sequence>/<on|off>/.
"""

import argparse
import csv
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT = "synthetic:warehouse-figure8,synthetic:warehouse-loop?laps=3,synthetic:warehouse-drive"


def fmt(v, digits=4):
    return "n/a" if v is None else f"{v:.{digits}f}"


def latencies(out):
    """frame index -> tracking ms from frames.csv."""
    path = os.path.join(out, "frames.csv")
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        rows = list(csv.DictReader(f))
    key = "total_ms"
    out_ = {}
    for r in rows:
        try:
            out_[int(r["frame"])] = float(r[key])
        except (KeyError, ValueError):
            continue
    return out_


def p99(values):
    if not values:
        return None
    v = sorted(values)
    rank = 0.99 * (len(v) - 1)
    lo = int(rank)
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (v[hi] - v[lo]) * (rank - lo)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", default=DEFAULT)
    parser.add_argument("--link", default="wifi")
    parser.add_argument("--out", default=os.path.join(ROOT, "target", "loops"))
    parser.add_argument("--mobile", default=os.path.join(ROOT, "target", "release", "mobile"))
    parser.add_argument("extra", nargs="*", help="more `mobile run` arguments (after --)")
    args = parser.parse_args()
    for exe in ("mobile", "edge"):
        path = os.path.join(os.path.dirname(args.mobile), exe)
        if not os.path.exists(path):
            sys.exit(f"{path} is missing: cargo build --release --bin mobile --bin edge")
    results = {}
    for spec in args.sequences.split(","):
        name = spec.split(":", 1)[-1].replace("?", "_").replace("=", "")
        runs = {}
        for mode in ("off", "on"):
            out = os.path.join(args.out, name, mode)
            os.makedirs(out, exist_ok=True)
            cmd = [args.mobile, "run", spec, "--edge", "spawn", "--sync", "event",
                   "--link", args.link, "--loop-closing", mode, "--record", "off",
                   "--quiet", "--out", out] + args.extra
            print(f"[{spec} loop closing {mode}] {' '.join(cmd)}", file=sys.stderr, flush=True)
            proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            with open(os.path.join(out, "stderr.log"), "w") as f:
                f.write(proc.stderr)
            if proc.returncode != 0:
                print(proc.stderr[-2000:], file=sys.stderr)
                sys.exit(f"{spec} ({mode}) failed with status {proc.returncode}")
            with open(os.path.join(out, "report.json")) as f:
                runs[mode] = (json.load(f), latencies(out))
        (off, off_lat), (on, on_lat) = runs["off"], runs["on"]
        loops = on.get("loops", {})
        swaps = []
        for s in loops.get("swaps", []):
            frame = s["frame"]
            window = [i for i in on_lat if abs(i - frame) <= 15]
            swaps.append({
                "frame": frame,
                "p99_on_ms": p99([on_lat[i] for i in window]),
                "p99_off_ms": p99([off_lat[i] for i in window if i in off_lat]),
            })
        row = {
            "spec": spec,
            "ate_online_off": off.get("ate_online_rmse_m"),
            "ate_online_on": on.get("ate_online_rmse_m"),
            "ate_refined_off": off.get("ate_rmse_m"),
            "ate_refined_on": on.get("ate_rmse_m"),
            "tracked_off": off.get("tracked_fraction"),
            "tracked_on": on.get("tracked_fraction"),
            "path_m": on.get("path_length_m"),
            "loops": loops,
            "swaps": swaps,
            "bytes_up_on": on.get("sync", {}).get("bytes_up"),
            "bytes_up_off": off.get("sync", {}).get("bytes_up"),
            "bytes_down_on": on.get("sync", {}).get("bytes_down"),
        }
        results[spec] = row
    with open(os.path.join(args.out, "loops.json"), "w") as f:
        json.dump(results, f, indent=2)
    print(f"`mobile run SPEC --edge spawn --sync event --link {args.link} [--loop-closing off]`"
          " (one run each)")
    print("| sequence | ATE refined off → on m | ratio | ATE online off → on m | tracked off / on "
          "| hints raised (screened out on the device) | verified / rejected / corrected | verify / correct p50 ms "
          "| p99 around swaps on / off ms | up MB off / on |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for spec, r in results.items():
        loops = r["loops"]
        ratio = (r["ate_refined_on"] / r["ate_refined_off"]
                 if r["ate_refined_on"] is not None and r["ate_refined_off"] else None)
        swaps = ", ".join(f"{fmt(s['p99_on_ms'], 1)} / {fmt(s['p99_off_ms'], 1)}"
                          for s in r["swaps"]) or "—"
        vms = (loops.get("verify_ms") or {}).get("p50")
        cms = (loops.get("correct_ms") or {}).get("p50")
        mb = lambda b: "n/a" if b is None else f"{b / 1e6:.2f}"
        print(f"| {spec} | {fmt(r['ate_refined_off'])} → {fmt(r['ate_refined_on'])} "
              f"| {fmt(ratio, 2)} | {fmt(r['ate_online_off'])} → {fmt(r['ate_online_on'])} "
              f"| {fmt(r['tracked_off'], 3)} / {fmt(r['tracked_on'], 3)} "
              f"| {loops.get('events', 'n/a')} ({loops.get('screened_out_on_device', 'n/a')}) "
              f"| {loops.get('verified')} / {loops.get('rejected')} / {loops.get('corrected')} "
              f"| {fmt(vms, 1)} / {fmt(cms, 1)} | {swaps} "
              f"| {mb(r['bytes_up_off'])} / {mb(r['bytes_up_on'])} |")


if __name__ == "__main__":
    main()
