//! The training configurations of the presets (tiny, paper and the DP baselines), as a run's `config.json` holds them: what a
//! checkpoint is made of. Inference (`checkpoint`) reads these without importing the training
//! jobs; `train_job` and `paper_train` run them.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use cofl_data::sampler::QuerySampler;
use cofl_model::cofl::{CoflConfig, TinyEncoderConfig};
use cofl_model::dp::{DpConfig, DpMethod, DpSize};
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
    /// Data parallelism: every batch is cut into this many consecutive slices whose gradients
    /// are computed at once on rayon's pool (one graph per slice) and summed by the slices'
    /// shares — the whole batch's gradient up to rounding. 0 (the default): one slice per thread
    /// of the pool (`RAYON_NUM_THREADS`, else the cores), at most `batch_size`; 1: one graph per
    /// step, parallel only inside the kernels. On 2 cores, 2 slices train 1.9× as fast as one
    /// thread (BENCHMARKS.md).
    pub grad_workers: usize,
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
    /// With `goal_hint`: `0` paints the goal band; `g > 0` (at most 256) paints the cells of a
    /// `g × g` grid that hold goal pixels (`cofl_data::hint::paint_cell_hint`), the format in
    /// which a goal predictor's output is painted.
    pub goal_hint_cells: usize,
    /// Data augmentation: mirror a seeded half of the training examples left to right (view,
    /// points, field vectors, grids and the instruction's *left* ↔ *right*;
    /// `cofl_data::mirror`). Validation examples are never mirrored.
    pub mirror: bool,
    /// Data augmentation: translate a seeded half of the training examples by up to this
    /// fraction of the view (at most 0.5), in whole stride-4 cells, the entering border edge-padded
    /// (`cofl_data::shift`; 0: never). Validation examples are never shifted.
    pub shift: f64,
    /// With `shift > 0`: what a shift keeps inside besides the goal — `"category"` (every cell of
    /// the instructed category, the default) or `"instances"` (at least half of every instance's
    /// cells: objects may be cut by the border, never removed; `cofl_data::shift::ShiftRule`).
    pub shift_rule: cofl_data::shift::ShiftRule,
    /// Data augmentation of a field trained on painted goal cells (`goal_hint_cells > 0`): the
    /// probability that a training example's cells are jittered the way a grounder's painted
    /// cells differ from the goal's (`cofl_data::hint_jitter`; 0: never). Validation examples
    /// keep the exact cells.
    pub hint_jitter: f64,
    /// A field trained on painted goal cells (`goal_hint_cells > 0`) can also be shown the cells
    /// a goal grounder painted: a hint table (`cofl data hints`, `cofl_data::hint_table`, of the
    /// `goal_hint_cells` grid) whose cells replace the true goal's for a seeded share
    /// (`hint_file_share`) of the training examples it records; the others are jittered as
    /// `hint_jitter` says. Validation examples keep the exact cells. Read when the run starts.
    pub hint_file: Option<PathBuf>,
    /// With `hint_file`: the probability that a recorded training example paints the grounder's
    /// cells (default 0.5).
    pub hint_file_share: f64,
    /// With `hint_file`: paint only the grounder's hits, the recorded hints whose most probable
    /// cell is a goal cell (the others keep the true goal's cells).
    pub hint_file_hits_only: bool,
    /// Train the segmenter alone (`encoders.segmenter_channels`): every step runs only the
    /// segmenter on the batch's views and optimises its semantic cross-entropy, so the rest of
    /// the model keeps the weights it started with (`init_from`) and a step costs a fraction of a
    /// full one. The training and validation losses are that cross-entropy. Needs
    /// `semantic_weight > 0` (the labels) and no other auxiliary loss.
    pub segmenter_only: bool,
    /// Class balance of the optimised semantic loss, in [0, 1]: each stride-4 cell weighs
    /// `c_k^(−power)` by its class's cell count in the batch, so small objects count against
    /// floor and walls (`cofl_model::cofl::pixel::class_balance_weights`; 0: the plain
    /// cross-entropy). The logged and validation semantic losses stay the plain cross-entropy.
    /// Needs `semantic_weight > 0`.
    pub semantic_balance: f64,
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
            grad_workers: 0,
            budget_s: None,
            val_sampler: None,
            val_queries: None,
            init_from: None,
            goal_hint: false,
            goal_hint_cells: 0,
            mirror: false,
            shift: 0.0,
            shift_rule: cofl_data::shift::ShiftRule::Category,
            hint_jitter: 0.0,
            hint_file: None,
            hint_file_share: 0.5,
            hint_file_hits_only: false,
            segmenter_only: false,
            semantic_balance: 0.0,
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
    /// Wall-clock budget in seconds (as [`TrainConfig::budget_s`]): the cosine schedule runs
    /// over it and the run ends when it is spent.
    pub budget_s: Option<f64>,
    /// Query sampler of the end-of-epoch validation loss, when it differs from `sampler` (as
    /// [`TrainConfig::val_sampler`]: the coverage study measures every variant on stratified
    /// queries).
    pub val_sampler: Option<QuerySampler>,
}

