//! Smooth planar paths: uniform cubic B-splines (C² so that speed, acceleration and angular
//! rate are continuous) over dense polylines, parametrised by arc length.

use nalgebra::Vector2;

/// Arc-length table nodes per spline segment; between nodes a 3-point Gauss rule refines the
/// length, so the inverse map is accurate to ~1e-9 m and the speed is constant to that level.
const NODES_PER_SEGMENT: usize = 8;
/// Newton iterations when inverting the arc length (converges in 2-3 from the table guess).
const ARC_NEWTON_ITERATIONS: usize = 6;

/// A uniform cubic B-spline through (near) the given control points.
#[derive(Debug, Clone)]
pub(crate) struct BSpline {
    points: Vec<Vector2<f64>>,
    closed: bool,
}

impl BSpline {
    /// `closed`: periodic spline; open: endpoints interpolated via reflected phantom points.
    pub fn new(points: Vec<Vector2<f64>>, closed: bool) -> Self {
        assert!(points.len() >= 4, "a B-spline path needs at least 4 points");
        Self { points, closed }
    }

    /// The parameter domain is `[0, segments]`.
    pub fn segments(&self) -> usize {
        if self.closed {
            self.points.len()
        } else {
            self.points.len() - 1
        }
    }

    fn control(&self, index: isize) -> Vector2<f64> {
        let n = self.points.len() as isize;
        if self.closed {
            self.points[index.rem_euclid(n) as usize]
        } else if index < 0 {
            2.0 * self.points[0] - self.points[1]
        } else if index >= n {
            2.0 * self.points[(n - 1) as usize] - self.points[(n - 2) as usize]
        } else {
            self.points[index as usize]
        }
    }

    fn locate(&self, u: f64) -> (isize, f64) {
        let segments = self.segments() as f64;
        let u = if self.closed {
            u.rem_euclid(segments)
        } else {
            u.clamp(0.0, segments)
        };
        let i = (u.floor() as isize).min(self.segments() as isize - 1);
        (i, u - i as f64)
    }

    /// Position, first and second derivative with respect to the parameter.
    pub fn evaluate(&self, u: f64) -> [Vector2<f64>; 3] {
        let (i, t) = self.locate(u);
        let p = [
            self.control(i - 1),
            self.control(i),
            self.control(i + 1),
            self.control(i + 2),
        ];
        let s = 1.0 - t;
        let position = (s * s * s * p[0]
            + (3.0 * t * t * t - 6.0 * t * t + 4.0) * p[1]
            + (-3.0 * t * t * t + 3.0 * t * t + 3.0 * t + 1.0) * p[2]
            + t * t * t * p[3])
            / 6.0;
        let first = (-3.0 * s * s * p[0]
            + (9.0 * t * t - 12.0 * t) * p[1]
            + (-9.0 * t * t + 6.0 * t + 3.0) * p[2]
            + 3.0 * t * t * p[3])
            / 6.0;
        let second =
            (6.0 * s * p[0] + (18.0 * t - 12.0) * p[1] + (-18.0 * t + 6.0) * p[2] + 6.0 * t * p[3])
                / 6.0;
        [position, first, second]
    }
}

/// A spline with its arc-length parametrisation.
#[derive(Debug, Clone)]
pub(crate) struct ArcPath {
    spline: BSpline,
    /// Cumulative length at parameter nodes `k / NODES_PER_SEGMENT`.
    lengths: Vec<f64>,
}

/// A point on a path: position and unit tangent.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PathPoint {
    pub position: Vector2<f64>,
    pub tangent: Vector2<f64>,
}

impl ArcPath {
    pub fn new(spline: BSpline) -> Self {
        let nodes = spline.segments() * NODES_PER_SEGMENT;
        let step = 1.0 / NODES_PER_SEGMENT as f64;
        let mut lengths = Vec::with_capacity(nodes + 1);
        lengths.push(0.0);
        for k in 0..nodes {
            let a = k as f64 * step;
            let previous = lengths[k];
            lengths.push(previous + gauss_length(&spline, a, a + step));
        }
        Self { spline, lengths }
    }

