//! The ORB extractor: pyramid, FAST-9 per grid cell with a fallback threshold, Harris ranking
//! through a max-heap with a per-cell quota (so features spread over the image), intensity-
//! centroid orientation and rotated BRIEF.
//!
//! Per level the work runs in the order of edgeSLAM2 §III-D (Fig. 8): detect, describe every
//! candidate, then filter by Harris score; levels are independent tasks, run in parallel when
//! `OrbConfig::parallel_levels` is set. The conventional order (filter, then describe the
//! survivors) is kept as `DescribeOrder::AfterFilter` for comparison.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use geometry::PinholeCamera;
use nalgebra::Point2;
use rayon::prelude::*;

use crate::FeatureError;
use crate::blur::{BlurMask, gaussian_blur_7x7, gaussian_blur_7x7_masked};
use crate::describe::{
    Descriptor, HARRIS_RADIUS, PATCH_RADIUS, describe, harris_unchecked, ic_angle_unchecked,
    pattern_radius,
};
use crate::fast::{self, Corner, Rect};
use crate::image::{GrayImage, GrayView};
use crate::pyramid::{build_pyramid, extend_pyramid};

/// OpenCV's and ORB-SLAM's default number of features.
pub const DEFAULT_FEATURES: usize = 1000;
/// ORB's default pyramid scale factor.
pub const DEFAULT_SCALE_FACTOR: f32 = 1.2;
/// ORB's default number of pyramid levels.
pub const DEFAULT_LEVELS: usize = 8;
/// ORB-SLAM's initial FAST threshold (`iniThFAST`).
pub const DEFAULT_FAST_THRESHOLD: u8 = 20;
/// ORB-SLAM's fallback FAST threshold for cells where the initial one finds nothing (`minThFAST`).
pub const DEFAULT_MIN_FAST_THRESHOLD: u8 = 7;
/// ORB-SLAM's detection cell size in pixels (`W = 30` in ORBextractor.cc).
pub const DEFAULT_CELL_SIZE: usize = 30;
/// No selection quota by default: on KITTI 07 and ICL-NUIM consecutive frames a 30 px (90 px)
/// quota lowered the fraction of epipolar-consistent ratio-test matches from 98.4 % to 96.4 %
/// (97.0 %) and from 97.3 % to 95.3 % (95.4 %) (`scripts/features_vs_opencv.py --ours
/// '--spread-cell 30'`); the fallback FAST threshold per cell still gives weak cells candidates.
pub const DEFAULT_SPREAD_CELL_SIZE: usize = 0;
/// Candidates kept per level, by FAST score, before the Harris ranking, as a multiple of the
/// level's feature budget. OpenCV's ORB keeps 2x ("FAST does not give amazing corners").
const HARRIS_CANDIDATE_FACTOR: usize = 2;
/// ORB's nominal patch size, used as the keypoint diameter at level 0 (OpenCV: size = 31 * scale).
const PATCH_SIZE: f32 = 31.0;

/// Where descriptor computation sits relative to the Harris filter within a level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DescribeOrder {
    /// edgeSLAM2's reordered pipeline: describe all candidates, then filter.
    BeforeFilter,
    /// The conventional CPU order: filter, then describe only the kept features.
    AfterFilter,
}

/// Extractor settings.
#[derive(Clone, Debug, PartialEq)]
pub struct OrbConfig {
    /// Target number of features over all levels.
    pub n_features: usize,
    /// Pyramid scale factor between consecutive levels (> 1).
    pub scale_factor: f32,
    /// Number of pyramid levels (1..=32).
    pub n_levels: usize,
    /// FAST threshold tried first in every cell.
    pub fast_threshold: u8,
    /// FAST threshold for cells where `fast_threshold` finds nothing.
    pub min_fast_threshold: u8,
    /// Side of the detection / spreading cells in level pixels.
    pub cell_size: usize,
    /// Run the levels on the rayon pool.
    pub parallel_levels: bool,
    /// Describe before or after the Harris filter.
    pub describe_order: DescribeOrder,
    /// Side of the cells of the per-cell quota in the Harris selection, in level pixels
    /// (0 = no quota: the best N by Harris score wherever they are).
    pub spread_cell_size: usize,
    /// Adaptive thresholds / levels for frames short of features (`None` = fixed settings).
    /// On by default: on ICL-NUIM kt3 at contrast x0.2 it raised the epipolar-consistent
    /// ratio-test matches per consecutive pair from a median of 121 to 436 (195 -> 642 features,
    /// ~4x the time on those frames; `scripts/features_vs_opencv.py --only adaptive`), and frames
    /// that reach the target at once (KITTI, ICL-NUIM as recorded) run a single attempt.
    pub adaptive: Option<AdaptiveConfig>,
}

