//! Navigation methods evaluated side by side by `cofl eval`, pluggable by name: each turns an
//! [`Episode`] (BEV image, instruction, start; plus what an oracle may read) into a trajectory in
//! normalized coordinates and, when it has one, a flow field on the evaluation grid.
//!
//! | name | method |
//! |---|---|
//! | `cofl` | the trained CoFL model: context once, lazy `g̃ × g̃` query grid, Euler rollout |
//! | `gt` | the ground-truth field `V*` rolled out with the same rule (upper bound) |
//! | `naive` | a straight line from the start to the true goal |
//! | `planner` | Appendix C.2's planner fed with ground-truth boxes ("oracle perception") |

use std::time::Instant;

use anyhow::{Result, bail};
use image::RgbImage;
use ndarray::{Array2, Array3};

use cofl_annotate::{Annotation, LabelMap, Role, annotate};
use cofl_data::dataset::SampleRecord;
use cofl_data::loader::Dataset;
use cofl_geom::astar::{AstarParams, astar_grid, inflate_obstacles, nearest_traversable};
use cofl_geom::bilinear::VectorSampler;
use cofl_geom::connected_components::{Connectivity, instances_of};
use cofl_geom::math::Cell;
use cofl_geom::polyline::resample_by_arc_length;
use cofl_rollout::{
    DenseGrid, FlowField, LazyGrid, RasterField, RolloutParams, grid_node_point, rollout,
};

use crate::checkpoint::Checkpoint;

/// Everything about one evaluation episode. Methods read `image`, `instruction` and `start`;
/// oracles and the metrics also read the annotation.
pub struct Episode {
    /// Sample id.
    pub id: String,
    /// Table section (the view kind: `top_down` or `oblique`).
    pub section: String,
    /// The BEV view.
    pub image: RgbImage,
    /// The instruction.
    pub instruction: String,
    /// Start, normalized.
    pub start: [f64; 2],
    /// The annotated reference trajectory τ*, normalized.
    pub reference: Vec<[f64; 2]>,
    /// The view's semantic map.
    pub semantic: Array2<u16>,
    /// The annotation of the sample's target on the semantic map.
    pub annotation: Annotation,
    /// `true` = obstacle (the complement of the annotation's free mask).
    pub obstacles: Array2<bool>,
}

impl Episode {
    /// The episode of a dataset sample: reads the view and its semantic map and annotates the
    /// target.
    pub fn from_record(ds: &Dataset, rec: &SampleRecord) -> Result<Self> {
        let semantic = ds.semantic(rec)?;
        let annotation = annotate(
            &semantic.view(),
            ds.labels(),
            &rec.target,
            ds.annotate_params(),
        )?;
        let obstacles = annotation.free.mapv(|f| !f);
        Ok(Self {
            id: rec.id.clone(),
            section: rec.kind.clone(),
            image: ds.image(rec)?,
            instruction: rec.instruction.clone(),
            start: rec.start,
            reference: rec
                .trajectory
                .iter()
                .map(|p| [f64::from(p[0]), f64::from(p[1])])
                .collect(),
            semantic,
            annotation,
            obstacles,
        })
    }

    /// The true goal: the reference trajectory's last point.
    pub fn goal(&self) -> [f64; 2] {
        *self.reference.last().unwrap_or(&self.start)
    }

    /// The ground-truth field sampled at the nodes of the `g × g` grid, `[g, g, 2]`.
    pub fn reference_grid(&self, g: usize) -> Result<Array3<f32>> {
        let sampler = VectorSampler::new(self.annotation.flow.view())?;
        Ok(Array3::from_shape_fn((g, g, 2), |(i, j, c)| {
            sampler.sample_f64(grid_node_point(i, j, g))[c] as f32
        }))
    }
}

/// What a method produced for one episode.
pub struct MethodOutput {
    /// The trajectory, normalized.
    pub trajectory: Vec<[f64; 2]>,
    /// The method's field on the evaluation grid, `[g, g, 2]`, when it has one (for AE and ME).
    pub field: Option<Array3<f32>>,
    /// Wall-clock milliseconds from (image, instruction, start) to the trajectory.
    pub latency_ms: f64,
    /// Query-grid nodes the model evaluated for the trajectory (lazy grid), when it has one.
    pub evaluated_nodes: Option<usize>,
}

/// A navigation method.
pub trait Method {
    /// Command-line name (`cofl`, `gt`, …), also the key in `--json`.
    fn name(&self) -> &str;
    /// Row label in the table.
    fn display_name(&self) -> &str;
    /// Head parameters, when the method has a learned head.
    fn head_params(&self) -> Option<usize> {
        None
    }
    /// Whether the trajectory integrates a field over time (so it can come to rest or still be
    /// moving at the end), rather than being a path resampled by arc length. Default: `true`.
    fn is_rollout(&self) -> bool {
        true
    }
    /// Run on one episode.
    fn run(&mut self, episode: &Episode) -> Result<MethodOutput>;
}

/// Every method name [`method_by_name`] knows.
pub const METHOD_NAMES: [&str; 4] = ["cofl", "gt", "naive", "planner"];

/// Settings shared by the methods.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MethodSettings {
    /// Query grid side `g̃` (also the AE/ME grid).
    pub grid: usize,
    /// Halo of the lazy grid (see `LazyGrid::with_halo`; trajectories do not depend on it).
    pub halo: usize,
    /// Rollout.
    pub rollout: RolloutParams,
    /// Planner occupancy grid side `G`.
    pub planner_grid: usize,
    /// Planner obstacle inflation in image pixels (`r`).
    pub planner_margin_px: f64,
}

