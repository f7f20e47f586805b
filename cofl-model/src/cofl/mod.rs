//! The CoFL network after the encoders (paper §III-B, §III-C): the vision–language fusion stack,
//! the coordinate-query decoder with its magnitude and direction heads, the training loss, and a
//! [`cofl_rollout::FlowField`] over a precomputed context ([`ContextField`]).
//!
//! ```text
//! Z_v (B, Nv, Dv) ──Linear+LN──▶ H⁰ (B, Nv, d) ─┐
//! [pooled; Z_c] (B, 1+Nt, Dt) ──Linear+LN──▶ Z̃_c ┴─ L × {self-attn(H), cross-attn(H → Z̃_c), FFN} ─▶ C (B, Nv, d)
//! X (B, Q, 2) ─Fourier─▶ Linear+LN ─▶ L̃ × {cross-attn(H̃ → C), FFN} ─▶ M = Softplus(MLP), D = MLP/(‖·‖+ε)
//! V = M ⊙ D (B, Q, 2)
//! ```
//!
//! Layer choices, where the paper leaves them open (each chosen so that the paper configuration
//! has the paper's parameter counts, see [`CoflModel::summary`]):
//! - **Post-norm** blocks, as `nn.TransformerDecoderLayer` (its default `norm_first = False`) and
//!   DETR: `x = LN(x + Attn(x))`, then `x = LN(x + FFN(x))`. No final LayerNorm after the stack.
//! - Attention has separate q/k/v/out projections with biases (4d² + 4d scalars, the count of
//!   `nn.MultiheadAttention`); the FFN is `Linear(d, 4d) → ReLU → Linear(4d, d)`. No dropout (the
//!   paper states none; leaving it out keeps CPU training deterministic).
//! - Gaussian Fourier features: a fixed matrix `B ~ N(0, σ²)` of shape (2, F) with F = d/2, so the
//!   features `[cos 2πxB, sin 2πxB]` have d entries and the projection is `Linear(d, d)` + LN. `B`
//!   is a buffer (stored under `decoder.fourier.b`, never trained, not counted as a parameter). σ is
//!   not given by the paper; 10 is the value of Tancik et al.
//! - Heads: `MLP_mag`, `MLP_dir` are `Linear(d, d/2) → ReLU → Linear(d/2, 1 | 2)`.
//!
//! With d = 768, 12 heads, L = 4, L̃ = 2 this gives a head (query decoder + heads) of
//! 15,359,619 parameters (paper: 15.36 M; the paper's L̃ = 1 and 3 rows, 8.27 M and 22.45 M, and its
//! d = 512 / 1024 rows agree as well) and a fusion stack of 38,991,360 (the paper's encoder column,
//! 414.18 M, minus SigLIP 2 B/16's 375.19 M).

mod context_field;
pub mod ground;
pub mod pixel;
pub mod segment;
pub mod target;
mod tiny;
mod tiny_cnn;

use candle_core::{D, DType, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};

pub use crate::nn::{Activation, frozen_var_builder, seeded_var_builder};
pub use context_field::{ContextField, MAX_FIELD_MEMBERS};
pub use tiny::{TinyCofl, TinyEncoded, TinyEncoderConfig, TinyTextEncoder};
pub use tiny_cnn::TinyCnnEncoder;

use crate::nn::fused;
use crate::nn::layers::{self, Attention, FeedForward, KeysValues, LayerNorm, LinearNorm, Mlp};

/// Largest width (`hidden_size`, `intermediate_size`, token widths, Fourier features, head MLP
/// sizes) a configuration may ask for: checked before any weight is allocated.
pub const MAX_WIDTH: usize = 16_384;
/// Largest number of fusion, decoder or head MLP layers.
pub const MAX_LAYERS: usize = 64;

