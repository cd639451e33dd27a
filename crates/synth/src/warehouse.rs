//! The warehouse: a 28 m × 18 m × 7 m hall with two central rack islands, long racks along
//! both aisles, pillars, and clutter (pallets, box stacks, drums, machines) in the free areas.

use nalgebra::{Point3, Vector2, Vector3};
use rand::RngExt;

use crate::layout::{SceneLayout, layout};
use crate::materials::Material;
use crate::placement::Placement;
use crate::scene::{
    DENSITY_FAR, DENSITY_MEDIUM, DENSITY_NEAR, Face, Faces, Lighting, Scene, SceneBuilder,
};
use crate::spec::SceneKind;

const HALL_X: (f64, f64) = (-14.0, 14.0);
const HALL_Y: (f64, f64) = (-9.0, 9.0);
const HALL_HEIGHT: f64 = 7.0;
/// Markers per square metre on the big surfaces (floor, walls).
const MARKERS_PER_M2: f64 = 0.25;
/// Clutter keeps this far from every camera path (m), beyond its own footprint.
const PATH_CLEARANCE: f64 = 0.9;
const POST_HALF: f64 = 0.04;
const BEAM_HEIGHT: f64 = 0.12;
const DECK_THICKNESS: f64 = 0.02;

struct Rack {
    x: (f64, f64),
    /// y of the aisle-side face and the direction from it into the rack (±1).
    y_front: f64,
    into: f64,
    depth: f64,
    levels: &'static [f64],
    post_height: f64,
    bays: usize,
}

pub(crate) fn build(seed: u64) -> Scene {
    let layout = layout(SceneKind::Warehouse);
    let lighting = Lighting {
        toward_light: Vector3::new(0.25, -0.35, 1.0).normalize(),
        ambient: 0.55,
        diffuse: 0.45,
    };
    let mut b = SceneBuilder::new(seed, lighting, None);
    hall(&mut b, layout);
    let island_levels: &'static [f64] = &[0.1, 1.1, 2.1, 3.1];
    let outer_levels: &'static [f64] = &[0.1, 1.3, 2.5, 3.7];
    for island in &layout.islands {
        let (cx, hx, hy) = (
            island.center.x,
            island.half_extents.x,
            island.half_extents.y,
        );
        for (y_front, into) in [(-hy, 1.0), (hy, -1.0)] {
            rack(
                &mut b,
                &Rack {
                    x: (cx - hx, cx + hx),
                    y_front,
                    into,
                    depth: hy - 0.05,
                    levels: island_levels,
                    post_height: 4.2,
                    bays: 2,
                },
            );
        }
    }
    for (y_front, into) in [(-3.2, -1.0), (3.2, 1.0)] {
        rack(
            &mut b,
            &Rack {
                x: (-9.0, 9.0),
                y_front,
                into,
                depth: 1.1,
                levels: outer_levels,
                post_height: 4.8,
                bays: 6,
            },
        );
    }
    for x in [-6.0, 0.0, 6.0, -11.5, 11.5] {
        for y in [-6.5, 6.5] {
            b.cuboid(
                Point3::new(x, y, 0.5 * HALL_HEIGHT),
                Vector3::new(0.2, 0.2, 0.5 * HALL_HEIGHT),
                0.0,
                DENSITY_MEDIUM,
                Faces::Sides,
                1,
                |_, _| Material::Concrete { tone: 0.62 },
            );
            b.end_object();
        }
    }
    clutter(&mut b, layout);
    b.finish()
}

fn hall(b: &mut SceneBuilder, layout: &SceneLayout) {
    let (x0, x1) = HALL_X;
    let (y0, y1) = HALL_Y;
    let h = HALL_HEIGHT;
    let (w, d) = (x1 - x0, y1 - y0);
    // Lane lines along the rack fronts, stop lines at the aisle ends.
    let mut markings = Vec::new();
    for island in &layout.islands {
        let (cx, hx, hy) = (
            island.center.x,
            island.half_extents.x,
            island.half_extents.y,
        );
        for y in [-hy - 0.25, hy + 0.25] {
            markings.push(([cx - hx - 0.2, y, cx + hx + 0.2, y], 0.1));
        }
    }
    for y in [-2.95, 2.95] {
        markings.push(([-9.2, y, 9.2, y], 0.1));
    }
    for x in [-9.6, 9.6] {
        markings.push(([x, -3.0, x, 3.0], 0.15));
    }
    let floor_markers = (w * d * MARKERS_PER_M2) as usize;
    b.rect(
        Point3::new(x0, y1, 0.0),
        Vector3::new(w, 0.0, 0.0),
        Vector3::new(0.0, -d, 0.0),
        Material::ConcreteFloor {
            x_min: x0,
            y_max: y1,
            markings,
        },
        DENSITY_NEAR,
        floor_markers,
    );
    b.end_object();
    let walls = [
        (Point3::new(x1, y0, h), Vector3::new(-w, 0.0, 0.0)),
        (Point3::new(x0, y1, h), Vector3::new(w, 0.0, 0.0)),
        (Point3::new(x0, y0, h), Vector3::new(0.0, d, 0.0)),
        (Point3::new(x1, y1, h), Vector3::new(0.0, -d, 0.0)),
    ];
    for (top_left, right) in walls {
        let markers = (right.norm() * h * MARKERS_PER_M2) as usize;
        b.rect(
            top_left,
            right,
            Vector3::new(0.0, 0.0, -h),
            Material::HallWall,
            DENSITY_MEDIUM,
            markers,
        );
        b.end_object();
    }
    b.rect(
        Point3::new(x0, y0, h),
        Vector3::new(w, 0.0, 0.0),
        Vector3::new(0.0, d, 0.0),
        Material::Ceiling,
        DENSITY_FAR,
        0,
    );
    b.end_object();
}

