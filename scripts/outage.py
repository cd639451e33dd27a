#!/usr/bin/env python3
"""The edge down mid-run: a reference run of the mobile against an `edge` process, then the same
run with the edge killed (SIGKILL) OUTAGE_AT seconds in and started again OUTAGE seconds later on
the same state directory; compares the two edges' final maps of the agent (`edge diff`) and
prints what the device did meanwhile (tracked fraction, tracking latency, messages resent, peak
bytes held for resending).

    cargo build --release --bin mobile --bin edge
    python3 scripts/outage.py [--sequence synthetic:warehouse-loop?laps=5] [--outage-at 15]
                              [--outage 60] [--link wifi] [--out target/outage]
                              [-- more mobile run arguments]

Loop closing is off in both runs (`--loop-closing off`), so that the device's map does not
depend on when the edge answers: the two maps can then be compared id for id. Writes
OUT/outage.json and each run's outputs under OUT/<reference|outage>/.
"""

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_edge(edge, port, state, log):
    return subprocess.Popen(
        [edge, "--listen", f"tcp/127.0.0.1:{port}", "--state-dir", state, "--stats-every", "0"],
        stdout=log,
        stderr=subprocess.STDOUT,
    )


def stop_edge(proc):
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise SystemExit("edge did not stop within 60 s of SIGTERM")
    if proc.returncode != 0:
        raise SystemExit(f"edge exited with status {proc.returncode}")


def run(args, name, outage):
    out = os.path.join(args.out, name)
    state = os.path.join(out, "edge-state")
    os.makedirs(state, exist_ok=True)
    for f in os.listdir(state):
        os.remove(os.path.join(state, f))
    port = free_port()
    edge_log = open(os.path.join(out, "edge.log"), "w")
    edge = start_edge(args.edge, port, state, edge_log)
    time.sleep(1.0)
    cmd = [
        args.mobile, "run", args.sequence, "--edge", f"tcp/127.0.0.1:{port}", "--sync", "event",
        "--link", args.link, "--loop-closing", "off", "--record", "off", "--quiet", "--out", out,
    ] + args.extra
    print(f"[{name}] {' '.join(cmd)}", flush=True)
    started = time.monotonic()
    mobile = subprocess.Popen(cmd, stdout=open(os.path.join(out, "mobile.log"), "w"),
                              stderr=subprocess.STDOUT)
    timeline = []
    if outage:
        while time.monotonic() - started < args.outage_at:
            if mobile.poll() is not None:
                raise SystemExit(f"[{name}] the run ended before the outage; use a longer sequence")
            time.sleep(0.1)
        edge.kill()
        edge.wait()
        down_at = time.monotonic() - started
        print(f"[{name}] edge killed at {down_at:.1f} s", flush=True)
        while time.monotonic() - started < down_at + args.outage:
            if mobile.poll() is not None:
                print(f"[{name}] the run ended during the outage", flush=True)
                break
            elapsed = time.monotonic() - started
            if int(elapsed) % 10 == 0:
                print(f"[{name}]   edge down, {elapsed - down_at:.0f} s of {args.outage:.0f}",
                      flush=True)
                time.sleep(1.0)
            time.sleep(0.1)
        edge = start_edge(args.edge, port, state, edge_log)
        up_at = time.monotonic() - started
        print(f"[{name}] edge started again at {up_at:.1f} s", flush=True)
        timeline = [down_at, up_at]
    status = mobile.wait()
    elapsed = time.monotonic() - started
    stop_edge(edge)
    if status != 0:
        raise SystemExit(f"[{name}] mobile exited with status {status}; see {out}/mobile.log")
    with open(os.path.join(out, "report.json")) as f:
        report = json.load(f)
    maps = sorted(f for f in os.listdir(state) if f.endswith(".es2m"))
    print(f"[{name}] done in {elapsed:.0f} s; edge maps {maps}", flush=True)
    return {"out": out, "state": state, "report": report, "maps": maps, "outage_s": timeline,
            "elapsed_s": elapsed}


