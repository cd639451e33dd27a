#!/usr/bin/env python3
"""Constrained-core study (issue 27 item 4): the mobile roles under CPU budgets that emulate a
smaller core, per functional block timings like the embedding survey's Table 3, and the lowest
budget that keeps 30 Hz tracking with at most 1 % late frames.

    cargo build --workspace --release --bins --tests
    python3 scripts/constrained.py                                  # warehouse-loop and ICL-NUIM
    python3 scripts/constrained.py --sequences kitti07 --budgets 1,0.5,0.3
    python3 scripts/constrained.py --plot target/constrained        # redraw the SVG only

Each sequence at each budget runs twice:

* `mobile run SPEC --processes --pacing realtime --cpu-budget B`: the design's layout, the
  tracker alone on core 0 and local mapping on core 1, each in a cgroup holding it to B of its
  core (the camera and control roles are not limited). Extraction, matching, pose estimation and
  pose optimisation come from its frames.csv, local BA from its mapping.csv (per step), the late
  frames from control_poses.csv: a frame is late when its pose was published more than
  --deadline-ms after the camera published the image, or never (dropped while the tracker was
  behind, or not posed).
* `mobile run SPEC --edge tcp/... --no-pace --cpu-budget B` (the in-process pipeline with sync
  and loop closing; an `edge` started by this script, outside the budget): loop detection (per
  keyframe) and sync (per frame) under the same budget. Not paced: its pacing follows the
  timestamps, and ICL-NUIM's TUM files count frames (1 s apart). This process runs tracking, local
  mapping, loop detection and sync on one thread, so it is the "everything on one small core"
  case; only those two blocks are taken from it.

Block times are wall-clock: under a budget a block takes longer because the core is slower,
which is what the study measures. Writes OUT/results.json and OUT/constrained.svg (median
per-block time against budget).
"""

import argparse
import csv
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# name, spec (under the data folder), ORB features (as scripts/tail.py and the README use)
SEQUENCES = {
    "warehouse": ("synthetic:warehouse-loop", "synthetic:warehouse-loop", None),
    "icl": ("ICL-NUIM kt3 (0-199)", "tum:{data}/icl-nuim-livingroom-kt3-noisy-first200", 1000),
    "kitti07": ("KITTI 07 (0-159)", "kitti:{data}/kitti-07-first160/sequences/07", 2000),
}

BLOCKS = ["extraction", "matching", "pose_estimation", "pose_optimisation", "local_ba",
          "loop_detection", "sync"]
BLOCK_LABELS = {
    "extraction": "ORB extraction (per frame)",
    "matching": "matching (per frame)",
    "pose_estimation": "pose estimation (per frame)",
    "pose_optimisation": "pose optimisation (per frame)",
    "local_ba": "local BA (per keyframe)",
    "loop_detection": "loop detection (per keyframe)",
    "sync": "sync (per frame)",
}


def percentile(values, q):
    v = sorted(values)
    if not v:
        return None
    i = min(len(v) - 1, max(0, int(round(q / 100 * (len(v) - 1)))))
    return v[i]


def summary(values):
    return {"p50": percentile(values, 50), "p95": percentile(values, 95), "count": len(values)}


def read_csv(path):
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(command, log):
    started = time.monotonic()
    with open(log, "w") as f:
        done = subprocess.run(command, stdout=f, stderr=subprocess.STDOUT)
    if done.returncode != 0:
        with open(log) as f:
            tail = f.read()[-3000:]
        raise RuntimeError(f"{' '.join(command)} failed ({done.returncode}):\n{tail}")
    return time.monotonic() - started


