//! A synthetic run for the tests and the benchmark: rendered frames of a `synth` sequence, ORB
//! features, a two-keyframe initial map built from ground truth (which fixes scale and gauge),
//! and an "oracle" tracker (ground-truth pose plus small noise; associations by projecting the
//! current map with that pose and matching descriptors in a radius, as tracking's
//! `SearchByProjection` does) feeding keyframes to a [`LocalMapper`].
#![allow(dead_code)]

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use features::bow::Vocabulary;
use features::matching::{ProjectedQuery, TH_HIGH, TH_LOW, hamming, search_by_projection};
use features::{GrayView, OrbConfig, OrbExtractor};
use local_ba::{LocalMapper, LocalMappingSettings, StepReport};
use map::{Keyframe, KeyframeFeatures, KeyframeId, Map, MapPointId, MappingInput, PointStatistics};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use synth::{DepthImage, SyntheticSequence};

/// The warehouse loop at a quarter of its nominal speed (1.2 m/s → 1 cm per frame), so that a
/// schedule can place keyframes both at normal spacing and on a near-hovering stretch.
pub const SPEC: &str = "warehouse-loop?frames=";
pub const SLOWDOWN: usize = 4;
/// Frames between the two keyframes of the initial map (24 cm baseline at 1 cm/frame).
pub const INIT_GAP: usize = 24;
/// Frames between keyframes in normal motion (16 cm).
pub const KEYFRAME_GAP: usize = 32;
/// The hovering stretch: keyframes one frame (1 cm) apart.
pub const HOVER_KEYFRAMES: usize = 6;
/// Oracle pose noise: what a good tracker leaves after pose optimisation (~0.5 px at 500 px
/// focal length).
pub const POSE_NOISE_TRANSLATION: f64 = 0.002;
pub const POSE_NOISE_ROTATION_DEG: f64 = 0.05;
/// Tracking's projection search: radius 4 px × scale^octave (ORB-SLAM's `SearchByProjection`
/// with th = 1 for a non-frontal view), Lowe ratio 0.8 over `TH_HIGH`.
const TRACK_RADIUS_PX: f64 = 4.0;
const TRACK_RATIO: f32 = 0.8;
/// ORB-SLAM's `isInFrustum` viewing-angle limit (cos 60°).
const TRACK_MIN_VIEW_COSINE: f64 = 0.5;
/// The initial map's matches: radius and depth agreement with the second view's depth image.
const INIT_RADIUS_PX: f64 = 3.0;
const INIT_DEPTH_AGREEMENT: f64 = 0.02;

pub fn sequence() -> SyntheticSequence {
    let base: synth::SyntheticSpec = "warehouse-loop".parse().unwrap();
    let spec: synth::SyntheticSpec = format!("{SPEC}{}", base.frames * SLOWDOWN).parse().unwrap();
    SyntheticSequence::new(&spec).unwrap()
}

/// Frame indices of the keyframes: the initial pair, `normal_before` keyframes at normal
/// spacing, the hover stretch, then `normal_after` more at normal spacing.
pub fn schedule(normal_before: usize, hover: usize, normal_after: usize) -> Vec<usize> {
    let mut frames = vec![0, INIT_GAP];
    let mut next = INIT_GAP;
    for _ in 0..normal_before {
        next += KEYFRAME_GAP;
        frames.push(next);
    }
    for _ in 0..hover {
        next += 1;
        frames.push(next);
    }
    for _ in 0..normal_after {
        next += KEYFRAME_GAP;
        frames.push(next);
    }
    frames
}

/// A rendered frame with its features and ground truth.
pub struct Rendered {
    pub index: usize,
    pub timestamp: f64,
    pub world_from_camera: Isometry3<f64>,
    pub features: Arc<KeyframeFeatures>,
}

/// Renders and extracts the frames (cached: several tests share the sequence).
pub struct Frames {
    pub sequence: SyntheticSequence,
    cache: Mutex<HashMap<usize, Arc<Rendered>>>,
    depth: Mutex<HashMap<usize, Arc<DepthImage>>>,
}

