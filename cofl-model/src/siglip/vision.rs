//! The SigLIP vision tower (`vision_model.*`): patch embedding, learned position embeddings,
//! encoder, `post_layernorm` and the attention-pooling head.

use candle_core::{D, DType, Device, Module, Result, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, LayerNorm, Linear, VarBuilder};

use super::config::SiglipVisionConfig;
use super::encoder::{EncoderShape, SiglipEncoder, SiglipMlp, multi_head_attention};

/// How learned position embeddings are resampled to a patch grid other than the native one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PosInterpolation {
    /// `F.interpolate(mode="bicubic", align_corners=False)` (cubic convolution with
    /// `A = -0.75`, no antialiasing): what Hugging Face's `interpolate_pos_encoding` does.
    #[default]
    Bicubic,
    /// `F.interpolate(mode="bilinear", align_corners=False)`, no antialiasing.
    Bilinear,
}

fn cubic_near(x: f64, a: f64) -> f64 {
    ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
}

fn cubic_far(x: f64, a: f64) -> f64 {
    ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a
}

/// The `[n_out, n_in]` matrix of 1-D resampling with PyTorch's `align_corners=False`
/// conventions (source index `(o + 0.5) * n_in / n_out - 0.5`, borders replicated), so that
/// the separable 2-D resampling is `M_h · X · M_wᵀ`.
fn interp_matrix(n_in: usize, n_out: usize, mode: PosInterpolation) -> Vec<f32> {
    let mut m = vec![0f64; n_out * n_in];
    let scale = n_in as f64 / n_out as f64;
    let last = n_in as i64 - 1;
    for o in 0..n_out {
        let real = (o as f64 + 0.5) * scale - 0.5;
        let row = &mut m[o * n_in..(o + 1) * n_in];
        match mode {
            PosInterpolation::Bilinear => {
                let src = real.max(0.0);
                let i0 = (src.floor() as i64).min(last);
                let i1 = (i0 + 1).min(last);
                let lambda = (src - i0 as f64).clamp(0.0, 1.0);
                row[i0 as usize] += 1.0 - lambda;
                row[i1 as usize] += lambda;
            }
            PosInterpolation::Bicubic => {
                const A: f64 = -0.75;
                let i = (real.floor() as i64).min(last);
                let t = (real - i as f64).clamp(0.0, 1.0);
                let coeffs = [
                    cubic_far(t + 1.0, A),
                    cubic_near(t, A),
                    cubic_near(1.0 - t, A),
                    cubic_far(2.0 - t, A),
                ];
                for (j, c) in coeffs.iter().enumerate() {
                    let idx = (i + j as i64 - 1).clamp(0, last);
                    row[idx as usize] += c;
                }
            }
        }
    }
    m.into_iter().map(|v| v as f32).collect()
}

/// Resamples learned position embeddings `[g*g, dim]` (a square `g×g` grid in row-major order)
/// to a `new_h × new_w` grid as Hugging Face's `SiglipVisionEmbeddings.interpolate_pos_encoding`
/// (bicubic, `align_corners=False`); returns `[new_h*new_w, dim]`. At the native grid the
/// embeddings are returned unchanged.
pub fn interpolate_pos_embedding(weight: &Tensor, new_h: usize, new_w: usize) -> Result<Tensor> {
    interpolate_pos_embedding_with(weight, new_h, new_w, PosInterpolation::Bicubic)
}

/// [`interpolate_pos_embedding`] with a chosen resampling `mode`.
pub fn interpolate_pos_embedding_with(
    weight: &Tensor,
    new_h: usize,
    new_w: usize,
    mode: PosInterpolation,
) -> Result<Tensor> {
    let (num_positions, dim) = weight.dims2()?;
    let side = (num_positions as f64).sqrt().round() as usize;
    if side * side != num_positions {
        candle_core::bail!("{num_positions} position embeddings do not form a square grid");
    }
    if new_h == 0 || new_w == 0 {
        candle_core::bail!("cannot interpolate position embeddings to a {new_h}×{new_w} grid");
    }
    if new_h == side && new_w == side {
        return Ok(weight.clone());
    }
    let device = weight.device();
    let dtype = weight.dtype();
    let wh = Tensor::from_vec(interp_matrix(side, new_h, mode), (new_h, side), device)?;
    let ww = Tensor::from_vec(interp_matrix(side, new_w, mode), (new_w, side), device)?;
    let grid = weight.to_dtype(DType::F32)?.reshape((side, side * dim))?;
    // Rows: [new_h, side*dim] → [new_h, side, dim].
    let rows = wh.matmul(&grid)?.reshape((new_h, side, dim))?;
    // Columns: [side, new_h*dim] → [new_w, new_h, dim] → [new_h, new_w, dim].
    let cols = rows
        .transpose(0, 1)?
        .contiguous()?
        .reshape((side, new_h * dim))?;
    let out = ww.matmul(&cols)?.reshape((new_w, new_h, dim))?;
    out.transpose(0, 1)?
        .contiguous()?
        .reshape((new_h * new_w, dim))?
        .to_dtype(dtype)
}

