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
//!    dining rooms; a corridor strip is a [`RoomType::Corridor`].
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
//! Wall footprint convention: a [`Wall`] occupies the rectangle of points within
//! `thickness / 2` of the segment `a–b`, measured perpendicular to it, and between its ends
//! (no end caps; segments are extended so that corners and T-junctions are closed).
//!
//! Size: over 1,000 lines as one job, the procedural scene grammar (rooms, doors, walls,
//! furniture placement rules) whose stages share the layout types; the candidate split is one
//! module per stage (floor plan, openings, furnishing).

use std::f64::consts::{FRAC_PI_2, PI};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::scene::{Detail, Door, Materials, Object, Room, RoomType, Scene, Shape, Wall};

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
#[serde(default)]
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

/// Whether the world point `p` lies in `obj`'s footprint (its box or ellipse).
pub fn object_contains(obj: &Object, p: [f64; 2]) -> bool {
    let (s, c) = obj.yaw.sin_cos();
    let dx = p[0] - obj.center[0];
    let dy = p[1] - obj.center[1];
    let lx = c * dx + s * dy;
    let ly = -s * dx + c * dy;
    shape_contains(obj.shape, obj.half, [lx, ly])
}

/// Whether the world point `p` lies in the footprint of `wall` (see the module docs).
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

// ---------------------------------------------------------------------------------------------
// Floor plan.

type P = [f64; 2];

/// Tolerance of coordinate comparisons, metres.
const EPS: f64 = 1e-6;
/// Distance kept between a doorway and the end of the shared wall.
const DOOR_MARGIN: f64 = 0.15;
/// Extra width of a doorway's keep-clear zone on each side of the opening.
const DOOR_ZONE_EXTRA: f64 = 0.1;

/// A straight wall line before doorways are cut out: vertical lines run along `y` at `x = c`.
#[derive(Debug, Clone, Copy)]
struct Line {
    vertical: bool,
    c: f64,
    s0: f64,
    s1: f64,
    t: f64,
}

/// A door with the two rooms it joins.
#[derive(Debug, Clone)]
struct DoorInfo {
    door: Door,
    rooms: [usize; 2],
}

struct Plan {
    width: f64,
    height: f64,
    rooms: Vec<Room>,
    walls: Vec<Wall>,
    doors: Vec<DoorInfo>,
}

struct Split {
    rects: Vec<[f64; 4]>,
    corridor: Option<usize>,
    lines: Vec<Line>,
}

fn area(r: &[f64; 4]) -> f64 {
    (r[2] - r[0]) * (r[3] - r[1])
}

fn make_plan(cfg: &SceneConfig, rng: &mut ChaCha8Rng) -> Plan {
    let mut last = None;
    for attempt in 0..64 {
        let n = rng.random_range(cfg.min_rooms..=cfg.max_rooms);
        let per_room = rng.random_range(11.0..20.0) * (1.0 + 0.05 * attempt as f64);
        let target = n as f64 * per_room;
        let aspect = rng.random_range(0.65..1.55);
        let w = (target * aspect)
            .sqrt()
            .clamp(cfg.min_size_m, cfg.max_size_m);
        let h = (target / w).clamp(cfg.min_size_m, cfg.max_size_m);
        let t_out = rng.random_range(cfg.wall_thickness_min_m..=cfg.wall_thickness_max_m);
        let t_in = rng.random_range(cfg.wall_thickness_min_m..=t_out);
        let split = split_plan(cfg, rng, w, h, n, t_out, t_in);
        let types = assign_types(&split, rng);
        let Some(doors) = make_doors(cfg, rng, &split, &types, t_in) else {
            continue;
        };
        if split.rects.len() >= cfg.min_rooms.min(n) {
            return finish_plan(cfg, w, h, split, types, doors);
        }
        if last.is_none() {
            last = Some((w, h, split, types, doors));
        }
    }
    // Fallback (not reached with sane configs): the last connected plan, else a single room.
    if let Some((w, h, split, types, doors)) = last {
        return finish_plan(cfg, w, h, split, types, doors);
    }
    let w = cfg.min_size_m;
    let t = cfg.wall_thickness_min_m;
    let split = Split {
        rects: vec![[t, t, w - t, w - t]],
        corridor: None,
        lines: outer_lines(w, w, t),
    };
    finish_plan(cfg, w, w, split, vec![RoomType::LivingRoom], Vec::new())
}

fn outer_lines(w: f64, h: f64, t: f64) -> Vec<Line> {
    vec![
        Line {
            vertical: false,
            c: t / 2.0,
            s0: 0.0,
            s1: w,
            t,
        },
        Line {
            vertical: false,
            c: h - t / 2.0,
            s0: 0.0,
            s1: w,
            t,
        },
        Line {
            vertical: true,
            c: t / 2.0,
            s0: 0.0,
            s1: h,
            t,
        },
        Line {
            vertical: true,
            c: w - t / 2.0,
            s0: 0.0,
            s1: h,
            t,
        },
    ]
}

/// Recursive binary splitting of the interior into (about) `n` rooms.
fn split_plan(
    cfg: &SceneConfig,
    rng: &mut ChaCha8Rng,
    w: f64,
    h: f64,
    n: usize,
    t_out: f64,
    t_in: f64,
) -> Split {
    let interior = [t_out, t_out, w - t_out, h - t_out];
    let mut rects = vec![interior];
    let mut corridor = None;
    let mut lines = outer_lines(w, h, t_out);
    let ms = cfg.min_room_side_m;
    if n >= 4 && rng.random_bool(cfg.corridor_prob) {
        let cw = rng.random_range(cfg.corridor_width_min_m..=cfg.corridor_width_max_m);
        // The corridor runs along the long axis; `across` is the short one.
        let horizontal = interior[2] - interior[0] >= interior[3] - interior[1];
        let (a, b) = if horizontal {
            (interior[1], interior[3])
        } else {
            (interior[0], interior[2])
        };
        let (o0, o1) = if horizontal {
            (interior[0], interior[2])
        } else {
            (interior[1], interior[3])
        };
        let lo = a + ms + t_in;
        let hi = b - ms - t_in - cw;
        if hi > lo {
            let c0 = rng.random_range(lo..=hi);
            let c1 = c0 + cw;
            let span = |p: f64, q: f64| -> [f64; 4] {
                if horizontal {
                    [o0, p, o1, q]
                } else {
                    [p, o0, q, o1]
                }
            };
            rects = vec![span(a, c0 - t_in), span(c0, c1), span(c1 + t_in, b)];
            corridor = Some(1);
            for c in [c0 - t_in / 2.0, c1 + t_in / 2.0] {
                lines.push(Line {
                    vertical: !horizontal,
                    c,
                    s0: o0 - t_in / 2.0,
                    s1: o1 + t_in / 2.0,
                    t: t_in,
                });
            }
        }
    }
    let need = 2.0 * ms + t_in;
    while rects.len() < n {
        // Candidates: (rect, split across x?) pairs, weighted by area squared.
        let mut cands: Vec<(usize, f64)> = Vec::new();
        for (i, r) in rects.iter().enumerate() {
            if Some(i) == corridor {
                continue;
            }
            if r[2] - r[0] >= need || r[3] - r[1] >= need {
                cands.push((i, area(r) * area(r)));
            }
        }
        if cands.is_empty() {
            break;
        }
        let total: f64 = cands.iter().map(|c| c.1).sum();
        let mut pick = rng.random_range(0.0..total);
        let mut chosen = cands[0].0;
        for &(i, wgt) in &cands {
            if pick < wgt {
                chosen = i;
                break;
            }
            pick -= wgt;
        }
        let r = rects[chosen];
        let (rw, rh) = (r[2] - r[0], r[3] - r[1]);
        let can_x = rw >= need;
        let can_y = rh >= need;
        let cut_x = match (can_x, can_y) {
            (true, true) => (rw >= rh) == rng.random_bool(0.8),
            (true, false) => true,
            _ => false,
        };
        let (a, b) = if cut_x { (r[0], r[2]) } else { (r[1], r[3]) };
        let s = rng.random_range(a + ms + t_in / 2.0..=b - ms - t_in / 2.0);
        let (first, second, line) = if cut_x {
            (
                [r[0], r[1], s - t_in / 2.0, r[3]],
                [s + t_in / 2.0, r[1], r[2], r[3]],
                Line {
                    vertical: true,
                    c: s,
                    s0: r[1] - t_in / 2.0,
                    s1: r[3] + t_in / 2.0,
                    t: t_in,
                },
            )
        } else {
            (
                [r[0], r[1], r[2], s - t_in / 2.0],
                [r[0], s + t_in / 2.0, r[2], r[3]],
                Line {
                    vertical: false,
                    c: s,
                    s0: r[0] - t_in / 2.0,
                    s1: r[2] + t_in / 2.0,
                    t: t_in,
                },
            )
        };
        rects[chosen] = first;
        rects.push(second);
        lines.push(line);
    }
    Split {
        rects,
        corridor,
        lines,
    }
}