impl Default for MethodSettings {
    fn default() -> Self {
        Self {
            grid: 100,
            halo: DEFAULT_HALO,
            rollout: RolloutParams::default(),
            planner_grid: 128,
            planner_margin_px: 10.0,
        }
    }
}

/// The method called `name`; `cofl` needs a checkpoint.
pub fn method_by_name<'a>(
    name: &str,
    checkpoint: Option<&'a Checkpoint>,
    settings: MethodSettings,
    labels: &LabelMap,
) -> Result<Box<dyn Method + 'a>> {
    Ok(match name {
        "cofl" => match checkpoint {
            Some(c) => Box::new(CoflMethod::new(c, settings)),
            None => bail!("method cofl needs --checkpoint"),
        },
        "gt" => Box::new(GroundTruth { settings }),
        "naive" => Box::new(StraightLine { settings }),
        "planner" => Box::new(OraclePlanner::new(settings, labels)),
        other => bail!(
            "unknown method {other:?} (known: {})",
            METHOD_NAMES.join(", ")
        ),
    })
}

/// The trained model.
pub struct CoflMethod<'a> {
    checkpoint: &'a Checkpoint,
    settings: MethodSettings,
}

impl<'a> CoflMethod<'a> {
    /// CoFL from `checkpoint`.
    pub fn new(checkpoint: &'a Checkpoint, settings: MethodSettings) -> Self {
        Self {
            checkpoint,
            settings,
        }
    }
}

/// The lazy grid's default halo: one ring of nodes around every miss (fewer, larger decoder calls;
/// measured in BENCHMARKS.md).
pub const DEFAULT_HALO: usize = 1;

/// Roll `field` out from `starts` through a lazy `g × g` grid with `halo`; returns the
/// trajectories, the nodes evaluated and the field.
pub fn lazy_rollout<F: FlowField>(
    field: F,
    starts: &[[f64; 2]],
    g: usize,
    halo: usize,
    params: &RolloutParams,
) -> Result<(cofl_rollout::Trajectories, usize, F)> {
    let mut lazy = LazyGrid::new(field, g)?.with_halo(halo);
    let traj = rollout(&mut lazy, starts, params)?;
    let nodes = lazy.evaluated_nodes();
    Ok((traj, nodes, lazy.into_inner()))
}

impl Method for CoflMethod<'_> {
    fn name(&self) -> &str {
        "cofl"
    }
    fn display_name(&self) -> &str {
        "CoFL (ours)"
    }
    fn head_params(&self) -> Option<usize> {
        Some(self.checkpoint.head_param_count())
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        let base = self.checkpoint.field(&ep.image, &ep.instruction)?;
        let (traj, nodes, mut base) = lazy_rollout(
            base,
            &[ep.start],
            self.settings.grid,
            self.settings.halo,
            &self.settings.rollout,
        )?;
        let latency_ms = t.elapsed().as_secs_f64() * 1e3;
        let dense = DenseGrid::new(&mut base, self.settings.grid)?;
        Ok(MethodOutput {
            trajectory: traj.get(0).to_vec(),
            field: Some(dense.to_raster()),
            latency_ms,
            evaluated_nodes: Some(nodes),
        })
    }
}

/// The annotated field rolled out (upper bound).
pub struct GroundTruth {
    settings: MethodSettings,
}

impl Method for GroundTruth {
    fn name(&self) -> &str {
        "gt"
    }
    fn display_name(&self) -> &str {
        "Ground-truth field"
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        let mut field = RasterField::new(ep.annotation.flow.view())?;
        let traj = rollout(&mut field, &[ep.start], &self.settings.rollout)?;
        Ok(MethodOutput {
            trajectory: traj.get(0).to_vec(),
            field: None,
            latency_ms: t.elapsed().as_secs_f64() * 1e3,
            evaluated_nodes: None,
        })
    }
}

/// A straight line to the true goal.
pub struct StraightLine {
    settings: MethodSettings,
}

impl Method for StraightLine {
    fn name(&self) -> &str {
        "naive"
    }
    fn display_name(&self) -> &str {
        "Straight line (naive)"
    }
    fn is_rollout(&self) -> bool {
        false
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        let (a, b) = (ep.start, ep.goal());
        let n = self.settings.rollout.steps.max(1);
        let trajectory = (0..=n)
            .map(|k| {
                let s = k as f64 / n as f64;
                [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])]
            })
            .collect();
        Ok(MethodOutput {
            trajectory,
            field: None,
            latency_ms: t.elapsed().as_secs_f64() * 1e3,
            evaluated_nodes: None,
        })
    }
}

/// Appendix C.2's geometric planner with perfect perception: the bounding boxes of every
/// obstacle instance of the semantic map (structure — walls, void — as its exact mask, since a
/// box around an L-shaped wall would cover the room), each inflated by `r` image pixels,
/// rasterised on a `G × G` grid; A* with 8 neighbours from the start to the true goal, both
/// snapped to the nearest free cell; the cell path back in normalized coordinates, resampled by
/// arc length to `T + 1` points.
pub struct OraclePlanner {
    settings: MethodSettings,
    structure: Vec<u16>,
    objects: Vec<u16>,
}

impl OraclePlanner {
    /// The planner for maps labelled with `labels`.
    pub fn new(settings: MethodSettings, labels: &LabelMap) -> Self {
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
        let g = self.settings.planner_grid;
        let (h, w) = semantic.dim();
        let (mx, my) = (
            self.settings.planner_margin_px / w as f64,
            self.settings.planner_margin_px / h as f64,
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
        let radius_cells = self.settings.planner_margin_px / w.max(h) as f64 * g as f64;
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
        let g = self.settings.planner_grid;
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
