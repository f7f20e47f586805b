#![allow(clippy::unwrap_used)]
//! Tests of the procedural scene generator: determinism, floor-plan connectivity through doors,
//! furniture overlaps, containment, clear doorways, category coverage, sizes and shape cues.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use cofl_annotate::LabelMap;
use cofl_data::scene::{Object, RoomType, Scene, Shape, Wall};
use cofl_data::scene_gen::{SceneConfig, generate_scene, label, object_contains, region_bounds};

const SEED: u64 = 7;

/// Scenes `0..n` of dataset [`SEED`]; the geometric tests take `n` from `COFL_SCENE_GEN_N` when
/// set (a stress run, e.g. `COFL_SCENE_GEN_N=500`).
fn scenes(n: usize) -> Vec<Scene> {
    let cfg = SceneConfig::default();
    (0..n).map(|i| generate_scene(&cfg, SEED, i)).collect()
}

fn many(n: usize) -> Vec<Scene> {
    let n = std::env::var("COFL_SCENE_GEN_N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(n);
    scenes(n)
}

/// Independent point-in-footprint test (object frame: `R(-yaw) (p - c)`).
fn inside(o: &Object, p: [f64; 2]) -> bool {
    let (s, c) = o.yaw.sin_cos();
    let (dx, dy) = (p[0] - o.center[0], p[1] - o.center[1]);
    let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
    match o.shape {
        Shape::Box => lx.abs() <= o.half[0] && ly.abs() <= o.half[1],
        Shape::Ellipse => (lx / o.half[0]).powi(2) + (ly / o.half[1]).powi(2) <= 1.0,
    }
}

fn in_wall(w: &Wall, p: [f64; 2]) -> bool {
    let (dx, dy) = (w.b[0] - w.a[0], w.b[1] - w.a[1]);
    let len = dx.hypot(dy);
    let (ux, uy) = (dx / len, dy / len);
    let (px, py) = (p[0] - w.a[0], p[1] - w.a[1]);
    let along = px * ux + py * uy;
    let across = -px * uy + py * ux;
    (0.0..=len).contains(&along) && across.abs() <= w.thickness / 2.0
}

/// A raster of the scene at `res` metres: `true` = blocked.
struct Raster {
    res: f64,
    nx: usize,
    ny: usize,
    blocked: Vec<bool>,
}

impl Raster {
    fn new(scene: &Scene, res: f64, objects: bool, inflate: f64) -> Self {
        let nx = (scene.width_m / res).ceil() as usize;
        let ny = (scene.height_m / res).ceil() as usize;
        let mut blocked = vec![false; nx * ny];
        for w in &scene.walls {
            let x0 = w.a[0].min(w.b[0]) - w.thickness;
            let x1 = w.a[0].max(w.b[0]) + w.thickness;
            let y0 = w.a[1].min(w.b[1]) - w.thickness;
            let y1 = w.a[1].max(w.b[1]) + w.thickness;
            for j in cell_range(y0, y1, res, ny) {
                for i in cell_range(x0, x1, res, nx) {
                    let p = [(i as f64 + 0.5) * res, (j as f64 + 0.5) * res];
                    if in_wall(w, p) {
                        blocked[j * nx + i] = true;
                    }
                }
            }
        }
        if objects {
            for o in &scene.objects {
                let mut g = o.clone();
                g.half = [o.half[0] + inflate, o.half[1] + inflate];
                let r = g.half[0].max(g.half[1]) * 1.5;
                for j in cell_range(o.center[1] - r, o.center[1] + r, res, ny) {
                    for i in cell_range(o.center[0] - r, o.center[0] + r, res, nx) {
                        let p = [(i as f64 + 0.5) * res, (j as f64 + 0.5) * res];
                        if inside(&g, p) {
                            blocked[j * nx + i] = true;
                        }
                    }
                }
            }
        }
        Self {
            res,
            nx,
            ny,
            blocked,
        }
    }

    fn cell(&self, p: [f64; 2]) -> usize {
        let i = ((p[0] / self.res) as usize).min(self.nx - 1);
        let j = ((p[1] / self.res) as usize).min(self.ny - 1);
        j * self.nx + i
    }

    fn flood(&self, start: usize) -> Vec<bool> {
        let mut seen = vec![false; self.blocked.len()];
        let mut q = VecDeque::from([start]);
        seen[start] = true;
        while let Some(c) = q.pop_front() {
            let (i, j) = (c % self.nx, c / self.nx);
            let mut nb = Vec::with_capacity(4);
            if i > 0 {
                nb.push(c - 1);
            }
            if i + 1 < self.nx {
                nb.push(c + 1);
            }
            if j > 0 {
                nb.push(c - self.nx);
            }
            if j + 1 < self.ny {
                nb.push(c + self.nx);
            }
            for n in nb {
                if !seen[n] && !self.blocked[n] {
                    seen[n] = true;
                    q.push_back(n);
                }
            }
        }
        seen
    }
}

fn cell_range(lo: f64, hi: f64, res: f64, n: usize) -> std::ops::Range<usize> {
    let a = (lo / res).floor().max(0.0) as usize;
    let b = ((hi / res).ceil().max(0.0) as usize).min(n);
    a.min(b)..b
}

fn room_center(scene: &Scene, r: usize) -> [f64; 2] {
    let b = scene.rooms[r].bounds;
    [(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0]
}

#[test]
fn deterministic_per_seed_and_index() {
    let cfg = SceneConfig::default();
    for index in [0, 3, 17] {
        let a = serde_json::to_string(&generate_scene(&cfg, 11, index)).unwrap();
        let b = serde_json::to_string(&generate_scene(&cfg, 11, index)).unwrap();
        assert!(a == b, "scene {index} differs between runs");
    }
    let a = serde_json::to_string(&generate_scene(&cfg, 11, 0)).unwrap();
    let b = serde_json::to_string(&generate_scene(&cfg, 11, 1)).unwrap();
    let c = serde_json::to_string(&generate_scene(&cfg, 12, 0)).unwrap();
    assert!(a != b, "different indices gave the same scene");
    assert!(a != c, "different seeds gave the same scene");
    assert_eq!(generate_scene(&cfg, 11, 42).id, "scene_00042");
    // Round trip through JSON.
    let s = generate_scene(&cfg, 11, 5);
    let back: Scene = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
    assert_eq!(back.id, s.id);
    assert_eq!(back.rooms.len(), s.rooms.len());
    assert_eq!(back.objects.len(), s.objects.len());
    for (a, b) in back.objects.iter().zip(&s.objects) {
        assert_eq!(a.label, b.label);
        assert!((a.center[0] - b.center[0]).abs() < 1e-9 && (a.yaw - b.yaw).abs() < 1e-9);
    }
}

#[test]
fn floor_plan_is_sane() {
    let cfg = SceneConfig::default();
    let mut corridors = 0;
    for s in many(30) {
        assert!(
            (cfg.min_size_m..=cfg.max_size_m + 1e-9).contains(&s.width_m),
            "{}",
            s.id
        );
        assert!(
            (cfg.min_size_m..=cfg.max_size_m + 1e-9).contains(&s.height_m),
            "{}",
            s.id
        );
        let n = s.rooms.len();
        assert!(
            (cfg.min_rooms..=cfg.max_rooms).contains(&n),
            "{}: {n} rooms",
            s.id
        );
        let kinds: Vec<RoomType> = s.rooms.iter().map(|r| r.kind).collect();
        assert!(kinds.contains(&RoomType::LivingRoom), "{}: {kinds:?}", s.id);
        assert!(kinds.contains(&RoomType::Bedroom), "{}: {kinds:?}", s.id);
        assert!(kinds.contains(&RoomType::Bathroom), "{}: {kinds:?}", s.id);
        let area = |b: [f64; 4]| (b[2] - b[0]) * (b[3] - b[1]);
        let living = s
            .rooms
            .iter()
            .find(|r| r.kind == RoomType::LivingRoom)
            .unwrap();
        for (i, r) in s.rooms.iter().enumerate() {
            assert_eq!(r.index, i);
            let b = r.bounds;
            assert!(b[0] > 0.0 && b[1] > 0.0 && b[2] < s.width_m && b[3] < s.height_m);
            let short = (b[2] - b[0]).min(b[3] - b[1]);
            if r.kind == RoomType::Corridor {
                corridors += 1;
                assert!(
                    short >= cfg.corridor_width_min_m - 1e-9,
                    "{}: corridor {short}",
                    s.id
                );
            } else {
                assert!(
                    short >= cfg.min_room_side_m - 1e-9,
                    "{}: room side {short}",
                    s.id
                );
            }
            if r.kind == RoomType::Bathroom {
                assert!(
                    area(b) <= area(living.bounds),
                    "{}: bathroom bigger than the living room",
                    s.id
                );
            }
            for other in &s.rooms[i + 1..] {
                let o = other.bounds;
                let disjoint = b[2] <= o[0] || o[2] <= b[0] || b[3] <= o[1] || o[3] <= b[1];
                assert!(disjoint, "{}: rooms {i} and {} overlap", s.id, other.index);
            }
        }
        for w in &s.walls {
            assert!((cfg.wall_thickness_min_m..=cfg.wall_thickness_max_m).contains(&w.thickness));
            assert_eq!(w.height, cfg.wall_height_m);
        }
        for d in &s.doors {
            assert!(
                d.width >= 0.7 && d.width <= cfg.door_width_max_m + 1e-9,
                "door {}",
                d.width
            );
        }
        assert!(!s.doors.is_empty());
        assert_eq!(s.materials.floor_colors.len(), n);
        assert_eq!(s.materials.floor_patterns.len(), n);
        assert!(s.materials.floor_patterns.iter().all(|&p| p <= 2));
    }
    assert!(corridors > 0, "no corridor in 30 scenes");
}

#[test]
fn every_room_is_reachable_through_doors() {
    for s in many(20) {
        let r = Raster::new(&s, 0.05, false, 0.0);
        // Room interiors are free of walls.
        for (i, room) in s.rooms.iter().enumerate() {
            let b = room.bounds;
            for j in cell_range(b[1] + 0.01, b[3] - 0.01, r.res, r.ny) {
                for k in cell_range(b[0] + 0.01, b[2] - 0.01, r.res, r.nx) {
                    let p = [(k as f64 + 0.5) * r.res, (j as f64 + 0.5) * r.res];
                    let strictly = p[0] > b[0] && p[0] < b[2] && p[1] > b[1] && p[1] < b[3];
                    assert!(
                        !strictly || !r.blocked[j * r.nx + k],
                        "{}: wall inside room {i}",
                        s.id
                    );
                }
            }
        }
        // Doorways are open.
        for d in &s.doors {
            assert!(
                !r.blocked[r.cell(d.center)],
                "{}: door at {:?} is walled",
                s.id,
                d.center
            );
        }
        let seen = r.flood(r.cell(room_center(&s, 0)));
        for i in 0..s.rooms.len() {
            assert!(
                seen[r.cell(room_center(&s, i))],
                "{}: room {i} unreachable",
                s.id
            );
        }
        // Nothing leaks out of the outer walls.
        assert!(
            !seen[0] && !seen[r.nx - 1] && !seen[r.blocked.len() - 1],
            "{}: plan leaks",
            s.id
        );
        // Without the doors, the rooms are closed (walls really separate them).
        let mut closed = Raster::new(&s, 0.05, false, 0.0);
        for d in &s.doors {
            let half = d.width / 2.0 + 0.05;
            for k in 0..=(2.0 * half / 0.02) as usize {
                let t = -half + k as f64 * 0.02;
                let p = if d.vertical {
                    [d.center[0], d.center[1] + t]
                } else {
                    [d.center[0] + t, d.center[1]]
                };
                let c = closed.cell(p);
                closed.blocked[c] = true;
                // Thick enough to close the opening at this resolution.
                for dc in [1usize, 2] {
                    if d.vertical {
                        closed.blocked[c.saturating_sub(dc)] = true;
                    } else {
                        closed.blocked[c.saturating_sub(dc * closed.nx)] = true;
                    }
                }
            }
        }
        if s.rooms.len() > 1 {
            let seen = closed.flood(closed.cell(room_center(&s, 0)));
            for i in 1..s.rooms.len() {
                assert!(
                    !seen[closed.cell(room_center(&s, i))],
                    "{}: room {i} open without doors",
                    s.id
                );
            }
        }
    }
}

#[test]
fn rooms_stay_connected_with_furniture() {
    // A 10 cm wide robot (objects inflated by 5 cm) reaches every door and part of every room.
    for s in many(20) {
        let r = Raster::new(&s, 0.05, true, 0.05);
        let start = r.cell(s.doors[0].center);
        assert!(!r.blocked[start], "{}: first door blocked", s.id);
        let seen = r.flood(start);
        for d in &s.doors {
            assert!(
                seen[r.cell(d.center)],
                "{}: door {:?} cut off by furniture",
                s.id,
                d.center
            );
        }
        for (i, room) in s.rooms.iter().enumerate() {
            let b = room.bounds;
            let mut total = 0usize;
            let mut reached = 0usize;
            for j in cell_range(b[1], b[3], r.res, r.ny) {
                for k in cell_range(b[0], b[2], r.res, r.nx) {
                    total += 1;
                    reached += usize::from(seen[j * r.nx + k]);
                }
            }
            let frac = reached as f64 / total as f64;
            assert!(
                frac > 0.25,
                "{}: only {frac:.2} of room {i} reachable",
                s.id
            );
        }
    }
}

#[test]
fn furniture_does_not_overlap_and_stays_in_its_room() {
    let res = 0.02;
    for s in many(20) {
        let nx = (s.width_m / res).ceil() as usize;
        let ny = (s.height_m / res).ceil() as usize;
        let mut owner: Vec<i32> = vec![-1; nx * ny];
        for (k, o) in s.objects.iter().enumerate() {
            let b = s.rooms[o.room].bounds;
            let r = o.half[0].hypot(o.half[1]) + res;
            let mut covered = 0;
            for j in cell_range(o.center[1] - r, o.center[1] + r, res, ny) {
                for i in cell_range(o.center[0] - r, o.center[0] + r, res, nx) {
                    let p = [(i as f64 + 0.5) * res, (j as f64 + 0.5) * res];
                    if !inside(o, p) {
                        continue;
                    }
                    covered += 1;
                    assert!(
                        p[0] >= b[0] && p[0] <= b[2] && p[1] >= b[1] && p[1] <= b[3],
                        "{}: {} {k} leaves room {}",
                        s.id,
                        o.category,
                        o.room
                    );
                    let cell = &mut owner[j * nx + i];
                    assert!(
                        *cell < 0,
                        "{}: {} {k} overlaps {} {}",
                        s.id,
                        o.category,
                        s.objects[*cell as usize].category,
                        *cell
                    );
                    *cell = k as i32;
                }
            }
            assert!(covered > 0, "{}: {} {k} covers no cell", s.id, o.category);
        }
    }
}

#[test]
fn doorways_are_kept_clear() {
    let clear = 0.8;
    let res = 0.02;
    for s in many(20) {
        for d in &s.doors {
            // The strip `width` wide and `clear` metres either side of the wall centre line.
            let (along, across) = (d.width / 2.0, clear);
            for a in 0..=(2.0 * along / res) as usize {
                for c in 0..=(2.0 * across / res) as usize {
                    let ta = -along + a as f64 * res;
                    let tc = -across + c as f64 * res;
                    let p = if d.vertical {
                        [d.center[0] + tc, d.center[1] + ta]
                    } else {
                        [d.center[0] + ta, d.center[1] + tc]
                    };
                    for o in &s.objects {
                        assert!(
                            !inside(o, p),
                            "{}: {} blocks the door at {:?}",
                            s.id,
                            o.category,
                            d.center
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn categories_counts_and_names() {
    let all = scenes(20);
    let map = LabelMap::mpcat40();
    let mut per_cat: BTreeMap<u16, usize> = BTreeMap::new();
    let mut max_per_scene: BTreeMap<u16, usize> = BTreeMap::new();
    for s in &all {
        let mut here: BTreeMap<u16, usize> = BTreeMap::new();
        for o in &s.objects {
            let entry = map.get(u32::from(o.label)).unwrap();
            assert_eq!(
                entry.name, o.category,
                "label {} named {}",
                o.label, o.category
            );
            assert!(entry.targetable, "{} is not targetable", o.category);
            *per_cat.entry(o.label).or_default() += 1;
            *here.entry(o.label).or_default() += 1;
        }
        for (k, v) in here {
            let m = max_per_scene.entry(k).or_default();
            *m = (*m).max(v);
        }
        assert!(
            s.objects.len() >= 10,
            "{}: only {} objects",
            s.id,
            s.objects.len()
        );
    }
    let distinct: BTreeSet<u16> = per_cat.keys().copied().collect();
    assert!(
        distinct.len() >= 14,
        "only {} categories: {distinct:?}",
        distinct.len()
    );
    for l in [
        label::CHAIR,
        label::TABLE,
        label::SOFA,
        label::BED,
        label::TOILET,
        label::BATHTUB,
        label::SINK,
        label::CABINET,
        label::CHEST_OF_DRAWERS,
        label::SHELVING,
        label::PLANT,
        label::TV_MONITOR,
        label::COUNTER,
        label::APPLIANCES,
        label::OBJECTS,
    ] {
        assert!(
            per_cat.get(&l).copied().unwrap_or(0) >= 5,
            "label {l}: {per_cat:?}"
        );
    }
    // Several instances where natural.
    assert!(max_per_scene[&label::CHAIR] >= 6, "{max_per_scene:?}");
    assert!(max_per_scene[&label::PLANT] >= 3, "{max_per_scene:?}");
    assert!(
        max_per_scene[&label::CHEST_OF_DRAWERS] >= 2,
        "{max_per_scene:?}"
    );
    assert!(max_per_scene[&label::CABINET] >= 2, "{max_per_scene:?}");
    let total: usize = per_cat.values().sum();
    assert!(total >= 20 * 15, "{total} objects in 20 scenes");
}

/// Realistic full footprint sizes (longer side, metres) and heights per category.
fn size_range(l: u16) -> ([f64; 2], [f64; 2]) {
    match l {
        label::CHAIR => ([0.4, 0.95], [0.75, 1.15]),
        label::TABLE => ([0.6, 2.2], [0.35, 0.8]),
        label::CABINET => ([0.5, 2.1], [0.45, 2.25]),
        label::CUSHION => ([0.4, 0.75], [0.08, 0.25]),
        label::SOFA => ([1.5, 2.5], [0.7, 1.0]),
        label::BED => ([1.9, 2.2], [0.4, 0.7]),
        label::CHEST_OF_DRAWERS => ([0.35, 1.25], [0.4, 1.15]),
        label::PLANT => ([0.25, 0.75], [0.3, 1.7]),
        label::SINK => ([0.45, 0.75], [0.75, 0.95]),
        label::TOILET => ([0.55, 0.75], [0.35, 0.85]),
        label::STOOL => ([0.3, 0.45], [0.4, 0.8]),
        label::TV_MONITOR => ([0.8, 1.7], [0.5, 1.25]),
        label::BATHTUB => ([1.45, 1.8], [0.45, 0.65]),
        label::COUNTER => ([0.8, 4.3], [0.85, 0.95]),
        label::SHELVING => ([0.75, 1.85], [0.9, 2.2]),
        label::SEATING => ([0.85, 1.65], [0.4, 0.5]),
        label::APPLIANCES => ([0.55, 0.95], [0.8, 2.0]),
        label::OBJECTS => ([0.25, 0.75], [0.15, 0.65]),
        _ => ([0.0, 0.0], [0.0, 0.0]),
    }
}

#[test]
fn sizes_are_realistic() {
    for s in many(20) {
        for o in &s.objects {
            let (len, h) = size_range(o.label);
            let long = 2.0 * o.half[0].max(o.half[1]);
            assert!(
                len[0] <= long && long <= len[1],
                "{}: {} of length {long}",
                s.id,
                o.category
            );
            assert!(
                h[0] <= o.height && o.height <= h[1],
                "{}: {} of height {}",
                s.id,
                o.category,
                o.height
            );
            assert!(o.half[0] > 0.0 && o.half[1] > 0.0);
            if o.label == label::TV_MONITOR {
                assert!(o.half[1] <= 0.08, "tv is a thin box");
            }
        }
    }
}

/// Distance from an object's back edge midpoint to the nearest wall of its room.
fn back_to_wall(s: &Scene, o: &Object) -> f64 {
    let b = s.rooms[o.room].bounds;
    let (sn, cs) = o.yaw.sin_cos();
    // Back = local -y: world offset R(yaw) (0, -hy) = (sin, -cos) * hy.
    let p = [o.center[0] + sn * o.half[1], o.center[1] - cs * o.half[1]];
    (p[0] - b[0])
        .abs()
        .min((b[2] - p[0]).abs())
        .min((p[1] - b[1]).abs())
        .min((b[3] - p[1]).abs())
}

#[test]
fn shape_cues_and_orientations() {
    let mut chairs_at_tables = 0;
    let mut facing = 0;
    let mut nightstands_by_beds = 0;
    for s in scenes(20) {
        for o in &s.objects {
            match o.label {
                label::TOILET | label::PLANT | label::STOOL => {
                    assert_eq!(o.shape, Shape::Ellipse, "{}", o.category)
                }
                label::BED => {
                    assert!(o.details.len() >= 2, "bed without pillow and blanket");
                    // Pillows (the highest details) at the head end (local -y), against a wall.
                    let pillow = o
                        .details
                        .iter()
                        .max_by(|a, b| a.height.total_cmp(&b.height))
                        .unwrap();
                    assert!(
                        pillow.center[1] < -o.half[1] * 0.5,
                        "pillow not at the head"
                    );
                    assert!(back_to_wall(&s, o) < 0.1, "bed head not at a wall");
                }
                label::SOFA => {
                    assert!(o.details.len() >= 3, "sofa without cushions");
                    // A second sofa may stand free, facing the coffee table (checked below).
                }
                label::COUNTER | label::BATHTUB | label::TV_MONITOR | label::SHELVING => {
                    let island = o.label == label::COUNTER && back_to_wall(&s, o) >= 0.1;
                    if !island {
                        assert!(
                            back_to_wall(&s, o) < 0.1,
                            "{} not against a wall",
                            o.category
                        );
                    }
                }
                _ => {}
            }
            for d in &o.details {
                // Details stay on the object's top.
                assert!(
                    d.center[0].abs() + d.half[0] <= o.half[0] + 1e-9,
                    "{} detail sticks out",
                    o.category
                );
                assert!(
                    d.center[1].abs() + d.half[1] <= o.half[1] + 1e-9,
                    "{} detail sticks out",
                    o.category
                );
            }
        }
        // In every room with sofas, one has its back to a wall.
        let sofa_rooms: BTreeSet<usize> = s
            .objects
            .iter()
            .filter(|o| o.label == label::SOFA)
            .map(|o| o.room)
            .collect();
        for r in sofa_rooms {
            assert!(
                s.objects
                    .iter()
                    .any(|o| o.label == label::SOFA && o.room == r && back_to_wall(&s, o) < 0.1),
                "{}: no sofa against a wall in room {r}",
                s.id
            );
        }
        // Chairs next to a table face it.
        for c in s
            .objects
            .iter()
            .filter(|o| o.label == label::CHAIR && o.half[0] < 0.3)
        {
            let near = s
                .objects
                .iter()
                .filter(|t| t.label == label::TABLE && t.room == c.room)
                .map(|t| {
                    (
                        t,
                        (t.center[0] - c.center[0]).hypot(t.center[1] - c.center[1]),
                    )
                })
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((t, dist)) = near
                && dist < t.half[0].max(t.half[1]) + 0.6
            {
                chairs_at_tables += 1;
                let front = [-c.yaw.sin(), c.yaw.cos()];
                let to = [
                    (t.center[0] - c.center[0]) / dist,
                    (t.center[1] - c.center[1]) / dist,
                ];
                if front[0] * to[0] + front[1] * to[1] > 0.5 {
                    facing += 1;
                }
            }
        }
        for bed in s.objects.iter().filter(|o| o.label == label::BED) {
            nightstands_by_beds += s
                .objects
                .iter()
                .filter(|n| {
                    n.label == label::CHEST_OF_DRAWERS
                        && n.room == bed.room
                        && (n.center[0] - bed.center[0]).hypot(n.center[1] - bed.center[1])
                            < bed.half[0] + bed.half[1] + 0.5
                })
                .count();
        }
    }
    assert!(
        chairs_at_tables >= 30,
        "{chairs_at_tables} chairs at tables"
    );
    assert_eq!(facing, chairs_at_tables, "chairs not facing their table");
    assert!(
        nightstands_by_beds >= 15,
        "{nightstands_by_beds} nightstands"
    );
}

#[test]
fn colours_overlap_across_categories() {
    let all = scenes(20);
    let colours = |l: u16| -> Vec<[u8; 3]> {
        all.iter()
            .flat_map(|s| {
                s.objects
                    .iter()
                    .filter(move |o| o.label == l)
                    .map(|o| o.color)
            })
            .collect()
    };
    let close = |a: u16, b: u16| -> bool {
        let (ca, cb) = (colours(a), colours(b));
        ca.iter().any(|x| {
            cb.iter().any(|y| {
                let d: i32 = (0..3)
                    .map(|k| (i32::from(x[k]) - i32::from(y[k])).abs())
                    .sum();
                d < 30
            })
        })
    };
    for (a, b) in [
        (label::TABLE, label::CABINET),
        (label::SHELVING, label::CHEST_OF_DRAWERS),
        (label::TABLE, label::SHELVING),
        (label::SOFA, label::BED),
        (label::SOFA, label::COUNTER),
        (label::TOILET, label::SINK),
        (label::APPLIANCES, label::CABINET),
    ] {
        assert!(close(a, b), "labels {a} and {b} have disjoint colours");
    }
    // Within a category, colours vary.
    let tables: BTreeSet<[u8; 3]> = colours(label::TABLE).into_iter().collect();
    assert!(tables.len() > 10);
}

#[test]
fn region_bounds_frame_rooms() {
    let s = generate_scene(&SceneConfig::default(), 3, 0);
    for (i, r) in s.rooms.iter().enumerate() {
        let b = region_bounds(&s, i, 0.5);
        assert_eq!(b, s.region_bounds(i, 0.5));
        assert!(b[0] >= 0.0 && b[1] >= 0.0 && b[2] <= s.width_m && b[3] <= s.height_m);
        assert!(
            b[0] <= r.bounds[0]
                && b[2] >= r.bounds[2]
                && b[1] <= r.bounds[1]
                && b[3] >= r.bounds[3]
        );
        assert_eq!(region_bounds(&s, i, 0.0), r.bounds);
        let ppm = SceneConfig::default().view_px_per_m(&s, i, 0.5, 224);
        assert!(ppm > 10.0 && ppm < 100.0, "{ppm}");
    }
    assert_eq!(
        region_bounds(&s, 99, 0.5),
        [0.0, 0.0, s.width_m, s.height_m]
    );
    // object_contains agrees with the test's own footprint test.
    for o in &s.objects {
        assert!(object_contains(o, o.center));
        assert_eq!(
            object_contains(o, [o.center[0] + 5.0, o.center[1]]),
            inside(o, [o.center[0] + 5.0, o.center[1]])
        );
    }
}

#[test]
fn config_serde_and_odd_configs() {
    let cfg = SceneConfig::default();
    assert_eq!((cfg.min_rooms, cfg.max_rooms), (3, 6));
    assert_eq!(cfg.wall_height_m, 2.5);
    let json = serde_json::to_string(&cfg).unwrap();
    let back: SceneConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, cfg);
    // Missing fields take their defaults.
    let partial: SceneConfig = serde_json::from_str(r#"{"min_rooms": 2, "max_rooms": 2}"#).unwrap();
    assert_eq!(partial.clearance_m, cfg.clearance_m);
    let s = generate_scene(&partial, 1, 0);
    assert_eq!(s.rooms.len(), 2);
    // One room, no doors.
    let one = SceneConfig {
        min_rooms: 1,
        max_rooms: 1,
        ..cfg.clone()
    };
    let s = generate_scene(&one, 1, 0);
    assert_eq!(s.rooms.len(), 1);
    assert!(s.doors.is_empty());
    assert!(!s.objects.is_empty());
    // Density 0 keeps only the key pieces; density 2 adds more.
    let sparse = SceneConfig {
        furniture_density: 0.0,
        ..cfg.clone()
    };
    let dense = SceneConfig {
        furniture_density: 2.0,
        ..cfg.clone()
    };
    let count =
        |c: &SceneConfig| -> usize { (0..10).map(|i| generate_scene(c, 5, i).objects.len()).sum() };
    let (n0, n1, n2) = (count(&sparse), count(&cfg), count(&dense));
    assert!(n0 < n1 && n1 < n2, "{n0} {n1} {n2}");
    // Nonsense values are sanitised rather than panicking.
    let odd = SceneConfig {
        min_rooms: 0,
        max_rooms: 0,
        min_size_m: -3.0,
        max_size_m: f64::NAN,
        wall_thickness_min_m: 0.3,
        wall_thickness_max_m: 0.1,
        door_width_min_m: 2.0,
        door_width_max_m: 0.5,
        corridor_prob: 7.0,
        furniture_density: f64::INFINITY,
        ..cfg.clone()
    };
    let s = generate_scene(&odd, 1, 3);
    assert!(!s.rooms.is_empty());
    let big = SceneConfig {
        min_rooms: 12,
        max_rooms: 12,
        min_size_m: 14.0,
        max_size_m: 20.0,
        ..cfg
    };
    let s = generate_scene(&big, 2, 0);
    assert!(s.rooms.len() >= 8, "{} rooms", s.rooms.len());
}

/// Writes PPM previews of a few scenes to `$COFL_SCENE_PREVIEW` (a directory), for eyeballing.
#[test]
#[ignore = "writes preview images; run with COFL_SCENE_PREVIEW=dir"]
fn preview() {
    let Ok(dir) = std::env::var("COFL_SCENE_PREVIEW") else {
        return;
    };
    let res = 0.025;
    for s in scenes(6) {
        let nx = (s.width_m / res).ceil() as usize;
        let ny = (s.height_m / res).ceil() as usize;
        let mut img = vec![[255u8, 255, 255]; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let p = [(i as f64 + 0.5) * res, (j as f64 + 0.5) * res];
                let px = &mut img[j * nx + i];
                for (k, r) in s.rooms.iter().enumerate() {
                    let b = r.bounds;
                    if p[0] >= b[0] && p[0] <= b[2] && p[1] >= b[1] && p[1] <= b[3] {
                        *px = s.materials.floor_colors[k];
                    }
                }
                if s.walls.iter().any(|w| in_wall(w, p)) {
                    *px = [20, 20, 20];
                }
                for o in &s.objects {
                    if inside(o, p) {
                        *px = o.color;
                        let (sn, cs) = o.yaw.sin_cos();
                        let (dx, dy) = (p[0] - o.center[0], p[1] - o.center[1]);
                        let l = [cs * dx + sn * dy, -sn * dx + cs * dy];
                        for d in &o.details {
                            let q = [l[0] - d.center[0], l[1] - d.center[1]];
                            let hit = match d.shape {
                                Shape::Box => q[0].abs() <= d.half[0] && q[1].abs() <= d.half[1],
                                Shape::Ellipse => {
                                    (q[0] / d.half[0]).powi(2) + (q[1] / d.half[1]).powi(2) <= 1.0
                                }
                            };
                            if hit {
                                *px = d.color;
                            }
                        }
                    }
                }
            }
        }
        let mut out = format!("P6 {nx} {ny} 255\n").into_bytes();
        for p in img {
            out.extend_from_slice(&p);
        }
        std::fs::write(format!("{dir}/{}.ppm", s.id), out).unwrap();
    }
}

#[test]
fn scene_json_round_trips_and_rejects_unknown_keys() {
    let scene = &scenes(1)[0];
    let text = serde_json::to_string(scene).unwrap();
    // serde_json's default float parsing may differ from the written value in the last bit, so
    // the round trip is compared structurally, not bit for bit.
    let back: Scene = serde_json::from_str(&text).unwrap();
    assert_eq!(back.id, scene.id);
    assert_eq!(back.objects.len(), scene.objects.len());
    assert_eq!(back.walls.len(), scene.walls.len());
    assert!((back.width_m - scene.width_m).abs() < 1e-12);
    // A misspelt key anywhere (top level, or inside an object) is an error, not ignored.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["wals"] = serde_json::json!([]);
    let err = serde_json::from_value::<Scene>(v).unwrap_err().to_string();
    assert!(err.contains("wals"), "{err}");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["objects"][0]["colour"] = serde_json::json!(1);
    assert!(serde_json::from_value::<Scene>(v).is_err());
}
