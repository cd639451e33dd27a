//! Keeping clutter off the camera paths and off each other.

use nalgebra::Vector2;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::layout::SceneLayout;

/// Path sample spacing for the clearance test (m).
const PATH_SAMPLE_STEP: f64 = 0.25;
/// Gap kept between two clutter footprints (m).
const FOOTPRINT_GAP: f64 = 0.3;

pub(crate) struct Placement {
    path_points: Vec<Vector2<f64>>,
    clearance: f64,
    taken: Vec<(Vector2<f64>, f64)>,
}

impl Placement {
    pub fn new(layout: &SceneLayout, clearance: f64) -> Self {
        let mut path_points = Vec::new();
        for path in layout.paths() {
            let count = (path.length() / PATH_SAMPLE_STEP).ceil() as usize;
            path_points.extend((0..=count).map(|k| path.at(k as f64 * PATH_SAMPLE_STEP).position));
        }
        Self {
            path_points,
            clearance,
            taken: Vec::new(),
        }
    }

    pub fn free(&self, center: Vector2<f64>, radius: f64) -> bool {
        let path_gap = radius + self.clearance;
        self.path_points
            .iter()
            .all(|p| (p - center).norm_squared() >= path_gap * path_gap)
            && self
                .taken
                .iter()
                .all(|(c, r)| (c - center).norm() >= r + radius + FOOTPRINT_GAP)
    }

    pub fn take(&mut self, center: Vector2<f64>, radius: f64) {
        self.taken.push((center, radius));
    }

    /// A free spot for a footprint of `radius` inside `area` (x0, x1, y0, y1), by rejection.
    pub fn find(
        &self,
        rng: &mut ChaCha8Rng,
        area: (f64, f64, f64, f64),
        radius: f64,
        attempts: usize,
    ) -> Option<Vector2<f64>> {
        let (x0, x1, y0, y1) = (
            area.0 + radius,
            area.1 - radius,
            area.2 + radius,
            area.3 - radius,
        );
        if x1 <= x0 || y1 <= y0 {
            return None;
        }
        (0..attempts)
            .map(|_| Vector2::new(rng.random_range(x0..x1), rng.random_range(y0..y1)))
            .find(|&c| self.free(c, radius))
    }
}