impl Default for OrbConfig {
    fn default() -> Self {
        Self {
            n_features: DEFAULT_FEATURES,
            scale_factor: DEFAULT_SCALE_FACTOR,
            n_levels: DEFAULT_LEVELS,
            fast_threshold: DEFAULT_FAST_THRESHOLD,
            min_fast_threshold: DEFAULT_MIN_FAST_THRESHOLD,
            cell_size: DEFAULT_CELL_SIZE,
            parallel_levels: false,
            describe_order: DescribeOrder::BeforeFilter,
            spread_cell_size: DEFAULT_SPREAD_CELL_SIZE,
            adaptive: Some(AdaptiveConfig::default()),
        }
    }
}

impl OrbConfig {
    /// Checks every field, naming the bad one.
    pub fn validate(&self) -> Result<(), FeatureError> {
        let bad =
            |field: &'static str, reason: String| Err(FeatureError::BadConfig { field, reason });
        if self.n_features == 0 {
            return bad("n_features", "must be at least 1".into());
        }
        if !(self.scale_factor > 1.0 && self.scale_factor <= 4.0) {
            return bad(
                "scale_factor",
                format!("{} is not in (1, 4]", self.scale_factor),
            );
        }
        if self.n_levels == 0 || self.n_levels > 32 {
            return bad("n_levels", format!("{} is not in 1..=32", self.n_levels));
        }
        if self.fast_threshold == 0 || self.min_fast_threshold == 0 {
            return bad(
                "fast_threshold",
                "FAST thresholds must be at least 1".into(),
            );
        }
        if self.min_fast_threshold > self.fast_threshold {
            return bad(
                "min_fast_threshold",
                format!(
                    "{} exceeds fast_threshold {}",
                    self.min_fast_threshold, self.fast_threshold
                ),
            );
        }
        if self.cell_size < 8 {
            return bad("cell_size", format!("{} px is below 8", self.cell_size));
        }
        if let Some(a) = &self.adaptive {
            a.validate()?;
        }
        Ok(())
    }

    /// Scale of level `l` relative to level 0 (`scale_factor^l`).
    pub fn level_scale(&self, level: usize) -> f32 {
        (self.scale_factor as f64).powi(level as i32) as f32
    }

    /// Features per level: a geometric series with ratio 1 / scale_factor summing to
    /// `n_features` (OpenCV's and ORB-SLAM's rule; the last level takes the remainder).
    pub fn features_per_level(&self) -> Vec<usize> {
        let inv = 1.0 / self.scale_factor as f64;
        let n = self.n_features as f64;
        let first = n * (1.0 - inv) / (1.0 - inv.powi(self.n_levels as i32));
        let mut out = Vec::with_capacity(self.n_levels);
        let mut sum = 0usize;
        let mut per = first;
        for _ in 0..self.n_levels.saturating_sub(1) {
            let k = (per.round() as usize).min(self.n_features - sum);
            out.push(k);
            sum += k;
            per *= inv;
        }
        out.push(self.n_features - sum);
        out
    }
}