fn rack(b: &mut SceneBuilder, rack: &Rack) {
    let bay_width = (rack.x.1 - rack.x.0) / rack.bays as f64;
    let y_back = rack.y_front + rack.into * rack.depth;
    let post_tone = if b.rng.random_range(0..2) == 0 {
        0.28
    } else {
        0.45
    };
    for k in 0..=rack.bays {
        let x = rack.x.0 + bay_width * k as f64;
        for y in [rack.y_front, y_back] {
            b.cuboid(
                Point3::new(x, y, 0.5 * rack.post_height),
                Vector3::new(POST_HALF, POST_HALF, 0.5 * rack.post_height),
                0.0,
                DENSITY_NEAR,
                Faces::Sides,
                0,
                |_, _| Material::Steel {
                    tone: post_tone,
                    labels: false,
                },
            );
        }
        b.end_object();
    }
    let y_mid = 0.5 * (rack.y_front + y_back);
    for bay in 0..rack.bays {
        let xa = rack.x.0 + bay_width * bay as f64 + POST_HALF;
        let xb = xa + bay_width - 2.0 * POST_HALF;
        let x_mid = 0.5 * (xa + xb);
        for (level, &z) in rack.levels.iter().enumerate() {
            for (y, labels) in [(rack.y_front, true), (y_back, false)] {
                b.cuboid(
                    Point3::new(x_mid, y, z + 0.5 * BEAM_HEIGHT),
                    Vector3::new(0.5 * (xb - xa), 0.025, 0.5 * BEAM_HEIGHT),
                    0.0,
                    DENSITY_NEAR,
                    Faces::All,
                    0,
                    |_, _| Material::Steel { tone: 0.62, labels },
                );
            }
            let deck_z = z + BEAM_HEIGHT;
            b.cuboid(
                Point3::new(x_mid, y_mid, deck_z + 0.5 * DECK_THICKNESS),
                Vector3::new(0.5 * (xb - xa), 0.5 * rack.depth, 0.5 * DECK_THICKNESS),
                0.0,
                DENSITY_MEDIUM,
                Faces::All,
                0,
                |_, _| Material::Deck,
            );
            let clearance = rack
                .levels
                .get(level + 1)
                .map_or(rack.post_height - deck_z, |&next| next - deck_z)
                - 0.12;
            let top = deck_z + DECK_THICKNESS;
            let mut x = xa + b.rng.random_range(0.02..0.2);
            while x < xb - 0.3 {
                let bw = b.rng.random_range(0.3..0.9f64).min(xb - x - 0.02);
                if bw < 0.25 {
                    break;
                }
                if b.rng.random_range(0..5) != 0 {
                    let bd = b.rng.random_range(0.3..rack.depth - 0.04);
                    let bh = b.rng.random_range(0.2..clearance.max(0.25));
                    // Boxes sit toward the aisle face.
                    let y_face = rack.y_front + rack.into * (0.02 + 0.5 * bd);
                    let tone = b.rng.random_range(0.38..0.68);
                    let box_yaw = b.rng.random_range(-0.03..0.03);
                    let markers = usize::from(b.rng.random_range(0..2) == 0);
                    b.cuboid(
                        Point3::new(x + 0.5 * bw, y_face, top + 0.5 * bh),
                        Vector3::new(0.5 * bw, 0.5 * bd, 0.5 * bh),
                        box_yaw,
                        DENSITY_NEAR,
                        Faces::NoBottom,
                        markers,
                        |_, _| Material::Cardboard { tone },
                    );
                }
                x += bw + b.rng.random_range(0.03..0.25);
            }
        }
        b.end_object();
    }
}

