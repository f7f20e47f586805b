//! A small procedural apartment in mpcat40 labels, for examples, benches and tests that need a
//! realistic map without a dataset (`cofl-data` generates the real training scenes).

use ndarray::Array2;

use cofl_geom::math::PixelPoint;
use cofl_geom::rasterize::{fill_disc, fill_rect, fill_rotated_rect, fill_thick_line};

/// mpcat40 indices used by [`apartment`].
pub mod label {
    /// Wall.
    pub const WALL: u16 = 1;
    /// Floor (free).
    pub const FLOOR: u16 = 2;
    /// Chair.
    pub const CHAIR: u16 = 3;
    /// Door (free).
    pub const DOOR: u16 = 4;
    /// Table.
    pub const TABLE: u16 = 5;
    /// Cabinet.
    pub const CABINET: u16 = 7;
    /// Sofa.
    pub const SOFA: u16 = 10;
    /// Bed.
    pub const BED: u16 = 11;
    /// Plant.
    pub const PLANT: u16 = 14;
}

/// A deterministic `n×n` apartment (n ≥ 32): outer walls, an interior wall with a doorway, a
/// partition with a gap, a sofa, a bed, a table with four chairs, a cabinet and plants; `seed`
/// jitters the furniture.
pub fn apartment(n: usize, seed: u64) -> Array2<u16> {
    use label::*;
    let n = n.max(32);
    let s = n as f64;
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut rnd = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let r: Vec<f64> = (0..12).map(|_| rnd()).collect();
    let j = |v: f64, k: usize| v + (r[k] - 0.5) * 0.04 * s;
    let p = PixelPoint::new;
    let t = (s / 112.0).max(1.0) * 2.0;
    let mut m = Array2::from_elem((n, n), WALL);
    let mut v = m.view_mut();
    let ok = "shapes are finite and inside the map";
    fill_rect(&mut v, p(t, t), p(s - t, s - t), FLOOR).expect(ok);
    // Interior wall with a doorway.
    let x = s * 0.5;
    fill_thick_line(&mut v, p(x, 0.0), p(x, s * 0.4), t, WALL).expect(ok);
    fill_thick_line(&mut v, p(x, s * 0.55), p(x, s), t, WALL).expect(ok);
    fill_rect(
        &mut v,
        p(x - t / 2.0, s * 0.4),
        p(x + t / 2.0, s * 0.55),
        DOOR,
    )
    .expect(ok);
    // Partition in the right half with a gap.
    let y = s * 0.68;
    fill_thick_line(&mut v, p(x, y), p(s * 0.7, y), t, WALL).expect(ok);
    fill_thick_line(&mut v, p(s * 0.82, y), p(s, y), t, WALL).expect(ok);
    // Furniture.
    fill_rotated_rect(
        &mut v,
        p(j(s * 0.78, 0), j(s * 0.2, 1)),
        s * 0.11,
        s * 0.04,
        0.1 * r[2],
        SOFA,
    )
    .expect(ok);
    fill_rotated_rect(
        &mut v,
        p(j(s * 0.8, 3), j(s * 0.85, 4)),
        s * 0.1,
        s * 0.07,
        0.0,
        BED,
    )
    .expect(ok);
    let (tx, ty) = (j(s * 0.25, 5), j(s * 0.7, 6));
    fill_rotated_rect(
        &mut v,
        p(tx, ty),
        s * 0.08,
        s * 0.05,
        0.3 * (r[7] - 0.5),
        TABLE,
    )
    .expect(ok);
    for (dx, dy) in [(-0.12, 0.0), (0.12, 0.0), (0.0, -0.09), (0.0, 0.09)] {
        fill_rect(
            &mut v,
            p(tx + dx * s - s * 0.02, ty + dy * s - s * 0.02),
            p(tx + dx * s + s * 0.02, ty + dy * s + s * 0.02),
            CHAIR,
        )
        .expect(ok);
    }
    fill_rect(&mut v, p(t, s * 0.15), p(t + s * 0.06, s * 0.35), CABINET).expect(ok);
    fill_disc(&mut v, p(j(s * 0.12, 8), j(s * 0.1, 9)), s * 0.03, PLANT).expect(ok);
    fill_disc(&mut v, p(j(s * 0.62, 10), j(s * 0.6, 11)), s * 0.025, PLANT).expect(ok);
    m
}