/// Bounds of adaptive extraction ([`OrbExtractor::extract_reporting`]).
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptiveConfig {
    /// Accept a frame once it has this fraction of `n_features`.
    pub accept_fraction: f32,
    /// Multiply both FAST thresholds by this on each relaxation.
    pub threshold_step: f32,
    /// Never relax the fallback FAST threshold below this. FAST below ~5 grey levels fires on
    /// sensor noise (ICL-NUIM's noise model has sigma ~2-3 grey levels).
    pub threshold_floor: u8,
    /// Levels added per step once the thresholds are at the floor.
    pub level_step: usize,
    /// Never use more levels than this.
    pub max_levels: usize,
    /// Total extraction attempts per frame (the first included).
    pub max_attempts: usize,
}

impl Default for AdaptiveConfig {
    fn default() -> Self {
        Self {
            accept_fraction: 0.9,
            threshold_step: 0.6,
            threshold_floor: 4,
            level_step: 2,
            max_levels: 12,
            max_attempts: 4,
        }
    }
}

impl AdaptiveConfig {
    /// Checks every field, naming the bad one.
    pub fn validate(&self) -> Result<(), FeatureError> {
        let bad =
            |field: &'static str, reason: String| Err(FeatureError::BadConfig { field, reason });
        if !(self.accept_fraction > 0.0 && self.accept_fraction <= 1.0) {
            return bad(
                "accept_fraction",
                format!("{} is not in (0, 1]", self.accept_fraction),
            );
        }
        if !(self.threshold_step > 0.0 && self.threshold_step < 1.0) {
            return bad(
                "threshold_step",
                format!("{} is not in (0, 1)", self.threshold_step),
            );
        }
        if self.threshold_floor == 0 {
            return bad("threshold_floor", "must be at least 1".into());
        }
        if self.max_levels == 0 || self.max_levels > 32 {
            return bad(
                "max_levels",
                format!("{} is not in 1..=32", self.max_levels),
            );
        }
        if self.max_attempts == 0 {
            return bad("max_attempts", "must be at least 1".into());
        }
        Ok(())
    }
}

/// What an adaptive extraction ended up using.
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptiveOutcome {
    /// Extractions run (1 = the base settings sufficed).
    pub attempts: usize,
    /// Settings of the returned features.
    pub config: OrbConfig,
}

/// A keypoint in level-0 pixel coordinates (distorted, as detected).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeyPoint {
    pub x: f32,
    pub y: f32,
    /// Diameter of the described patch in level-0 pixels (31 * scale^octave, as OpenCV).
    pub size: f32,
    /// Orientation in degrees, [0, 360), OpenCV's convention (image axes, y down).
    pub angle: f32,
    /// Pyramid level.
    pub octave: u8,
    /// Harris response (OpenCV's scaling).
    pub response: f32,
}

/// The output of one extraction.
#[derive(Clone, Debug, Default)]
pub struct Features {
    pub keypoints: Vec<KeyPoint>,
    /// Undistorted keypoint positions (pixels); equal to the keypoints without a camera.
    pub undistorted: Vec<Point2<f64>>,
    pub descriptors: Vec<Descriptor>,
    /// Scale factor and level count used (for search radii that grow with the octave).
    pub scale_factor: f32,
    pub n_levels: usize,
    /// Size of the input image.
    pub width: usize,
    pub height: usize,
}

impl Features {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

/// A candidate on one level, with whatever has been measured so far.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    x: u32,
    y: u32,
    cell: u32,
    harris: f32,
    angle: f32,
    descriptor: Descriptor,
}

/// Result of one level: keypoints in level coordinates, unscaled.
#[derive(Default)]
struct LevelOutput {
    kept: Vec<Candidate>,
}

/// Reusable ORB extractor (owns the pyramid buffers).
pub struct OrbExtractor {
    config: OrbConfig,
    per_level: Vec<usize>,
    pyramid: Vec<GrayImage>,
    blurred: Vec<GrayImage>,
}

impl std::fmt::Debug for OrbExtractor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OrbExtractor")
            .field("config", &self.config)
            .finish()
    }
}

/// Key for the max-heap: a float ordered with `total_cmp`, ties broken by position.
#[derive(Clone, Copy, PartialEq)]
struct Ranked(f32, u32);
impl Eq for Ranked {}
impl PartialOrd for Ranked {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Ranked {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0).then(other.1.cmp(&self.1))
    }
}

