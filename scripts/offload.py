#!/usr/bin/env python3
"""Frame-offload baseline sweep (issue 27 item 3): SLAM on frames that went through the DCT codec
or JPEG, against the codec's setting and the bytes per frame.

    cargo build --release --bin mobile
    python3 scripts/offload.py [--data ../shared/datasets] [--out target/offload]
                               [--clips kitti07,icl] [--dct 5,10,25,...] [--jpeg 1,5,10,...]

Runs `mobile run SPEC --offload-frames dct:Q|jpeg:QUALITY` for every setting (and once without
offload), reads each run's report.json, prints a markdown table (tracked fraction, ATE, bytes per
frame, PSNR) and writes OUT/offload.json and OUT/offload.svg (tracked fraction and ATE against
Q / quality and against bytes per frame). Only the Python standard library is used (the plot is
plain SVG). Runs are deterministic (sequential local mapping), so one run per setting.
"""

import argparse
import json
import math
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CLIPS = {
    "kitti07": ("kitti:{data}/kitti-07-first160/sequences/07", ["--features", "2000"]),
    "kitti06": ("kitti:{data}/kitti-06-first51/sequences/06", ["--features", "2000"]),
    "icl": ("tum:{data}/icl-nuim-livingroom-kt3-noisy-first200", ["--features", "1000"]),
}


def run(mobile, spec, extra, codec, out):
    os.makedirs(out, exist_ok=True)
    cmd = [mobile, "run", spec, *extra, "--out", out, "--record", "off", "--quiet"]
    if codec:
        cmd += ["--offload-frames", codec]
    log = open(os.path.join(out, "log.txt"), "w")
    result = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT)
    if result.returncode != 0:
        print(f"FAILED ({result.returncode}): {' '.join(cmd)} (see {out}/log.txt)", file=sys.stderr)
        return None
    with open(os.path.join(out, "report.json")) as f:
        report = json.load(f)
    offload = report.get("offload") or {}
    return {
        "codec": codec or "none",
        "tracked_fraction": report.get("tracked_fraction"),
        "ate_rmse_m": report.get("ate_rmse_m"),
        "keyframes": report.get("keyframes"),
        "bytes_per_frame": (offload.get("bytes_per_frame") or {}).get("mean"),
        "fraction_of_raw": offload.get("fraction_of_raw"),
        "psnr_db": offload.get("psnr_db_mean"),
        "encode_ms": offload.get("encode_ms_mean"),
        "decode_ms": offload.get("decode_ms_mean"),
    }


def fmt(v, digits=3):
    return "n/a" if v is None else f"{v:.{digits}f}"


# ---- a small SVG line plot (no matplotlib on the build hosts) ----

COLOURS = {"dct": "#1f77b4", "jpeg": "#d62728"}


def panel(x0, y0, w, h, series, xlabel, ylabel, logx, baseline, logy=False):
    """series: {name: [(x, y)]}; returns SVG elements for one panel at (x0, y0)."""
    series = {k: [p for p in pts if p[1] is not None and (not logy or p[1] > 0)] for k, pts in series.items()}
    points = [p for pts in series.values() for p in pts]
    if not points:
        return []
    ty = (lambda y: math.log10(y)) if logy else (lambda y: y)
    xs = [math.log10(p[0]) if logx else p[0] for p in points]
    ys = [ty(p[1]) for p in points] + ([ty(baseline)] if baseline else [])
    xmin, xmax = min(xs), max(xs)
    if logy:
        ymin, ymax = min(ys) - 0.1, max(ys) + 0.1
    else:
        ymin, ymax = min(0.0, min(ys)), max(ys) * 1.1 or 1.0
    if xmax == xmin:
        xmax = xmin + 1
    sx = lambda x: x0 + 50 + (((math.log10(x) if logx else x) - xmin) / (xmax - xmin)) * (w - 70)
    sy = lambda y: y0 + h - 40 - (ty(y) - ymin) / (ymax - ymin) * (h - 60)
    out = [f'<rect x="{x0 + 50}" y="{y0 + 20}" width="{w - 70}" height="{h - 60}" fill="none" stroke="#888"/>']
    for i in range(5):
        yv = ymin + (ymax - ymin) * i / 4
        ypix = y0 + h - 40 - (yv - ymin) / (ymax - ymin) * (h - 60)
        ylab = 10 ** yv if logy else yv
        out.append(f'<text x="{x0 + 45}" y="{ypix + 4:.1f}" font-size="10" text-anchor="end">{ylab:.3g}</text>')
        xv = xmin + (xmax - xmin) * i / 4
        label = 10 ** xv if logx else xv
        xpix = x0 + 50 + (xv - xmin) / (xmax - xmin) * (w - 70)
        out.append(f'<text x="{xpix:.1f}" y="{y0 + h - 25}" font-size="10" text-anchor="middle">{label:.3g}</text>')
    out.append(f'<text x="{x0 + w / 2}" y="{y0 + h - 8}" font-size="11" text-anchor="middle">{xlabel}</text>')
    out.append(f'<text x="{x0 + 12}" y="{y0 + h / 2}" font-size="11" text-anchor="middle" '
               f'transform="rotate(-90 {x0 + 12} {y0 + h / 2})">{ylabel}</text>')
    if baseline is not None:
        out.append(f'<line x1="{x0 + 50}" x2="{x0 + w - 20}" y1="{sy(baseline):.1f}" y2="{sy(baseline):.1f}" '
                   f'stroke="#2ca02c" stroke-dasharray="4 3"/>')
    for name, pts in series.items():
        pts = sorted(pts)
        colour = COLOURS.get(name.split()[0], "#000")
        if len(pts) > 1:
            path = " ".join(f"{sx(x):.1f},{sy(y):.1f}" for x, y in pts)
            out.append(f'<polyline points="{path}" fill="none" stroke="{colour}"/>')
        for x, y in pts:
            out.append(f'<circle cx="{sx(x):.1f}" cy="{sy(y):.1f}" r="3" fill="{colour}"/>')
    return out


