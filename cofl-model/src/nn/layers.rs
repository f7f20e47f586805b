//! Building blocks shared by the fusion stack, the query decoder, the tiny encoders and the SigLIP
//! encoder layers: PyTorch-initialized linear layers, a differentiable LayerNorm, multi-head
//! attention with a key padding mask, the feed-forward block and MLPs.
//!
//! Candle's own `layer_norm` and `softmax_last_dim` are fused kernels without a backward pass (and
//! the LayerNorm one is f32 only), so LayerNorm and the attention softmax take them only for
//! inference: when nothing involved tracks gradients and the input is contiguous f32
//! ([`inference_fast_path`]). Otherwise they are composed from elementary (differentiable,
//! f64-capable) operations. Both paths compute the same function.

use std::sync::Arc;

use candle_core::{D, DType, Device, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use super::Activation;
use super::fused::{Act, Epilogue, LinearOp, Panels, WeightRef};

/// A linear layer `x · Wᵀ + b` (keys `weight` (out, in), `bias` (out)) with an optional epilogue
/// (scale, residual, ReLU). For inference on the CPU it runs as one fused kernel
/// ([`super::fused`]); otherwise as Candle's differentiable `Linear` followed by the epilogue's
/// element-wise ops.
#[derive(Debug, Clone)]
pub(crate) struct Dense {
    weight: DenseWeight,
    bias: Option<Tensor>,
}

/// How [`Dense`] holds W.
#[derive(Debug, Clone)]
enum DenseWeight {
    /// A tensor: trainable weights as they are; a frozen CPU weight stored transposed,
    /// (in, out) row-major, and used through a transposed view (the same matrix, in the order
    /// the GEMM's packing reads fastest: measured up to 1.5× on the (196, 3072) · (3072, 768)
    /// product of the fusion stack's FFN).
    Tensor(Tensor),
    /// A frozen CPU f32 weight as the fused kernel's column panels only ([`Dense::into_panels`]).
    Panels(Arc<Panels>),
}

impl Dense {
    /// A layer over `weight` (out, in) and `bias` (out).
    pub(crate) fn new(weight: Tensor, bias: Option<Tensor>) -> Result<Self> {
        let weight = if !weight.track_op() && weight.device().is_cpu() && weight.rank() == 2 {
            weight.t()?.contiguous()?.t()?
        } else {
            weight
        };
        Ok(Self {
            weight: DenseWeight::Tensor(weight),
            bias,
        })
    }

    /// The same layer with a frozen CPU f32 weight stored as [`Panels`] (and not otherwise): for
    /// layers that see few rows per call (the fusion stack's 196 tokens). Other weights are kept.
    pub(crate) fn into_panels(self) -> Result<Self> {
        match &self.weight {
            DenseWeight::Tensor(w) if self.frozen_cpu_f32() => Ok(Self {
                weight: DenseWeight::Panels(Arc::new(Panels::new(w)?)),
                bias: self.bias,
            }),
            _ => Ok(self),
        }
    }

    /// W (out, in): the tensor itself, or rebuilt from the panels (a copy).
    pub(crate) fn weight(&self) -> Result<Tensor> {
        match &self.weight {
            DenseWeight::Tensor(w) => Ok(w.clone()),
            DenseWeight::Panels(p) => p.to_weight(&Device::Cpu),
        }
    }

    /// b (out), if the layer has one.
    pub(crate) fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// (out, in).
    fn dims(&self) -> Result<(usize, usize)> {
        match &self.weight {
            DenseWeight::Tensor(w) => w.dims2(),
            DenseWeight::Panels(p) => Ok(p.dims()),
        }
    }

    /// Whether W is a CPU f32 matrix that tracks no gradients: what the fused kernel reads.
    fn frozen_cpu_f32(&self) -> bool {
        match &self.weight {
            DenseWeight::Tensor(w) => {
                w.device().is_cpu() && w.dtype() == DType::F32 && !w.track_op() && w.rank() == 2
            }
            DenseWeight::Panels(_) => true,
        }
    }

    /// Number of scalars.
    pub(crate) fn param_count(&self) -> usize {
        let (out, inp) = self.dims().unwrap_or((0, 0));
        out * inp + self.bias.as_ref().map_or(0, Tensor::elem_count)
    }

    /// Whether [`Self::forward_with`] takes the fused kernel for these arguments.
    fn fused(&self, x: &Tensor, epilogue: &Epilogue) -> bool {
        self.frozen_cpu_f32()
            && cpu_inference(&[x])
            && self.bias.as_ref().is_none_or(|b| cpu_inference(&[b]))
            && epilogue.residual.is_none_or(|r| cpu_inference(&[r]))
    }

    /// `act(α · (x · Wᵀ + b) + r)` for the epilogue's α, r and act. x: (…, in) → (…, out)
    pub(crate) fn forward_with(&self, x: &Tensor, epilogue: Epilogue) -> Result<Tensor> {
        if self.fused(x, &epilogue) {
            let weight = match &self.weight {
                DenseWeight::Tensor(w) => WeightRef::Strided(w),
                DenseWeight::Panels(p) => WeightRef::Panels(p),
            };
            return x.apply_op1_no_bwd(&LinearOp {
                weight,
                bias: self.bias.as_ref(),
                epilogue,
            });
        }
        // Off the fused path (an input that tracks gradients, another dtype, a strided view),
        // panels are turned back into a matrix for Candle's Linear.
        let weight = match &self.weight {
            DenseWeight::Tensor(w) => w.clone(),
            DenseWeight::Panels(p) => p.to_weight(x.device())?,
        };
        let mut y = super::rows::linear_2d(x, &weight, self.bias.as_ref())?;
        if epilogue.scale != 1.0 {
            y = (y * f64::from(epilogue.scale))?;
        }
        if let Some(r) = epilogue.residual {
            y = (y + r)?;
        }
        match epilogue.act {
            Act::Identity => {}
            Act::Relu => y = y.relu()?,
            Act::GeluTanh => y = y.gelu()?,
        }
        Ok(y)
    }
}

impl Module for Dense {
    /// x: (…, in) → (…, out)
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_with(x, Epilogue::NONE)
    }
}

