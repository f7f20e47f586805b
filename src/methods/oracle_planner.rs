//! `planner`: Appendix C.2's geometric planner fed with ground-truth boxes ("oracle perception").

use std::time::Instant;

use anyhow::{Result, bail};
use ndarray::Array2;
use serde::Deserialize;

use cofl_annotate::{LabelMap, Role};
use cofl_geom::astar::{AstarParams, astar_grid, inflate_obstacles, nearest_traversable};
use cofl_geom::connected_components::{Connectivity, instances_of};
use cofl_geom::polyline::resample_by_arc_length;
use cofl_geom::reachability::{nearest_reachable, snap_within_walls};

use super::{Episode, Method, MethodEntry, MethodOutput, MethodSettings};

/// The planner's own settings (`--method-opt planner.KEY=VALUE`).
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

/// The registry line.
pub(super) const ENTRY: MethodEntry = MethodEntry {
    name: "planner",
    help: "Appendix C.2's A* planner on ground-truth boxes (oracle perception)",
    options: "grid=128 (occupancy grid side G), margin_px=10 (inflation r in image pixels)",
    needs_checkpoint: false,
    default: true,
    build: |ctx| {
        let planner: PlannerSettings = ctx.options("planner")?;
        if planner.grid < 2 || planner.grid > MAX_PLANNER_GRID {
            bail!(
                "--method-opt planner.grid={}: must be in 2..={MAX_PLANNER_GRID}",
                planner.grid
            );
        }
        if !(planner.margin_px.is_finite() && (0.0..=1000.0).contains(&planner.margin_px)) {
            bail!(
                "--method-opt planner.margin_px={}: must be in [0, 1000]",
                planner.margin_px
            );
        }
        Ok(Box::new(OraclePlanner::new(
            ctx.settings,
            planner,
            ctx.labels,
        )))
    },
};

/// Appendix C.2's geometric planner with perfect perception: the bounding boxes of every
/// obstacle instance of the semantic map (structure — walls, void — as its exact mask, since a
/// box around an L-shaped wall would cover the room), each inflated by `r` image pixels,
/// rasterised on a `G × G` grid; A* with 8 neighbours from the start to the true goal, both
/// snapped to the nearest free cell; the cell path back in normalized coordinates, resampled by
/// arc length to `T + 1` points.
pub struct OraclePlanner {
    settings: MethodSettings,
    planner: PlannerSettings,
    structure: Vec<u16>,
    objects: Vec<u16>,
}

impl OraclePlanner {
    /// The planner for maps labelled with `labels`.
    pub fn new(settings: MethodSettings, planner: PlannerSettings, labels: &LabelMap) -> Self {
        let (mut structure, mut objects) = (Vec::new(), Vec::new());
        for e in labels.entries() {
            if e.role != Role::Obstacle {
                continue;
            }
            if matches!(
                e.name.as_str(),
                "void" | "wall" | "ceiling" | "column" | "beam"
            ) {
                structure.push(e.index as u16);
            } else {
                objects.push(e.index as u16);
            }
        }
        Self {
            settings,
            planner,
            structure,
            objects,
        }
    }

    /// The `G × G` occupancy grid of `semantic` (`true` = blocked), inflation included.
    pub fn occupancy(&self, semantic: &Array2<u16>) -> Result<Array2<bool>> {
        Ok(self.occupancy_layers(semantic)?.0)
    }

    /// The occupancy grid and, beside it, the structure (walls, void) on the same grid before
    /// inflation.
    fn occupancy_layers(&self, semantic: &Array2<u16>) -> Result<(Array2<bool>, Array2<bool>)> {
        let g = self.planner.grid;
        let (h, w) = semantic.dim();
        let (mx, my) = (
            self.planner.margin_px / w as f64,
            self.planner.margin_px / h as f64,
        );
        let mut occ = Array2::from_elem((g, g), false);
        // Structure: a cell is blocked when its centre's pixel is structure.
        let mut structure = Array2::from_elem((g, g), false);
        for ((i, j), s) in structure.indexed_iter_mut() {
            let (r, c) = (
                (((i as f64 + 0.5) / g as f64) * h as f64) as usize,
                (((j as f64 + 0.5) / g as f64) * w as f64) as usize,
            );
            *s = self
                .structure
                .contains(&semantic[[r.min(h - 1), c.min(w - 1)]]);
        }
        let radius_cells = self.planner.margin_px / w.max(h) as f64 * g as f64;
        let structure_free = inflate_obstacles(&structure.view(), radius_cells)?;
        for (o, f) in occ.iter_mut().zip(structure_free.iter()) {
            *o = !f;
        }
        // Objects: inflated boxes.
        let cell = |v: f64| ((v * g as f64).floor().max(0.0) as usize).min(g - 1);
        for &label in &self.objects {
            let inst = instances_of(&semantic.view(), label, Connectivity::Eight)?;
            for c in &inst.components {
                let b = c.bbox;
                let x0 = b.min_col as f64 / w as f64 - mx;
                let x1 = (b.max_col + 1) as f64 / w as f64 + mx;
                let y0 = b.min_row as f64 / h as f64 - my;
                let y1 = (b.max_row + 1) as f64 / h as f64 + my;
                let (c0, c1) = (cell(x0), cell(x1 - 1e-12));
                let (r0, r1) = (cell(y0), cell(y1 - 1e-12));
                for r in r0..=r1 {
                    for cc in c0..=c1 {
                        occ[[r, cc]] = true;
                    }
                }
            }
        }
        Ok((occ, structure))
    }
}

impl Method for OraclePlanner {
    fn name(&self) -> &str {
        "planner"
    }
    fn display_name(&self) -> &str {
        "Oracle-perception planner"
    }
    fn is_rollout(&self) -> bool {
        false
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        let g = self.planner.grid;
        let (occ, walls) = self.occupancy_layers(&ep.semantic)?;
        let to_cell = |p: [f64; 2]| {
            (
                ((p[1] * g as f64) as usize).min(g - 1),
                ((p[0] * g as f64) as usize).min(g - 1),
            )
        };
        let n = self.settings.rollout.steps.max(1) + 1;
        let free = occ.mapv(|o| !o);
        // Snap the start to the nearest free cell on its side of the walls, and the goal to the
        // nearest cell reachable from it (a goal snapped into a pocket the start cannot reach
        // would leave no path).
        let snapped = snap_within_walls(&walls, &free, to_cell(ep.start))
            .or_else(|| nearest_traversable(&free.view(), to_cell(ep.start)));
        let points: Vec<[f64; 2]> = match snapped {
            None => vec![ep.start],
            Some(start) => {
                let goal = nearest_reachable(&free, start, to_cell(ep.goal()));
                match astar_grid(&occ.view(), start, goal, &AstarParams::default()) {
                    Ok(Some(p)) => p
                        .cells
                        .iter()
                        .map(|&(r, c)| [(c as f64 + 0.5) / g as f64, (r as f64 + 0.5) / g as f64])
                        .collect(),
                    Ok(None) | Err(_) => vec![ep.start],
                }
            }
        };
        let trajectory = resample_by_arc_length(&points, n)?;
        Ok(MethodOutput {
            trajectory,
            field: None,
            latency_ms: t.elapsed().as_secs_f64() * 1e3,
            evaluated_nodes: None,
        })
    }
}
