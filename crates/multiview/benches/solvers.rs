//! Criterion benches of the solvers on the tests' synthetic scenes:
//! `cargo bench -p multiview --bench solvers`.
//!
//! * `initialize/{parallel,sequential}`: 350 matches, 30 % outliers, general scene (F chosen);
//!   the ratio of the two is the gain of running the H and F searches concurrently.
//! * `pnp_ransac`: 300 correspondences, 30 % outliers.
//! * `optimize_pose`: 300 observations, 20 % outliers, ORB-SLAM's 4×10 scheme (the tracking hot
//!   path; target well under 1 ms).
//! * `sim3_ransac`: ~340 matches, 30 % wrong.
//! * `triangulate`: one match.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use multiview::{
    InitSettings, PnpCorrespondence, PnpSettings, PoseObservation, PoseOptimizationSettings,
    Sim3Match, Sim3Settings, TwoViewMatch, initialize, optimize_pose, solve_pnp_ransac,
    solve_sim3_ransac, triangulate,
};
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rand::RngExt;

#[path = "../tests/common/mod.rs"]
mod common;
use common::*;

fn two_view_matches() -> Vec<TwoViewMatch> {
    let camera = camera();
    let motion = pose([0.02, -0.08, 0.01], [-0.7, 0.1, 0.15]);
    let mut r = rng(1);
    general_points(&mut r, 400)
        .into_iter()
        .filter_map(|p| {
            let pa = project(&camera, &Isometry3::identity(), &p)?;
            let pb = project(&camera, &motion, &p)?;
            let pb = if r.random_range(0.0..1.0) < 0.3 {
                random_pixel(&mut r, &camera)
            } else {
                pb + pixel_noise(&mut r, 1.0)
            };
            Some(TwoViewMatch::new(pa + pixel_noise(&mut r, 1.0), pb, 0, 0))
        })
        .collect()
}

fn camera_pose() -> Isometry3<f64> {
    pose([0.3, -0.4, 0.1], [0.5, -0.2, 1.0])
}

fn pnp_correspondences(outliers: f64) -> Vec<PnpCorrespondence> {
    let camera = camera();
    let truth = camera_pose();
    let world_from_camera = truth.inverse();
    let mut r = rng(2);
    general_points(&mut r, 300)
        .into_iter()
        .map(|p| {
            let world = world_from_camera * p;
            let pixel = project(&camera, &truth, &world).expect("generated in view");
            let pixel = if r.random_range(0.0..1.0) < outliers {
                random_pixel(&mut r, &camera)
            } else {
                pixel + pixel_noise(&mut r, 1.0)
            };
            PnpCorrespondence::new(world, pixel, 1.0)
        })
        .collect()
}

fn sim3_matches() -> Vec<Sim3Match> {
    let camera = camera();
    let a_from_b = geometry::Sim3::new(
        UnitQuaternion::from_scaled_axis(Vector3::new(0.05, -0.2, 0.03)),
        Vector3::new(0.6, -0.1, 0.2),
        1.3,
    );
    let b_from_a = a_from_b.inverse();
    let identity = Isometry3::identity();
    let mut r = rng(3);
    let visible: Vec<(Point3<f64>, Point3<f64>)> = general_points(&mut r, 400)
        .into_iter()
        .map(|p| (p, b_from_a.transform_point(&p)))
        .filter(|(_, b)| b.z > 0.5 && project(&camera, &identity, b).is_some())
        .collect();
    let n = visible.len();
    (0..n)
        .map(|k| {
            let (pa, mut pb) = visible[k];
            if r.random_range(0.0..1.0) < 0.3 {
                pb = visible[(k + 1 + r.random_range(0..n - 1)) % n].1;
            }
            Sim3Match {
                point_a: pa,
                point_b: pb,
                pixel_a: project(&camera, &identity, &pa).expect("visible")
                    + pixel_noise(&mut r, 1.0),
                pixel_b: project(&camera, &identity, &pb).expect("visible")
                    + pixel_noise(&mut r, 1.0),
                sigma2_a: 1.0,
                sigma2_b: 1.0,
            }
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let camera = camera();

    let matches = two_view_matches();
    let mut group = c.benchmark_group("initialize");
    for (name, parallel) in [("parallel", true), ("sequential", false)] {
        let settings = InitSettings {
            parallel,
            ..Default::default()
        };
        group.bench_function(name, |b| {
            b.iter(|| {
                initialize(black_box(&camera), black_box(&matches), &settings).expect("initialises")
            })
        });
    }
    group.finish();

    let correspondences = pnp_correspondences(0.3);
    c.bench_function("pnp_ransac", |b| {
        b.iter(|| {
            solve_pnp_ransac(
                black_box(&camera),
                black_box(&correspondences),
                &PnpSettings::default(),
            )
            .expect("solves")
        })
    });

    let observations: Vec<PoseObservation> = pnp_correspondences(0.2)
        .iter()
        .map(|c| PoseObservation::new(c.world, c.pixel, 1.0 / c.sigma2))
        .collect();
    let initial = pose([0.03, -0.03, 0.02], [0.1, -0.1, 0.15]) * camera_pose();
    c.bench_function("optimize_pose/300", |b| {
        b.iter(|| {
            optimize_pose(
                black_box(&camera),
                black_box(&initial),
                black_box(&observations),
                &PoseOptimizationSettings::default(),
            )
            .expect("optimises")
        })
    });

    let sim3 = sim3_matches();
    c.bench_function("sim3_ransac", |b| {
        b.iter(|| {
            solve_sim3_ransac(
                black_box(&camera),
                &camera,
                black_box(&sim3),
                &Sim3Settings::default(),
            )
            .expect("solves")
        })
    });

    let pose_b = pose([0.0, 0.05, 0.0], [-0.3, 0.0, 0.0]);
    let point = Point3::new(0.3, -0.2, 5.0);
    let pixel_a = project(&camera, &Isometry3::identity(), &point).expect("visible");
    let pixel_b = project(&camera, &pose_b, &point).expect("visible");
    c.bench_function("triangulate", |b| {
        b.iter(|| {
            triangulate(
                black_box(&camera),
                &Isometry3::identity(),
                black_box(&pixel_a),
                &pose_b,
                black_box(&pixel_b),
            )
        })
    });
}

fn config() -> Criterion {
    // Short runs: the machine is shared; medians are stable to a few % at this length.
    Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3))
}

criterion_group! {
    name = solvers;
    config = config();
    targets = benches
}
criterion_main!(solvers);
