//! Size and speed of the map codec against the raw submap and zstd level 19 of the same bytes.
//!
//! `cargo bench -p map_codec --bench codec` prints, per submap: raw bytes, zstd-19 bytes, ours
//! with trimming off / greedy / LP, the ratios, the share of bytes per section, and encode /
//! decode throughput in MB/s of raw submap (one thread, median and p90 of several runs), the
//! speeds last, timed in passes over all submaps. `MAP_CODEC_BENCH_RUNS` sets the number of
//! timed runs (default 15), `MAP_CODEC_BENCH_PASSES` how many passes they are spread over
//! (default 5);
//! `MAP_CODEC_BENCH_LOCALISATION=0` skips the (slow) localisation-after-trimming sweep.

use std::time::Instant;

use map_codec::testing::{
    DescriptorInformation, SyntheticConfig, summarise, synthetic_submap_with_information,
};
use map_codec::{
    CodecConfig, DescriptorContexts, Precision, QuantisationSteps, Submap, TrimConfig, TrimMethod,
    decode, encode, encode_trimmed, stats, to_raw_bytes,
};

mod support;
use support::orb_submap;
#[path = "../tests/support/localisation.rs"]
mod localisation;

/// Real sequences run through the SLAM pipeline (kind, folder under the data directory, ORB
/// features per frame: the issue's `--features 2000`).
const REAL_RUNS: [(&str, &str, usize); 2] = [
    ("kitti", "kitti-07-first160/sequences/07", 2000),
    ("tum", "icl-nuim-livingroom-kt3-noisy-first200", 2000),
];
/// Synthetic sequences (the `synth` crate's rendered frames) run through the same SLAM
/// pipeline: the "submaps … from synthetic runs" in the literal sense, next to the
/// codec's own generator and the ORB-on-rendered-frames submaps built with ground-truth poses.
const SYNTHETIC_RUNS: [(&str, usize); 2] = [
    ("synthetic:warehouse-loop?frames=600", 2000),
    ("synthetic:yard-drive?frames=600", 2000),
];
/// Keyframes per real-run submap: edgeSLAM2 uploads a stable submap "when it contains more
/// than 20 keyframes" (§III-B), the issue asks for windows of ≥ 20.
const REAL_WINDOW_KEYFRAMES: usize = 24;

/// The targets, printed next to the measurements.
const TARGET_RATIO_RAW: f64 = 3.0;
const TARGET_RATIO_ZSTD: f64 = 2.0;
const TARGET_ENCODE_MBPS: f64 = 50.0;
const TARGET_DECODE_MBPS: f64 = 100.0;
const ZSTD_LEVEL: i32 = 19;

/// What a submap's speeds are timed on, kept from the size pass for the timing passes.
struct TimedCase {
    name: String,
    submap: Submap,
    raw: Vec<u8>,
    zstd: Vec<u8>,
    /// Our bytes in each descriptor mode.
    by_mode: Vec<Vec<u8>>,
}

/// Timed runs of one figure: wall and CPU seconds, and the CPU median of each pass.
#[derive(Default)]
struct Samples {
    wall_s: Vec<f64>,
    /// CPU time of this thread (what the code costs on one core, whatever the load).
    cpu_s: Vec<f64>,
    pass_cpu_medians_s: Vec<f64>,
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

impl Samples {
    fn add_pass(&mut self, (wall, cpu): (Vec<f64>, Vec<f64>)) {
        self.pass_cpu_medians_s.push(median(&cpu));
        self.wall_s.extend(wall);
        self.cpu_s.extend(cpu);
    }

    fn cpu_mbps(&self, bytes: usize) -> f64 {
        mbps(bytes, median(&self.cpu_s))
    }

    /// MB/s at the `q` quantile of the wall times (0.9: the slow tail).
    fn wall_mbps(&self, bytes: usize, q: f64) -> f64 {
        let mut v = self.wall_s.clone();
        v.sort_by(f64::total_cmp);
        let i = ((v.len() as f64 * q) as usize).min(v.len().saturating_sub(1));
        mbps(bytes, v.get(i).copied().unwrap_or(f64::NAN))
    }

