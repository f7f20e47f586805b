//! Checkpoints of the Diffusion-Policy baselines (`cofl train --preset dp-*`): `config.json` is a
//! [`DpTrainConfig`] (`"preset": "dp"`, with the run's `s_delta`), beside it `tokenizer.json` and
//! `model.safetensors`.

use std::any::Any;
use std::path::Path;
use std::str::FromStr;

use anyhow::Context as _;
use anyhow::Result;
use image::RgbImage;

use cofl_model::dp::DpPolicy;
use cofl_model::tokenizer::encode;

use super::{CheckpointKind, CheckpointModel, model_pixels, read_file};
use crate::presets::DpTrainConfig;

/// The registry line.
pub(super) const KIND: CheckpointKind = CheckpointKind {
    name: "dp",
    weights: true,
    open: open_dp,
};

/// A loaded DP baseline.
pub struct DpModel {
    /// Its training configuration (with `s_delta`).
    pub config: DpTrainConfig,
    /// `s_Δ` of its training data.
    pub s_delta: f64,
    tokenizer: tokenizers::Tokenizer,
    policy: DpPolicy,
}

fn open_dp(
    dir: &Path,
    cfg_path: &Path,
    value: serde_json::Value,
) -> Result<Box<dyn CheckpointModel>> {
    let config: DpTrainConfig = serde_json::from_value(value)
        .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
    config.validate(&format!("{}: ", cfg_path.display()))?;
    let s_delta = config.s_delta.ok_or_else(|| {
        anyhow::anyhow!("{}: no s_delta (an unfinished run?)", cfg_path.display())
    })?;
    let tok_path = dir.join("tokenizer.json");
    let tokenizer = tokenizers::Tokenizer::from_str(&read_file(&tok_path)?)
        .map_err(|e| anyhow::anyhow!("{}: {e}", tok_path.display()))?;
    let weights = dir.join("model.safetensors");
    let policy =
        DpPolicy::load(&weights, &config.dp, &config.model, &config.encoders).map_err(|e| {
            anyhow::anyhow!(
                "{}: does not match {}: {e}",
                weights.display(),
                cfg_path.display()
            )
        })?;
    Ok(Box::new(DpModel {
        config,
        s_delta,
        tokenizer,
        policy,
    }))
}

impl DpModel {
    /// The policy.
    pub fn policy(&self) -> &DpPolicy {
        &self.policy
    }

    /// The context C (1, Nv, d) of (`image`, `instruction`).
    pub fn context(&self, image: &RgbImage, instruction: &str) -> Result<cofl_model::dp::Context> {
        let size = self.config.image_size;
        let pixels = model_pixels(image, size);
        let (ids, mask) =
            encode(&self.tokenizer, instruction).map_err(|e| anyhow::anyhow!("tokenizer: {e}"))?;
        let mask: Vec<f32> = mask.into_iter().map(|m| m as f32).collect();
        self.policy
            .encode_host(&pixels, size, &ids, &mask)
            .context("DP encoder")
    }
}

impl CheckpointModel for DpModel {
    fn kind(&self) -> &'static str {
        KIND.name
    }
    fn param_count(&self) -> usize {
        self.policy.param_count()
    }
    fn head_param_count(&self) -> usize {
        self.policy.denoiser_param_count()
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
}