/// Picks `n` of `items` by descending `key`, popping a max-heap, with at most
/// ceil(n / occupied cells) per cell in a first round so that features spread; the best of the
/// rest fill what is left.
fn select_spread<T: Copy>(
    items: &[T],
    n: usize,
    n_cells: usize,
    cell: impl Fn(&T) -> u32,
    key: impl Fn(&T) -> f32,
) -> Vec<T> {
    if items.len() <= n {
        return items.to_vec();
    }
    if n_cells <= 1 {
        // No quota: the best n in the heap's order (key descending, then index), by selection
        // and a sort of the n kept; the heap over every candidate measured ≈ 2 % of extraction.
        let order = |a: &(f32, u32), b: &(f32, u32)| Ranked(b.0, b.1).cmp(&Ranked(a.0, a.1));
        let mut ranked: Vec<(f32, u32)> = items
            .iter()
            .enumerate()
            .map(|(i, c)| (key(c), i as u32))
            .collect();
        if n > 0 {
            ranked.select_nth_unstable_by(n - 1, order);
        }
        ranked.truncate(n);
        ranked.sort_unstable_by(order);
        return ranked.iter().map(|&(_, i)| items[i as usize]).collect();
    }
    let mut per_cell = vec![0u32; n_cells];
    let mut occupied = 0usize;
    for c in items {
        let slot = &mut per_cell[cell(c) as usize];
        if *slot == 0 {
            occupied += 1;
        }
        *slot += 1;
    }
    let quota = n.div_ceil(occupied.max(1)) as u32;
    per_cell.fill(0);
    let mut heap: BinaryHeap<Ranked> = items
        .iter()
        .enumerate()
        .map(|(i, c)| Ranked(key(c), i as u32))
        .collect();
    let mut kept = Vec::with_capacity(n);
    let mut overflow = Vec::new();
    while let Some(Ranked(_, i)) = heap.pop() {
        let c = items[i as usize];
        let slot = &mut per_cell[cell(&c) as usize];
        if *slot < quota {
            *slot += 1;
            kept.push(c);
            if kept.len() == n {
                return kept;
            }
        } else {
            overflow.push(c);
        }
    }
    let missing = n - kept.len();
    kept.extend(overflow.into_iter().take(missing));
    kept
}

/// Grid of detection cells over the usable area of a level.
struct CellGrid {
    area: Rect,
    size: usize,
    cols: usize,
    rows: usize,
}

impl CellGrid {
    fn new(area: Rect, size: usize) -> Self {
        let cols = (area.x1 - area.x0).div_ceil(size).max(1);
        let rows = (area.y1 - area.y0).div_ceil(size).max(1);
        Self {
            area,
            size,
            cols,
            rows,
        }
    }
    fn cell_of(&self, x: u32, y: u32) -> u32 {
        let cx = ((x as usize - self.area.x0) / self.size).min(self.cols - 1);
        let cy = ((y as usize - self.area.y0) / self.size).min(self.rows - 1);
        (cy * self.cols + cx) as u32
    }
}

/// Margin (level pixels) a keypoint keeps from the level border: the rotated pattern's reach;
/// it also covers the orientation patch and the Harris block.
pub fn edge_margin() -> usize {
    pattern_radius()
        .max(PATCH_RADIUS + 1)
        .max(HARRIS_RADIUS + 1)
}