/// Hyper-parameters of the CoFL fusion stack, query decoder, heads and loss.
///
/// [`Default`] is [`CoflConfig::paper`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoflConfig {
    /// Hidden dimension d of the fusion stack and the decoder (paper: 768).
    pub hidden_size: usize,
    /// Number of fusion layers L (paper: 4).
    pub num_fusion_layers: usize,
    /// Number of query-decoder layers L̃ (paper: 2).
    pub num_decoder_layers: usize,
    /// Attention heads in every attention block (12 for d = 768, head size 64).
    pub num_attention_heads: usize,
    /// Inner size of every FFN (4d).
    pub intermediate_size: usize,
    /// Dimension D_v of the visual tokens Z_v (768 for SigLIP 2 B/16).
    pub vision_hidden_size: usize,
    /// Dimension D_t of the text tokens Z_c and of the pooled text embedding (768 for SigLIP 2 B/16).
    pub text_hidden_size: usize,
    /// Number F of Gaussian Fourier frequencies; the encoding has 2F entries (d/2, so 2F = d).
    pub num_fourier_features: usize,
    /// Standard deviation σ of the Fourier frequency matrix B (in cycles per unit of the
    /// normalized workspace).
    pub fourier_scale: f64,
    /// Hidden sizes of `MLP_mag` (paper configuration: `[d/2]`).
    pub magnitude_hidden_sizes: Vec<usize>,
    /// Hidden sizes of `MLP_dir` (paper configuration: `[d/2]`).
    pub direction_hidden_sizes: Vec<usize>,
    /// Non-linearity of the FFNs.
    pub hidden_act: Activation,
    /// Non-linearity of the head MLPs.
    pub head_act: Activation,
    /// ε of every LayerNorm.
    pub layer_norm_eps: f64,
    /// ε of the direction normalization `D = MLP/(‖MLP‖ + ε)` and of the cosine in `L_dir`.
    pub eps: f64,
    /// λ in `L = L_dir + λ·L_mag`.
    pub loss_lambda: f64,
    /// `None` (the paper): `L_mag = mean (‖V̂‖ − ‖V*‖)²`. `Some(c)`: the relative error
    /// `L_mag = mean ((‖V̂‖ − ‖V*‖)/(‖V*‖ + c))²`, which weighs a speed error where little
    /// distance remains (near the goal, where the stabilized rule's `1/β` gain turns it into
    /// overshoot) as much as a proportional one far away. Training only.
    pub magnitude_relative_floor: Option<f64>,
    /// μ of the log-ratio speed term added to `L_mag`:
    /// `μ·mean (ln((‖V̂‖ + c)/(‖V*‖ + c)))²` with `c` = [`Self::magnitude_log_offset`]. It is
    /// symmetric in over- and under-estimation (a speed twice too high costs what half costs) and
    /// bounded by the offset where `‖V*‖ → 0`, so near the goal it asks the speed to fall with the
    /// remaining distance without pulling the whole field slow. 0 (the paper) leaves it out.
    /// Training only.
    pub magnitude_log_weight: f64,
    /// The offset `c` of the log-ratio speed term (normalized units; default 0.02).
    pub magnitude_log_offset: f64,
    /// Query self-attention in every decoder layer (the paper's ablation; off by default, as in
    /// the paper): the queries of one pass attend to each other before the cross-attention, so a
    /// query's output depends on the others (inference decodes them in fixed groups of
    /// [`QueryDecoder::INFERENCE_CHUNK`]).
    pub query_self_attention: bool,
}

impl Default for CoflConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl CoflConfig {
    /// The paper configuration: d = 768, L = 4, L̃ = 2, 12 heads, FFN 3072, SigLIP 2 B/16 tokens.
    pub fn paper() -> Self {
        Self {
            hidden_size: 768,
            num_fusion_layers: 4,
            num_decoder_layers: 2,
            num_attention_heads: 12,
            intermediate_size: 3072,
            vision_hidden_size: 768,
            text_hidden_size: 768,
            num_fourier_features: 384,
            fourier_scale: 10.0,
            magnitude_hidden_sizes: vec![384],
            direction_hidden_sizes: vec![384],
            hidden_act: Activation::Relu,
            head_act: Activation::Relu,
            layer_norm_eps: 1e-5,
            eps: 1e-6,
            loss_lambda: 1.0,
            magnitude_relative_floor: None,
            magnitude_log_weight: 0.0,
            magnitude_log_offset: 0.02,
            query_self_attention: false,
        }
    }

    /// A small configuration of the same architecture that trains on a CPU: d = 64, L = 2,
    /// L̃ = 1, 4 heads, 64-dimensional encoder tokens (see [`TinyEncoderConfig`]).
    pub fn tiny() -> Self {
        Self {
            hidden_size: 64,
            num_fusion_layers: 2,
            num_decoder_layers: 1,
            num_attention_heads: 4,
            intermediate_size: 256,
            vision_hidden_size: 64,
            text_hidden_size: 64,
            num_fourier_features: 32,
            fourier_scale: 3.0,
            magnitude_hidden_sizes: vec![32],
            direction_hidden_sizes: vec![32],
            hidden_act: Activation::Gelu,
            head_act: Activation::Gelu,
            layer_norm_eps: 1e-5,
            eps: 1e-6,
            loss_lambda: 1.0,
            magnitude_relative_floor: None,
            magnitude_log_weight: 0.0,
            magnitude_log_offset: 0.02,
            query_self_attention: false,
        }
    }

