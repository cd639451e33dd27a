//! The payloads the policies send, and their decoders (untrusted input: bounds-checked, never
//! panicking, allocation bounded by the input's length).

use std::collections::BTreeMap;
use std::sync::Arc;

use features::{Features, KeyPoint};
use geometry::{Distortion, PinholeCamera};
use map::{
    CulledKeyframe, Keyframe, KeyframeFeatures, KeyframeId, KeyframeParts, Map, MapParts,
    MapPointId, MappingInput, PointParts, PointStatistics,
};
use nalgebra::{Point2, Point3, Vector3};

use crate::PayloadError;
use crate::wire::{Reader, Writer};

/// Version byte at the head of every payload of this module.
pub const PAYLOAD_VERSION: u8 = 1;

/// ORB's patch diameter at level 0 (`KeyPoint::size` is this times the level scale).
const ORB_PATCH_DIAMETER_PX: f32 = 31.0;

fn check_version(r: &mut Reader<'_>, what: &'static str) -> Result<(), PayloadError> {
    let v = r.u8()?;
    if v == PAYLOAD_VERSION {
        Ok(())
    } else {
        Err(PayloadError::Version { what, got: v })
    }
}

/// Why a submap went up (the paper's events, plus the end of a run).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u8)]
pub enum UploadEvent {
    /// Event 1: a loop candidate; everything not yet synced.
    Loop = 1,
    /// Event 2: the stable submap exceeded its size.
    Stable = 2,
    /// Event 3: tracking lost, relocalisation failed, a new map: the old one, whole.
    NewMap = 3,
    /// The end of a run: whatever is not yet on the edge.
    Final = 4,
    /// Points that trimming left out of earlier uploads, with the features that observe them:
    /// added to the keyframes the edge holds instead of replacing them (so that the rest of
    /// each keyframe need not go up twice).
    Supplement = 5,
}

impl UploadEvent {
    fn from_byte(b: u8) -> Option<Self> {
        [
            Self::Loop,
            Self::Stable,
            Self::NewMap,
            Self::Final,
            Self::Supplement,
        ]
        .into_iter()
        .find(|e| *e as u8 == b)
    }
}

/// A codec submap plus what the device erased since the last upload.
#[derive(Clone, Debug, PartialEq)]
pub struct SubmapUpload {
    pub event: UploadEvent,
    pub map_id: u32,
    pub removed_keyframes: Vec<u64>,
    pub removed_points: Vec<u64>,
    /// `map_codec` container bytes.
    pub codec: Vec<u8>,
}

impl SubmapUpload {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::default();
        w.u8(PAYLOAD_VERSION);
        w.u8(self.event as u8);
        w.u32(self.map_id);
        for list in [&self.removed_keyframes, &self.removed_points] {
            w.len(list.len());
            for id in list {
                w.u64(*id);
            }
        }
        w.raw(&self.codec);
        w.bytes
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, PayloadError> {
        let mut r = Reader::new(bytes, "submap upload");
        check_version(&mut r, "submap upload")?;
        let event_byte = r.u8()?;
        let event = UploadEvent::from_byte(event_byte).ok_or(PayloadError::Invalid {
            what: "submap upload",
            why: format!("unknown event {event_byte}"),
        })?;
        let map_id = r.u32()?;
        let mut lists = [Vec::new(), Vec::new()];
        for list in &mut lists {
            let n = r.len(8)?;
            list.reserve(n);
            for _ in 0..n {
                list.push(r.u64()?);
            }
        }
        let [removed_keyframes, removed_points] = lists;
        Ok(Self {
            event,
            map_id,
            removed_keyframes,
            removed_points,
            codec: r.rest().to_vec(),
        })
    }
}

/// A map sent down (the edge's local map for `periodic`; a corrected map later): a codec
/// submap of `map_id`.
#[derive(Clone, Debug, PartialEq)]
pub struct MapUpdate {
    pub map_id: u32,
    /// The newest keyframe the edge had processed when it cut the update.
    pub newest_keyframe: u64,
    pub codec: Vec<u8>,
}

