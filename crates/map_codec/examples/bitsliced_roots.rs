//! `bitsliced_roots FILE.es2m [iterations]`: a standalone model of a faster root decoder, to
//! measure before changing the format. Roots (the map points' descriptors) coded bit by bit in
//! the contexts of their most correlated lower bits, as `descriptor_bits.rs` does, but with
//! static per-submap probabilities (no update per decision) and three decoders:
//!
//! - `unpacked`: the format's loop (one root at a time, its bits as bytes, five loads per
//!   context), without the update;
//! - `sliced`: 64 roots at a time, bit-major, each bit of the batch a `u64` column; a bit's
//!   context for 8 roots at once from its parents' columns (a multiply spreads a byte of a
//!   column into 8 lanes), plain bits read 64 at a time;
//! - `sliced×4`: the same with four range decoders, root r on lane r % 4, so that four
//!   decisions' dependency chains overlap (`unrolled`: the lanes in locals, the eight roots of
//!   a byte written out).
//!
//! Prints bytes (coded, and the table the decoder would need, estimated) and decode time per
//! root, best of the iterations, each decoder checked against the roots. It has its own copy
//! of the range coder (the crate's is private, and a model must be free to differ).
//!
//! Measured on KITTI 07 window 1 (3301 roots, 250 modelled bits; the format's adaptive root
//! decoder ≈ 1.7 µs per root: 22 % of its best whole decode, 25.6 ms): unpacked static
//! 1.57–1.60 µs, sliced 1.15–1.26 µs, sliced×4 unrolled 1.03 µs per root (1.52–1.55× the unpacked static loop, ≈ 4 ns per
//! decision: four lanes' state no longer fits in registers). Bytes: 64.2 kB coded + ≈ 1.3 kB
//! structure + ≈ 4.8 kB table (5 bits per context seen) against 68.6 kB for the format's
//! section. The root loop being ≈ 22 % of decoding, this is ≈ 1.15× for the whole decoder.

use std::time::Instant;

const BITS: usize = 256;
const MAX_PARENTS: usize = 5;
const MIN_CORRELATION: f64 = 0.12;
const PRECISION: u32 = 16;
const ONE: u32 = 1 << PRECISION;
const P_MIN: u32 = 32;
const TOP: u32 = 1 << 24;
/// Levels a static probability is sent as (uniform in the logistic domain).
const LEVELS: usize = 64;
const STRETCH_RANGE: f64 = 7.0;
const BATCH: usize = 64;
const LANES: usize = 4;

type Descriptor = [u8; 32];

fn bit(d: &Descriptor, i: usize) -> u8 {
    (d[i / 8] >> (i % 8)) & 1
}

/// Up to five most correlated lower bits of each bit (the rule of `BitStructure::learn`).
fn learn(roots: &[Descriptor]) -> Vec<Vec<usize>> {
    let n = roots.len().min(2048);
    let sample: Vec<&Descriptor> = (0..n).map(|k| &roots[k * roots.len() / n]).collect();
    let nf = n as f64;
    let ones: Vec<f64> = (0..BITS)
        .map(|i| sample.iter().map(|d| bit(d, i) as f64).sum())
        .collect();
    let spread: Vec<f64> = ones.iter().map(|&c| (c * (nf - c)).sqrt()).collect();
    let min_corr = MIN_CORRELATION.max(4.5 / nf.sqrt());
    (0..BITS)
        .map(|i| {
            let mut c: Vec<(f64, usize)> = Vec::new();
            if spread[i] > 0.0 {
                for j in 0..i {
                    if spread[j] == 0.0 {
                        continue;
                    }
                    let both: f64 = sample.iter().map(|d| (bit(d, i) & bit(d, j)) as f64).sum();
                    let corr = (nf * both - ones[i] * ones[j]) / (spread[i] * spread[j]);
                    if corr.abs() >= min_corr {
                        c.push((corr.abs(), j));
                    }
                }
            }
            c.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            c.iter().take(MAX_PARENTS).map(|x| x.1).collect()
        })
        .collect()
}

