//! SigLIP 2 vision and text towers with Hugging Face weight names.
//!
//! [`SiglipModel`] mirrors `transformers`' `SiglipModel` (which also loads the SigLIP 2
//! checkpoints such as `google/siglip2-base-patch16-224`): the same module tree, so a
//! `model.safetensors` saved by Hugging Face loads unchanged (`vision_model.embeddings.
//! patch_embedding.weight`, `vision_model.encoder.layers.0.self_attn.q_proj.weight`, …,
//! `text_model.head.weight`, `logit_scale`, `logit_bias`). Everything is float32.
//!
//! - [`SiglipModel::from_dir`] loads `config.json`, `model.safetensors` (or a sharded
//!   `model.safetensors.index.json`) and `tokenizer.json` when present;
//!   [`SiglipModel::open`] also takes a hub id (`google/siglip2-base-patch16-224@main`),
//!   resolved through the `hf-hub` crate's cache and, unless `HF_HUB_OFFLINE` is set, its
//!   downloader ([`hub`]).
//! - [`preprocess_image`] and [`SiglipTokenizer`] prepare inputs like `SiglipImageProcessor`
//!   (bicubic resize, as the fixture confirms) and the SigLIP 2 processor (`padding="max_length"`).
//! - [`run_siglip`] runs both towers on the `pixel_values` and `input_ids` of a safetensors file
//!   and writes their outputs (the `cofl siglip` command).

mod config;
mod encoder;
mod error;
pub mod hub;
mod preprocess;
mod text;
mod vision;

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Result as CandleResult, Tensor};
use candle_nn::VarBuilder;

pub use config::{HiddenAct, SiglipConfig, SiglipTextConfig, SiglipVisionConfig};
pub use encoder::{EncoderShape, SiglipAttention, SiglipEncoder, SiglipEncoderLayer, SiglipMlp};
pub use error::SiglipError;
pub use preprocess::{
    IMAGE_MEAN, IMAGE_STD, SiglipTokenizer, load_image, preprocess_image, resize_rgb,
};
pub use text::{SiglipTextModel, SiglipTextOutput};
pub use vision::{
    PosInterpolation, SiglipAttentionPoolingHead, SiglipVisionEmbeddings, SiglipVisionModel,
    SiglipVisionOutput, interpolate_pos_embedding, interpolate_pos_embedding_with,
};

use error::one_line;

/// Names of the tensors [`run_siglip`] writes (those of the fixture's `expected.safetensors`).
pub const OUTPUT_NAMES: [&str; 4] = [
    "vision_last_hidden_state",
    "vision_pooler_output",
    "text_last_hidden_state",
    "text_pooler_output",
];

/// Reads every tensor of a checkpoint directory: `model.safetensors`, or the shards that
/// `model.safetensors.index.json` lists.
pub fn load_checkpoint_tensors(
    dir: &Path,
    device: &Device,
) -> Result<HashMap<String, Tensor>, SiglipError> {
    let single = dir.join("model.safetensors");
    let index = dir.join("model.safetensors.index.json");
    let files: Vec<PathBuf> = if single.is_file() || !index.is_file() {
        vec![single]
    } else {
        let text = std::fs::read_to_string(&index).map_err(|e| SiglipError::io(&index, &e))?;
        let json: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| SiglipError::weights(&index, e))?;
        let map = json
            .get("weight_map")
            .and_then(serde_json::Value::as_object)
            .ok_or_else(|| SiglipError::weights(&index, "no `weight_map` object"))?;
        let shards: BTreeSet<&str> = map.values().filter_map(serde_json::Value::as_str).collect();
        shards.into_iter().map(|s| dir.join(s)).collect()
    };
    let mut tensors = HashMap::new();
    for file in files {
        let bytes = std::fs::read(&file).map_err(|e| SiglipError::io(&file, &e))?;
        let part = candle_core::safetensors::load_buffer(&bytes, device)
            .map_err(|e| SiglipError::weights(&file, e))?;
        tensors.extend(part);
    }
    Ok(tensors)
}

