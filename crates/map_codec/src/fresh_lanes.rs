//! Observations coded bit by bit (those far from their tree parent, see `codec.rs`), in rANS
//! lanes ([`crate::lanes`]) with static probabilities: each bit's P(0) is read from a table of
//! 128 entries, indexed by its structural level (the roots' probability of its context, in 32
//! levels), its tree parent's bit and whether it is in the point's flip history.
//!
//! Format 6 coded them in the residual stream one decision at a time with an adaptive
//! secondary estimate (≈ 4.9 ns per decision, a quarter of decoding KITTI 07 window 1). Here
//! the encoder prices candidates with that adaptive estimate, then fits the table to the
//! observations it chose (sent with the section, 192 bytes), and the decoder decodes them in
//! lanes after every residual. An observation's parent may itself be coded bit by bit, so
//! they go in waves: wave `w` holds those with `w` such ancestors, each wave its own stream, so
//! that every parent is known before its children's lanes start.

use crate::descriptor_bits::{BitStructure, MAX_PARENTS};
use crate::descriptors::words;
use crate::entropy::{Reader, Writer};
use crate::error::{DecodeError, DecodeErrorKind};
use crate::lanes::{self, BITS, CONTEXTS, LANES, M, Source, batch_sizes};
use crate::model::Descriptor;
use crate::root_lanes::RootLanes;

/// Structural levels × (parent bit, history bit).
pub(crate) const SLOTS: usize = 32 * 4;

/// What the decoder knows of an observation coded bit by bit before decoding it: its tree
/// parent's descriptor and the point's flip history when it was coded.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FreshObservation {
    pub(crate) parent: Descriptor,
    pub(crate) history: [u64; 4],
}

/// The static model of the observations coded bit by bit.
#[derive(Debug, Clone)]
pub(crate) struct FreshLanes {
    parents: [[u8; MAX_PARENTS]; BITS],
    /// Per (bit, context), the structural level 0–31 (P(0) of the roots' model, 12-bit, >> 7).
    levels: Vec<[i32; CONTEXTS]>,
    /// P(0) in 1/2^12 per slot (level · 4 + parent bit · 2 + history bit).
    table: [i32; SLOTS],
}

#[inline(always)]
fn bit_of(words: &[u64; 4], i: usize) -> u8 {
    ((words[i / 64] >> (i % 64)) & 1) as u8
}

impl FreshLanes {
    fn with_table(structure: &BitStructure, roots: &RootLanes, table: [i32; SLOTS]) -> Self {
        let mut parents = [[0u8; MAX_PARENTS]; BITS];
        let mut levels = vec![[0i32; CONTEXTS]; BITS];
        for i in 0..BITS {
            parents[i] = structure.parents_of(i);
            for (ctx, level) in levels[i].iter_mut().enumerate() {
                *level = (roots.p0_16(i, ctx) >> 11).min(31) as i32;
            }
        }
        FreshLanes {
            parents,
            levels,
            table,
        }
    }