fn assign_types(split: &Split, rng: &mut ChaCha8Rng) -> Vec<RoomType> {
    let mut types = vec![RoomType::Bedroom; split.rects.len()];
    let mut order: Vec<usize> = (0..split.rects.len())
        .filter(|&i| Some(i) != split.corridor)
        .collect();
    if let Some(c) = split.corridor {
        types[c] = RoomType::Corridor;
    }
    order.sort_by(|&a, &b| area(&split.rects[b]).total_cmp(&area(&split.rects[a])));
    let n = order.len();
    match n {
        0 => {}
        1 => types[order[0]] = RoomType::LivingRoom,
        2 => {
            types[order[0]] = RoomType::LivingRoom;
            types[order[1]] = if rng.random_bool(0.7) {
                RoomType::Bedroom
            } else {
                RoomType::Kitchen
            };
        }
        _ => {
            types[order[0]] = RoomType::LivingRoom;
            types[order[1]] = RoomType::Bedroom;
            types[order[n - 1]] = RoomType::Bathroom;
            let mut bathrooms = 1;
            for (k, &i) in order.iter().enumerate().take(n - 1).skip(2) {
                types[i] = if k == 2 {
                    RoomType::Kitchen
                } else if area(&split.rects[i]) < 10.0 && bathrooms < 2 && rng.random_bool(0.4) {
                    bathrooms += 1;
                    RoomType::Bathroom
                } else {
                    match rng.random_range(0..4) {
                        0 | 1 => RoomType::Bedroom,
                        2 => RoomType::Office,
                        _ => RoomType::DiningRoom,
                    }
                };
            }
        }
    }
    types
}

/// A wall shared by two rooms, long enough for a door.
struct Adjacency {
    a: usize,
    b: usize,
    vertical: bool,
    c: f64,
    lo: f64,
    hi: f64,
}

fn adjacencies(rects: &[[f64; 4]], t_in: f64, min_len: f64) -> Vec<Adjacency> {
    let mut out = Vec::new();
    for i in 0..rects.len() {
        for j in i + 1..rects.len() {
            let (ri, rj) = (rects[i], rects[j]);
            // Vertical shared wall: i left of j or j left of i.
            for (l, r) in [(ri, rj), (rj, ri)] {
                if (l[2] + t_in - r[0]).abs() < EPS {
                    let lo = l[1].max(r[1]);
                    let hi = l[3].min(r[3]);
                    if hi - lo >= min_len {
                        out.push(Adjacency {
                            a: i,
                            b: j,
                            vertical: true,
                            c: l[2] + t_in / 2.0,
                            lo,
                            hi,
                        });
                    }
                }
                if (l[3] + t_in - r[1]).abs() < EPS {
                    let lo = l[0].max(r[0]);
                    let hi = l[2].min(r[2]);
                    if hi - lo >= min_len {
                        out.push(Adjacency {
                            a: i,
                            b: j,
                            vertical: false,
                            c: l[3] + t_in / 2.0,
                            lo,
                            hi,
                        });
                    }
                }
            }
        }
    }
    out
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// Doors joining all rooms, or `None` when the neighbour graph is disconnected.
fn make_doors(
    cfg: &SceneConfig,
    rng: &mut ChaCha8Rng,
    split: &Split,
    types: &[RoomType],
    t_in: f64,
) -> Option<Vec<DoorInfo>> {
    let n = split.rects.len();
    let adj = adjacencies(&split.rects, t_in, cfg.door_width_min_m + 2.0 * DOOR_MARGIN);
    // Priority: corridor edges first, then random, edges touching a bathroom last.
    let mut keyed: Vec<(f64, usize)> = adj
        .iter()
        .enumerate()
        .map(|(k, e)| {
            let corridor = Some(e.a) == split.corridor || Some(e.b) == split.corridor;
            let bath = types[e.a] == RoomType::Bathroom || types[e.b] == RoomType::Bathroom;
            let key = if corridor {
                rng.random_range(0.0..1.0)
            } else {
                1.0 + f64::from(u8::from(bath)) + rng.random_range(0.0..1.0)
            };
            (key, k)
        })
        .collect();
    keyed.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut parent: Vec<usize> = (0..n).collect();
    let mut chosen = vec![false; adj.len()];
    for &(key, k) in &keyed {
        let e = &adj[k];
        let (ra, rb) = (find(&mut parent, e.a), find(&mut parent, e.b));
        let corridor_edge = key < 1.0;
        if ra != rb {
            parent[ra] = rb;
            chosen[k] = true;
        } else if corridor_edge {
            let bath = types[e.a] == RoomType::Bathroom || types[e.b] == RoomType::Bathroom;
            chosen[k] = !bath || rng.random_bool(0.2);
        }
    }
    let root = find(&mut parent, 0);
    if (0..n).any(|i| find(&mut parent, i) != root) {
        return None;
    }
    for (k, e) in adj.iter().enumerate() {
        let bath = types[e.a] == RoomType::Bathroom || types[e.b] == RoomType::Bathroom;
        if !chosen[k] && !bath && rng.random_bool(cfg.extra_door_prob) {
            chosen[k] = true;
        }
    }
    let mut doors = Vec::new();
    for (k, e) in adj.iter().enumerate() {
        if !chosen[k] {
            continue;
        }
        let room = e.hi - e.lo - 2.0 * DOOR_MARGIN;
        let w = rng
            .random_range(cfg.door_width_min_m..=cfg.door_width_max_m)
            .min(room);
        let lo = e.lo + DOOR_MARGIN + w / 2.0;
        let hi = e.hi - DOOR_MARGIN - w / 2.0;
        let s = if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            (lo + hi) / 2.0
        };
        let center = if e.vertical { [e.c, s] } else { [s, e.c] };
        doors.push(DoorInfo {
            door: Door {
                center,
                width: w,
                vertical: e.vertical,
            },
            rooms: [e.a, e.b],
        });
    }
    Some(doors)
}

fn finish_plan(
    cfg: &SceneConfig,
    w: f64,
    h: f64,
    split: Split,
    types: Vec<RoomType>,
    doors: Vec<DoorInfo>,
) -> Plan {
    // Rooms in reading order (top to bottom, left to right); doors follow the renumbering.
    let mut order: Vec<usize> = (0..split.rects.len()).collect();
    order.sort_by(|&a, &b| {
        let (ra, rb) = (split.rects[a], split.rects[b]);
        ra[1].total_cmp(&rb[1]).then(ra[0].total_cmp(&rb[0]))
    });
    let mut new_index = vec![0; order.len()];
    for (new, &old) in order.iter().enumerate() {
        new_index[old] = new;
    }
    let rooms: Vec<Room> = order
        .iter()
        .enumerate()
        .map(|(new, &old)| Room {
            index: new,
            kind: types[old],
            bounds: split.rects[old],
        })
        .collect();
    let doors: Vec<DoorInfo> = doors
        .into_iter()
        .map(|mut d| {
            d.rooms = [new_index[d.rooms[0]], new_index[d.rooms[1]]];
            d
        })
        .collect();
    let mut walls = Vec::new();
    for line in &split.lines {
        let mut cuts: Vec<(f64, f64)> = doors
            .iter()
            .filter(|d| {
                let c = if line.vertical {
                    d.door.center[0]
                } else {
                    d.door.center[1]
                };
                d.door.vertical == line.vertical && (c - line.c).abs() < EPS
            })
            .map(|d| {
                let s = if line.vertical {
                    d.door.center[1]
                } else {
                    d.door.center[0]
                };
                (s - d.door.width / 2.0, s + d.door.width / 2.0)
            })
            .filter(|&(a, b)| a >= line.s0 - EPS && b <= line.s1 + EPS)
            .collect();
        cuts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut start = line.s0;
        let mut push = |s0: f64, s1: f64| {
            if s1 - s0 > EPS {
                let (a, b) = if line.vertical {
                    ([line.c, s0], [line.c, s1])
                } else {
                    ([s0, line.c], [s1, line.c])
                };
                walls.push(Wall {
                    a,
                    b,
                    thickness: line.t,
                    height: cfg.wall_height_m,
                });
            }
        };
        for (a, b) in cuts {
            push(start, a);
            start = start.max(b);
        }
        push(start, line.s1);
    }
    Plan {
        width: w,
        height: h,
        rooms,
        walls,
        doors,
    }
}

// ---------------------------------------------------------------------------------------------
// Geometry of footprints.

fn rot(yaw: f64, p: P) -> P {
    let (s, c) = yaw.sin_cos();
    [c * p[0] - s * p[1], s * p[0] + c * p[1]]
}

/// Convex polygon of a footprint grown by `grow` (boxes: larger half sizes; ellipses: larger
/// semi-axes, circumscribed 24-gon).
fn polygon(center: P, half: [f64; 2], yaw: f64, shape: Shape, grow: f64) -> Vec<P> {
    let hx = half[0] + grow;
    let hy = half[1] + grow;
    let local: Vec<P> = match shape {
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

fn rect_poly(r: [f64; 4]) -> Vec<P> {
    vec![[r[0], r[1]], [r[2], r[1]], [r[2], r[3]], [r[0], r[3]]]
}

fn project(poly: &[P], axis: P) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for p in poly {
        let d = p[0] * axis[0] + p[1] * axis[1];
        lo = lo.min(d);
        hi = hi.max(d);
    }
    (lo, hi)
}

/// Whether two convex polygons are separated by at least `gap` along one of their edge normals
/// (which implies a Euclidean gap of at least `gap`).
fn separated(a: &[P], b: &[P], gap: f64) -> bool {
    for poly in [a, b] {
        for i in 0..poly.len() {
            let p = poly[i];
            let q = poly[(i + 1) % poly.len()];
            let (ex, ey) = (q[0] - p[0], q[1] - p[1]);
            let len = ex.hypot(ey);
            if len <= 0.0 {
                continue;
            }
            let axis = [-ey / len, ex / len];
            let (a0, a1) = project(a, axis);
            let (b0, b1) = project(b, axis);
            if a1 + gap <= b0 + 1e-9 || b1 + gap <= a0 + 1e-9 {
                return true;
            }
        }
    }
    false
}

fn in_convex(poly: &[P], p: P) -> bool {
    let mut sign = 0.0f64;
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        let cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
        if cross.abs() < 1e-12 {
            continue;
        }
        if sign == 0.0 {
            sign = cross.signum();
        } else if cross.signum() != sign {
            return false;
        }
    }
    true
}

