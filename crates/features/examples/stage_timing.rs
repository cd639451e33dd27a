//! Per-stage timing of the extractor on one image (for profiling; not a benchmark of record).
use std::time::Instant;

use features::blur::gaussian_blur_7x7;
use features::fast::{Rect, detect};
use features::pyramid::build_pyramid;
use features::{GrayImage, OrbConfig, OrbExtractor};

fn time<T>(label: &str, reps: usize, mut f: impl FnMut() -> T) {
    let mut v: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(|a, b| a.total_cmp(b));
    println!("{label:>24}: {:.3} ms (min {:.3})", v[v.len() / 2], v[0]);
}

fn main() {
    let path = std::env::args().nth(1).unwrap_or_default();
    let img = image::open(&path)
        .map(|i| i.to_luma8())
        .unwrap_or_else(|e| panic!("{path}: {e}"));
    let (w, h) = img.dimensions();
    let img = GrayImage::from_vec(img.into_raw(), w as usize, h as usize).unwrap();
    let reps = 50;
    let mut levels = vec![GrayImage::default(); 8];
    time("pyramid", reps, || {
        build_pyramid(img.view(), 1.2, &mut levels)
    });
    let mut blurred = vec![GrayImage::default(); 8];
    time("blur all levels", reps, || {
        for (l, b) in levels.iter().zip(blurred.iter_mut()) {
            gaussian_blur_7x7(l.view(), b);
        }
    });
    for t in [20u8, 7] {
        let mut n = 0;
        time(&format!("fast t={t} all levels"), reps, || {
            let mut out = Vec::new();
            for l in &levels {
                detect(
                    l.view(),
                    Rect {
                        x0: 19,
                        y0: 19,
                        x1: l.width() - 19,
                        y1: l.height() - 19,
                    },
                    t,
                    &mut out,
                );
            }
            n = out.len();
        });
        println!("{:>24}  {n} corners", "");
    }
    for order in [
        features::DescribeOrder::BeforeFilter,
        features::DescribeOrder::AfterFilter,
    ] {
        let mut ex = OrbExtractor::new(OrbConfig {
            describe_order: order,
            ..OrbConfig::default()
        })
        .unwrap();
        time(&format!("extract {order:?}"), reps, || {
            ex.extract(img.view(), None).unwrap().len()
        });
        let mut ex = OrbExtractor::new(OrbConfig {
            describe_order: order,
            parallel_levels: true,
            ..OrbConfig::default()
        })
        .unwrap();
        time(&format!("extract {order:?} par"), reps, || {
            ex.extract(img.view(), None).unwrap().len()
        });
    }
    let mut ex = OrbExtractor::new(OrbConfig::default()).unwrap();
    let f = ex.extract(img.view(), None).unwrap();
    time("describe 1000 given", reps, || {
        ex.describe_keypoints(img.view(), &f.keypoints).len()
    });
}
