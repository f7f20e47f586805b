//! Checkpoints of the tiny preset (`cofl train`): its `config.json` is a [`TrainConfig`], beside
//! it `tokenizer.json` (the word-level tokenizer the run built) and `model.safetensors`.

use std::any::Any;
use std::path::Path;
use std::str::FromStr;

use anyhow::Result;
use image::RgbImage;

use cofl_model::cofl::ContextField;
use cofl_model::predictor::{HostInput, Predictor, TinyPredictor};
use cofl_model::tokenizer::encode;

use super::{CheckpointKind, CheckpointModel, model_pixels, read_file};
use crate::presets::TrainConfig;

/// The registry line.
pub(super) const KIND: CheckpointKind = CheckpointKind {
    name: "tiny",
    weights: true,
    open: open_tiny,
};

/// A loaded tiny-preset model.
pub struct TinyModel {
    /// Its training configuration.
    pub config: TrainConfig,
    tokenizer: tokenizers::Tokenizer,
    predictor: TinyPredictor,
}

fn open_tiny(
    dir: &Path,
    cfg_path: &Path,
    value: serde_json::Value,
) -> Result<Box<dyn CheckpointModel>> {
    let config: TrainConfig = serde_json::from_value(value)
        .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
    config.validate(&format!("{}: ", cfg_path.display()))?;
    let tok_path = dir.join("tokenizer.json");
    let tokenizer = tokenizers::Tokenizer::from_str(&read_file(&tok_path)?)
        .map_err(|e| anyhow::anyhow!("{}: {e}", tok_path.display()))?;
    let weights = dir.join("model.safetensors");
    let predictor =
        TinyPredictor::load(&weights, &config.model, &config.encoders, config.image_size).map_err(
            |e| {
                anyhow::anyhow!(
                    "{}: does not match {}: {e}",
                    weights.display(),
                    cfg_path.display()
                )
            },
        )?;
    Ok(Box::new(TinyModel {
        config,
        tokenizer,
        predictor,
    }))
}

impl TinyModel {
    /// Pixels, token ids and mask of (`image`, `instruction`) as the model reads them.
    fn inputs(
        &self,
        image: &RgbImage,
        instruction: &str,
    ) -> Result<(Vec<f32>, Vec<u32>, Vec<f32>)> {
        let pixels = model_pixels(image, self.config.image_size);
        let (ids, mask) =
            encode(&self.tokenizer, instruction).map_err(|e| anyhow::anyhow!("tokenizer: {e}"))?;
        Ok((pixels, ids, mask.into_iter().map(|m| m as f32).collect()))
    }

    fn host<'a>(&self, pixels: &'a [f32], ids: &'a [u32], mask: &'a [f32]) -> HostInput<'a> {
        HostInput {
            size: self.config.image_size,
            pixels,
            ids,
            mask,
        }
    }

    /// The model's dense goal distribution over its stride-4 cells (row-major, sums to 1) and
    /// the grid side; `None` for a model without a pixel path.
    pub fn goal_distribution(
        &self,
        image: &RgbImage,
        instruction: &str,
    ) -> Result<Option<(Vec<f32>, usize)>> {
        let (pixels, ids, mask) = self.inputs(image, instruction)?;
        self.predictor
            .goal_distribution(&self.host(&pixels, &ids, &mask))
            .map_err(|e| anyhow::anyhow!("model forward failed: {e}"))
    }

    /// [`Self::goal_distribution`] with the target mask the grounder read, where the model has
    /// one (`cofl_model::predictor::GoalOutputs`).
    pub fn goal_outputs(
        &self,
        image: &RgbImage,
        instruction: &str,
    ) -> Result<Option<cofl_model::predictor::GoalOutputs>> {
        let (pixels, ids, mask) = self.inputs(image, instruction)?;
        self.predictor
            .goal_outputs(&self.host(&pixels, &ids, &mask))
            .map_err(|e| anyhow::anyhow!("model forward failed: {e}"))
    }
}

impl CheckpointModel for TinyModel {
    fn kind(&self) -> &'static str {
        KIND.name
    }
    fn param_count(&self) -> usize {
        self.predictor.param_count()
    }
    fn head_param_count(&self) -> usize {
        self.predictor.head_param_count()
    }
    fn field(&self, image: &RgbImage, instruction: &str) -> Result<ContextField> {
        let (pixels, ids, mask) = self.inputs(image, instruction)?;
        self.predictor
            .field(&self.host(&pixels, &ids, &mask))
            .map_err(|e| anyhow::anyhow!("model forward failed: {e}"))
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
}
