//! The tiny preset, trainable end to end on a CPU: its encoder configuration, a one- or two-layer
//! transformer over token ids with a masked-mean pooled embedding, and [`TinyCofl`], which joins
//! them, the CNN image encoder (`tiny_cnn.rs`) and the optional pixel path, target mask,
//! goal grounder and segmenter to the CoFL head.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Embedding, Init, VarBuilder};
use serde::{Deserialize, Serialize};

use super::ground::GoalGrounder;
use super::pixel::{PixelHead, PixelOutput};
use super::segment::Segmenter;
use super::target::{TargetMask, TargetOutput};
use super::tiny_cnn::TinyCnnEncoder;
use super::{Activation, CoflConfig, CoflModel, ContextField, FlowOutput};
use crate::nn::layers::{EncoderLayer, LayerNorm, key_padding_bias};

/// Hyper-parameters of the tiny image and text encoders. Their token widths are the
/// `vision_hidden_size` and `text_hidden_size` of the [`CoflConfig`] they feed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TinyEncoderConfig {
    /// Channels of the CNN before the last convolution: a 4×4 stride-4 stem to `cnn_channels[0]`,
    /// then one 3×3 stride-2 convolution per further entry and a last 3×3 stride-2 convolution to
    /// `vision_hidden_size` (total stride 4·2^len).
    pub cnn_channels: Vec<usize>,
    /// Residual 3×3 stride-1 convolutions after each strided one (`x + act(conv(x))`, keys
    /// `blocks.{i}.{j}`); 0 (the default) gives the plain strided CNN. Their weights start at a
    /// tenth of the plain convolutions' scale, so a block starts near the identity and a warm start
    /// from a model without blocks keeps the features it loads.
    pub cnn_blocks: usize,
    /// The feature map is average-pooled (adaptively) to `grid_size × grid_size` tokens.
    pub grid_size: usize,
    /// Size of the token-id vocabulary.
    pub vocab_size: usize,
    /// Longest accepted instruction, in tokens (size of the learned position table).
    pub max_text_len: usize,
    /// Transformer layers of the text encoder.
    pub num_text_layers: usize,
    /// Attention heads of the text encoder.
    pub num_text_heads: usize,
    /// FFN size of the text encoder.
    pub text_intermediate_size: usize,
    /// Non-linearity of the CNN and the text FFN.
    pub hidden_act: Activation,
    /// ε of the LayerNorms.
    pub layer_norm_eps: f64,
    /// An auxiliary linear head on the context tokens (key `goal_head`) giving one goal logit per
    /// token, for a goal-localisation loss during training; inference does not use it.
    pub goal_head: bool,
    /// FiLM of the pooled instruction embedding on the output of every CNN stage but the last
    /// (keys `film.{i}`, zero-initialised), so the instruction modulates what the encoder looks
    /// for. Off by default (the shipped checkpoint has none).
    pub film: bool,
    /// BatchNorm after every activated convolution of the CNN (keys `image_encoder.bn.{i}`, the
    /// affine weight and bias trained, the running statistics folded in during training and used
    /// at inference; [`TinyCnnEncoder::set_batch_stats`]), as in the normalised encoder of the
    /// navigation study's reference recipe. Off by default (the shipped checkpoints have none).
    pub batch_norm: bool,
    /// Channels of the stride-4 pixel path (keys `pixel.*`, see [`super::pixel`]): a dense map
    /// from the stem features and the fused context with a dense goal head, sampled bilinearly at
    /// every query. 0 (the default) = off.
    pub pixel_channels: usize,
    /// Classes of the pixel path's dense semantic head (key `pixel.semantic`, needs
    /// `pixel_channels > 0`): one logit per class per stride-4 cell, trained with a cross-entropy
    /// against the view's semantic label there, so the encoder learns what each category looks
    /// like from every pixel of the view. Training only; 0 (the default) = off.
    pub semantic_classes: usize,
    /// The target mask (keys `target.*`, see [`super::target`]; needs `semantic_classes > 0`):
    /// the instruction predicts the target's category, its product with the semantic head marks
    /// the target's cells, and that mask is added to the context tokens and the query map
    /// (zero-initialised). Off by default.
    pub target_mask: bool,
    /// Channels of the goal grounder (keys `ground.*`, see [`super::ground`]; needs the target
    /// mask): a small FiLM-modulated convolutional network over the mask, the pixel features and
    /// the mask's directional shares whose logits replace the pixel path's dense goal logits. 0
    /// (the default) = off.
    pub goal_grounder: usize,
    /// Stages of the segmenter (keys `segment.*`, see [`super::segment`]; needs the semantic head):
    /// a feature pyramid of its own whose logits replace the pixel path's semantic logits, so the
    /// semantic map the target mask reads comes from a receptive field spanning the view. Empty
    /// (the default) = off; otherwise 2 to 8 stages, the second at stride 4.
    pub segmenter_channels: Vec<usize>,
    /// With a segmenter: the model's view is this many times the resolution of the rest of the
    /// model, which reads it average-pooled by this factor, while the segmenter reads it whole
    /// and pools its stride-4 features by the same factor, so its cells lie on the same grid
    /// (1, the default: one resolution for all). A grounder with `segmenter_scale = 2` and
    /// `image_size = 256` recognises objects at twice the 128² of its other paths.
    pub segmenter_scale: usize,
    /// With `segmenter_scale = k > 1`: the segmenter pixel-unshuffles the view into 3k² channels
    /// at the base resolution instead of reading it whole and pooling ([`Segmenter::unshuffled`]):
    /// the full-resolution detail for the cost of a wider first convolution. A scale-1 grounder
    /// warm-starts it exactly (`segment.down.0.weight` expanded, [`super::segment::expand_stem_weight`]).
    pub segmenter_unshuffle: bool,
}

