//! The Diffusion-Policy baselines of the CoFL paper (its appendix "Diffusion Policy Family"):
//! trajectory generators over the same vision–language encoder and fusion stack as CoFL that
//! denoise a length-T sequence of 2-D displacements.
//!
//! | method | denoiser | objective and sampler |
//! |---|---|---|
//! | DP-C-DDPM | temporal U-Net, FiLM ([`unet`]) | ε-prediction, DDPM reverse steps |
//! | DP-T-DDPM | transformer, cross-attention ([`transformer`]) | ε-prediction, DDPM reverse steps |
//! | DP-C-Flow/ODE | temporal U-Net, FiLM | flow matching, Euler ODE |
//!
//! Trajectories are `X = x0 + cumsum(s_Δ·ΔX̃)` with the dataset scalar `s_Δ` ([`schedule`]).
//! The encoder here is the tiny preset's (CNN and text encoders, fusion stack; keys
//! `image_encoder.*`, `text_encoder.*`, `fusion.*` as in [`crate::cofl::TinyCofl`]).

pub mod schedule;
pub mod trainer;
pub mod transformer;
pub mod unet;

use std::path::Path;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::cofl::{CoflConfig, FusionStack, TinyCnnEncoder, TinyEncoderConfig, TinyTextEncoder};
use crate::nn::{frozen_var_builder, seeded_var_builder};
pub use schedule::NoiseSchedule;
pub use transformer::{TransformerConfig, TransformerDenoiser};
pub use unet::{ConditionalUnet1d, UnetConfig};

/// The three baselines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum DpMethod {
    /// Temporal U-Net, DDPM.
    #[serde(rename = "dp-c-ddpm")]
    CDdpm,
    /// Transformer, DDPM.
    #[serde(rename = "dp-t-ddpm")]
    TDdpm,
    /// Temporal U-Net, flow matching with an Euler ODE.
    #[serde(rename = "dp-c-flow")]
    CFlow,
}

impl DpMethod {
    /// Every baseline, in table order.
    pub const ALL: [DpMethod; 3] = [DpMethod::CDdpm, DpMethod::TDdpm, DpMethod::CFlow];

    /// The command-line name (`dp-c-ddpm`, `dp-t-ddpm`, `dp-c-flow`).
    pub fn name(self) -> &'static str {
        match self {
            DpMethod::CDdpm => "dp-c-ddpm",
            DpMethod::TDdpm => "dp-t-ddpm",
            DpMethod::CFlow => "dp-c-flow",
        }
    }

    /// The paper's row label.
    pub fn display_name(self) -> &'static str {
        match self {
            DpMethod::CDdpm => "DP-C-DDPM",
            DpMethod::TDdpm => "DP-T-DDPM",
            DpMethod::CFlow => "DP-C-Flow/ODE",
        }
    }

    /// The method called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    /// Its denoiser.
    pub fn denoiser(self) -> DenoiserKind {
        match self {
            DpMethod::TDdpm => DenoiserKind::Transformer,
            _ => DenoiserKind::Unet,
        }
    }

    /// Its training objective and sampler.
    pub fn objective(self) -> Objective {
        match self {
            DpMethod::CFlow => Objective::Flow,
            _ => Objective::Ddpm,
        }
    }
}

/// Which denoiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DenoiserKind {
    /// [`ConditionalUnet1d`] with FiLM global conditioning.
    Unet,
    /// [`TransformerDenoiser`] with cross-attention to the condition tokens.
    Transformer,
}

/// Training objective and the sampler that goes with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// ε-prediction with the squared-cosine schedule; DDPM reverse steps.
    Ddpm,
    /// Flow matching `X̃_t = t·z + (1−t)·X̃`, target `z − X̃`; Euler steps from t = 1 to 0.
    Flow,
}

/// Model sizes: the paper's, or scaled for a CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DpSize {
    /// [`UnetConfig::tiny`], [`TransformerConfig::tiny`].
    Tiny,
    /// [`UnetConfig::paper`], [`TransformerConfig::paper`].
    Paper,
}