def processes_run(args, spec, features, budget, out):
    command = [args.mobile, "run", spec, "--processes", "--pacing", "realtime",
               "--isolation", "isolated", "--mavlink", "off", "--quiet", "--record", "off",
               "--instance", f"constrained{os.getpid()}", "--out", out]
    if budget is not None:
        command += ["--cpu-budget", str(budget)]
    if features:
        command += ["--features", str(features)]
    seconds = run(command, os.path.join(out + ".log"))
    with open(os.path.join(out, "report.json")) as f:
        report = json.load(f)
    frames = read_csv(os.path.join(out, "frames.csv"))
    posed = [r for r in frames if r["state"] != "" and "never arrived" not in r["note"]]
    blocks = {
        name: summary([float(r[f"{name}_ms"]) for r in posed])
        for name in ("extraction", "matching", "pose_estimation", "pose_optimisation")
    }
    blocks["local_ba"] = summary([float(r["ba_ms"]) for r in
                                  read_csv(os.path.join(out, "mapping.csv")) if r["keyframe"]])
    # Late against the frame period: by the pose's publication, or never posed.
    latency = {int(r["frame"]): float(r["latency_ms"])
               for r in read_csv(os.path.join(out, "control_poses.csv"))}
    n = report["frames"]
    late = [i for i in range(n) if latency.get(i, math.inf) > args.deadline_ms]
    # The frames before the map exists extract twice the features and run two-view attempts:
    # the late frames from the first tracked pose on say what steady tracking keeps up with.
    init = report.get("initialised_at_frame")
    late_after = [i for i in late if init is not None and i > init]
    mp = report.get("multiprocess") or {}
    budget_section = report.get("cpu_budget") or {}
    stat = (budget_section.get("tracker") or {}).get("cpu_stat") or {}
    return {
        "seconds": seconds,
        "blocks": blocks,
        "tracker_total_ms": summary([float(r["total_ms"]) for r in posed]),
        "end_to_end_ms": mp.get("latency_end_to_end_ms"),
        "tracked_fraction": report.get("tracked_fraction"),
        "ate_rmse_m": report.get("ate_rmse_m"),
        "frames": n,
        "late": len(late),
        "late_fraction": len(late) / max(n, 1),
        "initialised_at_frame": init,
        "late_after_init": len(late_after),
        "late_after_init_fraction": len(late_after) / max(n - (init or 0) - 1, 1),
        "not_posed": sum(1 for i in range(n) if i not in latency),
        "frames_not_received": mp.get("frames_not_received"),
        "late_at_tracker_deadline": (report.get("late_frames") or {}).get("count"),
        "tracker_deadline_ms": mp.get("deadline_ms"),
        "tracker_throttled_periods": stat.get("nr_throttled"),
        "tracker_periods": stat.get("nr_periods"),
        "cpu_budget": budget_section or None,
    }


class Edge:
    """The `edge` binary on a free loopback port, outside any budget."""

    def __init__(self, binary, log):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.state = tempfile.mkdtemp(prefix="constrained-edge-")
        self.log = open(log, "w")
        self.proc = subprocess.Popen([binary, "--listen", self.endpoint, "--state-dir", self.state,
                                      "--stats-every", "0"], stdout=self.log,
                                     stderr=subprocess.STDOUT)
        time.sleep(1.0)
        if self.proc.poll() is not None:
            raise RuntimeError(f"the edge exited at start (log {log})")

    def close(self):
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


def edge_run(args, spec, features, budget, out):
    edge = Edge(args.edge, out + ".edge.log")
    try:
        command = [args.mobile, "run", spec, "--edge", edge.endpoint, "--sync", "event",
                   "--link", "wifi", "--no-pace", "--quiet", "--record", "off", "--out", out]
        if budget is not None:
            command += ["--cpu-budget", str(budget)]
        if features:
            command += ["--features", str(features)]
        seconds = run(command, out + ".log")
    finally:
        edge.close()
    with open(os.path.join(out, "report.json")) as f:
        report = json.load(f)
    loops = report.get("loops") or {}
    sync = report.get("sync") or {}
    return {
        "seconds": seconds,
        "blocks": {"loop_detection": loops.get("detect_ms"), "sync": sync.get("sync_step_ms")},
        "tracked_fraction": report.get("tracked_fraction"),
        "ate_rmse_m": report.get("ate_rmse_m"),
    }


def fmt(v, digits=1):
    return "–" if v is None else f"{v:.{digits}f}"


