//! Entropy measurements behind the codec's models: `analyse FILE.raw...` (files from
//! `dump_submaps`). Prints, per submap, the ideal cost of candidate residual and root models
//! next to the bytes the codec spends now (residual position codes and contexts, count and
//! parent entropies, root references incl. to observations with `ANALYSE_ROOTS=1`, keypoint
//! reprojection errors, position predictors, covisibility); `analyse --time RUNS FILE.raw...`
//! times encode and decode (CPU medians; `ANALYSE_DECODE_ONLY=1` / `ANALYSE_ENCODE_ONLY=1`
//! for one of them, `ANALYSE_CONTEXTS=none|roots` for another descriptor mode). The figures behind format 4 are in the crate's commit messages.
// Per-bit and per-axis loops index several parallel arrays.
#![allow(clippy::needless_range_loop)]
use map_codec::{
    CodecConfig, CovisibilityEdge, Descriptor, Feature, Keyframe, MapPoint, Submap, encode,
    hamming, stats,
};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector4};

struct Cursor<'a>(&'a [u8], usize);
impl Cursor<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.0[self.1..self.1 + N]);
        self.1 += N;
        a
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
}

/// Inverse of `to_raw_bytes`.
fn from_raw(b: &[u8]) -> Submap {
    let mut c = Cursor(b, 0);
    let agent_id = c.u32();
    let map_id = c.u32();
    let epoch = c.u64();
    let nk = c.u32();
    let np = c.u32();
    let mut keyframes = Vec::new();
    for _ in 0..nk {
        let id = c.u64();
        let v: Vec<f64> = (0..7).map(|_| c.f64()).collect();
        let rotation =
            UnitQuaternion::new_unchecked(Quaternion::from(Vector4::new(v[0], v[1], v[2], v[3])));
        let pose = Isometry3::from_parts(Translation3::new(v[4], v[5], v[6]), rotation);
        let nf = c.u32();
        let features = (0..nf)
            .map(|_| {
                let keypoint = [c.f32(), c.f32()];
                let descriptor: Descriptor = c.take();
                let pid = c.u64();
                Feature {
                    keypoint,
                    descriptor,
                    point_id: (pid != u64::MAX).then_some(pid),
                }
            })
            .collect();
        let ne = c.u32();
        let covisibility = (0..ne)
            .map(|_| CovisibilityEdge {
                keyframe_id: c.u64(),
                weight: c.u32(),
            })
            .collect();
        keyframes.push(Keyframe {
            id,
            camera_from_world: pose,
            features,
            covisibility,
        });
    }
    let mut points = Vec::new();
    for _ in 0..np {
        let id = c.u64();
        let position = [c.f32(), c.f32(), c.f32()];
        let descriptor: Descriptor = c.take();
        let n = c.u32();
        c.1 += 12 * n as usize;
        points.push(MapPoint {
            id,
            position,
            descriptor,
        });
    }
    Submap {
        agent_id,
        map_id,
        epoch,
        keyframes,
        points,
    }
}

fn words(d: &Descriptor) -> [u64; 4] {
    std::array::from_fn(|i| u64::from_le_bytes(d[8 * i..8 * i + 8].try_into().unwrap()))
}

fn bit(w: &[u64; 4], i: usize) -> bool {
    (w[i / 64] >> (i % 64)) & 1 == 1
}

fn h2(p: f64) -> f64 {
    if p <= 0.0 || p >= 1.0 {
        0.0
    } else {
        -(p * p.log2() + (1.0 - p) * (1.0 - p).log2())
    }
}

/// Prim MST as the codec does (parent indices, 0 = root).
fn mst(root: &Descriptor, obs: &[Descriptor]) -> Vec<usize> {
    let n = obs.len();
    let mut parent = vec![0usize; n + 1];
    let mut best: Vec<(u32, usize, bool)> =
        obs.iter().map(|d| (hamming(root, d), 0, false)).collect();
    for _ in 0..n {
        let (j, _) = best
            .iter()
            .enumerate()
            .filter(|(_, e)| !e.2)
            .min_by_key(|(_, e)| e.0)
            .unwrap();
        best[j].2 = true;
        parent[j + 1] = best[j].1;
        for k in 0..n {
            if !best[k].2 {
                let d = hamming(&obs[j], &obs[k]);
                if d < best[k].0 {
                    best[k] = (d, j + 1, false);
                }
            }
        }
    }
    parent
}

fn bfs(parent: &[usize]) -> Vec<usize> {
    let mut order = Vec::new();
    let mut queue = vec![0usize];
    let mut head = 0;
    while head < queue.len() {
        let p = queue[head];
        head += 1;
        for j in 1..parent.len() {
            if parent[j] == p && j != p {
                order.push(j);
                queue.push(j);
            }
        }
    }
    order
}

/// Adaptive binary counter (KT estimator) cost.
#[derive(Clone, Copy)]
struct Kt(f64, f64);
impl Kt {
    fn new() -> Self {
        Kt(0.4, 0.4)
    }
    fn cost(&mut self, b: bool) -> f64 {
        let p = if b { self.1 } else { self.0 } / (self.0 + self.1);
        if b {
            self.1 += 1.0
        } else {
            self.0 += 1.0
        }
        -p.log2()
    }
}

fn log2_binom(n: u32, k: u32) -> f64 {
    let mut a = 0.0;
    for i in 0..k {
        a += ((n - i) as f64).log2() - ((i + 1) as f64).log2();
    }
    a
}

struct Residual {
    bits: [u64; 4],
    history: [u64; 4],
    parent_is_root: bool,
    depth: usize,
    /// Per bit: times it flipped on this point so far (saturating at 3).
    flips: [u8; 256],
    /// Per bit: decoded descriptors of this point (root included) whose bit differs from the
    /// parent's.
    disagree: [u8; 256],
    decoded: u8,
    /// Parent XOR the point's root descriptor.
    parent_vs_root: [u64; 4],
    kf_gap: u32,
    level_diff: u32,
    level: u32,
}

