//! Procedural indoor scenes in metric units: rooms, walls with doorways, furniture with heights.
//!
//! World frame: metres, `x` right (east), `y` down (south) in the top-down view, `z` up; the floor
//! is `z = 0`. A scene covers `[0, width_m] × [0, height_m]`.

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