impl PaperTrainConfig {
    /// Checks the values a TOML file can get wrong, naming the key (`prefix` names the file).
    pub fn validate(&self, prefix: &str) -> anyhow::Result<()> {
        use crate::limits::*;
        let key = |k: &str| format!("{prefix}{k}");
        check_range(&key("epochs"), self.epochs, 1, MAX_EPOCHS)?;
        check_range(&key("batch_size"), self.batch_size, 1, MAX_BATCH)?;
        check_range(&key("queries"), self.queries, 1, MAX_QUERIES)?;
        validate_sampler(&key("sampler"), &self.sampler)?;
        if let Some(v) = &self.val_sampler {
            validate_sampler(&key("val_sampler"), v)?;
        }
        if let Some(b) = self.budget_s {
            check_real(&key("budget_s"), b, 1e-3, 1e7)?;
        }
        Ok(())
    }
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
            budget_s: None,
            val_sampler: None,
        }
    }
}

impl TrainConfig {
    /// The slices of every batch ([`Self::grad_workers`], 0 resolved to the pool's threads).
    pub fn gradient_slices(&self) -> usize {
        match self.grad_workers {
            0 => rayon::current_num_threads().clamp(1, self.batch_size.max(1)),
            n => n,
        }
    }

    /// Cells per side of the stride-4 grid of the pixel path, the segmenter, the semantic labels
    /// and the dense goal: `image_size / 4`, of the view pooled by `encoders.segmenter_scale`.
    pub fn cell_grid(&self) -> usize {
        self.image_size / 4 / self.encoders.segmenter_scale.max(1)
    }