// ---------------------------------------------------------------------------------------------
// Furniture placement.

/// Gap between a piece and the wall it stands against.
const WALL_GAP: f64 = 0.03;
/// Gap between pieces of one group (a table and its chairs, a bed and its nightstands).
const GROUP_GAP: f64 = 0.03;
/// Cell size of the free-path grid.
const GRID_RES: f64 = 0.1;
/// Share of a room's grid that must stay reachable from its doors.
const MIN_REACH_FRAC: f64 = 0.15;

/// A piece of furniture before it is placed.
#[derive(Debug, Clone)]
struct Item {
    label: u16,
    half: [f64; 2],
    height: f64,
    shape: Shape,
    color: [u8; 3],
    details: Vec<Detail>,
}

impl Item {
    fn new(label: u16, half: [f64; 2], height: f64, shape: Shape, color: [u8; 3]) -> Self {
        Self {
            label,
            half,
            height,
            shape,
            color,
            details: Vec::new(),
        }
    }

    fn detail(
        mut self,
        center: P,
        half: [f64; 2],
        shape: Shape,
        color: [u8; 3],
        height: f64,
    ) -> Self {
        self.details.push(Detail {
            center,
            half,
            shape,
            color,
            height,
        });
        self
    }

    fn small(&self) -> bool {
        matches!(self.label, label::PLANT | label::OBJECTS | label::CUSHION)
    }
}

struct Placed {
    poly: Vec<P>,
    group: usize,
    clearance: f64,
    cells: Vec<usize>,
}

/// The free-path grid of a room: a cell is blocked while some obstacle (inflated by half the
/// path width) or the wall band covers its centre.
struct Grid {
    x0: f64,
    y0: f64,
    nx: usize,
    ny: usize,
    blocked: Vec<u16>,
    seeds: Vec<usize>,
}

impl Grid {
    fn new(b: [f64; 4], radius: f64) -> Self {
        let nx = (((b[2] - b[0]) / GRID_RES).ceil() as usize).max(1);
        let ny = (((b[3] - b[1]) / GRID_RES).ceil() as usize).max(1);
        let mut blocked = vec![0u16; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let x = b[0] + (i as f64 + 0.5) * GRID_RES;
                let y = b[1] + (j as f64 + 0.5) * GRID_RES;
                let d = (x - b[0]).min(b[2] - x).min(y - b[1]).min(b[3] - y);
                if d < radius {
                    blocked[j * nx + i] = 1;
                }
            }
        }
        Self {
            x0: b[0],
            y0: b[1],
            nx,
            ny,
            blocked,
            seeds: Vec::new(),
        }
    }

    fn cell_of(&self, p: P) -> usize {
        let i = (((p[0] - self.x0) / GRID_RES).floor().max(0.0) as usize).min(self.nx - 1);
        let j = (((p[1] - self.y0) / GRID_RES).floor().max(0.0) as usize).min(self.ny - 1);
        j * self.nx + i
    }

    fn cells_in(&self, poly: &[P]) -> Vec<usize> {
        let (mut lx, mut ly, mut hx, mut hy) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        for p in poly {
            lx = lx.min(p[0]);
            ly = ly.min(p[1]);
            hx = hx.max(p[0]);
            hy = hy.max(p[1]);
        }
        let i0 = ((lx - self.x0) / GRID_RES - 0.5).floor().max(0.0) as usize;
        let j0 = ((ly - self.y0) / GRID_RES - 0.5).floor().max(0.0) as usize;
        let i1 = (((hx - self.x0) / GRID_RES).ceil().max(0.0) as usize).min(self.nx);
        let j1 = (((hy - self.y0) / GRID_RES).ceil().max(0.0) as usize).min(self.ny);
        let mut out = Vec::new();
        for j in j0..j1 {
            for i in i0..i1 {
                let p = [
                    self.x0 + (i as f64 + 0.5) * GRID_RES,
                    self.y0 + (j as f64 + 0.5) * GRID_RES,
                ];
                if in_convex(poly, p) {
                    out.push(j * self.nx + i);
                }
            }
        }
        out
    }

    /// Whether all seeds are free, mutually reachable and reach enough of the room.
    fn connected(&self) -> bool {
        let Some(&start) = self.seeds.first() else {
            return true;
        };
        if self.seeds.iter().any(|&s| self.blocked[s] > 0) {
            return false;
        }
        let mut seen = vec![false; self.blocked.len()];
        let mut stack = vec![start];
        seen[start] = true;
        let mut count = 0usize;
        while let Some(c) = stack.pop() {
            count += 1;
            let (i, j) = (c % self.nx, c / self.nx);
            let mut visit = |n: usize| {
                if !seen[n] && self.blocked[n] == 0 {
                    seen[n] = true;
                    stack.push(n);
                }
            };
            if i > 0 {
                visit(c - 1);
            }
            if i + 1 < self.nx {
                visit(c + 1);
            }
            if j > 0 {
                visit(c - self.nx);
            }
            if j + 1 < self.ny {
                visit(c + self.nx);
            }
        }
        self.seeds.iter().all(|&s| seen[s])
            && count as f64 >= MIN_REACH_FRAC * self.blocked.len() as f64
    }
}

/// Places the furniture of one room.
struct Placer<'a> {
    cfg: &'a SceneConfig,
    index: usize,
    kind: RoomType,
    b: [f64; 4],
    keepout: Vec<Vec<P>>,
    placed: Vec<Placed>,
    objects: Vec<Object>,
    grid: Grid,
    next_group: usize,
}