/// `nn.Linear(in_dim, out_dim)` with PyTorch's default initialization: weight and bias
/// `U(-1/√in, 1/√in)`. Keys `weight` (out, in) and `bias` (out).
pub(crate) fn linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Dense> {
    let bound = 1.0 / (in_dim.max(1) as f64).sqrt();
    let init = Init::Uniform {
        lo: -bound,
        up: bound,
    };
    let w = vb.get_with_hints((out_dim, in_dim), "weight", init)?;
    let b = vb.get_with_hints(out_dim, "bias", init)?;
    Dense::new(w, Some(b))
}

/// A linear layer initialized like the projections of PyTorch's `nn.MultiheadAttention`:
/// Xavier-uniform weight, zero bias.
fn xavier_linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Dense> {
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
    Dense::new(w, Some(b))
}

/// Whether `x` may take Candle's fused, backward-less f32 kernels: contiguous f32, and neither it
/// nor any of `params` is (or depends on) a variable.
fn inference_fast_path(x: &Tensor, params: &[&Tensor]) -> bool {
    x.dtype() == DType::F32
        && x.is_contiguous()
        && !x.track_op()
        && params.iter().all(|p| !p.track_op())
}

/// Whether every tensor is contiguous f32 on the CPU and tracks no gradients: the condition for
/// the fused kernels of [`super::fused`].
fn cpu_inference(tensors: &[&Tensor]) -> bool {
    tensors.iter().all(|t| {
        t.device().is_cpu() && t.dtype() == DType::F32 && t.is_contiguous() && !t.track_op()
    })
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
    /// A LayerNorm over `dim` features (weight 1, bias 0 when created).
    pub(crate) fn new(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", Init::Const(0.0))?,
            eps,
        })
    }

    /// Number of trainable scalars.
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
        super::rows::scale_shift(&xn, &self.weight, &self.bias)
    }
}

/// A linear projection followed by LayerNorm (keys `linear.*`, `norm.*`).
#[derive(Debug, Clone)]
pub(crate) struct LinearNorm {
    linear: Dense,
    norm: LayerNorm,
}