impl Frames {
    pub fn new() -> Self {
        Self {
            sequence: sequence(),
            cache: Mutex::new(HashMap::new()),
            depth: Mutex::new(HashMap::new()),
        }
    }

    pub fn get(&self, index: usize) -> Arc<Rendered> {
        if let Some(r) = self.cache.lock().unwrap().get(&index) {
            return Arc::clone(r);
        }
        let image = self.sequence.render(index);
        let camera = self.sequence.camera();
        let mut extractor = OrbExtractor::new(OrbConfig::default()).unwrap();
        let features = extractor
            .extract(GrayView::from_image(&image).unwrap(), Some(&camera))
            .unwrap();
        let rendered = Arc::new(Rendered {
            index,
            timestamp: self.sequence.timestamp(index),
            world_from_camera: self.sequence.world_from_camera(index),
            features: Arc::new(KeyframeFeatures::new(camera, features)),
        });
        self.cache
            .lock()
            .unwrap()
            .insert(index, Arc::clone(&rendered));
        rendered
    }

    /// Renders the frames in parallel into the cache.
    pub fn prefetch(&self, indices: &[usize]) {
        std::thread::scope(|s| {
            let chunks: Vec<&[usize]> = indices.chunks(indices.len().div_ceil(2).max(1)).collect();
            for chunk in chunks {
                s.spawn(move || {
                    for &i in chunk {
                        self.get(i);
                    }
                });
            }
        });
    }

    pub fn depth(&self, index: usize) -> Arc<DepthImage> {
        if let Some(d) = self.depth.lock().unwrap().get(&index) {
            return Arc::clone(d);
        }
        let d = Arc::new(self.sequence.render_depth(index));
        self.depth.lock().unwrap().insert(index, Arc::clone(&d));
        d
    }

    /// Ground-truth depth at a pixel (nearest pixel), if something is there.
    pub fn depth_at(&self, index: usize, pixel: &Point2<f64>) -> Option<f64> {
        let depth = self.depth(index);
        let (u, v) = (pixel.x.round(), pixel.y.round());
        if u < 0.0 || v < 0.0 || u >= f64::from(depth.width()) || v >= f64::from(depth.height()) {
            return None;
        }
        let z = f64::from(depth.get_pixel(u as u32, v as u32).0[0]);
        z.is_finite().then_some(z)
    }
}

/// The project's default vocabulary (`fixtures/vocabulary`), loaded once.
pub fn vocabulary() -> Arc<Vocabulary> {
    static VOCABULARY: std::sync::OnceLock<Arc<Vocabulary>> = std::sync::OnceLock::new();
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../fixtures/vocabulary/edgeslam2-k10-l5.voc"
    );
    Arc::clone(VOCABULARY.get_or_init(|| Arc::new(Vocabulary::load(path).unwrap())))
}

/// A mapper with the default vocabulary, as the pipeline runs it.
pub fn mapper(settings: LocalMappingSettings) -> LocalMapper {
    LocalMapper::with_vocabulary(settings, vocabulary())
}

pub fn keyframe_id(frame: usize) -> KeyframeId {
    // Frame indices as ids: increasing but not contiguous, as a real tracker's may be.
    KeyframeId(frame as u64)
}