    /// Length of one traversal (one lap when closed).
    pub fn length(&self) -> f64 {
        self.lengths.last().copied().unwrap_or(0.0)
    }

    /// Arc length at parameter `u` (within one lap).
    fn length_at(&self, u: f64) -> f64 {
        let step = 1.0 / NODES_PER_SEGMENT as f64;
        let k = ((u / step).floor() as usize).min(self.lengths.len() - 2);
        let a = k as f64 * step;
        self.lengths[k] + gauss_length(&self.spline, a, u)
    }

    fn parameter_at(&self, s: f64) -> f64 {
        let k = self
            .lengths
            .partition_point(|&l| l <= s)
            .clamp(1, self.lengths.len() - 1)
            - 1;
        let step = 1.0 / NODES_PER_SEGMENT as f64;
        let span = self.lengths[k + 1] - self.lengths[k];
        let mut u = (k as f64
            + if span > 0.0 {
                (s - self.lengths[k]) / span
            } else {
                0.0
            })
            * step;
        for _ in 0..ARC_NEWTON_ITERATIONS {
            let speed = self.spline.evaluate(u)[1].norm();
            if speed <= 0.0 {
                break;
            }
            let du = (s - self.length_at(u)) / speed;
            u = (u + du).clamp(0.0, self.spline.segments() as f64);
            if du.abs() < 1e-13 {
                break;
            }
        }
        u
    }

    /// The point at arc length `s` (wrapped for closed paths, clamped for open ones).
    pub fn at(&self, s: f64) -> PathPoint {
        let length = self.length();
        let s = if self.spline.closed {
            s.rem_euclid(length)
        } else {
            s.clamp(0.0, length)
        };
        let [position, d1, _] = self.spline.evaluate(self.parameter_at(s));
        PathPoint {
            position,
            tangent: d1 / d1.norm(),
        }
    }
}

/// Length of the spline between parameters `a` and `b` (same segment or adjacent) by 3-point
/// Gauss-Legendre quadrature of the speed.
fn gauss_length(spline: &BSpline, a: f64, b: f64) -> f64 {
    const NODES: [(f64, f64); 3] = [
        (-0.774_596_669_241_483_4, 5.0 / 9.0),
        (0.0, 8.0 / 9.0),
        (0.774_596_669_241_483_4, 5.0 / 9.0),
    ];
    let half = 0.5 * (b - a);
    let mid = 0.5 * (a + b);
    NODES
        .iter()
        .map(|(x, w)| w * spline.evaluate(mid + half * x)[1].norm())
        .sum::<f64>()
        * half
}

/// A fillet: where it starts and ends on the two edges, its centre and its turn (rad).
type Fillet = (Vector2<f64>, Vector2<f64>, Vector2<f64>, f64);