impl<'a> Placer<'a> {
    fn new(cfg: &'a SceneConfig, room: &Room, doors: &[&DoorInfo]) -> Self {
        let b = room.bounds;
        let radius = cfg.path_width_m / 2.0;
        let mut grid = Grid::new(b, radius);
        let mut keepout = Vec::new();
        let depth = cfg.door_clear_m;
        let seed_depth = (radius + 0.1).min(depth * 0.5).max(GRID_RES);
        for d in doors {
            let half = d.door.width / 2.0 + DOOR_ZONE_EXTRA;
            let [cx, cy] = d.door.center;
            let (zone, seed) = if d.door.vertical {
                if cx < b[0] {
                    // Door in the west wall.
                    (
                        [b[0], cy - half, b[0] + depth, cy + half],
                        [b[0] + seed_depth, cy],
                    )
                } else {
                    (
                        [b[2] - depth, cy - half, b[2], cy + half],
                        [b[2] - seed_depth, cy],
                    )
                }
            } else if cy < b[1] {
                (
                    [cx - half, b[1], cx + half, b[1] + depth],
                    [cx, b[1] + seed_depth],
                )
            } else {
                (
                    [cx - half, b[3] - depth, cx + half, b[3]],
                    [cx, b[3] - seed_depth],
                )
            };
            keepout.push(rect_poly(zone));
            let cell = grid.cell_of(seed);
            grid.seeds.push(cell);
        }
        if doors.is_empty() {
            // A door-less room keeps its centre clear and reachable instead.
            let c = [(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0];
            keepout.push(rect_poly([c[0] - 0.4, c[1] - 0.4, c[0] + 0.4, c[1] + 0.4]));
            let cell = grid.cell_of(c);
            grid.seeds.push(cell);
        }
        Self {
            cfg,
            index: room.index,
            kind: room.kind,
            b,
            keepout,
            placed: Vec::new(),
            objects: Vec::new(),
            grid,
            next_group: 0,
        }
    }

    fn width(&self) -> f64 {
        self.b[2] - self.b[0]
    }

    fn depth(&self) -> f64 {
        self.b[3] - self.b[1]
    }

    fn area(&self) -> f64 {
        self.width() * self.depth()
    }

    fn new_group(&mut self) -> usize {
        self.next_group += 1;
        self.next_group
    }

    /// Places `item` at `center` / `yaw` if it fits; returns its object index.
    fn try_place(
        &mut self,
        item: &Item,
        center: P,
        yaw: f64,
        group: Option<usize>,
    ) -> Option<usize> {
        let poly = polygon(center, item.half, yaw, item.shape, 0.0);
        let b = self.b;
        let m = WALL_GAP * 0.5;
        if poly
            .iter()
            .any(|p| p[0] < b[0] + m || p[0] > b[2] - m || p[1] < b[1] + m || p[1] > b[3] - m)
        {
            return None;
        }
        if self.keepout.iter().any(|k| !separated(&poly, k, 0.0)) {
            return None;
        }
        let clearance = if item.small() {
            self.cfg.clearance_m * 0.5
        } else {
            self.cfg.clearance_m
        };
        let group = group.unwrap_or_else(|| self.new_group());
        for p in &self.placed {
            let gap = if p.group == group {
                GROUP_GAP
            } else {
                clearance.min(p.clearance)
            };
            if !separated(&poly, &p.poly, gap) {
                return None;
            }
        }
        let grown = polygon(
            center,
            item.half,
            yaw,
            item.shape,
            self.cfg.path_width_m / 2.0,
        );
        let cells = self.grid.cells_in(&grown);
        for &c in &cells {
            self.grid.blocked[c] += 1;
        }
        if !self.grid.connected() {
            for &c in &cells {
                self.grid.blocked[c] -= 1;
            }
            return None;
        }
        self.placed.push(Placed {
            poly,
            group,
            clearance,
            cells,
        });
        self.objects.push(Object {
            label: item.label,
            category: category_name(item.label).to_string(),
            center,
            half: item.half,
            yaw: wrap_angle(yaw),
            height: item.height,
            shape: item.shape,
            color: item.color,
            room: self.index,
            details: item.details.clone(),
        });
        Some(self.objects.len() - 1)
    }

    /// Removes the objects placed after the first `n`.
    fn truncate(&mut self, n: usize) {
        while self.objects.len() > n {
            self.objects.pop();
            if let Some(p) = self.placed.pop() {
                for c in p.cells {
                    self.grid.blocked[c] -= 1;
                }
            }
        }
    }

    fn group_of(&self, obj: usize) -> Option<usize> {
        self.placed.get(obj).map(|p| p.group)
    }

    /// Along-wall extent of side `side` (0 north `y0`, 1 east `x1`, 2 south `y1`, 3 west `x0`).
    fn span(&self, side: usize) -> (f64, f64) {
        if side % 2 == 0 {
            (self.b[0], self.b[2])
        } else {
            (self.b[1], self.b[3])
        }
    }

    /// Centre and yaw of a piece of half depth `hd` with its back to wall `side`, at `s` along it.
    fn wall_pose(&self, side: usize, s: f64, hd: f64) -> (P, f64) {
        let b = self.b;
        let d = WALL_GAP + hd;
        match side {
            0 => ([s, b[1] + d], 0.0),
            1 => ([b[2] - d, s], FRAC_PI_2),
            2 => ([s, b[3] - d], PI),
            _ => ([b[0] + d, s], -FRAC_PI_2),
        }
    }

    /// Sides ordered longest first (ties broken at random).
    fn sides_by_length(&self, rng: &mut ChaCha8Rng) -> Vec<usize> {
        let mut sides: Vec<(f64, usize)> = (0..4)
            .map(|s| {
                let (a, b) = self.span(s);
                (b - a + rng.random_range(0.0..0.5), s)
            })
            .collect();
        sides.sort_by(|a, b| b.0.total_cmp(&a.0));
        sides.into_iter().map(|s| s.1).collect()
    }

    /// Tries `attempts` random spots along the walls `sides` (at a corner when `corner`).
    fn try_wall(
        &mut self,
        rng: &mut ChaCha8Rng,
        item: &Item,
        sides: &[usize],
        corner: bool,
        group: Option<usize>,
        attempts: usize,
    ) -> Option<usize> {
        if sides.is_empty() {
            return None;
        }
        for _ in 0..attempts {
            let side = sides[rng.random_range(0..sides.len())];
            let (a, b) = self.span(side);
            let lo = a + WALL_GAP + item.half[0];
            let hi = b - WALL_GAP - item.half[0];
            if hi < lo {
                continue;
            }
            let s = if corner {
                if rng.random_bool(0.5) { lo } else { hi }
            } else {
                rng.random_range(lo..=hi)
            };
            let (c, yaw) = self.wall_pose(side, s, item.half[1]);
            if let Some(i) = self.try_place(item, c, yaw, group) {
                return Some(i);
            }
        }
        None
    }

    /// Tries random spots anywhere in the room, with a random yaw when `rotate`, else an axis yaw.
    fn try_free(
        &mut self,
        rng: &mut ChaCha8Rng,
        item: &Item,
        rotate: bool,
        attempts: usize,
    ) -> Option<usize> {
        let r = item.half[0].max(item.half[1]);
        for _ in 0..attempts {
            let (x0, x1) = (self.b[0] + r, self.b[2] - r);
            let (y0, y1) = (self.b[1] + r, self.b[3] - r);
            if x1 <= x0 || y1 <= y0 {
                return None;
            }
            let c = [rng.random_range(x0..x1), rng.random_range(y0..y1)];
            let yaw = if rotate {
                rng.random_range(-PI..PI)
            } else {
                f64::from(rng.random_range(0u8..4)) * FRAC_PI_2
            };
            if let Some(i) = self.try_place(item, c, yaw, None) {
                return Some(i);
            }
        }
        None
    }

    /// Number of optional pieces: `lo..=hi` scaled by the furniture density.
    fn count(&self, rng: &mut ChaCha8Rng, lo: usize, hi: usize) -> usize {
        let n = rng.random_range(lo..=hi) as f64 * self.cfg.furniture_density;
        let whole = n.floor();
        whole as usize + usize::from(rng.random_bool((n - whole).clamp(0.0, 1.0)))
    }

    /// Whether an optional piece of probability `p` (scaled by the density) is wanted.
    fn chance(&self, rng: &mut ChaCha8Rng, p: f64) -> bool {
        rng.random_bool((p * self.cfg.furniture_density).clamp(0.0, 1.0))
    }

    /// A table with chairs around it (at least `min_chairs`, else nothing); returns the table.
    fn try_table_group(
        &mut self,
        rng: &mut ChaCha8Rng,
        table: &Item,
        n_chairs: usize,
        min_chairs: usize,
        near_center: bool,
        attempts: usize,
    ) -> Option<usize> {
        let chair = chair_item(rng, false);
        let reach = table.half[0].max(table.half[1]) + 0.15 + 2.0 * chair.half[1];
        for _ in 0..attempts {
            let b = self.b;
            let (x0, x1) = (b[0] + reach, b[2] - reach);
            let (y0, y1) = (b[1] + reach, b[3] - reach);
            if x1 <= x0 || y1 <= y0 {
                return None;
            }
            let c = if near_center {
                let cx = (x0 + x1) / 2.0;
                let cy = (y0 + y1) / 2.0;
                let jx = (x1 - x0) * 0.25;
                let jy = (y1 - y0) * 0.25;
                [
                    cx + rng.random_range(-jx..=jx),
                    cy + rng.random_range(-jy..=jy),
                ]
            } else {
                [rng.random_range(x0..x1), rng.random_range(y0..y1)]
            };
            let yaw = if table.shape == Shape::Ellipse {
                rng.random_range(0.0..PI)
            } else {
                let along = if self.width() >= self.depth() {
                    0.0
                } else {
                    FRAC_PI_2
                };
                let base = if rng.random_bool(0.8) {
                    along
                } else {
                    along + FRAC_PI_2
                };
                if rng.random_bool(0.15) {
                    base + rng.random_range(-0.35..0.35)
                } else {
                    base
                }
            };
            let mark = self.objects.len();
            let Some(ti) = self.try_place(table, c, yaw, None) else {
                continue;
            };
            let group = self.group_of(ti);
            let mut placed = 0;
            for (local, chair_yaw) in chair_slots(table, &chair, n_chairs, rng) {
                if placed >= n_chairs {
                    break;
                }
                let off = rot(yaw, local);
                let jitter = if rng.random_bool(0.3) {
                    rng.random_range(-0.08..0.08)
                } else {
                    0.0
                };
                let pc = [c[0] + off[0], c[1] + off[1]];
                if self
                    .try_place(&chair, pc, yaw + chair_yaw + jitter, group)
                    .is_some()
                {
                    placed += 1;
                }
            }
            if placed >= min_chairs {
                return Some(ti);
            }
            self.truncate(mark);
        }
        None
    }

    /// A desk against a wall with a chair facing it.
    fn try_desk(&mut self, rng: &mut ChaCha8Rng, attempts: usize) -> Option<usize> {
        let desk = desk_item(rng);
        let chair = chair_item(rng, true);
        let sides = self.sides_by_length(rng);
        for _ in 0..attempts {
            let mark = self.objects.len();
            let Some(di) = self.try_wall(rng, &desk, &sides, false, None, 1) else {
                continue;
            };
            let d = &self.objects[di];
            let (dc, dyaw) = (d.center, d.yaw);
            let f = rot(
                dyaw,
                [
                    0.0,
                    desk.half[1] + rng.random_range(0.06..0.2) + chair.half[1],
                ],
            );
            let group = self.group_of(di);
            let yaw = dyaw + PI + rng.random_range(-0.25..0.25);
            if self
                .try_place(&chair, [dc[0] + f[0], dc[1] + f[1]], yaw, group)
                .is_some()
            {
                return Some(di);
            }
            self.truncate(mark);
        }
        None
    }
}

fn wrap_angle(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    } else if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

/// Chair positions (table frame) and yaws (relative to the table) around `table`, in the order
/// they are filled.
fn chair_slots(table: &Item, chair: &Item, n: usize, rng: &mut ChaCha8Rng) -> Vec<(P, f64)> {
    let gap = rng.random_range(0.06..0.14);
    let d = chair.half[1] + gap;
    let mut slots = Vec::new();
    match table.shape {
        Shape::Ellipse => {
            let r = table.half[0].max(table.half[1]) + d;
            let k = n.max(1);
            let t0 = rng.random_range(0.0..2.0 * PI);
            for i in 0..k {
                let t = t0 + 2.0 * PI * i as f64 / k as f64;
                slots.push(([r * t.cos(), r * t.sin()], t + FRAC_PI_2));
            }
        }
        Shape::Box => {
            let (hx, hy) = (table.half[0], table.half[1]);
            let per_side = ((2.0 * hx / 0.62).floor() as usize).clamp(1, 3);
            let ends = n > 2 * per_side;
            let step = 2.0 * hx / per_side as f64;
            for i in 0..per_side {
                let x = -hx + (i as f64 + 0.5) * step;
                // Chair on the table's +y side faces -y (yaw + pi); on the -y side faces +y.
                slots.push(([x, hy + d], PI));
                slots.push(([x, -(hy + d)], 0.0));
            }
            if ends {
                slots.push(([hx + d, 0.0], FRAC_PI_2));
                slots.push(([-(hx + d), 0.0], -FRAC_PI_2));
            }
        }
    }
    slots
}

// ---------------------------------------------------------------------------------------------
// Colours.

const WOOD: &[[u8; 3]] = &[
    [150, 100, 55],
    [120, 78, 45],
    [175, 130, 85],
    [95, 62, 38],
    [200, 160, 115],
    [140, 110, 80],
];
const NEUTRAL: &[[u8; 3]] = &[
    [205, 195, 178],
    [170, 168, 165],
    [125, 125, 130],
    [215, 205, 190],
    [95, 98, 105],
    [160, 145, 125],
];
const WHITE: &[[u8; 3]] = &[[238, 236, 230], [225, 225, 220], [210, 212, 215]];
const DARK: &[[u8; 3]] = &[[45, 45, 50], [70, 70, 75], [30, 30, 35]];
const GREEN: &[[u8; 3]] = &[[70, 120, 55], [95, 140, 70], [55, 95, 45], [120, 150, 80]];
const FABRIC: &[[u8; 3]] = &[
    [150, 60, 55],
    [60, 80, 130],
    [120, 140, 110],
    [180, 150, 90],
    [100, 70, 110],
];
const CARDBOARD: &[[u8; 3]] = &[[190, 150, 100], [170, 130, 85]];
const METAL: &[[u8; 3]] = &[[160, 162, 165], [190, 192, 195]];
const TILE: &[[u8; 3]] = &[
    [200, 200, 198],
    [225, 215, 195],
    [235, 235, 235],
    [170, 100, 75],
    [150, 160, 170],
];
const WALL_COLORS: &[[u8; 3]] = &[
    [240, 238, 230],
    [230, 225, 215],
    [220, 222, 225],
    [235, 228, 210],
    [215, 220, 210],
];

/// A colour from the union of `palettes`, jittered by up to ±14 per channel.
fn color(rng: &mut ChaCha8Rng, palettes: &[&[[u8; 3]]]) -> [u8; 3] {
    let total: usize = palettes.iter().map(|p| p.len()).sum();
    let mut k = rng.random_range(0..total.max(1));
    let mut base = [128, 128, 128];
    for p in palettes {
        if k < p.len() {
            base = p[k];
            break;
        }
        k -= p.len();
    }
    let shift: i16 = rng.random_range(-6..=6);
    base.map(|c| (i16::from(c) + shift + rng.random_range(-8i16..=8)).clamp(0, 255) as u8)
}

/// A darker or lighter variant of `c` (details).
fn shade(c: [u8; 3], f: f64) -> [u8; 3] {
    c.map(|v| (f64::from(v) * f).clamp(0.0, 255.0) as u8)
}

// ---------------------------------------------------------------------------------------------
// Furniture items (half sizes and heights in metres).

fn chair_item(rng: &mut ChaCha8Rng, desk: bool) -> Item {
    let hx = rng.random_range(0.21..0.26);
    let hy = rng.random_range(0.21..0.26);
    let c = color(rng, &[WOOD, DARK, NEUTRAL, FABRIC]);
    let h = if desk {
        rng.random_range(0.85..1.1)
    } else {
        rng.random_range(0.8..0.98)
    };
    // The backrest: a strip along the back edge.
    Item::new(label::CHAIR, [hx, hy], h, Shape::Box, c).detail(
        [0.0, -hy + 0.04],
        [hx - 0.01, 0.035],
        Shape::Box,
        shade(c, 0.75),
        0.0,
    )
}

fn armchair_item(rng: &mut ChaCha8Rng) -> Item {
    let hx = rng.random_range(0.36..0.45);
    let hy = rng.random_range(0.36..0.44);
    let c = color(rng, &[NEUTRAL, FABRIC, GREEN]);
    Item::new(
        label::CHAIR,
        [hx, hy],
        rng.random_range(0.8..0.95),
        Shape::Box,
        c,
    )
    .detail(
        [0.0, -hy + 0.09],
        [hx - 0.02, 0.08],
        Shape::Box,
        shade(c, 0.8),
        0.0,
    )
    .detail(
        [0.0, 0.06],
        [hx - 0.12, hy - 0.16],
        Shape::Box,
        shade(c, 1.1),
        0.0,
    )
}

fn dining_table_item(rng: &mut ChaCha8Rng, round: bool, big: bool) -> Item {
    let c = color(rng, &[WOOD, WHITE, DARK]);
    let h = rng.random_range(0.72..0.78);
    let item = if round {
        let r = if big {
            rng.random_range(0.5..0.65)
        } else {
            rng.random_range(0.4..0.52)
        };
        Item::new(label::TABLE, [r, r], h, Shape::Ellipse, c)
    } else if big {
        Item::new(
            label::TABLE,
            [rng.random_range(0.7..1.05), rng.random_range(0.42..0.52)],
            h,
            Shape::Box,
            c,
        )
    } else {
        Item::new(
            label::TABLE,
            [rng.random_range(0.45..0.7), rng.random_range(0.35..0.45)],
            h,
            Shape::Box,
            c,
        )
    };
    if rng.random_bool(0.4) {
        // A bowl or vase in the middle.
        let bc = color(rng, &[WHITE, FABRIC, GREEN]);
        item.detail([0.0, 0.0], [0.12, 0.12], Shape::Ellipse, bc, 0.1)
    } else {
        item
    }
}

fn coffee_table_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE, DARK]);
    let h = rng.random_range(0.38..0.5);
    if rng.random_bool(0.25) {
        let r = rng.random_range(0.3..0.45);
        Item::new(label::TABLE, [r, r], h, Shape::Ellipse, c)
    } else {
        Item::new(
            label::TABLE,
            [rng.random_range(0.4..0.65), rng.random_range(0.25..0.35)],
            h,
            Shape::Box,
            c,
        )
    }
}