def print_tables(results, deadline_ms, late_limit):
    for key, seq in results.items():
        budgets = list(seq["runs"])
        print(f"\n{seq['name']}: median / p95 ms per block at each CPU budget "
              f"(share of one core; 30 Hz, paced)\n")
        print("| block | " + " | ".join(budgets) + " |")
        print("|---|" + "---|" * len(budgets))
        for block in BLOCKS:
            cells = []
            for b in budgets:
                r = seq["runs"][b]
                source = r["edge"] if block in ("loop_detection", "sync") else r["processes"]
                s = (source or {}).get("blocks", {}).get(block) if source else None
                cells.append(f"{fmt(s.get('p50'))} / {fmt(s.get('p95'))}" if s else "–")
            print(f"| {BLOCK_LABELS[block]} | " + " | ".join(cells) + " |")
        rows = [
            ("tracker, whole frame", lambda r: (lambda s: f"{fmt(s['p50'])} / {fmt(s['p95'])}")(
                r["processes"]["tracker_total_ms"])),
            ("image → pose (end to end)", lambda r: (lambda e: f"{fmt(e['p50'])} / {fmt(e['p95'])}"
                                                     if e else "–")(r["processes"]["end_to_end_ms"])),
            (f"late frames (> {deadline_ms:g} ms or never)", lambda r: (
                f"{r['processes']['late']} of {r['processes']['frames']} "
                f"({100 * r['processes']['late_fraction']:.1f} %)")),
            ("late frames after initialisation", lambda r: (
                f"{r['processes']['late_after_init']} "
                f"({100 * r['processes']['late_after_init_fraction']:.1f} %, map from frame "
                f"{r['processes']['initialised_at_frame']})"
                if "late_after_init" in r["processes"] else "–")),
            ("tracked", lambda r: f"{100 * (r['processes']['tracked_fraction'] or 0):.1f} %"),
            ("ATE m (Sim3)", lambda r: fmt(r["processes"]["ate_rmse_m"], 4)),
            ("tracker periods throttled", lambda r: (
                f"{r['processes']['tracker_throttled_periods']} of {r['processes']['tracker_periods']}"
                if r["processes"]["tracker_periods"] else "–")),
            ("one-core pipeline: tracked / ATE m", lambda r: (
                f"{100 * (r['edge']['tracked_fraction'] or 0):.1f} % / {fmt(r['edge']['ate_rmse_m'], 4)}"
                if r.get("edge") else "–")),
        ]
        for label, cell in rows:
            print(f"| {label} | " + " | ".join(cell(seq["runs"][b]) for b in budgets) + " |")
        print(f"\nlowest budget keeping 30 Hz tracking (late ≤ {100 * late_limit:g} %, tracked "
              f"within 2 points of the largest budget): {seq.get('lowest') or lowest_budget(seq, late_limit) or 'none of those run'}")


def lowest_budget(seq, late_limit):
    runs = seq["runs"]
    numeric = sorted((float(b), b) for b in runs)
    if not numeric:
        return None
    reference = runs[numeric[-1][1]]["processes"]["tracked_fraction"] or 0
    ok = [b for v, b in numeric
          if runs[b]["processes"]["late_fraction"] <= late_limit
          and (runs[b]["processes"]["tracked_fraction"] or 0) >= reference - 0.02]
    # The lowest budget from which every larger one also keeps real time.
    lowest = None
    for v, b in reversed(numeric):
        if b in ok:
            lowest = b
        else:
            break
    return lowest


# ---- a small SVG line plot (no matplotlib on the build hosts) ----

COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2"]