    /// The table fitted to the waves' decisions, and each wave's lanes (encoder side):
    /// observation `k` of a wave on lane `k % 16` of batch `k / 16`. A decision is a slot
    /// (structural level × 4 + parent bit × 2 + history bit) in the low 7 bits and the bit in
    /// bit 7, as the encoder's pricing found them
    /// ([`crate::descriptor_bits::DescriptorBitModel::commit_priced_observation`]).
    pub(crate) fn fit_and_encode(
        structure: &BitStructure,
        roots: &RootLanes,
        waves: &[Vec<[u8; BITS]>],
    ) -> (Self, Vec<Vec<u8>>) {
        let mut model = Self::with_table(structure, roots, [M as i32 / 2; SLOTS]);
        let mut counts = [[0u32; 2]; SLOTS];
        for d in waves.iter().flatten().flatten() {
            counts[(d & 0x7F) as usize][(d >> 7) as usize] += 1;
        }
        for (p, c) in model.table.iter_mut().zip(counts) {
            let p0 = (c[0] as f64 + 0.4) / ((c[0] + c[1]) as f64 + 0.8);
            *p = ((p0 * M as f64).round() as i32).clamp(1, M as i32 - 1);
        }
        struct Wave<'a>(&'a [i32; SLOTS], &'a [[u8; BITS]]);
        impl lanes::Decisions for Wave<'_> {
            #[inline(always)]
            fn fill(&self, batch: usize, bit: usize, out: &mut [u16]) {
                let observations = &self.1[batch * LANES..batch * LANES + out.len()];
                for (o, observation) in out.iter_mut().zip(observations) {
                    let d = observation[bit];
                    *o = lanes::decision(self.0[(d & 0x7F) as usize] as u32, d >> 7 == 1);
                }
            }
        }
        let streams = waves
            .iter()
            .map(|wave| lanes::encode(&batch_sizes(wave.len()), &Wave(&model.table, wave)))
            .collect();
        (model, streams)
    }

    /// The table, 12 plain bits per slot.
    pub(crate) fn write(&self, w: &mut Writer) {
        for &p in &self.table {
            w.bypass(p as u64, 12);
        }
    }

    pub(crate) fn read(
        structure: &BitStructure,
        roots: &RootLanes,
        r: &mut Reader<'_>,
    ) -> Result<Self, DecodeError> {
        let mut table = [0i32; SLOTS];
        for p in &mut table {
            let v = r.bypass(12) as i32;
            if v == 0 {
                return Err(r.error(DecodeErrorKind::OutOfRange {
                    field: "observation bit probability",
                    value: 0,
                }));
            }
            *p = v;
        }
        if r.overran() {
            return Err(r.error(DecodeErrorKind::Truncated { needed: 1 }));
        }
        Ok(Self::with_table(structure, roots, table))
    }

    /// Inverse of [`FreshLanes::fit_and_encode`]: the observations of one wave, given their
    /// parents and histories.
    pub(crate) fn decode(
        &self,
        wave: &[FreshObservation],
        stream: &[u8],
        offset: usize,
    ) -> Result<Vec<Descriptor>, DecodeError> {
        let sizes = batch_sizes(wave.len());
        // Per (batch, bit, register of eight lanes): the lanes' parent bits and history bits.
        let mut side = vec![[[0u8; 2]; 2]; sizes.len() * BITS];
        for (b, batch) in wave.chunks(LANES).enumerate() {
            for (lane, o) in batch.iter().enumerate() {
                let parent = words(&o.parent);
                let (g, l) = (lane / 8, lane % 8);
                for i in 0..BITS {
                    side[b * BITS + i][g][0] |= bit_of(&parent, i) << l;
                    side[b * BITS + i][g][1] |= bit_of(&o.history, i) << l;
                }
            }
        }
        let source = WaveSource { model: self, side };
        lanes::decode(&source, &self.parents, &sizes, stream, "residuals", offset)
    }
}

struct WaveSource<'a> {
    model: &'a FreshLanes,
    side: Vec<[[u8; 2]; 2]>,
}