fn desk_item(rng: &mut ChaCha8Rng) -> Item {
    let hx = rng.random_range(0.55..0.8);
    let hy = rng.random_range(0.28..0.38);
    let c = color(rng, &[WOOD, WHITE, DARK]);
    let screen = color(rng, &[DARK]);
    Item::new(
        label::TABLE,
        [hx, hy],
        rng.random_range(0.72..0.77),
        Shape::Box,
        c,
    )
    // Monitor at the back, keyboard in front of it.
    .detail([0.0, -hy + 0.08], [0.25, 0.03], Shape::Box, screen, 0.35)
    .detail(
        [0.0, 0.02],
        [0.2, 0.07],
        Shape::Box,
        shade(screen, 1.5),
        0.02,
    )
}

fn sofa_item(rng: &mut ChaCha8Rng) -> Item {
    let hx = rng.random_range(0.8..1.2);
    let hy = rng.random_range(0.4..0.48);
    let c = color(rng, &[NEUTRAL, FABRIC, GREEN]);
    let cushion = if rng.random_bool(0.6) {
        shade(c, 1.1)
    } else {
        color(rng, &[NEUTRAL, FABRIC])
    };
    let h = rng.random_range(0.75..0.95);
    // Back cushions along the back, seat cushions between the arms.
    let mut item = Item::new(label::SOFA, [hx, hy], h, Shape::Box, c).detail(
        [0.0, -hy + 0.11],
        [hx - 0.16, 0.09],
        Shape::Box,
        shade(cushion, 0.9),
        0.0,
    );
    let n = if hx > 1.0 { 3 } else { 2 };
    let inner = 2.0 * hx - 0.32;
    let w = inner / n as f64;
    for k in 0..n {
        let x = -hx + 0.16 + (k as f64 + 0.5) * w;
        item = item.detail(
            [x, 0.085],
            [w / 2.0 - 0.015, (2.0 * hy - 0.23) / 2.0],
            Shape::Box,
            cushion,
            0.02,
        );
    }
    if rng.random_bool(0.5) {
        // Throw pillows in the corners.
        let pc = color(rng, &[FABRIC, WHITE, NEUTRAL]);
        for sx in [-1.0, 1.0] {
            item = item.detail(
                [sx * (hx - 0.3), -hy + 0.28],
                [0.14, 0.08],
                Shape::Box,
                pc,
                0.12,
            );
        }
    }
    item
}

fn bed_item(rng: &mut ChaCha8Rng, double: bool) -> Item {
    let hx = if double {
        rng.random_range(0.7..0.9)
    } else {
        rng.random_range(0.45..0.52)
    };
    let hy = rng.random_range(0.98..1.06);
    let frame = color(rng, &[WOOD, NEUTRAL, WHITE]);
    let blanket = color(rng, &[NEUTRAL, FABRIC, WHITE]);
    let pillow = color(rng, &[WHITE, NEUTRAL]);
    let h = rng.random_range(0.45..0.65);
    let fold = rng.random_range(0.42..0.55);
    let mut item = Item::new(label::BED, [hx, hy], h, Shape::Box, frame).detail(
        [0.0, (-hy + fold + hy - 0.04) / 2.0],
        [hx - 0.03, (2.0 * hy - fold - 0.04) / 2.0],
        Shape::Box,
        blanket,
        0.04,
    );
    let py = -hy + 0.05 + 0.16;
    if double {
        let pw = (hx / 2.0 - 0.04).min(0.35);
        for sx in [-1.0, 1.0] {
            item = item.detail([sx * hx / 2.0, py], [pw, 0.16], Shape::Box, pillow, 0.12);
        }
    } else {
        item = item.detail([0.0, py], [hx - 0.08, 0.16], Shape::Box, pillow, 0.12);
    }
    item
}

