//! Our ATE/RPE against evo's on the same files (`evo_ape` / `evo_rpe`, run as subprocesses).
//!
//! Skips with a message when evo is not installed, unless `EDGESLAM2_REQUIRE_EVO=1` (CI), and
//! likewise for the shared datasets with `EDGESLAM2_REQUIRE_DATA=1`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use eval::{Alignment, Trajectory, ate_with_max_dt, rpe};
use geometry::Sim3;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// The agreement asked for; measured: at most 1.1e-11 relative over every statistic, error and
/// alignment entry (each check prints its worst).
const REL_TOL: f64 = 1e-6;
/// Below this, values are "zero" (evo's minimum error can be ~1e-15 on noise-free pairs).
const ABS_FLOOR: f64 = 1e-12;

fn required(var: &str) -> bool {
    std::env::var(var).is_ok_and(|v| v == "1")
}

fn find_on_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|dir| dir.join(name))
        .find(|candidate| candidate.is_file())
}

/// `(evo_ape, evo_rpe)`, or `None` after printing why the test is skipped.
fn evo() -> Option<(PathBuf, PathBuf)> {
    match (find_on_path("evo_ape"), find_on_path("evo_rpe")) {
        (Some(ape), Some(rpe)) => {
            initialise_evo(&ape);
            Some((ape, rpe))
        }
        _ if required("EDGESLAM2_REQUIRE_EVO") => {
            panic!("EDGESLAM2_REQUIRE_EVO=1 but evo_ape/evo_rpe are not on PATH (pip install evo)")
        }
        _ => {
            eprintln!(
                "SKIPPED: evo_ape/evo_rpe not on PATH (pip install evo); set EDGESLAM2_REQUIRE_EVO=1 to make this a failure"
            );
            None
        }
    }
}

/// Runs evo once before the tests run it in parallel: on a machine where it never ran, each
/// process creates its settings folder (`~/.evo`) with a check-then-mkdir, and concurrent first
/// runs failed with `FileExistsError` (seen on a clean CI machine).
fn initialise_evo(evo_ape: &Path) {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let output = Command::new(evo_ape)
            .arg("--help")
            .stdin(Stdio::null())
            .output()
            .unwrap();
        assert!(
            output.status.success(),
            "{} --help failed:\n{}",
            evo_ape.display(),
            String::from_utf8_lossy(&output.stderr)
        );
    });
}

fn datasets() -> Option<PathBuf> {
    let dir = std::env::var_os("EDGESLAM2_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/datasets"));
    if dir.is_dir() {
        return Some(dir);
    }
    if required("EDGESLAM2_REQUIRE_DATA") {
        panic!(
            "EDGESLAM2_REQUIRE_DATA=1 but the datasets are not at {}",
            dir.display()
        );
    }
    eprintln!(
        "SKIPPED: shared datasets not found at {} (set EDGESLAM2_DATA); set EDGESLAM2_REQUIRE_DATA=1 to make this a failure",
        dir.display()
    );
    None
}

/// Deterministic normal samples (splitmix64 + Box-Muller); test data only.
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    fn vector(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(self.normal(), self.normal(), self.normal()) * sigma
    }
}

/// A plausible SLAM estimate of `gt`: a global similarity (arbitrary frame and scale), a
/// smooth drift growing with time (yaw and scale), position noise `sigma` metres and
/// orientation noise; every `drop_every`-th pose missing and stamps jittered by `jitter` s.
fn perturb(gt: &Trajectory, seed: u64, sigma: f64, drop_every: usize, jitter: f64) -> Trajectory {
    let mut noise = Noise(seed);
    let frame = Sim3::new(
        UnitQuaternion::from_euler_angles(0.3, -0.7, 2.1),
        Vector3::new(4.0, -1.5, 12.0),
        0.37,
    );
    let t0 = gt.stamps[0];
    let mut est = Trajectory::default();
    for (i, (&stamp, pose)) in gt.stamps.iter().zip(&gt.poses).enumerate() {
        if drop_every > 0 && i % drop_every == drop_every - 1 {
            continue;
        }
        let t = stamp - t0;
        let drift = Sim3::new(
            UnitQuaternion::from_euler_angles(0.0, 0.004 * t, 0.0),
            Vector3::new(0.02 * t, 0.0, -0.01 * t),
            1.0 + 0.006 * t,
        );
        let s = frame * drift;
        let position = s.scale * (s.rotation * pose.translation.vector)
            + s.translation
            + frame.scale * noise.vector(sigma);
        let rotation =
            s.rotation * pose.rotation * UnitQuaternion::from_scaled_axis(noise.vector(0.003));
        let stamp = stamp + jitter * (2.0 * noise.uniform() - 1.0);
        est.push(
            stamp,
            Isometry3::from_parts(Translation3::from(position), rotation),
        );
    }
    est
}