    /// Checks that the sizes are consistent.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("hidden_size", self.hidden_size),
            ("num_attention_heads", self.num_attention_heads),
            ("intermediate_size", self.intermediate_size),
            ("vision_hidden_size", self.vision_hidden_size),
            ("text_hidden_size", self.text_hidden_size),
            ("num_fourier_features", self.num_fourier_features),
        ];
        for (name, v) in positive {
            if v == 0 || v > MAX_WIDTH {
                candle_core::bail!("{name} = {v} must be in [1, {MAX_WIDTH}]");
            }
        }
        for (name, v) in [
            ("num_fusion_layers", self.num_fusion_layers),
            ("num_decoder_layers", self.num_decoder_layers),
        ] {
            if v > MAX_LAYERS {
                candle_core::bail!("{name} = {v} must be at most {MAX_LAYERS}");
            }
        }
        for (name, sizes) in [
            ("magnitude_hidden_sizes", &self.magnitude_hidden_sizes),
            ("direction_hidden_sizes", &self.direction_hidden_sizes),
        ] {
            if sizes.len() > MAX_LAYERS || sizes.iter().any(|&s| s == 0 || s > MAX_WIDTH) {
                candle_core::bail!(
                    "{name} = {sizes:?}: at most {MAX_LAYERS} sizes, each in [1, {MAX_WIDTH}]"
                );
            }
        }
        if self.hidden_size % self.num_attention_heads != 0 {
            candle_core::bail!(
                "CoflConfig.hidden_size {} is not divisible by num_attention_heads {}",
                self.hidden_size,
                self.num_attention_heads
            );
        }
        if !(self.eps > 0.0 && self.layer_norm_eps > 0.0) {
            candle_core::bail!("CoflConfig.eps and layer_norm_eps must be positive");
        }
        if !(self.fourier_scale.is_finite() && self.loss_lambda.is_finite()) {
            candle_core::bail!("CoflConfig.fourier_scale and loss_lambda must be finite");
        }
        if !(self.magnitude_log_weight.is_finite()
            && (0.0..=100.0).contains(&self.magnitude_log_weight))
        {
            candle_core::bail!(
                "CoflConfig.magnitude_log_weight {}: expected a number in [0, 100]",
                self.magnitude_log_weight
            );
        }
        if !(self.magnitude_log_offset.is_finite()
            && self.magnitude_log_offset > 0.0
            && self.magnitude_log_offset <= 10.0)
        {
            candle_core::bail!(
                "CoflConfig.magnitude_log_offset {}: expected a number in (0, 10]",
                self.magnitude_log_offset
            );
        }
        Ok(())
    }
}

/// One fusion layer 𝒟: post-norm self-attention over the visual tokens (non-causal),
/// cross-attention to the text tokens, FFN. Keys `self_attn`, `norm1`, `cross_attn`, `norm2`,
/// `ffn`, `norm3`.
#[derive(Debug, Clone)]
struct FusionLayer {
    self_attn: Attention,
    norm1: LayerNorm,
    cross_attn: Attention,
    norm2: LayerNorm,
    ffn: FeedForward,
    norm3: LayerNorm,
}

impl FusionLayer {
    fn new(cfg: &CoflConfig, vb: VarBuilder) -> Result<Self> {
        let (d, h, eps) = (cfg.hidden_size, cfg.num_attention_heads, cfg.layer_norm_eps);
        Ok(Self {
            self_attn: Attention::new_self(d, h, vb.pp("self_attn"))?,
            norm1: LayerNorm::new(d, eps, vb.pp("norm1"))?,
            cross_attn: Attention::new(d, h, vb.pp("cross_attn"))?,
            norm2: LayerNorm::new(d, eps, vb.pp("norm2"))?,
            ffn: FeedForward::new(d, cfg.intermediate_size, cfg.hidden_act, vb.pp("ffn"))?,
            norm3: LayerNorm::new(d, eps, vb.pp("norm3"))?,
        })
    }

    /// The same layer with its frozen weights as panels (see [`FusionStack::new`]).
    fn into_panels(self) -> Result<Self> {
        Ok(Self {
            self_attn: self.self_attn.into_panels()?,
            cross_attn: self.cross_attn.into_panels()?,
            ffn: self.ffn.into_panels()?,
            ..self
        })
    }

    fn param_count(&self) -> usize {
        self.self_attn.param_count()
            + self.cross_attn.param_count()
            + self.ffn.param_count()
            + self.norm1.param_count()
            + self.norm2.param_count()
            + self.norm3.param_count()
    }

    /// h: (B, Nv, d), text: (B, Nc, d), bias: optional (B, 1, 1, Nc) → (B, Nv, d)
    fn forward(&self, h: &Tensor, text: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        let h = self
            .norm1
            .forward(&self.self_attn.self_residual(h, None)?)?;
        let h = self
            .norm2
            .forward(&self.cross_attn.forward_residual(&h, text, bias)?)?;
        self.norm3.forward(&self.ffn.forward_residual(&h)?)
    }
}

