//! Translation of a training example (data augmentation): the view's content moved by whole cells
//! of its grids, so that objects and goals sit at the view's border more often than the renders
//! put them there.
//!
//! A shift of `(dx, dy)` cells moves every pixel `(px, py)` to `(px + dx·c, py + dy·c)` (`c` pixels
//! a cell, the view's side over the grids' side), every normalized point `(u, v)` to
//! `(u + dx/g, v + dy/g)` (DESIGN.md: `u` along columns, `v` along rows) and every grid cell
//! `(i, j)` to `(i + dy, j + dx)`; field vectors are unchanged (a translation of the scene
//! translates its field). What leaves the view is dropped. What enters it has no content: the view
//! there repeats its border pixels (edge padding) and the semantic grid its border labels, the
//! goal grid holds nothing there and no query is kept there — the queries that stay inside are
//! kept with their targets and repeated in order to make up the count, so a batch keeps its shape.
//!
//! A shift is only drawn where it keeps the instruction true of the shifted view
//! ([`pick_shift`]): all of the goal stays inside, and under [`ShiftRule::Category`] no cell of the
//! instructed category leaves (an instance pushed out would change "the leftmost chair"); under
//! [`ShiftRule::Instances`] an instance of the category (an 8-connected group of its grid cells)
//! may be cut by the border but keeps at least half of its cells, so that objects cut by the
//! view's edge — where the goal beside them lies at the border — occur in training. The start and
//! the reference trajectory move with the scene and may leave the view (the field's losses do not
//! read them).

use cofl_geom::connected_components::{Connectivity, connected_components};
use ndarray::Array2;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::loader::Example;

/// What a drawn shift must keep inside the view besides the goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShiftRule {
    /// Every cell of the instructed category.
    #[default]
    Category,
    /// At least half of the cells of every instance (8-connected group of cells) of the
    /// instructed category: instances may be cut by the border, never removed.
    Instances,
}

/// Tries at drawing an admissible shift before the example is left as it is.
const TRIES: usize = 8;

/// Side of the example's grids (the goal grid's, else the semantic grid's; 0 where it has none),
/// or `None` where the two disagree or do not divide the square view.
fn grid_side(e: &Example) -> Option<usize> {
    let side = |v: usize| {
        let g = v.isqrt();
        (g * g == v).then_some(g)
    };
    let goal = side(e.goal_grid.len())?;
    let sem = side(e.semantic.len())?;
    let g = match (goal, sem) {
        (0, s) => s,
        (s, 0) => s,
        (a, b) if a == b => a,
        _ => return None,
    };
    let (w, h) = e.image.dimensions();
    if w != h || w == 0 {
        return None;
    }
    (g == 0 || w as usize % g == 0).then_some(g)
}

/// Cells of the grid (side `g`) that leave the view under a shift of `(dx, dy)` cells.
fn leaves(k: usize, g: usize, dx: i64, dy: i64) -> bool {
    let (i, j) = ((k / g) as i64 + dy, (k % g) as i64 + dx);
    !(0..g as i64).contains(&i) || !(0..g as i64).contains(&j)
}

/// Per instance of the instructed category (8-connected groups of the semantic grid's cells
/// labelled with one of `target_labels`), its cells, row-major indices.
fn instances(e: &Example, g: usize) -> Vec<Vec<usize>> {
    if g == 0 || e.semantic.len() != g * g {
        return Vec::new();
    }
    let mask = Array2::from_shape_fn((g, g), |(i, j)| {
        e.target_labels.contains(&e.semantic[i * g + j])
    });
    let Ok(cc) = connected_components(&mask.view(), Connectivity::Eight) else {
        return Vec::new();
    };
    let mut out = vec![Vec::new(); cc.components.len()];
    for ((i, j), &l) in cc.labels.indexed_iter() {
        if l > 0 {
            out[l as usize - 1].push(i * g + j);
        }
    }
    out
}

