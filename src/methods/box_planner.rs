//! The geometric planner of Appendix C.2, shared by `planner` (ground-truth boxes: oracle
//! perception) and `vlm-planner` (the boxes a vision–language model returns): obstacle boxes in
//! normalized coordinates, each inflated by `r` image pixels, rasterised on a `G × G` occupancy
//! grid (beside an optional exact structure layer); A* with 8 neighbours from the start to the
//! goal, both snapped to free cells; the cell path back in normalized coordinates, resampled by
//! arc length. Only where the boxes come from differs between the two methods.

use anyhow::{Result, bail};
use ndarray::Array2;
use serde::Deserialize;

use cofl_geom::astar::{AstarParams, astar_grid, inflate_obstacles, nearest_traversable};
use cofl_geom::polyline::resample_by_arc_length;
use cofl_geom::reachability::{nearest_reachable, snap_within_walls};

/// The planner's own settings (`--method-opt planner.KEY=VALUE`, `vlm-planner.KEY=VALUE`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerSettings {
    /// Occupancy grid side `G`.
    pub grid: usize,
    /// Obstacle inflation `r`, in image pixels.
    pub margin_px: f64,
}

impl Default for PlannerSettings {
    fn default() -> Self {
        Self {
            grid: 128,
            margin_px: 10.0,
        }
    }
}

/// Largest occupancy grid side the planner accepts.
pub const MAX_PLANNER_GRID: usize = 4096;

impl PlannerSettings {
    /// Check the settings of method `method` (`--method-opt METHOD.grid`, `.margin_px`).
    pub fn validate(&self, method: &str) -> Result<()> {
        if self.grid < 2 || self.grid > MAX_PLANNER_GRID {
            bail!(
                "--method-opt {method}.grid={}: must be in 2..={MAX_PLANNER_GRID}",
                self.grid
            );
        }
        if !(self.margin_px.is_finite() && (0.0..=1000.0).contains(&self.margin_px)) {
            bail!(
                "--method-opt {method}.margin_px={}: must be in [0, 1000]",
                self.margin_px
            );
        }
        Ok(())
    }
}

/// An axis-aligned box in normalized image coordinates, `[x_min, y_min, x_max, y_max]` with
/// `x_min ≤ x_max`, `y_min ≤ y_max`.
pub type NormBox = [f64; 4];

/// The planner on a `G × G` grid.
#[derive(Debug, Clone, Copy)]
pub struct BoxPlanner {
    /// Grid side and inflation.
    pub settings: PlannerSettings,
}

impl BoxPlanner {
    /// The `G × G` occupancy grid (`true` = blocked): `structure` (a `G × G` layer of exact
    /// obstacles, e.g. walls; all `false` when there is none) inflated by a disc of `r` pixels,
    /// and every box grown by `r` pixels on each side, where pixels are those of a `width ×
    /// height` image (the image the boxes were read from).
    pub fn occupancy(
        &self,
        structure: &Array2<bool>,
        boxes: &[NormBox],
        (width, height): (usize, usize),
    ) -> Result<Array2<bool>> {
        let g = self.settings.grid;
        if structure.dim() != (g, g) {
            bail!(
                "structure layer {:?}: expected the planner grid {g} x {g}",
                structure.dim()
            );
        }
        if width == 0 || height == 0 {
            bail!("planner: empty image ({width} x {height})");
        }
        let (w, h) = (width as f64, height as f64);
        let (mx, my) = (self.settings.margin_px / w, self.settings.margin_px / h);
        let radius_cells = self.settings.margin_px / w.max(h) * g as f64;
        let structure_free = inflate_obstacles(&structure.view(), radius_cells)?;
        let mut occ = structure_free.mapv(|f| !f);
        let cell = |v: f64| ((v * g as f64).floor().max(0.0) as usize).min(g - 1);
        for b in boxes {
            let (x0, y0, x1, y1) = (b[0] - mx, b[1] - my, b[2] + mx, b[3] + my);
            let (c0, c1) = (cell(x0), cell(x1 - 1e-12));
            let (r0, r1) = (cell(y0), cell(y1 - 1e-12));
            for r in r0..=r1 {
                for c in c0..=c1 {
                    occ[[r, c]] = true;
                }
            }
        }
        Ok(occ)
    }

    /// A path of `points` normalized points from `start` to `goal` on `occ`: the start snapped
    /// to the nearest free cell on its side of `walls` (the structure layer before inflation),
    /// the goal to the nearest cell reachable from it, A* with 8 neighbours, the cell centres
    /// resampled by arc length. Stays at `start` when no free cell or no path exists.
    pub fn plan(
        &self,
        occ: &Array2<bool>,
        walls: &Array2<bool>,
        start: [f64; 2],
        goal: [f64; 2],
        points: usize,
    ) -> Result<Vec<[f64; 2]>> {
        let g = self.settings.grid;
        let to_cell = |p: [f64; 2]| {
            (
                ((p[1] * g as f64) as usize).min(g - 1),
                ((p[0] * g as f64) as usize).min(g - 1),
            )
        };
        let free = occ.mapv(|o| !o);
        // Snap the start to the nearest free cell on its side of the walls, and the goal to the
        // nearest cell reachable from it (a goal snapped into a pocket the start cannot reach
        // would leave no path).
        let snapped = snap_within_walls(walls, &free, to_cell(start))
            .or_else(|| nearest_traversable(&free.view(), to_cell(start)));
        let path: Vec<[f64; 2]> = match snapped {
            None => vec![start],
            Some(s) => {
                let goal = nearest_reachable(&free, s, to_cell(goal));
                match astar_grid(&occ.view(), s, goal, &AstarParams::default()) {
                    Ok(Some(p)) => p
                        .cells
                        .iter()
                        .map(|&(r, c)| [(c as f64 + 0.5) / g as f64, (r as f64 + 0.5) / g as f64])
                        .collect(),
                    Ok(None) | Err(_) => vec![start],
                }
            }
        };
        Ok(resample_by_arc_length(&path, points)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_between_start_and_goal_is_walked_around() {
        let p = BoxPlanner {
            settings: PlannerSettings {
                grid: 32,
                margin_px: 2.0,
            },
        };
        let none = Array2::from_elem((32, 32), false);
        let boxes = [[0.4, 0.1, 0.6, 0.9]];
        let occ = p.occupancy(&none, &boxes, (64, 64)).unwrap();
        // Inflated by 2 px of 64 (0.03125): x from 0.36875 (cell 11) to 0.63125 (cell 20), y
        // from 0.06875 (row 2).
        assert!(occ[[16, 11]] && occ[[16, 20]] && occ[[2, 16]]);
        assert!(!occ[[16, 10]] && !occ[[16, 21]] && !occ[[1, 16]]);
        let path = p.plan(&occ, &none, [0.1, 0.5], [0.9, 0.5], 50).unwrap();
        assert_eq!(path.len(), 50);
        for q in &path {
            let (r, c) = ((q[1] * 32.0) as usize, (q[0] * 32.0) as usize);
            assert!(!occ[[r.min(31), c.min(31)]], "{q:?} blocked");
        }
        assert!((path[49][0] - 0.9).abs() < 0.05 && (path[49][1] - 0.5).abs() < 0.05);
        assert!(p.occupancy(&none, &boxes, (0, 64)).is_err());
        assert!(
            PlannerSettings {
                grid: 1,
                margin_px: 1.0
            }
            .validate("vlm-planner")
            .unwrap_err()
            .to_string()
            .contains("vlm-planner.grid")
        );
    }
}