impl MapUpdate {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::default();
        w.u8(PAYLOAD_VERSION);
        w.u32(self.map_id);
        w.u64(self.newest_keyframe);
        w.raw(&self.codec);
        w.bytes
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, PayloadError> {
        let mut r = Reader::new(bytes, "map update");
        check_version(&mut r, "map update")?;
        let map_id = r.u32()?;
        let newest_keyframe = r.u64()?;
        Ok(Self {
            map_id,
            newest_keyframe,
            codec: r.rest().to_vec(),
        })
    }
}

/// Tag after the version byte of a [`LoopCorrection`] (a map update of another kind never
/// reads as one).
const LOOP_CORRECTION_TAG: &[u8; 4] = b"LOOP";

/// A loop the edge verified and corrected, down to the agent as a map update: the corrected
/// poses and positions of what the edge had, and the points it fused
/// ([`map::Map::apply_correction`] applies it on the device).
#[derive(Clone, Debug, PartialEq)]
pub struct LoopCorrection {
    pub map_id: u32,
    /// The edge's version of the map after the correction (increases per map).
    pub version: u64,
    pub query: u64,
    pub candidate: u64,
    pub correction: map::MapCorrection,
}

impl LoopCorrection {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::default();
        w.u8(PAYLOAD_VERSION);
        w.raw(LOOP_CORRECTION_TAG);
        w.u32(self.map_id);
        w.u64(self.version);
        w.u64(self.query);
        w.u64(self.candidate);
        let c = &self.correction;
        w.len(c.keyframes.len());
        for (id, pose) in &c.keyframes {
            w.u64(id.0);
            w.pose(pose);
        }
        w.len(c.points.len());
        for (id, p) in &c.points {
            w.u64(id.0);
            for v in [p.x, p.y, p.z] {
                w.f32(v as f32);
            }
        }
        w.len(c.fused.len());
        for (duplicate, survivor) in &c.fused {
            w.u64(duplicate.0);
            w.u64(survivor.0);
        }
        w.bytes
    }

    /// Whether `bytes` is a loop correction (rather than another kind of map update).
    pub fn is_one(bytes: &[u8]) -> bool {
        bytes.get(1..5) == Some(LOOP_CORRECTION_TAG.as_slice())
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, PayloadError> {
        let what = "loop correction";
        let mut r = Reader::new(bytes, what);
        check_version(&mut r, what)?;
        if &r.array::<4>()? != LOOP_CORRECTION_TAG {
            return Err(PayloadError::Invalid {
                what,
                why: "not a loop correction".into(),
            });
        }
        let map_id = r.u32()?;
        let version = r.u64()?;
        let query = r.u64()?;
        let candidate = r.u64()?;
        let mut correction = map::MapCorrection::default();
        let n = r.len(8 + 56)?;
        for _ in 0..n {
            let id = KeyframeId(r.u64()?);
            let pose = r.pose()?;
            correction.keyframes.insert(id, pose);
        }
        let n = r.len(8 + 12)?;
        for _ in 0..n {
            let id = MapPointId(r.u64()?);
            let mut v = [0.0f64; 3];
            for x in &mut v {
                let f = r.f32()?;
                if !f.is_finite() {
                    return Err(PayloadError::Invalid {
                        what,
                        why: format!("position of {id} is not finite"),
                    });
                }
                *x = f64::from(f);
            }
            correction.points.insert(id, Point3::new(v[0], v[1], v[2]));
        }
        let n = r.len(16)?;
        for _ in 0..n {
            correction
                .fused
                .push((MapPointId(r.u64()?), MapPointId(r.u64()?)));
        }
        r.finish()?;
        Ok(Self {
            map_id,
            version,
            query,
            candidate,
            correction,
        })
    }
}

