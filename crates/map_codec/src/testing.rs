//! Realistic synthetic submaps for tests and benchmarks, until real-run submaps exist.
//!
//! A camera flies along a circle inside a cylindrical room whose wall carries the map points;
//! keyframes are taken every `keyframe_spacing_m`. The submap is the middle `keyframes` of a
//! longer run (so points at its ends keep only some of their observations, as in a real
//! upload). What makes the data realistic for the codec:
//!
//! - a point is matched in a keyframe with a probability that falls with the viewing angle to
//!   the view that created it (ORB matching fails under large viewpoint change), so tracks
//!   are a few keyframes long;
//! - an observation descriptor is the point's true descriptor with its *unstable* bits (a
//!   per-point set of intensity comparisons near a tie) flipped at random and its other bits
//!   flipped more often the more the viewpoint differs. The defaults are calibrated to real ORB
//!   (the `features` crate) on `synth` renders associated with ground-truth poses (see the
//!   benchmark): ≈ 25 bits from an observation to its point's descriptor and ≈ 30 between
//!   observations, within the 5–40 bits usual for ORB across nearby views;
//! - the representative descriptor is the medoid of the observations (ORB-SLAM's
//!   `ComputeDistinctiveDescriptors`);
//! - keypoints are ORB-SLAM-like: integer pixel positions at a pyramid level times the level's
//!   f32 scale (1.2^level by repeated f32 multiplication), the level following the point's
//!   distance;
//! - each keyframe also has unassociated features (up to `features_per_keyframe`), which
//!   streamlining drops;
//! - ids increase with creation time with gaps (culled keyframes and points).

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::model::{CovisibilityEdge, Descriptor, Feature, Keyframe, MapPoint, Submap, hamming};

#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticConfig {
    pub seed: u64,
    /// Keyframes in the submap.
    pub keyframes: usize,
    /// Extra keyframes simulated before and after the submap.
    pub margin_keyframes: usize,
    /// Map points on the wall of the room.
    pub scene_points: usize,
    pub room_radius_m: f64,
    pub room_height_m: f64,
    pub trajectory_radius_m: f64,
    pub keyframe_spacing_m: f64,
    pub image_width: u32,
    pub image_height: u32,
    pub focal_px: f64,
    /// Features extracted per keyframe (ORB-SLAM's default is 1000).
    pub features_per_keyframe: usize,
    /// Match probability at the creating viewpoint.
    pub match_probability: f64,
    /// Viewing angle change at which the match probability has fallen to 1/e of its maximum.
    pub match_angle_rad: f64,
    /// Range of the number of unstable bits per point.
    pub unstable_bits: (u32, u32),
    pub unstable_flip_probability: f64,
    /// Flip probability of the stable bits at the creating view and per radian of change.
    pub stable_flip_base: f64,
    pub stable_flip_per_rad: f64,
    pub keypoint_noise_px: f64,
    /// ORB pyramid.
    pub pyramid_levels: u32,
    pub pyramid_scale: f32,
    /// Covisibility edges connect keyframes sharing at least this many points (ORB-SLAM: 15).
    pub covisibility_threshold: u32,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        SyntheticConfig {
            seed: 1,
            keyframes: 24,
            margin_keyframes: 8,
            scene_points: 5_000,
            room_radius_m: 8.0,
            room_height_m: 4.0,
            trajectory_radius_m: 4.0,
            keyframe_spacing_m: 0.35,
            image_width: 640,
            image_height: 480,
            focal_px: 500.0,
            features_per_keyframe: 1000,
            match_probability: 0.85,
            match_angle_rad: 0.45,
            unstable_bits: (24, 64),
            unstable_flip_probability: 0.3,
            stable_flip_base: 0.03,
            stable_flip_per_rad: 0.05,
            keypoint_noise_px: 0.7,
            pyramid_levels: 8,
            pyramid_scale: 1.2,
            covisibility_threshold: 15,
        }
    }
}

fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

fn random_descriptor(rng: &mut ChaCha8Rng) -> Descriptor {
    let mut d = [0u8; 32];
    rng.fill(&mut d[..]);
    d
}