/// The vision–language fusion stack (paper eqs. 3–6): projections of Z_v and Z_c to d with
/// LayerNorm, then L fusion layers. Keys `vision_proj`, `text_proj`, `layers.{l}`.
#[derive(Debug, Clone)]
pub struct FusionStack {
    vision_proj: LinearNorm,
    text_proj: LinearNorm,
    layers: Vec<FusionLayer>,
}

impl FusionStack {
    /// Builds the stack; `vb` is its key prefix (`fusion` inside [`CoflModel`]).
    ///
    /// Frozen CPU weights are stored as the fused kernel's column panels: the stack runs once per
    /// image and instruction on a few hundred tokens, so each forward pass reads every weight
    /// (156 MB in the paper configuration) from memory, and contiguous panels stream faster than
    /// a strided matrix. (The query decoder, with thousands of rows per GEMM, keeps the strided
    /// layout, measured faster there.)
    pub fn new(cfg: &CoflConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let (d, eps) = (cfg.hidden_size, cfg.layer_norm_eps);
        let vision_proj = LinearNorm::new(cfg.vision_hidden_size, d, eps, vb.pp("vision_proj"))?;
        let text_proj = LinearNorm::new(cfg.text_hidden_size, d, eps, vb.pp("text_proj"))?;
        Ok(Self {
            vision_proj: vision_proj.into_panels()?,
            text_proj: text_proj.into_panels()?,
            layers: (0..cfg.num_fusion_layers)
                .map(|l| FusionLayer::new(cfg, vb.pp(format!("layers.{l}")))?.into_panels())
                .collect::<Result<Vec<_>>>()?,
        })
    }

    /// Number of trainable scalars.
    pub fn param_count(&self) -> usize {
        self.vision_proj.param_count()
            + self.text_proj.param_count()
            + self
                .layers
                .iter()
                .map(FusionLayer::param_count)
                .sum::<usize>()
    }

    /// The context C.
    ///
    /// vision: (B, Nv, Dv) visual tokens Z_v; text: (B, Nt, Dt) text tokens; pooled: (B, Dt) pooled
    /// text embedding, prepended to the text tokens as the global token; text_mask: optional
    /// (B, Nt), 1 for real tokens and 0 for padding (the global token is always attended)
    /// → C: (B, Nv, d).
    pub fn forward(
        &self,
        vision: &Tensor,
        text: &Tensor,
        pooled: &Tensor,
        text_mask: Option<&Tensor>,
    ) -> Result<Tensor> {
        let (b, _, _) = vision.dims3()?;
        let (bt, nt, _) = text.dims3()?;
        let (bp, _) = pooled.dims2()?;
        if bt != b || bp != b {
            candle_core::bail!("batch sizes differ: vision {b}, text {bt}, pooled {bp}");
        }
        let zc = Tensor::cat(&[&pooled.unsqueeze(1)?, text], 1)?;
        let bias = match text_mask {
            None => None,
            Some(mask) => {
                let (bm, nm) = mask.dims2()?;
                if (bm, nm) != (b, nt) {
                    candle_core::bail!("text mask is ({bm}, {nm}), expected ({b}, {nt})");
                }
                let ones = Tensor::ones((b, 1), DType::F64, mask.device())?;
                let full = Tensor::cat(&[&ones, &mask.to_dtype(DType::F64)?], 1)?;
                Some(layers::key_padding_bias(&full, vision.dtype())?)
            }
        };
        let run = || -> Result<Tensor> {
            let zc = self.text_proj.forward(&zc)?;
            let mut h = self.vision_proj.forward(vision)?;
            for layer in &self.layers {
                h = layer.forward(&h, &zc, bias.as_ref())?;
            }
            Ok(h)
        };
        if vision.device().is_cpu() && !vision.track_op() && !zc.track_op() {
            fused::on_pool(run)
        } else {
            run()
        }
    }
}

/// One query-decoder layer 𝒟̃: post-norm cross-attention from the queries to C, then FFN; no
/// query self-attention unless [`CoflConfig::query_self_attention`] adds it first (keys
/// `self_attn`, `norm0`). Keys `cross_attn`, `norm1`, `ffn`, `norm2`.
#[derive(Debug, Clone)]
struct QueryLayer {
    self_attn: Option<(Attention, LayerNorm)>,
    cross_attn: Attention,
    norm1: LayerNorm,
    ffn: FeedForward,
    norm2: LayerNorm,
}

