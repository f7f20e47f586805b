//! The pre-LayerNorm transformer encoder shared by both towers (`encoder.layers.N.*`).

use candle_core::{Module, Result, Tensor};
use candle_nn::{LayerNorm, VarBuilder};

use super::config::HiddenAct;
use crate::nn::fused::{self, Act, Epilogue};
use crate::nn::layers::{Attention, Dense};

/// Scaled dot-product attention over already projected `q` `[b, sq, d]`, `k`/`v` `[b, sk, d]`
/// with `heads` heads; returns `[b, sq, d]` (before the output projection).
pub(crate) fn multi_head_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
) -> Result<Tensor> {
    let (b, sq, d) = q.dims3()?;
    let sk = k.dim(1)?;
    let head_dim = d / heads;
    let split = |x: &Tensor, s: usize| -> Result<Tensor> {
        x.reshape((b, s, heads, head_dim))?
            .transpose(1, 2)?
            .contiguous()
    };
    let q = split(q, sq)?;
    let k = split(k, sk)?;
    let v = split(v, sk)?;
    let scale = (head_dim as f64).powf(-0.5);
    let weights = (q.matmul(&k.t()?.contiguous()?)? * scale)?;
    let weights = candle_nn::ops::softmax_last_dim(&weights)?;
    weights
        .matmul(&v)?
        .transpose(1, 2)?
        .contiguous()?
        .reshape((b, sq, d))
}

/// `self_attn`: multi-head self-attention with `q_proj`, `k_proj`, `v_proj`, `out_proj`.
///
/// Built on the CoFL network's attention layer: with frozen CPU weights (a loaded checkpoint)
/// it runs the fused inference kernels (`nn::fused`: queries, keys and values in one packed
/// GEMM, per-head attention read in place, the residual added by the output projection); with
/// trainable weights, Candle's differentiable operations.
#[derive(Debug, Clone)]
pub struct SiglipAttention {
    attn: Attention,
}

/// `weight` (out, in) and `bias` (out) under `vb`, as a linear layer. The callers store frozen
/// weights as panels (the towers see at most a few hundred tokens per call, as the fusion stack
/// does); the attention does so after packing its projections.
fn dense(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Dense> {
    let weight = vb.get((out_dim, in_dim), "weight")?;
    let bias = vb.get(out_dim, "bias")?;
    Dense::new(weight, Some(bias))
}

impl SiglipAttention {
    /// Loads the projections under `vb` (`…self_attn`).
    pub fn new(hidden: usize, num_heads: usize, vb: VarBuilder) -> Result<Self> {
        let attn = Attention::from_parts(
            dense(hidden, hidden, vb.pp("q_proj"))?,
            dense(hidden, hidden, vb.pp("k_proj"))?,
            dense(hidden, hidden, vb.pp("v_proj"))?,
            dense(hidden, hidden, vb.pp("out_proj"))?,
            num_heads,
            true,
        )?
        .into_panels()?;
        Ok(Self { attn })
    }

    /// Self-attention over `xs` `[b, s, hidden]` (no mask: SigLIP attends to every token).
    pub fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        self.attn.self_attention(xs, None, None)
    }

    /// `residual + self_attn(xs)`, the residual added in the output projection's pass.
    fn forward_residual(&self, xs: &Tensor, residual: &Tensor) -> Result<Tensor> {
        self.attn.self_attention(xs, None, Some(residual))
    }
}

/// `mlp`: `fc1` → activation → `fc2`.
#[derive(Debug, Clone)]
pub struct SiglipMlp {
    fc1: Dense,
    fc2: Dense,
    act: HiddenAct,
}

