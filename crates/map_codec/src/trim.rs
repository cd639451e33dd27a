//! Map point trimming (§III-C): keep the points that are cheap to send per unit of
//! localisability, while every keyframe keeps at least `min_points_per_keyframe` points.
//!
//! Weight `W_p = (N_max − N_p) · L_p` (N_p observations in the submap, L_p encoded bytes of
//! the point: id, position, descriptor and its observations, measured by the entropy coder).
//! - **Greedy** (the paper): keep the `keep_fraction` of points with the smallest `W_p`, then
//!   walk the others by increasing `W_p` and restore each point that observes a keyframe still
//!   below the floor.
//! - **LP**: the same floors as a covering LP, `min Σ L_p x_p` s.t. `Σ_{p seen by k} x_p ≥ f_k`,
//!   `0 ≤ x ≤ 1` (clarabel), rounded by restoring points in decreasing `x_p`, then pruning
//!   points whose removal keeps every floor.
//!
//! [`TrimMethod::Best`] runs both, encodes both results and keeps the smaller.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};

use crate::codec::{CodecConfig, encode_canonical};
use crate::error::EncodeError;
use crate::model::{ObservationIndex, Submap};

/// The paper's per-keyframe floor: "every keyframe has at least 40 effective observations".
pub const DEFAULT_MIN_POINTS_PER_KEYFRAME: usize = 40;
/// Share of points (lowest `W_p` first) kept before the floors are restored; the paper leaves
/// it open. The floors alone leave ~40 points per keyframe, and a map decoded from that
/// localises no frame at all: relocalisation needs 50 inliers among one keyframe's points
/// (ORB-SLAM's threshold). Measured with format 3 (the sweep in `cargo bench -p map_codec
/// --bench codec`; ATE of the decoded trimmed map against the decoded untrimmed one):
/// synthetic loop keep 0.1 → +46 %, 0.2 → +5.0 %, 0.3 → +3.6 %, 0.5 → +1.2 %; KITTI 07 keep 0.1
/// → 0 % of frames localised, 0.2 → +0.6 %, 0.3 → +0.3 %, 0.5 → +0.4 %. 0.3 is the smallest
/// that keeps both within the 5 % bound with a margin; with format 4 it gives +2.2 % and
/// +0.2 % (`cargo test --release -p map_codec --test trimmed_localisation`). (A floor of 120
/// with nothing kept also localised every frame, ATE −2.4 % / +2.4 %, in fewer bytes, but
/// moves the paper's floor.)
pub const DEFAULT_KEEP_FRACTION: f64 = 0.3;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrimMethod {
    Greedy,
    Lp,
    /// Run both and keep the smaller encoding.
    Best,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrimConfig {
    pub min_points_per_keyframe: usize,
    /// Fraction of points (smallest `W_p` first) kept before restoring; 0 keeps only what the
    /// floors need. The paper does not give one ([`DEFAULT_KEEP_FRACTION`] says why 0.3); the
    /// benchmark reports several.
    pub keep_fraction: f64,
    pub method: TrimMethod,
}

impl Default for TrimConfig {
    fn default() -> Self {
        TrimConfig {
            min_points_per_keyframe: DEFAULT_MIN_POINTS_PER_KEYFRAME,
            keep_fraction: DEFAULT_KEEP_FRACTION,
            method: TrimMethod::Best,
        }
    }
}

/// One trimming candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub points_kept: usize,
    pub encoded_bytes: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct TrimReport {
    /// The method whose result was kept (`Greedy` or `Lp`).
    pub chosen: TrimMethod,
    pub points_before: usize,
    pub points_kept: usize,
    pub greedy: Option<Candidate>,
    pub lp: Option<Candidate>,
    /// LP optimum in bytes of kept points (a lower bound for any selection under the same
    /// per-point costs).
    pub lp_lower_bound_bytes: Option<f64>,
    /// Fewest points kept by any keyframe (≥ the floor unless the keyframe had fewer).
    pub min_points_in_a_keyframe: usize,
}

/// Trims a submap; returns the trimmed, streamlined submap.
pub fn trim(
    submap: &Submap,
    trim: &TrimConfig,
    codec: &CodecConfig,
) -> Result<(Submap, TrimReport), EncodeError> {
    let (_, report, trimmed) = trim_and_encode(submap, trim, codec)?;
    Ok((trimmed, report))
}

/// Trims and encodes; also returns the trimmed submap, so that a caller can tell which points
/// were left out.
pub fn encode_trimmed_with_submap(
    submap: &Submap,
    trim: &TrimConfig,
    codec: &CodecConfig,
) -> Result<(Vec<u8>, TrimReport, Submap), EncodeError> {
    trim_and_encode(submap, trim, codec)
}

/// Trims and encodes (the container's `trimmed` flag is set).
pub fn encode_trimmed(
    submap: &Submap,
    trim: &TrimConfig,
    codec: &CodecConfig,
) -> Result<(Vec<u8>, TrimReport), EncodeError> {
    let (bytes, report, _) = trim_and_encode(submap, trim, codec)?;
    Ok((bytes, report))
}

fn trim_and_encode(
    submap: &Submap,
    cfg: &TrimConfig,
    codec: &CodecConfig,
) -> Result<(Vec<u8>, TrimReport, Submap), EncodeError> {
    let s = submap.streamlined()?;
    let index = s.observation_index()?;
    let (_, costs) = encode_canonical(&s, &index, codec, true, false)?;
    let problem = Problem::new(&s, &index, costs, cfg);

    let encode_selection = |keep: &[bool]| -> Result<(Vec<u8>, Submap), EncodeError> {
        let t = s.retain_points(keep);
        let ti = t.observation_index()?;
        Ok((encode_canonical(&t, &ti, codec, false, true)?.0, t))
    };

    let mut best: Option<(Vec<u8>, Submap, TrimMethod, Vec<bool>)> = None;
    let mut greedy = None;
    let mut lp = None;
    let mut lp_bound = None;
    if matches!(cfg.method, TrimMethod::Greedy | TrimMethod::Best) {
        let keep = problem.greedy();
        let (bytes, t) = encode_selection(&keep)?;
        greedy = Some(Candidate {
            points_kept: keep.iter().filter(|k| **k).count(),
            encoded_bytes: bytes.len(),
        });
        best = Some((bytes, t, TrimMethod::Greedy, keep));
    }
    if matches!(cfg.method, TrimMethod::Lp | TrimMethod::Best) {
        let (keep, bound) = problem.lp()?;
        let (bytes, t) = encode_selection(&keep)?;
        lp = Some(Candidate {
            points_kept: keep.iter().filter(|k| **k).count(),
            encoded_bytes: bytes.len(),
        });
        lp_bound = Some(bound);
        if best.as_ref().is_none_or(|b| bytes.len() < b.0.len()) {
            best = Some((bytes, t, TrimMethod::Lp, keep));
        }
    }
    let (bytes, trimmed, chosen, keep) = best.ok_or(EncodeError::Lp("no method".into()))?;
    let report = TrimReport {
        chosen,
        points_before: s.points.len(),
        points_kept: keep.iter().filter(|k| **k).count(),
        greedy,
        lp,
        lp_lower_bound_bytes: lp_bound,
        min_points_in_a_keyframe: trimmed
            .keyframes
            .iter()
            .map(|k| k.features.len())
            .min()
            .unwrap_or(0),
    };
    Ok((bytes, report, trimmed))
}

struct Problem {
    /// Keyframe indices observed by each point.
    keyframes_of: Vec<Vec<u32>>,
    costs: Vec<f64>,
    weights: Vec<f64>,
    floors: Vec<usize>,
    keep_first: usize,
}

impl Problem {
    fn new(s: &Submap, index: &ObservationIndex, costs: Vec<f64>, cfg: &TrimConfig) -> Problem {
        let keyframes_of: Vec<Vec<u32>> = (0..s.points.len())
            .map(|p| index.of_point(p).iter().map(|r| r.keyframe).collect())
            .collect();
        let n_max = keyframes_of.iter().map(|k| k.len()).max().unwrap_or(0);
        let weights = keyframes_of
            .iter()
            .zip(&costs)
            .map(|(k, l)| (n_max - k.len()) as f64 * l)
            .collect();
        let floors = s
            .keyframes
            .iter()
            .map(|k| k.features.len().min(cfg.min_points_per_keyframe))
            .collect();
        let keep_first =
            (cfg.keep_fraction.clamp(0.0, 1.0) * s.points.len() as f64).ceil() as usize;
        Problem {
            keyframes_of,
            costs,
            weights,
            floors,
            keep_first,
        }
    }

    /// Points by increasing weight (ties: cheaper first, then index).
    fn weight_order(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.costs.len()).collect();
        order.sort_by(|&a, &b| {
            self.weights[a]
                .total_cmp(&self.weights[b])
                .then(self.costs[a].total_cmp(&self.costs[b]))
                .then(a.cmp(&b))
        });
        order
    }

    fn initial(&self) -> (Vec<bool>, Vec<usize>) {
        let mut keep = vec![false; self.costs.len()];
        let mut count = vec![0usize; self.floors.len()];
        for &p in self.weight_order().iter().take(self.keep_first) {
            keep[p] = true;
            for &k in &self.keyframes_of[p] {
                count[k as usize] += 1;
            }
        }
        (keep, count)
    }

    /// Walks `order` and restores every point that observes a keyframe below its floor.
    fn restore(&self, order: &[usize], keep: &mut [bool], count: &mut [usize]) {
        for &p in order {
            if keep[p] {
                continue;
            }
            if self.keyframes_of[p]
                .iter()
                .any(|&k| count[k as usize] < self.floors[k as usize])
            {
                keep[p] = true;
                for &k in &self.keyframes_of[p] {
                    count[k as usize] += 1;
                }
            }
        }
    }

    fn greedy(&self) -> Vec<bool> {
        let (mut keep, mut count) = self.initial();
        self.restore(&self.weight_order(), &mut keep, &mut count);
        keep
    }

    fn lp(&self) -> Result<(Vec<bool>, f64), EncodeError> {
        let (mut keep, mut count) = self.initial();
        let fixed_cost: f64 = (0..keep.len())
            .filter(|&p| keep[p])
            .map(|p| self.costs[p])
            .sum();
        let free: Vec<usize> = (0..keep.len()).filter(|&p| !keep[p]).collect();
        let n = free.len();
        let m_kf = self.floors.len();
        let residual_floor: Vec<f64> = (0..m_kf)
            .map(|k| self.floors[k].saturating_sub(count[k]) as f64)
            .collect();
        if n == 0 || residual_floor.iter().all(|f| *f == 0.0) {
            return Ok((keep, fixed_cost));
        }
        // Rows: −Σ x ≤ −f_k per keyframe, x ≤ 1, −x ≤ 0 (all in the nonnegative cone).
        let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        for (j, &p) in free.iter().enumerate() {
            for &k in &self.keyframes_of[p] {
                rows.push(k as usize);
                cols.push(j);
                vals.push(-1.0);
            }
            rows.push(m_kf + j);
            cols.push(j);
            vals.push(1.0);
            rows.push(m_kf + n + j);
            cols.push(j);
            vals.push(-1.0);
        }
        let m = m_kf + 2 * n;
        let a = CscMatrix::new_from_triplets(m, n, rows, cols, vals);
        let mut b = vec![0.0; m];
        for k in 0..m_kf {
            b[k] = -residual_floor[k];
        }
        for j in 0..n {
            b[m_kf + j] = 1.0;
        }
        let p_mat = CscMatrix::<f64>::zeros((n, n));
        let q: Vec<f64> = free.iter().map(|&p| self.costs[p]).collect();
        let settings = DefaultSettings {
            verbose: false,
            ..DefaultSettings::default()
        };
        let cones = [NonnegativeConeT(m)];
        let mut solver = DefaultSolver::new(&p_mat, &q, &a, &b, &cones, settings)
            .map_err(|e| EncodeError::Lp(format!("{e:?}")))?;
        solver.solve();
        let status = solver.solution.status;
        if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            return Err(EncodeError::Lp(format!("solver status {status:?}")));
        }
        let x = &solver.solution.x;
        let bound = fixed_cost + solver.solution.obj_val;
        // Round: restore by decreasing x (ties by weight), then prune the expensive redundant.
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&i, &j| {
            x[j].total_cmp(&x[i])
                .then(self.weights[free[i]].total_cmp(&self.weights[free[j]]))
                .then(i.cmp(&j))
        });
        let order: Vec<usize> = order.into_iter().map(|j| free[j]).collect();
        self.restore(&order, &mut keep, &mut count);
        let mut by_cost: Vec<usize> = free.iter().copied().filter(|&p| keep[p]).collect();
        by_cost.sort_by(|&a, &b| self.costs[b].total_cmp(&self.costs[a]).then(a.cmp(&b)));
        for p in by_cost {
            if self.keyframes_of[p]
                .iter()
                .all(|&k| count[k as usize] > self.floors[k as usize])
            {
                keep[p] = false;
                for &k in &self.keyframes_of[p] {
                    count[k as usize] -= 1;
                }
            }
        }
        Ok((keep, bound))
    }
}