/// Session control.
#[derive(Clone, Debug, PartialEq)]
pub enum Control {
    /// First message of a session: which policy the agent runs.
    Hello { policy: String },
    /// The edge applied (or refused) up messages through `through` (cumulative);
    /// `delays_us`: per newly applied message, its sequence and stamp → applied (µs).
    Ack {
        through: u64,
        delays_us: Vec<(u64, u64)>,
    },
    /// The agent asks for the local map (`periodic`), having sent keyframes through
    /// `newest_keyframe`.
    RequestMap { newest_keyframe: u64 },
    /// Mapit's pull: the agent asks for the edge's operations since the last pull.
    Pull,
    /// The agent has sent everything it will send.
    Bye,
    /// Event 1's hint, after the upload it caused: the mobile's loop detector found
    /// `candidates` (best first) for keyframe `query` of map `map_id`; the edge verifies them.
    /// The camera is the agent's (the edge rebuilds keyframes from the submaps with it).
    LoopCandidate {
        map_id: u32,
        query: u64,
        candidates: Vec<u64>,
        camera: PinholeCamera,
    },
}

impl Control {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::default();
        w.u8(PAYLOAD_VERSION);
        match self {
            Control::Hello { policy } => {
                w.u8(1);
                w.len(policy.len());
                w.raw(policy.as_bytes());
            }
            Control::Ack { through, delays_us } => {
                w.u8(2);
                w.u64(*through);
                w.len(delays_us.len());
                for (s, d) in delays_us {
                    w.u64(*s);
                    w.u64(*d);
                }
            }
            Control::RequestMap { newest_keyframe } => {
                w.u8(3);
                w.u64(*newest_keyframe);
            }
            Control::Pull => w.u8(4),
            Control::Bye => w.u8(5),
            Control::LoopCandidate {
                map_id,
                query,
                candidates,
                camera,
            } => {
                w.u8(6);
                w.u32(*map_id);
                w.u64(*query);
                w.len(candidates.len());
                for c in candidates {
                    w.u64(*c);
                }
                write_camera(&mut w, camera);
            }
        }
        w.bytes
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, PayloadError> {
        let mut r = Reader::new(bytes, "control");
        check_version(&mut r, "control")?;
        let c = match r.u8()? {
            1 => {
                let n = r.len(1)?;
                let mut s = Vec::with_capacity(n);
                for _ in 0..n {
                    s.push(r.u8()?);
                }
                Control::Hello {
                    policy: String::from_utf8(s).map_err(|_| PayloadError::Invalid {
                        what: "control",
                        why: "policy name is not UTF-8".into(),
                    })?,
                }
            }
            2 => {
                let through = r.u64()?;
                let n = r.len(16)?;
                let mut delays_us = Vec::with_capacity(n);
                for _ in 0..n {
                    delays_us.push((r.u64()?, r.u64()?));
                }
                Control::Ack { through, delays_us }
            }
            3 => Control::RequestMap {
                newest_keyframe: r.u64()?,
            },
            4 => Control::Pull,
            5 => Control::Bye,
            6 => {
                let map_id = r.u32()?;
                let query = r.u64()?;
                let n = r.len(8)?;
                let mut candidates = Vec::with_capacity(n);
                for _ in 0..n {
                    candidates.push(r.u64()?);
                }
                let camera = read_camera(&mut r)?;
                Control::LoopCandidate {
                    map_id,
                    query,
                    candidates,
                    camera,
                }
            }
            t => {
                return Err(PayloadError::Invalid {
                    what: "control",
                    why: format!("unknown control tag {t}"),
                });
            }
        };
        r.finish()?;
        Ok(c)
    }
}

// ---- periodic: tracking's messages to local mapping, shipped to the edge ----

fn write_camera(w: &mut Writer, c: &PinholeCamera) {
    w.u32(c.width);
    w.u32(c.height);
    for v in [
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        c.distortion.k1,
        c.distortion.k2,
        c.distortion.p1,
        c.distortion.p2,
        c.distortion.k3,
    ] {
        w.f64(v);
    }
}

