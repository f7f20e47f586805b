//! Reachability on occupancy grids by breadth-first search over 4-connected cells: snapping a
//! point out of an inflated obstacle without crossing a wall, and the reachable cell nearest a
//! target. Planners use them to turn a start and a goal into cells that A* can connect.

use ndarray::Array2;

use crate::math::Cell;

/// The free cell nearest to `start` (fewest 4-connected steps; ties: first found) among those
/// reachable from it without entering a `walls` cell: a start inside an obstacle's inflation
/// margin snaps out on its own side of a thin wall, never through it. `None` when no free cell is
/// reachable so (e.g. the start lies inside a wall).
pub fn snap_within_walls(walls: &Array2<bool>, free: &Array2<bool>, start: Cell) -> Option<Cell> {
    let (h, w) = free.dim();
    if start.0 >= h || start.1 >= w || walls[start] {
        return None;
    }
    let mut seen = Array2::from_elem((h, w), false);
    let mut queue = std::collections::VecDeque::from([start]);
    seen[start] = true;
    while let Some(c) = queue.pop_front() {
        if free[c] {
            return Some(c);
        }
        let (r, cc) = c;
        for n in [
            (r.wrapping_sub(1), cc),
            (r + 1, cc),
            (r, cc.wrapping_sub(1)),
            (r, cc + 1),
        ] {
            if n.0 < h && n.1 < w && !walls[n] && !seen[n] {
                seen[n] = true;
                queue.push_back(n);
            }
        }
    }
    None
}

/// The cell reachable from `start` through 4-connected free cells (the set A* with 8 neighbours
/// and no corner cutting reaches) nearest to `target` (Euclidean; ties: first in raster order).
pub fn nearest_reachable(free: &Array2<bool>, start: Cell, target: Cell) -> Cell {
    let (h, w) = free.dim();
    let mut seen = Array2::from_elem((h, w), false);
    let mut queue = std::collections::VecDeque::from([start]);
    seen[start] = true;
    let d2 = |c: Cell| {
        let (dr, dc) = (c.0 as f64 - target.0 as f64, c.1 as f64 - target.1 as f64);
        dr * dr + dc * dc
    };
    let mut best = (d2(start), start);
    while let Some(c) = queue.pop_front() {
        let d = d2(c);
        if d < best.0 || (d == best.0 && c < best.1) {
            best = (d, c);
        }
        let (r, cc) = c;
        let nbrs = [
            (r.wrapping_sub(1), cc),
            (r + 1, cc),
            (r, cc.wrapping_sub(1)),
            (r, cc + 1),
        ];
        for n in nbrs {
            if n.0 < h && n.1 < w && free[n] && !seen[n] {
                seen[n] = true;
                queue.push_back(n);
            }
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::astar::nearest_traversable;

    #[test]
    fn the_start_snaps_out_on_its_own_side_of_a_wall() {
        // A one-cell wall at column 5; its inflation blocks columns 3..=7. The start at column 6
        // is nearer to the free column 2 across the wall than to the free column 8 on its side.
        let walls = Array2::from_shape_fn((5, 12), |(_, c)| c == 5);
        let free = Array2::from_shape_fn((5, 12), |(_, c)| !(3..=7).contains(&c));
        assert_eq!(nearest_traversable(&free.view(), (2, 4)), Some((2, 2)));
        assert_eq!(snap_within_walls(&walls, &free, (2, 4)), Some((2, 2)));
        assert_eq!(snap_within_walls(&walls, &free, (2, 6)), Some((2, 8)));
        // Euclidean snapping from column 6 would pick column 8 too, but from column 6 with the
        // free side further away it would cross: free only at columns 0..=2 and 11.
        let free = Array2::from_shape_fn((5, 12), |(_, c)| c <= 2 || c == 11);
        assert_eq!(nearest_traversable(&free.view(), (2, 6)), Some((2, 2)));
        assert_eq!(snap_within_walls(&walls, &free, (2, 6)), Some((2, 11)));
        // A start inside the wall, or walled in with no free cell: no snap.
        assert_eq!(snap_within_walls(&walls, &free, (2, 5)), None);
        let boxed = Array2::from_shape_fn((5, 12), |(r, c)| r == 0 || r == 4 || c == 5 || c == 9);
        let free = Array2::from_shape_fn((5, 12), |(_, c)| c <= 2);
        assert_eq!(snap_within_walls(&boxed, &free, (2, 7)), None);
    }

    #[test]
    fn nearest_reachable_stays_in_the_start_component() {
        // A wall splits the grid; the target lies beyond it.
        let mut free = Array2::from_elem((5, 7), true);
        for r in 0..5 {
            free[[r, 3]] = false;
        }
        assert_eq!(nearest_reachable(&free, (2, 0), (2, 6)), (2, 2));
        // Reachable target: itself.
        assert_eq!(nearest_reachable(&free, (0, 0), (4, 1)), (4, 1));
        // Open a door: the target becomes reachable.
        free[[4, 3]] = true;
        assert_eq!(nearest_reachable(&free, (2, 0), (2, 6)), (2, 6));
    }
}