impl Default for TinyEncoderConfig {
    fn default() -> Self {
        Self::tiny()
    }
}

impl TinyEncoderConfig {
    /// Checks every size against the limits (widths and counts up to
    /// [`super::MAX_WIDTH`] / [`super::MAX_LAYERS`], a vocabulary of at most 1 000 000 tokens, at
    /// most 4 096 text positions, a token grid of at most 64²), before any weight is allocated.
    pub fn validate(&self) -> Result<()> {
        use super::{MAX_LAYERS, MAX_WIDTH};
        let within = |name: &str, v: usize, lo: usize, hi: usize| -> Result<()> {
            if v < lo || v > hi {
                candle_core::bail!("{name} = {v} must be in [{lo}, {hi}]");
            }
            Ok(())
        };
        if self.cnn_channels.is_empty()
            || self.cnn_channels.len() > 8
            || self.cnn_channels.iter().any(|&c| c == 0 || c > MAX_WIDTH)
        {
            candle_core::bail!(
                "cnn_channels = {:?}: 1 to 8 stages, each of 1 to {MAX_WIDTH} channels",
                self.cnn_channels
            );
        }
        within("cnn_blocks", self.cnn_blocks, 0, MAX_LAYERS)?;
        within("grid_size", self.grid_size, 1, 64)?;
        within("vocab_size", self.vocab_size, 2, 1_000_000)?;
        within("max_text_len", self.max_text_len, 1, 4096)?;
        within("num_text_layers", self.num_text_layers, 0, MAX_LAYERS)?;
        within("num_text_heads", self.num_text_heads, 1, MAX_WIDTH)?;
        within(
            "text_intermediate_size",
            self.text_intermediate_size,
            1,
            MAX_WIDTH,
        )?;
        within("pixel_channels", self.pixel_channels, 0, MAX_WIDTH)?;
        within("semantic_classes", self.semantic_classes, 0, 65_536)?;
        within("goal_grounder", self.goal_grounder, 0, MAX_WIDTH)?;
        if !self.segmenter_channels.is_empty() {
            if self.segmenter_channels.len() < 2
                || self.segmenter_channels.len() > 8
                || self
                    .segmenter_channels
                    .iter()
                    .any(|&c| c == 0 || c > MAX_WIDTH)
            {
                candle_core::bail!(
                    "segmenter_channels = {:?}: 2 to 8 stages, each of 1 to {MAX_WIDTH} channels",
                    self.segmenter_channels
                );
            }
            if self.semantic_classes == 0 || self.pixel_channels == 0 {
                candle_core::bail!(
                    "segmenter_channels needs the semantic head (pixel_channels > 0 and semantic_classes > 0)"
                );
            }
        }
        within(
            "segmenter_scale",
            self.segmenter_scale,
            1,
            super::segment::MAX_POOL,
        )?;
        if self.segmenter_unshuffle && self.segmenter_scale < 2 {
            candle_core::bail!("segmenter_unshuffle needs segmenter_scale of 2 or more");
        }
        if self.segmenter_scale > 1 && self.segmenter_channels.is_empty() {
            candle_core::bail!(
                "segmenter_scale = {} needs a segmenter (segmenter_channels)",
                self.segmenter_scale
            );
        }
        if !(self.layer_norm_eps.is_finite() && self.layer_norm_eps > 0.0) {
            candle_core::bail!("layer_norm_eps = {} must be positive", self.layer_norm_eps);
        }
        Ok(())
    }

