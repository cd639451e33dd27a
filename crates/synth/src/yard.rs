//! The yard: two tank groups on concrete pads, pipe racks along both roads, containers,
//! light poles, buildings and a perimeter wall on asphalt, under a sky.

use nalgebra::{Point3, Vector2, Vector3};
use rand::RngExt;

use crate::layout::{SceneLayout, layout};
use crate::materials::{Marking, Material};
use crate::placement::Placement;
use crate::scene::{
    DENSITY_FAR, DENSITY_MEDIUM, DENSITY_NEAR, Face, Faces, Lighting, Scene, SceneBuilder, Sky,
};
use crate::spec::SceneKind;

/// The finely textured ground: 8 m tiles over x ∈ [−40, 40], y ∈ [−16, 16].
const TILE: f64 = 8.0;
const TILED_X: f64 = 40.0;
const TILED_Y: f64 = 16.0;
const GROUND_EXTENT: f64 = 50.0;
const PERIMETER: f64 = 48.0;
const PERIMETER_HEIGHT: f64 = 3.5;
/// Markers per square metre on ground tiles and building walls.
const MARKERS_PER_M2: f64 = 0.25;
const PATH_CLEARANCE: f64 = 1.5;
const TANK_SEGMENTS: usize = 48;
/// Ground-truth markers per tank shell.
const TANK_MARKERS: usize = 24;
/// Markers per face of the tank pads (their tops are seen from the roads at ~55°).
const PAD_MARKERS: usize = 8;
const PIPE_SEGMENTS: usize = 16;
const RACK_X: f64 = 28.0;
const RACK_POST_SPACING: f64 = 7.0;

pub(crate) fn build(seed: u64) -> Scene {
    let layout = layout(SceneKind::Yard);
    let lighting = Lighting {
        toward_light: Vector3::new(-0.4, -0.5, 0.75).normalize(),
        ambient: 0.45,
        diffuse: 0.55,
    };
    let sky = Sky {
        horizon: 0.86,
        zenith: 0.6,
    };
    let mut b = SceneBuilder::new(seed, lighting, Some(sky));
    ground(&mut b);
    tanks(&mut b, layout);
    for side in [-1.0, 1.0] {
        pipe_rack(&mut b, side);
    }
    buildings(&mut b);
    clutter(&mut b, layout);
    b.finish()
}

fn ground(b: &mut SceneBuilder) {
    let mut markings: Vec<Marking> = Vec::new();
    for y in [-7.9, 7.9] {
        markings.push(([-TILED_X, y, TILED_X, y], 0.15));
    }
    for y in [-3.4, 3.4] {
        markings.push(([-16.0, y, 16.0, y], 0.15));
    }
    let mut dashed: Vec<Marking> = Vec::new();
    for y in [-5.6, 5.6] {
        dashed.push(([-TILED_X, y, TILED_X, y], 0.12));
    }
    dashed.push(([0.0, -3.0, 0.0, 3.0], 0.12));
    let tiles_x = (2.0 * TILED_X / TILE) as usize;
    let tiles_y = (2.0 * TILED_Y / TILE) as usize;
    for i in 0..tiles_x {
        for j in 0..tiles_y {
            let x0 = -TILED_X + TILE * i as f64;
            let y1 = -TILED_Y + TILE * (j + 1) as f64;
            // Lines as solid markings, centre lines dashed: two materials would need two
            // polygons, so the dashes are cut here into short solid segments.
            let mut lines = markings.clone();
            for &([lx0, ly0, lx1, ly1], width) in &dashed {
                let length = (lx1 - lx0).hypot(ly1 - ly0);
                let mut s = 0.0;
                while s < length {
                    let e = (s + 3.0).min(length);
                    let (a, c) = (s / length, e / length);
                    lines.push((
                        [
                            lx0 + (lx1 - lx0) * a,
                            ly0 + (ly1 - ly0) * a,
                            lx0 + (lx1 - lx0) * c,
                            ly0 + (ly1 - ly0) * c,
                        ],
                        width,
                    ));
                    s += 6.0;
                }
            }
            lines.retain(|([lx0, ly0, lx1, ly1], _)| {
                lx0.max(*lx1) >= x0 - 1.0
                    && lx0.min(*lx1) <= x0 + TILE + 1.0
                    && ly0.max(*ly1) >= y1 - TILE - 1.0
                    && ly0.min(*ly1) <= y1 + 1.0
            });
            b.rect(
                Point3::new(x0, y1, 0.0),
                Vector3::new(TILE, 0.0, 0.0),
                Vector3::new(0.0, -TILE, 0.0),
                Material::Asphalt {
                    x_min: x0,
                    y_max: y1,
                    markings: lines,
                },
                DENSITY_MEDIUM,
                (TILE * TILE * MARKERS_PER_M2) as usize,
            );
            b.end_object();
        }
    }
    let e = GROUND_EXTENT;
    let strips = [
        (-e, e, TILED_Y, e),
        (-e, e, -e, -TILED_Y),
        (-e, -TILED_X, -TILED_Y, TILED_Y),
        (TILED_X, e, -TILED_Y, TILED_Y),
    ];
    for (x0, x1, y0, y1) in strips {
        b.rect(
            Point3::new(x0, y1, 0.0),
            Vector3::new(x1 - x0, 0.0, 0.0),
            Vector3::new(0.0, y0 - y1, 0.0),
            Material::Asphalt {
                x_min: x0,
                y_max: y1,
                markings: Vec::new(),
            },
            0.5 * DENSITY_FAR,
            0,
        );
        b.end_object();
    }
}

