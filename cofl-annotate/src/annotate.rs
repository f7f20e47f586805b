//! Stages 2–6: geodesic, repulsion, potential, flow field and reference trajectories.

use std::time::Instant;

use ndarray::{Array2, Array3, ArrayView2, Zip};
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use cofl_geom::dijkstra_grid::{GridGeodesic, try_dijkstra_grid};
use cofl_geom::distance_transform::distance_to_nearest;
use cofl_geom::filters::{gaussian_filter, sobel_gradient};
use cofl_geom::math::Cell;
use cofl_geom::polyline::{polyline_length, resample_by_arc_length};

use crate::error::{AnnotateError, Result};
use crate::goal::{Goal, TargetSpec, compute_goal};
use crate::labels::LabelMap;
use crate::params::AnnotateParams;

/// Largest semantic map [`annotate`] accepts, in pixels (H·W): 4096 × 4096.
pub const MAX_PIXELS: usize = 4096 * 4096;

/// Wall-clock time of each stage, in milliseconds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimings {
    /// Stage 1: masks, instances, goal sources.
    pub goal_ms: f64,
    /// Stage 2: distance-to-obstacle, cost map, Dijkstra, `D_pix`.
    pub geodesic_ms: f64,
    /// Stage 3: distance-to-free inside obstacles.
    pub repulsion_ms: f64,
    /// Stages 4–5: potential, smoothing, gradient, `V*`.
    pub flow_ms: f64,
    /// Everything.
    pub total_ms: f64,
}

/// Everything the annotator derives for one (map, target).
#[derive(Debug, Clone)]
pub struct Annotation {
    /// `M_free` (true = free).
    pub free: Array2<bool>,
    /// The goal: instances, chosen instances, source pixels.
    pub goal: Goal,
    /// `D_free`: distance from free pixels to the nearest obstacle (0 on obstacles, `∞` when the
    /// map has none).
    pub d_free: Array2<f64>,
    /// `C_cost = 1 + λ_safe·[ρ_safe − D_free]₊` on free pixels (1 on obstacles, unused there).
    pub cost: Array2<f64>,
    /// Dijkstra result: `D_w` (`dist`), `pred`, settle order.
    pub geodesic: GridGeodesic,
    /// `D_pix`: pixel length of the pred chain to the goal (`∞` where unreachable).
    pub d_pix: Array2<f64>,
    /// `D_obs`: distance from obstacle pixels to the nearest free pixel (0 on free pixels).
    pub d_obs: Array2<f64>,
    /// `b_obs = max w_g·D_w` over reachable free pixels.
    pub b_obs: f64,
    /// The potential `Φ` before smoothing.
    pub potential: Array2<f64>,
    /// `V*`, `[H, W, 2]`, component 0 = x, 1 = y, normalized units.
    pub flow: Array3<f32>,
    /// The parameters used.
    pub params: AnnotateParams,
    /// Stage timings.
    pub timings: StageTimings,
}

/// A reference trajectory from one start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// The resampled points, normalized `(x, y)`.
    pub points: Vec<[f32; 2]>,
    /// The raw pred chain from the start pixel to a source, `(row, col)`.
    pub raw: Vec<Cell>,
    /// The start pixel actually used.
    pub start_cell: Cell,
    /// Whether the requested start was moved to the nearest reachable free pixel.
    pub snapped: bool,
    /// Length of the raw chain in pixels (= `D_pix` of the start pixel).
    pub length_px: f64,
}

