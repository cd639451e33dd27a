//! Size and speed of the map codec against the raw submap and zstd level 19 of the same bytes.
//!
//! `cargo bench -p map_codec --bench codec` prints, per submap: raw bytes, zstd-19 bytes, ours
//! with trimming off / greedy / LP, the ratios, the share of bytes per section, and encode /
//! decode throughput in MB/s of raw submap (one thread, median and p90 of several runs).
//! `MAP_CODEC_BENCH_RUNS` sets the number of timed runs (default 15).

use std::time::Instant;

use std::collections::HashMap;

use map_codec::testing::{SyntheticConfig, summarise, synthetic_submap};
use map_codec::{
    CodecConfig, CovisibilityEdge, Descriptor, Feature, Keyframe, MapPoint, Precision,
    QuantisationSteps, Submap, TrimConfig, TrimMethod, decode, encode, encode_trimmed, hamming,
    stats, to_raw_bytes,
};
use nalgebra::{Point2, Point3, Vector3};

/// ORB-SLAM's matcher thresholds: a match needs a Hamming distance ≤ TH_LOW = 50.
const MATCH_MAX_HAMMING: u32 = 50;
/// Search radius (level-0 pixels, times the level scale) around a point's projection, as
/// ORB-SLAM's SearchByProjection with th = 3 (well-localised ground-truth poses).
const MATCH_RADIUS_PX: f64 = 3.0;
/// ORB-SLAM draws a covisibility edge between keyframes sharing ≥ 15 points.
const COVISIBILITY_MIN_SHARED: u32 = 15;

/// A map point's index and its projection into the current frame.
type Projection = (usize, Point2<f64>);

struct Track {
    position_sum: Vector3<f64>,
    samples: usize,
    last_descriptor: Descriptor,
    /// (keyframe index, feature index)
    observations: Vec<(usize, usize)>,
}

