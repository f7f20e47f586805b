//! Building blocks shared by the fusion stack, the query decoder and the tiny encoders: PyTorch-
//! initialized linear layers, a differentiable LayerNorm, multi-head attention with a key padding
//! mask, the feed-forward block and MLPs.
//!
//! Candle's own `layer_norm` and `softmax_last_dim` are fused kernels without a backward pass (and
//! the LayerNorm one is f32 only), so LayerNorm and the attention softmax take them only for
//! inference: when nothing involved tracks gradients and the input is contiguous f32
//! ([`inference_fast_path`]). Otherwise they are composed from elementary (differentiable,
//! f64-capable) operations. Both paths compute the same function.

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

/// Whether `x` may take Candle's fused, backward-less f32 kernels: contiguous f32, and neither it
/// nor any of `params` is (or depends on) a variable.
fn inference_fast_path(x: &Tensor, params: &[&Tensor]) -> bool {
    x.dtype() == DType::F32
        && x.is_contiguous()
        && !x.track_op()
        && params.iter().all(|p| !p.track_op())
}

/// LayerNorm over the last dimension with a learned affine map (keys `weight`, `bias`): Candle's
/// fused kernel for inference, differentiable operations otherwise.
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
        if inference_fast_path(x, &[&self.weight, &self.bias]) {
            return candle_nn::ops::layer_norm(x, &self.weight, &self.bias, self.eps as f32);
        }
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
        // Scaling the queries (Nq·d/h per head) is cheaper than scaling the scores (Nq·Nk).
        let mut scores = (q * scale)?.matmul(&k.t()?)?; // (B, h, Nq, Nk)
        if let Some(bias) = bias {
            scores = scores.broadcast_add(bias)?;
        }
        let attn = if inference_fast_path(&scores, &[]) {
            candle_nn::ops::softmax_last_dim(&scores)?
        } else {
            candle_nn::ops::softmax(&scores, D::Minus1)?
        };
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

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use candle_nn::VarMap;

    /// The fused inference kernels and the differentiable composition compute the same function.
    #[test]
    fn fused_and_composed_paths_agree() -> Result<()> {
        let dev = Device::Cpu;
        let map = VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
        let attn = Attention::new(32, 4, vb.pp("attn"))?;
        let norm = LayerNorm::new(32, 1e-5, vb.pp("norm"))?;
        // Non-trivial affine parameters.
        for (name, var) in map.data().lock().unwrap().iter() {
            if name.starts_with("norm") {
                var.set(&var.randn_like(0.5, 1.0)?)?;
            }
        }
        let x = Tensor::randn(0f32, 1.0, (2, 7, 32), &dev)?.affine(3.0, 1.5)?;
        let kv = Tensor::randn(0f32, 1.0, (2, 5, 32), &dev)?;
        // Parameters are variables: the composed path. Detached copies: the fused path.
        let detach = |m: &Tensor| m.detach();
        let composed = (norm.forward(&x)?, attn.forward(&x, &kv, None)?);
        let fused_norm = LayerNorm {
            weight: detach(&norm.weight),
            bias: detach(&norm.bias),
            eps: norm.eps,
        };
        assert!(inference_fast_path(&x, &[&fused_norm.weight]));
        assert!(!inference_fast_path(&x, &[&norm.weight]));
        let fused_x = Var::from_tensor(&x)?;
        assert!(!inference_fast_path(fused_x.as_tensor(), &[]));
        let fused = fused_norm.forward(&x)?;
        let d = (composed.0 - fused)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(d < 1e-5, "LayerNorm paths differ by {d}");
        // Attention: detach every projection by rebuilding from the same tensors.
        let detached_attn = Attention {
            q_proj: Linear::new(detach(attn.q_proj.weight()), attn.q_proj.bias().map(detach)),
            k_proj: Linear::new(detach(attn.k_proj.weight()), attn.k_proj.bias().map(detach)),
            v_proj: Linear::new(detach(attn.v_proj.weight()), attn.v_proj.bias().map(detach)),
            out_proj: Linear::new(
                detach(attn.out_proj.weight()),
                attn.out_proj.bias().map(detach),
            ),
            num_heads: attn.num_heads,
            head_dim: attn.head_dim,
        };
        let fused = detached_attn.forward(&x, &kv, None)?;
        let d = (composed.1 - fused)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(d < 1e-5, "attention paths differ by {d}");
        Ok(())
    }
}