impl LinearNorm {
    /// `Linear(in_dim, out_dim)` followed by a LayerNorm of ε `eps`.
    pub(crate) fn new(in_dim: usize, out_dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            linear: linear(in_dim, out_dim, vb.pp("linear"))?,
            norm: LayerNorm::new(out_dim, eps, vb.pp("norm"))?,
        })
    }

    /// The same layer with its weight as [`Panels`] if frozen ([`Dense::into_panels`]).
    pub(crate) fn into_panels(self) -> Result<Self> {
        Ok(Self {
            linear: self.linear.into_panels()?,
            norm: self.norm,
        })
    }

    /// Number of trainable scalars.
    pub(crate) fn param_count(&self) -> usize {
        self.linear.param_count() + self.norm.param_count()
    }
}

impl Module for LinearNorm {
    /// x: (…, in) → (…, out)
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.norm.forward(&self.linear.forward(x)?)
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
    q_proj: Dense,
    kv_proj: KvProj,
    out_proj: Dense,
    num_heads: usize,
    head_dim: usize,
}

/// The key and value projections.
#[derive(Debug, Clone)]
enum KvProj {
    /// Two layers (trainable weights).
    Separate { k: Dense, v: Dense },
    /// One layer of weight `[W_k; W_v]` (2d, d) and bias `[b_k; b_v]`: frozen CPU f32 weights,
    /// projected in one GEMM for the fused attention.
    Packed(Dense),
    /// Self-attention with frozen CPU f32 weights: one layer `[W_q/√(d/h); W_k; W_v]` (3d, d)
    /// projecting the queries (scaled), keys and values in one GEMM.
    PackedSelf(Dense),
}

/// Projected keys and values of one key/value sequence, reusable across query batches.
#[derive(Debug, Clone)]
pub(crate) enum KeysValues {
    /// k, v: (B, h, Nk, d/h) each.
    Split(Tensor, Tensor),
    /// (B, Nk, 2d): the keys in columns 0..d, the values in d..2d, read in place (through their
    /// strides) by the fused attention.
    Packed(Tensor),
}

impl Attention {
    /// Multi-head attention of width `dim` with `num_heads` heads (keys `q_proj`, `k_proj`,
    /// `v_proj`, `out_proj`), usable as self- and cross-attention.
    pub(crate) fn new(dim: usize, num_heads: usize, vb: VarBuilder) -> Result<Self> {
        Self::build(dim, num_heads, false, vb)
    }

    /// An attention used only as self-attention ([`Self::self_residual`]): with frozen weights
    /// its three input projections are packed into one.
    pub(crate) fn new_self(dim: usize, num_heads: usize, vb: VarBuilder) -> Result<Self> {
        Self::build(dim, num_heads, true, vb)
    }

    fn build(dim: usize, num_heads: usize, self_only: bool, vb: VarBuilder) -> Result<Self> {
        Self::from_parts(
            xavier_linear(dim, dim, vb.pp("q_proj"))?,
            xavier_linear(dim, dim, vb.pp("k_proj"))?,
            xavier_linear(dim, dim, vb.pp("v_proj"))?,
            linear(dim, dim, vb.pp("out_proj"))?,
            num_heads,
            self_only,
        )
    }

    /// From the four projections. Frozen CPU f32 key and value weights are packed into one layer,
    /// and for a self-only attention the (scaled) query weights with them.
    pub(crate) fn from_parts(
        q: Dense,
        k: Dense,
        v: Dense,
        out: Dense,
        num_heads: usize,
        self_only: bool,
    ) -> Result<Self> {
        let dim = q.dims()?.0;
        if num_heads == 0 || dim % num_heads != 0 {
            candle_core::bail!("hidden size {dim} is not divisible by {num_heads} heads");
        }
        let head_dim = dim / num_heads;
        let frozen = [&q, &k, &v]
            .iter()
            .all(|l| l.frozen_cpu_f32() && l.bias().is_some_and(|b| !b.track_op()));
        let kv_proj = match (frozen, q.bias(), k.bias(), v.bias()) {
            (true, Some(bq), Some(bk), Some(bv)) if self_only => {
                let s = 1.0 / (head_dim as f64).sqrt();
                let (wq, bq) = ((q.weight()? * s)?, (bq * s)?);
                let w = Tensor::cat(&[&wq, &k.weight()?, &v.weight()?], 0)?;
                KvProj::PackedSelf(Dense::new(w, Some(Tensor::cat(&[&bq, bk, bv], 0)?))?)
            }
            (true, _, Some(bk), Some(bv)) => {
                let w = Tensor::cat(&[&k.weight()?, &v.weight()?], 0)?;
                KvProj::Packed(Dense::new(w, Some(Tensor::cat(&[bk, bv], 0)?))?)
            }
            _ => KvProj::Separate { k, v },
        };
        Ok(Self {
            q_proj: q,
            kv_proj,
            out_proj: out,
            num_heads,
            head_dim,
        })
    }

