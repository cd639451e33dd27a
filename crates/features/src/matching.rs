//! Hamming matching of binary descriptors: brute force k=2 with the ratio test and optional
//! cross-check (edgeSLAM2's Algorithm 1: XOR + popcount over four 64-bit lanes, four candidates
//! per step), orientation-histogram consistency, and projection-guided search through a
//! [`FeatureGrid`].

use crate::describe::Descriptor;
use crate::grid::FeatureGrid;
use crate::orb::KeyPoint;
use crate::simd::dispatch;

/// ORB-SLAM's histogram length for rotation consistency (`HISTO_LENGTH = 30`).
pub const ROTATION_BINS: usize = 30;
/// ORB-SLAM keeps the second and third histogram peaks only when they hold at least this
/// fraction of the first peak's matches (`ComputeThreeMaxima`).
const SECONDARY_PEAK_FRACTION: f32 = 0.1;
/// Lowe's ratio used by OpenCV tutorials and ORB-SLAM's monocular initialisation is 0.7-0.9;
/// this default (0.8) is Lowe's value for SIFT and the common ORB choice.
pub const DEFAULT_RATIO: f32 = 0.8;
/// ORB-SLAM's strict Hamming threshold (`TH_LOW = 50`).
pub const TH_LOW: u32 = 50;
/// ORB-SLAM's loose Hamming threshold (`TH_HIGH = 100`).
pub const TH_HIGH: u32 = 100;
/// Larger than any distance between 256-bit descriptors.
const NO_DISTANCE: u32 = u32::MAX;

/// Hamming distance between two descriptors (popcount over four 64-bit lanes).
#[inline(always)]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    let mut d = 0;
    for i in 0..4 {
        let x = u64::from_le_bytes(a[8 * i..8 * i + 8].try_into().unwrap_or([0; 8]));
        let y = u64::from_le_bytes(b[8 * i..8 * i + 8].try_into().unwrap_or([0; 8]));
        d += (x ^ y).count_ones();
    }
    d
}

#[inline(always)]
fn lanes(d: &Descriptor) -> [u64; 4] {
    std::array::from_fn(|i| {
        u64::from_le_bytes([
            d[8 * i],
            d[8 * i + 1],
            d[8 * i + 2],
            d[8 * i + 3],
            d[8 * i + 4],
            d[8 * i + 5],
            d[8 * i + 6],
            d[8 * i + 7],
        ])
    })
}

#[inline(always)]
fn dist_lanes(q: &[u64; 4], t: &[u64; 4]) -> u32 {
    (q[0] ^ t[0]).count_ones()
        + (q[1] ^ t[1]).count_ones()
        + (q[2] ^ t[2]).count_ones()
        + (q[3] ^ t[3]).count_ones()
}

/// The two nearest train descriptors of one query.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Nearest2 {
    /// Index and distance of the nearest train descriptor (`u32::MAX` when there is none).
    pub best: u32,
    pub best_distance: u32,
    /// Index and distance of the second nearest (`u32::MAX` when there is none).
    pub second: u32,
    pub second_distance: u32,
}

impl Nearest2 {
    const EMPTY: Self = Self {
        best: u32::MAX,
        best_distance: NO_DISTANCE,
        second: u32::MAX,
        second_distance: NO_DISTANCE,
    };

    #[inline(always)]
    fn offer(&mut self, index: u32, distance: u32) {
        if distance < self.best_distance {
            self.second = self.best;
            self.second_distance = self.best_distance;
            self.best = index;
            self.best_distance = distance;
        } else if distance < self.second_distance {
            self.second = index;
            self.second_distance = distance;
        }
    }
}

#[inline(always)]
fn knn2_generic(query: &[Descriptor], train: &[Descriptor], out: &mut [Nearest2]) {
    let train_lanes: Vec<[u64; 4]> = train.iter().map(lanes).collect();
    for (q, o) in query.iter().zip(out.iter_mut()) {
        let q = lanes(q);
        let mut n = Nearest2::EMPTY;
        let chunks = train_lanes.chunks_exact(4);
        let tail = chunks.remainder();
        // Four distances per step (Algorithm 1's 4-way unroll), then the serial update.
        for (c, t) in chunks.enumerate() {
            let d0 = dist_lanes(&q, &t[0]);
            let d1 = dist_lanes(&q, &t[1]);
            let d2 = dist_lanes(&q, &t[2]);
            let d3 = dist_lanes(&q, &t[3]);
            // Most candidates lose to the current second best: skip the updates at once.
            if d0.min(d1).min(d2.min(d3)) >= n.second_distance {
                continue;
            }
            let base = 4 * c as u32;
            n.offer(base, d0);
            n.offer(base + 1, d1);
            n.offer(base + 2, d2);
            n.offer(base + 3, d3);
        }
        let base = (train_lanes.len() - tail.len()) as u32;
        for (i, t) in tail.iter().enumerate() {
            n.offer(base + i as u32, dist_lanes(&q, t));
        }
        *o = n;
    }
}

