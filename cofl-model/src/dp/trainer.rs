//! A trainer for the DP baselines on plain host batches, like [`crate::tiny_trainer`]: the
//! encoders and the denoiser trained end to end with the DDPM or flow-matching loss, AdamW with
//! clipping, checkpoints that resume exactly (the noise of step k is drawn from `(seed, k)`).

use std::path::Path;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::VarMap;
use rand::SeedableRng;

use super::{DpConfig, DpPolicy};
use crate::cofl::{CoflConfig, TinyEncoderConfig};
use crate::nn::seeded_var_builder;
use crate::optim::{AdamW, AdamWConfig};
use crate::tiny_trainer::{copy_matching, load_state, save_state};

/// One batch of trajectories in host memory.
#[derive(Debug, Clone)]
pub struct DpBatch {
    /// Batch size `B`.
    pub batch: usize,
    /// Image side `S`.
    pub size: usize,
    /// `[B, 3, S, S]` normalised pixels.
    pub pixels: Vec<f32>,
    /// `[B, Nt]` token ids.
    pub ids: Vec<u32>,
    /// `[B, Nt]` attention mask.
    pub mask: Vec<f32>,
    /// `Nt`.
    pub text_len: usize,
    /// `[B, 2]` starts, normalized.
    pub starts: Vec<f32>,
    /// `[B, T, 2]` displacements divided by `s_Δ`.
    pub displacements: Vec<f32>,
}

/// The DP policy with its variables and optimiser.
pub struct DpTrainer {
    varmap: VarMap,
    policy: DpPolicy,
    opt: AdamW,
    device: Device,
    seed: u64,
    frozen_encoders: bool,
}

impl DpTrainer {
    /// A fresh policy initialised from `seed` (which also seeds the training noise).
    pub fn new(
        dp: &DpConfig,
        model: &CoflConfig,
        encoders: &TinyEncoderConfig,
        optim: AdamWConfig,
        seed: u64,
    ) -> Result<Self> {
        let device = crate::device::select()?;
        let varmap = VarMap::new();
        let vb = seeded_var_builder(&varmap, seed, DType::F32, &device);
        let policy = DpPolicy::new(dp, model, encoders, vb)?;
        let opt = AdamW::new(&varmap, optim)?;
        Ok(Self {
            varmap,
            policy,
            opt,
            device,
            seed,
            frozen_encoders: false,
        })
    }

    /// Keep the image and text encoders as they are (no gradient reaches them, so AdamW leaves
    /// them untouched); the fusion stack and the denoiser still train. Meant after
    /// [`Self::init_from`] a trained CoFL checkpoint: the encoder is then shared and frozen, as
    /// the paper's SigLIP 2 encoder is.
    pub fn freeze_encoders(&mut self, frozen: bool) {
        self.frozen_encoders = frozen;
    }

    /// Warm start: copy every tensor of the safetensors file `weights` whose name and shape
    /// match a variable of this policy (a CoFL checkpoint gives its `image_encoder.*`,
    /// `text_encoder.*` and `fusion.*`). Returns (copied, variables).
    pub fn init_from(&mut self, weights: &Path) -> Result<(usize, usize)> {
        copy_matching(&self.varmap, weights, &self.device)
    }

    /// The policy.
    pub fn policy(&self) -> &DpPolicy {
        &self.policy
    }

    /// Trainable parameters.
    pub fn param_count(&self) -> usize {
        self.policy.param_count()
    }

    /// The loss of `b` with the noise of draw `draw`.
    fn loss(&self, b: &DpBatch, draw: u64) -> Result<Tensor> {
        let t = self.policy.config().horizon;
        if b.displacements.len() != b.batch * t * 2 || b.starts.len() != b.batch * 2 {
            candle_core::bail!(
                "a batch of {} samples needs {} displacement values and {} start values, has {} and {}",
                b.batch,
                b.batch * t * 2,
                b.batch * 2,
                b.displacements.len(),
                b.starts.len()
            );
        }
        let d = &self.device;
        let img = Tensor::from_slice(&b.pixels, (b.batch, 3, b.size, b.size), d)?;
        let ids = Tensor::from_slice(&b.ids, (b.batch, b.text_len), d)?;
        let mask = Tensor::from_slice(&b.mask, (b.batch, b.text_len), d)?;
        let start = Tensor::from_slice(&b.starts, (b.batch, 2), d)?;
        let ctx = self
            .policy
            .context_with(&img, &ids, Some(&mask), self.frozen_encoders)?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            self.seed ^ draw.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let noisy = self.policy.noisy_batch(&b.displacements, b.batch, &mut rng);
        self.policy.loss(&noisy, &ctx, &start)
    }

    /// Forward, backward and one AdamW step at `lr` with gradient-norm clipping; the noise is
    /// that of the optimiser's step count. Returns (loss, gradient norm before clipping).
    pub fn train_step(&mut self, b: &DpBatch, lr: f64, clip: f64) -> Result<(f64, f64)> {
        let loss = self.loss(b, self.opt.steps() as u64)?;
        let grads = loss.backward()?;
        let norm = self.opt.step(&grads, lr, Some(clip))?;
        Ok((f64::from(loss.to_scalar::<f32>()?), norm))
    }

    /// The loss of `b` without an update, with the noise of draw `draw` (fixed draws make
    /// validation losses comparable between epochs).
    pub fn eval(&self, b: &DpBatch, draw: u64) -> Result<f64> {
        Ok(f64::from(
            self.loss(b, u64::MAX - draw)?.to_scalar::<f32>()?,
        ))
    }

    /// Write `model.safetensors` (and with `with_optimizer` `optimizer.safetensors`) into `dir`.
    pub fn save(&self, dir: &Path, with_optimizer: bool) -> Result<()> {
        save_state(&self.varmap, with_optimizer.then_some(&self.opt), dir)
    }

    /// Load what [`Self::save`] wrote.
    pub fn load(&mut self, dir: &Path) -> Result<()> {
        load_state(&mut self.varmap, &mut self.opt, dir)
    }
}