    /// The same attention with its frozen weights as [`Panels`] ([`Dense::into_panels`]).
    pub(crate) fn into_panels(self) -> Result<Self> {
        let kv_proj = match self.kv_proj {
            KvProj::Separate { k, v } => KvProj::Separate {
                k: k.into_panels()?,
                v: v.into_panels()?,
            },
            KvProj::Packed(kv) => KvProj::Packed(kv.into_panels()?),
            KvProj::PackedSelf(qkv) => KvProj::PackedSelf(qkv.into_panels()?),
        };
        Ok(Self {
            q_proj: self.q_proj.into_panels()?,
            kv_proj,
            out_proj: self.out_proj.into_panels()?,
            ..self
        })
    }

    /// `x + attn(x, x)`: the fused path projects queries, keys and values in one GEMM and
    /// reads all three in place. x: (B, N, d), bias: optional additive (B, 1, 1, N) → (B, N, d)
    pub(crate) fn self_residual(&self, x: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        self.self_attention(x, bias, Some(x))
    }

    /// `r + attn(x, x)` with r = `residual` (none: `attn(x, x)`), e.g. a pre-norm block's
    /// `h + attn(LN(h))`. x: (B, N, d), bias: optional additive (B, 1, 1, N) → (B, N, d)
    pub(crate) fn self_attention(
        &self,
        x: &Tensor,
        bias: Option<&Tensor>,
        residual: Option<&Tensor>,
    ) -> Result<Tensor> {
        let KvProj::PackedSelf(p) = &self.kv_proj else {
            return self.attend(x, &self.keys_values(x)?, bias, residual);
        };
        let d = self.num_heads * self.head_dim;
        let qkv = p.forward(x)?;
        if !(cpu_inference(&[&qkv]) && bias.is_none_or(|b| cpu_inference(&[b]))) {
            return self.attend(x, &self.keys_values(x)?, bias, residual);
        }
        let out = super::fused::attention((&qkv, 0), (&qkv, d, 2 * d), d, self.num_heads, bias)?;
        self.out_proj.forward_with(
            &out,
            Epilogue {
                residual,
                ..Epilogue::NONE
            },
        )
    }

    /// Number of trainable scalars.
    pub(crate) fn param_count(&self) -> usize {
        match &self.kv_proj {
            KvProj::Separate { k, v } => {
                self.q_proj.param_count()
                    + k.param_count()
                    + v.param_count()
                    + self.out_proj.param_count()
            }
            KvProj::Packed(kv) => {
                self.q_proj.param_count() + kv.param_count() + self.out_proj.param_count()
            }
            // The packed layer holds (a scaled copy of) the query weights.
            KvProj::PackedSelf(qkv) => qkv.param_count() + self.out_proj.param_count(),
        }
    }

