//! The training configurations of the two presets, as a run's `config.json` holds them: what a
//! checkpoint is made of. Inference (`checkpoint`) reads these without importing the training
//! jobs; `train_job` and `paper_train` run them.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use cofl_data::sampler::QuerySampler;
use cofl_model::cofl::{CoflConfig, TinyEncoderConfig};
use cofl_model::optim::AdamWConfig;

/// Everything a training run is made of (saved as the run's `config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// The CoFL network.
    pub model: CoflConfig,
    /// The tiny image and text encoders.
    pub encoders: TinyEncoderConfig,
    /// Optimiser.
    pub optim: AdamWConfig,
    /// Epochs over the training split.
    pub epochs: usize,
    /// Examples per step.
    pub batch_size: usize,
    /// `N_s`, queries per example.
    pub queries: usize,
    /// Query sampler.
    pub sampler: QuerySampler,
    /// Image side given to the model.
    pub image_size: usize,
    /// Linear warmup steps.
    pub warmup_steps: usize,
    /// Final learning rate as a fraction of the peak.
    pub min_lr_ratio: f64,
    /// Global gradient-norm clip.
    pub clip: f64,
    /// Seed of the weights, the data order and the queries.
    pub seed: u64,
    /// Weight of the auxiliary goal-localisation loss (cross-entropy of the context tokens'
    /// goal logits against the share of the goal in each token's cell; needs
    /// `encoders.goal_head`). 0 = off; the validation loss never includes it.
    pub goal_weight: f64,
    /// Weight of the pixel path's dense goal loss (cross-entropy of one goal logit per stride-4
    /// cell against the share of the goal band in it; needs `encoders.pixel_channels > 0`).
    /// 0 = off; the validation loss never includes it.
    pub dense_goal_weight: f64,
    /// Weight of the pixel path's dense semantic loss (cross-entropy of one logit per class per
    /// stride-4 cell against the view's semantic label at the cell centre; needs
    /// `encoders.pixel_channels > 0` and `encoders.semantic_classes` ≥ the dataset's label
    /// count). 0 = off; the validation loss never includes it.
    pub semantic_weight: f64,
    /// Weight of the target mask's category loss (cross-entropy of the instruction's category
    /// logits against the target's label; needs `encoders.target_mask`). 0 = off; the
    /// validation loss never includes it.
    pub target_weight: f64,
    /// Wall-clock budget of the run in seconds (`--budget`): the run ends when its training time
    /// (summed over invocations) reaches it, and the cosine schedule runs over that time instead
    /// of over `epochs`. `None`: `epochs` epochs.
    pub budget_s: Option<f64>,
    /// Query sampler of the validation loss (`None`: the training `sampler`). A fixed validation
    /// sampler keeps the validation loss comparable between runs that train on different query
    /// distributions.
    pub val_sampler: Option<QuerySampler>,
    /// Queries per validation example (`None`: `queries`).
    pub val_queries: Option<usize>,
    /// Warm start: a tiny checkpoint directory (or its `model.safetensors`) whose tensors are
    /// copied into the fresh model where names and shapes match (new parts such as FiLM and the
    /// pixel path keep their initialisation, which leaves the loaded model's output unchanged).
    /// Used once, when the run starts; a resumed run loads its own weights.
    pub init_from: Option<PathBuf>,
    /// The goal-input diagnostic: paint the true goal band into every training and validation
    /// view (`cofl_data::hint`). A model trained so must be evaluated with `cofl eval
    /// --goal-hint`; it is a measurement of the field without grounding, not a method.
    pub goal_hint: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            model: CoflConfig::tiny(),
            encoders: TinyEncoderConfig::tiny(),
            optim: AdamWConfig {
                lr: 1e-3,
                ..AdamWConfig::default()
            },
            epochs: 5,
            batch_size: 8,
            queries: 256,
            sampler: QuerySampler::Stratified { grid: 16 },
            image_size: 128,
            warmup_steps: 50,
            min_lr_ratio: 0.05,
            clip: 1.0,
            seed: 0,
            goal_weight: 0.0,
            dense_goal_weight: 0.0,
            semantic_weight: 0.0,
            target_weight: 0.0,
            budget_s: None,
            val_sampler: None,
            val_queries: None,
            init_from: None,
            goal_hint: false,
        }
    }
}

/// Configuration of a paper-preset run (its `config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PaperTrainConfig {
    /// Always `"paper"` (tells checkpoints of the two presets apart).
    pub preset: String,
    /// The SigLIP (2) checkpoint directory (absolute once the run starts).
    pub siglip: PathBuf,
    /// The head; its vision and text widths are set from the towers.
    pub model: CoflConfig,
    /// Optimiser (the paper: lr 1e-4, weight decay 1e-5).
    pub optim: AdamWConfig,
    /// Epochs.
    pub epochs: usize,
    /// Examples per step (the paper: 32).
    pub batch_size: usize,
    /// `N_s` (the paper: 1000).
    pub queries: usize,
    /// Query sampler (the paper: stratified).
    pub sampler: QuerySampler,
    /// Linear warmup steps.
    pub warmup_steps: usize,
    /// Final learning rate as a fraction of the peak.
    pub min_lr_ratio: f64,
    /// Global gradient-norm clip.
    pub clip: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for PaperTrainConfig {
    fn default() -> Self {
        Self {
            preset: "paper".into(),
            siglip: PathBuf::new(),
            model: CoflConfig::paper(),
            optim: AdamWConfig {
                lr: 1e-4,
                weight_decay: 1e-5,
                ..AdamWConfig::default()
            },
            epochs: 50,
            batch_size: 32,
            queries: 1000,
            sampler: QuerySampler::Stratified { grid: 16 },
            warmup_steps: 500,
            min_lr_ratio: 0.01,
            clip: 1.0,
            seed: 0,
        }
    }
}