fn context(parents: &[usize], d: &Descriptor) -> usize {
    parents
        .iter()
        .enumerate()
        .map(|(k, &p)| (bit(d, p) as usize) << k)
        .sum()
}

/// Static probabilities of 0 per (bit, context), quantised to [`LEVELS`], and the estimated
/// bits of sending them (5 per context seen, 1 per context never seen).
fn static_table(roots: &[Descriptor], parents: &[Vec<usize>]) -> (Vec<u16>, f64) {
    let mut counts = vec![[0u32; 2]; BITS << MAX_PARENTS];
    for d in roots {
        for i in 0..BITS {
            if !parents[i].is_empty() {
                counts[(i << MAX_PARENTS) | context(&parents[i], d)][bit(d, i) as usize] += 1;
            }
        }
    }
    let mut table_bits = 0.0;
    let table = counts
        .iter()
        .enumerate()
        .map(|(slot, c)| {
            let i = slot >> MAX_PARENTS;
            if parents[i].is_empty() || (slot & ((1 << MAX_PARENTS) - 1)) >> parents[i].len() != 0 {
                return (ONE / 2) as u16;
            }
            table_bits += if c[0] + c[1] == 0 { 1.0 } else { 5.0 };
            let p0 = (c[0] as f64 + 0.4) / ((c[0] + c[1]) as f64 + 0.8);
            let s = (p0 / (1.0 - p0)).ln().clamp(-STRETCH_RANGE, STRETCH_RANGE);
            let level = ((s + STRETCH_RANGE) / (2.0 * STRETCH_RANGE) * (LEVELS - 1) as f64).round();
            let s = level / (LEVELS - 1) as f64 * 2.0 * STRETCH_RANGE - STRETCH_RANGE;
            let p = 1.0 / (1.0 + (-s).exp());
            ((p * ONE as f64) as u32).clamp(P_MIN, ONE - P_MIN) as u16
        })
        .collect();
    (table, table_bits)
}

struct Encoder {
    low: u64,
    range: u32,
    cache: u8,
    cache_size: u64,
    out: Vec<u8>,
}

impl Encoder {
    fn new() -> Self {
        Encoder {
            low: 0,
            range: u32::MAX,
            cache: 0,
            cache_size: 1,
            out: Vec::new(),
        }
    }
    fn shift_low(&mut self) {
        if (self.low as u32) < 0xFF00_0000 || (self.low >> 32) != 0 {
            let carry = (self.low >> 32) as u8;
            let mut byte = self.cache;
            loop {
                self.out.push(byte.wrapping_add(carry));
                byte = 0xFF;
                self.cache_size -= 1;
                if self.cache_size == 0 {
                    break;
                }
            }
            self.cache = (self.low >> 24) as u8;
        }
        self.cache_size += 1;
        self.low = (self.low & 0x00FF_FFFF) << 8;
    }
    fn bit(&mut self, p0: u32, bit: bool) {
        let bound = (self.range >> PRECISION) * p0;
        if bit {
            self.low += bound as u64;
            self.range -= bound;
        } else {
            self.range = bound;
        }
        while self.range < TOP {
            self.range <<= 8;
            self.shift_low();
        }
    }
    fn finish(mut self) -> Vec<u8> {
        for _ in 0..5 {
            self.shift_low();
        }
        self.out
    }
}

#[derive(Clone, Copy)]
struct Decoder<'a> {
    data: &'a [u8],
    pos: usize,
    code: u32,
    range: u32,
}