/// The shift `(dx, dy)` in cells (pixels where the example has no grid) that the example drawn
/// with `seed` gets: none for half of the seeds; otherwise each component uniform in `[−K, K]`
/// with `K = ⌊max_fraction · g⌋` (`g` the grid's side, or the view's in pixels), redrawn up to
/// eight times until all of the goal grid's mass stays inside, the instructed category stays
/// inside as `rule` says (every cell labelled with one of the example's `target_labels`, or at
/// least half of every instance's cells) and at least half of the queries do. `None` when no
/// draw is admissible, `max_fraction ≤ 0`, or the view is not square or its grids disagree.
pub fn pick_shift(
    e: &Example,
    max_fraction: f64,
    rule: ShiftRule,
    seed: u64,
) -> Option<(i64, i64)> {
    let g = grid_side(e)?;
    let side = if g == 0 { e.image.width() as usize } else { g };
    let k = (max_fraction.clamp(0.0, 1.0) * side as f64).floor() as i64;
    if k == 0 {
        return None;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5348_4946_545F_4155);
    if !rng.random_bool(0.5) {
        return None;
    }
    let step = 1.0 / side as f32;
    let parts = match rule {
        ShiftRule::Instances => instances(e, g),
        ShiftRule::Category => Vec::new(),
    };
    for _ in 0..TRIES {
        let (dx, dy) = (rng.random_range(-k..=k), rng.random_range(-k..=k));
        if dx == 0 && dy == 0 {
            continue;
        }
        let goal_stays = g == 0
            || e.goal_grid
                .iter()
                .enumerate()
                .all(|(c, &m)| m == 0.0 || !leaves(c, g, dx, dy));
        let targets_stay = g == 0
            || match rule {
                ShiftRule::Category => e
                    .semantic
                    .iter()
                    .enumerate()
                    .all(|(c, l)| !e.target_labels.contains(l) || !leaves(c, g, dx, dy)),
                ShiftRule::Instances => parts.iter().all(|cells| {
                    let inside = cells.iter().filter(|&&c| !leaves(c, g, dx, dy)).count();
                    2 * inside >= cells.len()
                }),
            };
        let kept = e
            .queries
            .iter()
            .filter(|q| inside(moved(q, dx, dy, step)))
            .count();
        if goal_stays && targets_stay && 2 * kept >= e.queries.len() {
            return Some((dx, dy));
        }
    }
    None
}

fn moved(p: &[f32; 2], dx: i64, dy: i64, step: f32) -> [f32; 2] {
    [p[0] + dx as f32 * step, p[1] + dy as f32 * step]
}

fn inside(p: [f32; 2]) -> bool {
    (0.0..1.0).contains(&p[0]) && (0.0..1.0).contains(&p[1])
}

/// A row-major `g × g` grid moved by `(dx, dy)` cells; entering cells take `fill(source)`, the
/// value at the source cell clamped into the grid.
fn shift_grid<T: Copy>(grid: &[T], g: usize, dx: i64, dy: i64, fill: impl Fn(T) -> T) -> Vec<T> {
    let clamp = |v: i64| v.clamp(0, g as i64 - 1) as usize;
    (0..grid.len())
        .map(|k| {
            let (si, sj) = ((k / g) as i64 - dy, (k % g) as i64 - dx);
            let v = grid[clamp(si) * g + clamp(sj)];
            if clamp(si) as i64 == si && clamp(sj) as i64 == sj {
                v
            } else {
                fill(v)
            }
        })
        .collect()
}