struct Tank {
    x: f64,
    radius: f64,
    height: f64,
}

fn tank(b: &mut SceneBuilder, t: &Tank, pad_top: f64) {
    let tone = b.rng.random_range(0.62..0.85);
    let base = Point3::new(t.x, 0.0, pad_top);
    b.cylinder(
        base,
        Vector3::z(),
        t.radius,
        t.height,
        TANK_SEGMENTS,
        DENSITY_MEDIUM,
        Material::TankShell { tone },
        None,
        TANK_MARKERS,
    );
    // A ladder (two rails) and a top platform on the side facing the sun.
    let angle: f64 = b.rng.random_range(-2.6..-1.8);
    let radial = Vector3::new(angle.cos(), angle.sin(), 0.0);
    let along = Vector3::new(-angle.sin(), angle.cos(), 0.0);
    for side in [-0.22, 0.22] {
        let center =
            base + radial * (t.radius + 0.25) + along * side + Vector3::z() * (0.5 * t.height);
        b.cuboid(
            center,
            Vector3::new(0.025, 0.025, 0.5 * t.height),
            angle,
            DENSITY_NEAR,
            Faces::Sides,
            0,
            |_, _| Material::Steel {
                tone: 0.7,
                labels: false,
            },
        );
    }
    let platform = base + radial * (t.radius + 0.4) + Vector3::z() * (t.height - 0.05);
    b.cuboid(
        platform,
        Vector3::new(0.5, 0.7, 0.05),
        angle,
        DENSITY_NEAR,
        Faces::All,
        0,
        |_, _| Material::Steel {
            tone: 0.55,
            labels: false,
        },
    );
    // Nozzles with flanges.
    for _ in 0..3 {
        let a: f64 = b.rng.random_range(0.0..std::f64::consts::TAU);
        let dir = Vector3::new(a.cos(), a.sin(), 0.0);
        let z = b.rng.random_range(0.6..2.2);
        let start = base + dir * (t.radius - 0.05) + Vector3::z() * z;
        let pipe_tone = b.rng.random_range(0.3..0.7);
        b.cylinder(
            start,
            dir,
            0.12,
            0.5,
            PIPE_SEGMENTS,
            DENSITY_NEAR,
            Material::Pipe { tone: pipe_tone },
            Some((
                Material::Steel {
                    tone: 0.4,
                    labels: false,
                },
                Material::Steel {
                    tone: 0.4,
                    labels: false,
                },
            )),
            0,
        );
    }
    b.end_object();
}