impl<'a> Decoder<'a> {
    fn new(data: &'a [u8]) -> Self {
        let mut d = Decoder {
            data,
            pos: 0,
            code: 0,
            range: u32::MAX,
        };
        for _ in 0..5 {
            d.code = (d.code << 8) | d.next_byte();
        }
        d
    }
    #[inline(always)]
    fn next_byte(&mut self) -> u32 {
        let b = self.data.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        b as u32
    }
    #[inline(always)]
    fn bit(&mut self, p0: u32) -> bool {
        let bound = (self.range >> PRECISION) * p0;
        let bit = self.code >= bound;
        let (code, range) = if bit {
            (self.code - bound, self.range - bound)
        } else {
            (self.code, bound)
        };
        self.code = code;
        self.range = range;
        while self.range < TOP {
            self.range <<= 8;
            self.code = (self.code << 8) | self.next_byte();
        }
        bit
    }
}

/// Plain bits, LSB first (the bits without a context).
struct PlainWriter {
    words: Vec<u64>,
    acc: u64,
    used: u32,
}
impl PlainWriter {
    fn new() -> Self {
        PlainWriter {
            words: Vec::new(),
            acc: 0,
            used: 0,
        }
    }
    fn put(&mut self, value: u64, bits: u32) {
        if bits == 0 {
            return;
        }
        let v = if bits == 64 {
            value
        } else {
            value & ((1 << bits) - 1)
        };
        self.acc |= v << self.used;
        if self.used + bits >= 64 {
            self.words.push(self.acc);
            self.acc = if self.used == 0 {
                0
            } else {
                v >> (64 - self.used)
            };
            self.used = self.used + bits - 64;
        } else {
            self.used += bits;
        }
    }
    fn finish(mut self) -> Vec<u64> {
        if self.used > 0 {
            self.words.push(self.acc);
        }
        self.words
    }
}
#[derive(Clone, Copy)]
struct PlainReader<'a> {
    words: &'a [u64],
    pos: u64,
}
impl PlainReader<'_> {
    #[inline(always)]
    fn get(&mut self, bits: u32) -> u64 {
        if bits == 0 {
            return 0;
        }
        let w = (self.pos / 64) as usize;
        let s = (self.pos % 64) as u32;
        let lo = self.words.get(w).copied().unwrap_or(0) >> s;
        let hi = if s == 0 {
            0
        } else {
            self.words.get(w + 1).copied().unwrap_or(0) << (64 - s)
        };
        self.pos += bits as u64;
        let v = lo | hi;
        if bits == 64 { v } else { v & ((1 << bits) - 1) }
    }
}

/// The parents of each modelled bit as indices + 1 into an unpacked descriptor (0 = the
/// always-zero byte), the crate's layout.
struct Model {
    modelled: Vec<usize>,
    plain: Vec<usize>,
    parents: Vec<[u8; MAX_PARENTS]>,
    counts: Vec<usize>,
    table: Vec<u16>,
}

fn unpacked_encode(m: &Model, roots: &[Descriptor]) -> (Vec<u8>, Vec<u64>) {
    let mut e = Encoder::new();
    let mut plain = PlainWriter::new();
    for d in roots {
        for &i in &m.plain {
            plain.put(bit(d, i) as u64, 1);
        }
        for &i in &m.modelled {
            let ctx: usize = m.parents[i][..m.counts[i]]
                .iter()
                .enumerate()
                .map(|(k, &p)| (bit(d, p as usize - 1) as usize) << k)
                .sum();
            e.bit(m.table[(i << MAX_PARENTS) | ctx] as u32, bit(d, i) == 1);
        }
    }
    (e.finish(), plain.finish())
}

fn unpacked_decode(m: &Model, coded: &[u8], plain: &[u64], n: usize, out: &mut [Descriptor]) {
    let mut dec = Decoder::new(coded);
    let mut pr = PlainReader {
        words: plain,
        pos: 0,
    };
    for d in out.iter_mut().take(n) {
        let mut b = [0u8; BITS + 1];
        for &i in &m.plain {
            b[i + 1] = pr.get(1) as u8;
        }
        for &i in &m.modelled {
            let p = &m.parents[i];
            let mut ctx = 0usize;
            for (k, &pk) in p.iter().enumerate() {
                ctx |= (b[pk as usize] as usize) << k;
            }
            let ctx = ((i << MAX_PARENTS) | ctx) & ((BITS << MAX_PARENTS) - 1);
            b[i + 1] = dec.bit(m.table[ctx] as u32) as u8;
        }
        *d = [0; 32];
        for i in 0..BITS {
            d[i / 8] |= b[i + 1] << (i % 8);
        }
    }
}

