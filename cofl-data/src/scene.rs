//! Procedural indoor scenes in metric units: rooms, walls with doorways, furniture with heights.
//!
//! World frame: metres, `x` right (east), `y` down (south) in the top-down view, `z` up; the floor
//! is `z = 0`. A scene covers `[0, width_m] × [0, height_m]`.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

/// The kind of a room; furniture is placed by room type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoomType {
    /// Sofa, tv, table, shelving, plants.
    LivingRoom,
    /// Bed, chest of drawers, cabinet.
    Bedroom,
    /// Counter, cabinets, table with chairs, stools.
    Kitchen,
    /// Toilet, sink, bathtub.
    Bathroom,
    /// Table (desk), chairs, shelving.
    Office,
    /// Table with chairs, cabinet.
    DiningRoom,
    /// A passage between rooms; sparse objects.
    Corridor,
}

/// An axis-aligned room `[x0, x1] × [y0, y1]` in metres (inside the walls).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Room {
    /// Room index in the scene (also its region id).
    pub index: usize,
    /// Room type.
    pub kind: RoomType,
    /// `[x0, y0, x1, y1]`, metres.
    pub bounds: [f64; 4],
}

/// A straight wall segment of some thickness and height.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wall {
    /// One end `(x, y)`, metres.
    pub a: [f64; 2],
    /// Other end.
    pub b: [f64; 2],
    /// Thickness, metres.
    pub thickness: f64,
    /// Height, metres.
    pub height: f64,
}

/// A doorway: an opening in a wall, drawn as a `door` (free) strip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Door {
    /// Centre `(x, y)`, metres.
    pub center: [f64; 2],
    /// Opening width along the wall, metres.
    pub width: f64,
    /// Whether the wall it opens is vertical (runs along `y`).
    pub vertical: bool,
}

/// The footprint shape of an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// A (rotated) rectangle of half sizes `half`.
    Box,
    /// A (rotated) ellipse of semi-axes `half` (toilets, round tables, plants).
    Ellipse,
}

/// A piece of furniture or an object standing on the floor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Object {
    /// mpcat40 label index (see `cofl_annotate::LabelMap::mpcat40`).
    pub label: u16,
    /// Category name (mpcat40).
    pub category: String,
    /// Centre `(x, y)`, metres.
    pub center: [f64; 2],
    /// Half sizes along the object's own axes, metres.
    pub half: [f64; 2],
    /// Rotation of the object's x axis from the world x axis, radians (toward +y).
    pub yaw: f64,
    /// Height of its top above the floor, metres.
    pub height: f64,
    /// Footprint shape.
    pub shape: Shape,
    /// Base colour (sRGB), before texture and lighting.
    pub color: [u8; 3],
    /// Room it stands in.
    pub room: usize,
    /// Decorations drawn on top (e.g. pillows on a bed): footprints in the object's own frame.
    #[serde(default)]
    pub details: Vec<Detail>,
}

/// A decoration on an object's top surface, in the object's local frame (metres).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Detail {
    /// Centre in the object's frame.
    pub center: [f64; 2],
    /// Half sizes.
    pub half: [f64; 2],
    /// Shape.
    pub shape: Shape,
    /// Colour.
    pub color: [u8; 3],
    /// Extra height above the object's top, metres.
    pub height: f64,
}

/// Surface materials of a scene (textures are procedural, seeded).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Materials {
    /// Floor base colour per room (index = room index).
    pub floor_colors: Vec<[u8; 3]>,
    /// Floor pattern per room: 0 planks, 1 tiles, 2 carpet noise.
    pub floor_patterns: Vec<u8>,
    /// Wall colour.
    pub wall_color: [u8; 3],
    /// Seed of the procedural textures.
    pub texture_seed: u64,
}

/// A generated scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Scene id (`scene_00042`).
    pub id: String,
    /// Width (x extent), metres.
    pub width_m: f64,
    /// Height (y extent), metres.
    pub height_m: f64,
    /// Rooms (regions).
    pub rooms: Vec<Room>,
    /// Walls (outer and inner), doorways already cut out.
    pub walls: Vec<Wall>,
    /// Doorways.
    pub doors: Vec<Door>,
    /// Furniture and objects.
    pub objects: Vec<Object>,
    /// Materials.
    pub materials: Materials,
}

// ---------------------------------------------------------------------------------------------
// Footprint geometry: the footprint tests of objects and walls, and footprint polygons.

/// Whether the world point `p` lies in `obj`'s footprint (its box or ellipse).
pub fn object_contains(obj: &Object, p: [f64; 2]) -> bool {
    let (s, c) = obj.yaw.sin_cos();
    let dx = p[0] - obj.center[0];
    let dy = p[1] - obj.center[1];
    let lx = c * dx + s * dy;
    let ly = -s * dx + c * dy;
    shape_contains(obj.shape, obj.half, [lx, ly])
}

/// Whether the world point `p` lies in the footprint of `wall`: the rectangle of points within
/// `thickness / 2` of the segment `a–b`, measured perpendicular to it, and between its ends (no
/// end caps; the generator extends segments so that corners and T-junctions are closed).
pub fn wall_contains(wall: &Wall, p: [f64; 2]) -> bool {
    let dx = wall.b[0] - wall.a[0];
    let dy = wall.b[1] - wall.a[1];
    let len = dx.hypot(dy);
    if len <= 0.0 {
        return false;
    }
    let (ux, uy) = (dx / len, dy / len);
    let px = p[0] - wall.a[0];
    let py = p[1] - wall.a[1];
    let along = px * ux + py * uy;
    let across = -px * uy + py * ux;
    (0.0..=len).contains(&along) && across.abs() <= wall.thickness / 2.0
}

/// The footprint of `obj` as a convex polygon in world coordinates (a box's four corners; for an
/// ellipse, a circumscribed 24-gon that contains it).
pub fn object_polygon(obj: &Object) -> Vec<[f64; 2]> {
    polygon(obj.center, obj.half, obj.yaw, obj.shape, 0.0)
}

fn shape_contains(shape: Shape, half: [f64; 2], l: [f64; 2]) -> bool {
    match shape {
        Shape::Box => l[0].abs() <= half[0] && l[1].abs() <= half[1],
        Shape::Ellipse => {
            let u = l[0] / half[0].max(1e-9);
            let v = l[1] / half[1].max(1e-9);
            u * u + v * v <= 1.0
        }
    }
}

/// `p` rotated by `yaw` (toward `+y`).
pub(crate) fn rot(yaw: f64, p: [f64; 2]) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c * p[0] - s * p[1], s * p[0] + c * p[1]]
}

/// Convex polygon of a footprint grown by `grow` (boxes: larger half sizes; ellipses: larger
/// semi-axes, circumscribed 24-gon).
pub(crate) fn polygon(
    center: [f64; 2],
    half: [f64; 2],
    yaw: f64,
    shape: Shape,
    grow: f64,
) -> Vec<[f64; 2]> {
    let hx = half[0] + grow;
    let hy = half[1] + grow;
    let local: Vec<[f64; 2]> = match shape {
        Shape::Box => vec![[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]],
        Shape::Ellipse => {
            const N: usize = 24;
            let k = 1.0 / (PI / N as f64).cos();
            (0..N)
                .map(|i| {
                    let a = 2.0 * PI * i as f64 / N as f64;
                    [k * hx * a.cos(), k * hy * a.sin()]
                })
                .collect()
        }
    };
    local
        .into_iter()
        .map(|l| {
            let r = rot(yaw, l);
            [center[0] + r[0], center[1] + r[1]]
        })
        .collect()
}