/// A Hugging Face `SiglipModel`: both towers plus `logit_scale` and `logit_bias`, and the
/// tokenizer when one was loaded.
#[derive(Debug, Clone)]
pub struct SiglipModel {
    config: SiglipConfig,
    vision: SiglipVisionModel,
    text: SiglipTextModel,
    logit_scale: Tensor,
    logit_bias: Tensor,
    tokenizer: Option<SiglipTokenizer>,
}

impl SiglipModel {
    /// Builds the model from `vb` at the root of a `SiglipModel` state dict (`vision_model.*`,
    /// `text_model.*`, `logit_scale`, `logit_bias`). Works with any `VarBuilder` backend, e.g.
    /// a `VarMap` for training from scratch.
    pub fn new(config: &SiglipConfig, vb: VarBuilder) -> CandleResult<Self> {
        Ok(Self {
            config: config.clone(),
            vision: SiglipVisionModel::new(&config.vision_config, vb.pp("vision_model"))?,
            text: SiglipTextModel::new(&config.text_config, vb.pp("text_model"))?,
            logit_scale: vb.get(1, "logit_scale")?,
            logit_bias: vb.get(1, "logit_bias")?,
            tokenizer: None,
        })
    }

    /// Loads a Hugging Face model directory: `config.json`, `model.safetensors` (or its sharded
    /// index) and, when present, `tokenizer.json`.
    pub fn from_dir(dir: &Path, device: &Device) -> Result<Self, SiglipError> {
        let mut model = Self::from_dir_without_tokenizer(dir, device)?;
        let tok = dir.join("tokenizer.json");
        if tok.is_file() {
            let t = &model.config.text_config;
            model.tokenizer = Some(SiglipTokenizer::from_file(
                &tok,
                t.max_position_embeddings,
                t.pad_id(),
            )?);
        }
        Ok(model)
    }

    /// [`Self::from_dir`] without looking at `tokenizer.json`.
    pub fn from_dir_without_tokenizer(dir: &Path, device: &Device) -> Result<Self, SiglipError> {
        let config = SiglipConfig::from_file(&dir.join("config.json"))?;
        let tensors = load_checkpoint_tensors(dir, device)?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
        Self::new(&config, vb).map_err(|e| SiglipError::weights(&dir.join("model.safetensors"), e))
    }

    /// Loads a model given as a directory or as a hub id (`ORG/NAME[@REVISION]`), resolved by
    /// [`hub::resolve`]: the local Hugging Face cache first, then a download unless
    /// `HF_HUB_OFFLINE` is set.
    pub fn open(spec: &Path, device: &Device) -> Result<Self, SiglipError> {
        Self::from_dir(&hub::resolve(spec)?, device)
    }

    /// The configuration.
    pub fn config(&self) -> &SiglipConfig {
        &self.config
    }

    /// The vision tower.
    pub fn vision(&self) -> &SiglipVisionModel {
        &self.vision
    }

    /// The text tower.
    pub fn text(&self) -> &SiglipTextModel {
        &self.text
    }

    /// The tokenizer, when `tokenizer.json` was loaded.
    pub fn tokenizer(&self) -> Option<&SiglipTokenizer> {
        self.tokenizer.as_ref()
    }

    /// Replaces the tokenizer.
    pub fn set_tokenizer(&mut self, tokenizer: Option<SiglipTokenizer>) {
        self.tokenizer = tokenizer;
    }

    /// `logit_scale` (a log temperature, `[1]`).
    pub fn logit_scale(&self) -> &Tensor {
        &self.logit_scale
    }

    /// `logit_bias` (`[1]`).
    pub fn logit_bias(&self) -> &Tensor {
        &self.logit_bias
    }

    /// Runs the vision tower on normalised `pixel_values` `[b, c, h, w]`.
    pub fn forward_vision(&self, pixel_values: &Tensor) -> CandleResult<SiglipVisionOutput> {
        self.vision.forward(pixel_values)
    }