fn read_camera(r: &mut Reader<'_>) -> Result<PinholeCamera, PayloadError> {
    let width = r.u32()?;
    let height = r.u32()?;
    let mut v = [0.0; 9];
    for x in &mut v {
        *x = r.finite_f64("camera")?;
    }
    PinholeCamera::new(
        width,
        height,
        v[0],
        v[1],
        v[2],
        v[3],
        Distortion {
            k1: v[4],
            k2: v[5],
            p1: v[6],
            p2: v[7],
            k3: v[8],
        },
    )
    .map_err(|e| PayloadError::Invalid {
        what: "camera",
        why: e.to_string(),
    })
}

/// Per feature: x, y, angle, response (f32), octave (u8), descriptor (32).
const FEATURE_BYTES: usize = 4 * 4 + 1 + 32;

fn write_features(w: &mut Writer, f: &KeyframeFeatures) {
    write_camera(w, &f.camera);
    let feats = &f.features;
    w.f32(feats.scale_factor);
    w.len(feats.n_levels);
    w.len(feats.keypoints.len());
    for (k, d) in feats.keypoints.iter().zip(&feats.descriptors) {
        w.f32(k.x);
        w.f32(k.y);
        w.f32(k.angle);
        w.f32(k.response);
        w.u8(k.octave);
        w.raw(d);
    }
}

fn read_features(r: &mut Reader<'_>) -> Result<Arc<KeyframeFeatures>, PayloadError> {
    let camera = read_camera(r)?;
    let scale_factor = r.f32()?;
    let n_levels = r.u32()? as usize;
    if !(scale_factor.is_finite() && scale_factor > 1.0 && (1..=32).contains(&n_levels)) {
        return Err(PayloadError::Invalid {
            what: "keyframe features",
            why: format!("pyramid {n_levels} levels × {scale_factor}"),
        });
    }
    let n = r.len(FEATURE_BYTES)?;
    let mut features = Features {
        scale_factor,
        n_levels,
        width: camera.width as usize,
        height: camera.height as usize,
        ..Features::default()
    };
    for _ in 0..n {
        let (x, y, angle, response) = (r.f32()?, r.f32()?, r.f32()?, r.f32()?);
        let octave = r.u8()?;
        let descriptor = r.array::<32>()?;
        if !(x.is_finite() && y.is_finite()) || usize::from(octave) >= n_levels {
            return Err(PayloadError::Invalid {
                what: "keyframe features",
                why: format!("keypoint ({x}, {y}) octave {octave}"),
            });
        }
        let undistorted = camera
            .undistort_pixel(&Point2::new(f64::from(x), f64::from(y)))
            .unwrap_or(Point2::new(f64::from(x), f64::from(y)));
        features.keypoints.push(KeyPoint {
            x,
            y,
            size: ORB_PATCH_DIAMETER_PX * scale_factor.powi(i32::from(octave)),
            angle,
            octave,
            response,
        });
        features.undistorted.push(undistorted);
        features.descriptors.push(descriptor);
    }
    Ok(Arc::new(KeyframeFeatures::new(camera, features)))
}

fn write_keyframe(w: &mut Writer, kf: &Keyframe) {
    w.u64(kf.id.0);
    w.u64(kf.frame_index as u64);
    w.f64(kf.timestamp);
    w.pose(&kf.camera_from_world);
    write_features(w, &kf.features);
    let associated: Vec<(usize, MapPointId)> = kf
        .points()
        .iter()
        .enumerate()
        .filter_map(|(i, p)| p.map(|p| (i, p)))
        .collect();
    w.len(associated.len());
    for (i, p) in associated {
        w.len(i);
        w.u64(p.0);
    }
}