    fn split_heads(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, _) = x.dims3()?;
        x.reshape((b, n, self.num_heads, self.head_dim))?
            .transpose(1, 2)?
            .contiguous()
    }

    /// Projected keys and values of kv: (B, Nk, d), reusable across query batches.
    pub(crate) fn keys_values(&self, kv: &Tensor) -> Result<KeysValues> {
        Ok(match &self.kv_proj {
            KvProj::Separate { k, v } => KeysValues::Split(
                self.split_heads(&k.forward(kv)?)?,
                self.split_heads(&v.forward(kv)?)?,
            ),
            KvProj::Packed(p) => KeysValues::Packed(p.forward(kv)?),
            KvProj::PackedSelf(p) => {
                let d = self.num_heads * self.head_dim;
                KeysValues::Packed(p.forward(kv)?.narrow(2, d, 2 * d)?.contiguous()?)
            }
        })
    }

    /// `x + attn(x, kv)`, the residual added inside the output projection. x: (B, Nq, d) queries,
    /// kv: (B, Nk, d) keys/values, bias: optional additive (B, 1, 1, Nk) → (B, Nq, d)
    pub(crate) fn forward_residual(
        &self,
        x: &Tensor,
        kv: &Tensor,
        bias: Option<&Tensor>,
    ) -> Result<Tensor> {
        self.attend(x, &self.keys_values(kv)?, bias, Some(x))
    }

    /// Attention of x: (B, Nq, d) to projected keys/values from [`Self::keys_values`] → (B, Nq, d);
    /// `residual` is added to the output (x itself for `x + attn(x)`, as the post-norm blocks
    /// need).
    pub(crate) fn attend(
        &self,
        x: &Tensor,
        kv: &KeysValues,
        bias: Option<&Tensor>,
        residual: Option<&Tensor>,
    ) -> Result<Tensor> {
        let (b, nq, d) = x.dims3()?;
        // Scaling the queries (Nq·d/h per head) is cheaper than scaling the scores (Nq·Nk); the
        // fused projection applies it in the same pass.
        let scale = 1.0 / (self.head_dim as f32).sqrt();
        let q = self.q_proj.forward_with(
            x,
            Epilogue {
                scale,
                ..Epilogue::NONE
            },
        )?;
        let fused = match kv {
            KeysValues::Packed(kv)
                if cpu_inference(&[&q, kv]) && bias.is_none_or(|b| cpu_inference(&[b])) =>
            {
                let d = self.num_heads * self.head_dim;
                Some(super::fused::attention(
                    (&q, 0),
                    (kv, 0, d),
                    d,
                    self.num_heads,
                    bias,
                )?)
            }
            _ => None,
        };
        let out = if let Some(out) = fused {
            out
        } else {
            let (k, v) = match kv {
                KeysValues::Split(k, v) => (k.clone(), v.clone()),
                KeysValues::Packed(kv) => (
                    self.split_heads(&kv.narrow(2, 0, d)?)?,
                    self.split_heads(&kv.narrow(2, d, d)?)?,
                ),
            };
            let mut scores = self.split_heads(&q)?.matmul(&k.t()?)?; // (B, h, Nq, Nk)
            if let Some(bias) = bias {
                scores = scores.broadcast_add(bias)?;
            }
            let attn = if inference_fast_path(&scores, &[]) {
                candle_nn::ops::softmax_last_dim(&scores)?
            } else {
                candle_nn::ops::softmax(&scores, D::Minus1)?
            };
            attn.matmul(&v)?.transpose(1, 2)?.reshape((b, nq, d))?
        };
        self.out_proj.forward_with(
            &out,
            Epilogue {
                residual,
                ..Epilogue::NONE
            },
        )
    }
}

/// The transformer feed-forward block `Linear(d, ffn) → act → Linear(ffn, d)` (keys `fc1`, `fc2`).
#[derive(Debug, Clone)]
pub(crate) struct FeedForward {
    fc1: Dense,
    fc2: Dense,
    act: Activation,
}

impl FeedForward {
    /// `Linear(dim, hidden) → act → Linear(hidden, dim)`.
    pub(crate) fn new(dim: usize, hidden: usize, act: Activation, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fc1: linear(dim, hidden, vb.pp("fc1"))?,
            fc2: linear(hidden, dim, vb.pp("fc2"))?,
            act,
        })
    }

    /// The same FFN with its frozen weights as [`Panels`] ([`Dense::into_panels`]).
    pub(crate) fn into_panels(self) -> Result<Self> {
        Ok(Self {
            fc1: self.fc1.into_panels()?,
            fc2: self.fc2.into_panels()?,
            act: self.act,
        })
    }

    /// Number of trainable scalars.
    pub(crate) fn param_count(&self) -> usize {
        self.fc1.param_count() + self.fc2.param_count()
    }

    /// `x + FFN(x)`, the residual and (for ReLU) the activation fused into the two linear layers.
    /// x: (…, d) → (…, d)
    pub(crate) fn forward_residual(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_epilogue(x, Some(x))
    }

    fn forward_epilogue(&self, x: &Tensor, residual: Option<&Tensor>) -> Result<Tensor> {
        let h = self.act.linear(&self.fc1, x)?;
        self.fc2.forward_with(
            &h,
            Epilogue {
                residual,
                ..Epilogue::NONE
            },
        )
    }
}