/// Files of a stored (uncompressed) zip, as evo's `--save_results` writes them.
fn read_stored_zip(path: &Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    let u16_at = |o: usize| u16::from_le_bytes([bytes[o], bytes[o + 1]]) as usize;
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()) as usize;
    let mut files = Vec::new();
    let mut offset = 0;
    while offset + 30 <= bytes.len() && u32_at(offset) == 0x0403_4b50 {
        let (flags, method) = (u16_at(offset + 6), u16_at(offset + 8));
        assert_eq!(method, 0, "{}: entry is compressed", path.display());
        assert_eq!(
            flags & 8,
            0,
            "{}: sizes in a data descriptor",
            path.display()
        );
        let size = u32_at(offset + 18);
        let (name_len, extra_len) = (u16_at(offset + 26), u16_at(offset + 28));
        let name = String::from_utf8(bytes[offset + 30..offset + 30 + name_len].to_vec()).unwrap();
        let start = offset + 30 + name_len + extra_len;
        files.push((name, bytes[start..start + size].to_vec()));
        offset = start + size;
    }
    assert!(!files.is_empty(), "{}: no zip entries", path.display());
    files
}

/// A little-endian f64 C-order `.npy` array, flattened.
fn parse_npy_f64(bytes: &[u8]) -> Vec<f64> {
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let (header_len, start) = if bytes[6] == 1 {
        (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
    } else {
        (
            u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
            12,
        )
    };
    let header = std::str::from_utf8(&bytes[start..start + header_len]).unwrap();
    assert!(header.contains("'descr': '<f8'"), "{header}");
    assert!(header.contains("'fortran_order': False"), "{header}");
    bytes[start + header_len..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

struct EvoResult {
    stats: serde_json::Value,
    errors: Vec<f64>,
    timestamps: Vec<f64>,
    alignment: Option<Vec<f64>>,
}

fn run_evo(program: &Path, args: &[&str], dir: &Path, name: &str) -> EvoResult {
    let zip = dir.join(format!("{name}.zip"));
    let output = Command::new(program)
        .arg("tum")
        .args(args)
        .arg("--save_results")
        .arg(&zip)
        .arg("--no_warnings")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{} {args:?} failed:\n{}\n{}",
        program.display(),
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    let files = read_stored_zip(&zip);
    let file = |n: &str| {
        files
            .iter()
            .find(|(f, _)| f == n)
            .map(|(_, b)| b.as_slice())
    };
    EvoResult {
        stats: serde_json::from_slice(file("stats.json").expect("stats.json")).unwrap(),
        errors: parse_npy_f64(file("error_array.npy").expect("error_array.npy")),
        timestamps: file("timestamps.npy")
            .map(parse_npy_f64)
            .unwrap_or_default(),
        alignment: file("alignment_transformation_sim3.npy").map(parse_npy_f64),
    }
}

/// `|a − b| / max(|a|, |b|)`, and whether that is within tolerance (values below [`ABS_FLOOR`]
/// compare absolutely).
fn agree(ours: f64, theirs: f64) -> (bool, f64) {
    let diff = (ours - theirs).abs();
    let magnitude = ours.abs().max(theirs.abs());
    let rel = if magnitude > 0.0 {
        diff / magnitude
    } else {
        0.0
    };
    (
        diff <= REL_TOL * magnitude + ABS_FLOOR,
        if magnitude > ABS_FLOOR { rel } else { 0.0 },
    )
}

/// Asserts agreement and returns the worst relative difference.
fn compare(what: &str, ours: &[(&str, f64)], evo: &EvoResult, our_errors: &[f64]) -> f64 {
    let mut worst = 0.0f64;
    for &(key, value) in ours {
        let theirs = evo.stats[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{what}: evo has no {key}"));
        let (ok, rel) = agree(value, theirs);
        assert!(
            ok,
            "{what}: {key} ours {value} evo {theirs} (rel {rel:.3e})"
        );
        worst = worst.max(rel);
    }
    assert_eq!(
        our_errors.len(),
        evo.errors.len(),
        "{what}: number of errors"
    );
    for (i, (a, b)) in our_errors.iter().zip(&evo.errors).enumerate() {
        let (ok, rel) = agree(*a, *b);
        assert!(ok, "{what}: error {i} ours {a} evo {b} (rel {rel:.3e})");
        worst = worst.max(rel);
    }
    worst
}

fn check_ate(
    evo_ape: &Path,
    gt_path: &Path,
    est_path: &Path,
    alignment: Alignment,
    max_dt: Option<f64>,
    dir: &Path,
) -> f64 {
    let gt = Trajectory::read_tum(gt_path).unwrap();
    let est = Trajectory::read_tum(est_path).unwrap();
    let ours = ate_with_max_dt(
        &est,
        &gt,
        alignment,
        max_dt.unwrap_or(eval::EVO_DEFAULT_MAX_DT),
    )
    .unwrap();
    let mut args = vec![gt_path.to_str().unwrap(), est_path.to_str().unwrap()];
    match alignment {
        Alignment::Sim3 => args.push("-as"),
        Alignment::Se3 => args.push("-a"),
        Alignment::None => {}
    }
    let max_dt_text = max_dt.map(|v| v.to_string());
    if let Some(text) = &max_dt_text {
        args.extend(["--t_max_diff", text]);
    }
    let name = format!(
        "ape-{alignment:?}-{}",
        est_path.file_stem().unwrap().to_string_lossy()
    );
    let evo = run_evo(evo_ape, &args, dir, &name);
    let what = format!("ATE {alignment:?} {}", est_path.display());
    let mut worst = compare(
        &what,
        &[
            ("rmse", ours.rmse),
            ("mean", ours.mean),
            ("median", ours.median),
            ("std", ours.std),
            ("min", ours.min),
            ("max", ours.max),
            ("sse", ours.stats().sse),
        ],
        &evo,
        &ours.errors,
    );
    assert_eq!(ours.stamps, evo.timestamps, "{what}: associated timestamps");
    if let Some(matrix) = &evo.alignment {
        let m = ours.alignment.to_homogeneous();
        for r in 0..4 {
            for c in 0..4 {
                let (a, b) = (m[(r, c)], matrix[4 * r + c]);
                // Entries are O(1..10): compare absolutely at the relative tolerance.
                assert!(
                    (a - b).abs() <= REL_TOL * (1.0 + b.abs()),
                    "{what}: alignment[{r}][{c}] ours {a} evo {b}"
                );
                worst = worst.max((a - b).abs() / (1.0 + b.abs()));
            }
        }
    }
    eprintln!(
        "{what}: matched {} rmse {:.9} m (evo {:.9}), worst relative difference {worst:.2e}",
        ours.matched, ours.rmse, evo.stats["rmse"]
    );
    worst
}

fn check_rpe(evo_rpe: &Path, gt_path: &Path, est_path: &Path, delta: usize, dir: &Path) {
    let gt = Trajectory::read_tum(gt_path).unwrap();
    let est = Trajectory::read_tum(est_path).unwrap();
    let ours = rpe(&est, &gt, delta, Alignment::Sim3).unwrap();
    let delta_text = delta.to_string();
    for (relation, stats, errors) in [
        ("trans_part", ours.translation, &ours.translation_errors),
        ("angle_deg", ours.rotation_deg, &ours.rotation_errors_deg),
    ] {
        let args = [
            gt_path.to_str().unwrap(),
            est_path.to_str().unwrap(),
            "-as",
            "-d",
            &delta_text,
            "-u",
            "f",
            "-r",
            relation,
        ];
        let evo = run_evo(evo_rpe, &args, dir, &format!("rpe-{relation}-{delta}"));
        let what = format!("RPE {relation} delta {delta} {}", est_path.display());
        let worst = compare(
            &what,
            &[
                ("rmse", stats.rmse),
                ("mean", stats.mean),
                ("median", stats.median),
                ("std", stats.std),
                ("min", stats.min),
                ("max", stats.max),
            ],
            &evo,
            errors,
        );
        eprintln!(
            "{what}: {} pairs rmse {:.9} (evo {}), worst relative difference {worst:.2e}",
            errors.len(),
            stats.rmse,
            evo.stats["rmse"]
        );
    }
}

#[test]
fn kitti_ground_truth_against_a_perturbed_copy() {
    let Some((evo_ape, evo_rpe)) = evo() else {
        return;
    };
    let Some(data) = datasets() else { return };
    let gt_path = data.join("kitti-07-first160/groundtruth.tum");
    let gt = Trajectory::read_tum(&gt_path).unwrap();
    assert_eq!(gt.len(), 160);
    let dir = tempfile::tempdir().unwrap();
    // 5 cm noise, a tenth of the poses missing, ±4 ms stamp jitter (inside evo's 10 ms window).
    let est = perturb(&gt, 7, 0.05, 10, 0.004);
    let est_path = dir.path().join("kitti07_est.tum");
    est.write_tum(&est_path).unwrap();
    for alignment in [Alignment::Sim3, Alignment::Se3, Alignment::None] {
        check_ate(&evo_ape, &gt_path, &est_path, alignment, None, dir.path());
    }
    // Sim(3) recovers the global frame: the remaining error is drift plus noise, metres not tens.
    let sim3 = eval::ate(&est, &gt, Alignment::Sim3).unwrap();
    assert!(sim3.rmse > 0.05 && sim3.rmse < 2.0, "{}", sim3.rmse);
    assert_eq!(sim3.matched, 144);
    for delta in [1, 10] {
        check_rpe(&evo_rpe, &gt_path, &est_path, delta, dir.path());
    }
}

/// A smooth closed loop (a tilted figure eight with height changes), camera looking along the
/// direction of travel; `rate_hz` poses a second for `seconds`.
fn synthetic_loop(rate_hz: f64, seconds: f64, t0: f64) -> Trajectory {
    let n = (rate_hz * seconds).round() as usize;
    let position = |t: f64| {
        let a = std::f64::consts::TAU * t / seconds;
        Vector3::new(
            8.0 * a.sin(),
            4.0 * (2.0 * a).sin(),
            1.5 * a.cos() + 0.3 * (3.0 * a).sin(),
        )
    };
    let mut trajectory = Trajectory::default();
    for i in 0..n {
        let t = i as f64 / rate_hz;
        let forward = (position(t + 1e-3) - position(t - 1e-3)).normalize();
        let rotation = UnitQuaternion::face_towards(&forward, &Vector3::z());
        trajectory.push(
            t0 + t,
            Isometry3::from_parts(Translation3::from(position(t)), rotation),
        );
    }
    trajectory
}

#[test]
fn synthetic_loop_against_evo() {
    let Some((evo_ape, evo_rpe)) = evo() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let gt = synthetic_loop(20.0, 30.0, 1_700_000_000.0);
    let gt_path = dir.path().join("loop_gt.tum");
    gt.write_tum(&gt_path).unwrap();

    // Same rate as the ground truth, a few poses missing.
    let est = perturb(&gt, 11, 0.02, 7, 0.003);
    let est_path = dir.path().join("loop_est.tum");
    est.write_tum(&est_path).unwrap();
    for alignment in [Alignment::Sim3, Alignment::Se3] {
        check_ate(&evo_ape, &gt_path, &est_path, alignment, None, dir.path());
    }
    check_rpe(&evo_rpe, &gt_path, &est_path, 5, dir.path());

    // Estimate at three times the ground-truth rate: evo then walks the ground truth.
    let dense = perturb(
        &synthetic_loop(60.0, 30.0, 1_700_000_000.0),
        12,
        0.02,
        0,
        0.002,
    );
    let dense_path = dir.path().join("loop_dense.tum");
    dense.write_tum(&dense_path).unwrap();
    check_ate(
        &evo_ape,
        &gt_path,
        &dense_path,
        Alignment::Sim3,
        None,
        dir.path(),
    );

    // Exact ties: binary-fraction stamps halfway between ground-truth stamps, a wide window.
    let coarse = synthetic_loop(8.0, 30.0, 0.0);
    let coarse_path = dir.path().join("loop_coarse_gt.tum");
    coarse.write_tum(&coarse_path).unwrap();
    let mut halfway = perturb(&coarse, 13, 0.02, 0, 0.0);
    for stamp in &mut halfway.stamps {
        *stamp += 0.0625;
    }
    halfway.stamps.pop();
    halfway.poses.pop();
    let halfway_path = dir.path().join("loop_halfway.tum");
    halfway.write_tum(&halfway_path).unwrap();
    check_ate(
        &evo_ape,
        &coarse_path,
        &halfway_path,
        Alignment::Sim3,
        Some(0.1),
        dir.path(),
    );
}

#[test]
fn icl_nuim_and_kitti_06_ground_truth_against_perturbed_copies() {
    let Some((evo_ape, _)) = evo() else { return };
    let Some(data) = datasets() else { return };
    let dir = tempfile::tempdir().unwrap();
    // ICL-NUIM: stamps are frame indices, ~1.5 m of hand-held motion, 1 cm noise.
    // KITTI 06: a nearly straight 60 m drive (σ₂/σ₁ of the positions 6e-6), 5 cm noise.
    for (file, poses, sigma, seed) in [
        (
            "icl-nuim-livingroom-kt3-noisy-first200/groundtruth.txt",
            199,
            0.01,
            21,
        ),
        ("kitti-06-first51/groundtruth.tum", 51, 0.05, 22),
    ] {
        let gt_path = data.join(file);
        let gt = Trajectory::read_tum(&gt_path).unwrap();
        assert_eq!(gt.len(), poses, "{file}");
        let est = perturb(&gt, seed, sigma, 9, 0.004);
        let est_path = dir.path().join(format!("est{seed}.tum"));
        est.write_tum(&est_path).unwrap();
        for alignment in [Alignment::Sim3, Alignment::Se3] {
            check_ate(&evo_ape, &gt_path, &est_path, alignment, None, dir.path());
        }
    }
}