fn nightstand_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE]);
    Item::new(
        label::CHEST_OF_DRAWERS,
        [rng.random_range(0.2..0.28), rng.random_range(0.18..0.22)],
        rng.random_range(0.45..0.65),
        Shape::Box,
        c,
    )
}

fn dresser_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE]);
    Item::new(
        label::CHEST_OF_DRAWERS,
        [rng.random_range(0.4..0.6), rng.random_range(0.22..0.28)],
        rng.random_range(0.8..1.1),
        Shape::Box,
        c,
    )
}

fn wardrobe_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE, NEUTRAL]);
    Item::new(
        label::CABINET,
        [rng.random_range(0.45..1.0), rng.random_range(0.28..0.32)],
        rng.random_range(1.9..2.2),
        Shape::Box,
        c,
    )
}

fn sideboard_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE, NEUTRAL]);
    Item::new(
        label::CABINET,
        [rng.random_range(0.5..0.95), rng.random_range(0.2..0.25)],
        rng.random_range(0.5..0.9),
        Shape::Box,
        c,
    )
}

fn small_cabinet_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE, NEUTRAL]);
    Item::new(
        label::CABINET,
        [rng.random_range(0.25..0.45), rng.random_range(0.18..0.3)],
        rng.random_range(0.7..1.9),
        Shape::Box,
        c,
    )
}

fn shelving_item(rng: &mut ChaCha8Rng, shallow: bool) -> Item {
    let c = color(rng, &[WOOD, WHITE, DARK]);
    let hy = if shallow {
        rng.random_range(0.13..0.16)
    } else {
        rng.random_range(0.15..0.2)
    };
    Item::new(
        label::SHELVING,
        [rng.random_range(0.4..0.9), hy],
        rng.random_range(1.0..2.1),
        Shape::Box,
        c,
    )
}

fn plant_item(rng: &mut ChaCha8Rng, small: bool) -> Item {
    let r = if small {
        rng.random_range(0.15..0.22)
    } else {
        rng.random_range(0.18..0.35)
    };
    let c = color(rng, &[GREEN]);
    let h = rng.random_range(0.4..1.6);
    let mut item = Item::new(label::PLANT, [r, r], h, Shape::Ellipse, c);
    for _ in 0..rng.random_range(2..4) {
        let a = rng.random_range(0.0..2.0 * PI);
        let d = r * 0.35;
        let lr = r * rng.random_range(0.35..0.5);
        let lc = shade(c, rng.random_range(0.75..1.25));
        item = item.detail(
            [d * a.cos(), d * a.sin()],
            [lr, lr],
            Shape::Ellipse,
            lc,
            0.0,
        );
    }
    item
}

fn tv_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[DARK, METAL]);
    Item::new(
        label::TV_MONITOR,
        [rng.random_range(0.45..0.8), rng.random_range(0.04..0.07)],
        rng.random_range(0.6..1.2),
        Shape::Box,
        c,
    )
}

fn counter_item(rng: &mut ChaCha8Rng, hx: f64, hy: f64, c: [u8; 3], sink: bool) -> Item {
    let mut item = Item::new(
        label::COUNTER,
        [hx, hy],
        rng.random_range(0.86..0.92),
        Shape::Box,
        c,
    );
    if sink && hx > 0.5 {
        let x = rng.random_range(-hx + 0.4..=hx - 0.4);
        item = item.detail([x, 0.0], [0.25, 0.2], Shape::Box, color(rng, &[METAL]), 0.0);
        if hx > 1.1 {
            let x2 = if x > 0.0 { x - 0.75 } else { x + 0.75 };
            item = item.detail(
                [x2, 0.0],
                [0.3, 0.25],
                Shape::Box,
                color(rng, &[DARK]),
                0.01,
            );
        }
    }
    item
}

fn stool_item(rng: &mut ChaCha8Rng, bar: bool) -> Item {
    let r = rng.random_range(0.16..0.2);
    let c = color(rng, &[WOOD, DARK, METAL]);
    let h = if bar {
        rng.random_range(0.62..0.75)
    } else {
        rng.random_range(0.42..0.5)
    };
    Item::new(label::STOOL, [r, r], h, Shape::Ellipse, c).detail(
        [0.0, 0.0],
        [r * 0.8, r * 0.8],
        Shape::Ellipse,
        shade(c, 1.15),
        0.0,
    )
}

fn box_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[CARDBOARD, WHITE, FABRIC, NEUTRAL]);
    let hx = rng.random_range(0.15..0.35);
    let hy = rng.random_range(0.15..0.3);
    let item = Item::new(
        label::OBJECTS,
        [hx, hy],
        rng.random_range(0.2..0.6),
        Shape::Box,
        c,
    );
    if rng.random_bool(0.5) {
        item.detail([0.0, 0.0], [hx, 0.03], Shape::Box, shade(c, 0.8), 0.0)
    } else {
        item
    }
}

fn floor_cushion_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[FABRIC, NEUTRAL, GREEN]);
    let h = rng.random_range(0.25..0.35);
    let shape = if rng.random_bool(0.3) {
        Shape::Ellipse
    } else {
        Shape::Box
    };
    Item::new(
        label::CUSHION,
        [h, h * rng.random_range(0.85..1.0)],
        rng.random_range(0.1..0.2),
        shape,
        c,
    )
}

fn bench_item(rng: &mut ChaCha8Rng, max_hx: f64) -> Item {
    let c = color(rng, &[WOOD, NEUTRAL, DARK]);
    Item::new(
        label::SEATING,
        [
            rng.random_range(0.5..0.8f64).min(max_hx.max(0.45)),
            rng.random_range(0.18..0.22),
        ],
        rng.random_range(0.42..0.48),
        Shape::Box,
        c,
    )
}

fn fridge_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WHITE, METAL, DARK]);
    Item::new(
        label::APPLIANCES,
        [rng.random_range(0.3..0.45), rng.random_range(0.3..0.37)],
        rng.random_range(1.7..1.95),
        Shape::Box,
        c,
    )
}

fn washer_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WHITE, METAL]);
    Item::new(
        label::APPLIANCES,
        [0.3, 0.3],
        rng.random_range(0.82..0.88),
        Shape::Box,
        c,
    )
    .detail(
        [0.0, 0.05],
        [0.15, 0.15],
        Shape::Ellipse,
        shade(c, 0.7),
        0.0,
    )
}

fn toilet_item(rng: &mut ChaCha8Rng) -> Item {
    let hx = rng.random_range(0.18..0.21);
    let hy = rng.random_range(0.3..0.36);
    let c = color(rng, &[WHITE]);
    Item::new(
        label::TOILET,
        [hx, hy],
        rng.random_range(0.7..0.8),
        Shape::Ellipse,
        c,
    )
    .detail(
        [0.0, 0.06],
        [hx * 0.6, hy * 0.55],
        Shape::Ellipse,
        shade(c, 0.85),
        0.0,
    )
}

fn sink_item(rng: &mut ChaCha8Rng) -> Item {
    let hx = rng.random_range(0.25..0.35);
    let hy = rng.random_range(0.2..0.25);
    let c = color(rng, &[WHITE, NEUTRAL]);
    Item::new(
        label::SINK,
        [hx, hy],
        rng.random_range(0.8..0.9),
        Shape::Box,
        c,
    )
    .detail(
        [0.0, 0.03],
        [hx * 0.65, hy * 0.6],
        Shape::Ellipse,
        shade(c, 0.85),
        0.0,
    )
}

fn bathtub_item(rng: &mut ChaCha8Rng) -> Item {
    let hx = rng.random_range(0.75..0.88);
    let hy = rng.random_range(0.35..0.4);
    let c = color(rng, &[WHITE]);
    Item::new(
        label::BATHTUB,
        [hx, hy],
        rng.random_range(0.5..0.6),
        Shape::Box,
        c,
    )
    .detail(
        [0.0, 0.0],
        [hx - 0.08, hy - 0.07],
        Shape::Ellipse,
        shade(c, 0.88),
        0.0,
    )
}

// ---------------------------------------------------------------------------------------------
// Room recipes.

fn furnish(p: &mut Placer<'_>, rng: &mut ChaCha8Rng) {
    match p.kind {
        RoomType::LivingRoom => living_room(p, rng),
        RoomType::Bedroom => bedroom(p, rng),
        RoomType::Kitchen => kitchen(p, rng),
        RoomType::Bathroom => bathroom(p, rng),
        RoomType::Office => office(p, rng),
        RoomType::DiningRoom => dining_room(p, rng),
        RoomType::Corridor => corridor(p, rng),
    }
}

/// Plants (in corners), boxes and floor cushions.
fn decorate(
    p: &mut Placer<'_>,
    rng: &mut ChaCha8Rng,
    plants: (usize, usize),
    boxes: (usize, usize),
    cushions: (usize, usize),
) {
    for _ in 0..p.count(rng, plants.0, plants.1) {
        let plant = plant_item(rng, false);
        if p.try_wall(rng, &plant, &[0, 1, 2, 3], true, None, 12)
            .is_none()
        {
            p.try_wall(rng, &plant, &[0, 1, 2, 3], false, None, 8);
        }
    }
    for _ in 0..p.count(rng, boxes.0, boxes.1) {
        let item = box_item(rng);
        if rng.random_bool(0.6) {
            let flag = rng.random_bool(0.5);
            p.try_wall(rng, &item, &[0, 1, 2, 3], flag, None, 10);
        } else {
            p.try_free(rng, &item, true, 10);
        }
    }
    for _ in 0..p.count(rng, cushions.0, cushions.1) {
        let item = floor_cushion_item(rng);
        p.try_free(rng, &item, true, 10);
    }
}