    /// CNN 3 → 32 (stride 4) → 64 (stride 2) → D_v (stride 2), 8×8 tokens; 512-token vocabulary,
    /// 32 tokens, one text layer with 4 heads and FFN 256.
    pub fn tiny() -> Self {
        Self {
            cnn_channels: vec![32, 64],
            cnn_blocks: 0,
            grid_size: 8,
            vocab_size: 512,
            max_text_len: 32,
            num_text_layers: 1,
            num_text_heads: 4,
            text_intermediate_size: 256,
            hidden_act: Activation::Gelu,
            layer_norm_eps: 1e-5,
            goal_head: false,
            film: false,
            batch_norm: false,
            pixel_channels: 0,
            semantic_classes: 0,
            target_mask: false,
            goal_grounder: 0,
            segmenter_channels: Vec::new(),
            segmenter_scale: 1,
            segmenter_unshuffle: false,
        }
    }
}

/// A small transformer text encoder over token ids. Keys `token_embed`, `pos_embed`,
/// `embed_norm`, `layers.{l}`.
#[derive(Debug, Clone)]
pub struct TinyTextEncoder {
    token_embed: Embedding,
    pos_embed: Tensor,
    embed_norm: LayerNorm,
    layers: Vec<EncoderLayer>,
}

impl TinyTextEncoder {
    /// Builds the encoder with `dim`-wide tokens.
    pub fn new(cfg: &TinyEncoderConfig, dim: usize, vb: VarBuilder) -> Result<Self> {
        if cfg.vocab_size == 0 || cfg.max_text_len == 0 {
            candle_core::bail!("TinyEncoderConfig needs a vocabulary and a maximum length");
        }
        let emb_init = Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        };
        let table = vb.get_with_hints((cfg.vocab_size, dim), "token_embed", emb_init)?;
        let pos_embed = vb.get_with_hints((cfg.max_text_len, dim), "pos_embed", emb_init)?;
        Ok(Self {
            token_embed: Embedding::new(table, dim),
            pos_embed,
            embed_norm: LayerNorm::new(dim, cfg.layer_norm_eps, vb.pp("embed_norm"))?,
            layers: (0..cfg.num_text_layers)
                .map(|l| {
                    EncoderLayer::new(
                        dim,
                        cfg.num_text_heads,
                        cfg.text_intermediate_size,
                        cfg.hidden_act,
                        cfg.layer_norm_eps,
                        vb.pp(format!("layers.{l}")),
                    )
                })
                .collect::<Result<Vec<_>>>()?,
        })
    }

    /// Number of trainable scalars.
    pub fn param_count(&self) -> usize {
        self.token_embed.embeddings().elem_count()
            + self.pos_embed.elem_count()
            + self.embed_norm.param_count()
            + self
                .layers
                .iter()
                .map(EncoderLayer::param_count)
                .sum::<usize>()
    }

    /// ids: (B, Nt) u32 token ids, mask: optional (B, Nt), 1 for real tokens and 0 for padding →
    /// (tokens (B, Nt, D_t), pooled (B, D_t) = mean of the real tokens).
    pub fn forward(&self, ids: &Tensor, mask: Option<&Tensor>) -> Result<(Tensor, Tensor)> {
        let (b, nt) = ids.dims2()?;
        let max = self.pos_embed.dim(0)?;
        if nt == 0 || nt > max {
            candle_core::bail!("{nt} text tokens, expected 1 to {max}");
        }
        let x = self
            .token_embed
            .forward(ids)?
            .broadcast_add(&self.pos_embed.narrow(0, 0, nt)?)?;
        let mut x = self.embed_norm.forward(&x)?;
        let dtype = x.dtype();
        let bias = mask.map(|m| key_padding_bias(m, dtype)).transpose()?;
        for layer in &self.layers {
            x = layer.forward(&x, bias.as_ref())?;
        }
        let weights = match mask {
            Some(m) => m.to_dtype(dtype)?.reshape((b, nt, 1))?,
            None => Tensor::ones((b, nt, 1), dtype, x.device())?,
        };
        let count = weights.sum(1)?.clamp(1.0, f64::MAX)?; // (B, 1)
        let pooled = x.broadcast_mul(&weights)?.sum(1)?.broadcast_div(&count)?;
        Ok((x, pooled))
    }
}