/// Largest horizon `T` and number of diffusion levels `N`.
pub const MAX_HORIZON: usize = 4096;

/// The denoiser and its sampler.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DpConfig {
    /// Which denoiser.
    pub denoiser: DenoiserKind,
    /// Objective and sampler.
    pub objective: Objective,
    /// `T`, displacements per trajectory (the paper: 100).
    pub horizon: usize,
    /// `N_diff`, training noise levels of the DDPM schedule (the paper: 100).
    pub diffusion_steps: usize,
    /// Bound on the predicted clean sample in each DDPM step (`None`: unbounded; the official
    /// code clips at 1 for data scaled to [−1, 1], which s_Δ-normalised displacements are not).
    pub clip_sample: Option<f64>,
    /// U-Net sizes (used when `denoiser = unet`).
    pub unet: UnetConfig,
    /// Transformer sizes (used when `denoiser = transformer`).
    pub transformer: TransformerConfig,
}

impl Default for DpConfig {
    fn default() -> Self {
        Self::new(DpMethod::CDdpm, DpSize::Tiny)
    }
}

impl DpConfig {
    /// The configuration of `method` at `size`: T = 100, N = 100.
    pub fn new(method: DpMethod, size: DpSize) -> Self {
        let (unet, transformer) = match size {
            DpSize::Tiny => (UnetConfig::tiny(), TransformerConfig::tiny()),
            DpSize::Paper => (UnetConfig::paper(), TransformerConfig::paper()),
        };
        Self {
            denoiser: method.denoiser(),
            objective: method.objective(),
            horizon: 100,
            diffusion_steps: 100,
            clip_sample: None,
            unet,
            transformer,
        }
    }

    /// Checks every size before anything is allocated.
    pub fn validate(&self) -> Result<()> {
        if self.horizon == 0 || self.horizon > MAX_HORIZON {
            candle_core::bail!("horizon = {} must be in [1, {MAX_HORIZON}]", self.horizon);
        }
        if self.diffusion_steps == 0 || self.diffusion_steps > MAX_HORIZON {
            candle_core::bail!(
                "diffusion_steps = {} must be in [1, {MAX_HORIZON}]",
                self.diffusion_steps
            );
        }
        if let Some(c) = self.clip_sample
            && !(c.is_finite() && c > 0.0)
        {
            candle_core::bail!("clip_sample = {c} must be positive");
        }
        match self.denoiser {
            DenoiserKind::Unet => {
                self.unet.validate()?;
                let m = 1usize << self.unet.down_dims.len().saturating_sub(1);
                if self.horizon % m != 0 {
                    candle_core::bail!(
                        "horizon = {} must be a multiple of {m} for a U-Net of {} stages",
                        self.horizon,
                        self.unet.down_dims.len()
                    );
                }
                Ok(())
            }
            DenoiserKind::Transformer => self.transformer.validate(),
        }
    }
}

/// `Mish(x) = x·tanh(softplus(x))`, the official U-Net's non-linearity.
pub(crate) fn mish(x: &Tensor) -> Result<Tensor> {
    x * crate::cofl::softplus(x)?.tanh()?
}

/// The sinusoidal embedding of Diffusion Policy's `SinusoidalPosEmb`: for t: (B,), half =
/// dim/2 frequencies `exp(−ln(10⁴)·i/(half−1))`, output `[sin(t·f) ‖ cos(t·f)]`: (B, dim).
pub(crate) fn sinusoidal_embedding(t: &Tensor, dim: usize) -> Result<Tensor> {
    let half = dim / 2;
    let step = (10_000f64).ln() / (half.max(2) - 1) as f64;
    let freqs: Vec<f32> = (0..half).map(|i| (-step * i as f64).exp() as f32).collect();
    let f = Tensor::from_vec(freqs, (1, half), t.device())?.to_dtype(t.dtype())?;
    let arg = t.unsqueeze(1)?.broadcast_mul(&f)?;
    Tensor::cat(&[&arg.sin()?, &arg.cos()?], 1)
}