impl Module for FeedForward {
    /// x: (…, d) → (…, d)
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_epilogue(x, None)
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
    /// A layer of width `dim` with `heads` attention heads, an FFN of inner size `ffn` and
    /// LayerNorms of ε `eps`.
    pub(crate) fn new(
        dim: usize,
        heads: usize,
        ffn: usize,
        act: Activation,
        eps: f64,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            self_attn: Attention::new_self(dim, heads, vb.pp("self_attn"))?,
            norm1: LayerNorm::new(dim, eps, vb.pp("norm1"))?,
            ffn: FeedForward::new(dim, ffn, act, vb.pp("ffn"))?,
            norm2: LayerNorm::new(dim, eps, vb.pp("norm2"))?,
        })
    }

    /// Number of trainable scalars.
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
            .forward(&self.self_attn.self_residual(x, bias)?)?;
        self.norm2.forward(&self.ffn.forward_residual(&x)?)
    }
}

/// An MLP `Linear → act → … → Linear` with the given hidden sizes (keys `layers.{i}`).
#[derive(Debug, Clone)]
pub(crate) struct Mlp {
    layers: Vec<Dense>,
    act: Activation,
}

impl Mlp {
    /// `in_dim → hidden[0] → … → out_dim`, `act` after every layer but the last.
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

    /// Number of trainable scalars.
    pub(crate) fn param_count(&self) -> usize {
        self.layers.iter().map(Dense::param_count).sum()
    }
}

impl Module for Mlp {
    /// x: (…, in) → (…, out)
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let Some((last, hidden)) = self.layers.split_last() else {
            return Ok(x.clone());
        };
        let mut h = x.clone();
        for l in hidden {
            h = self.act.linear(l, &h)?;
        }
        last.forward(&h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use candle_nn::VarMap;

    fn max_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
        (a - b)?.abs()?.max_all()?.to_scalar::<f32>()
    }

    /// A copy of `d` whose parameters track no gradients (the fused path).
    fn detached(d: &Dense) -> Dense {
        Dense::new(d.weight().unwrap().detach(), d.bias().map(Tensor::detach)).unwrap()
    }