/// The initial map from ground truth: both keyframes at their true poses; points at the true
/// depth of the first view's features that are re-detected in the second view where its depth
/// image agrees (visible, not occluded).
pub fn initial_map(frames: &Frames, first: usize, second: usize) -> Map {
    let a = frames.get(first);
    let b = frames.get(second);
    let mut map = Map::new();
    let (id_a, id_b) = (keyframe_id(first), keyframe_id(second));
    let pose_a = a.world_from_camera.inverse();
    let pose_b = b.world_from_camera.inverse();
    map.insert_keyframe(Keyframe::new(
        id_a,
        a.index,
        a.timestamp,
        pose_a,
        Arc::clone(&a.features),
    ))
    .unwrap();
    map.insert_keyframe(Keyframe::new(
        id_b,
        b.index,
        b.timestamp,
        pose_b,
        Arc::clone(&b.features),
    ))
    .unwrap();
    let fa = &a.features.features;
    let fb = &b.features.features;
    let camera = a.features.camera;
    let scale = f64::from(fa.scale_factor);
    let mut used_b = vec![false; fb.len()];
    for i in 0..fa.len() {
        let pixel = fa.undistorted[i];
        let Some(z) = frames.depth_at(first, &pixel) else {
            continue;
        };
        let n = multiview::normalised_of_pixel(&camera, &pixel);
        let world = a.world_from_camera * Point3::new(n.x * z, n.y * z, z);
        let in_b = pose_b * world;
        let Some(projected) = multiview::project_ideal(&camera, &in_b) else {
            continue;
        };
        let Some(zb) = frames.depth_at(second, &projected) else {
            continue;
        };
        if (zb - in_b.z).abs() > INIT_DEPTH_AGREEMENT * in_b.z {
            continue;
        }
        let octave = fa.keypoints[i].octave;
        let radius = INIT_RADIUS_PX * scale.powi(i32::from(octave));
        let candidates = b.features.grid.features_in_area(
            projected.x as f32,
            projected.y as f32,
            radius as f32,
            octave.saturating_sub(1),
            octave + 1,
        );
        let best = candidates
            .into_iter()
            .filter(|&j| !used_b[j])
            .map(|j| (hamming(&fa.descriptors[i], &fb.descriptors[j]), j))
            .min();
        if let Some((d, j)) = best
            && d <= TH_LOW
        {
            used_b[j] = true;
            map.create_point(world, &[(id_a, i), (id_b, j)]).unwrap();
        }
    }
    map.update_connections(id_a).unwrap();
    map.update_connections(id_b).unwrap();
    map
}

/// Ground truth plus Gaussian noise.
pub fn noisy_pose(world_from_camera: &Isometry3<f64>, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    let mut gaussian = || {
        let u1: f64 = rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    let t = Vector3::new(gaussian(), gaussian(), gaussian()) * POSE_NOISE_TRANSLATION;
    let r = Vector3::new(gaussian(), gaussian(), gaussian()) * POSE_NOISE_ROTATION_DEG.to_radians();
    let noise = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(r));
    (world_from_camera * noise).inverse()
}

/// The oracle tracker's associations and point counters for a frame at `camera_from_world`.
pub fn track(
    map: &Map,
    frame: &Rendered,
    camera_from_world: &Isometry3<f64>,
) -> (Vec<Option<MapPointId>>, Vec<PointStatistics>) {
    let f = &frame.features.features;
    let camera = &frame.features.camera;
    let scale = f64::from(f.scale_factor);
    let center = multiview::camera_center(camera_from_world);
    let mut ids = Vec::new();
    let mut predicted = Vec::new();
    let mut descriptors = Vec::new();
    for p in map.points() {
        let in_camera = camera_from_world * p.position;
        let Some(pixel) = multiview::project_ideal(camera, &in_camera) else {
            continue;
        };
        if !camera.contains(&pixel, 0.0) {
            continue;
        }
        let ray = p.position - center;
        let distance = ray.norm();
        if distance < 0.8 * p.min_distance || distance > 1.2 * p.max_distance {
            continue;
        }
        if ray.dot(&p.normal) < TRACK_MIN_VIEW_COSINE * distance {
            continue;
        }
        let octave = p.predict_octave(distance, scale, f.n_levels);
        ids.push(p.id);
        predicted.push((pixel, octave));
        descriptors.push(p.descriptor);
    }
    let queries: Vec<ProjectedQuery<'_>> = predicted
        .iter()
        .zip(&descriptors)
        .map(|(&(pixel, octave), descriptor)| ProjectedQuery {
            descriptor,
            x: pixel.x as f32,
            y: pixel.y as f32,
            radius: (TRACK_RADIUS_PX * scale.powi(i32::from(octave))) as f32,
            min_octave: octave.saturating_sub(1),
            max_octave: octave,
        })
        .collect();
    let matches = search_by_projection(
        &queries,
        &frame.features.grid,
        &f.descriptors,
        TH_HIGH,
        TRACK_RATIO,
    );
    let mut associations = vec![None; f.len()];
    let mut found = vec![false; ids.len()];
    for m in matches {
        let (q, t) = (m.query as usize, m.train as usize);
        // Tracking's pose optimisation drops matches with χ² > 5.991 at the optimised pose.
        let sigma2 = multiview::sigma2_of_octave(scale, f.keypoints[t].octave);
        let residual2 = (f.undistorted[t] - predicted[q].0).norm_squared();
        if residual2 / sigma2 > multiview::CHI2_2DOF_95 {
            continue;
        }
        associations[t] = Some(ids[q]);
        found[q] = true;
    }
    let statistics = ids
        .iter()
        .zip(&found)
        .map(|(&point, &f)| PointStatistics {
            point,
            visible: 1,
            found: u32::from(f),
        })
        .collect();
    (associations, statistics)
}