/// A dense polyline of straight edges between `corners` joined by circular fillets of
/// `radius` (smaller where the edges are too short), sampled every `step` metres: the control
/// polygon for a B-spline that follows it to within millimetres.
pub(crate) fn filleted_polyline(
    corners: &[[f64; 2]],
    radius: f64,
    closed: bool,
    step: f64,
) -> Vec<Vector2<f64>> {
    let corners: Vec<Vector2<f64>> = corners.iter().map(|c| Vector2::new(c[0], c[1])).collect();
    let n = corners.len();
    let mut out = Vec::new();
    let push_line = |out: &mut Vec<Vector2<f64>>, a: Vector2<f64>, b: Vector2<f64>| {
        let count = ((b - a).norm() / step).ceil().max(1.0) as usize;
        for k in 0..count {
            out.push(a + (b - a) * (k as f64 / count as f64));
        }
    };
    // For every corner: where the fillet starts (on the incoming edge) and ends.
    let mut fillets: Vec<Option<Fillet>> = vec![None; n];
    for i in 0..n {
        if !closed && (i == 0 || i == n - 1) {
            continue;
        }
        let prev = corners[(i + n - 1) % n];
        let next = corners[(i + 1) % n];
        let c = corners[i];
        let d_in = (c - prev).normalize();
        let d_out = (next - c).normalize();
        let turn = d_in.perp(&d_out).atan2(d_in.dot(&d_out));
        if turn.abs() < 1e-9 {
            continue;
        }
        let max_tangent = 0.5 * (c - prev).norm().min((next - c).norm());
        let r = radius.min(max_tangent / (turn.abs() * 0.5).tan());
        let tangent_length = r * (turn.abs() * 0.5).tan();
        let start = c - d_in * tangent_length;
        let end = c + d_out * tangent_length;
        let left = Vector2::new(-d_in.y, d_in.x) * turn.signum();
        let center = start + left * r;
        fillets[i] = Some((start, end, center, turn));
    }
    let edge_count = if closed { n } else { n - 1 };
    for i in 0..edge_count {
        let j = (i + 1) % n;
        let a = fillets[i].map_or(corners[i], |f| f.1);
        let b = fillets[j].map_or(corners[j], |f| f.0);
        push_line(&mut out, a, b);
        if let Some((start, _end, center, turn)) = fillets[j] {
            let r = (start - center).norm();
            let count = ((r * turn.abs()) / step).ceil().max(1.0) as usize;
            let from = start - center;
            for k in 0..count {
                let angle = turn * k as f64 / count as f64;
                let (sin, cos) = angle.sin_cos();
                out.push(
                    center + Vector2::new(cos * from.x - sin * from.y, sin * from.x + cos * from.y),
                );
            }
        }
    }
    if !closed {
        out.push(corners[n - 1]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_length_of_a_filleted_square_is_exact() {
        // 10 × 10 square with radius-2 fillets: 4 × (10 − 4) + 2π·2.
        let corners = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        let path = ArcPath::new(BSpline::new(
            filleted_polyline(&corners, 2.0, true, 0.25),
            true,
        ));
        let expected = 24.0 + 4.0 * std::f64::consts::PI;
        // A B-spline over points sampled every h = 0.25 m on an arc of radius r runs about
        // h²/(6r) ≈ 5 mm inside it: the lap comes out ~0.03 m short.
        assert!((path.length() - expected).abs() < 0.05, "{}", path.length());
        // Constant speed: equal steps in s are equal steps in space.
        let mut previous = path.at(0.0).position;
        for k in 1..400 {
            let p = path.at(k as f64 * 0.1).position;
            let d = (p - previous).norm();
            assert!((d - 0.1).abs() < 1e-3, "step {k}: {d}");
            previous = p;
        }
        // The lap starts where the first corner's fillet ends, (2, 0): the first edge is 6 m,
        // then a quarter circle of 2 m radius. Curvature (turn of the tangent per metre) is 0
        // on the edge and 1/r on the fillet.
        let curvature = |s: f64| {
            let (a, b) = (path.at(s - 0.05).tangent, path.at(s + 0.05).tangent);
            a.perp(&b).atan2(a.dot(&b)) / 0.1
        };
        assert!(curvature(3.0).abs() < 0.05);
        let on_fillet = curvature(6.0 + std::f64::consts::PI * 0.5);
        assert!((on_fillet - 0.5).abs() < 0.06, "{on_fillet}");
    }

    #[test]
    fn open_spline_starts_and_ends_at_its_endpoints() {
        let corners = [[0.0, 0.0], [5.0, 0.0], [5.0, 5.0]];
        let path = ArcPath::new(BSpline::new(
            filleted_polyline(&corners, 1.0, false, 0.25),
            false,
        ));
        assert!((path.at(0.0).position - Vector2::new(0.0, 0.0)).norm() < 1e-9);
        assert!((path.at(1e9).position - Vector2::new(5.0, 5.0)).norm() < 1e-9);
    }
}
