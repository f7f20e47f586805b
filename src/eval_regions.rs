//! Scores that tell whether a learned field knows where the goal is: the angular error split by
//! region of the evaluation grid (inside obstacles, free space along the reference path, free
//! space near the goal) and a goal-localisation error (where the predicted field comes to rest).
//!
//! The full-grid AE of the paper is dominated by obstacle cells (about two thirds of a view),
//! whose escape vectors are local and easy; the regions separate them from the part of the field
//! that needs the instruction.

use anyhow::Result;
use ndarray::{Array2, Array3};
use serde::Serialize;

use cofl_metrics::{angular_error_masked_deg, cell_index, distance_to_polyline};
use cofl_rollout::grid_node_point;

use crate::methods::Episode;

/// Half width of the "along the path" band, normalized units.
pub const PATH_BAND: f64 = 0.05;
/// Radius of the "near the goal" region, normalized units (the FGE success radius).
pub const GOAL_RADIUS: f64 = 0.1;

/// The regions of a `g × g` evaluation grid for one episode (disjoint).
#[derive(Debug, Clone)]
pub struct RegionMasks {
    /// Nodes inside obstacles.
    pub obstacle: Array2<bool>,
    /// Free nodes within [`PATH_BAND`] of τ* and farther than [`GOAL_RADIUS`] from its end.
    pub path: Array2<bool>,
    /// Free nodes within [`GOAL_RADIUS`] of τ*'s end.
    pub goal: Array2<bool>,
}

impl RegionMasks {
    /// The regions of `ep` on a `g × g` node grid (nodes at [`grid_node_point`]).
    pub fn new(ep: &Episode, g: usize) -> Self {
        let (h, w) = ep.obstacles.dim();
        let goal = ep.reference.last().copied().unwrap_or(ep.start);
        let mut m = Self {
            obstacle: Array2::from_elem((g, g), false),
            path: Array2::from_elem((g, g), false),
            goal: Array2::from_elem((g, g), false),
        };
        for i in 0..g {
            for j in 0..g {
                let p = grid_node_point(i, j, g);
                if ep.obstacles[cell_index(p, h, w)] {
                    m.obstacle[[i, j]] = true;
                } else if (p[0] - goal[0]).hypot(p[1] - goal[1]) <= GOAL_RADIUS {
                    m.goal[[i, j]] = true;
                } else if distance_to_polyline(p, &ep.reference) <= PATH_BAND {
                    m.path[[i, j]] = true;
                }
            }
        }
        m
    }
}

/// Region scores of one (episode, method with a field).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RegionScores {
    /// AE (degrees) over obstacle nodes.
    pub ae_obstacle: Option<f64>,
    /// AE over free nodes along the reference path.
    pub ae_path: Option<f64>,
    /// AE over free nodes near the goal.
    pub ae_goal: Option<f64>,
    /// Distance from τ*'s end to the free node where the predicted speed is lowest (where the
    /// field comes to rest), normalized units.
    pub goal_loc: Option<f64>,
}

/// The scores of `field` against the reference grid over `masks`.
pub fn region_scores(
    field: &Array3<f32>,
    reference: &Array3<f32>,
    masks: &RegionMasks,
    goal: [f64; 2],
) -> Result<RegionScores> {
    let ae = |m: &Array2<bool>| angular_error_masked_deg(field.view(), reference.view(), m.view());
    let g = field.dim().0;
    let mut rest: Option<(f64, [f64; 2])> = None;
    for i in 0..g {
        for j in 0..g {
            if masks.obstacle[[i, j]] {
                continue;
            }
            let speed = f64::from(field[[i, j, 0]]).hypot(f64::from(field[[i, j, 1]]));
            if rest.is_none_or(|(s, _)| speed < s) {
                rest = Some((speed, grid_node_point(i, j, g)));
            }
        }
    }
    Ok(RegionScores {
        ae_obstacle: ae(&masks.obstacle)?,
        ae_path: ae(&masks.path)?,
        ae_goal: ae(&masks.goal)?,
        goal_loc: rest.map(|(_, p)| (p[0] - goal[0]).hypot(p[1] - goal[1])),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A field that points at the goal everywhere, with speed falling to zero there: its rest
    /// point is the goal node and its AE against itself is ~0 in every region.
    #[test]
    fn a_field_at_rest_on_the_goal_localises_it() -> Result<()> {
        let g = 20;
        let goal = [0.5, 0.5];
        let field = Array3::from_shape_fn((g, g, 2), |(i, j, c)| {
            let p = grid_node_point(i, j, g);
            (goal[c] - p[c]) as f32
        });
        let masks = RegionMasks {
            obstacle: Array2::from_shape_fn((g, g), |(i, _)| i == 0),
            path: Array2::from_shape_fn((g, g), |(i, j)| i == 5 && j > 2),
            goal: Array2::from_shape_fn((g, g), |(i, j)| (i, j) == (10, 10) || (i, j) == (9, 10)),
        };
        let s = region_scores(&field, &field, &masks, goal)?;
        assert!(s.goal_loc.is_some_and(|d| d < 1e-12), "{s:?}");
        for ae in [s.ae_obstacle, s.ae_path] {
            assert!(ae.is_some_and(|a| a < 0.1), "{s:?}");
        }
        // The goal node itself has zero speed on both sides: 90° by the AE's rule.
        assert!(s.ae_goal.is_some_and(|a| (a - 45.0).abs() < 0.1), "{s:?}");
        let flipped = field.mapv(|v| -v);
        let s = region_scores(&flipped, &field, &masks, goal)?;
        assert!(s.ae_path.is_some_and(|a| a > 179.0), "{s:?}");
        Ok(())
    }
}
