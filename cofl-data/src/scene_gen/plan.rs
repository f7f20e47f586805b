//! The floor plan: the scene rectangle framed by outer walls, a corridor strip and recursive
//! binary splitting of the interior into rooms, and the wall segments with doorways cut out.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::SceneConfig;
use super::rooms::{DoorInfo, assign_types, make_doors};
use crate::scene::{Room, RoomType, Wall};

/// Tolerance of coordinate comparisons, metres.
pub(super) const EPS: f64 = 1e-6;

/// A straight wall line before doorways are cut out: vertical lines run along `y` at `x = c`.
#[derive(Debug, Clone, Copy)]
struct Line {
    vertical: bool,
    c: f64,
    s0: f64,
    s1: f64,
    t: f64,
}

/// A finished floor plan: rooms in reading order, wall segments with doorways cut out, doors.
pub(super) struct Plan {
    pub(super) width: f64,
    pub(super) height: f64,
    pub(super) rooms: Vec<Room>,
    pub(super) walls: Vec<Wall>,
    pub(super) doors: Vec<DoorInfo>,
}

/// A split of the interior: room rectangles (one of them perhaps a corridor) and wall lines.
pub(super) struct Split {
    pub(super) rects: Vec<[f64; 4]>,
    pub(super) corridor: Option<usize>,
    lines: Vec<Line>,
}

pub(super) fn area(r: &[f64; 4]) -> f64 {
    (r[2] - r[0]) * (r[3] - r[1])
}

pub(super) fn make_plan(cfg: &SceneConfig, rng: &mut ChaCha8Rng) -> Plan {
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