/// Run the whole annotation of the paper's Algorithm 1 (stages 1–5; stage 6 through
/// [`Annotation::trajectory_from`] and [`Annotation::sample_start`]).
///
/// Errors: an empty or over-large map ([`MAX_PIXELS`]), label values absent from `labels`, no free
/// space, a target that is absent, unknown or not targetable, an instance out of range, or
/// parameters out of their domain.
pub fn annotate(
    semantic: &ArrayView2<u16>,
    labels: &LabelMap,
    target: &TargetSpec,
    params: &AnnotateParams,
) -> Result<Annotation> {
    let t0 = Instant::now();
    params.validate()?;
    let (h, w) = semantic.dim();
    if h == 0 || w == 0 {
        return Err(cofl_geom::GeomError::EmptyRaster {
            what: "semantic map",
            rows: h,
            cols: w,
        }
        .into());
    }
    if h * w > MAX_PIXELS {
        return Err(AnnotateError::InvalidParameter {
            name: "map size",
            value: (h * w) as f64,
            reason: "exceeds the limit of 4096 x 4096 pixels",
        });
    }
    // Stage 1.
    let free = labels.free_mask(semantic)?;
    if !free.iter().any(|&f| f) {
        return Err(AnnotateError::NoFreeSpace);
    }
    let goal = compute_goal(semantic, &free.view(), labels, target, params.band)?;
    let t1 = Instant::now();

    // Stage 2.
    let d_free = distance_to_nearest(&free.view(), false)?;
    let (lambda, rho) = (params.lambda_safe, params.rho_safe);
    let cost = Zip::from(&d_free).and(&free).map_collect(|&d, &f| {
        if f {
            1.0 + lambda * (rho - d).max(0.0)
        } else {
            1.0
        }
    });
    let geodesic = try_dijkstra_grid(&free.view(), &cost.view(), &goal.sources.view())?;
    let d_pix = geodesic.path_length_along_pred();
    let t2 = Instant::now();

    // Stage 3.
    let d_obs = distance_to_nearest(&free.view(), true)?;
    let t3 = Instant::now();

    // Stage 4.
    let wg = params.w_goal;
    let b_obs = geodesic
        .dist
        .iter()
        .filter(|d| d.is_finite())
        .fold(0.0f64, |m, &d| m.max(wg * d));
    let mut potential = Array2::<f64>::zeros((h, w));
    Zip::from(&mut potential)
        .and(&free)
        .and(&geodesic.dist)
        .and(&d_obs)
        .for_each(|p, &f, &dw, &dobs| {
            *p = if !f {
                params.w_obs * dobs + b_obs
            } else if dw.is_finite() {
                wg * dw
            } else {
                b_obs
            };
        });

    // Stage 5.
    let smooth = if params.sigma > 0.0 {
        gaussian_filter(&potential.view(), params.sigma)?
    } else {
        potential.clone()
    };
    let (gx, gy) = sobel_gradient(&smooth.view())?;
    let flow = flow_from_gradient(
        (&gx.view(), &gy.view()),
        &free.view(),
        &d_pix.view(),
        params.epsilon,
    );
    let t4 = Instant::now();
    let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
    let timings = StageTimings {
        goal_ms: ms(t0, t1),
        geodesic_ms: ms(t1, t2),
        repulsion_ms: ms(t2, t3),
        flow_ms: ms(t3, t4),
        total_ms: ms(t0, t4),
    };
    Ok(Annotation {
        free,
        goal,
        d_free,
        cost,
        geodesic,
        d_pix,
        d_obs,
        b_obs,
        potential,
        flow,
        params: params.clone(),
        timings,
    })
}

impl Annotation {
    /// Raster shape `(H, W)`.
    pub fn shape(&self) -> (usize, usize) {
        self.free.dim()
    }

    /// Whether a pixel is free and reaches the goal.
    pub fn is_reachable(&self, cell: Cell) -> bool {
        self.d_pix[cell].is_finite()
    }

    /// Number of reachable free pixels (sources included).
    pub fn reachable_count(&self) -> usize {
        self.geodesic.order.len()
    }

    /// The nearest reachable free pixel to `cell` (itself when reachable; ties in raster order).
    pub fn nearest_reachable(&self, cell: Cell) -> Cell {
        if self.is_reachable(cell) {
            return cell;
        }
        let (w, mut best) = (self.shape().1, (usize::MAX, cell));
        for &i in &self.geodesic.order {
            let (r, c) = (i as usize / w, i as usize % w);
            let d = r.abs_diff(cell.0).pow(2) + c.abs_diff(cell.1).pow(2);
            if d < best.0 || (d == best.0 && (r, c) < best.1) {
                best = (d, (r, c));
            }
        }
        best.1
    }

    /// Stage 6 from a given start: snap it to reachable free space if needed, backtrack `pred` to
    /// the goal and resample to `points` points (normalized coordinates).
    pub fn trajectory_from(&self, start: [f64; 2], points: usize) -> Result<Trajectory> {
        let [x, y] = start;
        if !(x.is_finite() && y.is_finite() && (0.0..=1.0).contains(&x) && (0.0..=1.0).contains(&y))
        {
            return Err(AnnotateError::StartOutOfRange { x, y });
        }
        let cell = cell_from_normalized_f64(start, self.shape());
        let start_cell = self.nearest_reachable(cell);
        self.trajectory_from_cell(start_cell, points, start_cell != cell)
    }