    /// The fused inference kernels and the differentiable composition compute the same function.
    #[test]
    fn fused_and_composed_paths_agree() -> Result<()> {
        let dev = Device::Cpu;
        let map = VarMap::new();
        let vb = crate::testing::var_builder(&map, 15, DType::F32);
        let attn = Attention::new(32, 4, vb.pp("attn"))?;
        let norm = LayerNorm::new(32, 1e-5, vb.pp("norm"))?;
        let ffn = FeedForward::new(32, 48, Activation::Relu, vb.pp("ffn"))?;
        let mlp = Mlp::new(32, &[16, 8], 2, Activation::Relu, vb.pp("mlp"))?;
        // Non-trivial affine parameters.
        for (name, var) in map.data().lock().unwrap().iter() {
            if name.starts_with("norm") {
                var.set(&var.randn_like(0.5, 1.0)?)?;
            }
        }
        let x = crate::testing::randn(114, 0.0, 1.0, (2, 7, 32), DType::F32)?.affine(3.0, 1.5)?;
        let kv = crate::testing::randn(115, 0.0, 1.0, (2, 5, 32), DType::F32)?;
        // Parameters are variables: the composed path. Detached copies: the fused path.
        let detach = |m: &Tensor| m.detach();
        let composed = (norm.forward(&x)?, attn.forward_residual(&x, &kv, None)?);
        let fused_norm = LayerNorm {
            weight: detach(&norm.weight),
            bias: detach(&norm.bias),
            eps: norm.eps,
        };
        assert!(inference_fast_path(&x, &[&fused_norm.weight]));
        assert!(!inference_fast_path(&x, &[&norm.weight]));
        let fused_x = Var::from_tensor(&x)?;
        assert!(!inference_fast_path(fused_x.as_tensor(), &[]));
        let d = max_diff(&composed.0, &fused_norm.forward(&x)?)?;
        assert!(d < 1e-5, "LayerNorm paths differ by {d}");
        // Attention (scale folded into the query projection, residual into the output one).
        let KvProj::Separate { k, v } = &attn.kv_proj else {
            panic!("trainable key/value weights are packed");
        };
        // Frozen copies of the same weights, packed for cross- or self-attention.
        let frozen_attn = |self_only: bool| {
            Attention::from_parts(
                detached(&attn.q_proj),
                detached(k),
                detached(v),
                detached(&attn.out_proj),
                attn.num_heads,
                self_only,
            )
        };
        let detached_attn = frozen_attn(false)?;
        assert!(matches!(detached_attn.kv_proj, KvProj::Packed(_)));
        assert_eq!(detached_attn.param_count(), attn.param_count());
        assert!(detached_attn.q_proj.fused(&x, &Epilogue::NONE));
        assert!(!attn.q_proj.fused(&x, &Epilogue::NONE));
        let d = max_diff(&composed.1, &detached_attn.forward_residual(&x, &kv, None)?)?;
        assert!(d < 1e-5, "attention paths differ by {d}");
        // With a key padding mask (the last two keys of the second example padded).
        let mask = Tensor::new(&[[1f32, 1., 1., 1., 1.], [1., 1., 1., 0., 0.]], &dev)?;
        let bias = key_padding_bias(&mask, DType::F32)?;
        let d = max_diff(
            &attn.forward_residual(&x, &kv, Some(&bias))?,
            &detached_attn.forward_residual(&x, &kv, Some(&bias))?,
        )?;
        assert!(d < 1e-5, "masked attention paths differ by {d}");
        // Packed frozen weights and an input that tracks gradients: the composed path.
        let tracked = detached_attn.forward_residual(fused_x.as_tensor(), &kv, Some(&bias))?;
        let d = max_diff(&attn.forward_residual(&x, &kv, Some(&bias))?, &tracked)?;
        assert!(d < 1e-5, "packed composed attention differs by {d}");
        // Self-attention with queries, keys and values packed into one projection.
        let mask7 = Tensor::new(&[[1f32; 7], [1., 1., 1., 1., 1., 0., 0.]], &dev)?;
        let bias7 = key_padding_bias(&mask7, DType::F32)?;
        let self_attn = frozen_attn(true)?;
        assert!(matches!(self_attn.kv_proj, KvProj::PackedSelf(_)));
        assert_eq!(self_attn.param_count(), attn.param_count());
        // The same with every weight as panels (the fusion stack's layout).
        let panel_attn = frozen_attn(true)?.into_panels()?;
        assert_eq!(panel_attn.param_count(), attn.param_count());
        let d = max_diff(
            &attn.self_residual(&x, Some(&bias7))?,
            &panel_attn.self_residual(&x, Some(&bias7))?,
        )?;
        assert!(d < 1e-5, "self-attention from panels differs by {d}");
        for b in [None, Some(&bias7)] {
            let want = attn.self_residual(&x, b)?;
            let d = max_diff(&want, &self_attn.self_residual(&x, b)?)?;
            assert!(d < 1e-5, "packed self-attention differs by {d}");
            let d = max_diff(&want, &self_attn.self_residual(fused_x.as_tensor(), b)?)?;
            assert!(
                d < 1e-5,
                "packed self-attention, composed path, differs by {d}"
            );
        }
        // FFN with ReLU and residual fused, and an MLP with ReLU fused into its hidden layers.
        let detached_ffn = FeedForward {
            fc1: detached(&ffn.fc1),
            fc2: detached(&ffn.fc2),
            act: ffn.act,
        };
        let d = max_diff(
            &ffn.forward_residual(&x)?,
            &detached_ffn.forward_residual(&x)?,
        )?;
        assert!(d < 1e-5, "FFN paths differ by {d}");
        let d = max_diff(
            &ffn.forward_residual(&x)?,
            &detached_ffn.into_panels()?.forward_residual(&x)?,
        )?;
        assert!(d < 1e-5, "FFN from panels differs by {d}");
        let detached_mlp = Mlp {
            layers: mlp.layers.iter().map(detached).collect(),
            act: mlp.act,
        };
        let d = max_diff(&mlp.forward(&x)?, &detached_mlp.forward(&x)?)?;
        assert!(d < 1e-5, "MLP paths differ by {d}");
        Ok(())
    }

