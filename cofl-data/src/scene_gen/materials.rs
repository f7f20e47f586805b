//! Colours and materials: the palettes furniture colours are drawn from (overlapping across
//! categories, see the module docs of `scene_gen`), per-object jitter, and the floor colour and
//! pattern of each room and the wall colour of a scene.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::scene::{Materials, Room, RoomType};

pub(super) const WOOD: &[[u8; 3]] = &[
    [150, 100, 55],
    [120, 78, 45],
    [175, 130, 85],
    [95, 62, 38],
    [200, 160, 115],
    [140, 110, 80],
];
pub(super) const NEUTRAL: &[[u8; 3]] = &[
    [205, 195, 178],
    [170, 168, 165],
    [125, 125, 130],
    [215, 205, 190],
    [95, 98, 105],
    [160, 145, 125],
];
pub(super) const WHITE: &[[u8; 3]] = &[[238, 236, 230], [225, 225, 220], [210, 212, 215]];
pub(super) const DARK: &[[u8; 3]] = &[[45, 45, 50], [70, 70, 75], [30, 30, 35]];
pub(super) const GREEN: &[[u8; 3]] = &[[70, 120, 55], [95, 140, 70], [55, 95, 45], [120, 150, 80]];
pub(super) const FABRIC: &[[u8; 3]] = &[
    [150, 60, 55],
    [60, 80, 130],
    [120, 140, 110],
    [180, 150, 90],
    [100, 70, 110],
];
pub(super) const CARDBOARD: &[[u8; 3]] = &[[190, 150, 100], [170, 130, 85]];
pub(super) const METAL: &[[u8; 3]] = &[[160, 162, 165], [190, 192, 195]];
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
pub(super) fn color(rng: &mut ChaCha8Rng, palettes: &[&[[u8; 3]]]) -> [u8; 3] {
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
pub(super) fn shade(c: [u8; 3], f: f64) -> [u8; 3] {
    c.map(|v| (f64::from(v) * f).clamp(0.0, 255.0) as u8)
}

pub(super) fn make_materials(rooms: &[Room], rng: &mut ChaCha8Rng) -> Materials {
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