fn process_level(
    config: &OrbConfig,
    level: &GrayImage,
    blurred: &mut GrayImage,
    budget: usize,
) -> LevelOutput {
    let (w, h) = (level.width(), level.height());
    let margin = edge_margin();
    if budget == 0 || w <= 2 * margin || h <= 2 * margin {
        return LevelOutput::default();
    }
    let area = Rect {
        x0: margin,
        y0: margin,
        x1: w - margin,
        y1: h - margin,
    };
    let grid = CellGrid::new(area, config.cell_size);
    let view = level.view();

    // Detection: FAST at the initial threshold in every cell, the fallback threshold in cells
    // where the initial one finds nothing (ORB-SLAM's rule). Done as one pass at the fallback
    // threshold: the suppression survivors scoring >= the initial threshold are exactly what a
    // pass at the initial threshold finds (a stronger neighbour is a corner at both), so
    // filtering per cell afterwards gives the same set without re-running FAST per empty cell
    // (which cost more than the whole-level pass on ICL-NUIM's many empty cells).
    let mut corners: Vec<Corner> = Vec::new();
    let n_cells = grid.cols * grid.rows;
    if config.min_fast_threshold < config.fast_threshold {
        fast::detect(view, area, config.min_fast_threshold, &mut corners);
        let mut strong = vec![false; n_cells];
        for c in &corners {
            if c.score >= config.fast_threshold {
                strong[grid.cell_of(c.x, c.y) as usize] = true;
            }
        }
        corners.retain(|c| {
            c.score >= config.fast_threshold || !strong[grid.cell_of(c.x, c.y) as usize]
        });
    } else {
        fast::detect(view, area, config.fast_threshold, &mut corners);
    }
    // Cells of the selection quota (one cell = no quota).
    let (spread, n_spread) = if config.spread_cell_size > 0 {
        let g = CellGrid::new(area, config.spread_cell_size);
        let n = g.cols * g.rows;
        (Some(g), n)
    } else {
        (None, 1)
    };
    // The FAST-score cut runs on the small corner records; only the survivors become
    // candidates (mapping every corner first measured ≈ 3 % of extraction in copies).
    let cell_of = |c: &Corner| spread.as_ref().map_or(0, |g| g.cell_of(c.x, c.y));
    let mut candidates: Vec<Candidate> = select_spread(
        &corners,
        HARRIS_CANDIDATE_FACTOR * budget,
        n_spread,
        cell_of,
        |c| c.score as f32,
    )
    .iter()
    .map(|c| Candidate {
        x: c.x,
        y: c.y,
        cell: cell_of(c),
        harris: 0.0,
        angle: 0.0,
        descriptor: [0; 32],
    })
    .collect();

    let describe_all = |cands: &mut [Candidate], blurred: &mut GrayImage| {
        // Blur only where the descriptors will read.
        let mut mask = BlurMask::default();
        mask.reset(w, h);
        for c in cands.iter() {
            mask.cover(c.x as usize, c.y as usize, pattern_radius());
        }
        mask.dilate_rows(pattern_radius());
        gaussian_blur_7x7_masked(view, blurred, &mask);
        for c in cands.iter_mut() {
            let (x, y) = (c.x as usize, c.y as usize);
            c.angle = ic_angle_unchecked(view, x, y);
            c.descriptor = describe(blurred.view(), x, y, c.angle);
        }
    };
    for c in candidates.iter_mut() {
        c.harris = harris_unchecked(view, c.x as usize, c.y as usize);
    }
    let kept = match config.describe_order {
        DescribeOrder::BeforeFilter => {
            describe_all(&mut candidates, blurred);
            select_spread(&candidates, budget, n_spread, |c| c.cell, |c| c.harris)
        }
        DescribeOrder::AfterFilter => {
            let mut kept = select_spread(&candidates, budget, n_spread, |c| c.cell, |c| c.harris);
            describe_all(&mut kept, blurred);
            kept
        }
    };
    LevelOutput { kept }
}

impl OrbExtractor {
    /// An extractor with validated settings.
    pub fn new(config: OrbConfig) -> Result<Self, FeatureError> {
        config.validate()?;
        let per_level = config.features_per_level();
        let n = config.n_levels;
        Ok(Self {
            config,
            per_level,
            pyramid: vec![GrayImage::default(); n],
            blurred: vec![GrayImage::default(); n],
        })
    }

    pub fn config(&self) -> &OrbConfig {
        &self.config
    }

    /// Pyramid levels of the last extraction.
    pub fn pyramid(&self) -> &[GrayImage] {
        &self.pyramid
    }

