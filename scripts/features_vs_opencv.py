#!/usr/bin/env python3
"""Our ORB features against OpenCV's, on the same images, in one run.

Prints medians and ratios for:
  1. extraction time, 1000 features, 8 levels, one thread (and ours on all cores), per image set;
  2. brute-force k=2 Hamming matching, 1000x1000 and 2000x2000;
  3. descriptor agreement on OpenCV's own keypoints (same positions, angles and octaves);
  4. match quality on consecutive real frames: the fraction of ratio-test matches whose Sampson
     error w.r.t. the ground-truth epipolar geometry is below 2 px.

Our side runs through `cargo run --release -p features --example bench_cli` (built first, or
$FEATURES_BENCH_CLI if set), OpenCV
in-process (`pip install opencv-python-headless numpy`). Data: $EDGESLAM2_DATA or
<repo>/../shared/datasets; sets that are missing are skipped with a message.

Usage: python3 scripts/features_vs_opencv.py [--frames N] [--repeat R] [--only extract,match,...]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
RATIO = 0.8  # Lowe's ratio, the same for both sides
SAMPSON_PX = 2.0  # the inlier threshold
N_FEATURES = 1000
OURS_FLAGS = []  # extra flags for our extractor (--ours)


def data_dir() -> Path:
    env = os.environ.get("EDGESLAM2_DATA")
    return Path(env) if env else REPO.parent / "shared" / "datasets"


def build_cli() -> Path:
    prebuilt = os.environ.get("FEATURES_BENCH_CLI")
    if prebuilt:  # a bench_cli built elsewhere (e.g. while the workspace is mid-edit)
        return Path(prebuilt)
    subprocess.run(
        ["cargo", "build", "--release", "-q", "-p", "features", "--example", "bench_cli"],
        cwd=REPO, check=True)
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return target / "release" / "examples" / "bench_cli"


def run_cli(cli: Path, *args) -> dict:
    out = subprocess.run([str(cli), *map(str, args)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout) if out.stdout.strip() else {}


# ---------------------------------------------------------------- image sets

def kitti_set(root: Path, seq: str, n: int):
    base = root / f"kitti-{seq}-first{ {'07': 160, '06': 51}[seq] }"
    img_dir = base / "sequences" / seq / "image_0"
    if not img_dir.is_dir():
        return None
    files = sorted(img_dir.glob("*.png"))[:n]
    calib = (base / "sequences" / seq / "calib.txt").read_text().splitlines()
    p0 = next(l for l in calib if l.startswith("P0:")).split()[1:]
    k = np.array(p0, dtype=float).reshape(3, 4)[:, :3]
    poses = np.loadtxt(base / "poses" / f"{seq}.txt").reshape(-1, 3, 4)
    world_from_cam = []
    for p in poses[:len(files)]:
        t = np.eye(4)
        t[:3, :] = p
        world_from_cam.append(t)
    return {"name": f"KITTI {seq} (1226x370)", "files": files, "K": k, "poses": world_from_cam}


def quat_to_matrix(qx, qy, qz, qw):
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
    ])


def icl_set(root: Path, n: int, tmp: Path):
    base = root / "icl-nuim-livingroom-kt3-noisy-first200"
    if not (base / "rgb").is_dir():
        return None
    gt = {}
    for line in (base / "groundtruth.txt").read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        v = [float(x) for x in line.split()]
        t = np.eye(4)
        t[:3, :3] = quat_to_matrix(*v[4:8])
        t[:3, 3] = v[1:4]
        gt[int(v[0])] = t
    files, poses = [], []
    # Frame 0 has no ground truth; the PNGs are RGB, converted once with OpenCV for both sides.
    for i in range(1, n + 1):
        img = cv2.imread(str(base / "rgb" / f"{i}.png"), cv2.IMREAD_COLOR)
        if img is None or i not in gt:
            break
        out = tmp / f"icl_{i}.pgm"
        cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        files.append(out)
        poses.append(gt[i])
    # ICL-NUIM's poses are for its own y-flipped camera (fy = -480): use that intrinsic matrix
    # with the poses as published (equivalent to fy = +480 with the flip conjugated in).
    k = np.array([[481.2, 0, 319.5], [0, -480.0, 239.5], [0, 0, 1]])
    return {"name": "ICL-NUIM kt3 noisy (640x480)", "files": files, "K": k, "poses": poses}


def synthetic_set(n: int, tmp: Path):
    """640x480 textured frames of a plane seen by a moving camera (numpy, deterministic)."""
    rng = np.random.default_rng(7)
    h, w = 480, 640
    texture = np.zeros((4 * h, 4 * w), np.float32)
    for _ in range(3000):
        x, y = rng.integers(0, 4 * w), rng.integers(0, 4 * h)
        r = int(rng.integers(3, 40))
        cv2.circle(texture, (int(x), int(y)), r, float(rng.uniform(0, 255)), -1)
    for _ in range(1500):
        x, y = rng.integers(0, 4 * w), rng.integers(0, 4 * h)
        cv2.rectangle(texture, (int(x), int(y)), (int(x + rng.integers(5, 60)), int(y + rng.integers(5, 60))),
                      float(rng.uniform(0, 255)), -1)
    texture = cv2.GaussianBlur(texture, (0, 0), 1.0)
    files = []
    for i in range(n):
        a = 0.02 * i
        hmat = np.array([[np.cos(a) * 1.6, -np.sin(a), 300 + 25 * i], [np.sin(a), 1.6 * np.cos(a), 200 + 10 * i],
                         [0.0001 * i, 0, 1]])
        frame = cv2.warpPerspective(texture, hmat, (w, h), flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR)
        frame = np.clip(frame + rng.normal(0, 2.0, frame.shape), 0, 255).astype(np.uint8)
        out = tmp / f"synth_{i}.pgm"
        cv2.imwrite(str(out), frame)
        files.append(out)
    return {"name": "synthetic (640x480)", "files": files, "K": None, "poses": None}


# ---------------------------------------------------------------- measurements

def median(v):
    return statistics.median(v) if v else float("nan")


def time_opencv_extract(images, repeat):
    orb = cv2.ORB_create(N_FEATURES)
    per_image = []
    for img in images:
        orb.detectAndCompute(img, None)
        ts = []
        for _ in range(repeat):
            t = time.perf_counter()
            orb.detectAndCompute(img, None)
            ts.append((time.perf_counter() - t) * 1e3)
        per_image.append(median(ts))
    return per_image


def bench_extraction(cli, sets, repeat, rounds):
    print(f"\n== Extraction: 1000 features, 8 levels, scale 1.2 (median over images x {rounds} alternating"
          " rounds of per-image medians; 'best' = ratio of the fastest rounds)")
    for s in sets:
        images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in s["files"]]
        cv_times, ours, ours_par = [], [], []
        cv_rounds, our_rounds = [], []
        # Alternating rounds, so that a burst of load elsewhere hits both sides.
        for _ in range(rounds):
            cv2.setNumThreads(1)
            c = time_opencv_extract(images, repeat)
            o = run_cli(cli, "extract", "--repeat", repeat, *OURS_FLAGS, *s["files"])["per_image_ms"]
            cv_times += c
            ours += o
            cv_rounds.append(median(c))
            our_rounds.append(median(o))
            ours_par += run_cli(cli, "extract", "--parallel", "--repeat", repeat, *OURS_FLAGS,
                                *s["files"])["per_image_ms"]
        cv_m, our_m, par_m = median(cv_times), median(ours), median(ours_par)
        best = min(our_rounds) / min(cv_rounds)
        print(f"{s['name']:>30}: cv2 {cv_m:6.2f} ms | ours 1 thread {our_m:6.2f} ms = {our_m / cv_m:4.2f}x"
              f" (best {best:4.2f}x; target <= 0.70x) | ours 2 threads (levels in parallel) {par_m:6.2f} ms"
              f" = {par_m / cv_m:4.2f}x")


def bench_matching(cli, sets, repeat, tmp):
    print("\n== Brute-force k=2 Hamming matching (one thread; real descriptors)")
    s = sets[0]
    img_a = cv2.imread(str(s["files"][0]), cv2.IMREAD_GRAYSCALE)
    img_b = cv2.imread(str(s["files"][1]), cv2.IMREAD_GRAYSCALE)
    for n in (1000, 2000):
        orb = cv2.ORB_create(n, fastThreshold=5)
        da = orb.detectAndCompute(img_a, None)[1][:n]
        db = orb.detectAndCompute(img_b, None)[1][:n]
        fa, fb = tmp / f"a{n}.desc", tmp / f"b{n}.desc"
        da.tofile(fa)
        db.tofile(fb)
        cv2.setNumThreads(1)
        bf = cv2.BFMatcher(cv2.NORM_HAMMING)
        cv_ts = []
        for _ in range(repeat):
            t = time.perf_counter()
            bf.knnMatch(da, db, k=2)
            cv_ts.append((time.perf_counter() - t) * 1e3)
        ours = run_cli(cli, "knn", "--repeat", repeat, fa, fb)["median_ms"]
        ours_par = run_cli(cli, "knn", "--parallel", "--repeat", repeat, fa, fb)["median_ms"]
        cv_m = median(cv_ts)
        print(f"{len(da)}x{len(db)}: cv2 knnMatch {cv_m:6.2f} ms | ours {ours:6.2f} ms = {ours / cv_m:4.2f}x"
              f" (target <= 0.50x) | ours all cores {ours_par:6.2f} ms")


def bench_descriptor_agreement(cli, sets, tmp):
    print("\n== Descriptor agreement on OpenCV's keypoints (same position, angle, octave)")
    for s in sets:
        orb = cv2.ORB_create(N_FEATURES)
        agree, count = [], 0
        for i, f in enumerate(s["files"][:10]):
            img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            kps, desc = orb.detectAndCompute(img, None)
            if desc is None:
                continue
            rows = np.array([[k.pt[0], k.pt[1], k.size, k.angle, k.octave] for k in kps], np.float32)
            kp_file, out = tmp / f"kp{i}.f32", tmp / f"ours{i}.bin"
            rows.tofile(kp_file)
            subprocess.run([str(cli), "describe", str(f), str(kp_file), str(out)], check=True)
            ours = np.fromfile(out, np.uint8).reshape(-1, 33)
            valid = ours[:, 0] == 1
            diff = np.unpackbits(ours[valid, 1:] ^ desc[valid], axis=1).sum(axis=1)
            agree.extend(1.0 - diff / 256.0)
            count += int(valid.sum())
        print(f"{s['name']:>30}: {100 * np.mean(agree):6.2f} % of bits agree over {count} keypoints"
              f" (target >= 97 %); identical descriptors: {100 * np.mean(np.array(agree) == 1.0):5.1f} %")


def fundamental(k, world_from_a, world_from_b):
    b_from_a = np.linalg.inv(world_from_b) @ world_from_a
    r, t = b_from_a[:3, :3], b_from_a[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    kinv = np.linalg.inv(k)
    return kinv.T @ (tx @ r) @ kinv


def sampson(f, pa, pb):
    xa = np.c_[pa, np.ones(len(pa))]
    xb = np.c_[pb, np.ones(len(pb))]
    fxa = xa @ f.T
    ftxb = xb @ f
    num = np.sum(xb * fxa, axis=1)
    den = fxa[:, 0] ** 2 + fxa[:, 1] ** 2 + ftxb[:, 0] ** 2 + ftxb[:, 1] ** 2
    return np.abs(num) / np.sqrt(den)


def bench_match_quality(cli, sets, tmp, pairs):
    print(f"\n== Match quality: ratio-test ({RATIO}) matches with Sampson error < {SAMPSON_PX} px"
          " under ground-truth epipolar geometry, consecutive frames")
    for s in sets:
        if s["poses"] is None:
            continue
        n_pairs = min(pairs, len(s["files"]) - 1)
        cv_counts = []
        cv_in, cv_all = 0, 0
        orb = cv2.ORB_create(N_FEATURES)
        bf = cv2.BFMatcher(cv2.NORM_HAMMING)
        feats = []
        for f in s["files"][:n_pairs + 1]:
            kps, desc = orb.detectAndCompute(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), None)
            feats.append((np.array([k.pt for k in kps]), desc))
            cv_counts.append(len(kps))
        for i in range(n_pairs):
            (pa, da), (pb, db) = feats[i], feats[i + 1]
            good = [m[0] for m in bf.knnMatch(da, db, k=2) if len(m) == 2 and m[0].distance < RATIO * m[1].distance]
            fm = fundamental(s["K"], s["poses"][i], s["poses"][i + 1])
            e = sampson(fm, pa[[m.queryIdx for m in good]], pb[[m.trainIdx for m in good]])
            cv_in += int((e < SAMPSON_PX).sum())
            cv_all += len(good)
        # Ours at OpenCV's mean feature count on this set, so that both sides have as many.
        n_ours = int(round(np.mean(cv_counts)))
        out_dir = tmp / ("ours_" + str(abs(hash(s["name"]))))
        res = run_cli(cli, "extract", "--repeat", 1, "--features", n_ours, *OURS_FLAGS, "--out", out_dir,
                      *s["files"][:n_pairs + 1])
        our_in, our_all = 0, 0
        for i in range(n_pairs):
            pa = np.fromfile(out_dir / f"{i}.kp", np.float32).reshape(-1, 6)[:, :2]
            pb = np.fromfile(out_dir / f"{i + 1}.kp", np.float32).reshape(-1, 6)[:, :2]
            mfile = tmp / "m.bin"
            subprocess.run([str(cli), "match", "--ratio", str(RATIO), str(out_dir / f"{i}.desc"),
                            str(out_dir / f"{i + 1}.desc"), str(mfile)], check=True)
            m = np.fromfile(mfile, np.uint32).reshape(-1, 2)
            fm = fundamental(s["K"], s["poses"][i], s["poses"][i + 1])
            e = sampson(fm, pa[m[:, 0]], pb[m[:, 1]])
            our_in += int((e < SAMPSON_PX).sum())
            our_all += len(m)
        print(f"{s['name']:>30}: cv2 {100 * cv_in / max(cv_all, 1):5.1f} % of {cv_all} matches"
              f" ({np.mean(cv_counts):.0f} features/frame) | ours {100 * our_in / max(our_all, 1):5.1f} %"
              f" of {our_all} matches ({np.mean(res['n_features']):.0f} features/frame); target: ours >= cv2")


def low_contrast_set(base, tmp: Path, factor: float):
    """The same frames with contrast scaled by `factor` around mid-grey: a low-texture stand-in."""
    files = []
    for i, f in enumerate(base["files"]):
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE).astype(np.float32)
        out = tmp / f"low_{abs(hash(base['name']))}_{i}.pgm"
        cv2.imwrite(str(out), np.clip(128 + factor * (img - 128), 0, 255).astype(np.uint8))
        files.append(out)
    return dict(base, name=f"{base['name']} contrast x{factor}", files=files)


def epipolar_inliers(cli, s, tmp, n_pairs, flags):
    """Per consecutive pair: ratio-test matches of ours with Sampson error < 2 px."""
    out_dir = tmp / ("adaptive_" + str(abs(hash((s["name"], tuple(flags))))))
    res = run_cli(cli, "extract", "--repeat", 3, *flags, "--out", out_dir, *s["files"][:n_pairs + 1])
    inliers = []
    for i in range(n_pairs):
        pa = np.fromfile(out_dir / f"{i}.kp", np.float32).reshape(-1, 6)[:, :2]
        pb = np.fromfile(out_dir / f"{i + 1}.kp", np.float32).reshape(-1, 6)[:, :2]
        mfile = tmp / "m.bin"
        subprocess.run([str(cli), "match", "--ratio", str(RATIO), str(out_dir / f"{i}.desc"),
                        str(out_dir / f"{i + 1}.desc"), str(mfile)], check=True)
        m = np.fromfile(mfile, np.uint32).reshape(-1, 2)
        fm = fundamental(s["K"], s["poses"][i], s["poses"][i + 1])
        inliers.append(int((sampson(fm, pa[m[:, 0]], pb[m[:, 1]]) < SAMPSON_PX).sum()))
    return inliers, res


def bench_adaptive(cli, sets, tmp, pairs):
    print("\n== Adaptive parameters in low texture: epipolar-consistent matches per consecutive pair"
          " (what tracking feeds on), fixed vs adaptive")
    for s in sets:
        if s["poses"] is None:
            continue
        n_pairs = min(pairs, len(s["files"]) - 1)
        for label, flags in (("fixed", ["--fixed"]), ("adaptive", [])):
            inl, res = epipolar_inliers(cli, s, tmp, n_pairs, flags)
            print(f"{s['name']:>40} {label:>8}: median {median(inl):6.1f} inliers/pair, min {min(inl):4d},"
                  f" {np.mean(res['n_features']):6.0f} features/frame, {res['median_ms']:5.2f} ms/frame")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20, help="images per set")
    ap.add_argument("--repeat", type=int, default=15, help="timed runs per image")
    ap.add_argument("--pairs", type=int, default=30, help="consecutive pairs for match quality")
    ap.add_argument("--rounds", type=int, default=4, help="alternating timing rounds (cv2, ours)")
    ap.add_argument("--only", default="extract,knn,describe,quality,adaptive")
    ap.add_argument("--ours", default="", help="extra bench_cli extract flags, e.g. '--spread-cell 0'")
    args = ap.parse_args()
    only = set(args.only.split(","))
    OURS_FLAGS.extend(args.ours.split())
    print(f"OpenCV {cv2.__version__}, numpy {np.__version__}; load average {os.getloadavg()[0]:.2f}")
    cli = build_cli()
    root = data_dir()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        n = max(args.frames, args.pairs + 1)
        sets = [s for s in (kitti_set(root, "07", n), icl_set(root, n, tmp)) if s is not None]
        if not sets:
            print(f"no real data at {root}: only the synthetic set runs")
        timing_sets = [dict(s, files=s["files"][:args.frames]) for s in sets]
        timing_sets.append(synthetic_set(args.frames, tmp))
        if "extract" in only:
            bench_extraction(cli, timing_sets, args.repeat, args.rounds)
        if "knn" in only:
            bench_matching(cli, timing_sets, args.repeat, tmp)
        if "describe" in only:
            bench_descriptor_agreement(cli, timing_sets, tmp)
        if "quality" in only and sets:
            bench_match_quality(cli, sets, tmp, args.pairs)
        if "adaptive" in only and sets:
            low = [low_contrast_set(dict(s, files=s["files"][:args.pairs + 1]), tmp, 0.2) for s in sets]
            bench_adaptive(cli, sets + low, tmp, args.pairs)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    sys.exit(main())