/// Eight bytes 0/1 from the low 8 bits of `x` (as `descriptor_bits::spread`).
#[inline(always)]
fn spread(x: u64) -> u64 {
    const L: u64 = 0x0101_0101_0101_0101;
    let kept = ((x & 0xFF) * L) & 0x8040_2010_0804_0201;
    ((kept + 0x7F * L) >> 7) & L
}

/// Columns of a batch: bit i of root r at bit r of `cols[i]`.
fn columns(batch: &[Descriptor]) -> [u64; BITS] {
    let mut cols = [0u64; BITS];
    for (r, d) in batch.iter().enumerate() {
        for (i, c) in cols.iter_mut().enumerate() {
            *c |= (bit(d, i) as u64) << r;
        }
    }
    cols
}

/// Contexts of bit `i` for roots 8j..8j+8 of the batch, one per byte.
#[inline(always)]
fn context_lanes(m: &Model, cols: &[u64; BITS + 1], i: usize, j: usize) -> u64 {
    let p = &m.parents[i];
    let mut lanes = 0u64;
    for (k, &pk) in p.iter().enumerate() {
        lanes |= spread(cols[pk as usize] >> (8 * j)) << k;
    }
    lanes
}

fn sliced_encode(m: &Model, roots: &[Descriptor], lanes: usize) -> (Vec<Vec<u8>>, Vec<u64>) {
    let mut enc: Vec<Encoder> = (0..lanes).map(|_| Encoder::new()).collect();
    let mut plain = PlainWriter::new();
    for batch in roots.chunks(BATCH) {
        let n = batch.len();
        let c = columns(batch);
        let mut cols = [0u64; BITS + 1];
        cols[1..].copy_from_slice(&c);
        for &i in &m.plain {
            plain.put(c[i], n as u32);
        }
        for &i in &m.modelled {
            for j in 0..n.div_ceil(8) {
                let ctx = context_lanes(m, &cols, i, j).to_le_bytes();
                for (k, &ck) in ctx.iter().enumerate().take((n - 8 * j).min(8)) {
                    let r = 8 * j + k;
                    let p = m.table[(i << MAX_PARENTS) | ck as usize] as u32;
                    enc[r % lanes].bit(p, (c[i] >> r) & 1 == 1);
                }
            }
        }
    }
    (
        enc.into_iter().map(Encoder::finish).collect(),
        plain.finish(),
    )
}

fn sliced_decode<const L: usize>(
    m: &Model,
    coded: &[Vec<u8>],
    plain: &[u64],
    n_roots: usize,
    out: &mut [Descriptor],
) {
    let mut dec: [Decoder; L] = std::array::from_fn(|l| Decoder::new(&coded[l]));
    let mut pr = PlainReader {
        words: plain,
        pos: 0,
    };
    let mut start = 0;
    while start < n_roots {
        let n = (n_roots - start).min(BATCH);
        let mut cols = [0u64; BITS + 1];
        for &i in &m.plain {
            cols[i + 1] = pr.get(n as u32);
        }
        for &i in &m.modelled {
            let row = &m.table[(i << MAX_PARENTS)..(i + 1) << MAX_PARENTS];
            let mut col = 0u64;
            let full = n / 8;
            for j in 0..full {
                let ctx = context_lanes(m, &cols, i, j);
                let mut byte = 0u64;
                for k in 0..8 {
                    let ck = ((ctx >> (8 * k)) & 31) as usize;
                    let b = dec[k % L].bit(row[ck] as u32);
                    byte |= (b as u64) << k;
                }
                col |= byte << (8 * j);
            }
            for r in 8 * full..n {
                let ctx = context_lanes(m, &cols, i, r / 8);
                let ck = ((ctx >> (8 * (r % 8))) & 31) as usize;
                col |= (dec[r % L].bit(row[ck] as u32) as u64) << r;
            }
            cols[i + 1] = col;
        }
        transpose(&cols, &mut out[start..start + n]);
        start += n;
    }
}