impl SiglipMlp {
    /// Loads `fc1` and `fc2` under `vb` (`…mlp`).
    pub fn new(hidden: usize, intermediate: usize, act: HiddenAct, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fc1: dense(hidden, intermediate, vb.pp("fc1"))?.into_panels()?,
            fc2: dense(intermediate, hidden, vb.pp("fc2"))?.into_panels()?,
            act,
        })
    }

    /// `fc2(act(fc1(xs))) + residual`, if any, added in fc2's pass; the tanh GELU of SigLIP 2
    /// (and ReLU) are applied in fc1's pass.
    fn forward_epilogue(&self, xs: &Tensor, residual: Option<&Tensor>) -> Result<Tensor> {
        let fused_act = match self.act {
            HiddenAct::GeluPytorchTanh => Some(Act::GeluTanh),
            HiddenAct::Relu => Some(Act::Relu),
            _ => None,
        };
        let h = match fused_act {
            Some(act) => self.fc1.forward_with(
                xs,
                Epilogue {
                    act,
                    ..Epilogue::NONE
                },
            )?,
            None => self.act.apply(&self.fc1.forward(xs)?)?,
        };
        self.fc2.forward_with(
            &h,
            Epilogue {
                residual,
                ..Epilogue::NONE
            },
        )
    }
}

impl Module for SiglipMlp {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        self.forward_epilogue(xs, None)
    }
}

/// The sizes an encoder is built from (shared by the vision and text configs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderShape {
    /// Residual width.
    pub hidden_size: usize,
    /// MLP hidden width.
    pub intermediate_size: usize,
    /// Number of layers.
    pub num_layers: usize,
    /// Attention heads per layer.
    pub num_heads: usize,
    /// MLP activation.
    pub act: HiddenAct,
    /// LayerNorm epsilon.
    pub eps: f64,
}

/// One pre-LN layer: `x + self_attn(layer_norm1(x))`, then `x + mlp(layer_norm2(x))`.
#[derive(Debug, Clone)]
pub struct SiglipEncoderLayer {
    layer_norm1: LayerNorm,
    self_attn: SiglipAttention,
    layer_norm2: LayerNorm,
    mlp: SiglipMlp,
}

impl SiglipEncoderLayer {
    /// Loads one layer under `vb` (`…encoder.layers.N`).
    pub fn new(shape: &EncoderShape, vb: VarBuilder) -> Result<Self> {
        let h = shape.hidden_size;
        Ok(Self {
            layer_norm1: candle_nn::layer_norm(h, shape.eps, vb.pp("layer_norm1"))?,
            self_attn: SiglipAttention::new(h, shape.num_heads, vb.pp("self_attn"))?,
            layer_norm2: candle_nn::layer_norm(h, shape.eps, vb.pp("layer_norm2"))?,
            mlp: SiglipMlp::new(h, shape.intermediate_size, shape.act, vb.pp("mlp"))?,
        })
    }
}

impl Module for SiglipEncoderLayer {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let xs = self
            .self_attn
            .forward_residual(&self.layer_norm1.forward(xs)?, xs)?;
        self.mlp
            .forward_epilogue(&self.layer_norm2.forward(&xs)?, Some(&xs))
    }
}

/// `encoder`: the stack of [`SiglipEncoderLayer`]s.
#[derive(Debug, Clone)]
pub struct SiglipEncoder {
    layers: Vec<SiglipEncoderLayer>,
}

impl SiglipEncoder {
    /// Loads `layers.0 …` under `vb` (`…encoder`).
    pub fn new(shape: &EncoderShape, vb: VarBuilder) -> Result<Self> {
        let vb = vb.pp("layers");
        let layers = (0..shape.num_layers)
            .map(|i| SiglipEncoderLayer::new(shape, vb.pp(i)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers })
    }

    /// Number of layers.
    pub fn num_layers(&self) -> usize {
        self.layers.len()
    }
}

impl Module for SiglipEncoder {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let run = || -> Result<Tensor> {
            let mut xs = xs.clone();
            for layer in &self.layers {
                xs = layer.forward(&xs)?;
            }
            Ok(xs)
        };
        // As the fusion stack: one hand-off to rayon's pool per forward pass, not one per kernel.
        if xs.device().is_cpu() && !xs.track_op() {
            fused::on_pool(run)
        } else {
            run()
        }
    }
}
