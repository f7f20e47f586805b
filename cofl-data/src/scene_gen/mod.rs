//! Procedural generation of indoor scenes.
//!
//! [`generate_scene`] turns a [`SceneConfig`], a dataset seed and a scene index into a [`Scene`]:
//! a pure function (a ChaCha8 stream seeded from `(seed, index)`), so any scene of a dataset can
//! be regenerated on its own.
//!
//! The pipeline:
//!
//! 1. **Floor plan.** The scene rectangle (sides in `[min_size_m, max_size_m]`, sized from the
//!    room count) is framed by outer walls; its interior is cut by recursive binary splitting
//!    (each cut is an inner wall of the scene's inner thickness; no room side below
//!    `min_room_side_m`). Sometimes a corridor strip is carved first along the long axis.
//! 2. **Room types.** The largest room is a living room, the next a bedroom, the smallest a
//!    bathroom (with three or more rooms), the fourth a kitchen, the others bedrooms, offices or
//!    dining rooms; a corridor strip is a [`RoomType::Corridor`](crate::scene::RoomType::Corridor).
//! 3. **Doors.** Rooms sharing a long enough wall are neighbours; every room next to the corridor
//!    opens onto it, then a random spanning tree over the neighbour graph (bathrooms last, so
//!    they are rarely passed through) and a few extra doors join all rooms. Doorways are cut out
//!    of the wall segments.
//! 4. **Furniture.** Per room type, a recipe places furniture against walls (backs to the wall,
//!    facing into the room), in groups (sofa with coffee table, TV and armchairs, bed with
//!    nightstands and bench, tables with chairs around them, desks with a chair, counters along walls with a
//!    fridge) and decorations (plants in corners, boxes, floor cushions), with realistic metric
//!    sizes and heights. Every candidate is checked against the room bounds, the doorway zones
//!    (kept clear `door_clear_m` deep into each room), the other objects (no overlap, a
//!    clearance between unrelated pieces) and a free-path test (a flood fill on a 10 cm grid of
//!    the room, obstacles and walls inflated by half the path width, must still join all doors
//!    of the room).
//! 5. **Materials.** Floor colour and pattern per room, wall colour and a texture seed.
//!
//! Colours are drawn per category from palettes that overlap across categories (wooden browns
//! for tables, cabinets, shelving, chests, chairs, beds and counters; beige and greys for
//! sofas, beds, counters, cabinets and cushions; whites for sanitary ware, appliances and
//! cabinets), with per-object jitter, so that colour alone does not identify a category.
//!
//! Object frame convention: an object's local `x` axis runs along its width (`half[0]`), local
//! `y` along its depth (`half[1]`); its **front** is local `+y` and its back local `-y`. World
//! coordinates are `center + R(yaw) · local` with `R` the usual rotation (toward `+y`), so the
//! front direction in the world is `(-sin yaw, cos yaw)`. Furniture standing against a wall has
//! its back to the wall; beds have their head (pillows) at the back; chairs face their table.
//!
//! Wall footprint convention: a [`Wall`](crate::scene::Wall) occupies the rectangle of points
//! within `thickness / 2` of the segment `a–b`, measured perpendicular to it, and between its
//! ends (no end caps; segments are extended so that corners and T-junctions are closed).
//!
//! The stages live in submodules: `plan` (the floor plan: scene rectangle, recursive splitting,
//! wall lines with doorways cut out), `rooms` (room types, neighbours, doors), `placer` (the
//! per-room placer: candidate poses, collision, clearance and free-path tests), `furniture` (the
//! per-room-type recipes and furniture groups), `items` (the furniture catalogue: sizes, heights,
//! colours and top details) and `materials` (palettes, floor and wall materials). The footprint
//! tests of objects and walls are in [`crate::scene`] and re-exported here.

mod furniture;
mod items;
mod materials;
mod placer;
mod plan;
mod rooms;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::scene::Scene;
pub use crate::scene::{object_contains, object_polygon, wall_contains};
use furniture::furnish;
use materials::make_materials;
use placer::Placer;
use plan::make_plan;
use rooms::DoorInfo;