/// Columns back to descriptors: byte q of roots 8j..8j+8 from the bytes j of columns
/// 8q..8q+8, spread into lanes (eight bytes at once).
#[inline(always)]
fn transpose(cols: &[u64; BITS + 1], out: &mut [Descriptor]) {
    let n = out.len();
    for j in 0..n.div_ceil(8) {
        let mut bytes = [[0u8; 8]; 32];
        for (q, b) in bytes.iter_mut().enumerate() {
            let mut lanes = 0u64;
            for t in 0..8 {
                lanes |= spread(cols[1 + 8 * q + t] >> (8 * j)) << t;
            }
            *b = lanes.to_le_bytes();
        }
        for k in 0..(n - 8 * j).min(8) {
            for q in 0..32 {
                out[8 * j + k][q] = bytes[q][k];
            }
        }
    }
}

/// [`sliced_decode`] with four lanes held in locals and the eight roots of a byte unrolled
/// (root 8j + k on lane k % 4).
fn sliced_decode4(
    m: &Model,
    coded: &[Vec<u8>],
    plain: &[u64],
    n_roots: usize,
    out: &mut [Descriptor],
) {
    let [mut d0, mut d1, mut d2, mut d3]: [Decoder; 4] =
        std::array::from_fn(|l| Decoder::new(&coded[l]));
    let mut pr = PlainReader {
        words: plain,
        pos: 0,
    };
    let mut start = 0;
    while start < n_roots {
        let n = (n_roots - start).min(BATCH);
        let mut cols = [0u64; BITS + 1];
        for &i in &m.plain {
            cols[i + 1] = pr.get(n as u32);
        }
        for &i in &m.modelled {
            let row: &[u16; 32] = m.table[(i << MAX_PARENTS)..(i + 1) << MAX_PARENTS]
                .try_into()
                .unwrap();
            let p = |ctx: u64, k: usize| row[((ctx >> (8 * k)) & 31) as usize] as u32;
            let mut col = 0u64;
            let full = n / 8;
            for j in 0..full {
                let ctx = context_lanes(m, &cols, i, j);
                let b0 = d0.bit(p(ctx, 0)) as u64;
                let b1 = d1.bit(p(ctx, 1)) as u64;
                let b2 = d2.bit(p(ctx, 2)) as u64;
                let b3 = d3.bit(p(ctx, 3)) as u64;
                let b4 = d0.bit(p(ctx, 4)) as u64;
                let b5 = d1.bit(p(ctx, 5)) as u64;
                let b6 = d2.bit(p(ctx, 6)) as u64;
                let b7 = d3.bit(p(ctx, 7)) as u64;
                let byte = b0 | b1 << 1 | b2 << 2 | b3 << 3 | b4 << 4 | b5 << 5 | b6 << 6 | b7 << 7;
                col |= byte << (8 * j);
            }
            for r in 8 * full..n {
                let ctx = context_lanes(m, &cols, i, r / 8);
                let d = match r % 4 {
                    0 => &mut d0,
                    1 => &mut d1,
                    2 => &mut d2,
                    _ => &mut d3,
                };
                col |= (d.bit(p(ctx, r % 8)) as u64) << r;
            }
            cols[i + 1] = col;
        }
        transpose(&cols, &mut out[start..start + n]);
        start += n;
    }
}

