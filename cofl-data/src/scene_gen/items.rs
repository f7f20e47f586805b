//! The furniture catalogue: one constructor per piece, drawing its realistic metric size and
//! height, its colour from the palettes of its category, and the details drawn on its top
//! (backrests, cushions, pillows, screens, basins). Half sizes and heights are metres.

use std::f64::consts::PI;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::label;
use super::materials::{CARDBOARD, DARK, FABRIC, GREEN, METAL, NEUTRAL, WHITE, WOOD, color, shade};
use super::placer::Item;
use crate::scene::Shape;

pub(super) fn chair_item(rng: &mut ChaCha8Rng, desk: bool) -> Item {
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

pub(super) fn armchair_item(rng: &mut ChaCha8Rng) -> Item {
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

pub(super) fn dining_table_item(rng: &mut ChaCha8Rng, round: bool, big: bool) -> Item {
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

pub(super) fn coffee_table_item(rng: &mut ChaCha8Rng) -> Item {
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

pub(super) fn desk_item(rng: &mut ChaCha8Rng) -> Item {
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

pub(super) fn sofa_item(rng: &mut ChaCha8Rng) -> Item {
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

pub(super) fn bed_item(rng: &mut ChaCha8Rng, double: bool) -> Item {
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

pub(super) fn nightstand_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE]);
    Item::new(
        label::CHEST_OF_DRAWERS,
        [rng.random_range(0.2..0.28), rng.random_range(0.18..0.22)],
        rng.random_range(0.45..0.65),
        Shape::Box,
        c,
    )
}

pub(super) fn dresser_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE]);
    Item::new(
        label::CHEST_OF_DRAWERS,
        [rng.random_range(0.4..0.6), rng.random_range(0.22..0.28)],
        rng.random_range(0.8..1.1),
        Shape::Box,
        c,
    )
}

pub(super) fn wardrobe_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE, NEUTRAL]);
    Item::new(
        label::CABINET,
        [rng.random_range(0.45..1.0), rng.random_range(0.28..0.32)],
        rng.random_range(1.9..2.2),
        Shape::Box,
        c,
    )
}

pub(super) fn sideboard_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE, NEUTRAL]);
    Item::new(
        label::CABINET,
        [rng.random_range(0.5..0.95), rng.random_range(0.2..0.25)],
        rng.random_range(0.5..0.9),
        Shape::Box,
        c,
    )
}

pub(super) fn small_cabinet_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WOOD, WHITE, NEUTRAL]);
    Item::new(
        label::CABINET,
        [rng.random_range(0.25..0.45), rng.random_range(0.18..0.3)],
        rng.random_range(0.7..1.9),
        Shape::Box,
        c,
    )
}

pub(super) fn shelving_item(rng: &mut ChaCha8Rng, shallow: bool) -> Item {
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

pub(super) fn plant_item(rng: &mut ChaCha8Rng, small: bool) -> Item {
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

pub(super) fn tv_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[DARK, METAL]);
    Item::new(
        label::TV_MONITOR,
        [rng.random_range(0.45..0.8), rng.random_range(0.04..0.07)],
        rng.random_range(0.6..1.2),
        Shape::Box,
        c,
    )
}

pub(super) fn counter_item(rng: &mut ChaCha8Rng, hx: f64, hy: f64, c: [u8; 3], sink: bool) -> Item {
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

pub(super) fn stool_item(rng: &mut ChaCha8Rng, bar: bool) -> Item {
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

pub(super) fn box_item(rng: &mut ChaCha8Rng) -> Item {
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

pub(super) fn floor_cushion_item(rng: &mut ChaCha8Rng) -> Item {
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

pub(super) fn bench_item(rng: &mut ChaCha8Rng, max_hx: f64) -> Item {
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

pub(super) fn fridge_item(rng: &mut ChaCha8Rng) -> Item {
    let c = color(rng, &[WHITE, METAL, DARK]);
    Item::new(
        label::APPLIANCES,
        [rng.random_range(0.3..0.45), rng.random_range(0.3..0.37)],
        rng.random_range(1.7..1.95),
        Shape::Box,
        c,
    )
}

pub(super) fn washer_item(rng: &mut ChaCha8Rng) -> Item {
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

pub(super) fn toilet_item(rng: &mut ChaCha8Rng) -> Item {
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

pub(super) fn sink_item(rng: &mut ChaCha8Rng) -> Item {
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

pub(super) fn bathtub_item(rng: &mut ChaCha8Rng) -> Item {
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