    /// Smoothed pyramid levels (what descriptors sample) of the last extraction. Only the
    /// neighbourhoods of the described candidates are smoothed; other pixels are stale.
    pub fn blurred_pyramid(&self) -> &[GrayImage] {
        &self.blurred
    }

    /// Extracts up to `n_features` ORB features (adaptively when `config.adaptive` is set).
    /// With a camera, `undistorted` holds `camera.undistort_pixel` of each keypoint; keypoints
    /// whose undistortion fails (outside the model's invertible region) are dropped.
    pub fn extract(
        &mut self,
        image: GrayView<'_>,
        camera: Option<&PinholeCamera>,
    ) -> Result<Features, FeatureError> {
        Ok(self.extract_reporting(image, camera)?.0)
    }

    /// As [`Self::extract`], also saying what the adaptive loop used. Adaptive extraction (after
    /// the adaptive-ORB paper, §2): when the frame yields fewer than
    /// `accept_fraction * n_features`, retry with relaxed FAST thresholds, then with more
    /// levels, within the bounds; the attempt with the most features is returned.
    pub fn extract_reporting(
        &mut self,
        image: GrayView<'_>,
        camera: Option<&PinholeCamera>,
    ) -> Result<(Features, AdaptiveOutcome), FeatureError> {
        let mut config = self.config.clone();
        let per_level = std::mem::take(&mut self.per_level);
        let mut best = self.extract_with(&config, &per_level, image, camera, 0);
        self.per_level = per_level;
        let mut outcome = AdaptiveOutcome {
            attempts: 1,
            config: config.clone(),
        };
        let Some(adaptive) = self.config.adaptive.clone() else {
            return Ok((best, outcome));
        };
        let target = (adaptive.accept_fraction * self.config.n_features as f32).ceil() as usize;
        while best.len() < target && outcome.attempts < adaptive.max_attempts {
            let relaxed_min =
                ((config.min_fast_threshold as f32) * adaptive.threshold_step).floor() as u8;
            let relaxed_ini =
                ((config.fast_threshold as f32) * adaptive.threshold_step).floor() as u8;
            if relaxed_min >= adaptive.threshold_floor && relaxed_min < config.min_fast_threshold {
                config.min_fast_threshold = relaxed_min;
                config.fast_threshold = relaxed_ini.max(relaxed_min);
            } else if config.n_levels < adaptive.max_levels {
                config.n_levels = (config.n_levels + adaptive.level_step).min(adaptive.max_levels);
            } else {
                break;
            }
            let per_level = config.features_per_level();
            // Same image and scale factor: the levels built by the last attempt are reused.
            let valid = self.pyramid.len().min(config.n_levels);
            let f = self.extract_with(&config, &per_level, image, camera, valid);
            outcome.attempts += 1;
            if f.len() > best.len() {
                best = f;
                outcome.config = config.clone();
            }
        }
        Ok((best, outcome))
    }

    fn extract_with(
        &mut self,
        config: &OrbConfig,
        per_level: &[usize],
        image: GrayView<'_>,
        camera: Option<&PinholeCamera>,
        valid_levels: usize,
    ) -> Features {
        let n = config.n_levels;
        self.pyramid.resize_with(n, GrayImage::default);
        self.blurred.resize_with(n, GrayImage::default);
        extend_pyramid(image, config.scale_factor, &mut self.pyramid, valid_levels);
        let jobs: Vec<(&GrayImage, &mut GrayImage, usize)> = self
            .pyramid
            .iter()
            .zip(self.blurred.iter_mut())
            .zip(per_level.iter())
            .map(|((l, b), &n)| (l, b, n))
            .collect();
        let outputs: Vec<LevelOutput> = if config.parallel_levels {
            jobs.into_par_iter()
                .map(|(l, b, n)| process_level(config, l, b, n))
                .collect()
        } else {
            jobs.into_iter()
                .map(|(l, b, n)| process_level(config, l, b, n))
                .collect()
        };
        let total: usize = outputs.iter().map(|o| o.kept.len()).sum();
        let mut features = Features {
            keypoints: Vec::with_capacity(total),
            undistorted: Vec::with_capacity(total),
            descriptors: Vec::with_capacity(total),
            scale_factor: config.scale_factor,
            n_levels: config.n_levels,
            width: image.width(),
            height: image.height(),
        };
        for (level, out) in outputs.iter().enumerate() {
            let scale = config.level_scale(level);
            for c in &out.kept {
                let kp = KeyPoint {
                    x: c.x as f32 * scale,
                    y: c.y as f32 * scale,
                    size: PATCH_SIZE * scale,
                    angle: c.angle,
                    octave: level as u8,
                    response: c.harris,
                };
                let undistorted = match camera {
                    Some(cam) => {
                        match cam.undistort_pixel(&Point2::new(kp.x as f64, kp.y as f64)) {
                            Some(p) => p,
                            None => continue,
                        }
                    }
                    None => Point2::new(kp.x as f64, kp.y as f64),
                };
                features.keypoints.push(kp);
                features.undistorted.push(undistorted);
                features.descriptors.push(c.descriptor);
            }
        }
        features
    }