struct ScenePoint {
    position: Vector3<f64>,
    descriptor: Descriptor,
    unstable: Vec<u32>,
}

struct Sighting {
    keyframe: usize,
    pixel: [f64; 2],
    depth: f64,
    direction: Vector3<f64>,
}

/// Builds a synthetic submap (see the module docs).
pub fn synthetic_submap(cfg: &SyntheticConfig) -> Submap {
    synthetic_submap_with_information(cfg).0
}

/// What the generator's own model says the observation descriptors of a synthetic submap
/// carry, in bits: how far below its bytes a descriptor model could go on this data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DescriptorInformation {
    /// −log2 P(observation descriptors | each point's unstable bits and viewing angles): a lower
    /// bound on any lossless code of them (conditioning does not raise entropy), before the
    /// points' own descriptors, which are chosen from all of a point's observations.
    pub given_unstable_bits: f64,
    /// The same with each bit unstable with probability k/256 (k the point's count of unstable
    /// bits) instead of known: what a model must pay that learns the unstable bits from the
    /// observations themselves (an estimate, not a bound).
    pub learning_unstable_bits: f64,
}

/// [`synthetic_submap`] and the information in its observation descriptors.
pub fn synthetic_submap_with_information(cfg: &SyntheticConfig) -> (Submap, DescriptorInformation) {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let scales = crate::keypoints::KeypointLattice {
        scale_factor: cfg.pyramid_scale,
        levels: cfg.pyramid_levels as u8,
    }
    .scales();
    let total = cfg.keyframes + 2 * cfg.margin_keyframes;

    // Scene: points on the cylinder wall.
    let scene: Vec<ScenePoint> = (0..cfg.scene_points)
        .map(|_| {
            let theta = rng.random::<f64>() * std::f64::consts::TAU;
            let z = (rng.random::<f64>() - 0.5) * cfg.room_height_m;
            let r = cfg.room_radius_m * (1.0 + 0.05 * (rng.random::<f64>() - 0.5));
            let k = rng.random_range(cfg.unstable_bits.0..=cfg.unstable_bits.1);
            let mut unstable: Vec<u32> = Vec::new();
            while unstable.len() < k as usize {
                let b = rng.random_range(0..256u32);
                if !unstable.contains(&b) {
                    unstable.push(b);
                }
            }
            ScenePoint {
                position: Vector3::new(r * theta.cos(), r * theta.sin(), z),
                descriptor: random_descriptor(&mut rng),
                unstable,
            }
        })
        .collect();

    // Trajectory: along the circle, looking ahead and slightly outwards, with some wobble.
    let step = cfg.keyframe_spacing_m / cfg.trajectory_radius_m;
    let world_from_camera: Vec<Isometry3<f64>> = (0..total)
        .map(|i| {
            let a = i as f64 * step;
            let centre = Vector3::new(
                cfg.trajectory_radius_m * a.cos(),
                cfg.trajectory_radius_m * a.sin(),
                0.2 * (a * 3.0).sin(),
            );
            let tangent = Vector3::new(-a.sin(), a.cos(), 0.0);
            let outward = Vector3::new(a.cos(), a.sin(), 0.0);
            let forward =
                (tangent + 0.6 * outward + 0.05 * gaussian(&mut rng) * tangent.cross(&outward))
                    .normalize();
            let down = -Vector3::z();
            let right = down.cross(&forward).normalize();
            let down = forward.cross(&right);
            let m = nalgebra::Matrix3::from_columns(&[right, down, forward]);
            let rotation = UnitQuaternion::from_rotation_matrix(
                &nalgebra::Rotation3::from_matrix_unchecked(m),
            );
            Isometry3::from_parts(Translation3::from(centre), rotation)
        })
        .collect();

    // Where each point would be seen.
    let cx = cfg.image_width as f64 / 2.0;
    let cy = cfg.image_height as f64 / 2.0;
    let mut sightings: Vec<Vec<Sighting>> = scene.iter().map(|_| Vec::new()).collect();
    for (k, pose) in world_from_camera.iter().enumerate() {
        let camera_from_world = pose.inverse();
        for (p, sp) in scene.iter().enumerate() {
            let pc = camera_from_world * Point3::from(sp.position);
            if pc.z < 0.5 || pc.z > 12.0 {
                continue;
            }
            let u = cx + cfg.focal_px * pc.x / pc.z;
            let v = cy + cfg.focal_px * pc.y / pc.z;
            if u < 8.0
                || v < 8.0
                || u > cfg.image_width as f64 - 8.0
                || v > cfg.image_height as f64 - 8.0
            {
                continue;
            }
            let direction = (sp.position - pose.translation.vector).normalize();
            sightings[p].push(Sighting {
                keyframe: k,
                pixel: [u, v],
                depth: pc.z,
                direction,
            });
        }
    }

    // Tracks: the point is created at a random sighting and matched in the others with a
    // probability that falls with the viewing angle to the creating view.
    struct Track {
        scene: usize,
        creator: usize,
        matched: Vec<usize>,
    }
    let mut tracks: Vec<Track> = Vec::new();
    for (p, s) in sightings.iter().enumerate() {
        if s.len() < 2 {
            continue;
        }
        let creator = rng.random_range(0..s.len());
        let matched: Vec<usize> = (0..s.len())
            .filter(|&j| {
                let angle = s[j].direction.angle(&s[creator].direction);
                let p_match =
                    cfg.match_probability * (-(angle / cfg.match_angle_rad).powi(2)).exp();
                j == creator || rng.random_bool(p_match.clamp(0.0, 1.0))
            })
            .collect();
        if matched.len() >= 2 {
            tracks.push(Track {
                scene: p,
                creator,
                matched,
            });
        }
    }
    // Creation order: by the first matched keyframe.
    tracks.sort_by_key(|t| sightings[t.scene][t.matched[0]].keyframe);

    let first = cfg.margin_keyframes;
    let last = cfg.margin_keyframes + cfg.keyframes;
    let mut keyframe_ids = Vec::with_capacity(total);
    let mut next_id = 1000u64 + rng.random_range(0..100u64);
    for _ in 0..total {
        keyframe_ids.push(next_id);
        next_id += 1 + if rng.random_bool(0.3) {
            rng.random_range(1..4u64)
        } else {
            0
        };
    }
    let mut keyframes: Vec<Keyframe> = (first..last)
        .map(|k| Keyframe {
            id: keyframe_ids[k],
            camera_from_world: world_from_camera[k].inverse(),
            features: Vec::new(),
            covisibility: Vec::new(),
        })
        .collect();

    let mut information = DescriptorInformation {
        given_unstable_bits: 0.0,
        learning_unstable_bits: 0.0,
    };
    let mut points = Vec::new();
    let mut point_id = 50_000u64 + rng.random_range(0..1000u64);
    let mut point_keyframes: Vec<Vec<usize>> = Vec::new();
    for t in &tracks {
        point_id += 1 + if rng.random_bool(0.4) {
            rng.random_range(1..6u64)
        } else {
            0
        };
        let sp = &scene[t.scene];
        let s = &sightings[t.scene];
        let creator = &s[t.creator];
        let base_level = {
            // ORB-SLAM distributes features over levels ∝ (1/scale)^level.
            let weights: Vec<f64> = (0..cfg.pyramid_levels)
                .map(|l| (1.0 / cfg.pyramid_scale as f64).powi(l as i32))
                .collect();
            let total_w: f64 = weights.iter().sum();
            let mut x = rng.random::<f64>() * total_w;
            let mut level = 0;
            for (l, w) in weights.iter().enumerate() {
                if x < *w {
                    level = l as i32;
                    break;
                }
                x -= w;
            }
            level
        };
        let mut descriptors = Vec::new();
        let mut in_submap = Vec::new();
        for &j in &t.matched {
            let sg = &s[j];
            let angle = sg.direction.angle(&creator.direction);
            let p_stable = (cfg.stable_flip_base + cfg.stable_flip_per_rad * angle).min(0.2);
            let mut d = sp.descriptor;
            for bit in 0..256u32 {
                let unstable = sp.unstable.contains(&bit);
                let p = if unstable {
                    cfg.unstable_flip_probability
                } else {
                    p_stable
                };
                if rng.random_bool(p) {
                    d[(bit / 8) as usize] ^= 1 << (bit % 8);
                }
            }
            descriptors.push(d);
            if (first..last).contains(&sg.keyframe) {
                // Level follows distance relative to the creating view.
                let shift = ((creator.depth / sg.depth).ln() / (cfg.pyramid_scale as f64).ln())
                    .round() as i32;
                let level = (base_level - shift).clamp(0, cfg.pyramid_levels as i32 - 1);
                let scale = scales[level as usize];
                let kp = sg.pixel.map(|pixel| {
                    let pixel = pixel + cfg.keypoint_noise_px * gaussian(&mut rng);
                    (pixel / scale as f64).round() as f32 * scale
                });
                in_submap.push((sg.keyframe - first, kp, descriptors.len() - 1, p_stable));
            }
        }
        if in_submap.is_empty() {
            continue;
        }
        // Each bit of a point's observations: flips of its true value (uniform) with a known
        // probability per observation, 0.3 where the bit is unstable.
        let p_unstable = sp.unstable.len() as f64 / 256.0;
        for bit in 0..256u32 {
            let column_likelihood = |unstable: bool| {
                let (mut given_0, mut given_1) = (1.0f64, 1.0f64);
                for &(_, _, di, p_stable) in &in_submap {
                    let p = if unstable {
                        cfg.unstable_flip_probability
                    } else {
                        p_stable
                    };
                    let set = descriptors[di][(bit / 8) as usize] >> (bit % 8) & 1 == 1;
                    given_0 *= if set { p } else { 1.0 - p };
                    given_1 *= if set { 1.0 - p } else { p };
                }
                0.5 * (given_0 + given_1)
            };
            let (stable, unstable) = (column_likelihood(false), column_likelihood(true));
            information.given_unstable_bits -= if sp.unstable.contains(&bit) {
                unstable
            } else {
                stable
            }
            .log2();
            information.learning_unstable_bits -=
                (p_unstable * unstable + (1.0 - p_unstable) * stable).log2();
        }
        // Medoid of all observation descriptors.
        let medoid = (0..descriptors.len())
            .min_by_key(|&a| {
                let mut ds: Vec<u32> = descriptors
                    .iter()
                    .map(|b| hamming(&descriptors[a], b))
                    .collect();
                ds.sort_unstable();
                ds[ds.len() / 2]
            })
            .unwrap_or(0);
        let noise = Vector3::new(gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng)) * 0.01;
        let position = sp.position + noise;
        points.push(MapPoint {
            id: point_id,
            position: [position.x as f32, position.y as f32, position.z as f32],
            descriptor: descriptors[medoid],
        });
        let mut kfs = Vec::new();
        for (k, kp, di, _) in in_submap {
            keyframes[k].features.push(Feature {
                keypoint: kp,
                descriptor: descriptors[di],
                point_id: Some(point_id),
            });
            kfs.push(k);
        }
        point_keyframes.push(kfs);
    }

    // Unassociated features, then a shuffle (extractors emit features by level and cell).
    for kf in &mut keyframes {
        while kf.features.len() < cfg.features_per_keyframe {
            let level = rng.random_range(0..cfg.pyramid_levels as i32);
            let scale = scales[level as usize];
            let u = rng.random_range(8.0..cfg.image_width as f64 - 8.0);
            let v = rng.random_range(8.0..cfg.image_height as f64 - 8.0);
            kf.features.push(Feature {
                keypoint: [
                    (u / scale as f64).round() as f32 * scale,
                    (v / scale as f64).round() as f32 * scale,
                ],
                descriptor: random_descriptor(&mut rng),
                point_id: None,
            });
        }
        for i in (1..kf.features.len()).rev() {
            let j = rng.random_range(0..=i);
            kf.features.swap(i, j);
        }
    }

    // Covisibility.
    let mut shared: HashMap<(usize, usize), u32> = HashMap::new();
    for kfs in &point_keyframes {
        for (i, &a) in kfs.iter().enumerate() {
            for &b in &kfs[i + 1..] {
                *shared.entry((a, b)).or_default() += 1;
            }
        }
    }
    let mut pairs: Vec<_> = shared.into_iter().collect();
    pairs.sort();
    for ((a, b), w) in pairs {
        if w >= cfg.covisibility_threshold {
            let (ida, idb) = (keyframes[a].id, keyframes[b].id);
            keyframes[a].covisibility.push(CovisibilityEdge {
                keyframe_id: idb,
                weight: w,
            });
            keyframes[b].covisibility.push(CovisibilityEdge {
                keyframe_id: ida,
                weight: w,
            });
        }
    }

    let submap = Submap {
        agent_id: 1,
        map_id: 0,
        epoch: cfg.seed,
        keyframes,
        points,
    };
    (submap, information)
}

