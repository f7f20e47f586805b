//! The DP-T denoiser, after the official Diffusion Policy `TransformerForDiffusion`
//! (`diffusion_policy/model/diffusion/transformer_for_diffusion.py`) as the paper's appendix
//! configures it: the noisy displacements are embedded (Linear(2, d) + learned positions) and
//! decoded by pre-norm transformer decoder layers (self-attention over the T steps,
//! cross-attention to the condition tokens, GELU FFN of 4d), then LayerNorm and Linear(d, 2).
//! The condition tokens are `[time token, x0 token, C projected to d]` with learned positions,
//! passed through the official condition MLP (Linear(d, 4d) → Mish → Linear(4d, d)); the time
//! token is a Linear(d, d) of the sinusoidal embedding of the noise level, the x0 token a
//! Linear(2, d) of the start.
//!
//! Attention over the T steps is bidirectional (no causal mask): the paper does not state one
//! and the whole chunk is denoised at once.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};

use super::{mish, sinusoidal_embedding};
use crate::nn::Activation;
use crate::nn::layers::{Attention, Dense, FeedForward, LayerNorm, linear};

/// Sizes of the transformer denoiser.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransformerConfig {
    /// Decoder layers.
    pub num_layers: usize,
    /// Attention heads.
    pub num_heads: usize,
    /// Embedding width `d`.
    pub hidden_size: usize,
}

impl Default for TransformerConfig {
    fn default() -> Self {
        Self::tiny()
    }
}

impl TransformerConfig {
    /// The paper's: 8 layers, 4 heads, d = 768.
    pub fn paper() -> Self {
        Self {
            num_layers: 8,
            num_heads: 4,
            hidden_size: 768,
        }
    }

    /// For a CPU: 2 layers, 4 heads, d = 128 (the tiny CoFL's width).
    pub fn tiny() -> Self {
        Self {
            num_layers: 2,
            num_heads: 4,
            hidden_size: 128,
        }
    }

    /// Checks the sizes (1 to [`crate::cofl::MAX_LAYERS`] layers, a width up to
    /// [`crate::cofl::MAX_WIDTH`] that the heads divide and that is even).
    pub fn validate(&self) -> Result<()> {
        use crate::cofl::{MAX_LAYERS, MAX_WIDTH};
        if self.num_layers == 0 || self.num_layers > MAX_LAYERS {
            candle_core::bail!(
                "transformer.num_layers = {} must be in [1, {MAX_LAYERS}]",
                self.num_layers
            );
        }
        let d = self.hidden_size;
        if !(2..=MAX_WIDTH).contains(&d) || d % 2 != 0 {
            candle_core::bail!("transformer.hidden_size = {d} must be even, in [2, {MAX_WIDTH}]");
        }
        if self.num_heads == 0 || d % self.num_heads != 0 {
            candle_core::bail!(
                "transformer.num_heads = {} must divide hidden_size = {d}",
                self.num_heads
            );
        }
        Ok(())
    }
}

/// A pre-norm decoder layer (keys `self_attn`, `norm1`, `cross_attn`, `norm2`, `ffn`, `norm3`).
#[derive(Debug, Clone)]
struct DecoderLayer {
    self_attn: Attention,
    norm1: LayerNorm,
    cross_attn: Attention,
    norm2: LayerNorm,
    ffn: FeedForward,
    norm3: LayerNorm,
}

impl DecoderLayer {
    fn new(d: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            self_attn: Attention::new(d, heads, vb.pp("self_attn"))?,
            norm1: LayerNorm::new(d, 1e-5, vb.pp("norm1"))?,
            cross_attn: Attention::new(d, heads, vb.pp("cross_attn"))?,
            norm2: LayerNorm::new(d, 1e-5, vb.pp("norm2"))?,
            ffn: FeedForward::new(d, 4 * d, Activation::Gelu, vb.pp("ffn"))?,
            norm3: LayerNorm::new(d, 1e-5, vb.pp("norm3"))?,
        })
    }
    fn param_count(&self) -> usize {
        self.self_attn.param_count()
            + self.norm1.param_count()
            + self.cross_attn.param_count()
            + self.norm2.param_count()
            + self.ffn.param_count()
            + self.norm3.param_count()
    }
    /// x: (B, T, d), memory: (B, M, d) → (B, T, d)
    fn forward(&self, x: &Tensor, memory: &Tensor) -> Result<Tensor> {
        let x = self
            .self_attn
            .self_attention(&self.norm1.forward(x)?, None, Some(x))?;
        let kv = self.cross_attn.keys_values(memory)?;
        let x = self
            .cross_attn
            .attend(&self.norm2.forward(&x)?, &kv, None, Some(&x))?;
        &x + self.ffn.forward(&self.norm3.forward(&x)?)?
    }
}

