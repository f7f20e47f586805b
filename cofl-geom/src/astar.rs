//! A* on an occupancy grid for the planner baseline (the paper's Appendix C.2).
//!
//! 8-neighbourhood with step costs 1 and √2 and the octile heuristic (admissible and consistent,
//! so the path is a shortest one). Obstacles are inflated by a radius: a cell is blocked when its
//! centre lies within `inflation_radius` cells of an obstacle cell's centre. A start or goal that
//! is blocked is snapped to the nearest traversable cell (Euclidean, ties to the first cell in
//! raster order).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use ndarray::{Array2, ArrayView2};

use crate::distance_transform::distance_to_obstacles;
use crate::error::{GeomError, Result, check_nonempty};
use crate::math::{Cell, NEIGHBORS_8};

/// Settings of [`astar_grid`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AstarParams {
    /// Obstacle inflation radius in cells (0 = none).
    pub inflation_radius: f64,
    /// Whether a diagonal move may pass between two blocked edge neighbours' corners. Off by
    /// default: a diagonal step needs both edge neighbours it passes to be traversable.
    pub allow_corner_cutting: bool,
}

impl Default for AstarParams {
    fn default() -> Self {
        Self {
            inflation_radius: 0.0,
            allow_corner_cutting: false,
        }
    }
}

/// A path found by [`astar_grid`].
#[derive(Debug, Clone, PartialEq)]
pub struct GridPath {
    /// Cells from the (snapped) start to the (snapped) goal, both included.
    pub cells: Vec<Cell>,
    /// Length in cells (sum of 1 / √2 steps).
    pub length: f64,
    /// The start actually used (after snapping).
    pub start: Cell,
    /// The goal actually used (after snapping).
    pub goal: Cell,
}

/// The traversable cells of `occupancy` (`true` = obstacle) after inflating obstacles by `radius`
/// cells.
pub fn inflate_obstacles(occupancy: &ArrayView2<bool>, radius: f64) -> Result<Array2<bool>> {
    check_nonempty("occupancy", occupancy.dim())?;
    if !(radius.is_finite() && radius >= 0.0) {
        return Err(GeomError::InvalidParameter {
            name: "inflation_radius",
            value: radius,
            reason: "must be finite and non-negative",
        });
    }
    let free = occupancy.mapv(|o| !o);
    if radius == 0.0 {
        return Ok(free);
    }
    let d = distance_to_obstacles(&free.view())?;
    Ok(d.mapv(|v| v as f64 > radius))
}

/// The traversable cell nearest to `cell` (itself when traversable); `None` when none is.
pub fn nearest_traversable(traversable: &ArrayView2<bool>, cell: Cell) -> Option<Cell> {
    if traversable.get(cell).copied().unwrap_or(false) {
        return Some(cell);
    }
    let mut best: Option<(usize, Cell)> = None;
    for ((r, c), &t) in traversable.indexed_iter() {
        if t {
            let d = r.abs_diff(cell.0).pow(2) + c.abs_diff(cell.1).pow(2);
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, (r, c)));
            }
        }
    }
    best.map(|(_, c)| c)
}

fn check_cell(what: &'static str, cell: Cell, shape: (usize, usize)) -> Result<()> {
    if cell.0 >= shape.0 || cell.1 >= shape.1 {
        return Err(GeomError::OutOfBounds {
            what,
            row: cell.0,
            col: cell.1,
            rows: shape.0,
            cols: shape.1,
        });
    }
    Ok(())
}

fn octile(a: Cell, b: Cell) -> f64 {
    let dr = a.0.abs_diff(b.0) as f64;
    let dc = a.1.abs_diff(b.1) as f64;
    let (hi, lo) = if dr > dc { (dr, dc) } else { (dc, dr) };
    (hi - lo) + lo * std::f64::consts::SQRT_2
}