impl QueryLayer {
    fn new(cfg: &CoflConfig, vb: VarBuilder) -> Result<Self> {
        let (d, h, eps) = (cfg.hidden_size, cfg.num_attention_heads, cfg.layer_norm_eps);
        let self_attn = if cfg.query_self_attention {
            Some((
                Attention::new_self(d, h, vb.pp("self_attn"))?,
                LayerNorm::new(d, eps, vb.pp("norm0"))?,
            ))
        } else {
            None
        };
        Ok(Self {
            self_attn,
            cross_attn: Attention::new(d, h, vb.pp("cross_attn"))?,
            norm1: LayerNorm::new(d, eps, vb.pp("norm1"))?,
            ffn: FeedForward::new(d, cfg.intermediate_size, cfg.hidden_act, vb.pp("ffn"))?,
            norm2: LayerNorm::new(d, eps, vb.pp("norm2"))?,
        })
    }

    fn param_count(&self) -> usize {
        self.self_attn
            .as_ref()
            .map_or(0, |(a, n)| a.param_count() + n.param_count())
            + self.cross_attn.param_count()
            + self.ffn.param_count()
            + self.norm1.param_count()
            + self.norm2.param_count()
    }

    /// q: (B, Q, d), kv: this layer's projected keys and values of the context → (B, Q, d)
    fn forward(&self, q: &Tensor, kv: &KeysValues) -> Result<Tensor> {
        let q = match &self.self_attn {
            Some((attn, norm)) => norm.forward(&attn.self_residual(q, None)?)?,
            None => q.clone(),
        };
        let q = self
            .norm1
            .forward(&self.cross_attn.attend(&q, kv, None, Some(&q))?)?;
        self.norm2.forward(&self.ffn.forward_residual(&q)?)
    }
}

/// A context C with the keys and values of every decoder layer projected once, so that many
/// query batches against the same context skip those projections.
#[derive(Debug, Clone)]
pub struct PreparedContext {
    context: Tensor,
    keys_values: Vec<KeysValues>,
    /// A map (B, H, W, d) sampled bilinearly at every query and added to its embedding (the tiny
    /// preset's pixel-aligned features), when the model has one.
    pixels: Option<Tensor>,
}

impl PreparedContext {
    /// The context C: (B, Nv, d).
    pub fn context(&self) -> &Tensor {
        &self.context
    }
}

/// The decoder's outputs at Q query points.
#[derive(Debug, Clone)]
pub struct FlowOutput {
    /// M = Softplus(MLP_mag(H̃)): (B, Q, 1), positive.
    pub magnitude: Tensor,
    /// D = MLP_dir(H̃) / (‖MLP_dir(H̃)‖ + ε): (B, Q, 2), unit length up to ε.
    pub direction: Tensor,
    /// V = M ⊙ D: (B, Q, 2), in normalized workspace units.
    pub velocity: Tensor,
}

/// The coordinate-query decoder and its heads (paper eqs. 7–11): Gaussian Fourier features →
/// Linear → LayerNorm → L̃ query layers → magnitude and direction heads. Keys `fourier.b`
/// (buffer), `query_proj`, `layers.{l}`, `magnitude_head`, `direction_head`.
#[derive(Debug, Clone)]
pub struct QueryDecoder {
    fourier: Tensor,
    query_proj: LinearNorm,
    layers: Vec<QueryLayer>,
    magnitude_head: Mlp,
    direction_head: Mlp,
    eps: f64,
    hidden_size: usize,
    self_attention: bool,
}

impl QueryDecoder {
    /// Builds the decoder; `vb` is its key prefix (`decoder` inside [`CoflModel`]).
    ///
    /// The Fourier matrix is read from `fourier.b` when present, otherwise drawn from
    /// `N(0, σ²)` by the builder (deterministic with [`seeded_var_builder`]); it is detached
    /// from the graph, so no optimizer changes it.
    pub fn new(cfg: &CoflConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let d = cfg.hidden_size;
        let f = cfg.num_fourier_features;
        let fourier = vb
            .pp("fourier")
            .get_with_hints(
                (2, f),
                "b",
                Init::Randn {
                    mean: 0.0,
                    stdev: cfg.fourier_scale,
                },
            )?
            .detach();
        Ok(Self {
            fourier,
            query_proj: LinearNorm::new(2 * f, d, cfg.layer_norm_eps, vb.pp("query_proj"))?,
            layers: (0..cfg.num_decoder_layers)
                .map(|l| QueryLayer::new(cfg, vb.pp(format!("layers.{l}"))))
                .collect::<Result<Vec<_>>>()?,
            magnitude_head: Mlp::new(
                d,
                &cfg.magnitude_hidden_sizes,
                1,
                cfg.head_act,
                vb.pp("magnitude_head"),
            )?,
            direction_head: Mlp::new(
                d,
                &cfg.direction_hidden_sizes,
                2,
                cfg.head_act,
                vb.pp("direction_head"),
            )?,
            eps: cfg.eps,
            hidden_size: d,
            self_attention: cfg.query_self_attention,
        })
    }

