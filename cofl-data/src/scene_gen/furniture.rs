//! Furnishing: the recipe of each room type (what is placed, where and how likely, scaled by the
//! furniture density) and the furniture groups the recipes share (a table with chairs around it,
//! a desk with its chair).

use std::f64::consts::{FRAC_PI_2, PI};

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::items::{
    armchair_item, bathtub_item, bed_item, bench_item, box_item, chair_item, coffee_table_item,
    counter_item, desk_item, dining_table_item, dresser_item, floor_cushion_item, fridge_item,
    nightstand_item, plant_item, shelving_item, sideboard_item, sink_item, small_cabinet_item,
    sofa_item, stool_item, toilet_item, tv_item, wardrobe_item, washer_item,
};
use super::materials::{DARK, NEUTRAL, WHITE, WOOD, color};
use super::placer::{GROUP_GAP, Item, Placer, WALL_GAP};
use super::{P, label};
use crate::scene::{RoomType, Shape, rot};

impl Placer<'_> {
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

pub(super) fn furnish(p: &mut Placer<'_>, rng: &mut ChaCha8Rng) {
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