/// Shortest 8-connected path on `occupancy` (`true` = obstacle) from `start` to `goal`.
///
/// `Ok(None)` when the goal cannot be reached. Errors: an empty grid, a start or goal outside it,
/// an invalid inflation radius, or no traversable cell at all.
pub fn astar_grid(
    occupancy: &ArrayView2<bool>,
    start: Cell,
    goal: Cell,
    params: &AstarParams,
) -> Result<Option<GridPath>> {
    let shape = occupancy.dim();
    check_nonempty("occupancy", shape)?;
    check_cell("start", start, shape)?;
    check_cell("goal", goal, shape)?;
    let free = inflate_obstacles(occupancy, params.inflation_radius)?;
    let no_free = || GeomError::NoFreeCell {
        what: "inflated occupancy grid",
    };
    let start = nearest_traversable(&free.view(), start).ok_or_else(no_free)?;
    let goal = nearest_traversable(&free.view(), goal).ok_or_else(no_free)?;

    let (h, w) = shape;
    let idx = |c: Cell| c.0 * w + c.1;
    let mut g = vec![f64::INFINITY; h * w];
    let mut parent = vec![u32::MAX; h * w];
    let mut closed = vec![false; h * w];
    let mut heap = BinaryHeap::new();
    g[idx(start)] = 0.0;
    heap.push(Reverse((octile(start, goal).to_bits(), idx(start) as u32)));
    while let Some(Reverse((_, i))) = heap.pop() {
        let i = i as usize;
        if closed[i] {
            continue;
        }
        closed[i] = true;
        let cur = (i / w, i % w);
        if cur == goal {
            break;
        }
        for &(dr, dc, len) in &NEIGHBORS_8 {
            let (nr, nc) = (cur.0 as isize + dr, cur.1 as isize + dc);
            if nr < 0 || nc < 0 || nr >= h as isize || nc >= w as isize {
                continue;
            }
            let next = (nr as usize, nc as usize);
            if !free[next] {
                continue;
            }
            let diagonal = dr != 0 && dc != 0;
            if diagonal
                && !params.allow_corner_cutting
                && (!free[[cur.0, next.1]] || !free[[next.0, cur.1]])
            {
                continue;
            }
            let j = idx(next);
            let ng = g[i] + len;
            if ng < g[j] {
                g[j] = ng;
                parent[j] = i as u32;
                heap.push(Reverse(((ng + octile(next, goal)).to_bits(), j as u32)));
            }
        }
    }
    let gi = idx(goal);
    if !g[gi].is_finite() {
        return Ok(None);
    }
    let mut cells = vec![goal];
    let mut cur = gi;
    while parent[cur] != u32::MAX {
        cur = parent[cur] as usize;
        cells.push((cur / w, cur % w));
    }
    cells.reverse();
    Ok(Some(GridPath {
        cells,
        length: g[gi],
        start,
        goal,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_and_diagonal_paths_have_octile_length() {
        let occ = Array2::from_elem((10, 10), false);
        let p = astar_grid(&occ.view(), (0, 0), (9, 4), &AstarParams::default())
            .unwrap()
            .unwrap();
        assert!((p.length - (5.0 + 4.0 * std::f64::consts::SQRT_2)).abs() < 1e-12);
        assert_eq!(p.cells.first(), Some(&(0, 0)));
        assert_eq!(p.cells.last(), Some(&(9, 4)));
    }

    #[test]
    fn goes_around_a_wall_and_reports_unreachable() {
        let mut occ = Array2::from_elem((7, 7), false);
        for r in 0..6 {
            occ[[r, 3]] = true;
        }
        let p = astar_grid(&occ.view(), (0, 0), (0, 6), &AstarParams::default())
            .unwrap()
            .unwrap();
        assert!(p.cells.iter().all(|&c| !occ[c]));
        assert!(p.cells.iter().any(|&c| c.0 == 6));
        occ[[6, 3]] = true;
        assert_eq!(
            astar_grid(&occ.view(), (0, 0), (0, 6), &AstarParams::default()).unwrap(),
            None
        );
    }

    #[test]
    fn inflation_and_snapping() {
        let mut occ = Array2::from_elem((9, 9), false);
        occ[[4, 4]] = true;
        let params = AstarParams {
            inflation_radius: 1.5,
            ..AstarParams::default()
        };
        let free = inflate_obstacles(&occ.view(), 1.5).unwrap();
        assert!(!free[[5, 5]] && free[[6, 4]]);
        // A start inside the inflated obstacle is snapped out of it.
        let p = astar_grid(&occ.view(), (4, 4), (0, 0), &params)
            .unwrap()
            .unwrap();
        assert!(free[p.start]);
        assert_eq!(p.start, (2, 4));
    }

    #[test]
    fn no_corner_cutting_by_default() {
        let mut occ = Array2::from_elem((2, 2), false);
        occ[[0, 1]] = true;
        occ[[1, 0]] = true;
        assert_eq!(
            astar_grid(&occ.view(), (0, 0), (1, 1), &AstarParams::default()).unwrap(),
            None
        );
        let cut = AstarParams {
            allow_corner_cutting: true,
            ..AstarParams::default()
        };
        assert!(
            astar_grid(&occ.view(), (0, 0), (1, 1), &cut)
                .unwrap()
                .is_some()
        );
    }

    #[test]
    fn bad_input() {
        let occ = Array2::from_elem((3, 3), true);
        assert!(matches!(
            astar_grid(&occ.view(), (0, 0), (2, 2), &AstarParams::default()),
            Err(GeomError::NoFreeCell { .. })
        ));
        let occ = Array2::from_elem((3, 3), false);
        assert!(matches!(
            astar_grid(&occ.view(), (3, 0), (2, 2), &AstarParams::default()),
            Err(GeomError::OutOfBounds { what: "start", .. })
        ));
        let bad = AstarParams {
            inflation_radius: f64::NAN,
            ..AstarParams::default()
        };
        assert!(astar_grid(&occ.view(), (0, 0), (2, 2), &bad).is_err());
    }
}