def plot(path, results):
    clips = list(results)
    w, h = 330, 240
    parts = []
    for row, clip in enumerate(clips):
        rows = results[clip]
        base = next((r for r in rows if r["codec"] == "none"), None)
        by_codec = {"dct": [r for r in rows if r["codec"].startswith("dct:")],
                    "jpeg": [r for r in rows if r["codec"].startswith("jpeg:")]}
        setting = lambda r: float(r["codec"].split(":")[1])
        y0 = 30 + row * h
        parts.append(f'<text x="10" y="{y0 + 12}" font-size="13" font-weight="bold">{clip} '
                     f'(blue: DCT codec, red: JPEG; dashed green: no offload)</text>')
        for col, (metric, label, logy) in enumerate([("tracked_fraction", "tracked fraction", False),
                                                     ("ate_rmse_m", "ATE m (log)", True)]):
            bl = base[metric] if base else None
            parts += panel(col * w, y0, w, h,
                           {k: [(setting(r), r[metric]) for r in v] for k, v in by_codec.items()},
                           "DCT Q / JPEG quality", label, False, bl, logy)
            parts += panel((col + 2) * w, y0, w, h,
                           {k: [(r["bytes_per_frame"], r[metric]) for r in v if r["bytes_per_frame"]]
                            for k, v in by_codec.items()},
                           "bytes per frame (log)", label, True, bl, logy)
    height = 40 + len(clips) * h
    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{4 * w}" height="{height}" '
           f'font-family="sans-serif"><rect width="100%" height="100%" fill="white"/>', *parts, "</svg>"]
    with open(path, "w") as f:
        f.write("\n".join(svg))


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "--replot":
        # Redraw OUT/offload.svg from OUT/offload.json without running anything.
        with open(os.path.join(sys.argv[2], "offload.json")) as f:
            plot(os.path.join(sys.argv[2], "offload.svg"), json.load(f))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=os.environ.get(
        "EDGESLAM2_DATA", os.path.join(ROOT, "..", "shared", "datasets")))
    parser.add_argument("--out", default=os.path.join(ROOT, "target", "offload"))
    parser.add_argument("--clips", default="kitti07,icl")
    parser.add_argument("--dct", default="5,10,25,50,100,125,150,200,300")
    parser.add_argument("--jpeg", default="1,5,10,25,50,75,90")
    parser.add_argument("--mobile", default=os.path.join(ROOT, "target", "release", "mobile"))
    args = parser.parse_args()
    if not os.path.isdir(args.data):
        sys.exit(f"no datasets at {args.data}")
    codecs = [None] + [f"dct:{q}" for q in args.dct.split(",")] + [f"jpeg:{q}" for q in args.jpeg.split(",")]
    results = {}
    for clip in args.clips.split(","):
        spec, extra = CLIPS[clip]
        spec = spec.format(data=os.path.abspath(args.data))
        rows = []
        for codec in codecs:
            name = (codec or "none").replace(":", "-")
            r = run(args.mobile, spec, extra, codec, os.path.join(args.out, clip, name))
            if r:
                rows.append(r)
                print(f"{clip} {r['codec']}: tracked {fmt(r['tracked_fraction'])}, ATE {fmt(r['ate_rmse_m'], 4)} m, "
                      f"{fmt(r['bytes_per_frame'], 0)} B/frame", file=sys.stderr, flush=True)
        results[clip] = rows
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "offload.json"), "w") as f:
        json.dump(results, f, indent=1)
    plot(os.path.join(args.out, "offload.svg"), results)
    for clip, rows in results.items():
        print(f"\n{clip}\n")
        print("| codec | bytes/frame | of raw | PSNR dB | tracked | ATE m | keyframes | encode / decode ms |")
        print("|---|---|---|---|---|---|---|---|")
        for r in rows:
            raw = "" if r["fraction_of_raw"] is None else f"{100 * r['fraction_of_raw']:.2f} %"
            print(f"| {r['codec']} | {fmt(r['bytes_per_frame'], 0)} | {raw} | {fmt(r['psnr_db'], 2)} | "
                  f"{100 * r['tracked_fraction']:.1f} % | {fmt(r['ate_rmse_m'], 4)} | {r['keyframes']} | "
                  f"{fmt(r['encode_ms'], 1)} / {fmt(r['decode_ms'], 1)} |")
    print(f"\nplot: {os.path.join(args.out, 'offload.svg')}")


if __name__ == "__main__":
    main()