impl Source for WaveSource<'_> {
    #[inline(always)]
    fn p0(&self, batch: usize, i: usize, lane: usize, ctx: usize) -> u32 {
        let [parent, history] = self.side[batch * BITS + i][lane / 8];
        let l = lane % 8;
        let ph = (((parent >> l) & 1) << 1 | ((history >> l) & 1)) as usize;
        let level = self.model.levels[i][ctx & (CONTEXTS - 1)] as usize;
        self.model.table[(level << 2 | ph) & (SLOTS - 1)] as u32
    }

    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn p0_vector(
        &self,
        batch: usize,
        i: usize,
        g: usize,
        ctx: std::arch::x86_64::__m256i,
    ) -> std::arch::x86_64::__m256i {
        use std::arch::x86_64::*;
        let [parent, history] = self.side[batch * BITS + i][g];
        // SAFETY: AVX2, as the caller guarantees; the gather's indices are below SLOTS
        // (levels ≤ 31, ph ≤ 3) and the table has SLOTS entries.
        unsafe {
            let level = lanes::avx2::row_entry(&self.model.levels[i], ctx);
            let ph = _mm256_or_si256(
                _mm256_and_si256(lanes::avx2::lanes_set(parent), _mm256_set1_epi32(2)),
                _mm256_and_si256(lanes::avx2::lanes_set(history), _mm256_set1_epi32(1)),
            );
            let slot = _mm256_or_si256(_mm256_slli_epi32(level, 2), ph);
            _mm256_i32gather_epi32(self.model.table.as_ptr(), slot, 4)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::descriptor_bits::unpacked;
    use crate::root_lanes::RootDecisions;

    fn random(n: usize, seed: u64) -> Vec<Descriptor> {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                let mut d = [0u8; 32];
                for i in (0..256).step_by(2) {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    let b = x & 1;
                    let copy = if x % 10 == 3 { b ^ 1 } else { b };
                    d[i / 8] |= (b as u8) << (i % 8) | (copy as u8) << ((i + 1) % 8);
                }
                d
            })
            .collect()
    }

    /// The decisions of `o` under `model`'s levels (what the encoder's pricing computes).
    fn decisions_of(model: &FreshLanes, child: &Descriptor, o: &FreshObservation) -> [u8; BITS] {
        let bits = unpacked(child);
        let parent = words(&o.parent);
        std::array::from_fn(|i| {
            let mut ctx = 0usize;
            for (k, &p) in model.parents[i].iter().enumerate() {
                ctx |= (bits[p as usize] as usize) << k;
            }
            let ph = bit_of(&parent, i) << 1 | bit_of(&o.history, i);
            (model.levels[i][ctx] as u8) << 2 | ph | bits[i + 1] << 7
        })
    }

    #[test]
    fn waves_round_trip_and_the_table_learns_the_parents_bits() {
        let roots = random(2000, 1);
        let refs: Vec<&Descriptor> = roots.iter().collect();
        let s = BitStructure::learn(&refs);
        let root_model = RootLanes::fit(&s, &RootDecisions::new(&s, &refs));
        // Children that keep 90 % of their parent's bits, flips concentrated in the history.
        let mut x = 7u64;
        let pairs: Vec<(Descriptor, FreshObservation)> = roots[..300]
            .iter()
            .map(|p| {
                let mut c = *p;
                let history = [0x00FF_00FF_00FF_00FFu64; 4];
                for i in 0..256 {
                    x = x
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let in_history = (history[i / 64] >> (i % 64)) & 1 == 1;
                    if (x >> 33) % 100 < if in_history { 20 } else { 4 } {
                        c[i / 8] ^= 1 << (i % 8);
                    }
                }
                (
                    c,
                    FreshObservation {
                        parent: *p,
                        history,
                    },
                )
            })
            .collect();
        let observations: Vec<FreshObservation> = pairs.iter().map(|p| p.1).collect();
        let children: Vec<Descriptor> = pairs.iter().map(|p| p.0).collect();
        let levels_only = FreshLanes::with_table(&s, &root_model, [1; SLOTS]);
        let decisions: Vec<[u8; BITS]> = pairs
            .iter()
            .map(|(c, o)| decisions_of(&levels_only, c, o))
            .collect();
        let (model, streams) =
            FreshLanes::fit_and_encode(&s, &root_model, std::slice::from_ref(&decisions));
        let mut w = Writer::new("t", false);
        model.write(&mut w);
        let table = w.finish().unwrap();
        let mut r = Reader::new(&table, "t", 0).unwrap();
        let read = FreshLanes::read(&s, &root_model, &mut r).unwrap();
        r.finish().unwrap();
        assert_eq!(read.table, model.table);
        let encode = |n: usize| {
            FreshLanes::fit_and_encode(&s, &root_model, &[decisions[..n].to_vec()]).1[0].clone()
        };
        for n in [1usize, 8, 16, 17, 300] {
            let wave = &observations[..n];
            let (model, streams) =
                FreshLanes::fit_and_encode(&s, &root_model, &[decisions[..n].to_vec()]);
            let stream = &streams[0];
            let read = FreshLanes {
                table: model.table,
                ..read.clone()
            };
            let decoded = read.decode(wave, stream, 0).unwrap();
            assert_eq!(decoded, children[..n], "{n} observations");
            let scalar = crate::lanes::tests::decode_scalar_only(
                &WaveSource {
                    model: &read,
                    side: {
                        // The same side columns the decoder builds.
                        let mut side = vec![[[0u8; 2]; 2]; batch_sizes(n).len() * BITS];
                        for (b, batch) in wave.chunks(LANES).enumerate() {
                            for (lane, o) in batch.iter().enumerate() {
                                let parent = words(&o.parent);
                                for i in 0..BITS {
                                    side[b * BITS + i][lane / 8][0] |=
                                        bit_of(&parent, i) << (lane % 8);
                                    side[b * BITS + i][lane / 8][1] |=
                                        bit_of(&o.history, i) << (lane % 8);
                                }
                            }
                        }
                        side
                    },
                },
                &read.parents,
                &batch_sizes(n),
                stream,
            );
            assert_eq!(scalar, Some(children[..n].to_vec()));
        }
        // ≈ 128 × H(0.2) + 128 × H(0.04) ≈ 124 bits each, far below 256.
        let bits = 8.0 * streams[0].len() as f64 / observations.len() as f64;
        assert!(bits < 140.0, "{bits} bits per observation");
        // A damaged stream is an error, not a panic.
        let stream = encode(40);
        for cut in [0, 10, stream.len() / 2, stream.len() - 2] {
            assert!(read.decode(&observations[..40], &stream[..cut], 0).is_err());
        }
    }
}