fn read_keyframe(r: &mut Reader<'_>) -> Result<Keyframe, PayloadError> {
    let id = KeyframeId(r.u64()?);
    let frame_index = usize::try_from(r.u64()?).unwrap_or(usize::MAX);
    let timestamp = r.finite_f64("timestamp")?;
    let pose = r.pose()?;
    let features = read_features(r)?;
    let n_features = features.len();
    let n = r.len(12)?;
    let mut points = vec![None; n_features];
    for _ in 0..n {
        let i = r.u32()? as usize;
        let p = MapPointId(r.u64()?);
        let slot = points.get_mut(i).ok_or(PayloadError::Invalid {
            what: "keyframe",
            why: format!("association of feature {i} of {n_features}"),
        })?;
        *slot = Some(p);
    }
    let mut kf = Keyframe::new(id, frame_index, timestamp, pose, features);
    kf.set_associations(points);
    Ok(kf)
}

fn write_parts(w: &mut Writer, parts: &MapParts) {
    w.len(parts.keyframes.len());
    for k in &parts.keyframes {
        w.u64(k.id.0);
        w.u64(k.frame_index as u64);
        w.f64(k.timestamp);
        w.pose(&k.camera_from_world);
        w.len(k.covisible.len());
        for (o, wt) in &k.covisible {
            w.u64(o.0);
            w.u32(*wt);
        }
        w.u64(k.parent.map_or(u64::MAX, |p| p.0));
    }
    w.len(parts.points.len());
    for p in &parts.points {
        w.u64(p.id.0);
        for v in p.position.iter().chain(p.normal.iter()) {
            w.f64(*v);
        }
        w.raw(&p.descriptor);
        w.f64(p.min_distance);
        w.f64(p.max_distance);
        w.len(p.observations.len());
        for (k, i) in &p.observations {
            w.u64(k.0);
            w.len(*i);
        }
        w.u64(p.reference_keyframe.0);
        w.u64(p.first_keyframe.0);
        w.u32(p.visible);
        w.u32(p.found);
    }
    w.u64(parts.next_point_id);
    w.u64(parts.origin.map_or(u64::MAX, |o| o.0));
    w.len(parts.replaced.len());
    for (o, s, e) in &parts.replaced {
        w.u64(o.0);
        w.u64(s.0);
        w.u64(*e);
    }
    w.len(parts.culled.len());
    for (k, c) in &parts.culled {
        w.u64(k.0);
        w.u64(c.parent.0);
        w.pose(&c.camera_from_parent);
    }
    w.u64(parts.epoch);
}

fn read_parts(r: &mut Reader<'_>) -> Result<MapParts, PayloadError> {
    let opt = |v: u64| (v != u64::MAX).then_some(KeyframeId(v));
    let n = r.len(84)?;
    let mut keyframes = Vec::with_capacity(n);
    for _ in 0..n {
        let id = KeyframeId(r.u64()?);
        let frame_index = usize::try_from(r.u64()?).unwrap_or(usize::MAX);
        let timestamp = r.finite_f64("timestamp")?;
        let camera_from_world = r.pose()?;
        let m = r.len(12)?;
        let mut covisible = Vec::with_capacity(m);
        for _ in 0..m {
            covisible.push((KeyframeId(r.u64()?), r.u32()?));
        }
        keyframes.push(KeyframeParts {
            id,
            frame_index,
            timestamp,
            camera_from_world,
            covisible,
            parent: opt(r.u64()?),
        });
    }
    let n = r.len(120)?;
    let mut points = Vec::with_capacity(n);
    for _ in 0..n {
        let id = MapPointId(r.u64()?);
        let mut v = [0.0; 6];
        for x in &mut v {
            *x = r.finite_f64("point")?;
        }
        let descriptor = r.array::<32>()?;
        let min_distance = r.finite_f64("distance")?;
        let max_distance = r.finite_f64("distance")?;
        let m = r.len(12)?;
        let mut observations = Vec::with_capacity(m);
        for _ in 0..m {
            observations.push((KeyframeId(r.u64()?), r.u32()? as usize));
        }
        points.push(PointParts {
            id,
            position: Point3::new(v[0], v[1], v[2]),
            descriptor,
            normal: Vector3::new(v[3], v[4], v[5]),
            min_distance,
            max_distance,
            observations,
            reference_keyframe: KeyframeId(r.u64()?),
            first_keyframe: KeyframeId(r.u64()?),
            visible: r.u32()?,
            found: r.u32()?,
        });
    }
    let next_point_id = r.u64()?;
    let origin = opt(r.u64()?);
    let n = r.len(24)?;
    let mut replaced = Vec::with_capacity(n);
    for _ in 0..n {
        replaced.push((MapPointId(r.u64()?), MapPointId(r.u64()?), r.u64()?));
    }
    let n = r.len(72)?;
    let mut culled = Vec::with_capacity(n);
    for _ in 0..n {
        let k = KeyframeId(r.u64()?);
        let parent = KeyframeId(r.u64()?);
        culled.push((
            k,
            CulledKeyframe {
                parent,
                camera_from_parent: r.pose()?,
            },
        ));
    }
    Ok(MapParts {
        keyframes,
        points,
        next_point_id,
        origin,
        replaced,
        culled,
        epoch: r.u64()?,
    })
}