/// One recorded step of a run.
pub struct Step {
    pub frame: usize,
    pub report: StepReport,
    /// Keyframe poses before the step.
    pub poses_before: HashMap<KeyframeId, Isometry3<f64>>,
    /// Keyframe poses after the step.
    pub poses_after: HashMap<KeyframeId, Isometry3<f64>>,
    pub invariants: Result<(), String>,
    pub tracked: usize,
}

fn poses(map: &Map) -> HashMap<KeyframeId, Isometry3<f64>> {
    map.keyframes()
        .map(|k| (k.id, k.camera_from_world))
        .collect()
}

/// Drives a mapper keyframe by keyframe with the oracle tracker.
pub struct Runner<'a> {
    frames: &'a Frames,
    rng: ChaCha8Rng,
    pub mapper: LocalMapper,
    pub steps: Vec<Step>,
    /// Points of the initial map have ids below this.
    pub initial_points: u64,
}

impl<'a> Runner<'a> {
    /// A mapper that has taken the ground-truth initial map of frames `first` and `second`.
    pub fn new(
        frames: &'a Frames,
        first: usize,
        second: usize,
        mut mapper: LocalMapper,
        seed: u64,
    ) -> Self {
        let initial = initial_map(frames, first, second);
        let initial_points = initial.points().map(|p| p.id.0 + 1).max().unwrap_or(0);
        let snapshot = mapper
            .process(MappingInput::Initial(Box::new(initial)))
            .unwrap()
            .expect("an initial map is published");
        assert_eq!(snapshot.n_keyframes(), 2);
        Self {
            frames,
            rng: ChaCha8Rng::seed_from_u64(seed),
            mapper,
            steps: Vec::new(),
            initial_points,
        }
    }

    /// The keyframe message tracking would send for frame `index`.
    pub fn message(&mut self, index: usize) -> (MappingInput, usize) {
        let frame = self.frames.get(index);
        let pose = noisy_pose(&frame.world_from_camera, &mut self.rng);
        let (associations, statistics) = track(self.mapper.map(), &frame, &pose);
        let tracked = associations.iter().flatten().count();
        let mut keyframe = Keyframe::new(
            keyframe_id(index),
            index,
            frame.timestamp,
            pose,
            Arc::clone(&frame.features),
        );
        keyframe.set_associations(associations);
        let message = MappingInput::Keyframe {
            keyframe: Box::new(keyframe),
            statistics,
        };
        (message, tracked)
    }