/// `embeddings`: `patch_embedding` (a convolution with stride = kernel = patch) plus
/// `position_embedding`.
#[derive(Debug, Clone)]
pub struct SiglipVisionEmbeddings {
    patch_embedding: Conv2d,
    position_embedding: Tensor,
    patch_size: usize,
    interpolation: PosInterpolation,
}

impl SiglipVisionEmbeddings {
    /// Loads the embeddings under `vb` (`vision_model.embeddings`).
    pub fn new(cfg: &SiglipVisionConfig, vb: VarBuilder) -> Result<Self> {
        let conv_cfg = Conv2dConfig {
            stride: cfg.patch_size,
            ..Default::default()
        };
        let patch_embedding = candle_nn::conv2d(
            cfg.num_channels,
            cfg.hidden_size,
            cfg.patch_size,
            conv_cfg,
            vb.pp("patch_embedding"),
        )?;
        let position_embedding = vb
            .pp("position_embedding")
            .get((cfg.num_patches(), cfg.hidden_size), "weight")?;
        Ok(Self {
            patch_embedding,
            position_embedding,
            patch_size: cfg.patch_size,
            interpolation: PosInterpolation::default(),
        })
    }

    /// The learned position embeddings `[num_patches, hidden]`.
    pub fn position_embedding(&self) -> &Tensor {
        &self.position_embedding
    }

    /// How position embeddings are resampled away from the native grid.
    pub fn pos_interpolation(&self) -> PosInterpolation {
        self.interpolation
    }

    /// Embeds `pixel_values` `[b, c, h, w]` into `[b, (h/p)*(w/p), hidden]`, interpolating the
    /// position embeddings when the patch grid differs from the native one.
    pub fn forward(&self, pixel_values: &Tensor) -> Result<Tensor> {
        let (_, _, h, w) = pixel_values.dims4()?;
        let dtype = self.position_embedding.dtype();
        let patches = self
            .patch_embedding
            .forward(&pixel_values.to_dtype(dtype)?)?;
        let patches = patches.flatten_from(2)?.transpose(1, 2)?;
        let pos = interpolate_pos_embedding_with(
            &self.position_embedding,
            h / self.patch_size,
            w / self.patch_size,
            self.interpolation,
        )?;
        patches.broadcast_add(&pos.unsqueeze(0)?)
    }
}

/// `head`: attention pooling of the patch tokens by a learned `probe`
/// (`nn.MultiheadAttention` with packed `in_proj_weight`), then `layernorm` and a residual `mlp`.
#[derive(Debug, Clone)]
pub struct SiglipAttentionPoolingHead {
    probe: Tensor,
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    out_proj: Linear,
    layernorm: LayerNorm,
    mlp: SiglipMlp,
    num_heads: usize,
}

impl SiglipAttentionPoolingHead {
    /// Loads the head under `vb` (`vision_model.head`).
    pub fn new(cfg: &SiglipVisionConfig, vb: VarBuilder) -> Result<Self> {
        let h = cfg.hidden_size;
        let probe = vb.get((1, 1, h), "probe")?;
        let att = vb.pp("attention");
        let in_w = att.get((3 * h, h), "in_proj_weight")?;
        let in_b = att.get(3 * h, "in_proj_bias")?;
        let part = |i: usize| -> Result<Linear> {
            Ok(Linear::new(
                in_w.narrow(0, i * h, h)?.contiguous()?,
                Some(in_b.narrow(0, i * h, h)?.contiguous()?),
            ))
        };
        Ok(Self {
            probe,
            q_proj: part(0)?,
            k_proj: part(1)?,
            v_proj: part(2)?,
            out_proj: candle_nn::linear(h, h, att.pp("out_proj"))?,
            layernorm: candle_nn::layer_norm(h, cfg.layer_norm_eps, vb.pp("layernorm"))?,
            mlp: SiglipMlp::new(h, cfg.intermediate_size, cfg.hidden_act, vb.pp("mlp"))?,
            num_heads: cfg.num_attention_heads,
        })
    }