    /// Runs the text tower on `input_ids` `[b, seq]`.
    pub fn forward_text(&self, input_ids: &Tensor) -> CandleResult<SiglipTextOutput> {
        self.text.forward(input_ids)
    }

    /// `logits_per_image` `[n_images, n_texts]`: cosine similarity of the pooled outputs times
    /// `exp(logit_scale)` plus `logit_bias` (needs the vision head).
    pub fn logits_per_image(
        &self,
        pixel_values: &Tensor,
        input_ids: &Tensor,
    ) -> CandleResult<Tensor> {
        let image = self
            .forward_vision(pixel_values)?
            .pooler_output
            .ok_or_else(|| candle_core::Error::Msg("the vision tower has no head".into()))?;
        let text = self.forward_text(input_ids)?.pooler_output;
        let image = vision::l2_normalize(&image)?;
        let text = vision::l2_normalize(&text)?;
        let sims = image.matmul(&text.t()?)?;
        sims.broadcast_mul(&self.logit_scale.exp()?)?
            .broadcast_add(&self.logit_bias)
    }
}

fn bad_input(path: &Path, name: &str, message: impl std::fmt::Display) -> SiglipError {
    SiglipError::BadInput {
        path: path.to_path_buf(),
        name: name.to_string(),
        message: one_line(message),
    }
}

/// Checks `input_ids` (rank 1 or 2, integer, within the vocabulary and the position table) and
/// returns them as `[b, seq]` u32.
fn check_input_ids(
    ids: &Tensor,
    path: &Path,
    cfg: &SiglipTextConfig,
) -> Result<Tensor, SiglipError> {
    let name = "input_ids";
    let ids = match ids.rank() {
        1 => ids.unsqueeze(0).map_err(|e| bad_input(path, name, e))?,
        2 => ids.clone(),
        r => {
            return Err(bad_input(
                path,
                name,
                format!("rank {r}, expected [batch, seq]"),
            ));
        }
    };
    if ids.dtype().is_float() {
        return Err(bad_input(
            path,
            name,
            format!("dtype {:?}, expected integers", ids.dtype()),
        ));
    }
    let seq = ids.dim(1).map_err(|e| bad_input(path, name, e))?;
    if seq == 0 || seq > cfg.max_position_embeddings {
        return Err(bad_input(
            path,
            name,
            format!(
                "{seq} tokens; the model takes 1 to {}",
                cfg.max_position_embeddings
            ),
        ));
    }
    let values = ids
        .to_dtype(DType::I64)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1::<i64>())
        .map_err(|e| bad_input(path, name, e))?;
    if let Some(bad) = values
        .iter()
        .find(|&&v| v < 0 || v as u64 >= cfg.vocab_size as u64)
    {
        return Err(bad_input(
            path,
            name,
            format!("id {bad} outside the vocabulary of {}", cfg.vocab_size),
        ));
    }
    ids.to_dtype(DType::U32)
        .map_err(|e| bad_input(path, name, e))
}

/// Checks `pixel_values` (`[b, channels, h, w]` with `h`, `w` at least one patch) and returns
/// them as f32.
fn check_pixel_values(
    px: &Tensor,
    path: &Path,
    cfg: &SiglipVisionConfig,
) -> Result<Tensor, SiglipError> {
    let name = "pixel_values";
    let (_, c, h, w) = px.dims4().map_err(|_| {
        bad_input(
            path,
            name,
            format!(
                "shape {:?}, expected [batch, channels, height, width]",
                px.dims()
            ),
        )
    })?;
    if c != cfg.num_channels {
        return Err(bad_input(
            path,
            name,
            format!("{c} channels, the model takes {}", cfg.num_channels),
        ));
    }
    if h < cfg.patch_size || w < cfg.patch_size {
        return Err(bad_input(
            path,
            name,
            format!(
                "{h}×{w} pixels, smaller than one {0}×{0} patch",
                cfg.patch_size
            ),
        ));
    }
    px.to_dtype(DType::F32)
        .map_err(|e| bad_input(path, name, e))
}