    /// Number of trainable scalars (the Fourier matrix is a buffer and not counted).
    pub fn param_count(&self) -> usize {
        self.query_proj.param_count()
            + self
                .layers
                .iter()
                .map(QueryLayer::param_count)
                .sum::<usize>()
            + self.magnitude_head.param_count()
            + self.direction_head.param_count()
    }

    /// The fixed Fourier frequency matrix B: (2, F).
    pub fn fourier_matrix(&self) -> &Tensor {
        &self.fourier
    }

    /// Gaussian Fourier features. points: (B, Q, 2) normalized (x, y) → (B, Q, 2F)
    /// `[cos 2πxB, sin 2πxB]`.
    pub fn fourier_features(&self, points: &Tensor) -> Result<Tensor> {
        let (b, q, two) = points.dims3()?;
        if two != 2 {
            candle_core::bail!("query points must be (B, Q, 2), got {:?}", points.shape());
        }
        let f = self.fourier.dim(1)?;
        let fourier = self.fourier.to_dtype(points.dtype())?;
        let proj = (points.reshape((b * q, 2))?.matmul(&fourier)? * std::f64::consts::TAU)?
            .reshape((b, q, f))?;
        Tensor::cat(&[&proj.cos()?, &proj.sin()?], D::Minus1)
    }

    /// Projects the keys and values of every decoder layer. context: (B, Nv, d).
    pub fn prepare(&self, context: &Tensor) -> Result<PreparedContext> {
        self.prepare_with_pixels(context, None)
    }

    /// [`Self::prepare`] with a pixel-aligned feature map (B, H, W, d) that every query samples
    /// bilinearly at its position and adds to its embedding.
    pub fn prepare_with_pixels(
        &self,
        context: &Tensor,
        pixels: Option<&Tensor>,
    ) -> Result<PreparedContext> {
        let (b, _, d) = context.dims3()?;
        let expected = self.hidden_size;
        if d != expected {
            candle_core::bail!("context width {d}, expected {expected}");
        }
        if let Some(p) = pixels {
            let (bp, _, _, dp) = p.dims4()?;
            if bp != b || dp != expected {
                candle_core::bail!(
                    "pixel map {:?} does not match a context of batch {b}, width {expected}",
                    p.shape()
                );
            }
        }
        Ok(PreparedContext {
            pixels: pixels.cloned(),
            context: context.clone(),
            keys_values: self
                .layers
                .iter()
                .map(|l| l.cross_attn.keys_values(context))
                .collect::<Result<Vec<_>>>()?,
        })
    }

    /// points: (B, Q, 2) normalized query coordinates, context: (B, Nv, d) → [`FlowOutput`] at
    /// the Q points.
    pub fn forward(&self, points: &Tensor, context: &Tensor) -> Result<FlowOutput> {
        self.forward_prepared(points, &self.prepare(context)?)
    }

    /// Queries per pass in inference: without query self-attention queries are independent and
    /// larger grids are decoded in chunks of at most this many (with it, in groups of exactly
    /// this many, whatever the thread count, each group attending within itself). That bounds the
    /// FFN's `Q × 4d` activations (12 MB instead of 123 MB for the paper head on a 100×100 grid)
    /// at the same speed (measured within 2 % on one thread).
    pub const INFERENCE_CHUNK: usize = 1024;

    /// The smallest chunk that is split off to run on another thread.
    const MIN_PARALLEL_CHUNK: usize = 256;