/// Summary figures of a submap, to check that synthetic data looks like a real map.
#[derive(Debug, Clone, PartialEq)]
pub struct SubmapSummary {
    pub keyframes: usize,
    pub points: usize,
    pub observations: usize,
    pub mean_observations_per_point: f64,
    pub mean_points_per_keyframe: f64,
    /// Mean Hamming distance from an observation descriptor to its point's descriptor.
    pub mean_distance_to_point: f64,
    /// Mean Hamming distance between consecutive observations of a point.
    pub mean_distance_between_observations: f64,
}

/// `s` with bit 2k + 1 of every descriptor (points' and features') set to bit 2k: strongly
/// correlated bits, as real ORB descriptors have and the generator's do not, for exercising
/// the codec's descriptor contexts.
pub fn with_correlated_bits(mut s: Submap) -> Submap {
    let pair_up = |d: &mut Descriptor| {
        for byte in d.iter_mut() {
            let even = *byte & 0x55;
            *byte = even | (even << 1);
        }
    };
    for p in &mut s.points {
        pair_up(&mut p.descriptor);
    }
    for kf in &mut s.keyframes {
        for f in &mut kf.features {
            pair_up(&mut f.descriptor);
        }
    }
    s
}

pub fn summarise(submap: &Submap) -> SubmapSummary {
    let ids: HashMap<u64, &MapPoint> = submap.points.iter().map(|p| (p.id, p)).collect();
    let mut per_point: HashMap<u64, Vec<Descriptor>> = HashMap::new();
    let mut to_point = 0u64;
    let mut observations = 0usize;
    for kf in &submap.keyframes {
        for f in &kf.features {
            if let Some(pid) = f.point_id
                && let Some(p) = ids.get(&pid)
            {
                to_point += hamming(&f.descriptor, &p.descriptor) as u64;
                observations += 1;
                per_point.entry(pid).or_default().push(f.descriptor);
            }
        }
    }
    let (mut between, mut pairs) = (0u64, 0u64);
    for ds in per_point.values() {
        for w in ds.windows(2) {
            between += hamming(&w[0], &w[1]) as u64;
            pairs += 1;
        }
    }
    SubmapSummary {
        keyframes: submap.keyframes.len(),
        points: submap.points.len(),
        observations,
        mean_observations_per_point: observations as f64 / submap.points.len().max(1) as f64,
        mean_points_per_keyframe: observations as f64 / submap.keyframes.len().max(1) as f64,
        mean_distance_to_point: to_point as f64 / observations.max(1) as f64,
        mean_distance_between_observations: between as f64 / pairs.max(1) as f64,
    }
}

/// Lets the codec use its AVX2 lane coders and BMI2 residual decoding (the default, where the
/// CPU has them) or only the scalar code, which is plain safe Rust and produces the same bytes
/// and submaps: for tests and the fuzz target, which decode every input both ways and compare.
/// Process-wide.
pub fn use_vector_lanes(on: bool) {
    crate::lanes::set_vector(on);
}