fn level_of(kp: [f32; 2]) -> u32 {
    let tables = [
        map_codec::ORB_SLAM_LATTICE.scales(),
        map_codec::ORB_SLAM_LATTICE.power_scales(),
    ];
    for t in &tables {
        for (l, &sc) in t.iter().enumerate() {
            if kp.iter().all(|&x| {
                let i = (x as f64 / sc as f64).round();
                ((i as f32) * sc).to_bits() == x.to_bits()
            }) {
                return l as u32;
            }
        }
    }
    8
}

fn rice_k(max_gap: u32, ones: u32) -> u32 {
    let a = 31 - (11 * max_gap).max(1).leading_zeros();
    let b = 31 - (16 * (ones + 1)).leading_zeros();
    a.saturating_sub(b).min(7)
}

/// Bits the codec's Rice coder spends on ascending `positions` below `space`.
fn rice_cost(positions: &[u32], space: u32) -> f64 {
    let mut next = 0u32;
    let mut ones = positions.len() as u32;
    let mut bits = 0.0;
    for &pos in positions {
        let slots = space - next;
        if slots == ones {
            return bits;
        }
        let max_gap = slots - ones;
        let gap = pos - next;
        let k = rice_k(max_gap, ones);
        let q = gap >> k;
        let q_max = max_gap >> k;
        bits += (q + (q < q_max) as u32 + k) as f64;
        next = pos + 1;
        ones -= 1;
    }
    bits
}

/// Rice with one k per residual (from the mean gap), or Golomb with one M per residual
/// (`golomb`), or Golomb with M re-derived per gap (`adaptive`).
fn alt_cost(positions: &[u32], space: u32, golomb: bool, adaptive: bool) -> f64 {
    alt_cost_t(positions, space, golomb, adaptive, 2)
}

/// `truncation`: 0 none, 1 only when no quotient is possible, 2 at every gap.
fn alt_cost_t(positions: &[u32], space: u32, golomb: bool, adaptive: bool, truncation: u32) -> f64 {
    let count = positions.len() as u32;
    if count == 0 || count == space {
        return 0.0;
    }
    let m_of = |max_gap: u32, ones: u32| -> u32 {
        let p = ones as f64 / (max_gap + ones) as f64;
        let _ = (((2.0 - p).ln() / -(1.0 - p).ln()).ceil().max(1.0)) as u32;
        ((710 * (max_gap + ones)).saturating_sub(870 * ones))
            .div_ceil(1024 * ones)
            .max(1)
    };
    let k0 = rice_k(space - count, count);
    let m0 = m_of(space - count, count);
    let mut next = 0u32;
    let mut ones = count;
    let mut bits = 0.0;
    for &pos in positions {
        let slots = space - next;
        if slots == ones {
            return bits;
        }
        let max_gap = slots - ones;
        let gap = pos - next;
        if golomb {
            let m = if adaptive { m_of(max_gap, ones) } else { m0 };
            let q = gap / m;
            let r = gap % m;
            let b = 32 - (m - 1).leading_zeros();
            let t = (1u32 << b) - m;
            let q_max = max_gap / m;
            let closed = match truncation {
                0 => 1,
                1 => (q_max > 0) as u32,
                _ => (q < q_max) as u32,
            };
            bits += (q + closed) as f64 + if r < t { b.saturating_sub(1) } else { b } as f64;
        } else {
            let k = k0;
            let q = gap >> k;
            let q_max = max_gap >> k;
            bits += (q + (q < q_max) as u32 + k) as f64;
        }
        next = pos + 1;
        ones -= 1;
    }
    bits
}

/// Golomb variants of one residual part's positions (bits): `per_gap` re-derives M per gap,
/// `last_bucket` codes the remainder in the last possible quotient bucket in truncated binary
/// over the values left there, `last_uniform` codes the last position in truncated binary
/// over its slots.
fn variant_cost(
    positions: &[u32],
    space: u32,
    per_gap: bool,
    last_bucket: bool,
    last_uniform: bool,
) -> f64 {
    variant_cost_k(
        positions,
        space,
        if per_gap { 256 } else { 0 },
        last_bucket,
        last_uniform,
        false,
    )
}

fn variant_cost_k(
    positions: &[u32],
    space: u32,
    per_gap_below: u32,
    last_bucket: bool,
    last_uniform: bool,
    halves: bool,
) -> f64 {
    let count = positions.len() as u32;
    if count == 0 || count == space {
        return 0.0;
    }
    let m_of = |slots: u32, ones: u32| -> u32 {
        ((710 * slots).saturating_sub(870 * ones))
            .div_ceil(1024 * ones)
            .max(1)
    };
    let tb = |r: u32, n: u32| -> f64 {
        if n <= 1 {
            return 0.0;
        }
        let b = 32 - (n - 1).leading_zeros();
        let t = (1u32 << b) - n;
        if r < t { (b - 1) as f64 } else { b as f64 }
    };
    let m0 = m_of(space, count);
    let mut mh = m0;
    let mut next = 0u32;
    let mut ones = count;
    let mut bits = 0.0;
    for &pos in positions {
        let slots = space - next;
        if halves && (ones == count / 2 || ones == count / 4) {
            mh = m_of(slots, ones);
        }
        if slots == ones {
            return bits;
        }
        let max_gap = slots - ones;
        let gap = pos - next;
        if last_uniform && ones == 1 {
            bits += tb(gap, max_gap + 1);
        } else {
            let m = if ones <= per_gap_below {
                m_of(slots, ones)
            } else if halves {
                mh
            } else {
                m0
            };
            let q = gap / m;
            let r = gap % m;
            let q_max = max_gap / m;
            let closed = (q < q_max) as u32;
            let values = if last_bucket && q == q_max {
                max_gap - q_max * m + 1
            } else {
                m
            };
            bits += (q + closed) as f64 + tb(r, values);
        }
        next = pos + 1;
        ones -= 1;
    }
    bits
}

