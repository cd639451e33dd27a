//! The textures give a FAST detector well-spread corners: a FAST-9 segment test (the
//! detector ORB uses) run on rendered frames finds corners in most cells of an 8×6 grid.

use image::GrayImage;
use synth::{SyntheticSequence, SyntheticSpec};

/// ORB-SLAM's initial FAST threshold.
const FAST_THRESHOLD: i16 = 20;
/// Contiguous arc length of the segment test (FAST-9).
const ARC: usize = 9;
const GRID: (u32, u32) = (8, 6);
/// A cell counts as covered with at least this many corners (ORB-SLAM asks ~1000 features of
/// ~50 cells over its pyramid: ~20 per cell at level 0, so 5 is a low bar).
const MIN_CORNERS_PER_CELL: usize = 5;

/// Bresenham circle of radius 3, in order around the centre.
const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// FAST-9 corners with 3×3 non-maximum suppression on the summed contrast of the arc.
fn fast_corners(image: &GrayImage) -> Vec<(u32, u32)> {
    let (w, h) = image.dimensions();
    let at = |x: i32, y: i32| i16::from(image.get_pixel(x as u32, y as u32).0[0]);
    let mut score = vec![0i32; (w * h) as usize];
    for y in 3..h as i32 - 3 {
        for x in 3..w as i32 - 3 {
            let c = at(x, y);
            let ring: Vec<i16> = CIRCLE.iter().map(|&(dx, dy)| at(x + dx, y + dy)).collect();
            for sign in [1i16, -1] {
                let passes: Vec<bool> = ring
                    .iter()
                    .map(|&p| sign * (p - c) > FAST_THRESHOLD)
                    .collect();
                let mut run = 0;
                let mut best = 0;
                for k in 0..32 {
                    run = if passes[k % 16] { run + 1 } else { 0 };
                    best = best.max(run);
                }
                if best >= ARC {
                    let s: i32 = ring
                        .iter()
                        .map(|&p| i32::from((sign * (p - c) - FAST_THRESHOLD).max(0)))
                        .sum();
                    let slot = &mut score[(y as u32 * w + x as u32) as usize];
                    *slot = (*slot).max(s);
                }
            }
        }
    }
    let mut corners = Vec::new();
    for y in 4..h - 4 {
        for x in 4..w - 4 {
            let s = score[(y * w + x) as usize];
            if s == 0 {
                continue;
            }
            let is_max = (-1i32..=1).all(|dy| {
                (-1i32..=1).all(|dx| {
                    (dx == 0 && dy == 0)
                        || score[((y as i32 + dy) as u32 * w + (x as i32 + dx) as u32) as usize] < s
                })
            });
            if is_max {
                corners.push((x, y));
            }
        }
    }
    corners
}

/// Fraction of grid cells with at least `MIN_CORNERS_PER_CELL` corners, and the corner count.
fn spread(image: &GrayImage) -> (f64, usize) {
    let corners = fast_corners(image);
    let (w, h) = image.dimensions();
    let mut cells = vec![0usize; (GRID.0 * GRID.1) as usize];
    for &(x, y) in &corners {
        cells[((y * GRID.1 / h) * GRID.0 + x * GRID.0 / w) as usize] += 1;
    }
    let covered = cells.iter().filter(|&&c| c >= MIN_CORNERS_PER_CELL).count();
    (covered as f64 / cells.len() as f64, corners.len())
}

fn check(spec: &str, min_covered: f64, min_corners: usize) {
    let sequence = SyntheticSequence::new(&spec.parse::<SyntheticSpec>().unwrap()).unwrap();
    let mut worst = (1.0f64, usize::MAX);
    for index in (0..sequence.len()).step_by(sequence.len() / 8) {
        let (covered, count) = spread(&sequence.render(index));
        println!(
            "{} frame {index}: {count} corners, {:.0} % of cells covered",
            sequence.name(),
            covered * 100.0
        );
        worst = (worst.0.min(covered), worst.1.min(count));
    }
    assert!(
        worst.0 >= min_covered,
        "{spec}: only {:.0} % of cells covered",
        worst.0 * 100.0
    );
    assert!(worst.1 >= min_corners, "{spec}: only {} corners", worst.1);
}

#[test]
fn warehouse_frames_have_well_spread_corners() {
    // Measured (seed 1): ≥ 94 % of cells and ≥ 1280 corners in every sampled frame.
    check("warehouse-loop", 0.85, 1000);
}

#[test]
fn yard_frames_have_well_spread_corners() {
    // The top of outdoor views is sky: those cells are empty by nature. Measured (seed 1):
    // ≥ 77 % of cells and ≥ 620 corners in every sampled frame.
    check("yard-loop", 0.65, 500);
}

#[test]
fn the_detector_finds_no_corners_in_flat_noise() {
    // Guards the test itself: sensor noise alone (σ = 2) must not pass the segment test.
    let mut image = GrayImage::from_pixel(64, 64, image::Luma([128]));
    for (k, p) in image.pixels_mut().enumerate() {
        p.0[0] = (128 + (k * 7919 % 9) as i32 - 4) as u8;
    }
    assert!(fast_corners(&image).is_empty());
    image.put_pixel(30, 30, image::Luma([255]));
    assert!(!fast_corners(&image).is_empty());
}