    /// Checks every value of the configuration on its own and against the others, with the size
    /// limits of [`crate::limits`]: run when a TOML file or a checkpoint's `config.json` is read
    /// and again before a run starts. Errors name the key (`prefix` names the file).
    pub fn validate(&self, prefix: &str) -> anyhow::Result<()> {
        use crate::limits::*;
        let key = |k: &str| format!("{prefix}{k}");
        check_range(&key("epochs"), self.epochs, 1, MAX_EPOCHS)?;
        check_range(&key("batch_size"), self.batch_size, 1, MAX_BATCH)?;
        check_range(&key("queries"), self.queries, 1, MAX_QUERIES)?;
        if let Some(q) = self.val_queries {
            check_range(&key("val_queries"), q, 1, MAX_QUERIES)?;
        }
        let scale = self.encoders.segmenter_scale.clamp(1, 64);
        let stride = scale * (4usize << self.encoders.cnn_channels.len().min(8));
        check_range(
            &key("image_size"),
            self.image_size,
            stride.min(MAX_IMAGE_SIZE),
            MAX_IMAGE_SIZE,
        )?;
        if self.image_size % (4 * scale) != 0 {
            anyhow::bail!(
                "{}: {} is not a multiple of {} (4 × encoders.segmenter_scale)",
                key("image_size"),
                self.image_size,
                4 * scale
            );
        }
        let seg = self.encoders.segmenter_channels.len();
        if seg > 0 && seg <= 8 && self.image_size % (1usize << seg) != 0 {
            anyhow::bail!(
                "{}: {} is not a multiple of {} (the segmenter's {seg} stride-2 stages)",
                key("image_size"),
                self.image_size,
                1usize << seg
            );
        }
        check_range(&key("grad_workers"), self.grad_workers, 0, self.batch_size)?;
        check_range(&key("warmup_steps"), self.warmup_steps, 0, MAX_WARMUP_STEPS)?;
        check_real(&key("min_lr_ratio"), self.min_lr_ratio, 0.0, 1.0)?;
        check_real(&key("clip"), self.clip, 1e-12, 1e12)?;
        for (k, w) in [
            ("goal_weight", self.goal_weight),
            ("dense_goal_weight", self.dense_goal_weight),
            ("semantic_weight", self.semantic_weight),
            ("target_weight", self.target_weight),
        ] {
            check_real(&key(k), w, 0.0, 100.0)?;
        }
        let o = &self.optim;
        check_real(&key("optim.lr"), o.lr, 1e-12, 10.0)?;
        check_real(&key("optim.beta1"), o.beta1, 0.0, 0.999_999)?;
        check_real(&key("optim.beta2"), o.beta2, 0.0, 0.999_999_999)?;
        check_real(&key("optim.eps"), o.eps, 1e-30, 1.0)?;
        check_real(&key("optim.weight_decay"), o.weight_decay, 0.0, 10.0)?;
        if let Some(b) = self.budget_s {
            check_real(&key("budget_s"), b, 1e-3, 1e7)?;
        }
        check_real(&key("shift"), self.shift, 0.0, 0.5)?;
        check_real(&key("hint_jitter"), self.hint_jitter, 0.0, 1.0)?;
        if self.hint_jitter > 0.0 && self.goal_hint_cells == 0 {
            anyhow::bail!(
                "{} = {}: only with goal_hint_cells > 0",
                key("hint_jitter"),
                self.hint_jitter
            );
        }
        check_real(&key("hint_file_share"), self.hint_file_share, 0.0, 1.0)?;
        if self.hint_file.is_some() && self.goal_hint_cells == 0 {
            anyhow::bail!("{}: only with goal_hint_cells > 0", key("hint_file"));
        }
        if self.goal_hint_cells > 256 || (self.goal_hint_cells > 0 && !self.goal_hint) {
            anyhow::bail!(
                "{} = {}: expected at most 256, and only with goal_hint = true",
                key("goal_hint_cells"),
                self.goal_hint_cells
            );
        }
        validate_sampler(&key("sampler"), &self.sampler)?;
        if let Some(v) = &self.val_sampler {
            validate_sampler(&key("val_sampler"), v)?;
        }
        if let Some(c) = self.model.magnitude_relative_floor {
            check_real(&key("model.magnitude_relative_floor"), c, 1e-12, 10.0)?;
        }
        self.model
            .validate()
            .map_err(|e| anyhow::anyhow!("{prefix}model: {e}"))?;
        self.encoders
            .validate()
            .map_err(|e| anyhow::anyhow!("{prefix}encoders: {e}"))?;
        let enc = &self.encoders;
        if self.goal_weight > 0.0 && !enc.goal_head {
            anyhow::bail!("{}goal_weight > 0 needs encoders.goal_head = true", key(""));
        }
        let g4 = self.cell_grid();
        if self.dense_goal_weight > 0.0 {
            if enc.pixel_channels == 0 {
                anyhow::bail!(
                    "{}dense_goal_weight > 0 needs encoders.pixel_channels > 0",
                    key("")
                );
            }
            if self.goal_weight > 0.0 && g4 % enc.grid_size != 0 {
                anyhow::bail!(
                    "{}goal_weight and dense_goal_weight together need image_size/4 = {g4} to be a multiple of encoders.grid_size = {}",
                    key(""),
                    enc.grid_size
                );
            }
        }
        if self.semantic_weight > 0.0 && (enc.pixel_channels == 0 || enc.semantic_classes == 0) {
            anyhow::bail!(
                "{}semantic_weight > 0 needs encoders.pixel_channels > 0 and encoders.semantic_classes > 0",
                key("")
            );
        }
        check_real(&key("semantic_balance"), self.semantic_balance, 0.0, 1.0)?;
        if self.semantic_balance > 0.0 && self.semantic_weight <= 0.0 {
            anyhow::bail!(
                "{} = {}: only with semantic_weight > 0",
                key("semantic_balance"),
                self.semantic_balance
            );
        }
        if self.segmenter_only
            && (enc.segmenter_channels.is_empty()
                || self.semantic_weight <= 0.0
                || self.goal_weight > 0.0
                || self.dense_goal_weight > 0.0
                || self.target_weight > 0.0
                || self.goal_hint)
        {
            anyhow::bail!(
                "{}: trains the segmenter alone: needs encoders.segmenter_channels and semantic_weight > 0, with goal_weight, dense_goal_weight and target_weight 0 and no goal_hint",
                key("segmenter_only")
            );
        }
        if self.target_weight > 0.0 && !(enc.target_mask && self.semantic_weight > 0.0) {
            anyhow::bail!(
                "{}target_weight > 0 needs encoders.target_mask = true and semantic_weight > 0",
                key("")
            );
        }
        if enc.target_mask && (enc.semantic_classes == 0 || g4 % enc.grid_size != 0) {
            anyhow::bail!(
                "{}encoders.target_mask needs encoders.semantic_classes > 0 and image_size/4 a multiple of encoders.grid_size",
                key("")
            );
        }
        if enc.goal_grounder > 0 && (!enc.target_mask || g4 % 4 != 0) {
            anyhow::bail!(
                "{}encoders.goal_grounder needs encoders.target_mask = true and image_size a multiple of 16",
                key("")
            );
        }
        Ok(())
    }
}