/// The tiny CoFL trained end to end: [`TinyCnnEncoder`] (keys `image_encoder.*`, FiLM `film.*`)
/// and [`TinyTextEncoder`] (keys `text_encoder.*`) feeding a [`CoflModel`] (keys `fusion.*`,
/// `decoder.*`, as in the SigLIP-based model), with an optional stride-4 pixel path (`pixel.*`).
#[derive(Debug, Clone)]
pub struct TinyCofl {
    image_encoder: TinyCnnEncoder,
    text_encoder: TinyTextEncoder,
    model: CoflModel,
    goal_head: Option<crate::nn::layers::Dense>,
    pixel: Option<PixelHead>,
    target: Option<TargetMask>,
    ground: Option<GoalGrounder>,
    segment: Option<Segmenter>,
    encoder_config: TinyEncoderConfig,
}

/// What [`TinyCofl::encode`] computes for a batch.
#[derive(Debug, Clone)]
pub struct TinyEncoded {
    /// The context C (B, grid², d).
    pub context: Tensor,
    /// The pixel path's outputs, when the model has one (its query map includes the target
    /// mask's injection).
    pub pixel: Option<PixelOutput>,
    /// The target mask's outputs, when the model has one.
    pub target: Option<TargetOutput>,
}

impl TinyCofl {
    /// Builds the encoders and the model.
    pub fn new(cfg: &CoflConfig, encoders: &TinyEncoderConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        encoders.validate()?;
        let stem_channels = encoders.cnn_channels.first().copied().unwrap_or(0);
        Ok(Self {
            image_encoder: TinyCnnEncoder::new(
                encoders,
                cfg.vision_hidden_size,
                cfg.text_hidden_size,
                vb.pp("image_encoder"),
                vb.clone(),
            )?,
            text_encoder: TinyTextEncoder::new(
                encoders,
                cfg.text_hidden_size,
                vb.pp("text_encoder"),
            )?,
            goal_head: if encoders.goal_head {
                Some(crate::nn::layers::linear(
                    cfg.hidden_size,
                    1,
                    vb.pp("goal_head"),
                )?)
            } else {
                None
            },
            pixel: if encoders.pixel_channels > 0 {
                Some(PixelHead::new(
                    stem_channels,
                    cfg.hidden_size,
                    encoders.pixel_channels,
                    // With a segmenter, the semantic logits are the segmenter's.
                    if encoders.segmenter_channels.is_empty() {
                        encoders.semantic_classes
                    } else {
                        0
                    },
                    encoders.hidden_act,
                    vb.pp("pixel"),
                )?)
            } else {
                None
            },
            target: if encoders.target_mask {
                if encoders.pixel_channels == 0 {
                    candle_core::bail!("the target mask needs the pixel path (pixel_channels > 0)");
                }
                Some(TargetMask::new(
                    cfg.text_hidden_size,
                    encoders.semantic_classes,
                    cfg.hidden_size,
                    vb.pp("target"),
                )?)
            } else {
                None
            },
            ground: if encoders.goal_grounder > 0 {
                if !encoders.target_mask {
                    candle_core::bail!(
                        "the goal grounder needs the target mask (target_mask = true)"
                    );
                }
                Some(GoalGrounder::new(
                    encoders.pixel_channels,
                    encoders.goal_grounder,
                    cfg.text_hidden_size,
                    encoders.hidden_act,
                    vb.pp("ground"),
                )?)
            } else {
                None
            },
            segment: if encoders.segmenter_channels.is_empty() {
                None
            } else {
                let (ch, k, vb) = (
                    &encoders.segmenter_channels,
                    encoders.segmenter_scale,
                    vb.pp("segment"),
                );
                Some(if encoders.segmenter_unshuffle {
                    Segmenter::unshuffled(ch, encoders.semantic_classes, Activation::Relu, k, vb)?
                } else {
                    Segmenter::new(ch, encoders.semantic_classes, Activation::Relu, k, vb)?
                })
            },
            model: CoflModel::new(cfg, vb)?,
            encoder_config: encoders.clone(),
        })
    }