    /// Tracks frame `index` and runs one local-mapping step on it.
    pub fn step(&mut self, index: usize) -> &Step {
        let (message, tracked) = self.message(index);
        let poses_before = poses(self.mapper.map());
        let snapshot = self
            .mapper
            .process(message)
            .unwrap()
            .expect("a keyframe step publishes a snapshot");
        assert_eq!(snapshot.n_points(), self.mapper.map().n_points());
        self.steps.push(Step {
            frame: index,
            report: self.mapper.last_step().clone(),
            poses_before,
            poses_after: poses(self.mapper.map()),
            invariants: self
                .mapper
                .map()
                .check_invariants()
                .map_err(|e| e.to_string()),
            tracked,
        });
        self.steps.last().expect("just pushed")
    }
}

/// A finished run.
pub struct Run {
    pub mapper: LocalMapper,
    pub steps: Vec<Step>,
    pub initial_points: u64,
}

/// Feeds the schedule's keyframes through a mapper.
pub fn run(frames: &Frames, schedule: &[usize], mapper: LocalMapper, seed: u64) -> Run {
    frames.prefetch(schedule);
    let mut runner = Runner::new(frames, schedule[0], schedule[1], mapper, seed);
    for &index in &schedule[2..] {
        runner.step(index);
    }
    Run {
        mapper: runner.mapper,
        steps: runner.steps,
        initial_points: runner.initial_points,
    }
}

/// Relative depth error of each map point against the scene: the point's depth in the ground
/// truth camera of its reference keyframe versus the rendered depth where it projects.
pub fn depth_errors(frames: &Frames, map: &Map, filter: impl Fn(MapPointId) -> bool) -> Vec<f64> {
    let mut errors = Vec::new();
    for p in map.points().filter(|p| filter(p.id)) {
        let frame_index = p.reference_keyframe.0 as usize;
        let gt = frames.sequence.world_from_camera(frame_index).inverse();
        let in_camera = gt * p.position;
        let camera = frames.sequence.camera();
        let Some(pixel) = multiview::project_ideal(&camera, &in_camera) else {
            errors.push(f64::INFINITY);
            continue;
        };
        let Some(z) = frames.depth_at(frame_index, &pixel) else {
            errors.push(f64::INFINITY);
            continue;
        };
        errors.push((in_camera.z - z).abs() / z);
    }
    errors
}

pub fn percentile(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// Pairs of live points closer than `relative` × their depth in the first one's reference
/// keyframe whose descriptors are within `TH_LOW` and that no keyframe observes both: the same
/// scene feature mapped twice, which fusion should have merged. (Pairs a keyframe sees both of
/// are the same corner detected at two octaves or by two neighbouring features; fusion never
/// merges those, in ORB-SLAM neither, because a keyframe observes a point once.)
pub fn duplicate_pairs(map: &Map, relative: f64) -> usize {
    let points: Vec<&map::MapPoint> = map.points().collect();
    // Bucket by a coarse grid so the pair search is not quadratic.
    let cell = 0.25;
    let key = |p: &Point3<f64>| {
        (
            (p.x / cell).floor() as i64,
            (p.y / cell).floor() as i64,
            (p.z / cell).floor() as i64,
        )
    };
    let mut grid: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        grid.entry(key(&p.position)).or_default().push(i);
    }
    let mut pairs = 0;
    for (i, p) in points.iter().enumerate() {
        let Some(kf) = map.keyframe(p.reference_keyframe) else {
            continue;
        };
        let depth = (kf.camera_from_world * p.position).z.abs();
        let radius = relative * depth;
        let (cx, cy, cz) = key(&p.position);
        let reach = (radius / cell).ceil() as i64;
        for dx in -reach..=reach {
            for dy in -reach..=reach {
                for dz in -reach..=reach {
                    let Some(list) = grid.get(&(cx + dx, cy + dy, cz + dz)) else {
                        continue;
                    };
                    for &j in list {
                        if j <= i {
                            continue;
                        }
                        let q = points[j];
                        if (q.position - p.position).norm() < radius
                            && hamming(&p.descriptor, &q.descriptor) <= TH_LOW
                        {
                            let shared = p
                                .observations()
                                .keys()
                                .any(|k| q.observations().contains_key(k));
                            if !shared {
                                pairs += 1;
                            }
                        }
                    }
                }
            }
        }
    }
    pairs
}