fn living_room(p: &mut Placer<'_>, rng: &mut ChaCha8Rng) {
    let sides = p.sides_by_length(rng);
    let sofa = sofa_item(rng);
    let mut sofa_at = None;
    for &side in sides.iter().take(3) {
        if let Some(i) = p.try_wall(rng, &sofa, &[side], false, None, 10) {
            sofa_at = Some((i, side));
            break;
        }
    }
    if let Some((si, side)) = sofa_at {
        let (sc, syaw) = (p.objects[si].center, p.objects[si].yaw);
        let group = p.group_of(si);
        let table = coffee_table_item(rng);
        let f = rot(
            syaw,
            [
                0.0,
                sofa.half[1] + rng.random_range(0.35..0.5) + table.half[1],
            ],
        );
        let tc = [sc[0] + f[0], sc[1] + f[1]];
        let table_at = p.try_place(&table, tc, syaw, group);
        // The TV on the opposite wall, facing the sofa.
        let tv = tv_item(rng);
        let opposite = (side + 2) % 4;
        let s = if side % 2 == 0 { sc[0] } else { sc[1] };
        let (c, yaw) = p.wall_pose(opposite, s, tv.half[1]);
        if p.try_place(&tv, c, yaw, None).is_none() {
            p.try_wall(rng, &tv, &[opposite], false, None, 8);
        }
        // Armchairs (or a second, shorter sofa) at the ends of the coffee table, facing it.
        if let Some(ti) = table_at {
            let mut second_sofa = false;
            for sx in [1.0, -1.0] {
                let seat = if !second_sofa && p.chance(rng, 0.25) {
                    second_sofa = true;
                    let mut s2 = sofa_item(rng);
                    if s2.half[0] > 0.95 {
                        s2 = sofa_item(rng);
                    }
                    s2
                } else if p.chance(rng, 0.45) {
                    armchair_item(rng)
                } else {
                    continue;
                };
                let tx = table.half[0].max(table.half[1]);
                let tcen = p.objects[ti].center;
                let turn = if seat.label == label::SOFA {
                    0.0
                } else {
                    rng.random_range(-0.4..0.4)
                };
                for gap in [0.45, 0.35, 0.6] {
                    let off = rot(syaw, [sx * (tx + gap + seat.half[1]), 0.0]);
                    let c = [tcen[0] + off[0], tcen[1] + off[1]];
                    let yaw = syaw + sx * FRAC_PI_2 + turn;
                    if p.try_place(&seat, c, yaw, group).is_some() {
                        break;
                    }
                }
            }
        }
    } else {
        let tv = tv_item(rng);
        p.try_wall(rng, &tv, &sides, false, None, 12);
    }
    for _ in 0..p.count(rng, 1, 2) {
        let shelf = shelving_item(rng, false);
        p.try_wall(rng, &shelf, &sides, false, None, 12);
    }
    if p.chance(rng, 0.5) {
        let sb = sideboard_item(rng);
        p.try_wall(rng, &sb, &sides, false, None, 10);
    }
    if p.area() > 22.0 && p.chance(rng, 0.5) {
        let round = rng.random_bool(0.4);
        let table = dining_table_item(rng, round, false);
        let n = rng.random_range(2..=4);
        p.try_table_group(rng, &table, n, 2, false, 15);
    }
    if p.chance(rng, 0.2) {
        let bench = bench_item(rng, 0.8);
        p.try_wall(rng, &bench, &sides, false, None, 8);
    }
    if p.chance(rng, 0.3) {
        let stool = stool_item(rng, false);
        p.try_free(rng, &stool, false, 8);
    }
    decorate(p, rng, (1, 3), (0, 2), (0, 2));
}

fn bedroom(p: &mut Placer<'_>, rng: &mut ChaCha8Rng) {
    let short = p.width().min(p.depth());
    let double = short >= 3.0 && rng.random_bool(0.75);
    let bed = bed_item(rng, double);
    let sides = p.sides_by_length(rng);
    let mut bed_at = None;
    for _ in 0..30 {
        let side = sides[rng.random_range(0..sides.len())];
        let (a, b) = p.span(side);
        let lo = a + WALL_GAP + bed.half[0];
        let hi = b - WALL_GAP - bed.half[0];
        if hi < lo {
            continue;
        }
        // Centred on the wall with some play, or pushed into a corner (single beds).
        let s = if !double && rng.random_bool(0.4) {
            if rng.random_bool(0.5) { lo } else { hi }
        } else {
            let mid = (a + b) / 2.0;
            (mid + rng.random_range(-0.6..0.6)).clamp(lo, hi)
        };
        let (c, yaw) = p.wall_pose(side, s, bed.half[1]);
        if let Some(i) = p.try_place(&bed, c, yaw, None) {
            bed_at = Some(i);
            break;
        }
    }
    if let Some(bi) = bed_at {
        let (bc, byaw) = (p.objects[bi].center, p.objects[bi].yaw);
        let group = p.group_of(bi);
        let ns = nightstand_item(rng);
        for sx in [1.0, -1.0] {
            let local = [
                sx * (bed.half[0] + rng.random_range(0.04..0.1) + ns.half[0]),
                -bed.half[1] + ns.half[1],
            ];
            let off = rot(byaw, local);
            p.try_place(&ns, [bc[0] + off[0], bc[1] + off[1]], byaw, group);
        }
        if p.chance(rng, 0.3) {
            let bench = bench_item(rng, bed.half[0]);
            let off = rot(
                byaw,
                [
                    0.0,
                    bed.half[1] + rng.random_range(0.08..0.2) + bench.half[1],
                ],
            );
            p.try_place(&bench, [bc[0] + off[0], bc[1] + off[1]], byaw, group);
        }
        if p.chance(rng, 0.25) {
            // A TV on the wall facing the foot of the bed.
            let tv = tv_item(rng);
            let opposite = match byaw {
                y if y.abs() < 0.1 => 2,
                y if (y - FRAC_PI_2).abs() < 0.1 => 3,
                y if (y + FRAC_PI_2).abs() < 0.1 => 1,
                _ => 0,
            };
            p.try_wall(rng, &tv, &[opposite], false, None, 8);
        }
    }
    for _ in 0..p.count(rng, 1, 2) {
        let w = wardrobe_item(rng);
        let flag = rng.random_bool(0.5);
        p.try_wall(rng, &w, &sides, flag, None, 12);
    }
    if p.chance(rng, 0.5) {
        let d = dresser_item(rng);
        p.try_wall(rng, &d, &sides, false, None, 10);
    }
    if p.chance(rng, 0.3) {
        p.try_desk(rng, 10);
    }
    if p.chance(rng, 0.3) {
        let shelf = shelving_item(rng, false);
        p.try_wall(rng, &shelf, &sides, false, None, 8);
    }
    if p.chance(rng, 0.2) {
        let arm = armchair_item(rng);
        let flag = rng.random_bool(0.5);
        p.try_free(rng, &arm, flag, 8);
    }
    decorate(p, rng, (0, 2), (0, 2), (0, 1));
}