    /// Stage 6 from a reachable start pixel.
    fn trajectory_from_cell(
        &self,
        start: Cell,
        points: usize,
        snapped: bool,
    ) -> Result<Trajectory> {
        if points < 2 {
            return Err(AnnotateError::InvalidParameter {
                name: "points",
                value: points as f64,
                reason: "must be at least 2",
            });
        }
        let raw = self.geodesic.path_to_source(start);
        let (h, w) = self.shape();
        let poly: Vec<[f64; 2]> = raw
            .iter()
            .map(|&(r, c)| [c as f64 / w as f64, r as f64 / h as f64])
            .collect();
        let pix: Vec<[f64; 2]> = raw.iter().map(|&(r, c)| [c as f64, r as f64]).collect();
        let resampled = resample_by_arc_length(&poly, points)?;
        Ok(Trajectory {
            points: resampled
                .iter()
                .map(|p| [p[0] as f32, p[1] as f32])
                .collect(),
            raw,
            start_cell: start,
            snapped,
            length_px: polyline_length(&pix),
        })
    }

    /// The pixels [`Annotation::sample_start`] draws from: reachable, `D_pix ≥ min_start_goal_px`,
    /// `D_free ≥ min_start_clearance_px`.
    pub fn start_candidates(&self) -> Vec<Cell> {
        let w = self.shape().1;
        let p = &self.params;
        let mut out: Vec<Cell> = self
            .geodesic
            .order
            .iter()
            .map(|&i| (i as usize / w, i as usize % w))
            .filter(|&cell| {
                self.d_pix[cell] >= p.min_start_goal_px
                    && self.d_free[cell] >= p.min_start_clearance_px
            })
            .collect();
        out.sort_unstable();
        out
    }

    /// Draw a start pixel uniformly among [`Annotation::start_candidates`].
    pub fn sample_start<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<Cell> {
        let cands = self.start_candidates();
        if cands.is_empty() {
            return Err(AnnotateError::NoStart {
                min_goal_px: self.params.min_start_goal_px,
                min_clearance_px: self.params.min_start_clearance_px,
            });
        }
        Ok(cands[rng.random_range(0..cands.len())])
    }

    /// Sample a start and return its reference trajectory with `params.points` points.
    pub fn sample_trajectory<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<Trajectory> {
        let start = self.sample_start(rng)?;
        self.trajectory_from_cell(start, self.params.points, false)
    }

    /// `D_w` as `f32` (`∞` where unreachable and on obstacles).
    pub fn geodesic_cost_f32(&self) -> Array2<f32> {
        self.geodesic.dist.mapv(|v| v as f32)
    }

    /// `D_pix` as `f32` (`∞` where unreachable and on obstacles).
    pub fn dist_to_go_f32(&self) -> Array2<f32> {
        self.d_pix.mapv(|v| v as f32)
    }
}

/// Stage 5's last step: `u = −g/(‖g‖+ε)`, then `V* = (u_x·D_pix/W, u_y·D_pix/H)` on reachable free
/// pixels, `(0, 0)` on unreachable free pixels and `u` on obstacles.
fn flow_from_gradient(
    (gx, gy): (&ArrayView2<f64>, &ArrayView2<f64>),
    free: &ArrayView2<bool>,
    d_pix: &ArrayView2<f64>,
    eps: f64,
) -> Array3<f32> {
    let (h, w) = free.dim();
    let (inv_w, inv_h) = (1.0 / w as f64, 1.0 / h as f64);
    let mut out = vec![0.0f32; h * w * 2];
    let std = |a: &ArrayView2<f64>| {
        a.as_slice()
            .map(<[f64]>::to_vec)
            .unwrap_or_else(|| a.iter().copied().collect())
    };
    let (gx, gy, dp) = (std(gx), std(gy), std(d_pix));
    let fr: Vec<bool> = free.iter().copied().collect();
    for (i, o) in out.chunks_exact_mut(2).enumerate() {
        let (x, y) = (gx[i], gy[i]);
        let k = -1.0 / ((x * x + y * y).sqrt() + eps);
        let (ux, uy) = (x * k, y * k);
        let (vx, vy) = if !fr[i] {
            (ux, uy)
        } else if dp[i].is_finite() {
            (ux * dp[i] * inv_w, uy * dp[i] * inv_h)
        } else {
            (0.0, 0.0)
        };
        o[0] = vx as f32;
        o[1] = vy as f32;
    }
    Array3::from_shape_vec((h, w, 2), out).expect("h * w * 2 values")
}

/// The cell of a normalized point in `f64` (the collision rule of DESIGN.md).
fn cell_from_normalized_f64([x, y]: [f64; 2], (h, w): (usize, usize)) -> Cell {
    let r = ((y * h as f64).floor().max(0.0) as usize).min(h - 1);
    let c = ((x * w as f64).floor().max(0.0) as usize).min(w - 1);
    (r, c)
}

/// Convenience view of [`annotate`]'s free mask as `u8` (1 = free).
pub fn mask_u8(mask: &ArrayView2<bool>) -> Array2<u8> {
    mask.mapv(u8::from)
}