    /// [`Self::forward`] against a [`PreparedContext`] (same values, fewer operations).
    ///
    /// In inference on the CPU (nothing tracks gradients) the queries are decoded in chunks, and
    /// the chunks run in parallel on rayon's pool, each on one thread: every operation of the
    /// decoder is then parallel, not only the matrix products.
    pub fn forward_prepared(
        &self,
        points: &Tensor,
        prepared: &PreparedContext,
    ) -> Result<FlowOutput> {
        let (b, q, _) = points.dims3()?;
        let (bc, _, _) = prepared.context.dims3()?;
        if b != bc {
            candle_core::bail!("batch sizes differ: points {b}, context {bc}");
        }
        if points.track_op() || prepared.context.track_op() {
            return self.forward_chunk(points, prepared);
        }
        let threads = if points.device().is_cpu() {
            candle_core::utils::get_num_threads().min(rayon::current_num_threads())
        } else {
            1
        };
        let chunk = if self.self_attention {
            Self::INFERENCE_CHUNK
        } else {
            q.div_ceil(threads.max(1))
                .clamp(Self::MIN_PARALLEL_CHUNK, Self::INFERENCE_CHUNK)
        };
        if q <= chunk {
            return self.forward_chunk(points, prepared);
        }
        let starts: Vec<usize> = (0..q).step_by(chunk).collect();
        let decode = |&start: &usize| -> Result<FlowOutput> {
            let n = chunk.min(q - start);
            fused::serial(|| self.forward_chunk(&points.narrow(1, start, n)?, prepared))
        };
        let parts = if threads > 1 {
            use rayon::prelude::*;
            starts.par_iter().map(decode).collect::<Result<Vec<_>>>()?
        } else {
            starts.iter().map(decode).collect::<Result<Vec<_>>>()?
        };
        let cat = |f: fn(&FlowOutput) -> &Tensor| -> Result<Tensor> {
            Tensor::cat(&parts.iter().map(f).collect::<Vec<_>>(), 1)
        };
        Ok(FlowOutput {
            magnitude: cat(|o| &o.magnitude)?,
            direction: cat(|o| &o.direction)?,
            velocity: cat(|o| &o.velocity)?,
        })
    }

    fn forward_chunk(&self, points: &Tensor, prepared: &PreparedContext) -> Result<FlowOutput> {
        let mut h = self.query_proj.forward(&self.fourier_features(points)?)?;
        if let Some(p) = &prepared.pixels {
            h = (h + pixel::bilinear_sample(p, points)?)?;
        }
        for (layer, kv) in self.layers.iter().zip(&prepared.keys_values) {
            h = layer.forward(&h, kv)?;
        }
        let magnitude = softplus(&self.magnitude_head.forward(&h)?)?;
        let raw = self.direction_head.forward(&h)?;
        let norm = raw.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?;
        let direction = raw.broadcast_div(&(norm + self.eps)?)?;
        let velocity = direction.broadcast_mul(&magnitude)?;
        Ok(FlowOutput {
            magnitude,
            direction,
            velocity,
        })
    }
}

/// Numerically stable `Softplus(x) = ln(1 + eˣ) = max(x, 0) + ln(1 + e^{-|x|})`.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

/// The training loss and its parts (scalars, on the graph).
#[derive(Debug, Clone)]
pub struct FlowLoss {
    /// L = L_dir + λ·L_mag.
    pub total: Tensor,
    /// L_dir = mean(1 − v·v* / (‖v‖‖v*‖ + ε)) (paper eq. 13).
    pub direction: Tensor,
    /// L_mag = mean((‖v‖ − ‖v*‖)²) (paper eq. 14), plus the terms of [`SpeedLoss`].
    pub magnitude: Tensor,
}

/// The speed term of the loss: the paper's squared error, optionally relative
/// ([`CoflConfig::magnitude_relative_floor`]), plus an optional log-ratio term
/// ([`CoflConfig::magnitude_log_weight`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SpeedLoss {
    /// `Some(c)`: the squared error of each query is divided by `(‖V*‖ + c)²`.
    pub relative_floor: Option<f64>,
    /// μ of `μ·mean (ln((‖V̂‖ + c)/(‖V*‖ + c)))²` (0: left out).
    pub log_weight: f64,
    /// `c` of the log-ratio term.
    pub log_offset: f64,
}

/// The paper's loss (eqs. 12–14), averaged over the batch and the queries.
///
/// pred: (B, Q, 2) predicted velocities v, target: (B, Q, 2) supervision v* (same dtype).
pub fn flow_loss(pred: &Tensor, target: &Tensor, lambda: f64, eps: f64) -> Result<FlowLoss> {
    flow_loss_with(pred, target, lambda, eps, SpeedLoss::default())
}

/// [`flow_loss`] with the speed term `speed` (see [`SpeedLoss`]).
pub fn flow_loss_with(
    pred: &Tensor,
    target: &Tensor,
    lambda: f64,
    eps: f64,
    speed: SpeedLoss,
) -> Result<FlowLoss> {
    if pred.dims() != target.dims() {
        candle_core::bail!(
            "prediction {:?} and target {:?} differ in shape",
            pred.shape(),
            target.shape()
        );
    }
    let target = target.to_dtype(pred.dtype())?;
    let dot = (pred * &target)?.sum(D::Minus1)?;
    let norm_pred = pred.sqr()?.sum(D::Minus1)?.sqrt()?;
    let norm_target = target.sqr()?.sum(D::Minus1)?.sqrt()?;
    let cos = (dot / ((&norm_pred * &norm_target)? + eps)?)?;
    let direction = cos.affine(-1.0, 1.0)?.mean_all()?;
    let error = (&norm_pred - &norm_target)?;
    let mut magnitude = match speed.relative_floor {
        None => error.sqr()?.mean_all()?,
        Some(c) => (error / (&norm_target + c)?)?.sqr()?.mean_all()?,
    };
    if speed.log_weight > 0.0 {
        let c = speed.log_offset;
        let ratio = ((norm_pred + c)?.log()? - (norm_target + c)?.log()?)?;
        magnitude = (magnitude + (ratio.sqr()?.mean_all()? * speed.log_weight)?)?;
    }
    let total = (&direction + (&magnitude * lambda)?)?;
    Ok(FlowLoss {
        total,
        direction,
        magnitude,
    })
}