/// Check a query sampler's keys (`what` names the table, e.g. `config.toml: sampler`): grid
/// sides in `[1, MAX_SAMPLER_GRID]`, tube half widths in `(0, 1]`, the tube share in `[0, 1]`.
pub fn validate_sampler(what: &str, s: &QuerySampler) -> anyhow::Result<()> {
    use crate::limits::*;
    let grid = |g: usize| check_range(&format!("{what}.grid"), g, 1, MAX_SAMPLER_GRID);
    let half = |h: f64| check_real(&format!("{what}.half_width"), h, 1e-6, 1.0);
    match *s {
        QuerySampler::Stratified { grid: g } => grid(g),
        QuerySampler::Tube { half_width } => half(half_width),
        QuerySampler::OnTrajectory => Ok(()),
        QuerySampler::Mixed {
            grid: g,
            half_width,
            tube_share,
        } => {
            grid(g)?;
            half(half_width)?;
            check_real(&format!("{what}.tube_share"), tube_share, 0.0, 1.0)
        }
    }
}

/// Configuration of a Diffusion-Policy baseline run (its `config.json`, kind `"dp"`): the
/// denoiser, the tiny encoders and fusion stack it shares with CoFL, the loop, and `s_Δ`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DpTrainConfig {
    /// Always `"dp"` (the checkpoint kind).
    pub preset: String,
    /// Which baseline.
    pub method: DpMethod,
    /// Denoiser sizes: `tiny` or `paper`.
    pub size: DpSize,
    /// Denoiser and sampler.
    pub dp: DpConfig,
    /// The fusion stack's widths (the query-decoder keys are unused).
    pub model: CoflConfig,
    /// The tiny image and text encoders.
    pub encoders: TinyEncoderConfig,
    /// Optimiser.
    pub optim: AdamWConfig,
    /// Epochs over the training split.
    pub epochs: usize,
    /// Examples per step.
    pub batch_size: usize,
    /// Image side given to the model.
    pub image_size: usize,
    /// Linear warmup steps.
    pub warmup_steps: usize,
    /// Final learning rate as a fraction of the peak.
    pub min_lr_ratio: f64,
    /// Global gradient-norm clip.
    pub clip: f64,
    /// Seed of the weights, the data order and the training noise.
    pub seed: u64,
    /// Wall-clock budget in seconds (as [`TrainConfig::budget_s`]).
    pub budget_s: Option<f64>,
    /// `s_Δ = median ‖Δx‖` over every step of every training trajectory resampled to
    /// `dp.horizon + 1` points; computed when the run starts (`None` before).
    pub s_delta: Option<f64>,
    /// Warm start of a fresh run: a checkpoint directory (or its `model.safetensors`) whose
    /// tensors matching this policy's names and shapes are copied — from a CoFL checkpoint, its
    /// image and text encoders and its fusion stack.
    pub init_from: Option<PathBuf>,
    /// Keep the image and text encoders at their `init_from` values (the paper's frozen shared
    /// encoder); the fusion stack and the denoiser train.
    pub freeze_encoders: bool,
}

impl Default for DpTrainConfig {
    fn default() -> Self {
        Self::recipe(DpMethod::CDdpm, DpSize::Tiny)
    }
}

