//! Checkpoints of the paper preset (`cofl train --preset paper`): `config.json` is a
//! [`PaperTrainConfig`] (`"preset": "paper"`) that records the frozen SigLIP towers' directory;
//! `model.safetensors` holds the trained head.

use std::any::Any;
use std::path::Path;

use anyhow::Result;
use image::RgbImage;

use cofl_model::cofl::ContextField;
use cofl_model::predictor::{PaperPredictor, Predictor};

use super::{CheckpointKind, CheckpointModel};
use crate::presets::PaperTrainConfig;

/// The registry line.
pub(super) const KIND: CheckpointKind = CheckpointKind {
    name: "paper",
    weights: true,
    open: open_paper,
};

/// A loaded paper-preset model (frozen towers + trained head).
pub struct PaperModel {
    /// Its training configuration.
    pub config: PaperTrainConfig,
    predictor: PaperPredictor,
}

fn open_paper(
    dir: &Path,
    cfg_path: &Path,
    value: serde_json::Value,
) -> Result<Box<dyn CheckpointModel>> {
    let config: PaperTrainConfig = serde_json::from_value(value)
        .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
    let weights = dir.join("model.safetensors");
    let predictor =
        PaperPredictor::from_dirs(&config.siglip, &config.model, &weights).map_err(|e| {
            anyhow::anyhow!(
                "{} with the towers of {} (recorded in {}): {e}",
                weights.display(),
                config.siglip.display(),
                cfg_path.display()
            )
        })?;
    Ok(Box::new(PaperModel { config, predictor }))
}

impl CheckpointModel for PaperModel {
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
        self.predictor
            .field_for(image, instruction)
            .map_err(|e| anyhow::anyhow!("model forward failed: {e}"))
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
}