/// The denoiser network.
#[derive(Debug, Clone)]
enum Denoiser {
    Unet(Box<ConditionalUnet1d>),
    Transformer(Box<TransformerDenoiser>),
}

/// A DP policy: the tiny encoders and fusion stack producing C, and the denoiser (keys
/// `denoiser.*`).
#[derive(Debug, Clone)]
pub struct DpPolicy {
    image_encoder: TinyCnnEncoder,
    text_encoder: TinyTextEncoder,
    fusion: FusionStack,
    denoiser: Denoiser,
    config: DpConfig,
    schedule: NoiseSchedule,
}

/// The encoder's context C of one view and instruction, computed once per episode and reused
/// by every sample and segment.
#[derive(Debug, Clone)]
pub struct Context(Tensor);

/// One denoising problem of a batch on the host: noisy inputs, levels and targets.
#[derive(Debug, Clone)]
pub struct NoisyBatch {
    /// (B, T, 2) noisy displacements.
    pub inputs: Vec<f32>,
    /// (B,) noise levels in training-level units (DDPM: `t`; flow: `t·N`).
    pub levels: Vec<f32>,
    /// (B, T, 2) regression targets (ε or `z − X̃`).
    pub targets: Vec<f32>,
}

impl DpPolicy {
    /// Builds the encoders (tiny preset, `model` the fusion widths) and the denoiser.
    pub fn new(
        dp: &DpConfig,
        model: &CoflConfig,
        encoders: &TinyEncoderConfig,
        vb: VarBuilder,
    ) -> Result<Self> {
        dp.validate()?;
        model.validate()?;
        encoders.validate()?;
        if encoders.film || encoders.pixel_channels > 0 || encoders.goal_head {
            candle_core::bail!(
                "the DP baselines use the plain tiny encoders (no film, pixel path or goal head)"
            );
        }
        let d = model.hidden_size;
        let tokens = encoders.grid_size * encoders.grid_size;
        let vbd = vb.pp("denoiser");
        let denoiser =
            match dp.denoiser {
                DenoiserKind::Unet => {
                    Denoiser::Unet(Box::new(ConditionalUnet1d::new(&dp.unet, 2, d + 2, vbd)?))
                }
                DenoiserKind::Transformer => Denoiser::Transformer(Box::new(
                    TransformerDenoiser::new(&dp.transformer, 2, dp.horizon, tokens, d, vbd)?,
                )),
            };
        Ok(Self {
            image_encoder: TinyCnnEncoder::new(
                encoders,
                model.vision_hidden_size,
                model.text_hidden_size,
                vb.pp("image_encoder"),
                vb.clone(),
            )?,
            text_encoder: TinyTextEncoder::new(
                encoders,
                model.text_hidden_size,
                vb.pp("text_encoder"),
            )?,
            fusion: FusionStack::new(model, vb.pp("fusion"))?,
            denoiser,
            schedule: NoiseSchedule::squared_cosine(dp.diffusion_steps),
            config: dp.clone(),
        })
    }

    /// Loads `weights` (safetensors) for inference: the network is built over frozen copies of
    /// the variables (no autograd graph, fused kernels).
    pub fn load(
        weights: &Path,
        dp: &DpConfig,
        model: &CoflConfig,
        encoders: &TinyEncoderConfig,
    ) -> Result<Self> {
        let device = Device::Cpu;
        let mut varmap = VarMap::new();
        Self::new(
            dp,
            model,
            encoders,
            seeded_var_builder(&varmap, 0, DType::F32, &device),
        )?;
        varmap.load(weights)?;
        Self::new(
            dp,
            model,
            encoders,
            frozen_var_builder(&varmap, DType::F32, &device)?,
        )
    }

    /// The configuration.
    pub fn config(&self) -> &DpConfig {
        &self.config
    }

    /// The noise schedule.
    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    /// Trainable scalars of the encoders and the fusion stack.
    pub fn encoder_param_count(&self) -> usize {
        self.image_encoder.param_count()
            + self.text_encoder.param_count()
            + self.fusion.param_count()
    }

