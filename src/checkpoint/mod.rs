//! A trained checkpoint directory (`config.json`, `model.safetensors` and what its kind needs,
//! as `cofl train` writes into its run directory and its `best/`, and as shipped in
//! `models/cofl-tiny/`) loaded for inference.
//!
//! Checkpoints open through a registry of kinds, like methods: the `"preset"` field of
//! `config.json` names the kind (absent: `tiny`, the format of the first checkpoints) and
//! [`CHECKPOINT_KINDS`] maps it to a loader. A trained baseline is one more file and one more
//! line there; a method that needs its own kind asks [`Checkpoint::model`] for it by downcasting.

pub mod dp;
pub mod grounded;
mod paper;
pub mod tiny;

use std::any::Any;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use image::RgbImage;
use image::imageops::FilterType;

use cofl_model::cofl::ContextField;

pub use dp::DpModel;
pub use paper::PaperModel;
pub use tiny::TinyModel;

use crate::presets::{PaperTrainConfig, TrainConfig};

/// The checkpoint shipped with the repository and used by default (relative to the workspace
/// root): the grounded two-stage pipeline ([`grounded`]).
pub const SHIPPED_CHECKPOINT: &str = "models/cofl-grounded";

/// The shipped single-stage tiny model, whose `config.json` is also the tiny preset's recipe
/// (`cofl demo --train`, the `train_tiny` example).
pub const TINY_CHECKPOINT: &str = "models/cofl-tiny";

/// `rel` under the current directory when it holds a checkpoint there, else under this crate's
/// source tree (for `cargo run` from anywhere in it).
fn find_shipped(rel: &str) -> PathBuf {
    let local = PathBuf::from(rel);
    if local.join("config.json").is_file() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// The Euler time rule a checkpoint was tuned with: the `"rollout"` object of its `config.json`
/// (`{"mode": "stabilized", "alpha": 1.0, "beta": 0.1}`, grounded checkpoints), `None` when it
/// names none. An unreadable or invalid rule is an error naming the file.
pub fn configured_rule(dir: &Path) -> Result<Option<cofl_rollout::TimeRule>> {
    let path = dir.join("config.json");
    let value: serde_json::Value = serde_json::from_str(&read_file(&path)?)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let Some(rule) = value.get("rollout") else {
        return Ok(None);
    };
    let rule: cofl_rollout::TimeRule = serde_json::from_value(rule.clone())
        .map_err(|e| anyhow::anyhow!("{}: rollout: {e}", path.display()))?;
    rule.validate()
        .map_err(|e| anyhow::anyhow!("{}: rollout: {e}", path.display()))?;
    Ok(Some(rule))
}

/// `params` with the time rule of the checkpoint in `dir` ([`configured_rule`]) when the user
/// gave none (`rule_given`: `--mode`, `--alpha` or `--beta`) and the checkpoint names one; the
/// step count stays `params`'.
pub fn rollout_for(
    params: cofl_rollout::RolloutParams,
    rule_given: bool,
    dir: Option<&Path>,
) -> Result<cofl_rollout::RolloutParams> {
    match dir {
        Some(d) if !rule_given && d.join("config.json").is_file() => {
            Ok(cofl_rollout::RolloutParams {
                rule: configured_rule(d)?.unwrap_or(params.rule),
                ..params
            })
        }
        _ => Ok(params),
    }
}

/// The shipped checkpoint's directory ([`SHIPPED_CHECKPOINT`]).
pub fn shipped_checkpoint_dir() -> PathBuf {
    find_shipped(SHIPPED_CHECKPOINT)
}

/// The shipped single-stage tiny checkpoint's directory ([`TINY_CHECKPOINT`]).
pub fn tiny_checkpoint_dir() -> PathBuf {
    find_shipped(TINY_CHECKPOINT)
}

/// A model loaded from a checkpoint directory.
pub trait CheckpointModel: Send + Sync {
    /// The kind's name (the `"preset"` of `config.json`).
    fn kind(&self) -> &'static str;
    /// All parameters.
    fn param_count(&self) -> usize;
    /// Head parameters (for CoFL: fusion stack + query decoder), Table I's column.
    fn head_param_count(&self) -> usize;
    /// The flow field of (`image`, `instruction`), for kinds that have one.
    fn field(&self, image: &RgbImage, instruction: &str) -> Result<ContextField> {
        let _ = (image, instruction);
        bail!("a checkpoint of kind {} has no flow field", self.kind())
    }
    /// The concrete model, for [`Checkpoint::model`].
    fn as_any(&self) -> &dyn Any;
}

/// Opens the checkpoint in `dir` whose parsed `config.json` (at `config_path`) is `config`.
pub type OpenCheckpoint = fn(
    dir: &Path,
    config_path: &Path,
    config: serde_json::Value,
) -> Result<Box<dyn CheckpointModel>>;

/// One line of the checkpoint registry.
#[derive(Debug, Clone, Copy)]
pub struct CheckpointKind {
    /// The `"preset"` value of `config.json`.
    pub name: &'static str,
    /// Whether the directory itself holds `model.safetensors` (a composite kind keeps its
    /// weights in sub-checkpoints).
    pub weights: bool,
    /// The loader.
    pub open: OpenCheckpoint,
}

/// Every checkpoint kind.
pub const CHECKPOINT_KINDS: &[CheckpointKind] =
    &[tiny::KIND, paper::KIND, grounded::KIND, dp::KIND];

/// The kind assumed when `config.json` has no `"preset"`.
pub const DEFAULT_KIND: &str = "tiny";

/// A loaded checkpoint.
pub struct Checkpoint {
    dir: PathBuf,
    model: Box<dyn CheckpointModel>,
}

impl std::fmt::Debug for Checkpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Checkpoint")
            .field("dir", &self.dir)
            .field("preset", &self.preset())
            .field("parameters", &self.param_count())
            .finish()
    }
}

