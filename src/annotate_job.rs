//! The `cofl annotate` job: files in, the contract's files out (DESIGN.md).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::json;

use cofl_annotate::{
    AnnotateParams, LabelMap, Side, TargetSpec, annotate, mask_u8, target_from_instruction,
};

use crate::io::{StagedDir, read_label_png};

/// Name accepted by `--labels` for the built-in mpcat40 table.
pub const BUILTIN_MPCAT40: &str = "mpcat40";

/// Everything `cofl annotate` needs.
#[derive(Debug, Clone)]
pub struct AnnotateJob {
    /// Semantic map PNG (8/16-bit grayscale, value = label index).
    pub semantic: PathBuf,
    /// Label TSV, or `mpcat40` for the built-in table.
    pub labels: PathBuf,
    /// What to annotate toward: a target, or an instruction to parse into one.
    pub target: TargetSource,
    /// Optional start for a reference trajectory, normalized.
    pub start: Option<[f64; 2]>,
    /// Parameters.
    pub params: AnnotateParams,
    /// Output directory.
    pub out: PathBuf,
}

/// Where the target comes from.
#[derive(Debug, Clone)]
pub enum TargetSource {
    /// Given explicitly (`--target`, `--instance`, `--side`).
    Spec(TargetSpec),
    /// Parsed from an instruction (`--instruction`) and resolved against the map's instances.
    Instruction(String),
}

/// What the job reports back.
#[derive(Debug, Clone)]
pub struct AnnotateReport {
    /// The output directory.
    pub out: PathBuf,
    /// Files written, relative to `out`.
    pub files: Vec<String>,
    /// Number of goal source pixels.
    pub sources: usize,
    /// Reachable free pixels.
    pub reachable: usize,
    /// Annotation time in ms (without file I/O).
    pub annotate_ms: f64,
}

/// Flags that override single fields of an [`AnnotateParams`] file.
#[derive(Debug, Clone, Default)]
pub struct ParamOverrides {
    /// λ_safe.
    pub lambda_safe: Option<f64>,
    /// ρ_safe (pixels).
    pub rho_safe: Option<f64>,
    /// w_g.
    pub w_goal: Option<f64>,
    /// w_obs.
    pub w_obs: Option<f64>,
    /// Smoothing σ (pixels).
    pub sigma: Option<f64>,
    /// Goal band width (pixels).
    pub band: Option<f64>,
    /// ε of the unit direction.
    pub epsilon: Option<f64>,
    /// Points of the resampled trajectory.
    pub points: Option<usize>,
}

impl ParamOverrides {
    /// The parameters of `path` (the defaults without one), with every flag given applied over
    /// them.
    pub fn apply_to_file(&self, path: Option<&Path>) -> Result<AnnotateParams> {
        let mut params = match path {
            Some(p) => AnnotateParams::from_toml_path(p)?,
            None => AnnotateParams::default(),
        };
        let set = |dst: &mut f64, v: Option<f64>| {
            if let Some(v) = v {
                *dst = v;
            }
        };
        set(&mut params.lambda_safe, self.lambda_safe);
        set(&mut params.rho_safe, self.rho_safe);
        set(&mut params.w_goal, self.w_goal);
        set(&mut params.w_obs, self.w_obs);
        set(&mut params.sigma, self.sigma);
        set(&mut params.band, self.band);
        set(&mut params.epsilon, self.epsilon);
        if let Some(k) = self.points {
            params.points = k;
        }
        Ok(params)
    }
}

impl TargetSource {
    /// The target of the flags: an instruction wins over `--target` (with its instance and
    /// side); one of the two is required.
    pub fn from_flags(
        instruction: Option<String>,
        target: Option<String>,
        instance: Option<usize>,
        side: Option<Side>,
    ) -> Result<Self> {
        match (instruction, target) {
            (Some(text), _) => Ok(TargetSource::Instruction(text)),
            (None, Some(category)) => Ok(TargetSource::Spec(TargetSpec {
                category,
                instance,
                side,
            })),
            (None, None) => anyhow::bail!("give --target NAME or --instruction TEXT"),
        }
    }
}

impl AnnotateReport {
    /// The one-line summary `cofl annotate` prints.
    pub fn summary_line(&self) -> String {
        format!(
            "wrote {} ({}): {} goal sources, {} reachable pixels, annotated in {:.2} ms",
            self.out.display(),
            self.files.join(", "),
            self.sources,
            self.reachable,
            self.annotate_ms
        )
    }
}

/// Load a label table: a TSV path or the built-in name [`BUILTIN_MPCAT40`].
pub fn load_labels(path: &Path) -> Result<LabelMap> {
    if path.as_os_str() == BUILTIN_MPCAT40 && !path.exists() {
        return Ok(LabelMap::mpcat40());
    }
    Ok(LabelMap::from_tsv_path(path)?)
}

