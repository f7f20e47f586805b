//! Room types and doors: the type of each room of a split plan, the walls that neighbouring
//! rooms share, and the doors that join all rooms (corridor first, a random spanning tree with
//! bathrooms last, a few extra doors).

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::SceneConfig;
use super::plan::{EPS, Split, area};
use crate::scene::{Door, RoomType};

/// Distance kept between a doorway and the end of the shared wall.
const DOOR_MARGIN: f64 = 0.15;

/// A door with the two rooms it joins.
#[derive(Debug, Clone)]
pub(super) struct DoorInfo {
    pub(super) door: Door,
    pub(super) rooms: [usize; 2],
}

pub(super) fn assign_types(split: &Split, rng: &mut ChaCha8Rng) -> Vec<RoomType> {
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
pub(super) fn make_doors(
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