fn tanks(b: &mut SceneBuilder, layout: &SceneLayout) {
    let groups = [
        [
            Tank {
                x: -12.5,
                radius: 2.3,
                height: 9.0,
            },
            Tank {
                x: -7.4,
                radius: 1.9,
                height: 6.5,
            },
        ],
        [
            Tank {
                x: 7.2,
                radius: 1.3,
                height: 14.0,
            },
            Tank {
                x: 12.6,
                radius: 2.3,
                height: 5.5,
            },
        ],
    ];
    let pad_height = 0.15;
    for (island, group) in layout.islands.iter().zip(&groups) {
        let c = island.center;
        let half = island.half_extents;
        b.cuboid(
            Point3::new(c.x, c.y, 0.5 * pad_height),
            Vector3::new(half.x + 0.3, half.y + 0.4, 0.5 * pad_height),
            0.0,
            DENSITY_MEDIUM,
            Faces::NoBottom,
            PAD_MARKERS,
            |_, _| Material::Concrete { tone: 0.6 },
        );
        b.end_object();
        for t in group {
            tank(b, t, pad_height);
        }
        // A connecting pipe between the two shells and a pump skid beside it.
        let (a, z) = (&group[0], b.rng.random_range(2.5..5.0));
        let (x0, x1) = (a.x + a.radius - 0.1, group[1].x - group[1].radius + 0.1);
        let pipe_tone = b.rng.random_range(0.3..0.8);
        b.cylinder(
            Point3::new(x0, 0.0, z),
            Vector3::x(),
            0.25,
            x1 - x0,
            PIPE_SEGMENTS,
            DENSITY_NEAR,
            Material::Pipe { tone: pipe_tone },
            None,
            0,
        );
        let skid_x = 0.5 * (x0 + x1);
        let skid_tone = b.rng.random_range(0.3..0.6);
        b.cuboid(
            Point3::new(skid_x, -1.7, pad_height + 0.5),
            Vector3::new(0.7, 0.45, 0.5),
            0.0,
            DENSITY_NEAR,
            Faces::NoBottom,
            1,
            |_, _| Material::Steel {
                tone: skid_tone,
                labels: true,
            },
        );
        b.cylinder(
            Point3::new(skid_x, -1.7, pad_height + 1.0),
            Vector3::z(),
            0.15,
            z - pad_height - 1.0,
            PIPE_SEGMENTS,
            DENSITY_NEAR,
            Material::Pipe { tone: pipe_tone },
            None,
            0,
        );
        b.end_object();
    }
}

fn pipe_rack(b: &mut SceneBuilder, side: f64) {
    let (y_near, y_far) = (9.0 * side, 10.6 * side);
    let (low, high) = (3.5, 5.2);
    let frames = (2.0 * RACK_X / RACK_POST_SPACING) as usize;
    for k in 0..=frames {
        let x = -RACK_X + RACK_POST_SPACING * k as f64;
        for y in [y_near, y_far] {
            b.cuboid(
                Point3::new(x, y, 2.8),
                Vector3::new(0.15, 0.15, 2.8),
                0.0,
                DENSITY_NEAR,
                Faces::Sides,
                0,
                |_, _| Material::Steel {
                    tone: 0.5,
                    labels: false,
                },
            );
        }
        for z in [low, high] {
            b.cuboid(
                Point3::new(x, 0.5 * (y_near + y_far), z),
                Vector3::new(0.1, 0.5 * (y_far - y_near).abs() + 0.2, 0.1),
                0.0,
                DENSITY_NEAR,
                Faces::All,
                0,
                |_, _| Material::Steel {
                    tone: 0.5,
                    labels: true,
                },
            );
        }
        b.end_object();
    }
    let pipes = [
        (9.35, low + 0.1, 0.3),
        (9.95, low + 0.1, 0.2),
        (10.4, low + 0.1, 0.25),
        (9.4, high + 0.1, 0.4),
        (10.2, high + 0.1, 0.3),
    ];
    for (y, z, r) in pipes {
        let tone = b.rng.random_range(0.2..0.85);
        let x0 = -RACK_X - 0.5;
        b.cylinder(
            Point3::new(x0, y * side, z + r),
            Vector3::x(),
            r,
            2.0 * RACK_X + 1.0,
            PIPE_SEGMENTS,
            DENSITY_MEDIUM,
            Material::Pipe { tone },
            Some((
                Material::Steel {
                    tone: 0.4,
                    labels: false,
                },
                Material::Steel {
                    tone: 0.4,
                    labels: false,
                },
            )),
            0,
        );
        b.end_object();
    }
}

