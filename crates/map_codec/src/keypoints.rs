//! Keypoint coordinates.
//!
//! ORB extractors detect FAST corners at integer positions of a pyramid level and report
//! `position · scale[level]` as f32. `scale[level]` is `scale_factor^level` rounded to f32 —
//! by repeated f32 multiplication in ORB-SLAM, from an f64 power in this project's `features`
//! crate; the encoder takes whichever table more keypoints lie on and stores it in the
//! container. A keypoint exactly on the lattice (checked bit for bit) is coded as the level and
//! the integer position, which is lossless and about 3× smaller than a general f32. Other keypoints are
//! coded as lossless f32 or on the quantisation grid. Each keypoint is predicted from the
//! previous observation of the same point (its first one from the previous point's first).

// Axis loops index several parallel per-axis arrays at once.
#![allow(clippy::needless_range_loop)]

use crate::coords::{FloatModel, QuantModel, SymbolTree, quantise};
use crate::entropy::{Bin, Reader, UIntModel, Writer, unzigzag, zigzag};
use crate::error::{DecodeError, DecodeErrorKind, EncodeError};

/// Image pyramid whose lattice the keypoints may lie on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeypointLattice {
    pub scale_factor: f32,
    pub levels: u8,
}

/// ORB-SLAM's default extractor: 8 levels, scale factor 1.2.
pub const ORB_SLAM_LATTICE: KeypointLattice = KeypointLattice {
    scale_factor: 1.2,
    levels: 8,
};

/// Most levels a lattice may declare.
pub const MAX_LATTICE_LEVELS: u8 = 32;
/// Keypoints examined to choose the lattice's scale table.
pub const LATTICE_SAMPLE: usize = 512;

/// A scale a container may declare for a lattice level.
pub(crate) fn valid_lattice_scale(s: f32) -> bool {
    s.is_finite() && s > 0.0 && s <= MAX_LATTICE_SCALE
}

/// Largest per-level scale accepted (4^32 would overflow nothing, but no pyramid goes there).
const MAX_LATTICE_SCALE: f32 = 1e6;

/// Largest integer lattice coordinate (exactly representable in f32).
const LATTICE_LIMIT: i64 = 1 << 24;

impl KeypointLattice {
    /// Per-level scales, as ORB-SLAM computes them (`scale[i] = scale[i − 1] · factor`, f32).
    pub fn scales(&self) -> Vec<f32> {
        let mut s = Vec::with_capacity(self.levels as usize);
        let mut v = 1.0f32;
        for _ in 0..self.levels {
            s.push(v);
            v *= self.scale_factor;
        }
        s
    }

    /// Per-level scales as `(scale_factor as f64)^level` rounded to f32 (the `features` crate).
    pub fn power_scales(&self) -> Vec<f32> {
        (0..self.levels)
            .map(|l| (self.scale_factor as f64).powi(l as i32) as f32)
            .collect()
    }

    /// The scale table (repeated product or rounded power) that more of `keypoints` lie on;
    /// looks at the first [`LATTICE_SAMPLE`] keypoints.
    pub fn best_table(&self, keypoints: impl Iterator<Item = [f32; 2]>) -> Vec<f32> {
        let tables = [self.scales(), self.power_scales()];
        let mut hits = [0usize; 2];
        for kp in keypoints.take(LATTICE_SAMPLE) {
            for (t, table) in tables.iter().enumerate() {
                if Self::locate(table, kp, 0).is_some() {
                    hits[t] += 1;
                }
            }
        }
        let [product, power] = tables;
        if hits[1] > hits[0] { power } else { product }
    }

    pub(crate) fn is_valid(&self) -> bool {
        self.scale_factor.is_finite()
            && self.scale_factor > 1.0
            && self.scale_factor <= 4.0
            && (1..=MAX_LATTICE_LEVELS).contains(&self.levels)
    }

    /// The lattice level and integer position of `kp`, if it lies on the lattice exactly.
    pub(crate) fn locate(
        scales: &[f32],
        kp: [f32; 2],
        first_try: usize,
    ) -> Option<(usize, [i64; 2])> {
        let check = |level: usize| -> Option<[i64; 2]> {
            let s = *scales.get(level)?;
            let mut out = [0i64; 2];
            for a in 0..2 {
                let i = (kp[a] as f64 / s as f64).round();
                if i.is_nan() || i.abs() >= LATTICE_LIMIT as f64 {
                    return None;
                }
                // Through i64, so that −0.0 (which the decoder cannot rebuild) escapes.
                let i = i as i64;
                if ((i as f32) * s).to_bits() != kp[a].to_bits() {
                    return None;
                }
                out[a] = i;
            }
            Some(out)
        };
        if let Some(p) = check(first_try) {
            return Some((first_try, p));
        }
        (0..scales.len())
            .filter(|&l| l != first_try)
            .find_map(|l| check(l).map(|p| (l, p)))
    }
}