    /// Training (`on`) or inference statistics in the image encoder's BatchNorm layers
    /// ([`TinyCnnEncoder::set_batch_stats`]); a no-op without them.
    pub fn set_batch_stats(&self, on: bool) {
        self.image_encoder.set_batch_stats(on);
    }

    /// The image encoder.
    pub fn image_encoder(&self) -> &TinyCnnEncoder {
        &self.image_encoder
    }

    /// The text encoder.
    pub fn text_encoder(&self) -> &TinyTextEncoder {
        &self.text_encoder
    }

    /// The fusion stack and decoder.
    pub fn model(&self) -> &CoflModel {
        &self.model
    }

    /// The encoder configuration.
    pub fn encoder_config(&self) -> &TinyEncoderConfig {
        &self.encoder_config
    }

    /// Goal logits of the context tokens, (B, Nv), when the model has a goal head.
    pub fn goal_logits(&self, context: &Tensor) -> Result<Option<Tensor>> {
        self.goal_head
            .as_ref()
            .map(|h| h.forward(context)?.squeeze(candle_core::D::Minus1))
            .transpose()
    }

    /// Trainable scalars of both encoders, the fusion stack, the pixel path and the head.
    pub fn param_count(&self) -> usize {
        self.goal_head
            .as_ref()
            .map_or(0, crate::nn::layers::Dense::param_count)
            + self.pixel.as_ref().map_or(0, PixelHead::param_count)
            + self.target.as_ref().map_or(0, TargetMask::param_count)
            + self.ground.as_ref().map_or(0, GoalGrounder::param_count)
            + self.segment.as_ref().map_or(0, Segmenter::param_count)
            + self.image_encoder.param_count()
            + self.text_encoder.param_count()
            + self.model.fusion_param_count()
            + self.model.head_param_count()
    }

    /// images: (B, 3, H, W), ids: (B, Nt) u32, mask: optional (B, Nt) → context C (B, grid², d)
    /// and, with a pixel path, its dense map and goal logits.
    pub fn encode(
        &self,
        images: &Tensor,
        ids: &Tensor,
        mask: Option<&Tensor>,
    ) -> Result<TinyEncoded> {
        let (zc, pooled) = self.text_encoder.forward(ids, mask)?;
        let (zv, stem) = self
            .image_encoder
            .forward_stages(&self.base_view(images)?, Some(&pooled))?;
        let context = self.model.context(&zv, &zc, &pooled, mask)?;
        let mut pixel = self
            .pixel
            .as_ref()
            .map(|p| p.forward(&stem, &context))
            .transpose()?;
        if let Some(px) = pixel.as_mut() {
            self.segment_into(images, px)?;
        }
        let (context, target) = match (&self.target, pixel.as_mut()) {
            (Some(t), Some(px)) => {
                let Some(sem) = &px.semantic_logits else {
                    candle_core::bail!("the target mask needs the semantic head");
                };
                let out = t.forward(&pooled, sem)?;
                if let Some(g) = &self.ground {
                    px.goal_logits = g.forward(&px.features, &out.mask, &pooled)?;
                }
                let h4 = px.query_map.dim(1)?;
                let context = t.inject_tokens(&context, &out.mask, h4)?;
                px.query_map = t.inject_queries(&px.query_map, &out.mask)?;
                (context, Some(out))
            }
            _ => (context, None),
        };
        Ok(TinyEncoded {
            context,
            pixel,
            target,
        })
    }