    /// Trainable scalars of the denoiser.
    pub fn denoiser_param_count(&self) -> usize {
        match &self.denoiser {
            Denoiser::Unet(u) => u.param_count(),
            Denoiser::Transformer(t) => t.param_count(),
        }
    }

    /// All trainable scalars.
    pub fn param_count(&self) -> usize {
        self.encoder_param_count() + self.denoiser_param_count()
    }

    /// images: (B, 3, S, S), ids: (B, Nt) u32, mask: optional (B, Nt) → C: (B, grid², d).
    pub fn context(&self, images: &Tensor, ids: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
        self.context_with(images, ids, mask, false)
    }

    /// [`Self::context`]; with `frozen_encoders` the image and text encoders' outputs are
    /// detached from the graph, so a backward pass reaches only the fusion stack (the paper's
    /// frozen shared encoder).
    pub fn context_with(
        &self,
        images: &Tensor,
        ids: &Tensor,
        mask: Option<&Tensor>,
        frozen_encoders: bool,
    ) -> Result<Tensor> {
        let (mut zc, mut pooled) = self.text_encoder.forward(ids, mask)?;
        let mut zv = self.image_encoder.forward(images)?;
        if frozen_encoders {
            (zc, pooled, zv) = (zc.detach(), pooled.detach(), zv.detach());
        }
        self.fusion.forward(&zv, &zc, &pooled, mask)
    }

    /// The denoiser: x: (B, T, 2), levels: (B,), context: (B, Nv, d), start: (B, 2) →
    /// (B, T, 2) (ε̂ or the velocity).
    pub fn predict(
        &self,
        x: &Tensor,
        levels: &Tensor,
        context: &Tensor,
        start: &Tensor,
    ) -> Result<Tensor> {
        match &self.denoiser {
            Denoiser::Unet(u) => {
                let global = Tensor::cat(&[&context.mean(1)?, start], 1)?;
                u.forward(x, levels, &global)
            }
            Denoiser::Transformer(t) => t.forward(x, levels, context, start),
        }
    }

    /// The training problem of clean normalised displacements `clean` ((B, T, 2) row-major):
    /// DDPM draws a level `t ~ U{0..N−1}` and ε per sample and asks for ε from
    /// `√ᾱ_t·X̃ + √(1−ᾱ_t)·ε`; flow matching draws `t ~ U(0, 1)` and z and asks for `z − X̃`
    /// from `t·z + (1−t)·X̃`.
    pub fn noisy_batch(&self, clean: &[f32], batch: usize, rng: &mut impl Rng) -> NoisyBatch {
        use rand::RngExt;
        let per = clean.len() / batch.max(1);
        let n = self.schedule.len();
        let (mut inputs, mut levels, mut targets) = (Vec::new(), Vec::new(), Vec::new());
        for x in clean.chunks(per.max(1)) {
            let noise = schedule::gaussian(rng, x.len());
            match self.config.objective {
                Objective::Ddpm => {
                    let t = rng.random_range(0..n);
                    let (a, b) = self.schedule.forward_coefs(t);
                    inputs.extend(
                        x.iter()
                            .zip(&noise)
                            .map(|(&x, &e)| (a * f64::from(x) + b * f64::from(e)) as f32),
                    );
                    levels.push(t as f32);
                    targets.extend(noise);
                }
                Objective::Flow => {
                    let t: f64 = rng.random::<f64>();
                    let (xt, u) = schedule::flow_pair(x, &noise, t);
                    inputs.extend(xt);
                    levels.push((t * n as f64) as f32);
                    targets.extend(u);
                }
            }
        }
        NoisyBatch {
            inputs,
            levels,
            targets,
        }
    }