def panel(x0, y0, w, h, title, series):
    """series: {block: [(budget, ms)]}; log-y panel of per-block median time against budget."""
    pts = [(x, y) for s in series.values() for x, y in s if y and y > 0]
    if not pts:
        return []
    xmin, xmax = min(p[0] for p in pts), max(p[0] for p in pts)
    ymin = math.log10(min(p[1] for p in pts)) - 0.1
    ymax = math.log10(max(p[1] for p in pts)) + 0.1
    if xmax == xmin:
        xmax = xmin + 1
    left, right, top, bottom = 55, 20, 30, 45
    sx = lambda x: x0 + left + (x - xmin) / (xmax - xmin) * (w - left - right)
    sy = lambda y: y0 + h - bottom - (math.log10(y) - ymin) / (ymax - ymin) * (h - top - bottom)
    out = [f'<text x="{x0 + left}" y="{y0 + 18}" font-size="13" font-weight="bold">{title}</text>',
           f'<rect x="{x0 + left}" y="{y0 + top}" width="{w - left - right}" '
           f'height="{h - top - bottom}" fill="none" stroke="#888"/>']
    for i in range(5):
        yv = 10 ** (ymin + (ymax - ymin) * i / 4)
        out.append(f'<text x="{x0 + left - 5}" y="{sy(yv) + 4:.1f}" font-size="10" '
                   f'text-anchor="end">{yv:.3g}</text>')
    for x in sorted({p[0] for p in pts}):
        out.append(f'<text x="{sx(x):.1f}" y="{y0 + h - bottom + 15}" font-size="10" '
                   f'text-anchor="middle">{x:g}</text>')
    out.append(f'<text x="{x0 + w / 2}" y="{y0 + h - 10}" font-size="11" text-anchor="middle">'
               f'CPU budget (share of one core)</text>')
    out.append(f'<text x="{x0 + 14}" y="{y0 + h / 2}" font-size="11" text-anchor="middle" '
               f'transform="rotate(-90 {x0 + 14} {y0 + h / 2})">median ms (log)</text>')
    # The 30 Hz frame period, where it is inside the panel.
    if 10 ** ymin < 33.3 < 10 ** ymax:
        out.append(f'<line x1="{x0 + left}" x2="{x0 + w - right}" y1="{sy(33.3):.1f}" '
                   f'y2="{sy(33.3):.1f}" stroke="#888" stroke-dasharray="4 3"/>')
    for i, (name, s) in enumerate(series.items()):
        s = sorted(p for p in s if p[1] and p[1] > 0)
        colour = COLOURS[i % len(COLOURS)]
        if len(s) > 1:
            out.append('<polyline points="' + " ".join(f"{sx(x):.1f},{sy(y):.1f}" for x, y in s)
                       + f'" fill="none" stroke="{colour}"/>')
        for x, y in s:
            out.append(f'<circle cx="{sx(x):.1f}" cy="{sy(y):.1f}" r="3" fill="{colour}"/>')
        out.append(f'<text x="{x0 + w + 5}" y="{y0 + top + 14 * i + 10}" font-size="11" '
                   f'fill="{colour}">{BLOCK_LABELS[name]}</text>')
    return out