/// A point or vector `(x, y)`, metres.
type P = [f64; 2];

/// mpcat40 label indices of the categories the generator places (see
/// `cofl_annotate::LabelMap::mpcat40`).
pub mod label {
    /// Chair (dining chairs, desk chairs, armchairs).
    pub const CHAIR: u16 = 3;
    /// Table (dining, coffee, side tables and desks).
    pub const TABLE: u16 = 5;
    /// Cabinet (wardrobes, sideboards, kitchen and bathroom cabinets).
    pub const CABINET: u16 = 7;
    /// Cushion (floor cushions; sofa cushions are details).
    pub const CUSHION: u16 = 8;
    /// Sofa.
    pub const SOFA: u16 = 10;
    /// Bed.
    pub const BED: u16 = 11;
    /// Chest of drawers (nightstands and dressers).
    pub const CHEST_OF_DRAWERS: u16 = 13;
    /// Plant (potted plants).
    pub const PLANT: u16 = 14;
    /// Sink (bathroom wash basins).
    pub const SINK: u16 = 15;
    /// Toilet.
    pub const TOILET: u16 = 18;
    /// Stool.
    pub const STOOL: u16 = 19;
    /// TV or monitor (a thin box standing at a wall).
    pub const TV_MONITOR: u16 = 22;
    /// Bathtub.
    pub const BATHTUB: u16 = 25;
    /// Counter (kitchen counters along walls, islands).
    pub const COUNTER: u16 = 26;
    /// Shelving (bookshelves).
    pub const SHELVING: u16 = 31;
    /// Seating (benches).
    pub const SEATING: u16 = 34;
    /// Appliances (fridges, washing machines).
    pub const APPLIANCES: u16 = 37;
    /// Objects (boxes, baskets).
    pub const OBJECTS: u16 = 39;

    /// Every label the generator can place.
    pub const ALL: [u16; 18] = [
        CHAIR,
        TABLE,
        CABINET,
        CUSHION,
        SOFA,
        BED,
        CHEST_OF_DRAWERS,
        PLANT,
        SINK,
        TOILET,
        STOOL,
        TV_MONITOR,
        BATHTUB,
        COUNTER,
        SHELVING,
        SEATING,
        APPLIANCES,
        OBJECTS,
    ];
}

/// The mpcat40 name of a label the generator places (`"objects"` for any other index).
pub fn category_name(label: u16) -> &'static str {
    match label {
        label::CHAIR => "chair",
        label::TABLE => "table",
        label::CABINET => "cabinet",
        label::CUSHION => "cushion",
        label::SOFA => "sofa",
        label::BED => "bed",
        label::CHEST_OF_DRAWERS => "chest_of_drawers",
        label::PLANT => "plant",
        label::SINK => "sink",
        label::TOILET => "toilet",
        label::STOOL => "stool",
        label::TV_MONITOR => "tv_monitor",
        label::BATHTUB => "bathtub",
        label::COUNTER => "counter",
        label::SHELVING => "shelving",
        label::SEATING => "seating",
        label::APPLIANCES => "appliances",
        _ => "objects",
    }
}