/// Integer lattice coordinate nearest to a prediction.
#[inline]
fn lattice_prediction(pred: f32, scale: f32) -> i64 {
    let v = (pred as f64 / scale as f64).round();
    if v.is_finite() {
        v.clamp(-(LATTICE_LIMIT as f64), LATTICE_LIMIT as f64) as i64
    } else {
        0
    }
}

/// Grid index nearest to a prediction (never fails: predictions only shape the code).
#[inline]
fn grid_prediction(pred: f32, step: f64) -> i64 {
    quantise(pred as f64, step, "keypoint").unwrap_or(0)
}

/// What a keypoint is predicted from.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct KeypointPrediction {
    pub(crate) keypoint: [f32; 2],
    /// Lattice level, or the escape mode (= number of levels).
    pub(crate) mode: u32,
}

const STREAMS: usize = 4;
const MODE_CONTEXTS: usize = MAX_LATTICE_LEVELS as usize + 1;

/// Contexts and settings of the keypoint stream. `stream` 0 codes a point's first observation,
/// 1 its second, 2 the later ones, 3 those predicted by projection (whatever their index).
pub(crate) struct KeypointCoder {
    scales: Vec<f32>,
    step: Option<f64>,
    same_mode: [[Bin; MODE_CONTEXTS]; STREAMS],
    mode: [SymbolTree; STREAMS],
    lattice: [[UIntModel; 2]; STREAMS],
    float: [[FloatModel; 2]; STREAMS],
    grid: [[QuantModel; 2]; STREAMS],
}

impl KeypointCoder {
    /// `scales`: the lattice's per-level scales (empty or `None`: no lattice).
    pub(crate) fn new(scales: Option<Vec<f32>>, step: Option<f64>) -> Self {
        KeypointCoder {
            scales: scales.unwrap_or_default(),
            step,
            same_mode: [[Bin::default(); MODE_CONTEXTS]; STREAMS],
            mode: std::array::from_fn(|_| SymbolTree::default()),
            // A point's first keypoint is predicted from another point's: large differences.
            lattice: [
                std::array::from_fn(|_| UIntModel::wide()),
                std::array::from_fn(|_| UIntModel::default()),
                std::array::from_fn(|_| UIntModel::default()),
                std::array::from_fn(|_| UIntModel::default()),
            ],
            float: std::array::from_fn(|_| std::array::from_fn(|_| FloatModel::default())),
            grid: std::array::from_fn(|_| std::array::from_fn(|_| QuantModel::default())),
        }
    }

    fn escape(&self) -> u32 {
        self.scales.len() as u32
    }

    /// Codes `kp`; returns what the decoder will reconstruct (the prediction for the next
    /// keypoint).
    pub(crate) fn encode(
        &mut self,
        w: &mut Writer,
        kp: [f32; 2],
        pred: KeypointPrediction,
        stream: usize,
    ) -> Result<KeypointPrediction, EncodeError> {
        let escape = self.escape();
        let pred_mode = pred.mode.min(escape);
        let mut mode = escape;
        let mut lattice_position = [0i64; 2];
        if !self.scales.is_empty()
            && let Some((level, p)) = KeypointLattice::locate(
                &self.scales,
                kp,
                (pred_mode as usize).min(self.scales.len() - 1),
            )
        {
            mode = level as u32;
            lattice_position = p;
        }
        if !self.scales.is_empty() {
            let same = mode == pred_mode;
            w.bit(&mut self.same_mode[stream][pred_mode as usize], same);
            if !same {
                self.mode[stream].encode(w, mode)?;
            }
        }
        let mut decoded = kp;
        if mode < escape {
            let s = self.scales[mode as usize];
            for a in 0..2 {
                let p = lattice_prediction(pred.keypoint[a], s);
                self.lattice[stream][a].encode(w, zigzag(lattice_position[a] - p))?;
            }
        } else {
            match self.step {
                None => {
                    for a in 0..2 {
                        self.float[stream][a].encode(w, kp[a], pred.keypoint[a])?;
                    }
                }
                Some(step) => {
                    for a in 0..2 {
                        let q = quantise(kp[a] as f64, step, "keypoint")?;
                        let p = grid_prediction(pred.keypoint[a], step);
                        self.grid[stream][a].encode(w, q, p)?;
                        decoded[a] = (q as f64 * step) as f32;
                    }
                }
            }
        }
        Ok(KeypointPrediction {
            keypoint: decoded,
            mode,
        })
    }

