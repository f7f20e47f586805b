//! The pre-LayerNorm transformer encoder shared by both towers (`encoder.layers.N.*`).

use candle_core::{Module, Result, Tensor};
use candle_nn::{LayerNorm, Linear, VarBuilder};

use super::config::HiddenAct;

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
#[derive(Debug, Clone)]
pub struct SiglipAttention {
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    out_proj: Linear,
    num_heads: usize,
}

impl SiglipAttention {
    /// Loads the projections under `vb` (`…self_attn`).
    pub fn new(hidden: usize, num_heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            q_proj: candle_nn::linear(hidden, hidden, vb.pp("q_proj"))?,
            k_proj: candle_nn::linear(hidden, hidden, vb.pp("k_proj"))?,
            v_proj: candle_nn::linear(hidden, hidden, vb.pp("v_proj"))?,
            out_proj: candle_nn::linear(hidden, hidden, vb.pp("out_proj"))?,
            num_heads,
        })
    }

    /// Self-attention over `xs` `[b, s, hidden]` (no mask: SigLIP attends to every token).
    pub fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let q = self.q_proj.forward(xs)?;
        let k = self.k_proj.forward(xs)?;
        let v = self.v_proj.forward(xs)?;
        let attended = multi_head_attention(&q, &k, &v, self.num_heads)?;
        self.out_proj.forward(&attended)
    }
}

/// `mlp`: `fc1` → activation → `fc2`.
#[derive(Debug, Clone)]
pub struct SiglipMlp {
    fc1: Linear,
    fc2: Linear,
    act: HiddenAct,
}

impl SiglipMlp {
    /// Loads `fc1` and `fc2` under `vb` (`…mlp`).
    pub fn new(hidden: usize, intermediate: usize, act: HiddenAct, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fc1: candle_nn::linear(hidden, intermediate, vb.pp("fc1"))?,
            fc2: candle_nn::linear(intermediate, hidden, vb.pp("fc2"))?,
            act,
        })
    }
}

impl Module for SiglipMlp {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let h = self.act.apply(&self.fc1.forward(xs)?)?;
        self.fc2.forward(&h)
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
        let h = self.self_attn.forward(&self.layer_norm1.forward(xs)?)?;
        let xs = (xs + h)?;
        let h = self.mlp.forward(&self.layer_norm2.forward(&xs)?)?;
        xs + h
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
        let mut xs = xs.clone();
        for layer in &self.layers {
            xs = layer.forward(&xs)?;
        }
        Ok(xs)
    }
}