/// Parameters of the scene generator. All lengths are metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// Fewest rooms per scene (a corridor counts as a room). At least 1.
    pub min_rooms: usize,
    /// Most rooms per scene; fewer are made when the plan cannot be split further.
    pub max_rooms: usize,
    /// Smallest scene side (outer wall to outer wall).
    pub min_size_m: f64,
    /// Largest scene side.
    pub max_size_m: f64,
    /// Smallest side of a (non-corridor) room, inside its walls.
    pub min_room_side_m: f64,
    /// Thinnest wall. Inner walls are drawn from `[wall_thickness_min_m, outer]`, the outer
    /// wall thickness from `[wall_thickness_min_m, wall_thickness_max_m]`.
    pub wall_thickness_min_m: f64,
    /// Thickest wall.
    pub wall_thickness_max_m: f64,
    /// Height of every wall.
    pub wall_height_m: f64,
    /// Narrowest doorway.
    pub door_width_min_m: f64,
    /// Widest doorway.
    pub door_width_max_m: f64,
    /// Depth, into each room, of the zone in front of a doorway that is kept free of furniture.
    pub door_clear_m: f64,
    /// Probability that a plan with at least four rooms gets a corridor strip.
    pub corridor_prob: f64,
    /// Narrowest corridor.
    pub corridor_width_min_m: f64,
    /// Widest corridor.
    pub corridor_width_max_m: f64,
    /// Probability of an extra door (closing a loop) on each remaining shared wall.
    pub extra_door_prob: f64,
    /// Furniture density: scales the probabilities and counts of the optional pieces of every
    /// recipe (1 = typical homes, 0 = only the key pieces of each room, up to about 2 = cluttered).
    pub furniture_density: f64,
    /// Minimum gap between unrelated pieces of furniture (pieces of one group, such as a table
    /// and its chairs or a bed and its nightstands, may stand closer). Small decorations (plants,
    /// boxes, cushions) use half of it.
    pub clearance_m: f64,
    /// Width of the free path kept between all doors of a room (and around its furniture).
    pub path_width_m: f64,
    /// Suggested render resolution, pixels per metre, for a 224-px view of a typical room with
    /// its margin (about 7 m across); [`SceneConfig::view_px_per_m`] fits a given room.
    pub px_per_m: f64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            min_rooms: 3,
            max_rooms: 6,
            min_size_m: 8.0,
            max_size_m: 16.0,
            min_room_side_m: 2.5,
            wall_thickness_min_m: 0.1,
            wall_thickness_max_m: 0.25,
            wall_height_m: 2.5,
            door_width_min_m: 0.8,
            door_width_max_m: 1.2,
            door_clear_m: 0.8,
            corridor_prob: 0.35,
            corridor_width_min_m: 1.3,
            corridor_width_max_m: 1.8,
            extra_door_prob: 0.25,
            furniture_density: 1.0,
            clearance_m: 0.4,
            path_width_m: 0.6,
            px_per_m: 32.0,
        }
    }
}

impl SceneConfig {
    /// A copy with every field brought into a usable range (bounds ordered, positive sizes,
    /// probabilities in `[0, 1]`); [`generate_scene`] uses this.
    pub fn sanitized(&self) -> SceneConfig {
        let pos = |v: f64, d: f64| if v.is_finite() && v > 0.0 { v } else { d };
        let prob = |v: f64| {
            if v.is_finite() {
                v.clamp(0.0, 1.0)
            } else {
                0.0
            }
        };
        let d = SceneConfig::default();
        let mut c = self.clone();
        c.min_rooms = c.min_rooms.max(1);
        c.max_rooms = c.max_rooms.max(c.min_rooms);
        c.min_room_side_m = pos(c.min_room_side_m, d.min_room_side_m).max(1.5);
        c.wall_thickness_min_m = pos(c.wall_thickness_min_m, d.wall_thickness_min_m).min(0.5);
        c.wall_thickness_max_m =
            pos(c.wall_thickness_max_m, d.wall_thickness_max_m).clamp(c.wall_thickness_min_m, 0.5);
        c.min_size_m = pos(c.min_size_m, d.min_size_m).max(c.min_room_side_m + 1.0);
        c.max_size_m = pos(c.max_size_m, d.max_size_m).max(c.min_size_m);
        c.wall_height_m = pos(c.wall_height_m, d.wall_height_m);
        c.door_width_min_m = pos(c.door_width_min_m, d.door_width_min_m).clamp(0.6, 1.5);
        c.door_width_max_m =
            pos(c.door_width_max_m, d.door_width_max_m).clamp(c.door_width_min_m, 2.0);
        c.door_clear_m = pos(c.door_clear_m, d.door_clear_m).min(1.5);
        c.corridor_prob = prob(c.corridor_prob);
        c.corridor_width_min_m = pos(c.corridor_width_min_m, d.corridor_width_min_m).max(1.0);
        c.corridor_width_max_m =
            pos(c.corridor_width_max_m, d.corridor_width_max_m).max(c.corridor_width_min_m);
        c.extra_door_prob = prob(c.extra_door_prob);
        c.furniture_density = if c.furniture_density.is_finite() {
            c.furniture_density.clamp(0.0, 3.0)
        } else {
            1.0
        };
        c.clearance_m = if c.clearance_m.is_finite() {
            c.clearance_m.clamp(0.05, 1.0)
        } else {
            0.4
        };
        c.path_width_m = pos(c.path_width_m, d.path_width_m).clamp(0.2, 1.0);
        c.px_per_m = pos(c.px_per_m, d.px_per_m);
        c
    }