/// Tracking's message to local mapping, as bytes (the `periodic` baseline runs local mapping
/// on the edge). Everything local mapping needs: whole keyframes with every feature.
pub fn encode_mapping_input(map_id: u32, input: &MappingInput) -> Vec<u8> {
    let mut w = Writer::default();
    w.u8(PAYLOAD_VERSION);
    w.u32(map_id);
    match input {
        MappingInput::Initial(map) => {
            w.u8(1);
            let parts = map.to_parts();
            w.len(parts.keyframes.len());
            for k in &parts.keyframes {
                if let Some(kf) = map.keyframe(k.id) {
                    w.u64(k.id.0);
                    write_features(&mut w, &kf.features);
                }
            }
            write_parts(&mut w, &parts);
        }
        MappingInput::Keyframe {
            keyframe,
            statistics,
        } => {
            w.u8(2);
            write_keyframe(&mut w, keyframe);
            w.len(statistics.len());
            for s in statistics {
                w.u64(s.point.0);
                w.u32(s.visible);
                w.u32(s.found);
            }
        }
        MappingInput::Reset => w.u8(3),
    }
    w.bytes
}

/// Decodes [`encode_mapping_input`]; the initial map is checked for consistency.
pub fn decode_mapping_input(bytes: &[u8]) -> Result<(u32, MappingInput), PayloadError> {
    let mut r = Reader::new(bytes, "mapping input");
    check_version(&mut r, "mapping input")?;
    let map_id = r.u32()?;
    let input = match r.u8()? {
        1 => {
            let n = r.len(8 + 88)?;
            let mut features = BTreeMap::new();
            for _ in 0..n {
                let id = KeyframeId(r.u64()?);
                features.insert(id, read_features(&mut r)?);
            }
            let parts = read_parts(&mut r)?;
            let map = Map::from_parts(parts, |id| features.get(&id).cloned()).map_err(|e| {
                PayloadError::Invalid {
                    what: "initial map",
                    why: e.to_string(),
                }
            })?;
            MappingInput::Initial(Box::new(map))
        }
        2 => {
            let keyframe = read_keyframe(&mut r)?;
            let n = r.len(16)?;
            let mut statistics = Vec::with_capacity(n);
            for _ in 0..n {
                statistics.push(PointStatistics {
                    point: MapPointId(r.u64()?),
                    visible: r.u32()?,
                    found: r.u32()?,
                });
            }
            MappingInput::Keyframe {
                keyframe: Box::new(keyframe),
                statistics,
            }
        }
        3 => MappingInput::Reset,
        t => {
            return Err(PayloadError::Invalid {
                what: "mapping input",
                why: format!("unknown tag {t}"),
            });
        }
    };
    r.finish()?;
    Ok((map_id, input))
}