/// Empirical conditional entropy (bits, total) of `symbols` given `contexts` (static, two-pass).
fn cond_entropy(pairs: &[(u32, u32)]) -> f64 {
    use std::collections::HashMap;
    let mut joint: HashMap<(u32, u32), f64> = HashMap::new();
    let mut marg: HashMap<u32, f64> = HashMap::new();
    for &(c, v) in pairs {
        *joint.entry((c, v)).or_default() += 1.0;
        *marg.entry(c).or_default() += 1.0;
    }
    joint
        .iter()
        .map(|(&(c, _), &n)| -n * (n / marg[&c]).log2())
        .sum()
}

fn thread_cpu_s() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid, writable timespec for the duration of the call.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// `analyse --time RUNS FILE.raw...`: median CPU MB/s of encode and decode, sizes.
fn time_files(runs: usize, paths: &[String]) {
    let config = CodecConfig {
        descriptor_contexts: match std::env::var("ANALYSE_CONTEXTS").as_deref() {
            Ok("none") => map_codec::DescriptorContexts::None,
            Ok("roots") => map_codec::DescriptorContexts::Roots,
            _ => map_codec::DescriptorContexts::RootsAndObservations,
        },
        ..CodecConfig::default()
    };
    for path in paths {
        let s = from_raw(&std::fs::read(path).unwrap())
            .streamlined()
            .unwrap();
        let raw = map_codec::to_raw_bytes(&s).unwrap().len() as f64;
        let bytes = encode(&s, &config).unwrap();
        assert_eq!(map_codec::decode(&bytes).unwrap(), s);
        let med = |f: &mut dyn FnMut()| {
            let mut t: Vec<f64> = (0..runs)
                .map(|_| {
                    let c = thread_cpu_s();
                    f();
                    thread_cpu_s() - c
                })
                .collect();
            t.sort_by(f64::total_cmp);
            t[runs / 2]
        };
        if std::env::var("ANALYSE_DECODE_ONLY").is_ok() {
            let d = med(&mut || {
                std::hint::black_box(map_codec::decode(&bytes).unwrap());
            });
            println!("{path}: decode {:.0} MB/s", raw / 1e6 / d);
            continue;
        }
        if std::env::var("ANALYSE_ENCODE_ONLY").is_ok() {
            let e = med(&mut || {
                std::hint::black_box(encode(&s, &config).unwrap());
            });
            println!("{path}: encode {:.0} MB/s", raw / 1e6 / e);
            continue;
        }
        let e = med(&mut || {
            std::hint::black_box(encode(&s, &config).unwrap());
        });
        let d = med(&mut || {
            std::hint::black_box(map_codec::decode(&bytes).unwrap());
        });
        println!(
            "{path}: {} B, encode {:.0} MB/s, decode {:.0} MB/s (CPU medians of {runs})",
            bytes.len(),
            raw / 1e6 / e,
            raw / 1e6 / d
        );
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--time") {
        return time_files(args[1].parse().unwrap(), &args[2..]);
    }
    for path in args {
        let s = from_raw(&std::fs::read(&path).unwrap())
            .streamlined()
            .unwrap();
        let index = s.observation_index().unwrap();
        let bytes = encode(&s, &CodecConfig::default()).unwrap();
        let st = stats(&bytes).unwrap();
        let sec = |n: &str| st.sections.iter().find(|x| x.name == n).unwrap().bytes;
        println!(
            "== {path}: {} points, {} obs, total {} B, residuals {} B, roots {} B, positions {} B, keypoints {} B",
            s.points.len(),
            index.refs.len(),
            bytes.len(),
            sec("residuals"),
            sec("root_descriptors"),
            sec("positions"),
            sec("keypoints")
        );
        println!(
            "  sections: {}",
            st.sections
                .iter()
                .map(|x| format!("{} {}", x.name, x.bytes))
                .collect::<Vec<_>>()
                .join(", ")
        );
        {
            // Covisibility edges vs points shared inside the submap.
            use std::collections::HashMap;
            let mut shared: HashMap<(u64, u64), u32> = HashMap::new();
            for p in 0..s.points.len() {
                let kfs: Vec<u64> = index
                    .of_point(p)
                    .iter()
                    .map(|r| s.keyframes[r.keyframe as usize].id)
                    .collect();
                for &a in &kfs {
                    for &b in &kfs {
                        if a != b {
                            *shared.entry((a, b)).or_default() += 1;
                        }
                    }
                }
            }
            let ids: std::collections::HashSet<u64> = s.keyframes.iter().map(|k| k.id).collect();
            let (mut edges, mut inside, mut equal, mut absdiff) = (0, 0, 0, 0u64);
            let mut pairs_over_15 = 0;
            for kf in &s.keyframes {
                for e in &kf.covisibility {
                    edges += 1;
                    if ids.contains(&e.keyframe_id) {
                        inside += 1;
                        let sh = shared.get(&(kf.id, e.keyframe_id)).copied().unwrap_or(0);
                        if sh == e.weight {
                            equal += 1;
                        }
                        absdiff += sh.abs_diff(e.weight) as u64;
                    }
                }
            }
            for &v in shared.values() {
                if v >= 15 {
                    pairs_over_15 += 1;
                }
            }
            println!(
                "  covisibility: {edges} edges, {inside} to keyframes in the submap, {equal} with weight = points shared in the submap, mean |diff| {:.1}; ordered pairs sharing >= 15: {pairs_over_15}",
                absdiff as f64 / inside.max(1) as f64
            );
        }
        let mut res: Vec<Residual> = Vec::new();
        let mut root_equals_obs = 0;
        let (mut parent_syms, mut kf_gaps, mut obs_counts): (Vec<(u32, u32)>, Vec<u32>, Vec<u32>) =
            (Vec::new(), Vec::new(), Vec::new());
        for (p, point) in s.points.iter().enumerate() {
            let obs: Vec<Descriptor> = index
                .of_point(p)
                .iter()
                .map(|r| s.keyframes[r.keyframe as usize].features[r.feature as usize].descriptor)
                .collect();
            if obs.contains(&point.descriptor) {
                root_equals_obs += 1;
            }
            let refs = index.of_point(p);
            let kps: Vec<[f32; 2]> = refs
                .iter()
                .map(|r| s.keyframes[r.keyframe as usize].features[r.feature as usize].keypoint)
                .collect();
            let levels: Vec<u32> = kps.iter().map(|&k| level_of(k)).collect();
            let parent = mst(&point.descriptor, &obs);
            obs_counts.push(obs.len() as u32);
            for w in refs.windows(2) {
                kf_gaps.push(w[1].keyframe - w[0].keyframe - 1);
            }
            if obs.len() >= 2 {
                for j in 1..=obs.len() {
                    let sym = if parent[j] == 0 {
                        0
                    } else {
                        let off = parent[j] as i64 - j as i64;
                        if off > 0 {
                            (2 * off - 1) as u32
                        } else {
                            (-2 * off) as u32
                        }
                    };
                    parent_syms.push(((j.min(3) * 8 + obs.len().min(7)) as u32, sym));
                }
            }
            let mut decoded: Vec<[u64; 4]> = vec![words(&point.descriptor)];
            let mut flips = [0u8; 256];
            let mut history = [0u64; 4];
            let mut depth = vec![0usize; obs.len() + 1];
            for j in bfs(&parent) {
                let pd = if parent[j] == 0 {
                    point.descriptor
                } else {
                    obs[parent[j] - 1]
                };
                depth[j] = depth[parent[j]] + 1;
                let r = words(&obs[j - 1]);
                let q = words(&pd);
                let bits: [u64; 4] = std::array::from_fn(|i| r[i] ^ q[i]);
                let mut disagree = [0u8; 256];
                for (i, d) in disagree.iter_mut().enumerate() {
                    *d = decoded.iter().filter(|w| bit(w, i) != bit(&q, i)).count() as u8;
                }
                let (kf_gap, level_diff) = if parent[j] == 0 {
                    (0, 0)
                } else {
                    let a = parent[j] - 1;
                    (
                        refs[j - 1].keyframe.abs_diff(refs[a].keyframe),
                        levels[j - 1].abs_diff(levels[a]),
                    )
                };
                res.push(Residual {
                    bits,
                    history,
                    parent_is_root: parent[j] == 0,
                    depth: depth[j],
                    flips,
                    disagree,
                    decoded: decoded.len() as u8,
                    parent_vs_root: {
                        let rd = words(&point.descriptor);
                        std::array::from_fn(|i| q[i] ^ rd[i])
                    },
                    kf_gap,
                    level_diff,
                    level: levels[j - 1],
                });
                decoded.push(r);
                for (i, f) in flips.iter_mut().enumerate() {
                    if bit(&bits, i) {
                        *f = (*f + 1).min(3);
                    }
                }
                for i in 0..4 {
                    history[i] |= bits[i];
                }
            }
        }
        println!(
            "  parent symbols: {} (static entropy {:.0} B; given j and n buckets {:.0} B); keyframe gaps: {} (entropy {:.0} B); counts entropy {:.0} B",
            parent_syms.len(),
            cond_entropy(&parent_syms.iter().map(|&(_, v)| (0, v)).collect::<Vec<_>>()) / 8.0,
            cond_entropy(&parent_syms) / 8.0,
            kf_gaps.len(),
            cond_entropy(&kf_gaps.iter().map(|&v| (0, v)).collect::<Vec<_>>()) / 8.0,
            cond_entropy(&obs_counts.iter().map(|&v| (0, v)).collect::<Vec<_>>()) / 8.0,
        );
        println!(
            "roots equal to one of their observations: {root_equals_obs} of {}",
            s.points.len()
        );
        // Flip rates per position, outside / inside history.
        let mut cnt = [[[0u64; 2]; 256]; 2]; // [inside][pos][bit]
        for r in &res {
            for i in 0..256 {
                let inh = bit(&r.history, i) as usize;
                cnt[inh][i][bit(&r.bits, i) as usize] += 1;
            }
        }
        let rate = |inh: usize, i: usize| {
            let c = cnt[inh][i];
            c[1] as f64 / (c[0] + c[1]).max(1) as f64
        };
        let mut out_rates: Vec<f64> = (0..256).map(|i| rate(0, i)).collect();
        out_rates.sort_by(f64::total_cmp);
        println!(
            "outside-history flip rate per position: min {:.3} p10 {:.3} median {:.3} p90 {:.3} max {:.3}",
            out_rates[0], out_rates[25], out_rates[128], out_rates[230], out_rates[255]
        );
        let mut in_rates: Vec<f64> = (0..256).map(|i| rate(1, i)).collect();
        in_rates.sort_by(f64::total_cmp);
        println!(
            "inside-history flip rate per position: min {:.3} p10 {:.3} median {:.3} p90 {:.3} max {:.3}",
            in_rates[0], in_rates[25], in_rates[128], in_rates[230], in_rates[255]
        );
        // Ideal costs (bits).
        // A: uniform within class given the counts (≈ the current coder's positions) + count
        // entropy (empirical).
        let mut a_pos = 0.0;
        let mut b_static = 0.0;
        let mut n_bits_out = 0u64;
        let mut n_bits_in = 0u64;
        for r in &res {
            let hs: u32 = r.history.iter().map(|w| w.count_ones()).sum();
            let n_in: u32 = (0..4)
                .map(|i| (r.bits[i] & r.history[i]).count_ones())
                .sum();
            let n_all: u32 = r.bits.iter().map(|w| w.count_ones()).sum();
            let n_out = n_all - n_in;
            n_bits_out += n_out as u64;
            n_bits_in += n_in as u64;
            a_pos += log2_binom(256 - hs, n_out) + log2_binom(hs, n_in);
            for i in 0..256 {
                let inh = bit(&r.history, i) as usize;
                let p = rate(inh, i);
                let b = bit(&r.bits, i);
                b_static += -(if b { p } else { 1.0 - p }).max(1e-9).log2();
            }
        }
        // C: adaptive per-position contexts (KT) by (inside, parent_is_root).
        let mut kt = vec![Kt::new(); 256 * 4];
        let mut c_adapt = 0.0;
        // D: adaptive per position by (inside, depth bucket)
        let mut kt_d = vec![Kt::new(); 256 * 2 * 3];
        let mut d_adapt = 0.0;
        // E: global (non-positional) adaptive by (inside, parent_is_root): the no-position baseline.
        let mut kt_e = [Kt::new(); 4];
        let mut e_adapt = 0.0;
        for r in &res {
            for i in 0..256 {
                let inh = bit(&r.history, i) as usize;
                let b = bit(&r.bits, i);
                let c = inh * 2 + r.parent_is_root as usize;
                c_adapt += kt[c * 256 + i].cost(b);
                e_adapt += kt_e[c].cost(b);
                let db = r.depth.min(3) - 1;
                d_adapt += kt_d[(inh * 3 + db) * 256 + i].cost(b);
            }
        }
        println!(
            "residuals: {} (set bits outside {n_bits_out}, inside {n_bits_in}); actual {} B",
            res.len(),
            sec("residuals")
        );
        println!(
            "  uniform positions given counts (no count cost): {:.0} B; static per-position (in/out): {:.0} B; adaptive per-position (in/out × root): {:.0} B; adaptive per-position (in/out × depth): {:.0} B; adaptive non-positional (in/out × root): {:.0} B",
            a_pos / 8.0,
            b_static / 8.0,
            c_adapt / 8.0,
            d_adapt / 8.0,
            e_adapt / 8.0
        );
        // Exact accounting of the position codes.
        let (mut rice_out, mut rice_out_ranked, mut rice_in) = (0.0, 0.0, 0.0);
        let (mut ideal_out, mut ideal_out_ranked, mut ideal_in) = (0.0, 0.0, 0.0);
        let mut in_counts: Vec<(u32, u32)> = Vec::new();
        let mut alt = [0.0f64; 5];
        // Golomb variants (see `variant_cost`).
        let (mut v, mut w) = ([0.0f64; 7], [0.0f64; 6]);
        for r in &res {
            let hs: u32 = r.history.iter().map(|w| w.count_ones()).sum();
            let (mut out_pos, mut out_rank, mut in_rank) = (vec![], vec![], vec![]);
            let (mut ro, mut ri) = (0u32, 0u32);
            for i in 0..256 {
                if bit(&r.history, i) {
                    if bit(&r.bits, i) {
                        in_rank.push(ri);
                    }
                    ri += 1;
                } else {
                    if bit(&r.bits, i) {
                        out_pos.push(i as u32);
                        out_rank.push(ro);
                    }
                    ro += 1;
                }
            }
            for (k, &(pg, lb, lu)) in [
                (false, false, false),
                (false, true, false),
                (false, false, true),
                (false, true, true),
                (true, false, false),
                (true, true, false),
                (true, true, true),
            ]
            .iter()
            .enumerate()
            {
                v[k] += variant_cost(&out_rank, 256 - hs, pg, lb, lu)
                    + variant_cost(&in_rank, hs, pg, lb, lu);
            }
            for (k, &(kk, hv)) in [
                (2u32, false),
                (4, false),
                (8, false),
                (0, true),
                (4, true),
                (8, true),
            ]
            .iter()
            .enumerate()
            {
                w[k] += variant_cost_k(&out_rank, 256 - hs, kk, true, true, hv)
                    + variant_cost_k(&in_rank, hs, kk, true, true, hv);
            }
            alt[0] +=
                alt_cost(&out_rank, 256 - hs, false, false) + alt_cost(&in_rank, hs, false, false);
            alt[1] +=
                alt_cost(&out_rank, 256 - hs, true, false) + alt_cost(&in_rank, hs, true, false);
            alt[2] +=
                alt_cost(&out_rank, 256 - hs, true, true) + alt_cost(&in_rank, hs, true, true);
            alt[3] += alt_cost_t(&out_rank, 256 - hs, true, false, 0)
                + alt_cost_t(&in_rank, hs, true, false, 0);
            alt[4] += alt_cost_t(&out_rank, 256 - hs, true, false, 1)
                + alt_cost_t(&in_rank, hs, true, false, 1);
            rice_out += rice_cost(&out_pos, 256);
            rice_out_ranked += rice_cost(&out_rank, 256 - hs);
            rice_in += rice_cost(&in_rank, hs);
            ideal_out += log2_binom(256, out_pos.len() as u32);
            ideal_out_ranked += log2_binom(256 - hs, out_pos.len() as u32);
            ideal_in += log2_binom(hs, in_rank.len() as u32);
            if hs > 0 {
                let bucket = (31 - hs.max(1).leading_zeros()).saturating_sub(2).min(5);
                in_counts.push((bucket, in_rank.len() as u32));
            }
        }
        {
            // Inside count given the outside count (bucketed) and the history bucket.
            let mut a: Vec<(u32, u32)> = Vec::new();
            let mut b: Vec<(u32, u32)> = Vec::new();
            let mut c: Vec<(u32, u32)> = Vec::new();
            for r in &res {
                let hs: u32 = r.history.iter().map(|w| w.count_ones()).sum();
                if hs == 0 {
                    continue;
                }
                let n_in: u32 = (0..4)
                    .map(|i| (r.bits[i] & r.history[i]).count_ones())
                    .sum();
                let n_out: u32 = (0..4)
                    .map(|i| (r.bits[i] & !r.history[i]).count_ones())
                    .sum();
                let hb = (31 - hs.max(1).leading_zeros()).saturating_sub(2).min(5);
                let ob = (32 - n_out.leading_zeros()).min(6);
                a.push((hb, n_in));
                b.push((hb * 8 + ob, n_in));
                // finer history: hs/4 buckets
                c.push(((hs / 4).min(40) * 8 + ob, n_in));
            }
            println!(
                "  inside count entropy: by history bucket {:.0} B, + outside-count bucket {:.0} B, finer history + outside {:.0} B",
                cond_entropy(&a) / 8.0,
                cond_entropy(&b) / 8.0,
                cond_entropy(&c) / 8.0
            );
        }
        println!(
            "  positions outside: rice {:.0} B (ideal {:.0}), as ranks among non-history bits: rice {:.0} B (ideal {:.0}); inside: rice {:.0} B (ideal {:.0}); inside count entropy {:.0} B",
            rice_out / 8.0,
            ideal_out / 8.0,
            rice_out_ranked / 8.0,
            ideal_out_ranked / 8.0,
            rice_in / 8.0,
            ideal_in / 8.0,
            cond_entropy(&in_counts) / 8.0
        );
        println!(
            "  ranked positions (out + in): adaptive rice {:.0} B, rice k per residual {:.0} B, golomb M per residual {:.0} B, golomb M per gap {:.0} B, ideal {:.0} B; golomb per residual truncation none {:.0} B, only q_max = 0 {:.0} B",
            (rice_out_ranked + rice_in) / 8.0,
            alt[0] / 8.0,
            alt[1] / 8.0,
            alt[2] / 8.0,
            (ideal_out_ranked + ideal_in) / 8.0,
            alt[3] / 8.0,
            alt[4] / 8.0
        );
        println!(
            "  with the last bucket and last position: M per gap below 2/4/8 ones left {:.0} {:.0} {:.0} (8: format 9); M again at half and a quarter of the ones left {:.0}, and per gap below 4 {:.0}, below 8 {:.0}",
            w[0] / 8.0,
            w[1] / 8.0,
            w[2] / 8.0,
            w[3] / 8.0,
            w[4] / 8.0,
            w[5] / 8.0
        );
        println!(
            "  golomb variants: one M per part (format 8) {:.0} B, last bucket {:.0}, last uniform {:.0}, both {:.0}; per gap {:.0}, + last bucket {:.0}, + last uniform {:.0}",
            v[0] / 8.0,
            v[1] / 8.0,
            v[2] / 8.0,
            v[3] / 8.0,
            v[4] / 8.0,
            v[5] / 8.0,
            v[6] / 8.0
        );
        // Richer per-bit contexts (non-positional, adaptive).
        let mut kt_f = vec![Kt::new(); 4 * 4 * 2];
        let mut f_adapt = 0.0;
        let mut kt_g = vec![Kt::new(); 4 * 4 * 4 * 2];
        let mut g_adapt = 0.0;
        for r in &res {
            let nb = match r.decoded {
                1 => 0,
                2 => 1,
                3 | 4 => 2,
                _ => 3,
            };
            for i in 0..256 {
                let b = bit(&r.bits, i);
                let c = (r.flips[i] as usize * 4 + nb) * 2 + r.parent_is_root as usize;
                f_adapt += kt_f[c].cost(b);
                let dis = r.disagree[i] as usize;
                let dc = if dis == 0 {
                    0
                } else if 2 * dis < r.decoded as usize {
                    1
                } else if 2 * dis == r.decoded as usize {
                    2
                } else {
                    3
                };
                let c = ((r.flips[i].min(3) as usize * 4 + nb) * 4 + dc) * 2
                    + r.parent_is_root as usize;
                g_adapt += kt_g[c].cost(b);
            }
        }
        println!(
            "  adaptive per-bit (flips × decoded × root): {:.0} B; (+ majority disagreement): {:.0} B",
            f_adapt / 8.0,
            g_adapt / 8.0
        );
        // Positions split three ways: outside the history; inside it with the parent on the
        // majority side of the point's decoded descriptors; inside it with the parent in the
        // minority (or a tie). Ideal: uniform positions given each class's count, plus the
        // counts' entropy given (class, class size bucket).
        {
            let (mut two, mut three) = (0.0f64, 0.0f64);
            let mut two_counts: Vec<(u32, u32)> = vec![];
            let mut three_counts: Vec<(u32, u32)> = vec![];
            let bucket = |n: u32| 32 - n.leading_zeros();
            for r in &res {
                let (mut size, mut set) = ([0u32; 3], [0u32; 3]);
                for i in 0..256 {
                    let class = if !bit(&r.history, i) {
                        0
                    } else if 2 * (r.disagree[i] as usize) < r.decoded as usize {
                        1
                    } else {
                        2
                    };
                    size[class] += 1;
                    set[class] += bit(&r.bits, i) as u32;
                }
                let (hs, hn) = (size[1] + size[2], set[1] + set[2]);
                two += log2_binom(size[0], set[0]) + log2_binom(hs, hn);
                two_counts.push((bucket(size[0]), set[0]));
                if hs > 0 {
                    two_counts.push((100 + bucket(hs), hn));
                }
                for c in 0..3 {
                    three += log2_binom(size[c], set[c]);
                    if size[c] > 0 {
                        three_counts.push((100 * c as u32 + bucket(size[c]), set[c]));
                    }
                }
            }
            println!(
                "  positions + counts, history split by the parent's side of the majority: two classes {:.0} B, three classes {:.0} B",
                (two + cond_entropy(&two_counts)) / 8.0,
                (three + cond_entropy(&three_counts)) / 8.0
            );
            // Two other references for the split (format 10 keeps the majority with ties on the
            // minority side): the root alone (the parent's bit equal to the root's or not), and
            // the majority with ties on the root's side.
            let split_cost = |class_of: &dyn Fn(&Residual, usize) -> usize| -> f64 {
                let (mut positions, mut counts) = (0.0f64, Vec::<(u32, u32)>::new());
                for r in &res {
                    let (mut size, mut set) = ([0u32; 3], [0u32; 3]);
                    for i in 0..256 {
                        let class = if bit(&r.history, i) {
                            class_of(r, i)
                        } else {
                            0
                        };
                        size[class] += 1;
                        set[class] += bit(&r.bits, i) as u32;
                    }
                    for c in 0..3 {
                        positions += log2_binom(size[c], set[c]);
                        if size[c] > 0 {
                            counts.push((100 * c as u32 + bucket(size[c]), set[c]));
                        }
                    }
                }
                (positions + cond_entropy(&counts)) / 8.0
            };
            let by_root = split_cost(&|r, i| 1 + bit(&r.parent_vs_root, i) as usize);
            let ties_to_root = split_cost(&|r, i| {
                let (dis2, n) = (2 * r.disagree[i] as usize, r.decoded as usize);
                if dis2 < n || (dis2 == n && !bit(&r.parent_vs_root, i)) {
                    1
                } else {
                    2
                }
            });
            println!(
                "  positions + counts, three classes by the parent against the root {by_root:.0} B, by the majority with ties on the root's side {ties_to_root:.0} B"
            );
        }
        // Count entropy: outside count given contexts.
        let out_count = |r: &Residual| -> u32 {
            (0..4)
                .map(|i| (r.bits[i] & !r.history[i]).count_ones())
                .sum()
        };
        let cur: Vec<(u32, u32)> = res
            .iter()
            .map(|r| {
                let hs: u32 = r.history.iter().map(|w| w.count_ones()).sum();
                (
                    (!r.parent_is_root) as u32 + 2 * (hs > 0) as u32,
                    out_count(r),
                )
            })
            .collect();
        let with_gap: Vec<(u32, u32)> = res
            .iter()
            .map(|r| {
                let hs: u32 = r.history.iter().map(|w| w.count_ones()).sum();
                (
                    (!r.parent_is_root) as u32
                        + 2 * (hs > 0) as u32
                        + 4 * r.kf_gap.min(4)
                        + 20 * r.level_diff.min(2),
                    out_count(r),
                )
            })
            .collect();
        let with_level: Vec<(u32, u32)> = res
            .iter()
            .map(|r| {
                let hs: u32 = r.history.iter().map(|w| w.count_ones()).sum();
                (
                    (!r.parent_is_root) as u32
                        + 2 * (hs > 0) as u32
                        + 4 * r.kf_gap.min(4)
                        + 20 * r.level_diff.min(2)
                        + 60 * r.level.min(8),
                    out_count(r),
                )
            })
            .collect();
        println!(
            "  outside count entropy: current contexts {:.0} B, + keyframe gap & level diff {:.0} B, + level {:.0} B",
            cond_entropy(&cur) / 8.0,
            cond_entropy(&with_gap) / 8.0,
            cond_entropy(&with_level) / 8.0
        );
        geometry_analysis(&s, &index);
        if std::env::var("ANALYSE_ROOTS").is_ok() {
            root_reference_analysis(&s, &index);
        }
        // Roots: per-position bias.
        let mut ones = [0u64; 256];
        for p in &s.points {
            let w = words(&p.descriptor);
            for (i, o) in ones.iter_mut().enumerate() {
                *o += bit(&w, i) as u64;
            }
        }
        let n = s.points.len() as f64;
        let hsum: f64 = ones.iter().map(|&o| h2(o as f64 / n)).sum();
        println!(
            "roots: per-position bias entropy {:.1} bits per root (of 256), {:.0} B over all roots (actual root section {} B)",
            hsum,
            hsum * n / 8.0,
            sec("root_descriptors")
        );
        let mut kt_r = vec![Kt::new(); 256];
        let mut r_adapt = 0.0;
        for p in &s.points {
            let w = words(&p.descriptor);
            for (i, k) in kt_r.iter_mut().enumerate() {
                r_adapt += k.cost(bit(&w, i));
            }
        }
        println!("  adaptive per-position root bits: {:.0} B", r_adapt / 8.0);
    }
}