/// A submap built from real ORB features (the `features` crate) on rendered frames (the
/// `synth` crate): every `stride`-th frame is a keyframe; features are associated to map
/// points by searching around the projection of existing points with the ground-truth pose
/// (ORB-SLAM's search by projection with a perfect tracker), new points are created from the
/// rendered depth, and only points seen by ≥ 2 keyframes are kept (monocular triangulation).
fn orb_submap(
    spec: &str,
    keyframes: usize,
    stride: usize,
) -> Result<Submap, Box<dyn std::error::Error>> {
    let seq = synth::SyntheticSequence::new(&spec.parse()?)?;
    let camera = seq.camera();
    let mut extractor = features::OrbExtractor::new(features::OrbConfig::default())?;
    let mut tracks: Vec<Track> = Vec::new();
    let mut frames: Vec<(usize, nalgebra::Isometry3<f64>, features::Features)> = Vec::new();
    let mut owner: Vec<Vec<Option<usize>>> = Vec::new();
    for k in 0..keyframes {
        let index = (k * stride).min(seq.len() - 1);
        let image = seq.render(index);
        let depth = seq.render_depth(index);
        let f = extractor.extract(features::GrayView::from_image(&image)?, Some(&camera))?;
        let world_from_camera = seq.world_from_camera(index);
        let camera_from_world = world_from_camera.inverse();
        // Projections of the existing points, bucketed by 8-pixel cell.
        let mut grid: HashMap<(i64, i64), Vec<Projection>> = HashMap::new();
        for (t, track) in tracks.iter().enumerate() {
            let x = track.position_sum / track.samples as f64;
            let pc = camera_from_world * Point3::from(x);
            if let Some(px) = camera.project(&pc) {
                grid.entry(((px.x / 8.0) as i64, (px.y / 8.0) as i64))
                    .or_default()
                    .push((t, px));
            }
        }
        let mut candidates: Vec<(u32, usize, usize)> = Vec::new();
        for (j, kp) in f.keypoints.iter().enumerate() {
            let radius = MATCH_RADIUS_PX * f.scale_factor.powi(kp.octave as i32) as f64;
            let (cx, cy) = ((kp.x as f64 / 8.0) as i64, (kp.y as f64 / 8.0) as i64);
            let reach = (radius / 8.0).ceil() as i64;
            for gx in cx - reach..=cx + reach {
                for gy in cy - reach..=cy + reach {
                    for &(t, px) in grid.get(&(gx, gy)).into_iter().flatten() {
                        let d2 = (px.x - kp.x as f64).powi(2) + (px.y - kp.y as f64).powi(2);
                        let h = hamming(&f.descriptors[j], &tracks[t].last_descriptor);
                        if d2 <= radius * radius && h <= MATCH_MAX_HAMMING {
                            candidates.push((h, j, t));
                        }
                    }
                }
            }
        }
        candidates.sort_unstable();
        let mut feature_owner: Vec<Option<usize>> = vec![None; f.len()];
        let mut track_used = vec![false; tracks.len()];
        for (_, j, t) in candidates {
            if feature_owner[j].is_none() && !track_used[t] {
                feature_owner[j] = Some(t);
                track_used[t] = true;
            }
        }
        for (j, kp) in f.keypoints.iter().enumerate() {
            let (u, v) = (kp.x.round() as u32, kp.y.round() as u32);
            let z = if u < depth.width() && v < depth.height() {
                depth.get_pixel(u, v).0[0] as f64
            } else {
                0.0
            };
            let world = camera
                .normalised_of_pixel(&Point2::new(kp.x as f64, kp.y as f64))
                .filter(|_| z.is_finite() && z > 0.0)
                .map(|n| (world_from_camera * Point3::new(n.x * z, n.y * z, z)).coords);
            match feature_owner[j] {
                Some(t) => {
                    let track = &mut tracks[t];
                    if let Some(w) = world {
                        track.position_sum += w;
                        track.samples += 1;
                    }
                    track.last_descriptor = f.descriptors[j];
                    track.observations.push((k, j));
                }
                None => {
                    if let Some(w) = world {
                        feature_owner[j] = Some(tracks.len());
                        tracks.push(Track {
                            position_sum: w,
                            samples: 1,
                            last_descriptor: f.descriptors[j],
                            observations: vec![(k, j)],
                        });
                    }
                }
            }
        }
        owner.push(feature_owner);
        frames.push((index, camera_from_world, f));
    }
    let kept: Vec<bool> = tracks.iter().map(|t| t.observations.len() >= 2).collect();
    let mut points = Vec::new();
    for (t, track) in tracks.iter().enumerate() {
        if !kept[t] {
            continue;
        }
        let descriptors: Vec<Descriptor> = track
            .observations
            .iter()
            .map(|&(k, j)| frames[k].2.descriptors[j])
            .collect();
        // ORB-SLAM's distinctive descriptor: least median distance to the others.
        let medoid = (0..descriptors.len())
            .min_by_key(|&a| {
                let mut d: Vec<u32> = descriptors
                    .iter()
                    .map(|b| hamming(&descriptors[a], b))
                    .collect();
                d.sort_unstable();
                d[d.len() / 2]
            })
            .unwrap_or(0);
        let x = track.position_sum / track.samples as f64;
        points.push(MapPoint {
            id: t as u64,
            position: [x.x as f32, x.y as f32, x.z as f32],
            descriptor: descriptors[medoid],
        });
    }
    let mut shared: HashMap<(usize, usize), u32> = HashMap::new();
    for (t, track) in tracks.iter().enumerate() {
        if kept[t] {
            for (a, &(ka, _)) in track.observations.iter().enumerate() {
                for &(kb, _) in &track.observations[a + 1..] {
                    *shared.entry((ka, kb)).or_default() += 1;
                }
            }
        }
    }
    let mut keyframes_out: Vec<Keyframe> = frames
        .iter()
        .zip(&owner)
        .map(|((index, camera_from_world, f), own)| Keyframe {
            id: *index as u64,
            camera_from_world: *camera_from_world,
            features: f
                .keypoints
                .iter()
                .zip(&f.descriptors)
                .zip(own)
                .map(|((kp, d), o)| Feature {
                    keypoint: [kp.x, kp.y],
                    descriptor: *d,
                    point_id: o.filter(|&t| kept[t]).map(|t| t as u64),
                })
                .collect(),
            covisibility: Vec::new(),
        })
        .collect();
    let mut pairs: Vec<_> = shared
        .into_iter()
        .filter(|(_, w)| *w >= COVISIBILITY_MIN_SHARED)
        .collect();
    pairs.sort();
    for ((a, b), w) in pairs {
        let (ida, idb) = (keyframes_out[a].id, keyframes_out[b].id);
        keyframes_out[a].covisibility.push(CovisibilityEdge {
            keyframe_id: idb,
            weight: w,
        });
        keyframes_out[b].covisibility.push(CovisibilityEdge {
            keyframe_id: ida,
            weight: w,
        });
    }
    Ok(Submap {
        agent_id: 0,
        map_id: 0,
        epoch: 0,
        keyframes: keyframes_out,
        points,
    })
}