    /// The mean squared error of the denoiser on a [`NoisyBatch`] (a scalar on the graph).
    pub fn loss(&self, noisy: &NoisyBatch, context: &Tensor, start: &Tensor) -> Result<Tensor> {
        let b = noisy.levels.len();
        let t = self.config.horizon;
        let dev = context.device();
        let x = Tensor::from_slice(&noisy.inputs, (b, t, 2), dev)?;
        let lv = Tensor::from_slice(&noisy.levels, b, dev)?;
        let y = Tensor::from_slice(&noisy.targets, (b, t, 2), dev)?;
        let pred = self.predict(&x, &lv, context, start)?;
        (pred - y)?.sqr()?.mean_all()
    }

    /// Samples normalised displacements ((B, T, 2) row-major) for a batch of contexts and starts
    /// with `steps` sampler steps (DDPM: reverse steps over [`NoiseSchedule::sampling_levels`];
    /// flow: Euler steps), all noise from `rng`.
    pub fn sample(
        &self,
        context: &Tensor,
        start: &Tensor,
        steps: usize,
        rng: &mut impl Rng,
    ) -> Result<Vec<f32>> {
        let b = context.dim(0)?;
        let t = self.config.horizon;
        let dev = context.device().clone();
        let mut x = schedule::gaussian(rng, b * t * 2);
        let run = |x: &[f32], level: f32| -> Result<Vec<f32>> {
            let xt = Tensor::from_slice(x, (b, t, 2), &dev)?;
            let lv = Tensor::full(level, b, &dev)?;
            self.predict(&xt, &lv, context, start)?
                .flatten_all()?
                .to_vec1::<f32>()
        };
        match self.config.objective {
            Objective::Ddpm => {
                let levels = self.schedule.sampling_levels(steps);
                for (i, &lv) in levels.iter().enumerate() {
                    let eps = run(&x, lv as f32)?;
                    let prev = levels.get(i + 1).copied();
                    let z = if prev.is_some() {
                        schedule::gaussian(rng, x.len())
                    } else {
                        Vec::new()
                    };
                    x = self
                        .schedule
                        .ddpm_step(&x, &eps, lv, prev, &z, self.config.clip_sample);
                }
            }
            Objective::Flow => {
                let n = self.schedule.len() as f64;
                let times = schedule::euler_times(steps);
                let dt = 1.0 / times.len() as f64;
                for &tau in &times {
                    let v = run(&x, (tau * n) as f32)?;
                    x = schedule::euler_step(&x, &v, dt);
                }
            }
        }
        Ok(x)
    }

    /// The context of one view and instruction from host data: `pixels` `[3, S, S]` normalised,
    /// `ids` and `mask` one instruction's tokens.
    pub fn encode_host(
        &self,
        pixels: &[f32],
        size: usize,
        ids: &[u32],
        mask: &[f32],
    ) -> Result<Context> {
        let dev = Device::Cpu;
        let img = Tensor::from_slice(pixels, (1, 3, size, size), &dev)?;
        let n = ids.len();
        let ids = Tensor::from_slice(ids, (1, n), &dev)?;
        let mask = Tensor::from_slice(mask, (1, n), &dev)?;
        Ok(Context(self.context(&img, &ids, Some(&mask))?))
    }

    /// One sample of normalised displacements (`T` of them) from `start` given a context, with
    /// [`Self::sample`]'s sampler and `steps`.
    pub fn sample_host(
        &self,
        context: &Context,
        start: [f64; 2],
        steps: usize,
        rng: &mut impl Rng,
    ) -> Result<Vec<[f64; 2]>> {
        let s = Tensor::new(&[[start[0] as f32, start[1] as f32]], context.0.device())?;
        let x = self.sample(&context.0, &s, steps, rng)?;
        Ok(x.chunks_exact(2)
            .map(|d| [f64::from(d[0]), f64::from(d[1])])
            .collect())
    }

    /// Parameter counts, one line each.
    pub fn summary(&self) -> String {
        format!(
            "DP {:?}/{:?}: encoder + fusion {:>11} parameters, denoiser {:>11} parameters",
            self.config.denoiser,
            self.config.objective,
            self.encoder_param_count(),
            self.denoiser_param_count()
        )
    }
}

#[cfg(test)]
mod tests;