fn best_of(iterations: usize, mut f: impl FnMut()) -> f64 {
    (0..iterations)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let path = std::env::args()
        .nth(1)
        .expect("usage: bitsliced_roots FILE.es2m [iterations]");
    let iterations: usize = std::env::args()
        .nth(2)
        .and_then(|v| v.parse().ok())
        .unwrap_or(30);
    let submap = map_codec::decode(&std::fs::read(&path).unwrap()).unwrap();
    let roots: Vec<Descriptor> = submap.points.iter().map(|p| p.descriptor).collect();
    let parents = learn(&roots);
    let (table, table_bits) = static_table(&roots, &parents);
    let m = Model {
        modelled: (0..BITS).filter(|&i| !parents[i].is_empty()).collect(),
        plain: (0..BITS).filter(|&i| parents[i].is_empty()).collect(),
        parents: parents
            .iter()
            .map(|p| std::array::from_fn(|k| p.get(k).map_or(0, |&q| q as u8 + 1)))
            .collect(),
        counts: parents.iter().map(Vec::len).collect(),
        table,
    };
    let n = roots.len();
    let structure_bytes = (BITS * 3 + parents.iter().map(|p| p.len() * 8).sum::<usize>()) / 8;
    println!(
        "{path}: {n} roots, {} modelled bits, structure ≈ {structure_bytes} B, static table ≈ {:.0} B",
        m.modelled.len(),
        table_bits / 8.0
    );
    let mut out = vec![[0u8; 32]; n];

    let (coded, plain) = unpacked_encode(&m, &roots);
    unpacked_decode(&m, &coded, &plain, n, &mut out);
    assert!(out == roots, "unpacked decoder");
    let t_unpacked = best_of(iterations, || {
        unpacked_decode(&m, &coded, &plain, n, &mut out);
        std::hint::black_box(&out);
    });
    let bytes = |c: &[Vec<u8>], p: &[u64]| c.iter().map(Vec::len).sum::<usize>() + 8 * p.len();
    println!(
        "  unpacked:  {} B coded + plain, {:.0} ns per root",
        bytes(std::slice::from_ref(&coded), &plain),
        t_unpacked * 1e9 / n as f64
    );

    let (coded1, plain1) = sliced_encode(&m, &roots, 1);
    sliced_decode::<1>(&m, &coded1, &plain1, n, &mut out);
    assert!(out == roots, "sliced decoder");
    let t1 = best_of(iterations, || {
        sliced_decode::<1>(&m, &coded1, &plain1, n, &mut out);
        std::hint::black_box(&out);
    });
    println!(
        "  sliced:    {} B, {:.0} ns per root ({:.2}× unpacked)",
        bytes(&coded1, &plain1),
        t1 * 1e9 / n as f64,
        t_unpacked / t1
    );

    let (coded4, plain4) = sliced_encode(&m, &roots, LANES);
    sliced_decode::<LANES>(&m, &coded4, &plain4, n, &mut out);
    assert!(out == roots, "sliced×4 decoder");
    let t4 = best_of(iterations, || {
        sliced_decode::<LANES>(&m, &coded4, &plain4, n, &mut out);
        std::hint::black_box(&out);
    });
    sliced_decode4(&m, &coded4, &plain4, n, &mut out);
    assert!(out == roots, "sliced×4 unrolled decoder");
    let t4u = best_of(iterations, || {
        sliced_decode4(&m, &coded4, &plain4, n, &mut out);
        std::hint::black_box(&out);
    });
    println!(
        "  sliced×{LANES} unrolled: {:.0} ns per root ({:.2}× unpacked)",
        t4u * 1e9 / n as f64,
        t_unpacked / t4u
    );
    println!(
        "  sliced×{LANES}:  {} B, {:.0} ns per root ({:.2}× unpacked)",
        bytes(&coded4, &plain4),
        t4 * 1e9 / n as f64,
        t_unpacked / t4
    );
}