/// The targets, printed next to the measurements.
const TARGET_RATIO_RAW: f64 = 3.0;
const TARGET_RATIO_ZSTD: f64 = 2.0;
const TARGET_ENCODE_MBPS: f64 = 50.0;
const TARGET_DECODE_MBPS: f64 = 100.0;
const ZSTD_LEVEL: i32 = 19;

struct Timing {
    median_s: f64,
    p90_s: f64,
}

fn time<F: FnMut()>(runs: usize, mut f: F) -> Timing {
    f(); // warm-up
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    Timing {
        median_s: t[t.len() / 2],
        p90_s: t[(t.len() * 9 / 10).min(t.len() - 1)],
    }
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

    let mut cases: Vec<(String, Submap)> = Vec::new();
    for (spec, stride) in [("warehouse-loop", 8), ("yard-drive", 8)] {
        match orb_submap(spec, 24, stride) {
            Ok(s) => cases.push((
                format!("ORB on rendered {spec}, 24 kf every {stride} frames"),
                s,
            )),
            Err(e) => println!("skipping ORB submap of {spec}: {e}"),
        }
    }
    for seed in [1u64, 2, 3] {
        let cfg = SyntheticConfig {
            seed,
            ..SyntheticConfig::default()
        };
        cases.push((
            format!("synthetic seed {seed}, {} kf", cfg.keyframes),
            synthetic_submap(&cfg),
        ));
    }
    let long = SyntheticConfig {
        seed: 4,
        keyframes: 40,
        ..SyntheticConfig::default()
    };
    cases.push(("synthetic seed 4, 40 kf".into(), synthetic_submap(&long)));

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

    println!("map_codec benchmark: {runs} timed runs per figure, one thread");
    println!(
        "raw = map_codec::to_raw_bytes (fixed-width, 60 B per observation); zstd = level {ZSTD_LEVEL} of raw"
    );
    println!();
    for (name, submap) in &cases {
        let s = submap.streamlined().expect("valid submap");
        let sum = summarise(&s);
        let raw = to_raw_bytes(&s).expect("raw");
        let zstd = zstd::bulk::compress(&raw, ZSTD_LEVEL).expect("zstd");
        let ours = encode(&s, &lossless).expect("encode");
        let ours_q = encode(&s, &quantised).expect("encode quantised");
        assert_eq!(
            decode(&ours).expect("decode"),
            s,
            "round trip must be exact"
        );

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

        let enc = time(runs, || {
            std::hint::black_box(encode(std::hint::black_box(&s), &lossless).expect("encode"));
        });
        let dec = time(runs, || {
            std::hint::black_box(decode(std::hint::black_box(&ours)).expect("decode"));
        });
        let zenc = time(runs.min(5), || {
            std::hint::black_box(zstd::bulk::compress(&raw, ZSTD_LEVEL).expect("zstd"));
        });
        let zdec = time(runs, || {
            std::hint::black_box(zstd::bulk::decompress(&zstd, raw.len()).expect("zstd"));
        });
        println!(
            "speed, MB/s of raw (median / p90-slowest): encode {:.0} / {:.0} (target {TARGET_ENCODE_MBPS}), decode {:.0} / {:.0} (target {TARGET_DECODE_MBPS}); zstd-{ZSTD_LEVEL} compress {:.1}, decompress {:.0}",
            mbps(raw.len(), enc.median_s),
            mbps(raw.len(), enc.p90_s),
            mbps(raw.len(), dec.median_s),
            mbps(raw.len(), dec.p90_s),
            mbps(raw.len(), zenc.median_s),
            mbps(raw.len(), zdec.median_s),
        );
        let r_raw = raw.len() as f64 / ours.len() as f64;
        let r_zstd = zstd.len() as f64 / ours.len() as f64;
        println!(
            "targets: raw/ours {r_raw:.2} ≥ {TARGET_RATIO_RAW} {}, zstd/ours {r_zstd:.2} ≥ {TARGET_RATIO_ZSTD} {}",
            if r_raw >= TARGET_RATIO_RAW {
                "met"
            } else {
                "MISSED"
            },
            if r_zstd >= TARGET_RATIO_ZSTD {
                "met"
            } else {
                "MISSED"
            },
        );
        println!();
    }
    println!("== real-run submaps: PENDING (needs the SLAM core's maps)");
    println!(
        "== ATE of a map decoded from a trimmed submap vs untrimmed: PENDING (needs the SLAM core's relocalisation and tracking)"
    );
}

fn section(st: &map_codec::Stats, name: &str) -> usize {
    st.sections
        .iter()
        .find(|s| s.name == name)
        .map(|s| s.bytes)
        .unwrap_or(0)
}
