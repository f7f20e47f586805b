//! `cofl navigate`: a checkpoint, one BEV image and an instruction → trajectories from one or
//! many starts, with the latency of (I, ℓ, x0) → τ.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use cofl_model::predictor::on_pool;
use serde::Serialize;

use cofl_rollout::{DenseGrid, RolloutParams, check_starts, rollout};

use crate::checkpoint::Checkpoint;
use crate::eval_job::upsample_grid;
use crate::io::{OutputFiles, check_output, read_rgb};
use crate::methods::lazy_rollout;
use crate::render::{FlowStyle, Overlay, render};

/// What to run.
#[derive(Debug, Clone)]
pub struct NavigateJob {
    /// Checkpoint directory.
    pub checkpoint: PathBuf,
    /// BEV image (PNG/JPEG).
    pub image: PathBuf,
    /// Instruction.
    pub instruction: String,
    /// Starts, normalized.
    pub starts: Vec<[f64; 2]>,
    /// Query grid side `g̃`.
    pub grid: usize,
    /// Rollout.
    pub rollout: RolloutParams,
    /// Halo of the lazy grid.
    pub halo: usize,
    /// Evaluate the whole grid first (the paper's dense grid) instead of lazily.
    pub dense: bool,
    /// Timed repetitions (the reported latency is their median).
    pub repeat: usize,
    /// Draw the image, the predicted field and the trajectories here.
    pub render: Option<PathBuf>,
    /// Also write the JSON here.
    pub json: Option<PathBuf>,
}

/// Latency of one (I, ℓ, x0…) → τ, milliseconds (medians over the repetitions).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Latency {
    /// Encoders and fusion (the context).
    pub context_ms: f64,
    /// Query decoding and Euler integration.
    pub rollout_ms: f64,
    /// Both.
    pub total_ms: f64,
}

/// What `cofl navigate` prints.
#[derive(Debug, Clone, Serialize)]
pub struct NavigateReport {
    /// The instruction.
    pub instruction: String,
    /// One trajectory per start, `T + 1` normalized points each.
    pub trajectories: Vec<Vec<[f64; 2]>>,
    /// Latency.
    pub latency: Latency,
    /// Query-grid nodes evaluated.
    pub evaluated_nodes: usize,
    /// `g̃`.
    pub grid: usize,
    /// `dense` or `lazy`.
    pub query_grid: &'static str,
    /// `T`.
    pub steps: usize,
    /// Where the picture went.
    pub render: Option<String>,
}

fn median(v: Vec<f64>) -> f64 {
    cofl_metrics::median(v).unwrap_or(f64::NAN)
}

/// Run the job.
pub fn run_navigate(job: &NavigateJob) -> Result<NavigateReport> {
    if job.starts.is_empty() {
        bail!("no start given (--start X,Y or --starts)");
    }
    check_starts(&job.starts)?;
    crate::limits::check_range("--grid", job.grid, 2, crate::limits::MAX_GRID)?;
    crate::limits::check_range("--repeat", job.repeat, 1, crate::limits::MAX_REPEAT)?;
    // Every output is checked before the work and written together at the end.
    if let Some(p) = &job.render {
        check_output("--render", p, false)?;
    }
    if let Some(p) = &job.json {
        check_output("--json", p, false)?;
    }
    let ckpt = Checkpoint::open(&job.checkpoint)?;
    let image = read_rgb(&job.image)?;
    let (mut ctx_t, mut roll_t) = (Vec::new(), Vec::new());
    let mut result = None;
    for _ in 0..job.repeat {
        let t0 = Instant::now();
        // One hand-over to rayon's pool for the context and the rollout (see `on_pool`).
        let (t1, traj, nodes, base) = on_pool(|| -> Result<_> {
            let base = ckpt.field(&image, &job.instruction)?;
            let t1 = Instant::now();
            let (traj, nodes, base) = if job.dense {
                let mut base = base;
                let mut grid = DenseGrid::new(&mut base, job.grid)?;
                let traj = rollout(&mut grid, &job.starts, &job.rollout)?;
                (traj, grid.evaluated_nodes(), base)
            } else {
                let r = lazy_rollout(base, &job.starts, job.grid, job.halo, &job.rollout)?;
                (r.trajectories, r.evaluated_nodes, r.field)
            };
            Ok((t1, traj, nodes, base))
        })?;
        let t2 = Instant::now();
        ctx_t.push((t1 - t0).as_secs_f64() * 1e3);
        roll_t.push((t2 - t1).as_secs_f64() * 1e3);
        result = Some((traj, nodes, base));
    }
    let Some((traj, nodes, mut base)) = result else {
        unreachable!("at least one repetition ran")
    };
    let (c, r) = (median(ctx_t.clone()), median(roll_t.clone()));
    let trajectories: Vec<Vec<[f64; 2]>> = traj.iter().map(<[_]>::to_vec).collect();
    let mut files = OutputFiles::new();
    if let Some(p) = &job.render {
        let dense = DenseGrid::new(&mut base, job.grid)?;
        let (h, w) = (image.height() as usize, image.width() as usize);
        let flow = upsample_grid(&dense.to_raster(), h, w)?;
        let img = render(
            &image,
            &Overlay {
                flow: Some(flow),
                trajectories: trajectories
                    .iter()
                    .map(|t| t.iter().map(|q| [q[0] as f32, q[1] as f32]).collect())
                    .collect(),
                style: FlowStyle::Arrows,
                ..Overlay::default()
            },
        );
        files.add_png(p, &img)?;
    }
    let report = NavigateReport {
        instruction: job.instruction.clone(),
        trajectories,
        latency: Latency {
            context_ms: c,
            rollout_ms: r,
            total_ms: median(ctx_t.iter().zip(&roll_t).map(|(a, b)| a + b).collect()),
        },
        evaluated_nodes: nodes,
        grid: job.grid,
        query_grid: if job.dense { "dense" } else { "lazy" },
        steps: job.rollout.steps,
        render: job.render.as_ref().map(|p| p.display().to_string()),
    };
    if let Some(p) = &job.json {
        files.add(p, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    files.commit()?;
    Ok(report)
}