    /// The dense goal logits (B, H4·W4) alone, `None` without a pixel path: what
    /// [`Self::encode`] gives as the pixel path's `goal_logits` (the goal grounder's, when the
    /// model has one), without the pixel path's query map and the target mask's injections
    /// into the context, which only the field needs (the grounded pipeline's first stage).
    pub fn dense_goal_logits(
        &self,
        images: &Tensor,
        ids: &Tensor,
        mask: Option<&Tensor>,
    ) -> Result<Option<Tensor>> {
        Ok(self.dense_goal_outputs(images, ids, mask)?.map(|(g, _)| g))
    }

    /// [`Self::dense_goal_logits`] and, for a model with the target mask, what the grounder read:
    /// the mask (B, H4·W4; `cofl::target`: the probability that a cell shows the instructed
    /// category) and the instruction's category logits — what splits a grounding miss into
    /// recognition (the mask missed the object: the segmenter, or the category head) and
    /// grounding proper (the mask found it, the grounder did not use it).
    pub fn dense_goal_outputs(
        &self,
        images: &Tensor,
        ids: &Tensor,
        mask: Option<&Tensor>,
    ) -> Result<Option<(Tensor, Option<TargetOutput>)>> {
        let Some(pixel) = &self.pixel else {
            return Ok(None);
        };
        let (zc, pooled) = self.text_encoder.forward(ids, mask)?;
        let (zv, stem) = self
            .image_encoder
            .forward_stages(&self.base_view(images)?, Some(&pooled))?;
        let context = self.model.context(&zv, &zc, &pooled, mask)?;
        let mut px = pixel.maps(&stem, &context)?;
        self.segment_into(images, &mut px)?;
        match (&self.target, &self.ground) {
            (Some(t), Some(g)) => {
                let Some(sem) = &px.semantic_logits else {
                    candle_core::bail!("the target mask needs the semantic head");
                };
                let out = t.forward(&pooled, sem)?;
                let logits = g.forward(&px.features, &out.mask, &pooled)?;
                Ok(Some((logits, Some(out))))
            }
            _ => Ok(Some((px.goal_logits, None))),
        }
    }

    /// Whether the model has a segmenter (`encoders.segmenter_channels`).
    pub fn has_segmenter(&self) -> bool {
        self.segment.is_some()
    }

    /// The segmenter's class logits (B, (S/4)², K) of `images` alone, without the rest of the
    /// model (`None`: the model has no segmenter). What a segmenter-only training step reads.
    pub fn segment_logits(&self, images: &Tensor) -> Result<Option<Tensor>> {
        self.segment.as_ref().map(|s| s.forward(images)).transpose()
    }

    /// The view the image encoder and the pixel path read: `images` average-pooled by
    /// `segmenter_scale` (the view itself at scale 1).
    fn base_view(&self, images: &Tensor) -> Result<Tensor> {
        match self.encoder_config.segmenter_scale {
            0 | 1 => Ok(images.clone()),
            k => images.avg_pool2d(k),
        }
    }

    /// With a segmenter, its logits replace the pixel path's semantic logits.
    fn segment_into(&self, images: &Tensor, px: &mut PixelOutput) -> Result<()> {
        if let Some(seg) = &self.segment {
            let logits = seg.forward(images)?;
            let (_, h4, w4, _) = px.features.dims4()?;
            if logits.dim(1)? != h4 * w4 {
                candle_core::bail!(
                    "the segmenter gives {} cells for a {h4}×{w4} pixel path",
                    logits.dim(1)?
                );
            }
            px.semantic_logits = Some(logits);
        }
        Ok(())
    }