    /// Pools `hidden` `[b, s, hidden]` into `[b, hidden]`.
    pub fn forward(&self, hidden: &Tensor) -> Result<Tensor> {
        let b = hidden.dim(0)?;
        let probe = self.probe.repeat((b, 1, 1))?;
        let q = self.q_proj.forward(&probe)?;
        let k = self.k_proj.forward(hidden)?;
        let v = self.v_proj.forward(hidden)?;
        let attended = multi_head_attention(&q, &k, &v, self.num_heads)?;
        let xs = self.out_proj.forward(&attended)?;
        let xs = (&xs + self.mlp.forward(&self.layernorm.forward(&xs)?)?)?;
        xs.squeeze(1)
    }
}

/// What the vision tower returns.
#[derive(Debug, Clone)]
pub struct SiglipVisionOutput {
    /// `[b, num_patches, hidden]` after `post_layernorm`.
    pub last_hidden_state: Tensor,
    /// `[b, hidden]` from the attention-pooling head; `None` when `vision_use_head` is false.
    pub pooler_output: Option<Tensor>,
}

/// `vision_model`: the SigLIP vision transformer.
#[derive(Debug, Clone)]
pub struct SiglipVisionModel {
    embeddings: SiglipVisionEmbeddings,
    encoder: SiglipEncoder,
    post_layernorm: LayerNorm,
    head: Option<SiglipAttentionPoolingHead>,
    config: SiglipVisionConfig,
}

impl SiglipVisionModel {
    /// Loads the tower under `vb` (pass `vb.pp("vision_model")` for a full `SiglipModel`).
    pub fn new(cfg: &SiglipVisionConfig, vb: VarBuilder) -> Result<Self> {
        let shape = EncoderShape {
            hidden_size: cfg.hidden_size,
            intermediate_size: cfg.intermediate_size,
            num_layers: cfg.num_hidden_layers,
            num_heads: cfg.num_attention_heads,
            act: cfg.hidden_act,
            eps: cfg.layer_norm_eps,
        };
        let head = if cfg.vision_use_head {
            Some(SiglipAttentionPoolingHead::new(cfg, vb.pp("head"))?)
        } else {
            None
        };
        Ok(Self {
            embeddings: SiglipVisionEmbeddings::new(cfg, vb.pp("embeddings"))?,
            encoder: SiglipEncoder::new(&shape, vb.pp("encoder"))?,
            post_layernorm: candle_nn::layer_norm(
                cfg.hidden_size,
                cfg.layer_norm_eps,
                vb.pp("post_layernorm"),
            )?,
            head,
            config: cfg.clone(),
        })
    }

    /// The configuration the tower was built from.
    pub fn config(&self) -> &SiglipVisionConfig {
        &self.config
    }

    /// The embedding layer (patches and positions).
    pub fn embeddings(&self) -> &SiglipVisionEmbeddings {
        &self.embeddings
    }

    /// Chooses how position embeddings are resampled for images whose patch grid differs from
    /// the native one (default: bicubic, as Hugging Face).
    pub fn with_pos_interpolation(mut self, mode: PosInterpolation) -> Self {
        self.embeddings.interpolation = mode;
        self
    }

    /// The device holding the weights.
    pub fn device(&self) -> &Device {
        self.embeddings.position_embedding.device()
    }

    /// Runs the tower on normalised `pixel_values` `[b, c, h, w]` (any size that the patch
    /// divides; position embeddings are interpolated away from the native size).
    pub fn forward(&self, pixel_values: &Tensor) -> Result<SiglipVisionOutput> {
        let xs = self.embeddings.forward(pixel_values)?;
        let xs = self.encoder.forward(&xs)?;
        let last_hidden_state = self.post_layernorm.forward(&xs)?;
        let pooler_output = match &self.head {
            Some(head) => Some(head.forward(&last_hidden_state)?),
            None => None,
        };
        Ok(SiglipVisionOutput {
            last_hidden_state,
            pooler_output,
        })
    }
}

/// L2-normalises the last dimension (as `SiglipModel` does before the logits).
pub(crate) fn l2_normalize(xs: &Tensor) -> Result<Tensor> {
    let norm = xs.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?;
    xs.broadcast_div(&norm)
}