    /// Pixels per metre that fit room `room` of `scene`, with `margin_m` on every side, into a
    /// square view of `view_px` pixels (the longer side fills the view).
    pub fn view_px_per_m(&self, scene: &Scene, room: usize, margin_m: f64, view_px: usize) -> f64 {
        let b = region_bounds(scene, room, margin_m);
        let side = (b[2] - b[0]).max(b[3] - b[1]);
        if side > 0.0 {
            view_px as f64 / side
        } else {
            self.px_per_m
        }
    }
}

/// The bounds `[x0, y0, x1, y1]` of room `room` grown by `margin_m` on every side and clipped to
/// the scene `[0, width_m] × [0, height_m]` (the renderer frames each room with a margin). An
/// out-of-range room index gives the whole scene.
pub fn region_bounds(scene: &Scene, room: usize, margin_m: f64) -> [f64; 4] {
    let Some(r) = scene.rooms.get(room) else {
        return [0.0, 0.0, scene.width_m, scene.height_m];
    };
    let m = if margin_m.is_finite() { margin_m } else { 0.0 };
    let b = r.bounds;
    [
        (b[0] - m).clamp(0.0, scene.width_m),
        (b[1] - m).clamp(0.0, scene.height_m),
        (b[2] + m).clamp(0.0, scene.width_m),
        (b[3] + m).clamp(0.0, scene.height_m),
    ]
}

impl Scene {
    /// See [`region_bounds`]: room `room`'s bounds grown by `margin_m`, clipped to the scene.
    pub fn region_bounds(&self, room: usize, margin_m: f64) -> [f64; 4] {
        region_bounds(self, room, margin_m)
    }
}

/// Generates scene `index` of the dataset `seed` (a pure function of `cfg`, `seed` and
/// `index`; its id is `scene_{index:05}`).
pub fn generate_scene(cfg: &SceneConfig, seed: u64, index: usize) -> Scene {
    let cfg = cfg.sanitized();
    let mut rng = scene_rng(seed, index);
    let plan = make_plan(&cfg, &mut rng);
    let mut objects = Vec::new();
    for (i, room) in plan.rooms.iter().enumerate() {
        let doors: Vec<&DoorInfo> = plan.doors.iter().filter(|d| d.rooms.contains(&i)).collect();
        let mut placer = Placer::new(&cfg, room, &doors);
        furnish(&mut placer, &mut rng);
        objects.extend(placer.objects);
    }
    let materials = make_materials(&plan.rooms, &mut rng);
    Scene {
        id: format!("scene_{index:05}"),
        width_m: plan.width,
        height_m: plan.height,
        rooms: plan.rooms,
        walls: plan.walls,
        doors: plan.doors.into_iter().map(|d| d.door).collect(),
        objects,
        materials,
    }
}

/// The random stream of scene `index` of dataset `seed`.
fn scene_rng(seed: u64, index: usize) -> ChaCha8Rng {
    let mut s = [0u8; 32];
    s[..8].copy_from_slice(&seed.to_le_bytes());
    s[8..16].copy_from_slice(&(index as u64).to_le_bytes());
    s[16..24].copy_from_slice(b"cofl-scn");
    ChaCha8Rng::from_seed(s)
}