    pub(crate) fn decode(
        &mut self,
        r: &mut Reader<'_>,
        pred: KeypointPrediction,
        stream: usize,
    ) -> Result<([f32; 2], u32), DecodeError> {
        let escape = self.escape();
        let pred_mode = pred.mode.min(escape);
        let mut mode = escape;
        if !self.scales.is_empty() {
            mode = if r.bit(&mut self.same_mode[stream][pred_mode as usize]) {
                pred_mode
            } else {
                self.mode[stream].decode(r)?
            };
            if mode > escape {
                return Err(r.error(DecodeErrorKind::OutOfRange {
                    field: "keypoint lattice level",
                    value: mode as u64,
                }));
            }
        }
        let mut kp = [0f32; 2];
        if mode < escape {
            let s = self.scales[mode as usize];
            for a in 0..2 {
                let p = lattice_prediction(pred.keypoint[a], s);
                let delta = unzigzag(self.lattice[stream][a].decode(r, 27, "lattice keypoint")?);
                let i = p + delta;
                if i.abs() >= LATTICE_LIMIT {
                    return Err(r.error(DecodeErrorKind::OutOfRange {
                        field: "lattice keypoint",
                        value: i.unsigned_abs(),
                    }));
                }
                kp[a] = (i as f32) * s;
            }
        } else {
            match self.step {
                None => {
                    for a in 0..2 {
                        kp[a] = self.float[stream][a].decode(r, pred.keypoint[a])?;
                    }
                }
                Some(step) => {
                    for a in 0..2 {
                        let p = grid_prediction(pred.keypoint[a], step);
                        kp[a] = (self.grid[stream][a].decode(r, p)? as f64 * step) as f32;
                    }
                }
            }
        }
        Ok((kp, mode))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattice_keypoints_are_located_exactly() {
        let scales = ORB_SLAM_LATTICE.scales();
        assert_eq!(scales[0], 1.0);
        assert_eq!(scales[2], 1.2f32 * 1.2f32);
        let kp = [(317.0f32) * scales[3], (55.0f32) * scales[3]];
        assert_eq!(
            KeypointLattice::locate(&scales, kp, 0),
            Some((3, [317, 55]))
        );
        assert_eq!(KeypointLattice::locate(&scales, [1.5, 2.25], 0), None);
        assert_eq!(KeypointLattice::locate(&scales, [-0.0, 1.0], 0), None);
        assert_eq!(KeypointLattice::locate(&scales, [f32::NAN, 1.0], 0), None);
        // The two rounding rules differ at some level, and the data picks its own.
        let power = ORB_SLAM_LATTICE.power_scales();
        let level = (0..8)
            .find(|&l| power[l] != scales[l])
            .expect("tables differ");
        let on_power = [[101.0f32 * power[level], 7.0 * power[level]]; 3];
        assert_eq!(ORB_SLAM_LATTICE.best_table(on_power.into_iter()), power);
        let on_product = [[101.0f32 * scales[level], 7.0 * scales[level]]; 3];
        assert_eq!(ORB_SLAM_LATTICE.best_table(on_product.into_iter()), scales);
    }

    #[test]
    fn mixed_keypoints_round_trip() {
        let scales = ORB_SLAM_LATTICE.scales();
        let mut kps: Vec<[f32; 2]> = (0..500)
            .map(|i| {
                let l = i % 8;
                [
                    ((i * 13) % 600) as f32 * scales[l],
                    ((i * 7) % 400) as f32 * scales[l],
                ]
            })
            .collect();
        kps.extend([[1.5, 2.25], [-0.0, 0.0], [1e6, -1e6]]);
        for step in [Some(0.125), None] {
            if step.is_none() {
                kps.extend([[f32::NAN, 3.0], [1e30, -1e30]]);
            }
            let mut c = KeypointCoder::new(Some(ORB_SLAM_LATTICE.scales()), step);
            let mut w = Writer::new("t", false);
            let mut pred = KeypointPrediction::default();
            for (i, &kp) in kps.iter().enumerate() {
                pred = c.encode(&mut w, kp, pred, i % 4).unwrap();
            }
            let bytes = w.finish().unwrap();
            let mut c = KeypointCoder::new(Some(ORB_SLAM_LATTICE.scales()), step);
            let mut r = Reader::new(&bytes, "t", 0).unwrap();
            let mut pred = KeypointPrediction::default();
            for (i, &kp) in kps.iter().enumerate() {
                let (got, mode) = c.decode(&mut r, pred, i % 4).unwrap();
                if i < 500 || step.is_none() {
                    assert_eq!(got.map(f32::to_bits), kp.map(f32::to_bits), "keypoint {i}");
                } else {
                    assert!((got[0] - kp[0]).abs() <= 0.0625 && (got[1] - kp[1]).abs() <= 0.0625);
                }
                pred = KeypointPrediction {
                    keypoint: got,
                    mode,
                };
            }
        }
    }
}