fn kitchen(p: &mut Placer<'_>, rng: &mut ChaCha8Rng) {
    let sides = p.sides_by_length(rng);
    let hd = rng.random_range(0.29..0.32);
    let top = color(rng, &[NEUTRAL, WHITE, DARK, WOOD]);
    // The main counter run along a wall, starting at a corner.
    let mut run = None;
    'outer: for &side in sides.iter().take(3) {
        let (a, b) = p.span(side);
        let avail = b - a - 2.0 * WALL_GAP;
        let want = rng.random_range(2.0..4.2f64).min(avail);
        for frac in [1.0, 0.8, 0.6, 0.45] {
            let len = want * frac;
            if len < 1.2 {
                continue;
            }
            let counter = counter_item(rng, len / 2.0, hd, top, true);
            for at_start in [true, false] {
                let s = if at_start {
                    a + WALL_GAP + len / 2.0
                } else {
                    b - WALL_GAP - len / 2.0
                };
                let (c, yaw) = p.wall_pose(side, s, hd);
                if let Some(i) = p.try_place(&counter, c, yaw, None) {
                    run = Some((i, side, at_start, len));
                    break 'outer;
                }
            }
        }
    }
    let mut fridge_done = false;
    if let Some((ci, side, at_start, len)) = run {
        let group = p.group_of(ci);
        // The fridge continues the run at its free end.
        let fridge = fridge_item(rng);
        let (a, b) = p.span(side);
        let s = if at_start {
            a + WALL_GAP + len + GROUP_GAP + 0.02 + fridge.half[0]
        } else {
            b - WALL_GAP - len - GROUP_GAP - 0.02 - fridge.half[0]
        };
        let (c, yaw) = p.wall_pose(side, s, fridge.half[1]);
        fridge_done = p.try_place(&fridge, c, yaw, group).is_some();
        // An L: a second run along the adjacent wall from the shared corner.
        if p.chance(rng, 0.55) {
            let (adj, adj_start) = match (side, at_start) {
                (0, true) => (3, true),
                (0, false) => (1, true),
                (1, true) => (0, false),
                (1, false) => (2, false),
                (2, true) => (3, false),
                (2, false) => (1, false),
                (3, true) => (0, true),
                _ => (2, true),
            };
            let (a, b) = p.span(adj);
            let skip = WALL_GAP + 2.0 * hd + GROUP_GAP + 0.01;
            let avail = b - a - skip - WALL_GAP;
            for frac in [0.8, 0.6, 0.4] {
                let l2 = (avail * frac).min(rng.random_range(1.2..2.6));
                if l2 < 0.8 {
                    continue;
                }
                let counter = counter_item(rng, l2 / 2.0, hd, top, false);
                let s = if adj_start {
                    a + skip + l2 / 2.0
                } else {
                    b - skip - l2 / 2.0
                };
                let (c, yaw) = p.wall_pose(adj, s, hd);
                if p.try_place(&counter, c, yaw, group).is_some() {
                    break;
                }
            }
        }
    }
    if !fridge_done {
        let fridge = fridge_item(rng);
        p.try_wall(rng, &fridge, &sides, true, None, 12);
    }
    for _ in 0..p.count(rng, 0, 2) {
        let cab = small_cabinet_item(rng);
        p.try_wall(rng, &cab, &sides, false, None, 10);
    }
    if p.area() > 15.0 && p.chance(rng, 0.35) {
        // An island with bar stools on one side.
        let hx = rng.random_range(0.6..1.0);
        let hy = rng.random_range(0.3..0.45);
        let island = counter_item(rng, hx, hy, top, false);
        for _ in 0..12 {
            let mark = p.objects.len();
            let Some(ii) = p.try_free(rng, &island, false, 1) else {
                continue;
            };
            let (ic, iyaw) = (p.objects[ii].center, p.objects[ii].yaw);
            let group = p.group_of(ii);
            let n = rng.random_range(2..=3);
            let mut placed = 0;
            let stool = stool_item(rng, true);
            for k in 0..n {
                let x = -hx + (k as f64 + 0.5) * 2.0 * hx / n as f64;
                let off = rot(iyaw, [x, island.half[1] + 0.1 + stool.half[1]]);
                if p.try_place(&stool, [ic[0] + off[0], ic[1] + off[1]], 0.0, group)
                    .is_some()
                {
                    placed += 1;
                }
            }
            if placed >= 2 {
                break;
            }
            p.truncate(mark);
        }
    } else if p.area() > 9.0 && p.chance(rng, 0.75) {
        let round = rng.random_bool(0.4);
        let table = dining_table_item(rng, round, false);
        let n = rng.random_range(2..=4);
        p.try_table_group(rng, &table, n, 2, false, 15);
    }
    for _ in 0..p.count(rng, 0, 2) {
        // Spare stools stand by a wall.
        let flag = rng.random_bool(0.5);
        let stool = stool_item(rng, flag);
        p.try_wall(rng, &stool, &sides, false, None, 8);
    }
    decorate(p, rng, (0, 1), (0, 2), (0, 0));
}

fn bathroom(p: &mut Placer<'_>, rng: &mut ChaCha8Rng) {
    let sides = p.sides_by_length(rng);
    if p.width().max(p.depth()) >= 1.9 && rng.random_bool(0.8) {
        let tub = bathtub_item(rng);
        if p.try_wall(rng, &tub, &sides[..2], true, None, 10).is_none() {
            p.try_wall(rng, &tub, &sides, false, None, 10);
        }
    }
    let toilet = toilet_item(rng);
    p.try_wall(rng, &toilet, &sides, false, None, 20);
    for _ in 0..(1 + usize::from(p.area() > 9.0 && rng.random_bool(0.4))) {
        let sink = sink_item(rng);
        p.try_wall(rng, &sink, &sides, false, None, 20);
    }
    if p.chance(rng, 0.4) {
        let cab = small_cabinet_item(rng);
        p.try_wall(rng, &cab, &sides, false, None, 10);
    }
    if p.chance(rng, 0.35) {
        let washer = washer_item(rng);
        let flag = rng.random_bool(0.5);
        p.try_wall(rng, &washer, &sides, flag, None, 10);
    }
    if p.chance(rng, 0.2) {
        let stool = stool_item(rng, false);
        p.try_free(rng, &stool, false, 8);
    }
    if p.chance(rng, 0.2) {
        let shelf = shelving_item(rng, true);
        p.try_wall(rng, &shelf, &sides, false, None, 8);
    }
    decorate(p, rng, (0, 1), (0, 1), (0, 0));
}

fn office(p: &mut Placer<'_>, rng: &mut ChaCha8Rng) {
    let sides = p.sides_by_length(rng);
    let desks = 1 + usize::from(p.area() > 12.0 && rng.random_bool(0.5));
    for _ in 0..desks {
        p.try_desk(rng, 15);
    }
    for _ in 0..p.count(rng, 1, 3) {
        let shelf = shelving_item(rng, false);
        p.try_wall(rng, &shelf, &sides, false, None, 12);
    }
    for _ in 0..p.count(rng, 0, 2) {
        let cab = small_cabinet_item(rng);
        let flag = rng.random_bool(0.5);
        p.try_wall(rng, &cab, &sides, flag, None, 10);
    }
    if p.chance(rng, 0.3) {
        let d = dresser_item(rng);
        p.try_wall(rng, &d, &sides, false, None, 8);
    }
    if p.chance(rng, 0.3) {
        let tv = tv_item(rng);
        p.try_wall(rng, &tv, &sides, false, None, 8);
    }
    if p.area() > 14.0 && p.chance(rng, 0.25) {
        let table = dining_table_item(rng, true, false);
        let n = rng.random_range(2..=4);
        p.try_table_group(rng, &table, n, 2, false, 10);
    } else if p.area() > 14.0 && p.chance(rng, 0.2) {
        let sofa = sofa_item(rng);
        p.try_wall(rng, &sofa, &sides, false, None, 8);
    }
    decorate(p, rng, (1, 2), (0, 3), (0, 0));
}

fn dining_room(p: &mut Placer<'_>, rng: &mut ChaCha8Rng) {
    let sides = p.sides_by_length(rng);
    let round = rng.random_bool(0.35);
    let big = p.area() > 12.0;
    let table = dining_table_item(rng, round, big);
    let n = if round {
        rng.random_range(3..=5)
    } else {
        rng.random_range(4..=6)
    };
    if p.try_table_group(rng, &table, n, 3, true, 25).is_none() {
        let table = dining_table_item(rng, round, false);
        p.try_table_group(rng, &table, n.min(4), 2, false, 20);
    }
    if p.chance(rng, 0.8) {
        let sb = sideboard_item(rng);
        p.try_wall(rng, &sb, &sides, false, None, 12);
    }
    if p.chance(rng, 0.4) {
        let shelf = shelving_item(rng, false);
        p.try_wall(rng, &shelf, &sides, false, None, 10);
    }
    if p.chance(rng, 0.3) {
        let chest = dresser_item(rng);
        p.try_wall(rng, &chest, &sides, false, None, 8);
    }
    if p.chance(rng, 0.25) {
        let bench = bench_item(rng, 0.8);
        p.try_wall(rng, &bench, &sides, false, None, 8);
    }
    decorate(p, rng, (1, 3), (0, 1), (0, 1));
}

fn corridor(p: &mut Placer<'_>, rng: &mut ChaCha8Rng) {
    let sides = p.sides_by_length(rng);
    let long = [sides[0], sides[1]];
    for _ in 0..p.count(rng, 1, 4) {
        let item = match rng.random_range(0..5) {
            0 => {
                let mut cab = small_cabinet_item(rng);
                cab.half[1] = rng.random_range(0.15..0.2);
                cab
            }
            1 => bench_item(rng, 0.7),
            2 => shelving_item(rng, true),
            3 => plant_item(rng, true),
            _ => {
                let mut b = box_item(rng);
                b.half[1] = b.half[1].min(0.2);
                b
            }
        };
        p.try_wall(rng, &item, &long, item.label == label::PLANT, None, 10);
    }
}

// ---------------------------------------------------------------------------------------------
// Materials.

fn make_materials(rooms: &[Room], rng: &mut ChaCha8Rng) -> Materials {
    let mut floor_colors = Vec::with_capacity(rooms.len());
    let mut floor_patterns = Vec::with_capacity(rooms.len());
    for room in rooms {
        let (p_planks, p_tiles) = match room.kind {
            RoomType::Bathroom => (0.05, 0.95),
            RoomType::Kitchen => (0.2, 0.75),
            RoomType::Bedroom => (0.5, 0.0),
            RoomType::LivingRoom => (0.65, 0.05),
            RoomType::Office => (0.5, 0.1),
            RoomType::DiningRoom => (0.6, 0.3),
            RoomType::Corridor => (0.6, 0.35),
        };
        let u = rng.random_range(0.0..1.0);
        let pattern = if u < p_planks {
            0
        } else if u < p_planks + p_tiles {
            1
        } else {
            2
        };
        let c = match pattern {
            0 => color(rng, &[WOOD]),
            1 => color(rng, &[TILE]),
            _ => color(rng, &[NEUTRAL, FABRIC]),
        };
        floor_patterns.push(pattern);
        floor_colors.push(c);
    }
    let wall_color = color(rng, &[WALL_COLORS]);
    let texture_seed = rng.random::<u64>();
    Materials {
        floor_colors,
        floor_patterns,
        wall_color,
        texture_seed,
    }
}
