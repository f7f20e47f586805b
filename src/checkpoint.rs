//! A trained checkpoint directory (`config.json`, `tokenizer.json`, `model.safetensors`, as
//! `cofl train` writes into its run directory and its `best/`, and as shipped in
//! `models/cofl-tiny/`) loaded for inference: one (image, instruction) → a flow field.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{Context, Result, bail};
use image::RgbImage;
use image::imageops::FilterType;

use cofl_model::cofl::ContextField;
use cofl_model::predictor::{HostInput, PaperPredictor, Predictor, TinyPredictor};
use cofl_model::tokenizer::encode;

use crate::paper_train::PaperTrainConfig;
use crate::train_job::TrainConfig;

/// The checkpoint shipped with the repository (relative to the workspace root).
pub const SHIPPED_CHECKPOINT: &str = "models/cofl-tiny";

/// The shipped checkpoint's directory: `models/cofl-tiny` under the current directory when it
/// exists there, else under this crate's source tree (for `cargo run` from anywhere in it).
pub fn shipped_checkpoint_dir() -> PathBuf {
    let local = PathBuf::from(SHIPPED_CHECKPOINT);
    if local.join("model.safetensors").is_file() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join(SHIPPED_CHECKPOINT)
}

/// A loaded checkpoint.
pub struct Checkpoint {
    dir: PathBuf,
    model: Loaded,
}

enum Loaded {
    Tiny {
        config: Box<TrainConfig>,
        tokenizer: Box<tokenizers::Tokenizer>,
        predictor: Box<TinyPredictor>,
    },
    Paper {
        config: Box<PaperTrainConfig>,
        predictor: Box<PaperPredictor>,
    },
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
    /// Load `dir` (a tiny or a paper-preset checkpoint). Errors name the directory and the
    /// missing or malformed file.
    pub fn open(dir: &Path) -> Result<Self> {
        if !dir.is_dir() {
            bail!(
                "{}: not a directory (expected a cofl checkpoint)",
                dir.display()
            );
        }
        let read = |name: &str| -> Result<String> {
            let p = dir.join(name);
            std::fs::read_to_string(&p).with_context(|| {
                format!(
                    "{}: cannot read (not a cofl checkpoint directory?)",
                    p.display()
                )
            })
        };
        let cfg_path = dir.join("config.json");
        let cfg_text = read("config.json")?;
        let weights = dir.join("model.safetensors");
        if !weights.is_file() {
            bail!("{}: missing", weights.display());
        }
        let mismatch = |e: String| {
            anyhow::anyhow!(
                "{}: does not match {}: {e}",
                weights.display(),
                cfg_path.display()
            )
        };
        let value: serde_json::Value = serde_json::from_str(&cfg_text)
            .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
        let model = if value.get("preset").and_then(|v| v.as_str()) == Some("paper") {
            let config: PaperTrainConfig = serde_json::from_value(value)
                .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
            let predictor = PaperPredictor::from_dirs(&config.siglip, &config.model, &weights)
                .map_err(|e| {
                    anyhow::anyhow!(
                        "{} with the towers of {} (recorded in {}): {e}",
                        weights.display(),
                        config.siglip.display(),
                        cfg_path.display()
                    )
                })?;
            Loaded::Paper {
                config: Box::new(config),
                predictor: Box::new(predictor),
            }
        } else {
            let config: TrainConfig = serde_json::from_value(value)
                .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
            let tok_path = dir.join("tokenizer.json");
            let tokenizer = tokenizers::Tokenizer::from_str(&read("tokenizer.json")?)
                .map_err(|e| anyhow::anyhow!("{}: {e}", tok_path.display()))?;
            let predictor =
                TinyPredictor::load(&weights, &config.model, &config.encoders, config.image_size)
                    .map_err(|e| mismatch(e.to_string()))?;
            Loaded::Tiny {
                config: Box::new(config),
                tokenizer: Box::new(tokenizer),
                predictor: Box::new(predictor),
            }
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            model,
        })
    }

    /// The directory it was loaded from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `tiny` or `paper`.
    pub fn preset(&self) -> &'static str {
        match self.model {
            Loaded::Tiny { .. } => "tiny",
            Loaded::Paper { .. } => "paper",
        }
    }

    /// The tiny preset's training configuration (`None` for a paper checkpoint).
    pub fn tiny_config(&self) -> Option<&TrainConfig> {
        match &self.model {
            Loaded::Tiny { config, .. } => Some(config),
            Loaded::Paper { .. } => None,
        }
    }

    /// The paper preset's training configuration (`None` for a tiny checkpoint).
    pub fn paper_config(&self) -> Option<&PaperTrainConfig> {
        match &self.model {
            Loaded::Paper { config, .. } => Some(config),
            Loaded::Tiny { .. } => None,
        }
    }

    fn predictor(&self) -> &dyn Predictor {
        match &self.model {
            Loaded::Tiny { predictor, .. } => predictor.as_ref(),
            Loaded::Paper { predictor, .. } => predictor.as_ref(),
        }
    }

    /// Head parameters (fusion stack + query decoder), Table I's column.
    pub fn head_param_count(&self) -> usize {
        self.predictor().head_param_count()
    }

    /// All parameters.
    pub fn param_count(&self) -> usize {
        self.predictor().param_count()
    }

    /// The flow field of (`image`, `instruction`): preprocessing, tokenization, encoders and
    /// fusion run once here; the field then answers batched point queries.
    pub fn field(&self, image: &RgbImage, instruction: &str) -> Result<ContextField> {
        let failed = |e| anyhow::anyhow!("{}: model forward failed: {e}", self.dir.display());
        match &self.model {
            Loaded::Tiny {
                config,
                tokenizer,
                predictor,
            } => {
                let size = config.image_size;
                let pixels = model_pixels(image, size);
                let (ids, mask) = encode(tokenizer, instruction)
                    .map_err(|e| anyhow::anyhow!("tokenizer: {e}"))?;
                let mask: Vec<f32> = mask.into_iter().map(|m| m as f32).collect();
                predictor
                    .field(&HostInput {
                        size,
                        pixels: &pixels,
                        ids: &ids,
                        mask: &mask,
                    })
                    .map_err(failed)
            }
            Loaded::Paper { predictor, .. } => {
                predictor.field_for(image, instruction).map_err(failed)
            }
        }
    }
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