    /// The context C (B, grid², d) alone (see [`Self::encode`]).
    pub fn context(&self, images: &Tensor, ids: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
        Ok(self.encode(images, ids, mask)?.context)
    }

    /// Decodes points (B, Q, 2) against what [`Self::encode`] computed.
    pub fn decode(&self, points: &Tensor, encoded: &TinyEncoded) -> Result<FlowOutput> {
        let prepared = self.model.decoder().prepare_with_pixels(
            &encoded.context,
            encoded.pixel.as_ref().map(|p| &p.query_map),
        )?;
        self.model.decoder().forward_prepared(points, &prepared)
    }

    /// [`Self::encode`] then the decoder at points: (B, Q, 2).
    pub fn forward(
        &self,
        images: &Tensor,
        ids: &Tensor,
        mask: Option<&Tensor>,
        points: &Tensor,
    ) -> Result<FlowOutput> {
        let encoded = self.encode(images, ids, mask)?;
        self.decode(points, &encoded)
    }

    /// A flow field over one sample's encoding (batch 1).
    pub fn context_field(&self, encoded: &TinyEncoded) -> Result<ContextField> {
        ContextField::with_pixels(
            self.model.decoder().clone(),
            &encoded.context,
            encoded.pixel.as_ref().map(|p| &p.query_map),
        )
    }