/// Normalised `[3, S, S]` pixels of `img` resized to `size²` exactly as the training loader
/// does (bilinear), then `(x/255 − 0.5)/0.5`.
pub fn model_pixels(img: &RgbImage, size: usize) -> Vec<f32> {
    let resized;
    let img = if img.width() as usize == size && img.height() as usize == size {
        img
    } else {
        resized = image::imageops::resize(img, size as u32, size as u32, FilterType::Triangle);
        &resized
    };
    let raw = img.as_raw();
    let mut px = Vec::with_capacity(3 * size * size);
    for c in 0..3 {
        px.extend((0..size * size).map(|i| (f32::from(raw[3 * i + c]) / 255.0 - 0.5) / 0.5));
    }
    px
}

impl Checkpoint {
    /// Load `dir` through the loader of its kind. Errors name the directory and the missing or
    /// malformed file.
    pub fn open(dir: &Path) -> Result<Self> {
        if !dir.is_dir() {
            bail!(
                "{}: not a directory (expected a cofl checkpoint)",
                dir.display()
            );
        }
        let cfg_path = dir.join("config.json");
        let cfg_text = read_file(&cfg_path)?;
        let value: serde_json::Value = serde_json::from_str(&cfg_text)
            .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
        let kind = match value.get("preset") {
            None => DEFAULT_KIND,
            Some(serde_json::Value::String(s)) => s.as_str(),
            Some(other) => bail!(
                "{}: \"preset\" must be a string, not {other}",
                cfg_path.display()
            ),
        };
        let entry = CHECKPOINT_KINDS
            .iter()
            .find(|k| k.name == kind)
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "{}: unknown checkpoint kind \"preset\": {kind:?} (known: {})",
                    cfg_path.display(),
                    CHECKPOINT_KINDS
                        .iter()
                        .map(|k| k.name)
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })?;
        let weights = dir.join("model.safetensors");
        if entry.weights && !weights.is_file() {
            bail!("{}: missing", weights.display());
        }
        let model = (entry.open)(dir, &cfg_path, value)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            model,
        })
    }

    /// The directory it was loaded from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The kind (`tiny`, `paper`, …).
    pub fn preset(&self) -> &'static str {
        self.model.kind()
    }

    /// The loaded model as its concrete type `M`, when it is one.
    pub fn model<M: 'static>(&self) -> Option<&M> {
        self.model.as_any().downcast_ref()
    }

    /// The tiny preset's training configuration (`None` for another kind).
    pub fn tiny_config(&self) -> Option<&TrainConfig> {
        self.model::<TinyModel>().map(|m| &m.config)
    }

    /// The paper preset's training configuration (`None` for another kind).
    pub fn paper_config(&self) -> Option<&PaperTrainConfig> {
        self.model::<PaperModel>().map(|m| &m.config)
    }

    /// Head parameters (fusion stack + query decoder), Table I's column.
    pub fn head_param_count(&self) -> usize {
        self.model.head_param_count()
    }

    /// All parameters.
    pub fn param_count(&self) -> usize {
        self.model.param_count()
    }

    /// The flow field of (`image`, `instruction`): preprocessing, tokenization, encoders and
    /// fusion run once here; the field then answers batched point queries.
    pub fn field(&self, image: &RgbImage, instruction: &str) -> Result<ContextField> {
        self.model
            .field(image, instruction)
            .with_context(|| format!("{}", self.dir.display()))
    }
}

/// The text of a checkpoint file, with an error naming it.
fn read_file(p: &Path) -> Result<String> {
    std::fs::read_to_string(p).with_context(|| {
        format!(
            "{}: cannot read (not a cofl checkpoint directory?)",
            p.display()
        )
    })
}

/// The example BEV image shipped in `assets/` with an instruction and a start.
#[derive(Debug, Clone)]
pub struct ShippedExample {
    /// `assets/example_bev.png`.
    pub image: PathBuf,
    /// Its semantic map, `assets/example_sem.png`.
    pub semantic: PathBuf,
    /// The instruction.
    pub instruction: String,
    /// The start, normalized.
    pub start: [f64; 2],
}

/// The shipped example (`assets/example.json`), found like [`shipped_checkpoint_dir`].
pub fn shipped_example() -> ShippedExample {
    let local = PathBuf::from("assets");
    let dir = if local.join("example.json").is_file() {
        local
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets")
    };
    #[derive(serde::Deserialize)]
    struct Meta {
        instruction: String,
        start: [f64; 2],
    }
    let meta: Option<Meta> = std::fs::read_to_string(dir.join("example.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let (instruction, start) = meta.map_or_else(
        || ("go to the sofa".to_string(), [0.5, 0.5]),
        |m| (m.instruction, m.start),
    );
    ShippedExample {
        image: dir.join("example_bev.png"),
        semantic: dir.join("example_sem.png"),
        instruction,
        start,
    }
}