fn order_bits(x: f32) -> u32 {
    let b = x.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// Bits of a zigzag difference of order-mapped f32 (≈ what the float coder spends).
fn float_bits(x: f32, pred: f32) -> f64 {
    let d = order_bits(x) as i64 - order_bits(pred) as i64;
    let z = ((d << 1) ^ (d >> 63)) as u64;
    (64 - z.leading_zeros()) as f64 + 1.5
}

fn geometry_analysis(s: &Submap, index: &map_codec::ObservationIndex) {
    use nalgebra::{Matrix3, Point3, Vector3};
    // Intrinsics by least squares.
    let (mut sx, mut sxx, mut su, mut sxu, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut sy, mut syy, mut sv, mut syv) = (0.0, 0.0, 0.0, 0.0);
    for (p, point) in s.points.iter().enumerate() {
        let x = Point3::new(
            point.position[0] as f64,
            point.position[1] as f64,
            point.position[2] as f64,
        );
        for r in index.of_point(p) {
            let kf = &s.keyframes[r.keyframe as usize];
            let kp = kf.features[r.feature as usize].keypoint;
            let c = kf.camera_from_world * x;
            if c.z <= 0.0 {
                continue;
            }
            let (a, b) = (c.x / c.z, c.y / c.z);
            sx += a;
            sxx += a * a;
            su += kp[0] as f64;
            sxu += a * kp[0] as f64;
            sy += b;
            syy += b * b;
            sv += kp[1] as f64;
            syv += b * kp[1] as f64;
            n += 1.0;
        }
    }
    let fx = (n * sxu - sx * su) / (n * sxx - sx * sx);
    let cx = (su - fx * sx) / n;
    let fy = (n * syv - sy * sv) / (n * syy - sy * sy);
    let cy = (sv - fy * sy) / n;
    println!("  intrinsics fit: fx {fx:.2} fy {fy:.2} cx {cx:.2} cy {cy:.2}");
    // Keypoint projection errors.
    let mut errs: Vec<f64> = Vec::new();
    let mut first_err: Vec<f64> = Vec::new();
    let (mut prev_bits, mut tri_bits, mut tri_n, mut fallback) = (0.0, 0.0, 0usize, 0usize);
    let mut prev = [0f32; 3];
    for (p, point) in s.points.iter().enumerate() {
        let x = Point3::new(
            point.position[0] as f64,
            point.position[1] as f64,
            point.position[2] as f64,
        );
        let refs = index.of_point(p);
        let mut a = Matrix3::zeros();
        let mut bvec = Vector3::zeros();
        for (j, r) in refs.iter().enumerate() {
            let kf = &s.keyframes[r.keyframe as usize];
            let kp = kf.features[r.feature as usize].keypoint;
            let c = kf.camera_from_world * x;
            let u = fx * c.x / c.z + cx;
            let v = fy * c.y / c.z + cy;
            let e = ((u - kp[0] as f64).powi(2) + (v - kp[1] as f64).powi(2)).sqrt();
            errs.push(e);
            if j == 0 {
                first_err.push(e);
            }
            let ray_c = Vector3::new((kp[0] as f64 - cx) / fx, (kp[1] as f64 - cy) / fy, 1.0);
            let rot = kf.camera_from_world.rotation.inverse();
            let d = (rot * ray_c).normalize();
            let center = kf.camera_from_world.inverse().translation.vector;
            let m = Matrix3::identity() - d * d.transpose();
            a += m;
            bvec += m * center;
        }
        let sol = if refs.len() >= 2 {
            a.try_inverse().map(|ai| ai * bvec)
        } else {
            None
        };
        for ax in 0..3 {
            prev_bits += float_bits(point.position[ax], prev[ax]);
        }
        match sol {
            Some(t) if t.iter().all(|v| v.is_finite()) => {
                for ax in 0..3 {
                    tri_bits += float_bits(point.position[ax], t[ax] as f32);
                }
                tri_n += 1;
            }
            _ => {
                fallback += 1;
                for ax in 0..3 {
                    tri_bits += float_bits(point.position[ax], prev[ax]);
                }
            }
        }
        prev = point.position;
    }
    {
        // Position predictors: previous point, the previous point with the same first
        // keyframe, the mean of the last 4 points.
        let (mut same_kf_bits, mut mean_bits) = (0.0, 0.0);
        let mut last_by_kf: std::collections::HashMap<u32, [f32; 3]> = Default::default();
        let mut prev = [0f32; 3];
        let mut window: Vec<[f32; 3]> = Vec::new();
        for (p, point) in s.points.iter().enumerate() {
            let first = index.of_point(p).first().map(|r| r.keyframe).unwrap_or(0);
            let pred = last_by_kf.get(&first).copied().unwrap_or(prev);
            let mut mean = [0f32; 3];
            if !window.is_empty() {
                for ax in 0..3 {
                    let mut v: Vec<f32> = window.iter().map(|w| w[ax]).collect();
                    v.sort_by(f32::total_cmp);
                    mean[ax] = v[v.len() / 2];
                }
            }
            for ax in 0..3 {
                same_kf_bits += float_bits(point.position[ax], pred[ax]);
                mean_bits += float_bits(point.position[ax], mean[ax]);
            }
            last_by_kf.insert(first, point.position);
            prev = point.position;
            window.push(point.position);
            if window.len() > 5 {
                window.remove(0);
            }
        }
        println!(
            "  position bits per point: same first keyframe's previous point {:.1}, median of last 5 {:.1}",
            same_kf_bits / s.points.len() as f64,
            mean_bits / s.points.len() as f64
        );
    }
    errs.sort_by(f64::total_cmp);
    let q = |v: &Vec<f64>, f: f64| v[((v.len() as f64 * f) as usize).min(v.len() - 1)];
    println!(
        "  reprojection error px: median {:.2} p90 {:.2} p99 {:.2}",
        q(&errs, 0.5),
        q(&errs, 0.9),
        q(&errs, 0.99)
    );
    println!(
        "  position bits (≈, 3 coords): delta to previous point {:.1} per point; triangulated prediction {:.1} per point ({tri_n} triangulated, {fallback} fallback)",
        prev_bits / s.points.len() as f64,
        tri_bits / s.points.len() as f64
    );
}

/// Nearest earlier root vs nearest earlier observation descriptor (exhaustive), as the ideal
/// cost of a reference: log2 C(256, d) + log2(candidates).
fn root_reference_analysis(s: &Submap, index: &map_codec::ObservationIndex) {
    let mut obs_so_far: Vec<Descriptor> = Vec::new();
    let (mut cost_roots, mut cost_obs, mut cost_plain) = (0.0, 0.0, 0.0);
    let mut hist = [0usize; 9];
    for (p, point) in s.points.iter().enumerate() {
        let d_root = s.points[..p]
            .iter()
            .map(|q| hamming(&q.descriptor, &point.descriptor))
            .min()
            .unwrap_or(256);
        let d_obs = obs_so_far
            .iter()
            .map(|o| hamming(o, &point.descriptor))
            .min()
            .unwrap_or(256);
        let c = |d: u32, n: usize| (log2_binom(256, d) + (n.max(1) as f64).log2() + 5.0).min(257.0);
        cost_roots += c(d_root, p);
        cost_obs += c(d_root.min(d_obs), p + obs_so_far.len());
        cost_plain += 257.0;
        hist[(d_root / 16).min(8) as usize] += 1;
        for r in index.of_point(p) {
            obs_so_far
                .push(s.keyframes[r.keyframe as usize].features[r.feature as usize].descriptor);
        }
    }
    println!(
        "  roots (ideal reference cost): earlier roots {:.0} B, earlier roots or observations {:.0} B, plain {:.0} B; nearest earlier root distance histogram (16-bit bins) {:?}",
        cost_roots / 8.0,
        cost_obs / 8.0,
        cost_plain / 8.0,
        hist
    );
}
