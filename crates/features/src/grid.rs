//! A uniform grid over keypoint positions for projection-guided search
//! (`features_in_area`, as ORB-SLAM's `Frame::GetFeaturesInArea`).

use crate::orb::Features;

/// ORB-SLAM's frame grid cell count is 64 x 48 on 640 x 480, i.e. 10 px cells.
pub const DEFAULT_GRID_CELL: f32 = 10.0;

/// Feature indices bucketed by cell, with the octave of each feature.
#[derive(Clone, Debug)]
pub struct FeatureGrid {
    cell: f32,
    cols: usize,
    rows: usize,
    /// Start of each cell's run in `indices` (CSR layout); `cols * rows + 1` entries.
    starts: Vec<u32>,
    indices: Vec<u32>,
    xs: Vec<f32>,
    ys: Vec<f32>,
    octaves: Vec<u8>,
}

impl FeatureGrid {
    /// A grid over `width` x `height` pixels holding points `(x, y, octave)`. Points outside the
    /// image are clamped into the border cells (the search still checks the exact distance).
    pub fn new(
        points: impl IntoIterator<Item = (f32, f32, u8)>,
        width: usize,
        height: usize,
        cell: f32,
    ) -> Self {
        let cell = if cell.is_finite() && cell > 0.0 {
            cell
        } else {
            DEFAULT_GRID_CELL
        };
        let cols = ((width as f32 / cell).ceil() as usize).max(1);
        let rows = ((height as f32 / cell).ceil() as usize).max(1);
        let (mut xs, mut ys, mut octaves) = (Vec::new(), Vec::new(), Vec::new());
        for (x, y, o) in points {
            xs.push(x);
            ys.push(y);
            octaves.push(o);
        }
        let cell_of = |x: f32, y: f32| -> usize {
            let cx = ((x / cell).floor().max(0.0) as usize).min(cols - 1);
            let cy = ((y / cell).floor().max(0.0) as usize).min(rows - 1);
            cy * cols + cx
        };
        let mut counts = vec![0u32; cols * rows + 1];
        let cells: Vec<usize> = xs.iter().zip(&ys).map(|(&x, &y)| cell_of(x, y)).collect();
        for &c in &cells {
            counts[c + 1] += 1;
        }
        for i in 1..counts.len() {
            counts[i] += counts[i - 1];
        }
        let starts = counts.clone();
        let mut fill = counts;
        let mut indices = vec![0u32; cells.len()];
        for (i, &c) in cells.iter().enumerate() {
            indices[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Self {
            cell,
            cols,
            rows,
            starts,
            indices,
            xs,
            ys,
            octaves,
        }
    }

    /// The grid over a frame's undistorted keypoints with ORB-SLAM's cell size.
    pub fn from_features(features: &Features) -> Self {
        Self::new(
            features
                .undistorted
                .iter()
                .zip(&features.keypoints)
                .map(|(p, k)| (p.x as f32, p.y as f32, k.octave)),
            features.width,
            features.height,
            DEFAULT_GRID_CELL,
        )
    }

    pub fn len(&self) -> usize {
        self.xs.len()
    }
    pub fn is_empty(&self) -> bool {
        self.xs.is_empty()
    }

    /// Indices of the features within `radius` of (x, y) (a square window, as ORB-SLAM) with
    /// octave in `min_octave..=max_octave`, in increasing index order.
    pub fn features_in_area(
        &self,
        x: f32,
        y: f32,
        radius: f32,
        min_octave: u8,
        max_octave: u8,
    ) -> Vec<usize> {
        let mut out = Vec::new();
        self.features_in_area_into(x, y, radius, min_octave, max_octave, &mut out);
        out
    }

    /// As [`Self::features_in_area`], writing into `out` (cleared first).
    pub fn features_in_area_into(
        &self,
        x: f32,
        y: f32,
        radius: f32,
        min_octave: u8,
        max_octave: u8,
        out: &mut Vec<usize>,
    ) {
        out.clear();
        if !(x.is_finite() && y.is_finite() && radius.is_finite()) || radius < 0.0 {
            return;
        }
        let lo =
            |v: f32, n: usize| (((v - radius) / self.cell).floor().max(0.0) as usize).min(n - 1);
        let hi =
            |v: f32, n: usize| (((v + radius) / self.cell).floor().max(0.0) as usize).min(n - 1);
        if x + radius < 0.0 || y + radius < 0.0 {
            return;
        }
        for cy in lo(y, self.rows)..=hi(y, self.rows) {
            for cx in lo(x, self.cols)..=hi(x, self.cols) {
                let c = cy * self.cols + cx;
                for &i in &self.indices[self.starts[c] as usize..self.starts[c + 1] as usize] {
                    let i = i as usize;
                    let o = self.octaves[i];
                    if o < min_octave || o > max_octave {
                        continue;
                    }
                    if (self.xs[i] - x).abs() <= radius && (self.ys[i] - y).abs() <= radius {
                        out.push(i);
                    }
                }
            }
        }
        out.sort_unstable();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_query_matches_brute_force() {
        let mut s = 5u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as u32
        };
        let pts: Vec<(f32, f32, u8)> = (0..500)
            .map(|_| {
                (
                    (next() % 6400) as f32 / 10.0,
                    (next() % 4800) as f32 / 10.0,
                    (next() % 8) as u8,
                )
            })
            .collect();
        let grid = FeatureGrid::new(pts.iter().copied(), 640, 480, 10.0);
        for (x, y, r, lo, hi) in [
            (100.0, 100.0, 25.0, 0, 7),
            (0.0, 0.0, 40.0, 2, 3),
            (639.0, 479.0, 15.5, 0, 0),
            (320.0, 240.0, 0.0, 0, 7),
        ] {
            let got = grid.features_in_area(x, y, r, lo, hi);
            let want: Vec<usize> = pts
                .iter()
                .enumerate()
                .filter(|(_, p)| {
                    (p.0 - x).abs() <= r && (p.1 - y).abs() <= r && p.2 >= lo && p.2 <= hi
                })
                .map(|(i, _)| i)
                .collect();
            assert_eq!(got, want, "query ({x},{y},{r})");
        }
        assert!(grid.features_in_area(f32::NAN, 1.0, 5.0, 0, 7).is_empty());
    }
}