dispatch!(pub(crate) fn knn2_into(query: &[Descriptor], train: &[Descriptor], out: &mut [Nearest2]) => knn2_generic);

/// For every query, its two nearest train descriptors by brute force (single thread).
pub fn knn2(query: &[Descriptor], train: &[Descriptor]) -> Vec<Nearest2> {
    let mut out = vec![Nearest2::EMPTY; query.len()];
    knn2_into(query, train, &mut out);
    out
}

/// As [`knn2`], the queries split over the rayon pool (the "parallel reduction" of
/// Algorithm 1 is per query, so the parts never touch the same output).
pub fn knn2_parallel(query: &[Descriptor], train: &[Descriptor]) -> Vec<Nearest2> {
    use rayon::prelude::*;
    let mut out = vec![Nearest2::EMPTY; query.len()];
    const CHUNK: usize = 128;
    out.par_chunks_mut(CHUNK)
        .zip(query.par_chunks(CHUNK))
        .for_each(|(o, q)| knn2_into(q, train, o));
    out
}

/// One correspondence between a query and a train feature.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Match {
    pub query: u32,
    pub train: u32,
    pub distance: u32,
}

/// Brute-force matching settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatchConfig {
    /// Keep a match when best < ratio * second best (1.0 disables the test).
    pub ratio: f32,
    /// Keep a match only when the query is also the train's nearest query.
    pub cross_check: bool,
    /// Reject matches farther than this (256 disables).
    pub max_distance: u32,
}

impl Default for MatchConfig {
    fn default() -> Self {
        Self {
            ratio: DEFAULT_RATIO,
            cross_check: false,
            max_distance: 256,
        }
    }
}

/// Brute-force matching with the ratio test and optional cross-check.
pub fn match_descriptors(
    query: &[Descriptor],
    train: &[Descriptor],
    config: &MatchConfig,
) -> Vec<Match> {
    let nn = knn2(query, train);
    let reverse = if config.cross_check {
        Some(knn2(train, query))
    } else {
        None
    };
    let mut out = Vec::new();
    for (qi, n) in nn.iter().enumerate() {
        if n.best == u32::MAX || n.best_distance > config.max_distance {
            continue;
        }
        let passes_ratio = n.second == u32::MAX
            || (n.best_distance as f32) < config.ratio * n.second_distance as f32;
        if !passes_ratio {
            continue;
        }
        if let Some(rev) = &reverse
            && rev[n.best as usize].best != qi as u32
        {
            continue;
        }
        out.push(Match {
            query: qi as u32,
            train: n.best,
            distance: n.best_distance,
        });
    }
    out
}

/// Keeps the matches whose keypoint rotation difference falls in the three most populated of
/// `ROTATION_BINS` bins (the second and third only when they hold >= 10 % of the first), as
/// ORB-SLAM does: a rigid motion rotates every feature by about the same angle.
pub fn filter_by_orientation(
    matches: &[Match],
    query: &[KeyPoint],
    train: &[KeyPoint],
) -> Vec<Match> {
    let bin_of = |m: &Match| -> usize {
        let mut rot = query[m.query as usize].angle - train[m.train as usize].angle;
        if rot < 0.0 {
            rot += 360.0;
        }
        ((rot / 360.0 * ROTATION_BINS as f32) as usize).min(ROTATION_BINS - 1)
    };
    let mut hist = [0usize; ROTATION_BINS];
    for m in matches {
        hist[bin_of(m)] += 1;
    }
    let mut order: Vec<usize> = (0..ROTATION_BINS).collect();
    order.sort_by(|&a, &b| hist[b].cmp(&hist[a]));
    let top = hist[order[0]];
    let mut keep = [false; ROTATION_BINS];
    keep[order[0]] = true;
    for &b in &order[1..3] {
        if hist[b] as f32 >= SECONDARY_PEAK_FRACTION * top as f32 {
            keep[b] = true;
        }
    }
    matches
        .iter()
        .copied()
        .filter(|m| keep[bin_of(m)])
        .collect()
}

