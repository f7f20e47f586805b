//! The `cofl render` job: load whichever rasters and trajectories were given, check they agree,
//! draw, write one PNG atomically.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use ndarray::{Array2, Array3, Ix2, Ix3};

use crate::annotate_job::load_labels;
use crate::io::{read_label_png, read_npy, read_rgb, write_png};
use crate::render::{FlowStyle, Overlay, colorize_semantic, free_background, render};

/// Everything `cofl render` needs; every input is optional except the output.
#[derive(Debug, Clone, Default)]
pub struct RenderJob {
    /// A `cofl annotate` output directory: its flow, free mask, goal sources and trajectory are
    /// used unless given explicitly.
    pub annotation: Option<PathBuf>,
    /// Semantic map PNG (coloured with the label table as background).
    pub semantic: Option<PathBuf>,
    /// Label table for `semantic` (TSV or `mpcat40`, the default).
    pub labels: Option<PathBuf>,
    /// An RGB BEV image as background (takes precedence over the semantic map).
    pub image: Option<PathBuf>,
    /// Flow field `.npy`, f32 `[H, W, 2]`.
    pub flow: Option<PathBuf>,
    /// Free mask `.npy`, u8 `[H, W]`.
    pub free: Option<PathBuf>,
    /// Goal sources `.npy`, u8 `[H, W]`.
    pub sources: Option<PathBuf>,
    /// Trajectories `.npy`, f32 `[K, 2]` normalized.
    pub trajectories: Vec<PathBuf>,
    /// Flow style.
    pub style: FlowStyle,
    /// Canvas scale (0 = automatic).
    pub scale: usize,
    /// Arrow spacing in raster pixels (0 = automatic).
    pub step: usize,
    /// Output PNG.
    pub out: PathBuf,
}

fn load_mask(path: &Path, what: &str) -> Result<Array2<bool>> {
    let a: Array2<u8> = read_npy::<u8, Ix2>(path, &format!("{what} (u8 [H, W])"))?;
    Ok(a.mapv(|v| v != 0))
}

fn load_flow(path: &Path) -> Result<Array3<f32>> {
    let f: Array3<f32> = read_npy::<f32, Ix3>(path, "a flow field (f32 [H, W, 2])")?;
    if f.dim().2 != 2 {
        bail!(
            "{}: a flow field must be [H, W, 2], found {:?}",
            path.display(),
            f.shape()
        );
    }
    if f.iter().any(|v| !v.is_finite()) {
        bail!(
            "{}: the flow field holds NaN or infinite values",
            path.display()
        );
    }
    Ok(f)
}

fn load_trajectory(path: &Path) -> Result<Vec<[f32; 2]>> {
    let t: Array2<f32> = read_npy::<f32, Ix2>(path, "a trajectory (f32 [K, 2])")?;
    if t.ncols() != 2 || t.nrows() == 0 {
        bail!(
            "{}: a trajectory must be [K, 2] with K >= 1, found {:?}",
            path.display(),
            t.shape()
        );
    }
    if t.iter().any(|v| !v.is_finite()) {
        bail!(
            "{}: the trajectory holds NaN or infinite values",
            path.display()
        );
    }
    Ok(t.rows().into_iter().map(|r| [r[0], r[1]]).collect())
}

/// Pick the explicit path, else the file of the annotation directory when it exists.
fn pick(explicit: &Option<PathBuf>, dir: &Option<PathBuf>, file: &str) -> Option<PathBuf> {
    explicit
        .clone()
        .or_else(|| dir.as_ref().map(|d| d.join(file)).filter(|p| p.exists()))
}

/// Run the job and return the output path.
pub fn run_render(job: &RenderJob) -> Result<PathBuf> {
    if let Some(d) = &job.annotation
        && !d.is_dir()
    {
        bail!(
            "{}: not a directory (expected a `cofl annotate` output)",
            d.display()
        );
    }
    let flow_path = pick(&job.flow, &job.annotation, "flow.npy");
    let free_path = pick(&job.free, &job.annotation, "free.npy");
    let src_path = pick(&job.sources, &job.annotation, "goal_sources.npy");
    let mut traj_paths = job.trajectories.clone();
    if traj_paths.is_empty()
        && let Some(p) = pick(&None, &job.annotation, "trajectory.npy")
    {
        traj_paths.push(p);
    }

    let flow = flow_path.as_deref().map(load_flow).transpose()?;
    let free = free_path
        .as_deref()
        .map(|p| load_mask(p, "a free mask"))
        .transpose()?;
    let sources = src_path
        .as_deref()
        .map(|p| load_mask(p, "a goal-source mask"))
        .transpose()?;
    let trajectories = traj_paths
        .iter()
        .map(|p| load_trajectory(p))
        .collect::<Result<Vec<_>>>()?;

    let semantic = job.semantic.as_deref().map(read_label_png).transpose()?;
    let mut shape: Option<(usize, usize, PathBuf)> = None;
    let mut check = |dims: (usize, usize), path: &Path| -> Result<()> {
        match &shape {
            None => shape = Some((dims.0, dims.1, path.to_path_buf())),
            Some((h, w, first)) if (*h, *w) != dims => bail!(
                "{}: is {}x{} but {} is {}x{} (H x W); every raster must have the same size",
                path.display(),
                dims.0,
                dims.1,
                first.display(),
                h,
                w
            ),
            Some(_) => {}
        }
        Ok(())
    };
    if let (Some(f), Some(p)) = (&flow, &flow_path) {
        check((f.dim().0, f.dim().1), p)?;
    }
    if let (Some(m), Some(p)) = (&free, &free_path) {
        check(m.dim(), p)?;
    }
    if let (Some(m), Some(p)) = (&sources, &src_path) {
        check(m.dim(), p)?;
    }
    if let (Some(m), Some(p)) = (&semantic, &job.semantic) {
        check(m.dim(), p)?;
    }

    let background = if let Some(p) = &job.image {
        read_rgb(p)?
    } else if let Some(sem) = &semantic {
        let labels = load_labels(job.labels.as_deref().unwrap_or(Path::new("mpcat40")))?;
        colorize_semantic(&sem.view(), &labels)
    } else if let Some(f) = &free {
        free_background(&f.view())
    } else if let Some(f) = &flow {
        free_background(&Array2::from_elem((f.dim().0, f.dim().1), true).view())
    } else {
        bail!("nothing to draw: give --annotation, --semantic, --image or --flow");
    };
    crate::limits::check_range("--scale", job.scale, 0, crate::limits::MAX_RENDER_SCALE)?;
    let side = background.width().max(background.height()) as usize;
    if job.scale > 0 && (side * job.scale).pow(2) > crate::limits::MAX_RENDER_PIXELS {
        bail!(
            "--scale {}: a {side}-pixel map would make a canvas of more than {} pixels",
            job.scale,
            crate::limits::MAX_RENDER_PIXELS
        );
    }
    let overlay = Overlay {
        flow,
        free,
        sources,
        trajectories,
        style: job.style,
        scale: job.scale,
        step: job.step,
    };
    let img = render(&background, &overlay);
    write_png(&job.out, &img)?;
    Ok(job.out.clone())
}