def plot(path, results):
    w, h, legend = 420, 300, 200
    parts = []
    for row, seq in enumerate(results.values()):
        series = {}
        for b, r in seq["runs"].items():
            for block in BLOCKS:
                source = r.get("edge") if block in ("loop_detection", "sync") else r["processes"]
                s = ((source or {}).get("blocks") or {}).get(block)
                if s and s.get("p50") is not None:
                    series.setdefault(block, []).append((float(b), s["p50"]))
        parts += panel(0, row * h, w, h, seq["name"] + " (dashed: 33 ms)", series)
    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w + legend}" '
           f'height="{max(1, len(results)) * h}" font-family="sans-serif">'
           '<rect width="100%" height="100%" fill="white"/>', *parts, "</svg>"]
    with open(path, "w") as f:
        f.write("\n".join(svg))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", default="warehouse,icl",
                        help=f"comma-separated, of {', '.join(SEQUENCES)}")
    parser.add_argument("--budgets", default="1.0,0.5,0.3,0.2,0.15")
    parser.add_argument("--deadline-ms", type=float, default=1000 / 30,
                        help="a pose later than this after its image is late (30 Hz: 33.3)")
    parser.add_argument("--late-limit", type=float, default=0.01)
    parser.add_argument("--no-edge", action="store_true",
                        help="skip the in-process runs (loop detection and sync)")
    parser.add_argument("--data", default=os.environ.get(
        "EDGESLAM2_DATA", os.path.join(ROOT, "..", "shared", "datasets")))
    parser.add_argument("--mobile", default=os.path.join(ROOT, "target", "release", "mobile"))
    parser.add_argument("--edge", default=os.path.join(ROOT, "target", "release", "edge"))
    parser.add_argument("--out", default=os.path.join(ROOT, "target", "constrained"))
    parser.add_argument("--plot", metavar="DIR", help="redraw DIR/constrained.svg from "
                        "DIR/results.json and print the tables; runs nothing")
    args = parser.parse_args()

    if args.plot:
        with open(os.path.join(args.plot, "results.json")) as f:
            saved = json.load(f)
        print_tables(saved["results"], saved["deadline_ms"], saved["late_limit"])
        plot(os.path.join(args.plot, "constrained.svg"), saved["results"])
        return
    for binary in [args.mobile] + ([] if args.no_edge else [args.edge]):
        if not os.path.exists(binary):
            sys.exit(f"{binary} is missing: cargo build --workspace --release --bins --tests")
    budgets = [b.strip() for b in args.budgets.split(",") if b.strip()]
    os.makedirs(args.out, exist_ok=True)
    results = {}
    for key in args.sequences.split(","):
        name, spec, features = SEQUENCES[key]
        if "{data}" in spec:
            if not os.path.isdir(args.data):
                print(f"skipping {name}: no datasets folder at {args.data}", file=sys.stderr)
                continue
            spec = spec.format(data=os.path.abspath(args.data))
        seq = {"name": name, "spec": spec, "runs": {}}
        results[key] = seq
        for budget in budgets:
            out = os.path.join(args.out, key, f"budget-{budget}")
            os.makedirs(out, exist_ok=True)
            print(f"[{time.strftime('%H:%M:%S')}] {name} budget {budget}: processes ...",
                  file=sys.stderr, flush=True)
            p = processes_run(args, spec, features, budget, os.path.join(out, "processes"))
            print(f"    {p['seconds']:.0f} s: tracker p50 {fmt(p['tracker_total_ms']['p50'])} ms, "
                  f"late {p['late']} of {p['frames']}, tracked {100 * (p['tracked_fraction'] or 0):.1f} %, "
                  f"ATE {fmt(p['ate_rmse_m'], 4)} m", file=sys.stderr, flush=True)
            e = None
            if not args.no_edge:
                print(f"[{time.strftime('%H:%M:%S')}] {name} budget {budget}: in-process with "
                      f"edge ...", file=sys.stderr, flush=True)
                e = edge_run(args, spec, features, budget, os.path.join(out, "edge"))
                ld = e["blocks"]["loop_detection"] or {}
                sy = e["blocks"]["sync"] or {}
                print(f"    {e['seconds']:.0f} s: loop detection p50 {fmt(ld.get('p50'))} ms, "
                      f"sync p50 {fmt(sy.get('p50'), 2)} ms", file=sys.stderr, flush=True)
            seq["runs"][budget] = {"processes": p, "edge": e}
            with open(os.path.join(args.out, "results.json"), "w") as f:
                json.dump({"results": results, "deadline_ms": args.deadline_ms,
                           "late_limit": args.late_limit}, f, indent=2)
        seq["lowest"] = lowest_budget(seq, args.late_limit)
    with open(os.path.join(args.out, "results.json"), "w") as f:
        json.dump({"results": results, "deadline_ms": args.deadline_ms,
                   "late_limit": args.late_limit}, f, indent=2)
    print_tables(results, args.deadline_ms, args.late_limit)
    plot(os.path.join(args.out, "constrained.svg"), results)
    print(f"\nresults: {os.path.join(args.out, 'results.json')}, plot: "
          f"{os.path.join(args.out, 'constrained.svg')}")


if __name__ == "__main__":
    main()