/// Writes `tensors` to `out` atomically: a temporary file beside it, then a rename.
pub fn write_safetensors_atomic(
    tensors: &HashMap<String, Tensor>,
    out: &Path,
) -> Result<(), SiglipError> {
    let file_name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out.safetensors".to_string());
    let tmp = out.with_file_name(format!(".{file_name}.{}.tmp", std::process::id()));
    if let Err(e) = candle_core::safetensors::save(tensors, &tmp) {
        let _ = std::fs::remove_file(&tmp);
        return Err(SiglipError::Io {
            path: out.to_path_buf(),
            message: one_line(e),
        });
    }
    std::fs::rename(&tmp, out).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        SiglipError::io(out, &e)
    })
}

/// Runs the towers of the model in `model_dir` (a directory or a hub id, see [`hub::resolve`]) on the `pixel_values` (`[b, c, h, w]` f32) and
/// `input_ids` (`[b, seq]` integers) of the safetensors file `inputs`, and writes
/// `vision_last_hidden_state`, `vision_pooler_output` (when the model has a vision head),
/// `text_last_hidden_state` and `text_pooler_output` as f32 to `out` (atomically). Either input
/// may be absent, not both. Returns the names and shapes written.
pub fn run_siglip(
    model_dir: &Path,
    inputs: &Path,
    out: &Path,
) -> Result<Vec<(String, Vec<usize>)>, SiglipError> {
    run_siglip_on(model_dir, inputs, out, &Device::Cpu)
}

/// [`run_siglip`] on a chosen device.
pub fn run_siglip_on(
    model_dir: &Path,
    inputs: &Path,
    out: &Path,
    device: &Device,
) -> Result<Vec<(String, Vec<usize>)>, SiglipError> {
    let bytes = std::fs::read(inputs).map_err(|e| SiglipError::io(inputs, &e))?;
    let map = candle_core::safetensors::load_buffer(&bytes, device)
        .map_err(|e| SiglipError::weights(inputs, e))?;
    let pixel_values = map.get("pixel_values");
    let input_ids = map.get("input_ids");
    if pixel_values.is_none() && input_ids.is_none() {
        return Err(SiglipError::MissingTensor {
            path: inputs.to_path_buf(),
            name: "pixel_values` or `input_ids".to_string(),
        });
    }
    let model = SiglipModel::from_dir_without_tokenizer(&hub::resolve(model_dir)?, device)?;
    let mut outputs: Vec<(String, Tensor)> = Vec::new();
    if let Some(px) = pixel_values {
        let px = check_pixel_values(px, inputs, &model.config.vision_config)?;
        let v = model
            .forward_vision(&px)
            .map_err(|e| SiglipError::compute(inputs, e))?;
        outputs.push((OUTPUT_NAMES[0].into(), v.last_hidden_state));
        if let Some(p) = v.pooler_output {
            outputs.push((OUTPUT_NAMES[1].into(), p));
        }
    }
    if let Some(ids) = input_ids {
        let ids = check_input_ids(ids, inputs, &model.config.text_config)?;
        let t = model
            .forward_text(&ids)
            .map_err(|e| SiglipError::compute(inputs, e))?;
        outputs.push((OUTPUT_NAMES[2].into(), t.last_hidden_state));
        outputs.push((OUTPUT_NAMES[3].into(), t.pooler_output));
    }
    let mut tensors = HashMap::new();
    let mut report = Vec::new();
    for (name, t) in outputs {
        let t = t
            .to_dtype(DType::F32)
            .and_then(|t| t.to_device(&Device::Cpu))
            .and_then(|t| t.contiguous())
            .map_err(|e| SiglipError::compute(out, e))?;
        report.push((name.clone(), t.dims().to_vec()));
        tensors.insert(name, t);
    }
    write_safetensors_atomic(&tensors, out)?;
    Ok(report)
}