fn clutter(b: &mut SceneBuilder, layout: &SceneLayout) {
    let mut placement = Placement::new(layout, PATH_CLEARANCE);
    let areas = [
        (HALL_X.0 + 0.5, -9.3, HALL_Y.0 + 0.5, HALL_Y.1 - 0.5),
        (9.3, HALL_X.1 - 0.5, HALL_Y.0 + 0.5, HALL_Y.1 - 0.5),
        (-9.0, 9.0, 4.8, HALL_Y.1 - 0.5),
        (-9.0, 9.0, HALL_Y.0 + 0.5, -4.8),
    ];
    // Pillars are in the way too.
    for x in [-6.0, 0.0, 6.0, -11.5, 11.5] {
        for y in [-6.5, 6.5] {
            placement.take(Vector2::new(x, y), 0.3);
        }
    }
    for item in 0..48 {
        let area = areas[item % areas.len()];
        let kind = b.rng.random_range(0..4);
        let radius = match kind {
            0 => 0.8,
            1 => 0.7,
            2 => 0.9,
            _ => 1.0,
        };
        let Some(center) = placement.find(&mut b.rng, area, radius, 30) else {
            continue;
        };
        let yaw = b.rng.random_range(-0.4..0.4);
        let at = |z: f64| Point3::new(center.x, center.y, z);
        match kind {
            0 => {
                // Pallet with a stack of boxes.
                b.cuboid(
                    at(0.075),
                    Vector3::new(0.6, 0.5, 0.075),
                    yaw,
                    DENSITY_NEAR,
                    Faces::NoBottom,
                    0,
                    |face, _| {
                        if face == Face::Side {
                            Material::Pallet
                        } else {
                            Material::Deck
                        }
                    },
                );
                let layers = b.rng.random_range(1..4);
                let mut z = 0.15;
                for _ in 0..layers {
                    let bh = b.rng.random_range(0.25..0.6);
                    let tone = b.rng.random_range(0.38..0.68);
                    let shrink = b.rng.random_range(0.8..1.0);
                    let box_yaw = yaw + b.rng.random_range(-0.05..0.05);
                    b.cuboid(
                        at(z + 0.5 * bh),
                        Vector3::new(0.58 * shrink, 0.48 * shrink, 0.5 * bh),
                        box_yaw,
                        DENSITY_NEAR,
                        Faces::NoBottom,
                        1,
                        |_, _| Material::Cardboard { tone },
                    );
                    z += bh;
                }
            }
            1 => {
                // A cluster of drums.
                let count = b.rng.random_range(1..5);
                for k in 0..count {
                    let angle = yaw + k as f64 * std::f64::consts::FRAC_PI_2;
                    let offset = if count == 1 { 0.0 } else { 0.32 };
                    let base = Point3::new(
                        center.x + offset * angle.cos(),
                        center.y + offset * angle.sin(),
                        0.0,
                    );
                    let tone = b.rng.random_range(0.2..0.7);
                    b.cylinder(
                        base,
                        Vector3::z(),
                        0.29,
                        0.88,
                        16,
                        DENSITY_NEAR,
                        Material::Drum { tone },
                        Some((
                            Material::Steel {
                                tone,
                                labels: false,
                            },
                            Material::Steel {
                                tone,
                                labels: false,
                            },
                        )),
                        0,
                    );
                }
            }
            2 => {
                // A tall stack of crates.
                let mut z = 0.0;
                let top = b.rng.random_range(1.0..2.4);
                while z < top {
                    let bh = b.rng.random_range(0.3..0.7);
                    let tone = b.rng.random_range(0.3..0.75);
                    let box_yaw = yaw + b.rng.random_range(-0.08..0.08);
                    b.cuboid(
                        at(z + 0.5 * bh),
                        Vector3::new(0.55, 0.45, 0.5 * bh),
                        box_yaw,
                        DENSITY_NEAR,
                        Faces::NoBottom,
                        1,
                        |_, _| Material::Cardboard { tone },
                    );
                    z += bh;
                }
            }
            _ => {
                // A machine: steel cabinet with a control box.
                let tone = b.rng.random_range(0.3..0.7);
                let height = b.rng.random_range(1.2..2.2);
                b.cuboid(
                    at(0.5 * height),
                    Vector3::new(0.7, 0.5, 0.5 * height),
                    yaw,
                    DENSITY_NEAR,
                    Faces::NoBottom,
                    1,
                    |_, _| Material::Steel { tone, labels: true },
                );
                b.cuboid(
                    at(height + 0.25),
                    Vector3::new(0.25, 0.2, 0.25),
                    yaw,
                    DENSITY_NEAR,
                    Faces::NoBottom,
                    0,
                    |_, _| Material::Steel {
                        tone: 0.85 - tone * 0.5,
                        labels: true,
                    },
                );
            }
        }
        b.end_object();
        placement.take(center, radius);
    }
}
