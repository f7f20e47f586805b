//! Building blocks shared by the fusion stack, the query decoder and the tiny encoders: PyTorch-
//! initialized linear layers, a differentiable LayerNorm, multi-head attention with a key padding
//! mask, the feed-forward block and MLPs.
//!
//! Candle's own `LayerNorm` and `softmax_last_dim` take fused kernels without a backward pass, so
//! this file composes them from elementary (differentiable, f64-capable) operations.

use candle_core::{D, DType, Module, Result, Tensor};
use candle_nn::{Init, Linear, VarBuilder};

use super::Activation;

/// Number of scalars in a linear layer.
pub(crate) fn linear_params(l: &Linear) -> usize {
    l.weight().elem_count() + l.bias().map_or(0, Tensor::elem_count)
}

/// `nn.Linear(in_dim, out_dim)` with PyTorch's default initialization: weight and bias
/// `U(-1/√in, 1/√in)`. Keys `weight` (out, in) and `bias` (out).
pub(crate) fn linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let bound = 1.0 / (in_dim.max(1) as f64).sqrt();
    let init = Init::Uniform {
        lo: -bound,
        up: bound,
    };
    let w = vb.get_with_hints((out_dim, in_dim), "weight", init)?;
    let b = vb.get_with_hints(out_dim, "bias", init)?;
    Ok(Linear::new(w, Some(b)))
}

/// A linear layer initialized like the projections of PyTorch's `nn.MultiheadAttention`:
/// Xavier-uniform weight, zero bias.
fn xavier_linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let bound = (6.0 / (in_dim + out_dim) as f64).sqrt();
    let w = vb.get_with_hints(
        (out_dim, in_dim),
        "weight",
        Init::Uniform {
            lo: -bound,
            up: bound,
        },
    )?;
    let b = vb.get_with_hints(out_dim, "bias", Init::Const(0.0))?;
    Ok(Linear::new(w, Some(b)))
}

/// LayerNorm over the last dimension with a learned affine map (keys `weight`, `bias`), built from
/// differentiable operations.
#[derive(Debug, Clone)]
pub(crate) struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub(crate) fn new(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", Init::Const(0.0))?,
            eps,
        })
    }

    pub(crate) fn param_count(&self) -> usize {
        self.weight.elem_count() + self.bias.elem_count()
    }
}

impl Module for LayerNorm {
    /// x: (…, dim) → (…, dim)
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
        let xn = xc.broadcast_div(&(var + self.eps)?.sqrt()?)?;
        xn.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }
}

/// A linear projection followed by LayerNorm (keys `linear.*`, `norm.*`).
#[derive(Debug, Clone)]
pub(crate) struct LinearNorm {
    linear: Linear,
    norm: LayerNorm,
}

impl LinearNorm {
    pub(crate) fn new(in_dim: usize, out_dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            linear: linear(in_dim, out_dim, vb.pp("linear"))?,
            norm: LayerNorm::new(out_dim, eps, vb.pp("norm"))?,
        })
    }

    pub(crate) fn param_count(&self) -> usize {
        linear_params(&self.linear) + self.norm.param_count()
    }
}

impl Module for LinearNorm {
    /// x: (…, in) → (…, out)
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.norm.forward(&self.linear.forward(x)?)
    }
}

impl Activation {
    pub(crate) fn apply(self, x: &Tensor) -> Result<Tensor> {
        match self {
            Activation::Relu => x.relu(),
            Activation::Gelu => x.gelu(),
            Activation::GeluErf => x.gelu_erf(),
        }
    }
}

/// Additive attention bias from a key padding mask.
///
/// mask: (B, Nk), 1 for a real key and 0 for padding (any numeric dtype) → (B, 1, 1, Nk) with 0 for
/// real keys and -1e9 for padded ones.
pub(crate) fn key_padding_bias(mask: &Tensor, dtype: DType) -> Result<Tensor> {
    let m = mask.to_dtype(DType::F64)?;
    ((m - 1.0)? * 1e9)?
        .to_dtype(dtype)?
        .unsqueeze(1)?
        .unsqueeze(1)
}

/// Multi-head scaled dot-product attention with separate q/k/v/out projections (the parameter count
/// of `nn.MultiheadAttention`: 4d² + 4d). Keys `q_proj`, `k_proj`, `v_proj`, `out_proj`.
#[derive(Debug, Clone)]
pub(crate) struct Attention {
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    out_proj: Linear,
    num_heads: usize,
    head_dim: usize,
}

impl Attention {
    pub(crate) fn new(dim: usize, num_heads: usize, vb: VarBuilder) -> Result<Self> {
        if num_heads == 0 || dim % num_heads != 0 {
            candle_core::bail!("hidden size {dim} is not divisible by {num_heads} heads");
        }
        Ok(Self {
            q_proj: xavier_linear(dim, dim, vb.pp("q_proj"))?,
            k_proj: xavier_linear(dim, dim, vb.pp("k_proj"))?,
            v_proj: xavier_linear(dim, dim, vb.pp("v_proj"))?,
            out_proj: linear(dim, dim, vb.pp("out_proj"))?,
            num_heads,
            head_dim: dim / num_heads,
        })
    }

    pub(crate) fn param_count(&self) -> usize {
        [&self.q_proj, &self.k_proj, &self.v_proj, &self.out_proj]
            .into_iter()
            .map(linear_params)
            .sum()
    }