impl DpTrainConfig {
    /// The recipe of `method` at `size`: the encoders, fusion widths and training loop of the
    /// shipped tiny CoFL (`models/cofl-tiny/train.toml`: d = 128, CNN 32/64 with 8×8 tokens, one
    /// text layer, two fusion layers, ReLU, 128² images, batch 16, AdamW lr 1e-3 and weight decay
    /// 1e-5, 300 warm-up steps, cosine to 3 %, clip 1, seed 7) without its auxiliary goal head.
    pub fn recipe(method: DpMethod, size: DpSize) -> Self {
        use cofl_model::cofl::Activation;
        let model = CoflConfig {
            hidden_size: 128,
            num_fusion_layers: 2,
            num_attention_heads: 4,
            intermediate_size: 512,
            vision_hidden_size: 128,
            text_hidden_size: 128,
            hidden_act: Activation::Relu,
            head_act: Activation::Relu,
            ..CoflConfig::tiny()
        };
        let encoders = TinyEncoderConfig {
            cnn_channels: vec![32, 64],
            grid_size: 8,
            text_intermediate_size: 512,
            hidden_act: Activation::Relu,
            ..TinyEncoderConfig::tiny()
        };
        Self {
            preset: "dp".into(),
            method,
            size,
            dp: DpConfig::new(method, size),
            model,
            encoders,
            optim: AdamWConfig {
                lr: 1e-3,
                weight_decay: 1e-5,
                ..AdamWConfig::default()
            },
            epochs: 2,
            batch_size: 16,
            image_size: 128,
            warmup_steps: 300,
            min_lr_ratio: 0.03,
            clip: 1.0,
            seed: 7,
            budget_s: None,
            s_delta: None,
            init_from: None,
            freeze_encoders: false,
        }
    }

    /// Checks every value with the limits of [`crate::limits`]; errors name the key (`prefix`
    /// names the file).
    pub fn validate(&self, prefix: &str) -> anyhow::Result<()> {
        use crate::limits::*;
        let key = |k: &str| format!("{prefix}{k}");
        if self.preset != "dp" {
            anyhow::bail!("{}: {:?}, expected \"dp\"", key("preset"), self.preset);
        }
        if self.dp.denoiser != self.method.denoiser()
            || self.dp.objective != self.method.objective()
        {
            anyhow::bail!(
                "{}: denoiser {:?} with objective {:?} is not {}",
                key("dp"),
                self.dp.denoiser,
                self.dp.objective,
                self.method.name()
            );
        }
        check_range(&key("epochs"), self.epochs, 1, MAX_EPOCHS)?;
        check_range(&key("batch_size"), self.batch_size, 1, MAX_BATCH)?;
        let stride = 4usize << self.encoders.cnn_channels.len().min(8);
        check_range(
            &key("image_size"),
            self.image_size,
            stride.min(MAX_IMAGE_SIZE),
            MAX_IMAGE_SIZE,
        )?;
        check_range(&key("warmup_steps"), self.warmup_steps, 0, MAX_WARMUP_STEPS)?;
        check_real(&key("min_lr_ratio"), self.min_lr_ratio, 0.0, 1.0)?;
        check_real(&key("clip"), self.clip, 1e-12, 1e12)?;
        let o = &self.optim;
        check_real(&key("optim.lr"), o.lr, 1e-12, 10.0)?;
        check_real(&key("optim.beta1"), o.beta1, 0.0, 0.999_999)?;
        check_real(&key("optim.beta2"), o.beta2, 0.0, 0.999_999_999)?;
        check_real(&key("optim.eps"), o.eps, 1e-30, 1.0)?;
        check_real(&key("optim.weight_decay"), o.weight_decay, 0.0, 10.0)?;
        if let Some(b) = self.budget_s {
            check_real(&key("budget_s"), b, 1e-3, 1e7)?;
        }
        if let Some(s) = self.s_delta {
            check_real(&key("s_delta"), s, 1e-9, 10.0)?;
        }
        if self.freeze_encoders && self.init_from.is_none() {
            anyhow::bail!(
                "{}: true needs init_from (frozen encoders would keep their random initialisation)",
                key("freeze_encoders")
            );
        }
        self.dp
            .validate()
            .map_err(|e| anyhow::anyhow!("{prefix}dp: {e}"))?;
        self.model
            .validate()
            .map_err(|e| anyhow::anyhow!("{prefix}model: {e}"))?;
        self.encoders
            .validate()
            .map_err(|e| anyhow::anyhow!("{prefix}encoders: {e}"))?;
        let e = &self.encoders;
        if e.film
            || e.batch_norm
            || e.pixel_channels > 0
            || e.goal_head
            || e.target_mask
            || e.goal_grounder > 0
        {
            anyhow::bail!(
                "{}encoders: the DP baselines take the plain tiny encoders (no film, BatchNorm, pixel path, goal head, target mask or grounder)",
                key("")
            );
        }
        Ok(())
    }
}