/// One query of a projection-guided search: a descriptor expected near a pixel.
#[derive(Clone, Copy, Debug)]
pub struct ProjectedQuery<'a> {
    pub descriptor: &'a Descriptor,
    /// Predicted position in the grid's coordinates (pixels).
    pub x: f32,
    pub y: f32,
    /// Search radius in pixels.
    pub radius: f32,
    /// Octaves to accept (inclusive).
    pub min_octave: u8,
    pub max_octave: u8,
}

/// Projection-guided search: for every query, the best train feature within its radius and
/// octave range, kept when its distance is <= `max_distance` and passes the ratio test against
/// the second best there. One train feature keeps only its best query.
pub fn search_by_projection(
    queries: &[ProjectedQuery<'_>],
    grid: &FeatureGrid,
    train: &[Descriptor],
    max_distance: u32,
    ratio: f32,
) -> Vec<Match> {
    let mut best_for_train: Vec<(u32, u32)> = vec![(u32::MAX, NO_DISTANCE); train.len()];
    let mut candidates = Vec::new();
    for (qi, q) in queries.iter().enumerate() {
        grid.features_in_area_into(
            q.x,
            q.y,
            q.radius,
            q.min_octave,
            q.max_octave,
            &mut candidates,
        );
        let mut n = Nearest2::EMPTY;
        for &ti in &candidates {
            if let Some(t) = train.get(ti) {
                n.offer(ti as u32, hamming(q.descriptor, t));
            }
        }
        if n.best == u32::MAX || n.best_distance > max_distance {
            continue;
        }
        if n.second != u32::MAX && n.best_distance as f32 >= ratio * n.second_distance as f32 {
            continue;
        }
        let slot = &mut best_for_train[n.best as usize];
        if n.best_distance < slot.1 {
            *slot = (qi as u32, n.best_distance);
        }
    }
    best_for_train
        .iter()
        .enumerate()
        .filter(|(_, (q, _))| *q != u32::MAX)
        .map(|(t, &(q, d))| Match {
            query: q,
            train: t as u32,
            distance: d,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_descriptors(n: usize, seed: u64) -> Vec<Descriptor> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                std::array::from_fn(|_| {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (s >> 56) as u8
                })
            })
            .collect()
    }

    #[test]
    fn hamming_counts_differing_bits() {
        let a = [0u8; 32];
        let mut b = [0u8; 32];
        b[0] = 0b1011;
        b[31] = 0xFF;
        assert_eq!(hamming(&a, &b), 11);
        assert_eq!(hamming(&b, &b), 0);
    }

    #[test]
    fn knn2_agrees_with_exhaustive_search() {
        let q = random_descriptors(37, 1);
        let t = random_descriptors(103, 2);
        let fast = knn2(&q, &t);
        let par = knn2_parallel(&q, &t);
        assert_eq!(fast, par);
        for (qi, n) in fast.iter().enumerate() {
            let mut d: Vec<(u32, u32)> = t
                .iter()
                .enumerate()
                .map(|(i, x)| (hamming(&q[qi], x), i as u32))
                .collect();
            d.sort();
            assert_eq!(n.best_distance, d[0].0);
            assert_eq!(n.second_distance, d[1].0);
            assert_eq!(hamming(&q[qi], &t[n.best as usize]), d[0].0);
            assert_ne!(n.best, n.second);
        }
    }

    #[test]
    fn ratio_and_cross_check_find_planted_pairs() {
        let t = random_descriptors(200, 3);
        // Queries: noisy copies (4 bits flipped) of train 0..50, in reverse order.
        let q: Vec<Descriptor> = (0..50)
            .map(|i| {
                let mut d = t[49 - i];
                d[i % 32] ^= 0b1111;
                d
            })
            .collect();
        let cfg = MatchConfig {
            cross_check: true,
            ..MatchConfig::default()
        };
        let m = match_descriptors(&q, &t, &cfg);
        assert_eq!(m.len(), 50);
        for x in &m {
            assert_eq!(x.train, 49 - x.query);
            assert_eq!(x.distance, 4);
        }
        // Pure noise queries fail the ratio test almost always.
        let noise = random_descriptors(100, 4);
        let m = match_descriptors(
            &noise,
            &t,
            &MatchConfig {
                ratio: 0.7,
                ..MatchConfig::default()
            },
        );
        assert!(m.len() < 10, "{}", m.len());
    }
}