fn buildings(b: &mut SceneBuilder) {
    let blocks = [
        (-34.0, -16.0, 19.0, 31.0, 8.0),
        (-10.0, 8.0, 19.0, 31.0, 11.0),
        (14.0, 32.0, 19.0, 31.0, 7.0),
        (-30.0, -12.0, -31.0, -19.0, 9.0),
        (-6.0, 12.0, -31.0, -19.0, 7.0),
        (18.0, 36.0, -31.0, -19.0, 10.0),
        (38.0, 46.0, -14.0, 8.0, 9.0),
        (-46.0, -38.0, -8.0, 14.0, 8.0),
    ];
    for (x0, x1, y0, y1, h) in blocks {
        let (x0, x1, y0, y1, h): (f64, f64, f64, f64, f64) = (x0, x1, y0, y1, h);
        let tone = b.rng.random_range(0.45..0.8);
        let markers = ((x1 - x0).max(y1 - y0) * h * MARKERS_PER_M2 * 0.5) as usize;
        b.cuboid(
            Point3::new(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * h),
            Vector3::new(0.5 * (x1 - x0), 0.5 * (y1 - y0), 0.5 * h),
            0.0,
            DENSITY_FAR,
            Faces::Sides,
            markers,
            |face, _| match face {
                Face::Side => Material::BuildingWall { tone },
                _ => Material::Concrete { tone: 0.4 },
            },
        );
        b.end_object();
    }
    // Perimeter wall, facing inward.
    let (p, h) = (PERIMETER, PERIMETER_HEIGHT);
    let walls = [
        (Point3::new(p, -p, h), Vector3::new(-2.0 * p, 0.0, 0.0)),
        (Point3::new(-p, p, h), Vector3::new(2.0 * p, 0.0, 0.0)),
        (Point3::new(-p, -p, h), Vector3::new(0.0, 2.0 * p, 0.0)),
        (Point3::new(p, p, h), Vector3::new(0.0, -2.0 * p, 0.0)),
    ];
    for (top_left, right) in walls {
        b.rect(
            top_left,
            right,
            Vector3::new(0.0, 0.0, -h),
            Material::Concrete { tone: 0.55 },
            0.7 * DENSITY_FAR,
            0,
        );
        b.end_object();
    }
}

fn clutter(b: &mut SceneBuilder, layout: &SceneLayout) {
    let mut placement = Placement::new(layout, PATH_CLEARANCE);
    for island in &layout.islands {
        placement.take(island.center, island.half_extents.norm() + 0.5);
    }
    // Light poles along the road edges.
    for x in [-24.0, -12.0, 0.0, 12.0, 24.0] {
        for y in [-8.3, 8.3] {
            let center = Vector2::new(x, y);
            if !placement.free(center, 0.2) {
                continue;
            }
            b.cylinder(
                Point3::new(x, y, 0.0),
                Vector3::z(),
                0.1,
                8.0,
                12,
                DENSITY_NEAR,
                Material::Steel {
                    tone: 0.55,
                    labels: false,
                },
                None,
                0,
            );
            b.cuboid(
                Point3::new(x, y - 0.3 * y.signum(), 8.0),
                Vector3::new(0.25, 0.5, 0.1),
                0.0,
                DENSITY_NEAR,
                Faces::All,
                0,
                |_, _| Material::Steel {
                    tone: 0.3,
                    labels: false,
                },
            );
            b.end_object();
            placement.take(center, 0.3);
        }
    }
    let areas = [
        (-40.0, 40.0, 12.0, 18.0),
        (-40.0, 40.0, -18.0, -12.0),
        (30.0, 37.0, -8.0, 8.0),
        (-37.0, -30.0, -8.0, 8.0),
        (-30.0, -20.0, -4.0, 4.0),
        (20.0, 30.0, -4.0, 4.0),
    ];
    for item in 0..36 {
        let area = areas[item % areas.len()];
        let container = b.rng.random_range(0..3) != 0;
        let radius = if container { 3.3 } else { 1.0 };
        let Some(center) = placement.find(&mut b.rng, area, radius, 40) else {
            continue;
        };
        let yaw = if b.rng.random_range(0..2) == 0 {
            0.0
        } else {
            std::f64::consts::FRAC_PI_2
        } + b.rng.random_range(-0.15..0.15);
        if container {
            let levels = if b.rng.random_range(0..3) == 0 { 2 } else { 1 };
            for level in 0..levels {
                let tone = b.rng.random_range(0.2..0.8);
                let jitter = b.rng.random_range(-0.05..0.05);
                b.cuboid(
                    Point3::new(center.x, center.y, 1.295 + 2.59 * level as f64),
                    Vector3::new(3.03, 1.22, 1.295),
                    yaw + jitter,
                    DENSITY_MEDIUM,
                    Faces::NoBottom,
                    1,
                    |face, _| match face {
                        Face::Side => Material::Container { tone },
                        _ => Material::Steel {
                            tone,
                            labels: false,
                        },
                    },
                );
            }
        } else {
            // Drums on a pallet.
            b.cuboid(
                Point3::new(center.x, center.y, 0.075),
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
            for k in 0..4 {
                let (dx, dy) = ([-0.3, 0.3][k % 2], [-0.25, 0.25][k / 2]);
                let (sin, cos) = f64::sin_cos(yaw);
                let base = Point3::new(
                    center.x + dx * cos - dy * sin,
                    center.y + dx * sin + dy * cos,
                    0.15,
                );
                let tone = b.rng.random_range(0.2..0.7);
                b.cylinder(
                    base,
                    Vector3::z(),
                    0.28,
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
        b.end_object();
        placement.take(center, radius);
    }
}
