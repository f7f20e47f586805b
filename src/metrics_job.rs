//! The `cofl metrics` job: score one predicted trajectory (and optionally a predicted field)
//! against its reference with the paper's Appendix B metrics.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use ndarray::{Array2, Array3, Ix2, Ix3};

use cofl_metrics::{EpisodeMetrics, episode_metrics};

use crate::io::{read_label_png, read_npy};

/// Everything `cofl metrics` needs.
#[derive(Debug, Clone)]
pub struct MetricsJob {
    /// Predicted trajectory `.npy`, `[K, 2]` (f32 or f64), normalized.
    pub pred: PathBuf,
    /// Reference trajectory `.npy`, `[K, 2]`.
    pub reference: PathBuf,
    /// Obstacle mask: `.npy` (`[H, W]`, bool or any integer / float type, non-zero = obstacle) or
    /// an 8/16-bit grayscale PNG (non-zero = obstacle).
    pub obstacles: PathBuf,
    /// Optional predicted and reference flow fields (`[H, W, 2]` float32).
    pub fields: Option<(PathBuf, PathBuf)>,
    /// Resampling length K.
    pub k: usize,
}

/// Read a `[K, 2]` trajectory stored as float32 or float64.
pub fn read_points(path: &Path) -> Result<Vec<[f64; 2]>> {
    let a: Array2<f64> = match read_npy::<f64, Ix2>(path, "a trajectory") {
        Ok(a) => a,
        Err(_) => {
            read_npy::<f32, Ix2>(path, "a trajectory (float32 or float64 [K, 2])")?.mapv(f64::from)
        }
    };
    if a.ncols() != 2 || a.nrows() == 0 {
        bail!(
            "{}: a trajectory must be [K, 2] with K >= 1, found {:?}",
            path.display(),
            a.shape()
        );
    }
    if let Some(v) = a.iter().find(|v| !v.is_finite()) {
        bail!(
            "{}: the trajectory holds a non-finite value ({v})",
            path.display()
        );
    }
    Ok(a.rows().into_iter().map(|r| [r[0], r[1]]).collect())
}

/// Read an obstacle mask (`true` = obstacle) from `.npy` (bool, u8, i32, i64, f32, f64; non-zero =
/// obstacle) or a grayscale PNG (non-zero = obstacle).
pub fn read_obstacle_mask(path: &Path) -> Result<Array2<bool>> {
    let is_png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if is_png {
        return Ok(read_label_png(path)?.mapv(|v| v != 0));
    }
    crate::io::check_npy_size(path)?;
    if let Ok(a) = ndarray_npy::read_npy::<_, Array2<bool>>(path) {
        return Ok(a);
    }
    if let Ok(a) = ndarray_npy::read_npy::<_, Array2<u8>>(path) {
        return Ok(a.mapv(|v| v != 0));
    }
    if let Ok(a) = ndarray_npy::read_npy::<_, Array2<i64>>(path) {
        return Ok(a.mapv(|v| v != 0));
    }
    if let Ok(a) = ndarray_npy::read_npy::<_, Array2<i32>>(path) {
        return Ok(a.mapv(|v| v != 0));
    }
    if let Ok(a) = ndarray_npy::read_npy::<_, Array2<f32>>(path) {
        return Ok(a.mapv(|v| v != 0.0));
    }
    let a = read_npy::<f64, Ix2>(
        path,
        "an obstacle mask ([H, W] bool, integer or float; non-zero = obstacle)",
    )?;
    Ok(a.mapv(|v| v != 0.0))
}

fn read_field(path: &Path) -> Result<Array3<f32>> {
    let f = read_npy::<f32, Ix3>(path, "a flow field (float32 [H, W, 2])")?;
    if f.dim().2 != 2 {
        bail!(
            "{}: a flow field must be [H, W, 2], found {:?}",
            path.display(),
            f.shape()
        );
    }
    Ok(f)
}

/// Run the job.
pub fn run_metrics(job: &MetricsJob) -> Result<EpisodeMetrics> {
    crate::limits::check_range("--k", job.k, 2, crate::limits::MAX_METRICS_K)?;
    let pred = read_points(&job.pred)?;
    let reference = read_points(&job.reference)?;
    if let Some(p) = reference
        .iter()
        .find(|p| !(0.0..=1.0).contains(&p[0]) || !(0.0..=1.0).contains(&p[1]))
    {
        bail!(
            "{}: reference point ({}, {}) is outside [0, 1]² (trajectories are normalized, not pixels)",
            job.reference.display(),
            p[0],
            p[1]
        );
    }
    let mask = read_obstacle_mask(&job.obstacles)?;
    if mask.is_empty() {
        bail!("{}: the obstacle mask is empty", job.obstacles.display());
    }
    let fields = match &job.fields {
        None => None,
        Some((fp, fr)) => {
            let (a, b) = (read_field(fp)?, read_field(fr)?);
            if a.dim() != b.dim() {
                bail!(
                    "{}: is {:?} but {} is {:?}; the predicted field must be on the annotated grid",
                    fp.display(),
                    a.shape(),
                    fr.display(),
                    b.shape()
                );
            }
            if (b.dim().0, b.dim().1) != mask.dim() {
                bail!(
                    "{}: the obstacle mask is {:?} but the fields are {:?}",
                    job.obstacles.display(),
                    mask.shape(),
                    &b.shape()[..2]
                );
            }
            for (f, p) in [(&a, fp), (&b, fr)] {
                if let Some(v) = f.iter().find(|v| !v.is_finite()) {
                    bail!(
                        "{}: the flow field holds a non-finite value ({v})",
                        p.display()
                    );
                }
            }
            Some((a, b))
        }
    };
    let m = episode_metrics(
        &pred,
        &reference,
        mask.view(),
        fields.as_ref().map(|(a, b)| (a.view(), b.view())),
        job.k,
    )?;
    Ok(m)
}