    /// The fused kernel against a brute-force triple loop, for every epilogue, with and without
    /// bias, on a weight stored transposed (strided) as well as contiguous, and on empty inputs.
    #[test]
    fn fused_linear_matches_brute_force() -> Result<()> {
        let dev = Device::Cpu;
        let (m, k, n) = (9, 13, 6);
        let x = crate::testing::randn(116, 0.0, 1.0, (3, 3, k), DType::F32)?;
        let r = crate::testing::randn(117, 0.0, 1.0, (3, 3, n), DType::F32)?;
        let b = crate::testing::randn(118, 0.0, 1.0, n, DType::F32)?;
        let w = crate::testing::randn(119, 0.0, 1.0, (n, k), DType::F32)?;
        // The same matrix W, (n, k) row-major as a Var (kept as it is) and frozen (stored
        // transposed by `Dense::new`).
        let w_var = Var::from_tensor(&w)?;
        let stored = |d: &Dense| match &d.weight {
            DenseWeight::Tensor(w) => Some(w.is_contiguous()),
            DenseWeight::Panels(_) => None,
        };
        assert_eq!(
            stored(&Dense::new(w_var.as_tensor().clone(), None)?),
            Some(true)
        );
        assert_eq!(stored(&Dense::new(w.clone(), None)?), Some(false));
        assert_eq!(stored(&Dense::new(w.clone(), None)?.into_panels()?), None);
        // A trainable weight stays as it is.
        let var_layer = Dense::new(w_var.as_tensor().clone(), None)?.into_panels()?;
        assert_eq!(stored(&var_layer), Some(true));
        let w_strided = w.t()?.contiguous()?.t()?;
        let xs = x.flatten_to(1)?.to_vec2::<f32>()?;
        let ws = w.to_vec2::<f32>()?;
        let bs = b.to_vec1::<f32>()?;
        let rs = r.flatten_to(1)?.to_vec2::<f32>()?;
        let layouts = [
            (&w, false),
            (&w_strided, false),
            (&w, true),
            (&w_strided, true),
        ];
        for (weight, panels) in layouts {
            for bias in [None, Some(&b)] {
                for (scale, residual, act) in [
                    (1.0, false, Act::Identity),
                    (0.25, true, Act::Identity),
                    (-2.0, false, Act::Relu),
                    (0.5, true, Act::Relu),
                    (0.5, true, Act::GeluTanh),
                ] {
                    let layer = Dense::new(weight.clone(), bias.cloned())?;
                    let layer = if panels { layer.into_panels()? } else { layer };
                    let epilogue = Epilogue {
                        scale,
                        residual: residual.then_some(&r),
                        act,
                    };
                    assert!(layer.fused(&x, &epilogue));
                    let got = layer.forward_with(&x, epilogue)?;
                    assert_eq!(got.dims(), &[3, 3, n]);
                    let got = got.flatten_to(1)?.to_vec2::<f32>()?;
                    for i in 0..m {
                        for j in 0..n {
                            let dot: f32 = (0..k).map(|l| xs[i][l] * ws[j][l]).sum();
                            let mut want = scale * (dot + bias.map_or(0.0, |_| bs[j]));
                            if residual {
                                want += rs[i][j];
                            }
                            match act {
                                Act::Identity => {}
                                Act::Relu => want = want.max(0.0),
                                Act::GeluTanh => {
                                    let c = (2.0 / std::f32::consts::PI).sqrt();
                                    let u = c * (want + 0.044715 * want.powi(3));
                                    want = 0.5 * want * (1.0 + u.tanh());
                                }
                            }
                            let e = (got[i][j] - want).abs();
                            assert!(e < 1e-4, "({i}, {j}): {} vs {want}", got[i][j]);
                        }
                    }
                }
            }
        }
        // No rows: an empty output of the right shape.
        let empty = Tensor::zeros((1, 0, k), DType::F32, &dev)?;
        let out = Dense::new(w.clone(), Some(b.clone()))?.forward(&empty)?;
        assert_eq!(out.dims(), &[1, 0, n]);
        Ok(())
    }
}