def summary(r):
    rep = r["report"]
    sync = rep.get("sync", {})
    lat = rep.get("latency_ms", rep.get("tracking_latency_ms", {}))
    return {
        "tracked": rep.get("tracked_fraction"),
        "ate_m": rep.get("ate_rmse_m"),
        "p50_ms": lat.get("p50"),
        "p99_ms": lat.get("p99"),
        "max_ms": lat.get("max"),
        "bytes_up": sync.get("bytes_up"),
        "messages_resent": sync.get("messages_resent"),
        "dropped_from_queue": sync.get("dropped_from_queue"),
        "peak_queue_bytes": sync.get("peak_queue_bytes"),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequence", default="synthetic:warehouse-loop?laps=5")
    parser.add_argument("--outage-at", type=float, default=15.0)
    parser.add_argument("--outage", type=float, default=60.0)
    parser.add_argument("--link", default="wifi")
    parser.add_argument("--out", default=os.path.join(ROOT, "target", "outage"))
    parser.add_argument("--mobile", default=os.path.join(ROOT, "target", "release", "mobile"))
    parser.add_argument("--edge", default=os.path.join(ROOT, "target", "release", "edge"))
    parser.add_argument("extra", nargs="*", help="more `mobile run` arguments (after --)")
    args = parser.parse_args()
    for exe in (args.mobile, args.edge):
        if not os.path.exists(exe):
            raise SystemExit(f"{exe} not found: cargo build --release --bin mobile --bin edge")
    os.makedirs(args.out, exist_ok=True)

    reference = run(args, "reference", outage=False)
    disturbed = run(args, "outage", outage=True)
    if reference["maps"] != disturbed["maps"]:
        print(f"different maps stored: {reference['maps']} vs {disturbed['maps']}")
    comparisons = {}
    for m in sorted(set(reference["maps"]) & set(disturbed["maps"])):
        p = subprocess.run(
            [args.edge, "diff", os.path.join(reference["state"], m),
             os.path.join(disturbed["state"], m)],
            capture_output=True, text=True)
        if p.returncode not in (0, 1):
            raise SystemExit(f"edge diff failed: {p.stderr}")
        comparisons[m] = json.loads(p.stdout)
        comparisons[m]["same_ids"] = p.returncode == 0

    rows = [("reference", reference), ("edge down", disturbed)]
    print()
    print(f"{args.sequence}, link {args.link}; edge down for {args.outage:.0f} s from "
          f"{args.outage_at:.0f} s into the run")
    print()
    print("| run | tracked | ATE m | p50 / p99 / max ms | up bytes | resent | dropped | "
          "peak held for resending |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows:
        s = summary(r)
        tracked = "n/a" if s["tracked"] is None else f"{100 * s['tracked']:.1f} %"
        ate = "n/a" if s["ate_m"] is None else f"{s['ate_m']:.4f}"
        lat = " / ".join("n/a" if v is None else f"{v:.1f}"
                         for v in (s["p50_ms"], s["p99_ms"], s["max_ms"]))
        print(f"| {name} | {tracked} | {ate} | {lat} | "
              f"{s['bytes_up']} | {s['messages_resent']} | {s['dropped_from_queue']} | "
              f"{s['peak_queue_bytes']} B |")
    print()
    for m, c in comparisons.items():
        print(f"{m}: keyframes {c['keyframes'][0]} / {c['keyframes'][1]}, points "
              f"{c['points'][0]} / {c['points'][1]}, same ids and observations: "
              f"{'yes' if c['same_ids'] else 'NO'}; largest differences: keyframe centre "
              f"{c['max_keyframe_centre_difference']:.2e}, rotation "
              f"{c['max_keyframe_rotation_difference_deg']:.2e} deg, point "
              f"{c['max_point_difference']:.2e} (map units)")
    result = {
        "sequence": args.sequence, "link": args.link, "outage_at_s": args.outage_at,
        "outage_s": args.outage,
        "runs": {name: {**summary(r), "outage_window_s": r["outage_s"]} for name, r in rows},
        "maps": comparisons,
    }
    with open(os.path.join(args.out, "outage.json"), "w") as f:
        json.dump(result, f, indent=2)
    ok = comparisons and all(c["same_ids"] for c in comparisons.values())
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
