//! `planner`: Appendix C.2's geometric planner fed with ground-truth boxes ("oracle perception").

use std::time::Instant;

use anyhow::Result;
use ndarray::Array2;

use cofl_annotate::{LabelMap, Role};
use cofl_geom::connected_components::{Connectivity, instances_of};

use super::box_planner::{BoxPlanner, NormBox, PlannerSettings};
use super::{Episode, Method, MethodEntry, MethodOutput, MethodSettings};

/// The registry line.
pub(super) const ENTRY: MethodEntry = MethodEntry {
    name: "planner",
    help: "Appendix C.2's A* planner on ground-truth boxes (oracle perception)",
    options: "grid=128 (occupancy grid side G), margin_px=10 (inflation r in image pixels)",
    needs_checkpoint: false,
    default: true,
    build: |ctx| {
        let planner: PlannerSettings = ctx.options("planner")?;
        planner.validate("planner")?;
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
        let occ = BoxPlanner {
            settings: self.planner,
        }
        .occupancy(&structure, &self.object_boxes(semantic)?, (w, h))?;
        Ok((occ, structure))
    }

    /// The bounding box of every object instance (8-connected components of each object
    /// label) of `semantic`, in normalized coordinates: the boxes a perfect perception returns.
    pub fn object_boxes(&self, semantic: &Array2<u16>) -> Result<Vec<NormBox>> {
        let (h, w) = semantic.dim();
        let mut boxes = Vec::new();
        for &label in &self.objects {
            let inst = instances_of(&semantic.view(), label, Connectivity::Eight)?;
            for c in &inst.components {
                let b = c.bbox;
                boxes.push([
                    b.min_col as f64 / w as f64,
                    b.min_row as f64 / h as f64,
                    (b.max_col + 1) as f64 / w as f64,
                    (b.max_row + 1) as f64 / h as f64,
                ]);
            }
        }
        Ok(boxes)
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
        let (occ, walls) = self.occupancy_layers(&ep.semantic)?;
        let n = self.settings.rollout.steps.max(1) + 1;
        let trajectory = BoxPlanner {
            settings: self.planner,
        }
        .plan(&occ, &walls, ep.start, ep.goal(), n)?;
        Ok(MethodOutput {
            trajectory,
            field: None,
            latency_ms: t.elapsed().as_secs_f64() * 1e3,
            evaluated_nodes: None,
        })
    }
}