/// The CoFL network after the encoders: the fusion stack (keys `fusion.*`) and the query decoder
/// with its heads (keys `decoder.*`).
#[derive(Debug, Clone)]
pub struct CoflModel {
    config: CoflConfig,
    fusion: FusionStack,
    decoder: QueryDecoder,
}

impl CoflModel {
    /// Builds the model with weights from `vb` (a [`seeded_var_builder`] to train from scratch, or
    /// a safetensors builder to load a checkpoint).
    pub fn new(cfg: &CoflConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            config: cfg.clone(),
            fusion: FusionStack::new(cfg, vb.pp("fusion"))?,
            decoder: QueryDecoder::new(cfg, vb.pp("decoder"))?,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &CoflConfig {
        &self.config
    }

    /// The fusion stack.
    pub fn fusion(&self) -> &FusionStack {
        &self.fusion
    }

    /// The query decoder and heads.
    pub fn decoder(&self) -> &QueryDecoder {
        &self.decoder
    }

    /// The context C; see [`FusionStack::forward`] for the shapes.
    pub fn context(
        &self,
        vision: &Tensor,
        text: &Tensor,
        pooled: &Tensor,
        text_mask: Option<&Tensor>,
    ) -> Result<Tensor> {
        self.fusion.forward(vision, text, pooled, text_mask)
    }

    /// Decodes Q points against a context. points: (B, Q, 2), context: (B, Nv, d).
    pub fn decode(&self, points: &Tensor, context: &Tensor) -> Result<FlowOutput> {
        self.decoder.forward(points, context)
    }

    /// Encoder tokens and query points to velocities: [`Self::context`] then [`Self::decode`].
    pub fn forward(
        &self,
        vision: &Tensor,
        text: &Tensor,
        pooled: &Tensor,
        text_mask: Option<&Tensor>,
        points: &Tensor,
    ) -> Result<FlowOutput> {
        let context = self.context(vision, text, pooled, text_mask)?;
        self.decode(points, &context)
    }

    /// [`flow_loss_with`] with this configuration's λ, ε and magnitude term.
    pub fn loss(&self, pred: &Tensor, target: &Tensor) -> Result<FlowLoss> {
        flow_loss_with(
            pred,
            target,
            self.config.loss_lambda,
            self.config.eps,
            SpeedLoss {
                relative_floor: self.config.magnitude_relative_floor,
                log_weight: self.config.magnitude_log_weight,
                log_offset: self.config.magnitude_log_offset,
            },
        )
    }

    /// Trainable scalars of the fusion stack (projections + L layers).
    pub fn fusion_param_count(&self) -> usize {
        self.fusion.param_count()
    }

    /// Trainable scalars of the head: query projection, L̃ decoder layers, magnitude and direction
    /// MLPs (the paper's "Head param").
    pub fn head_param_count(&self) -> usize {
        self.decoder.param_count()
    }

    /// A few lines naming the configuration and the parameter counts.
    pub fn summary(&self) -> String {
        let c = &self.config;
        let fusion = self.fusion_param_count();
        let head = self.head_param_count();
        format!(
            "CoFL d={} L={} L̃={} heads={} ffn={} Dv={} Dt={} F={} σ={}\n\
             fusion stack: {:>12} parameters ({:.2} M)\n\
             head:         {:>12} parameters ({:.2} M)\n\
             total:        {:>12} parameters ({:.2} M)",
            c.hidden_size,
            c.num_fusion_layers,
            c.num_decoder_layers,
            c.num_attention_heads,
            c.intermediate_size,
            c.vision_hidden_size,
            c.text_hidden_size,
            c.num_fourier_features,
            c.fourier_scale,
            fusion,
            fusion as f64 / 1e6,
            head,
            head as f64 / 1e6,
            fusion + head,
            (fusion + head) as f64 / 1e6,
        )
    }

    /// A [`cofl_rollout::FlowField`] over one sample's context C: (1, Nv, d) or (Nv, d).
    pub fn context_field(&self, context: &Tensor) -> Result<ContextField> {
        ContextField::new(self.decoder.clone(), context)
    }
}