    /// "slowest–fastest" of the passes' CPU medians, in MB/s.
    fn pass_range_mbps(&self, bytes: usize) -> String {
        let slowest = self.pass_cpu_medians_s.iter().copied().fold(0.0, f64::max);
        let fastest = self
            .pass_cpu_medians_s
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        format!("{:.0}–{:.0}", mbps(bytes, slowest), mbps(bytes, fastest))
    }
}

/// CPU time of the calling thread (`CLOCK_THREAD_CPUTIME_ID`, ns resolution; schedstat
/// was tried first and only advances at scheduler ticks).
fn thread_cpu_s() -> Option<f64> {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid, writable timespec for the duration of the call.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    (rc == 0).then_some(t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9)
}

/// `runs` timed runs of `f` after a warm-up: (wall seconds, CPU seconds).
fn sample<F: FnMut()>(runs: usize, mut f: F) -> (Vec<f64>, Vec<f64>) {
    f(); // warm-up
    (0..runs)
        .map(|_| {
            let c0 = thread_cpu_s();
            let start = Instant::now();
            f();
            let w = start.elapsed().as_secs_f64();
            let c = match (c0, thread_cpu_s()) {
                (Some(a), Some(b)) => b - a,
                _ => f64::NAN,
            };
            (w, c)
        })
        .unzip()
}

/// The load average (`/proc/loadavg`), printed with the timings: the machine is shared.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn mbps(bytes: usize, seconds: f64) -> f64 {
    bytes as f64 / 1e6 / seconds
}