    /// Descriptors at given keypoints (level-0 position, angle and octave, e.g. OpenCV's), on the
    /// pyramid of `image`: the position on level `octave` is `round(p / scale^octave)` as OpenCV
    /// does. `None` where the octave is out of range or the pattern leaves the level.
    pub fn describe_keypoints(
        &mut self,
        image: GrayView<'_>,
        keypoints: &[KeyPoint],
    ) -> Vec<Option<Descriptor>> {
        self.pyramid
            .resize_with(self.config.n_levels, GrayImage::default);
        self.blurred
            .resize_with(self.config.n_levels, GrayImage::default);
        build_pyramid(image, self.config.scale_factor, &mut self.pyramid);
        for (l, b) in self.pyramid.iter().zip(self.blurred.iter_mut()) {
            gaussian_blur_7x7(l.view(), b);
        }
        keypoints
            .iter()
            .map(|kp| {
                let level = kp.octave as usize;
                let blurred = self.blurred.get(level)?;
                let inv = 1.0 / self.config.level_scale(level);
                let x = (kp.x * inv).round_ties_even() as i64;
                let y = (kp.y * inv).round_ties_even() as i64;
                crate::describe::describe_checked(blurred.view(), x, y, kp.angle)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_budget_sums_to_target() {
        let c = OrbConfig::default();
        let per = c.features_per_level();
        assert_eq!(per.len(), 8);
        assert_eq!(per.iter().sum::<usize>(), 1000);
        assert_eq!(per[0], 217);
        assert!(per.windows(2).all(|w| w[0] >= w[1]));
    }

    #[test]
    fn config_errors_name_the_field() {
        let c = OrbConfig {
            scale_factor: 1.0,
            ..OrbConfig::default()
        };
        match c.validate() {
            Err(FeatureError::BadConfig { field, .. }) => assert_eq!(field, "scale_factor"),
            other => panic!("{other:?}"),
        }
        let c = OrbConfig {
            min_fast_threshold: 30,
            ..OrbConfig::default()
        };
        assert!(c.validate().is_err());
    }

    #[test]
    fn spread_selection_respects_quota_then_fills() {
        let mk = |cell: u32, s: f32| Candidate {
            x: 0,
            y: 0,
            cell,
            harris: s,
            angle: 0.0,
            descriptor: [0; 32],
        };
        // Cell 0 has the four best, cell 1 two weaker ones.
        let items = vec![
            mk(0, 10.0),
            mk(0, 9.0),
            mk(0, 8.0),
            mk(0, 7.0),
            mk(1, 2.0),
            mk(1, 1.0),
        ];
        let kept = select_spread(&items, 4, 2, |c| c.cell, |c| c.harris);
        let scores: Vec<f32> = kept.iter().map(|c| c.harris).collect();
        assert_eq!(scores, vec![10.0, 9.0, 2.0, 1.0]);
        let kept = select_spread(&items, 5, 2, |c| c.cell, |c| c.harris);
        assert_eq!(kept.len(), 5);
        assert!(kept.iter().any(|c| c.harris == 8.0));
    }
}