impl Example {
    /// The example translated by `(dx, dy)` cells of its grids (pixels where it has none; see
    /// the module docs). The view must be square and its grids must divide it ([`pick_shift`]
    /// only draws shifts for such examples); otherwise, or when no query stays inside, the
    /// example is returned as it is.
    pub fn shifted(&self, dx: i64, dy: i64) -> Example {
        let Some(g) = grid_side(self) else {
            return self.clone();
        };
        let w = self.image.width() as usize;
        let (side, cell) = if g == 0 { (w, 1) } else { (g, w / g) };
        let step = 1.0 / side as f32;
        let kept: Vec<([f32; 2], [f32; 2])> = self
            .queries
            .iter()
            .zip(&self.targets)
            .map(|(q, t)| (moved(q, dx, dy, step), *t))
            .filter(|(q, _)| inside(*q))
            .collect();
        if kept.is_empty() && !self.queries.is_empty() {
            return self.clone();
        }
        let n = self.queries.len();
        let (queries, targets) = (0..n).map(|i| kept[i % kept.len()]).unzip();
        let (ox, oy) = (dx * cell as i64, dy * cell as i64);
        let last = w as i64 - 1;
        let image = image::RgbImage::from_fn(w as u32, w as u32, |x, y| {
            let sx = (x as i64 - ox).clamp(0, last) as u32;
            let sy = (y as i64 - oy).clamp(0, last) as u32;
            *self.image.get_pixel(sx, sy)
        });
        let point = |p: &[f32; 2]| moved(p, dx, dy, step);
        let grid = |v: &[f32]| {
            if g == 0 {
                v.to_vec()
            } else {
                shift_grid(v, g, dx, dy, |_| 0.0)
            }
        };
        Example {
            id: self.id.clone(),
            image,
            instruction: self.instruction.clone(),
            start: [
                self.start[0] + dx as f64 / side as f64,
                self.start[1] + dy as f64 / side as f64,
            ],
            trajectory: self.trajectory.iter().map(point).collect(),
            queries,
            targets,
            goal_grid: grid(&self.goal_grid),
            semantic: if g == 0 {
                self.semantic.clone()
            } else {
                shift_grid(&self.semantic, g, dx, dy, |l| l)
            },
            target_labels: self.target_labels.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, RgbImage};

    fn close(a: &[[f32; 2]], b: &[[f32; 2]]) {
        assert_eq!(a.len(), b.len());
        for (p, q) in a.iter().zip(b) {
            assert!(
                (p[0] - q[0]).abs() < 1e-6 && (p[1] - q[1]).abs() < 1e-6,
                "{a:?} vs {b:?}"
            );
        }
    }

    /// An 8 × 8 view over a 4 × 4 grid (2 pixels a cell).
    fn example() -> Example {
        let mut goal = vec![0.0; 16];
        goal[5] = 1.0; // cell (1, 1)
        let mut semantic = vec![0u16; 16];
        semantic[6] = 3; // cell (1, 2): the instructed category
        Example {
            id: "s/0".into(),
            image: RgbImage::from_fn(8, 8, |x, y| Rgb([x as u8, y as u8, 7])),
            instruction: "go to the left side of the chair".into(),
            start: [0.25, 0.5],
            trajectory: vec![[0.25, 0.5], [0.3, 0.3]],
            queries: vec![[0.1, 0.1], [0.9, 0.1], [0.5, 0.6], [0.2, 0.8]],
            targets: vec![[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]],
            goal_grid: goal,
            semantic,
            target_labels: vec![3],
        }
    }

    #[test]
    fn every_part_moves_by_whole_cells_and_the_border_is_repeated() {
        let e = example();
        let s = e.shifted(1, -1); // one cell right, one up
        // Pixel (x, y) shows the source pixel (x − 2, y + 2), clamped into the view.
        assert_eq!(s.image.get_pixel(4, 1), &Rgb([2, 3, 7]));
        assert_eq!(
            s.image.get_pixel(0, 0),
            &Rgb([0, 2, 7]),
            "left strip repeats column 0"
        );
        assert_eq!(
            s.image.get_pixel(5, 7),
            &Rgb([3, 7, 7]),
            "bottom strip repeats row 7"
        );
        assert_eq!(s.goal_grid[2], 1.0, "goal (1, 1) → (0, 2)");
        assert_eq!(s.goal_grid.iter().sum::<f32>(), 1.0);
        assert_eq!(s.semantic[3], 3, "category (1, 2) → (0, 3)");
        assert_eq!(s.start, [0.5, 0.25]);
        close(&s.trajectory, &[[0.5, 0.25], [0.55, 0.05]]);
        // [0.9, 0.1] leaves on both sides; [0.1, 0.1] leaves at the top; the two that stay are
        // repeated in order.
        close(
            &s.queries,
            &[[0.75, 0.35], [0.45, 0.55], [0.75, 0.35], [0.45, 0.55]],
        );
        assert_eq!(
            s.targets,
            vec![[-1.0, 0.0], [0.0, -1.0], [-1.0, 0.0], [0.0, -1.0]]
        );
        assert_eq!(
            (s.instruction, s.target_labels),
            (e.instruction, e.target_labels)
        );
    }

    #[test]
    fn a_shift_and_its_inverse_give_the_inside_back() {
        let e = example();
        let back = e.shifted(-1, 0).shifted(1, 0);
        // Columns 2.. of the view and grid columns 1.. are the example's own.
        for y in 0..8 {
            for x in 2..8 {
                assert_eq!(back.image.get_pixel(x, y), e.image.get_pixel(x, y));
            }
        }
        assert_eq!(back.goal_grid, e.goal_grid);
        assert_eq!(back.semantic, e.semantic);
    }

    #[test]
    fn drawn_shifts_keep_the_goal_and_the_category_inside() {
        let e = example();
        let mut drawn = 0;
        for seed in 0..400u64 {
            if let Some((dx, dy)) = pick_shift(
                &e,
                0.5,
                ShiftRule::Category,
                seed.wrapping_mul(0x9E37_79B9_7F4A_7C15),
            ) {
                drawn += 1;
                assert!((dx, dy) != (0, 0) && dx.abs() <= 2 && dy.abs() <= 2);
                let s = e.shifted(dx, dy);
                assert_eq!(s.goal_grid.iter().sum::<f32>(), 1.0, "({dx}, {dy})");
                assert_eq!(
                    s.semantic.iter().filter(|&&l| l == 3).count(),
                    1,
                    "({dx}, {dy})"
                );
            }
        }
        // Half the seeds draw; a few of those find no admissible shift in eight tries.
        assert!((150..=250).contains(&drawn), "{drawn}");
        assert_eq!(pick_shift(&e, 0.0, ShiftRule::Category, 1), None);
        assert_eq!(
            pick_shift(&e, 0.2, ShiftRule::Category, 1),
            None,
            "⌊0.2 · 4⌋ = 0 cells"
        );
    }

    #[test]
    fn an_example_whose_grids_disagree_is_left_as_it_is() {
        let mut e = example();
        e.semantic = vec![0; 9];
        for rule in [ShiftRule::Category, ShiftRule::Instances] {
            assert!((0..64).all(|s| pick_shift(&e, 0.5, rule, s).is_none()));
        }
        assert_eq!(e.shifted(1, 0).queries, e.queries);
    }

    #[test]
    fn the_instance_rule_cuts_instances_but_never_removes_one() {
        // An 8 × 8 grid over a 16-pixel view: the goal at (3, 3); the category in two instances,
        // a 2 × 2 block at rows 3–4, columns 5–6 and a single cell at (6, 1).
        let g = 8;
        let mut goal = vec![0.0; g * g];
        goal[3 * g + 3] = 1.0;
        let mut semantic = vec![0u16; g * g];
        for k in [3 * g + 5, 3 * g + 6, 4 * g + 5, 4 * g + 6, 6 * g + 1] {
            semantic[k] = 3;
        }
        let e = Example {
            image: RgbImage::from_fn(16, 16, |x, y| Rgb([x as u8, y as u8, 0])),
            queries: vec![[0.45, 0.45]; 4],
            targets: vec![[1.0, 0.0]; 4],
            goal_grid: goal,
            semantic,
            ..example()
        };
        let blocks = instances(&e, g);
        assert_eq!(blocks.len(), 2);
        let (mut cut, mut drawn) = (0, 0);
        for seed in 0..2000u64 {
            let seed = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let Some((dx, dy)) = pick_shift(&e, 0.5, ShiftRule::Instances, seed) else {
                continue;
            };
            drawn += 1;
            let s = e.shifted(dx, dy);
            assert_eq!(s.goal_grid.iter().sum::<f32>(), 1.0, "({dx}, {dy})");
            for b in &blocks {
                let inside = b.iter().filter(|&&c| !leaves(c, g, dx, dy)).count();
                assert!(2 * inside >= b.len(), "({dx}, {dy}) removes an instance");
                cut += usize::from(inside < b.len());
            }
        }
        assert!(drawn > 500, "{drawn}");
        assert!(cut > 0, "no draw cut an instance");
        // Where the category rule draws, it never cuts.
        for seed in 0..2000u64 {
            if let Some((dx, dy)) = pick_shift(&e, 0.5, ShiftRule::Category, seed) {
                assert!(blocks.iter().flatten().all(|&c| !leaves(c, g, dx, dy)));
            }
        }
    }
}