    /// Encoders and model summary.
    pub fn summary(&self) -> String {
        format!(
            "{}\nimage encoder: {:>11} parameters\ntext encoder:  {:>11} parameters\npixel path:    {:>11} parameters\nsegmenter:     {:>11} parameters\nall:          {:>12} parameters",
            self.model.summary(),
            self.image_encoder.param_count(),
            self.text_encoder.param_count(),
            self.pixel.as_ref().map_or(0, PixelHead::param_count),
            self.segment.as_ref().map_or(0, Segmenter::param_count),
            self.param_count()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    /// With a segmenter, the semantic logits (and so the target mask) are the segmenter's: the
    /// pixel path has no semantic head of its own, a semantic loss reaches the segmenter's weights,
    /// and a config written before the key existed still loads (the segmenter is off).
    #[test]
    fn the_segmenter_replaces_the_semantic_head() -> Result<()> {
        use candle_nn::VarMap;
        let dev = Device::Cpu;
        let cfg = CoflConfig::tiny();
        let enc = TinyEncoderConfig {
            pixel_channels: 8,
            semantic_classes: 5,
            target_mask: true,
            segmenter_channels: vec![4, 6, 8],
            ..TinyEncoderConfig::tiny()
        };
        let vm = VarMap::new();
        let model = TinyCofl::new(&cfg, &enc, crate::testing::var_builder(&vm, 14, DType::F32))?;
        let names: Vec<String> = vm.data().lock().unwrap().keys().cloned().collect();
        assert!(names.iter().any(|n| n.starts_with("segment.down.0")));
        assert!(!names.iter().any(|n| n.starts_with("pixel.semantic")));
        let images = crate::testing::randn(112, 0.0, 1.0, (2, 3, 32, 32), DType::F32)?;
        let ids = Tensor::new(&[[1u32, 2, 3], [4, 5, 6]], &dev)?;
        let encoded = model.encode(&images, &ids, None)?;
        let logits = encoded
            .pixel
            .and_then(|p| p.semantic_logits)
            .expect("semantic logits");
        assert_eq!(logits.dims(), &[2, 64, 5]);
        let grads = logits.sum_all()?.backward()?;
        let w = vm.data().lock().unwrap()["segment.down.0.weight"].clone();
        assert!(grads.get(w.as_tensor()).is_some());
        assert!(model.summary().contains("segmenter:"));
        // Refused without the semantic head; an old config has no segmenter.
        let bad = TinyEncoderConfig {
            semantic_classes: 0,
            target_mask: false,
            ..enc.clone()
        };
        assert!(bad.validate().is_err());
        let old: TinyEncoderConfig =
            serde_json::from_str(r#"{"pixel_channels": 8, "semantic_classes": 5}"#)
                .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        assert!(old.segmenter_channels.is_empty());
        Ok(())
    }

    /// The goal-only path gives the goal logits of the whole encoding: with the pixel head's
    /// goal, and with a segmenter, target mask and goal grounder.
    #[test]
    fn dense_goal_logits_are_those_of_the_encoding() -> Result<()> {
        use candle_nn::VarMap;
        let dev = Device::Cpu;
        let cfg = CoflConfig::tiny();
        let plain = TinyEncoderConfig {
            pixel_channels: 8,
            ..TinyEncoderConfig::tiny()
        };
        let grounded = TinyEncoderConfig {
            semantic_classes: 5,
            target_mask: true,
            goal_grounder: 4,
            segmenter_channels: vec![4, 6, 8],
            ..plain.clone()
        };
        // A segmenter that reads the view at twice the resolution of the other paths.
        let scaled = TinyEncoderConfig {
            segmenter_scale: 2,
            ..grounded.clone()
        };
        // The same, the segmenter unshuffling the view instead of pooling its features.
        let unshuffled = TinyEncoderConfig {
            segmenter_unshuffle: true,
            ..scaled.clone()
        };
        let small = crate::testing::randn(113, 0.0, 1.0, (2, 3, 32, 32), DType::F32)?;
        let large = crate::testing::randn(114, 0.0, 1.0, (2, 3, 64, 64), DType::F32)?;
        let ids = Tensor::new(&[[1u32, 2, 3], [4, 5, 0]], &dev)?;
        let mask = Tensor::new(&[[1f32, 1., 1.], [1., 1., 0.]], &dev)?;
        for (enc, images) in [
            (&plain, &small),
            (&grounded, &small),
            (&scaled, &large),
            (&unshuffled, &large),
        ] {
            let vm = VarMap::new();
            let model = TinyCofl::new(&cfg, enc, crate::testing::var_builder(&vm, 14, DType::F32))?;
            let want = model
                .encode(images, &ids, Some(&mask))?
                .pixel
                .expect("pixel path");
            let got = model
                .dense_goal_logits(images, &ids, Some(&mask))?
                .expect("goal logits");
            // Every configuration gives the 8 × 8 cells of its 32² pixel path.
            assert_eq!(got.dims(), &[2, 64]);
            let diff = (got - &want.goal_logits)?
                .abs()?
                .max_all()?
                .to_scalar::<f32>()?;
            assert!(diff <= 1e-6, "{diff}");
            // The target mask comes out with the logits where the model has one.
            let full = model.encode(images, &ids, Some(&mask))?;
            let (_, target) = model
                .dense_goal_outputs(images, &ids, Some(&mask))?
                .expect("goal outputs");
            match (target, full.target) {
                (Some(got), Some(want)) => {
                    let diff = (got.mask - &want.mask)?
                        .abs()?
                        .max_all()?
                        .to_scalar::<f32>()?;
                    assert!(diff <= 1e-6, "{diff}");
                    let diff = (got.category_logits - &want.category_logits)?
                        .abs()?
                        .max_all()?
                        .to_scalar::<f32>()?;
                    assert!(diff <= 1e-6, "{diff}");
                }
                (None, None) => assert!(!enc.target_mask),
                (got, want) => panic!("mask {:?} vs {:?}", got.is_some(), want.is_some()),
            }
        }
        let lone = TinyEncoderConfig {
            segmenter_scale: 2,
            ..plain.clone()
        };
        assert!(lone.validate().is_err(), "a scale needs a segmenter");
        let flat = TinyEncoderConfig {
            segmenter_unshuffle: true,
            ..grounded.clone()
        };
        assert!(flat.validate().is_err(), "unshuffling needs a scale");
        let vm = VarMap::new();
        let model = TinyCofl::new(
            &cfg,
            &TinyEncoderConfig::tiny(),
            crate::testing::var_builder(&vm, 14, DType::F32),
        )?;
        assert!(model.dense_goal_logits(&small, &ids, None)?.is_none());
        Ok(())
    }
}