/// Every file `cofl annotate` may write (a rerun into the same directory removes those it does
/// not write this time).
pub const OUTPUT_FILES: [&str; 7] = [
    "flow.npy",
    "dist_to_go_px.npy",
    "geodesic_cost.npy",
    "free.npy",
    "goal_sources.npy",
    "trajectory.npy",
    "annotation.json",
];

/// Run the job; nothing appears in `out` unless every file was written.
pub fn run_annotate(job: &AnnotateJob) -> Result<AnnotateReport> {
    let t_all = Instant::now();
    job.params.validate()?;
    let labels = load_labels(&job.labels)?;
    let semantic = read_label_png(&job.semantic)?;
    let in_map =
        |e: cofl_annotate::AnnotateError| anyhow::anyhow!("{}: {e}", job.semantic.display());
    let (target, meaning) = match &job.target {
        TargetSource::Spec(t) => (t.clone(), None),
        TargetSource::Instruction(text) => {
            let (t, m) =
                target_from_instruction(&semantic.view(), &labels, text).map_err(in_map)?;
            (t, Some(m))
        }
    };
    let ann = annotate(&semantic.view(), &labels, &target, &job.params).map_err(in_map)?;
    let trajectory = job
        .start
        .map(|s| ann.trajectory_from(s, job.params.points))
        .transpose()?;

    let (h, w) = ann.shape();
    let staged = StagedDir::new(&job.out)?;
    let mut files = vec![
        "flow.npy",
        "dist_to_go_px.npy",
        "geodesic_cost.npy",
        "free.npy",
        "goal_sources.npy",
    ];
    staged.write_npy("flow.npy", &ann.flow)?;
    staged.write_npy("dist_to_go_px.npy", &ann.dist_to_go_f32())?;
    staged.write_npy("geodesic_cost.npy", &ann.geodesic_cost_f32())?;
    staged.write_npy("free.npy", &mask_u8(&ann.free.view()))?;
    staged.write_npy("goal_sources.npy", &mask_u8(&ann.goal.sources.view()))?;
    if let Some(t) = &trajectory {
        let arr = ndarray::Array2::from_shape_fn((t.points.len(), 2), |(i, j)| t.points[i][j]);
        staged.write_npy("trajectory.npy", &arr)?;
        files.push("trajectory.npy");
    }
    files.push("annotation.json");
    let free_count = ann.free.iter().filter(|&&f| f).count();
    let reachable = ann.reachable_count();
    let meta = json!({
        "cofl_version": env!("CARGO_PKG_VERSION"),
        "semantic": job.semantic.display().to_string(),
        "labels": job.labels.display().to_string(),
        "shape": [h, w],
        "target": {
            "category": target.category,
            "instance": target.instance,
            "side": target.side.map(Side::as_str),
            "role": ann.goal.role,
        },
        "instruction": match (&job.target, &meaning) {
            (TargetSource::Instruction(text), Some(m)) => json!({"text": text, "meaning": m}),
            _ => serde_json::Value::Null,
        },
        "params": ann.params,
        "instances": ann.goal.instances,
        "chosen_instances": ann.goal.chosen,
        "fallback_instances": ann.goal.fallback_count(),
        "counts": {
            "pixels": h * w,
            "free": free_count,
            "obstacle": h * w - free_count,
            "goal_sources": ann.goal.source_count(),
            "reachable": reachable,
            "unreachable_free": free_count - reachable,
        },
        "b_obs": ann.b_obs,
        "max_dist_to_go_px": ann.d_pix.iter().copied().filter(|v| v.is_finite()).fold(0.0, f64::max),
        "unreachable_free_flow": [0.0, 0.0],
        "start": trajectory.as_ref().map(|t| json!({
            "requested": job.start,
            "cell": [t.start_cell.0, t.start_cell.1],
            "point": [t.start_cell.1 as f64 / w as f64, t.start_cell.0 as f64 / h as f64],
            "snapped": t.snapped,
            "length_px": t.length_px,
            "raw_points": t.raw.len(),
        })),
        "timings_ms": {
            "stages": ann.timings,
            "total_with_io": t_all.elapsed().as_secs_f64() * 1e3,
        },
        "files": files,
    });
    staged.write_text(
        "annotation.json",
        &serde_json::to_string_pretty(&meta).context("serialising annotation.json")?,
    )?;
    let out = staged.commit_owning(&OUTPUT_FILES)?;
    Ok(AnnotateReport {
        out,
        files: files.into_iter().map(String::from).collect(),
        sources: ann.goal.source_count(),
        reachable,
        annotate_ms: ann.timings.total_ms,
    })
}