    fn split_heads(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, _) = x.dims3()?;
        x.reshape((b, n, self.num_heads, self.head_dim))?
            .transpose(1, 2)?
            .contiguous()
    }

    /// Projected keys and values of kv: (B, Nk, d) → two (B, h, Nk, d/h) tensors, reusable across
    /// query batches.
    pub(crate) fn keys_values(&self, kv: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((
            self.split_heads(&self.k_proj.forward(kv)?)?,
            self.split_heads(&self.v_proj.forward(kv)?)?,
        ))
    }

    /// x: (B, Nq, d) queries, kv: (B, Nk, d) keys/values, bias: optional additive (B, 1, 1, Nk)
    /// → (B, Nq, d)
    pub(crate) fn forward(&self, x: &Tensor, kv: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        let (k, v) = self.keys_values(kv)?;
        self.attend(x, &k, &v, bias)
    }

    /// Attention of x: (B, Nq, d) to projected keys/values from [`Self::keys_values`] → (B, Nq, d)
    pub(crate) fn attend(
        &self,
        x: &Tensor,
        k: &Tensor,
        v: &Tensor,
        bias: Option<&Tensor>,
    ) -> Result<Tensor> {
        let (b, nq, d) = x.dims3()?;
        let q = self.split_heads(&self.q_proj.forward(x)?)?;
        let scale = 1.0 / (self.head_dim as f64).sqrt();
        let mut scores = (q.matmul(&k.t()?)? * scale)?; // (B, h, Nq, Nk)
        if let Some(bias) = bias {
            scores = scores.broadcast_add(bias)?;
        }
        let attn = candle_nn::ops::softmax(&scores, D::Minus1)?;
        let out = attn.matmul(v)?.transpose(1, 2)?.reshape((b, nq, d))?;
        self.out_proj.forward(&out)
    }
}

/// The transformer feed-forward block `Linear(d, ffn) → act → Linear(ffn, d)` (keys `fc1`, `fc2`).
#[derive(Debug, Clone)]
pub(crate) struct FeedForward {
    fc1: Linear,
    fc2: Linear,
    act: Activation,
}

impl FeedForward {
    pub(crate) fn new(dim: usize, hidden: usize, act: Activation, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fc1: linear(dim, hidden, vb.pp("fc1"))?,
            fc2: linear(hidden, dim, vb.pp("fc2"))?,
            act,
        })
    }

    pub(crate) fn param_count(&self) -> usize {
        linear_params(&self.fc1) + linear_params(&self.fc2)
    }
}

impl Module for FeedForward {
    /// x: (…, d) → (…, d)
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&self.act.apply(&self.fc1.forward(x)?)?)
    }
}

/// A post-norm transformer encoder layer (self-attention + FFN), used by the tiny text encoder.
/// Keys `self_attn`, `norm1`, `ffn`, `norm2`.
#[derive(Debug, Clone)]
pub(crate) struct EncoderLayer {
    self_attn: Attention,
    norm1: LayerNorm,
    ffn: FeedForward,
    norm2: LayerNorm,
}

impl EncoderLayer {
    pub(crate) fn new(
        dim: usize,
        heads: usize,
        ffn: usize,
        act: Activation,
        eps: f64,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            self_attn: Attention::new(dim, heads, vb.pp("self_attn"))?,
            norm1: LayerNorm::new(dim, eps, vb.pp("norm1"))?,
            ffn: FeedForward::new(dim, ffn, act, vb.pp("ffn"))?,
            norm2: LayerNorm::new(dim, eps, vb.pp("norm2"))?,
        })
    }

    pub(crate) fn param_count(&self) -> usize {
        self.self_attn.param_count()
            + self.norm1.param_count()
            + self.ffn.param_count()
            + self.norm2.param_count()
    }

    /// x: (B, N, d), bias: optional (B, 1, 1, N) → (B, N, d)
    pub(crate) fn forward(&self, x: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        let x = self
            .norm1
            .forward(&(x + self.self_attn.forward(x, x, bias)?)?)?;
        self.norm2.forward(&(&x + self.ffn.forward(&x)?)?)
    }
}

/// An MLP `Linear → act → … → Linear` with the given hidden sizes (keys `layers.{i}`).
#[derive(Debug, Clone)]
pub(crate) struct Mlp {
    layers: Vec<Linear>,
    act: Activation,
}

impl Mlp {
    pub(crate) fn new(
        in_dim: usize,
        hidden: &[usize],
        out_dim: usize,
        act: Activation,
        vb: VarBuilder,
    ) -> Result<Self> {
        let dims: Vec<usize> = std::iter::once(in_dim)
            .chain(hidden.iter().copied())
            .chain(std::iter::once(out_dim))
            .collect();
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, w)| linear(w[0], w[1], vb.pp(format!("layers.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers, act })
    }

    pub(crate) fn param_count(&self) -> usize {
        self.layers.iter().map(linear_params).sum()
    }
}

impl Module for Mlp {
    /// x: (…, in) → (…, out)
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, l) in self.layers.iter().enumerate() {
            if i > 0 {
                h = self.act.apply(&h)?;
            }
            h = l.forward(&h)?;
        }
        Ok(h)
    }
}