fn main() {
    // `cargo bench` passes `--bench`; ignore arguments.
    let runs: usize = std::env::var("MAP_CODEC_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(15);
    let passes: usize = std::env::var("MAP_CODEC_BENCH_PASSES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5)
        .max(1);
    let per_pass = runs.div_ceil(passes).max(1);

    let mut cases: Vec<(String, Submap, Option<DescriptorInformation>)> = Vec::new();
    for (spec, stride) in [("warehouse-loop", 8), ("yard-drive", 8)] {
        match orb_submap(spec, 24, stride) {
            Ok(s) => cases.push((
                format!("ORB on rendered {spec}, 24 kf every {stride} frames"),
                s,
                None,
            )),
            Err(e) => println!("skipping ORB submap of {spec}: {e}"),
        }
    }
    for seed in [1u64, 2, 3] {
        let cfg = SyntheticConfig {
            seed,
            ..SyntheticConfig::default()
        };
        let (submap, information) = synthetic_submap_with_information(&cfg);
        cases.push((
            format!("synthetic seed {seed}, {} kf", cfg.keyframes),
            submap,
            Some(information),
        ));
    }
    let long = SyntheticConfig {
        seed: 4,
        keyframes: 40,
        ..SyntheticConfig::default()
    };
    let (submap, information) = synthetic_submap_with_information(&long);
    cases.push(("synthetic seed 4, 40 kf".into(), submap, Some(information)));
    // Real and synthetic runs: the sequential SLAM pipeline's final map, cut into windows of
    // keyframes.
    let runs = REAL_RUNS
        .iter()
        .map(|&(kind, folder, features)| (support::run_slam(kind, folder, features), features))
        .chain(
            SYNTHETIC_RUNS
                .iter()
                .map(|&(spec, features)| (support::run_slam_on(spec, spec, features), features)),
        );
    for (run, features) in runs.filter_map(|(run, features)| Some((run?, features))) {
        let kind = if run.name.starts_with("synthetic:") {
            "SLAM run"
        } else {
            "real run"
        };
        for (i, w) in support::windows(&run.map, REAL_WINDOW_KEYFRAMES)
            .iter()
            .enumerate()
        {
            let short = if w.len() < REAL_WINDOW_KEYFRAMES {
                format!(" (the run made only {} keyframes)", w.len())
            } else {
                String::new()
            };
            cases.push((
                format!(
                    "{kind} {}, {features} features, window {i}: keyframes {}..={}{short}",
                    run.name,
                    w.first().map_or(0, |k| k.0),
                    w.last().map_or(0, |k| k.0)
                ),
                support::window_submap(&run.map, w),
                None,
            ));
        }
    }

    let lossless = CodecConfig::default();
    let quantised = CodecConfig {
        precision: Precision::Quantised(QuantisationSteps {
            position_m: 1e-3,
            translation_m: 1e-4,
            quaternion: 1e-5,
            keypoint_px: 1.0 / 16.0,
        }),
        ..CodecConfig::default()
    };

    // The descriptor modes, smallest (the default) to fastest.
    let modes: Vec<(&str, CodecConfig)> = [
        ("default", DescriptorContexts::RootsAndObservations),
        ("roots in context", DescriptorContexts::Roots),
        ("no contexts", DescriptorContexts::None),
    ]
    .into_iter()
    .map(|(label, descriptor_contexts)| {
        (
            label,
            CodecConfig {
                descriptor_contexts,
                ..CodecConfig::default()
            },
        )
    })
    .collect();

    println!(
        "map_codec benchmark: {} timed runs per figure ({passes} passes of {per_pass}), one thread",
        passes * per_pass
    );
    println!(
        "raw = map_codec::to_raw_bytes (fixed-width, 60 B per observation); zstd = level {ZSTD_LEVEL} of raw"
    );
    println!();
    let mut timed: Vec<TimedCase> = Vec::new();
    for (name, submap, information) in &cases {
        let s = submap.streamlined().expect("valid submap");
        let sum = summarise(&s);
        let raw = to_raw_bytes(&s).expect("raw");
        let zstd = zstd::bulk::compress(&raw, ZSTD_LEVEL).expect("zstd");
        let ours = encode(&s, &lossless).expect("encode");
        let ours_q = encode(&s, &quantised).expect("encode quantised");
        let by_mode: Vec<Vec<u8>> = modes
            .iter()
            .map(|(_, cfg)| encode(&s, cfg).expect("encode"))
            .collect();
        for bytes in &by_mode {
            assert_eq!(
                decode(bytes).expect("decode"),
                s,
                "round trip must be exact"
            );
        }

        println!(
            "== {name}: {} keyframes, {} points, {} observations ({:.2} per point, {:.0} per keyframe), descriptor distance to point {:.1} bits, between observations {:.1} bits",
            sum.keyframes,
            sum.points,
            sum.observations,
            sum.mean_observations_per_point,
            sum.mean_points_per_keyframe,
            sum.mean_distance_to_point,
            sum.mean_distance_between_observations
        );
        println!(
            "{:<34} {:>10} {:>9} {:>9}",
            "encoding", "bytes", "raw/x", "zstd/x"
        );
        let row = |label: &str, bytes: usize| {
            println!(
                "{:<34} {:>10} {:>8.2}x {:>8.2}x",
                label,
                bytes,
                raw.len() as f64 / bytes as f64,
                zstd.len() as f64 / bytes as f64
            );
        };
        row("raw", raw.len());
        row(&format!("zstd-{ZSTD_LEVEL}"), zstd.len());
        row("ours, trim off (lossless)", ours.len());
        row("ours, trim off (quantised)", ours_q.len());
        for ((label, _), bytes) in modes.iter().zip(&by_mode).skip(1) {
            row(&format!("ours, trim off, {label}"), bytes.len());
        }
        for (label, keep_fraction) in [("floor only", 0.0), ("keep 50 %", 0.5)] {
            for method in [TrimMethod::Greedy, TrimMethod::Lp] {
                let cfg = TrimConfig {
                    method,
                    keep_fraction,
                    ..TrimConfig::default()
                };
                let (bytes, report) = encode_trimmed(&s, &cfg, &lossless).expect("trim");
                let tag = match method {
                    TrimMethod::Greedy => "greedy",
                    TrimMethod::Lp => "LP",
                    TrimMethod::Best => "best",
                };
                row(&format!("ours, {tag} trim, {label}"), bytes.len());
                println!(
                    "{:<34} kept {} of {} points, fewest per keyframe {}{}",
                    "",
                    report.points_kept,
                    report.points_before,
                    report.min_points_in_a_keyframe,
                    report
                        .lp_lower_bound_bytes
                        .map(|b| format!(", LP bound on kept-point bytes {b:.0}"))
                        .unwrap_or_default()
                );
            }
        }
        let st = stats(&ours).expect("stats");
        let shares: Vec<String> = std::iter::once(("header".to_string(), st.header_bytes))
            .chain(st.sections.iter().map(|x| (x.name.to_string(), x.bytes)))
            .map(|(n, b)| format!("{n} {:.1}%", 100.0 * b as f64 / ours.len() as f64))
            .collect();
        println!("section shares (trim off, lossless): {}", shares.join(", "));
        let per_obs = |b: usize| b as f64 / sum.observations as f64;
        println!(
            "bytes per observation: raw {:.1}, zstd {:.1}, ours {:.1} (residuals {:.1}, keypoints {:.1}, roots {:.1})",
            per_obs(raw.len()),
            per_obs(zstd.len()),
            per_obs(ours.len()),
            per_obs(section(&st, "residuals")),
            per_obs(section(&st, "keypoints")),
            per_obs(section(&st, "root_descriptors")),
        );
        if let Some(info) = information {
            let descriptors = section(&st, "root_descriptors") + section(&st, "residuals");
            println!(
                "generator's information in the observation descriptors: ≥ {:.0} B given each point's unstable bits, ≈ {:.0} B learning them; ours {descriptors} B for roots and residuals; zstd-{ZSTD_LEVEL}/2 = {:.0} B for everything",
                info.given_unstable_bits / 8.0,
                info.learning_unstable_bits / 8.0,
                zstd.len() as f64 / 2.0
            );
        }

        timed.push(TimedCase {
            name: name.clone(),
            submap: s,
            raw,
            zstd,
            by_mode,
        });
        println!();
    }

    // Speeds last, in passes over every submap and mode: this machine's speed drifts by tens
    // of percent within minutes, and a row timed all at once sits in one phase of it.
    // [case][0 = zstd compress, 1 = zstd decompress, 2 + 2m = encode mode m, 3 + 2m = decode].
    let mut samples: Vec<Vec<Samples>> = timed
        .iter()
        .map(|_| {
            (0..2 + 2 * modes.len())
                .map(|_| Samples::default())
                .collect()
        })
        .collect();
    for pass in 0..passes {
        eprintln!(
            "timing pass {} of {passes} ({per_pass} runs per figure)",
            pass + 1
        );
        for (case, out) in timed.iter().zip(samples.iter_mut()) {
            out[0].add_pass(sample(per_pass.min(2), || {
                std::hint::black_box(zstd::bulk::compress(&case.raw, ZSTD_LEVEL).expect("zstd"));
            }));
            out[1].add_pass(sample(per_pass, || {
                std::hint::black_box(
                    zstd::bulk::decompress(&case.zstd, case.raw.len()).expect("zstd"),
                );
            }));
            for (m, ((_, cfg), bytes)) in modes.iter().zip(&case.by_mode).enumerate() {
                out[2 + 2 * m].add_pass(sample(per_pass, || {
                    std::hint::black_box(
                        encode(std::hint::black_box(&case.submap), cfg).expect("encode"),
                    );
                }));
                out[3 + 2 * m].add_pass(sample(per_pass, || {
                    std::hint::black_box(decode(std::hint::black_box(bytes)).expect("decode"));
                }));
            }
        }
    }
    println!(
        "speeds: CPU medians of {passes} passes over all submaps × {per_pass} runs (zstd-{ZSTD_LEVEL} compress {} runs), MB/s of raw; in brackets the slowest and fastest pass's median",
        per_pass.min(2)
    );
    for (case, t) in timed.iter().zip(&samples) {
        let raw_len = case.raw.len();
        println!(
            "== {}: zstd-{ZSTD_LEVEL} compress {:.1}, decompress {:.0} [{}]; load average {}",
            case.name,
            t[0].cpu_mbps(raw_len),
            t[1].cpu_mbps(raw_len),
            t[1].pass_range_mbps(raw_len),
            load_average()
        );
        for (m, ((label, _), bytes)) in modes.iter().zip(&case.by_mode).enumerate() {
            let (enc, dec) = (&t[2 + 2 * m], &t[3 + 2 * m]);
            println!(
                "speed ({label}), MB/s of raw (wall median / p90-slowest / CPU median [pass range]): encode {:.0} / {:.0} / {:.0} [{}] (target {TARGET_ENCODE_MBPS}), decode {:.0} / {:.0} / {:.0} [{}] (target {TARGET_DECODE_MBPS})",
                enc.wall_mbps(raw_len, 0.5),
                enc.wall_mbps(raw_len, 0.9),
                enc.cpu_mbps(raw_len),
                enc.pass_range_mbps(raw_len),
                dec.wall_mbps(raw_len, 0.5),
                dec.wall_mbps(raw_len, 0.9),
                dec.cpu_mbps(raw_len),
                dec.pass_range_mbps(raw_len),
            );
            let r_raw = raw_len as f64 / bytes.len() as f64;
            let r_zstd = case.zstd.len() as f64 / bytes.len() as f64;
            let verdict = |ok: bool| if ok { "met" } else { "MISSED" };
            let (enc_cpu, dec_cpu) = (enc.cpu_mbps(raw_len), dec.cpu_mbps(raw_len));
            println!(
                "targets ({label}, trim off, lossless): raw/ours {r_raw:.3} ≥ {TARGET_RATIO_RAW} {}, zstd/ours {r_zstd:.3} ≥ {TARGET_RATIO_ZSTD} {}, encode {enc_cpu:.0} MB/s CPU ≥ {TARGET_ENCODE_MBPS} {}, decode {dec_cpu:.0} MB/s CPU ≥ {TARGET_DECODE_MBPS} {}",
                verdict(r_raw >= TARGET_RATIO_RAW),
                verdict(r_zstd >= TARGET_RATIO_ZSTD),
                verdict(enc_cpu >= TARGET_ENCODE_MBPS),
                verdict(dec_cpu >= TARGET_DECODE_MBPS),
            );
        }
    }
    println!();
    if std::env::var("MAP_CODEC_BENCH_LOCALISATION").as_deref() == Ok("0") {
        println!("localisation sweep skipped (MAP_CODEC_BENCH_LOCALISATION=0)");
    } else {
        localisation_after_trimming();
    }
}

/// Trimming sweep: (points per keyframe floor, keep fraction). (40, 0) is the default; the
/// higher floors find what relocalisation (50 inliers among one keyframe's points) and local-map
/// tracking (50, then 30 inliers) need of a floor-only trim.
const LOCALISATION_TRIMS: [(usize, f64); 10] = [
    (40, 0.0),
    (40, 0.1),
    (40, 0.2),
    (40, 0.3),
    (40, 0.5),
    (60, 0.0),
    (80, 0.0),
    (100, 0.0),
    (120, 0.0),
    (150, 0.0),
];

/// Issue 6: ATE of localising (relocalise, then track; no mapping) in a map decoded from a
/// trimmed submap against one decoded from the untrimmed submap, on the final map of a SLAM
/// run (the protocol of `tests/trimmed_localisation.rs`).
fn localisation_after_trimming() {
    println!(
        "== localisation in a map decoded from a trimmed vs an untrimmed submap (whole final map of a sequential SLAM run; ATE after Sim(3) alignment)"
    );
    let mut specs = vec![("synthetic:warehouse-loop".to_string(), None)];
    match dataset::shared_dataset("kitti-07-first160") {
        Some(root) => specs.push((
            format!("kitti:{}", root.join("sequences/07").display()),
            Some(2000),
        )),
        None => println!("skipping KITTI 07: shared dataset kitti-07-first160 not found"),
    }
    let target = localisation::MAX_TRIMMED_ATE_RATIO;
    for (spec, features) in specs {
        let mapped = match localisation::map_sequence(&spec, features) {
            Ok(m) => m,
            Err(e) => {
                println!("skipping {spec}: {e}");
                continue;
            }
        };
        println!(
            "{spec}: SLAM {:.1} s, ATE {:.4} m, {} keyframes, {} points",
            mapped.slam_seconds,
            mapped.slam_ate_m,
            mapped.map.n_keyframes(),
            mapped.map.n_points()
        );
        let untrimmed = localisation::localise_in_decoded(&mapped, None, "untrimmed");
        println!("  {}", untrimmed.line());
        for (floor, keep) in LOCALISATION_TRIMS {
            let trim = TrimConfig {
                min_points_per_keyframe: floor,
                keep_fraction: keep,
                ..TrimConfig::default()
            };
            let label = format!(
                "trimmed (floor {}, keep {keep})",
                trim.min_points_per_keyframe
            );
            let t = localisation::localise_in_decoded(&mapped, Some(&trim), &label);
            let verdict = match (t.ate_m, untrimmed.ate_m) {
                (Some(a), Some(b))
                    if t.localised_fraction
                        >= localisation::MIN_LOCALISED_RATIO * untrimmed.localised_fraction =>
                {
                    let r = a / b;
                    format!(
                        "ATE ratio {r:.3} ≤ {target} {}",
                        if r <= target { "met" } else { "MISSED" }
                    )
                }
                _ => "MISSED (localised too few frames to compare)".to_string(),
            };
            println!("  {} — {verdict}", t.line());
        }
    }
}

fn section(st: &map_codec::Stats, name: &str) -> usize {
    st.sections
        .iter()
        .find(|s| s.name == name)
        .map(|s| s.bytes)
        .unwrap_or(0)
}
