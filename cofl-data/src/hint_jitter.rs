//! Hint jitter (data augmentation for a field trained on painted goal cells): the true goal's
//! cells degraded the way a goal grounder's painted cells differ from them, so that the field
//! learns to follow a hint that is a little too large, too small or one cell off.
//!
//! Measured on the shipped pipeline's validation episodes (round 16 of `models/cofl-tiny/
//! TRAINING.md`): where the grounder's most probable cell is a goal cell, its painted cells have
//! a precision of 73 % and a recall of 75 % against the true goal cells, and the extra cells lie
//! beside the true ones. [`jitter_cells`] draws that kind of error: each goal cell is dropped with
//! probability [`DROP`], each cell 8-adjacent to the goal added with probability [`GROW`], and with
//! probability [`SHIFT`] the whole result moves one cell in one of the eight directions. A hint
//! never vanishes: where every cell would be lost, the goal's cells are kept as they were.

use rand::{Rng, RngExt};

/// Probability that a goal cell is left out.
pub const DROP: f64 = 0.25;
/// Probability that a cell 8-adjacent to a goal cell (and not one itself) is painted too.
pub const GROW: f64 = 0.15;
/// Probability that the whole hint moves by one cell.
pub const SHIFT: f64 = 0.2;

/// The eight neighbours' offsets.
const NEIGHBOURS: [(isize, isize); 8] = [
    (-1, -1),
    (-1, 0),
    (-1, 1),
    (0, -1),
    (0, 1),
    (1, -1),
    (1, 0),
    (1, 1),
];

/// The cell `(i + di, j + dj)` of a `g × g` grid, if it is inside.
fn offset(g: usize, i: usize, j: usize, (di, dj): (isize, isize)) -> Option<usize> {
    let (r, c) = (i.checked_add_signed(di)?, j.checked_add_signed(dj)?);
    (r < g && c < g).then_some(r * g + c)
}

/// `cells` (row-major, `g × g`) jittered as the module docs say. A `cells` of the wrong length or
/// without a `true` is returned unchanged.
pub fn jitter_cells<R: Rng + ?Sized>(cells: &[bool], g: usize, rng: &mut R) -> Vec<bool> {
    if g == 0 || cells.len() != g * g || !cells.contains(&true) {
        return cells.to_vec();
    }
    let mut out = vec![false; g * g];
    for k in 0..g * g {
        let (i, j) = (k / g, k % g);
        out[k] = if cells[k] {
            !rng.random_bool(DROP)
        } else {
            let beside = NEIGHBOURS
                .iter()
                .any(|&d| offset(g, i, j, d).is_some_and(|n| cells[n]));
            beside && rng.random_bool(GROW)
        };
    }
    if rng.random_bool(SHIFT) {
        let d = NEIGHBOURS[rng.random_range(0..NEIGHBOURS.len())];
        let mut moved = vec![false; g * g];
        for k in (0..g * g).filter(|&k| out[k]) {
            if let Some(n) = offset(g, k / g, k % g, d) {
                moved[n] = true;
            }
        }
        out = moved;
    }
    if out.contains(&true) {
        out
    } else {
        cells.to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn chebyshev(g: usize, a: usize, b: usize) -> usize {
        (a / g).abs_diff(b / g).max((a % g).abs_diff(b % g))
    }

    fn blob(g: usize) -> Vec<bool> {
        // An L-shaped goal of 7 cells, one of them on the grid's edge.
        let mut c = vec![false; g * g];
        for k in [
            2 * g + 3,
            2 * g + 4,
            2 * g + 5,
            3 * g + 3,
            4 * g + 3,
            5 * g + 3,
            5 * g,
        ] {
            c[k] = true;
        }
        c
    }

    #[test]
    fn jittered_hints_stay_near_the_goal_and_never_vanish() {
        let g = 8;
        let cells = blob(g);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut changed = 0;
        for _ in 0..500 {
            let j = jitter_cells(&cells, g, &mut rng);
            assert_eq!(j.len(), g * g);
            assert!(j.contains(&true));
            for k in (0..g * g).filter(|&k| j[k]) {
                let near = (0..g * g)
                    .filter(|&m| cells[m])
                    .map(|m| chebyshev(g, k, m))
                    .min()
                    .unwrap();
                // One cell for the growth, one for the move.
                assert!(near <= 2, "cell {k} is {near} cells from the goal");
            }
            changed += usize::from(j != cells);
        }
        assert!(changed > 400, "{changed} of 500 jittered hints differ");
    }

    #[test]
    fn precision_and_recall_match_the_rates() {
        // Without the move, recall is 1 − DROP and every added cell is a neighbour.
        let g = 16;
        let cells = blob(g);
        let goal: Vec<usize> = (0..g * g).filter(|&k| cells[k]).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (mut kept, mut painted, mut draws) = (0usize, 0usize, 0usize);
        for _ in 0..4000 {
            let j = jitter_cells(&cells, g, &mut rng);
            kept += goal.iter().filter(|&&k| j[k]).count();
            painted += j.iter().filter(|&&v| v).count();
            draws += 1;
        }
        let recall = kept as f64 / (draws * goal.len()) as f64;
        let precision = kept as f64 / painted as f64;
        // Recall: (1 − DROP) unmoved, lower after a move (a moved cell lands on the goal only
        // where the goal continues in that direction).
        assert!((0.55..0.76).contains(&recall), "recall {recall}");
        assert!((0.35..0.8).contains(&precision), "precision {precision}");
    }

    #[test]
    fn degenerate_inputs_come_back_unchanged_and_draws_are_seeded() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert_eq!(jitter_cells(&[false; 16], 4, &mut rng), vec![false; 16]);
        assert_eq!(jitter_cells(&[true; 15], 4, &mut rng), vec![true; 15]);
        assert!(jitter_cells(&[], 0, &mut rng).is_empty());
        let cells = blob(8);
        let a = jitter_cells(&cells, 8, &mut ChaCha8Rng::seed_from_u64(5));
        let b = jitter_cells(&cells, 8, &mut ChaCha8Rng::seed_from_u64(5));
        assert_eq!(a, b);
    }
}