/// The transformer ε/velocity predictor. Keys `input_emb`, `pos_emb`, `time_proj`, `start_proj`,
/// `context_proj`, `cond_pos_emb`, `cond_mlp.{0,1}`, `layers.{l}`, `norm`, `head`.
#[derive(Debug, Clone)]
pub struct TransformerDenoiser {
    input_emb: Dense,
    pos_emb: Tensor,
    time_proj: Dense,
    start_proj: Dense,
    context_proj: Dense,
    cond_pos_emb: Tensor,
    cond_mlp: [Dense; 2],
    layers: Vec<DecoderLayer>,
    norm: LayerNorm,
    head: Dense,
    hidden: usize,
    horizon: usize,
    tokens: usize,
}

impl TransformerDenoiser {
    /// A denoiser over `horizon` steps of `input_dim` values, conditioned on `context_tokens`
    /// tokens of width `context_dim`.
    pub fn new(
        cfg: &TransformerConfig,
        input_dim: usize,
        horizon: usize,
        context_tokens: usize,
        context_dim: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        cfg.validate()?;
        let d = cfg.hidden_size;
        let init = Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        };
        Ok(Self {
            input_emb: linear(input_dim, d, vb.pp("input_emb"))?,
            pos_emb: vb.get_with_hints((1, horizon, d), "pos_emb", init)?,
            time_proj: linear(d, d, vb.pp("time_proj"))?,
            start_proj: linear(2, d, vb.pp("start_proj"))?,
            context_proj: linear(context_dim, d, vb.pp("context_proj"))?,
            cond_pos_emb: vb.get_with_hints((1, context_tokens + 2, d), "cond_pos_emb", init)?,
            cond_mlp: [
                linear(d, 4 * d, vb.pp("cond_mlp.0"))?,
                linear(4 * d, d, vb.pp("cond_mlp.1"))?,
            ],
            layers: (0..cfg.num_layers)
                .map(|l| DecoderLayer::new(d, cfg.num_heads, vb.pp(format!("layers.{l}"))))
                .collect::<Result<_>>()?,
            norm: LayerNorm::new(d, 1e-5, vb.pp("norm"))?,
            head: linear(d, input_dim, vb.pp("head"))?,
            hidden: d,
            horizon,
            tokens: context_tokens,
        })
    }

    /// Number of trainable scalars.
    pub fn param_count(&self) -> usize {
        [
            &self.input_emb,
            &self.time_proj,
            &self.start_proj,
            &self.context_proj,
            &self.cond_mlp[0],
            &self.cond_mlp[1],
            &self.head,
        ]
        .iter()
        .map(|l| l.param_count())
        .sum::<usize>()
            + self.pos_emb.elem_count()
            + self.cond_pos_emb.elem_count()
            + self
                .layers
                .iter()
                .map(DecoderLayer::param_count)
                .sum::<usize>()
            + self.norm.param_count()
    }

    /// x: (B, T, 2) noisy displacements, t: (B,) noise level, context: (B, Nv, D_c), start:
    /// (B, 2) → (B, T, 2)
    pub fn forward(
        &self,
        x: &Tensor,
        t: &Tensor,
        context: &Tensor,
        start: &Tensor,
    ) -> Result<Tensor> {
        let (_, len, _) = x.dims3()?;
        let (_, nv, _) = context.dims3()?;
        if len != self.horizon || nv != self.tokens {
            candle_core::bail!(
                "transformer denoiser built for {} steps and {} context tokens, given {len} and {nv}",
                self.horizon,
                self.tokens
            );
        }
        let time = self
            .time_proj
            .forward(&sinusoidal_embedding(t, self.hidden)?)?
            .unsqueeze(1)?;
        let start = self.start_proj.forward(start)?.unsqueeze(1)?;
        let ctx = self.context_proj.forward(context)?;
        let memory = Tensor::cat(&[&time, &start, &ctx], 1)?.broadcast_add(&self.cond_pos_emb)?;
        let memory = self.cond_mlp[1].forward(&mish(&self.cond_mlp[0].forward(&memory)?)?)?;
        let mut h = self.input_emb.forward(x)?.broadcast_add(&self.pos_emb)?;
        for layer in &self.layers {
            h = layer.forward(&h, &memory)?;
        }
        self.head.forward(&self.norm.forward(&h)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn transformer_keeps_the_shape_and_checks_its_inputs() -> Result<()> {
        let vb = VarBuilder::zeros(DType::F32, &Device::Cpu);
        let net = TransformerDenoiser::new(&TransformerConfig::tiny(), 2, 100, 64, 128, vb)?;
        let dev = Device::Cpu;
        let x = Tensor::zeros((2, 100, 2), DType::F32, &dev)?;
        let t = Tensor::new(&[3f32, 70.], &dev)?;
        let c = Tensor::zeros((2, 64, 128), DType::F32, &dev)?;
        let s = Tensor::zeros((2, 2), DType::F32, &dev)?;
        assert_eq!(net.forward(&x, &t, &c, &s)?.dims(), &[2, 100, 2]);
        assert!(net.forward(&x.narrow(1, 0, 50)?, &t, &c, &s).is_err());
        assert!(net.forward(&x, &t, &c.narrow(1, 0, 8)?, &s).is_err());
        Ok(())
    }
}
