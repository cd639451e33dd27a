//! Does SIMD in the normal-equation accumulation pay? (issue 27 item 1: "SIMD where it pays")
//!
//! `cargo bench --workspace --bench accumulate`: on the rendered pair of `track.rs` (keyframe
//! frame 0, frame 3, 320×240, finest level, at the true pose), thread CPU time per pass of
//! 1. `linearise`: the whole streaming pass (projection, bilinear lookup, Huber, Jacobian,
//!    accumulation) — what one Gauss–Newton iteration costs;
//! 2. the accumulation alone: `NormalEquations::add` (21 + 6 scalar multiply-adds per row)
//!    over the same rows, stored beforehand;
//! 3. a candidate for the vector units: the full 6×6 `A` as `[f64; 36]`, each row of `A` a
//!    6-lane multiply-add that the compiler vectorises (SSE2 here: 2 lanes), folded to the
//!    21 entries once per pass.
//!
//! (2)/(1) bounds what any SIMD accumulation can save of a pass; (3)/(2) is what this one does.

use direct::tracker::PoseF32;
use direct::{
    GrayF32, Keyframe, KeyframeConfig, NormalEquations, Pyramid, PyramidConfig, ResidualRow,
    TrackerConfig, inverse_depth_from_depth, linearise, residual_row,
};
use nalgebra::Isometry3;
use synth::{SyntheticSequence, SyntheticSpec};

/// CPU time of this thread (s): on a shared machine wall time also counts other processes.
fn thread_cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Median CPU time of `f` over `rounds` calls, after a warm-up call.
fn median_cpu(rounds: usize, mut f: impl FnMut() -> f64) -> (f64, f64) {
    let mut sink = f();
    let mut times: Vec<f64> = (0..rounds)
        .map(|_| {
            let start = thread_cpu_seconds();
            sink += f();
            thread_cpu_seconds() - start
        })
        .collect();
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], sink)
}

/// Candidate (3): the full symmetric matrix, one 6-wide multiply-add per row of `A`.
#[derive(Clone, Copy)]
struct FullAccumulator {
    a: [f64; 36],
    b: [f64; 6],
}

impl FullAccumulator {
    #[inline(always)]
    fn add(&mut self, jacobian: &[f64; 6], residual: f64, weight: f64) {
        for i in 0..6 {
            let wj = weight * jacobian[i];
            let row = &mut self.a[i * 6..i * 6 + 6];
            for (entry, &jj) in row.iter_mut().zip(jacobian) {
                *entry += wj * jj;
            }
            self.b[i] += wj * residual;
        }
    }

    fn upper(&self) -> [f64; 21] {
        let mut upper = [0.0; 21];
        let mut k = 0;
        for i in 0..6 {
            for j in i..6 {
                upper[k] = self.a[i * 6 + j];
                k += 1;
            }
        }
        upper
    }
}

fn main() -> anyhow::Result<()> {
    let spec: SyntheticSpec = "warehouse-loop?width=320&height=240".parse()?;
    let sequence = SyntheticSequence::new(&spec)?;
    let camera = sequence.camera();
    let key_image = GrayF32::from_gray(&sequence.render(0));
    let frame_image = GrayF32::from_gray(&sequence.render(3));
    let depth = sequence.render_depth(0);
    let rho = inverse_depth_from_depth(depth.as_raw(), camera.width, camera.height)?;
    let keyframe = Keyframe::new(&key_image, &camera, &rho, &KeyframeConfig::default())?;
    let frame = Pyramid::new(&frame_image, &camera, &PyramidConfig::default())?;
    let camera_from_keyframe: Isometry3<f64> =
        sequence.world_from_camera(3).inverse() * sequence.world_from_camera(0);
    let config = TrackerConfig::default();
    let points = &keyframe.points[0];
    let level = &frame.levels[0];
    let pose = PoseF32::new(&camera_from_keyframe);
    let rows: Vec<ResidualRow> = points
        .iter()
        .filter_map(|p| residual_row(p, level, &pose, config.huber_delta, config.min_depth))
        .map(|(row, _)| row)
        .collect();
    println!(
        "finest level: {} points, {} valid rows",
        points.len(),
        rows.len()
    );
    const ROUNDS: usize = 2000;
    let (pass, _) = median_cpu(ROUNDS, || {
        linearise(points, level, &camera_from_keyframe, &config).huber_cost
    });
    let (scalar, scalar_sink) = median_cpu(ROUNDS, || {
        let mut normal = NormalEquations::default();
        for row in std::hint::black_box(&rows) {
            normal.add(&row.jacobian, row.residual, row.weight);
        }
        normal.upper[20] + normal.b[5]
    });
    let (full, full_sink) = median_cpu(ROUNDS, || {
        let mut acc = FullAccumulator {
            a: [0.0; 36],
            b: [0.0; 6],
        };
        for row in std::hint::black_box(&rows) {
            acc.add(&row.jacobian, row.residual, row.weight);
        }
        acc.upper()[20] + acc.b[5]
    });
    // Same sums (the order of the additions per entry is the same): the candidate is exact.
    let same = (scalar_sink - full_sink).abs() <= 1e-9 * scalar_sink.abs().max(1.0);
    println!("thread CPU median per pass ({ROUNDS} passes each):");
    println!("  linearise (whole pass)        {:.1} us", pass * 1e6);
    println!(
        "  accumulation, scalar (21+6)   {:.1} us = {:.1} % of the pass",
        scalar * 1e6,
        100.0 * scalar / pass
    );
    println!(
        "  accumulation, full 6x6 rows   {:.1} us = {:.2}x the scalar's time (results equal: {same})",
        full * 1e6,
        full / scalar
    );
    Ok(())
}
