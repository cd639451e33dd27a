//! The 3-D view's camera: orbits a target point around an up axis, perspective projection
//! into a screen rectangle, near-plane clipping of segments. Drawn with egui's painter, so no
//! GPU 3-D pipeline is needed.

use egui::{Pos2, Rect, Vec2};
use nalgebra::Vector3;

/// Orbit camera state: where it looks, from which direction and how far.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Orbit {
    pub target: Vector3<f64>,
    /// Turn around the up axis (radians).
    pub yaw: f64,
    /// Height above the plane normal to up (radians, −89°..89°).
    pub pitch: f64,
    pub distance: f64,
    pub up: Vector3<f64>,
    /// Vertical field of view (radians).
    pub fov_y: f64,
}

const NEAR: f64 = 1e-3;
const MAX_PITCH: f64 = 89.0 * std::f64::consts::PI / 180.0;

impl Orbit {
    /// Looks at a sphere of `radius` around `center` from above at an angle.
    pub fn fit(center: Vector3<f64>, radius: f64, up: Vector3<f64>) -> Self {
        let fov_y = 45f64.to_radians();
        Self {
            target: center,
            yaw: 30f64.to_radians(),
            pitch: 50f64.to_radians(),
            distance: radius / (fov_y / 2.0).sin() * 0.9,
            up: up.try_normalize(1e-12).unwrap_or_else(Vector3::z),
            fov_y,
        }
    }

    /// Two horizontal axes orthogonal to `up` (fixed per `up`, so yaw is stable).
    fn horizontal_axes(&self) -> (Vector3<f64>, Vector3<f64>) {
        let seed = if self.up.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let h0 = (seed - self.up * self.up.dot(&seed)).normalize();
        let h1 = self.up.cross(&h0);
        (h0, h1)
    }

    pub fn eye(&self) -> Vector3<f64> {
        let (h0, h1) = self.horizontal_axes();
        let direction = self.pitch.cos() * (self.yaw.cos() * h0 + self.yaw.sin() * h1)
            + self.pitch.sin() * self.up;
        self.target + self.distance * direction
    }

    /// Mouse drag in screen points: turn (left button) or pan (secondary button).
    pub fn rotate(&mut self, drag: Vec2) {
        self.yaw -= f64::from(drag.x) * 0.008;
        self.pitch = (self.pitch + f64::from(drag.y) * 0.008).clamp(-MAX_PITCH, MAX_PITCH);
    }

    pub fn pan(&mut self, drag: Vec2, rect: Rect) {
        let projector = self.projector(rect);
        let per_point = self.distance / projector.focal;
        self.target += (-f64::from(drag.x) * projector.right
            + f64::from(drag.y) * projector.camera_up)
            * per_point;
    }

    /// Scroll: positive comes closer.
    pub fn zoom(&mut self, scroll: f32) {
        self.distance = (self.distance * (-f64::from(scroll) * 0.002).exp()).max(1e-4);
    }

    pub fn projector(&self, rect: Rect) -> Projector {
        let eye = self.eye();
        let forward = (self.target - eye)
            .try_normalize(1e-12)
            .unwrap_or_else(|| -self.up);
        let right = forward
            .cross(&self.up)
            .try_normalize(1e-12)
            .unwrap_or_else(|| self.horizontal_axes().0);
        let camera_up = right.cross(&forward);
        Projector {
            eye,
            right,
            camera_up,
            forward,
            focal: f64::from(rect.height()) / 2.0 / (self.fov_y / 2.0).tan(),
            center: rect.center(),
        }
    }
}

/// A frozen view for projecting many points.
#[derive(Debug, Clone, Copy)]
pub struct Projector {
    eye: Vector3<f64>,
    right: Vector3<f64>,
    camera_up: Vector3<f64>,
    forward: Vector3<f64>,
    /// Focal length in screen points.
    pub focal: f64,
    center: Pos2,
}

impl Projector {
    fn camera_coordinates(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let d = p - self.eye;
        Vector3::new(
            d.dot(&self.right),
            d.dot(&self.camera_up),
            d.dot(&self.forward),
        )
    }

    fn screen_position(&self, c: &Vector3<f64>) -> Pos2 {
        Pos2::new(
            self.center.x + (self.focal * c.x / c.z) as f32,
            self.center.y - (self.focal * c.y / c.z) as f32,
        )
    }

    /// Screen position of a world point, `None` behind the near plane.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Pos2> {
        let c = self.camera_coordinates(p);
        (c.z > NEAR).then(|| self.screen_position(&c))
    }

    /// Depth of a world point along the view direction.
    pub fn depth(&self, p: &Vector3<f64>) -> f64 {
        (p - self.eye).dot(&self.forward)
    }

    /// A segment clipped at the near plane, `None` when wholly behind it.
    pub fn project_segment(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> Option<[Pos2; 2]> {
        let (ca, cb) = (self.camera_coordinates(a), self.camera_coordinates(b));
        match (ca.z > NEAR, cb.z > NEAR) {
            (true, true) => Some([self.screen_position(&ca), self.screen_position(&cb)]),
            (false, false) => None,
            (a_in, _) => {
                let (inside, outside) = if a_in { (ca, cb) } else { (cb, ca) };
                let s = (inside.z - NEAR) / (inside.z - outside.z);
                let cut = inside + (outside - inside) * s;
                let (p, q) = (self.screen_position(&inside), self.screen_position(&cut));
                Some(if a_in { [p, q] } else { [q, p] })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_target_projects_to_the_centre_and_up_points_up_the_screen() {
        let orbit = Orbit::fit(Vector3::new(1.0, 2.0, 3.0), 5.0, Vector3::z());
        let rect = Rect::from_min_size(Pos2::ZERO, Vec2::new(400.0, 300.0));
        let projector = orbit.projector(rect);
        let c = projector.project(&orbit.target).unwrap();
        assert!((c - rect.center()).length() < 1e-3);
        let above = projector.project(&(orbit.target + Vector3::z())).unwrap();
        assert!(above.y < c.y, "a point above the target is drawn higher");
    }

    #[test]
    fn a_segment_through_the_eye_plane_is_clipped_not_dropped() {
        let orbit = Orbit::fit(Vector3::zeros(), 1.0, Vector3::z());
        let rect = Rect::from_min_size(Pos2::ZERO, Vec2::new(400.0, 300.0));
        let projector = orbit.projector(rect);
        let behind = orbit.eye() + (orbit.eye() - orbit.target);
        assert!(projector.project(&behind).is_none());
        let segment = projector.project_segment(&orbit.target, &behind);
        assert!(segment.is_some());
        assert!((segment.unwrap()[0] - rect.center()).length() < 1e-3);
    }
}