/// Categories [`random_floor_plan`] furnishes with (mpcat40 indices), with their size range in
/// fractions of the map side.
const FURNITURE: [(u16, f64, f64); 9] = [
    (label::SOFA, 0.10, 0.16),
    (label::BED, 0.12, 0.18),
    (label::TABLE, 0.06, 0.12),
    (label::CHAIR, 0.025, 0.04),
    (label::CABINET, 0.04, 0.10),
    (label::PLANT, 0.02, 0.035),
    (18, 0.03, 0.05), // toilet
    (15, 0.03, 0.05), // sink
    (31, 0.05, 0.12), // shelving
];

/// A random `h × w` floor plan (h, w ≥ 48): outer walls, one to three interior walls with
/// doorways, and 4–12 pieces of furniture of the categories above at random positions, sizes and
/// orientations (furniture may touch walls and each other). Deterministic in `seed`.
pub fn random_floor_plan(h: usize, w: usize, seed: u64) -> Array2<u16> {
    use label::*;
    let (h, w) = (h.max(48), w.max(48));
    let mut state = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(0xD1B5_4A32_D192_ED03)
        | 1;
    let mut rnd = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let (hf, wf) = (h as f64, w as f64);
    let s = hf.min(wf);
    let t = (s / 112.0).max(1.0) * 2.0;
    let p = PixelPoint::new;
    let ok = "shapes are finite and inside the map";
    let mut m = Array2::from_elem((h, w), WALL);
    let mut v = m.view_mut();
    fill_rect(&mut v, p(t, t), p(wf - t, hf - t), FLOOR).expect(ok);
    let walls = 1 + (rnd() * 3.0) as usize;
    for _ in 0..walls {
        let vertical = rnd() < 0.5;
        let (len, across) = if vertical { (hf, wf) } else { (wf, hf) };
        let at = across * (0.25 + 0.5 * rnd());
        let door = len * (0.15 + 0.7 * rnd());
        let half = s * (0.05 + 0.04 * rnd());
        let seg = |a: f64, b: f64| {
            if vertical {
                (p(at, a), p(at, b))
            } else {
                (p(a, at), p(b, at))
            }
        };
        let (a0, a1) = seg(0.0, door - half);
        let (b0, b1) = seg(door + half, len);
        fill_thick_line(&mut v, a0, a1, t, WALL).expect(ok);
        fill_thick_line(&mut v, b0, b1, t, WALL).expect(ok);
    }
    let pieces = 4 + (rnd() * 9.0) as usize;
    for _ in 0..pieces {
        let (lab, lo, hi) = FURNITURE[(rnd() * FURNITURE.len() as f64) as usize % FURNITURE.len()];
        let size = s * (lo + (hi - lo) * rnd());
        let aspect = 0.4 + 0.6 * rnd();
        let centre = p(wf * (0.08 + 0.84 * rnd()), hf * (0.08 + 0.84 * rnd()));
        if lab == PLANT {
            fill_disc(&mut v, centre, size / 2.0, lab).expect(ok);
        } else {
            let angle = if rnd() < 0.6 {
                0.0
            } else {
                (rnd() - 0.5) * std::f64::consts::PI
            };
            fill_rotated_rect(&mut v, centre, size / 2.0, size * aspect / 2.0, angle, lab)
                .expect(ok);
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{AnnotateParams, LabelMap, TargetSpec, annotate};

    #[test]
    fn apartment_is_annotatable_for_each_category() {
        let m = apartment(128, 3);
        let labels = LabelMap::mpcat40();
        for cat in ["sofa", "bed", "table", "chair", "cabinet", "plant", "door"] {
            let a = annotate(
                &m.view(),
                &labels,
                &TargetSpec::category(cat),
                &AnnotateParams::default(),
            )
            .unwrap();
            assert!(a.goal.source_count() > 0, "{cat}");
            assert!(a.reachable_count() > 128 * 128 / 2, "{cat}");
        }
        let chairs = annotate(
            &m.view(),
            &labels,
            &TargetSpec::category("chair"),
            &AnnotateParams::default(),
        )
        .unwrap();
        assert_eq!(chairs.goal.instances.len(), 4);
    }

    #[test]
    fn random_floor_plans_are_deterministic_and_furnished() {
        let a = random_floor_plan(96, 128, 11);
        assert_eq!(a, random_floor_plan(96, 128, 11));
        assert_ne!(a, random_floor_plan(96, 128, 12));
        let labels = LabelMap::mpcat40();
        let free = labels.free_mask(&a.view()).unwrap();
        let frac = free.iter().filter(|&&f| f).count() as f64 / (96.0 * 128.0);
        assert!((0.4..0.95).contains(&frac), "{frac}");
        assert!(!crate::goal::present_targets(&labels, &a.view()).is_empty());
    }
}
