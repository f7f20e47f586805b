//! Inference with host types only: a trained tiny model, or the paper configuration (SigLIP 2
//! towers + CoFL head), turns one (image, instruction) into a [`ContextField`] that answers any
//! number of batched point queries — the `FlowField` that cofl-rollout integrates.
//!
//! Callers outside this crate never see a Candle type: images are `[3, S, S]` normalised pixels
//! (`(x/255 − 0.5)/0.5`), instructions are token ids and a mask.

use std::path::Path;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::VarMap;

use crate::cofl::{CoflConfig, CoflModel, ContextField, TinyCofl, TinyEncoderConfig};
use crate::cofl::{frozen_var_builder, seeded_var_builder};
use crate::siglip::{SiglipConfig, SiglipModel, preprocess_image};

/// Runs `f` on a worker of rayon's global pool (the caller waits once). Inference calls made
/// from outside the pool — a trajectory's context and all its field queries — are fastest
/// inside one such call: Candle's CPU ops then hand no work between threads (see the
/// predictors' and [`ContextField`]'s own use of it, which is free inside).
pub fn on_pool<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    crate::nn::fused::on_pool(f)
}

/// One (image, instruction) in host memory.
#[derive(Debug, Clone, Copy)]
pub struct HostInput<'a> {
    /// Image side `S` (square).
    pub size: usize,
    /// `[3, S, S]` normalised pixels.
    pub pixels: &'a [f32],
    /// `[Nt]` token ids.
    pub ids: &'a [u32],
    /// `[Nt]` attention mask (1 = token); empty for "all tokens".
    pub mask: &'a [f32],
}

impl HostInput<'_> {
    fn tensors(&self, dev: &Device) -> Result<(Tensor, Tensor, Option<Tensor>)> {
        if self.pixels.len() != 3 * self.size * self.size {
            candle_core::bail!(
                "{} pixels for a 3x{}x{} image",
                self.pixels.len(),
                self.size,
                self.size
            );
        }
        let img = Tensor::from_slice(self.pixels, (1, 3, self.size, self.size), dev)?;
        let ids = Tensor::from_slice(self.ids, (1, self.ids.len()), dev)?;
        let mask = if self.mask.is_empty() {
            None
        } else {
            Some(Tensor::from_slice(self.mask, (1, self.mask.len()), dev)?)
        };
        Ok((img, ids, mask))
    }

    /// The same input without its trailing padding (mask 0). The tiny text encoder and the
    /// fusion stack mask padded keys and pool over real tokens only, so for them this changes
    /// nothing but the work (up to floating-point summation order). An input that is all
    /// padding is kept as it is.
    fn without_trailing_padding(&self) -> Self {
        let last = self.mask.iter().rposition(|&m| m != 0.0);
        let (Some(last), true) = (last, self.mask.len() == self.ids.len()) else {
            return *self;
        };
        let n = last + 1;
        Self {
            ids: &self.ids[..n],
            mask: &self.mask[..n],
            ..*self
        }
    }
}

/// A model that maps one (image, instruction) to a flow field.
pub trait Predictor {
    /// The context for `input`, as a field over `[0, 1]²`.
    fn field(&self, input: &HostInput<'_>) -> Result<ContextField>;
    /// Image side the model expects.
    fn image_size(&self) -> usize;
    /// Parameters of the CoFL head (fusion stack + query decoder + heads), the paper's Table I
    /// "head parameters" column.
    fn head_param_count(&self) -> usize;
    /// All parameters, encoders included.
    fn param_count(&self) -> usize;
}

/// A trained tiny model (CNN image encoder, small text encoder, CoFL head).
pub struct TinyPredictor {
    _varmap: VarMap,
    model: TinyCofl,
    image_size: usize,
    device: Device,
}

impl TinyPredictor {
    /// Loads `weights` (a `model.safetensors` written by the tiny trainer) for the given
    /// configuration; every tensor of the model must be present with its shape.
    pub fn load(
        weights: &Path,
        cfg: &CoflConfig,
        enc: &TinyEncoderConfig,
        image_size: usize,
    ) -> Result<Self> {
        Self::build(cfg, enc, image_size, 0, Some(weights))
    }

    /// Freshly initialised weights from `seed` (for latency measurements and tests).
    pub fn random(
        cfg: &CoflConfig,
        enc: &TinyEncoderConfig,
        image_size: usize,
        seed: u64,
    ) -> Result<Self> {
        Self::build(cfg, enc, image_size, seed, None)
    }

    /// Variables from `seed`, overwritten from `weights` when given; the network is then built
    /// over frozen copies (inference only: no autograd graph, fused kernels).
    fn build(
        cfg: &CoflConfig,
        enc: &TinyEncoderConfig,
        image_size: usize,
        seed: u64,
        weights: Option<&Path>,
    ) -> Result<Self> {
        cfg.validate()?;
        let device = Device::Cpu;
        let mut varmap = VarMap::new();
        TinyCofl::new(
            cfg,
            enc,
            seeded_var_builder(&varmap, seed, DType::F32, &device),
        )?;
        if let Some(w) = weights {
            varmap.load(w)?;
        }
        let model = TinyCofl::new(cfg, enc, frozen_var_builder(&varmap, DType::F32, &device)?)?;
        Ok(Self {
            _varmap: varmap,
            model,
            image_size,
            device,
        })
    }

    /// The network.
    pub fn model(&self) -> &TinyCofl {
        &self.model
    }

    /// The dense goal distribution of `input` over the stride-4 cells (row-major, sums to 1) and
    /// the grid side, for a model with a pixel path (its goal grounder's, when it has one);
    /// `None` without a pixel path.
    pub fn goal_distribution(&self, input: &HostInput<'_>) -> Result<Option<(Vec<f32>, usize)>> {
        Ok(self.goal_outputs(input)?.map(|g| (g.probs, g.side)))
    }

    /// [`Self::goal_distribution`] with the target mask the grounder read, where the model has
    /// one ([`TinyCofl::dense_goal_outputs`]).
    pub fn goal_outputs(&self, input: &HostInput<'_>) -> Result<Option<GoalOutputs>> {
        let (img, ids, mask) = input.without_trailing_padding().tensors(&self.device)?;
        let out = on_pool(|| self.model.dense_goal_outputs(&img, &ids, mask.as_ref()))?;
        let Some((logits, target)) = out else {
            return Ok(None);
        };
        let cells = logits.dim(1)?;
        let side = (cells as f64).sqrt().round() as usize;
        if side * side != cells {
            candle_core::bail!("{cells} goal cells are not a square grid");
        }
        let p = candle_nn::ops::softmax(&logits, candle_core::D::Minus1)?;
        let (target, category, semantic) = match target {
            Some(t) => {
                let mask = t.mask.flatten_all()?.to_vec1::<f32>()?;
                let words = candle_nn::ops::softmax(&t.category_logits, candle_core::D::Minus1)?;
                let classes = t.cells.dim(candle_core::D::Minus1)?;
                let semantic = t.cells.flatten_all()?.to_vec1::<f32>()?;
                (
                    (mask.len() == cells).then_some(mask),
                    Some(words.flatten_all()?.to_vec1::<f32>()?),
                    (semantic.len() == cells * classes).then_some((semantic, classes)),
                )
            }
            None => (None, None, None),
        };
        Ok(Some(GoalOutputs {
            probs: p.flatten_all()?.to_vec1::<f32>()?,
            side,
            target,
            category,
            semantic,
        }))
    }
}

/// What [`TinyPredictor::goal_outputs`] returns for one input.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalOutputs {
    /// The goal distribution over the stride-4 cells (row-major, sums to 1).
    pub probs: Vec<f32>,
    /// Cells per side.
    pub side: usize,
    /// The target mask over the same cells (values in [0, 1]), for a model with one.
    pub target: Option<Vec<f32>>,
    /// The instruction's category distribution over the semantic classes (sums to 1), for a
    /// model with the target mask.
    pub category: Option<Vec<f32>>,
    /// The semantic head's class distribution of every cell (row-major cells × classes, each
    /// row sums to 1) and the number of classes, for a model with the target mask.
    pub semantic: Option<(Vec<f32>, usize)>,
}

impl Predictor for TinyPredictor {
    fn field(&self, input: &HostInput<'_>) -> Result<ContextField> {
        let (img, ids, mask) = input.without_trailing_padding().tensors(&self.device)?;
        on_pool(|| {
            let encoded = self.model.encode(&img, &ids, mask.as_ref())?;
            self.model.context_field(&encoded)
        })
    }

    fn image_size(&self) -> usize {
        self.image_size
    }

    fn head_param_count(&self) -> usize {
        self.model.model().fusion_param_count() + self.model.model().head_param_count()
    }

    fn param_count(&self) -> usize {
        self.model.param_count()
    }
}

/// The paper's configuration: SigLIP 2 towers (frozen encoders) and the CoFL head
/// ([`CoflConfig::paper`], d = 768).
pub struct PaperPredictor {
    /// Scalars in the variables the predictor was built from (the variables themselves are
    /// dropped: the frozen model holds its own, transposed, copies of the linear weights).
    param_count: usize,
    siglip: SiglipModel,
    head: CoflModel,
    device: Device,
}

impl PaperPredictor {
    /// SigLIP 2 base/16 at 224 and the paper head, all with freshly initialised weights from
    /// `seed`: the right shapes and cost for latency measurements without a download.
    pub fn random(seed: u64) -> Result<Self> {
        Self::random_with(
            &SiglipConfig::siglip2_base_patch16_224(),
            &CoflConfig::paper(),
            seed,
        )
    }

    /// [`Self::random`] for any tower and head configuration (the head's vision and text widths
    /// must match the towers').
    pub fn random_with(siglip: &SiglipConfig, head: &CoflConfig, seed: u64) -> Result<Self> {
        head.validate()?;
        let device = Device::Cpu;
        let varmap = VarMap::new();
        let vb = seeded_var_builder(&varmap, seed, DType::F32, &device);
        SiglipModel::new(siglip, vb.pp("siglip"))?;
        CoflModel::new(head, vb.pp("head"))?;
        let vb = frozen_var_builder(&varmap, DType::F32, &device)?;
        Ok(Self {
            siglip: SiglipModel::new(siglip, vb.pp("siglip"))?,
            head: CoflModel::new(head, vb.pp("head"))?,
            param_count: var_count(&varmap),
            device,
        })
    }

    /// Pretrained towers from a loaded [`SiglipModel`] and a freshly initialised head.
    pub fn with_towers(siglip: SiglipModel, head: &CoflConfig, seed: u64) -> Result<Self> {
        Self::head_from(siglip, head, seed, None)
    }

    /// Pretrained towers from a loaded [`SiglipModel`] and a trained head (`model.safetensors` of
    /// [`crate::paper_trainer::HeadTrainer`]).
    pub fn load(siglip: SiglipModel, head: &CoflConfig, weights: &Path) -> Result<Self> {
        Self::head_from(siglip, head, 0, Some(weights))
    }

    /// The head's variables from `seed`, overwritten from `weights` when given, then frozen.
    fn head_from(
        siglip: SiglipModel,
        head: &CoflConfig,
        seed: u64,
        weights: Option<&Path>,
    ) -> Result<Self> {
        head.validate()?;
        let device = Device::Cpu;
        let mut varmap = VarMap::new();
        CoflModel::new(head, seeded_var_builder(&varmap, seed, DType::F32, &device))?;
        if let Some(w) = weights {
            varmap.load(w)?;
        }
        let head = CoflModel::new(head, frozen_var_builder(&varmap, DType::F32, &device)?)?;
        Ok(Self {
            param_count: var_count(&varmap),
            siglip,
            head,
            device,
        })
    }

    /// [`Self::load`] with the towers read from a Hugging Face SigLIP directory or hub id (its
    /// `tokenizer.json` included; see [`SiglipModel::open`]).
    pub fn from_dirs(siglip_dir: &Path, head: &CoflConfig, weights: &Path) -> Result<Self> {
        let towers = SiglipModel::open(siglip_dir, &Device::Cpu)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        Self::load(towers, head, weights)
    }

    /// Text length the towers expect (instructions are padded to it).
    pub fn text_len(&self) -> usize {
        self.siglip.config().text_config.max_position_embeddings
    }
}

impl PaperPredictor {
    /// The field of an RGB image and an instruction: SigLIP preprocessing and the checkpoint's
    /// tokenizer (padded to the model's length), then [`Predictor::field`].
    pub fn field_for(&self, img: &image::RgbImage, text: &str) -> Result<ContextField> {
        let size = self.image_size();
        let px = preprocess_image(
            &image::DynamicImage::ImageRgb8(img.clone()),
            size,
            &self.device,
        )?;
        let tok = self.siglip.tokenizer().ok_or_else(|| {
            candle_core::Error::Msg("the SigLIP checkpoint has no tokenizer.json".into())
        })?;
        let ids = tok
            .encode_batch(&[text], &self.device)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        self.field_tensors(&px, &ids)
    }

    fn field_tensors(&self, img: &Tensor, ids: &Tensor) -> Result<ContextField> {
        let v = self.siglip.forward_vision(img)?;
        let t = self.siglip.forward_text(ids)?;
        // SigLIP 2 pads to a fixed length and attends to every position (no mask).
        let c = self.head.context(
            &v.last_hidden_state,
            &t.last_hidden_state,
            &t.pooler_output,
            None,
        )?;
        self.head.context_field(&c)
    }
}

impl Predictor for PaperPredictor {
    fn field(&self, input: &HostInput<'_>) -> Result<ContextField> {
        let (img, ids, _) = input.tensors(&self.device)?;
        self.field_tensors(&img, &ids)
    }

    fn image_size(&self) -> usize {
        self.siglip.config().vision_config.image_size
    }

    fn head_param_count(&self) -> usize {
        self.head.fusion_param_count() + self.head.head_param_count()
    }

    fn param_count(&self) -> usize {
        self.param_count
    }
}

/// Scalars in every variable of `varmap`.
fn var_count(varmap: &VarMap) -> usize {
    varmap.all_vars().iter().map(|v| v.elem_count()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use cofl_rollout::FlowField;

    #[test]
    fn tiny_predictor_round_trips_weights_and_answers_queries() -> Result<()> {
        let (cfg, enc) = (CoflConfig::tiny(), TinyEncoderConfig::tiny());
        let a = TinyPredictor::random(&cfg, &enc, 64, 3)?;
        let dir = std::env::temp_dir().join(format!("cofl-predictor-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let w = dir.join("model.safetensors");
        a._varmap.save(&w)?;
        let b = TinyPredictor::load(&w, &cfg, &enc, 64)?;
        let pixels: Vec<f32> = (0..3 * 64 * 64)
            .map(|i| ((i % 17) as f32 / 8.0) - 1.0)
            .collect();
        let ids = [3u32, 5, 7, 1];
        let input = HostInput {
            size: 64,
            pixels: &pixels,
            ids: &ids,
            mask: &[1.0, 1.0, 1.0, 1.0],
        };
        let pts = [[0.1, 0.2], [0.5, 0.5], [0.9, 0.7]];
        let (mut va, mut vb) = ([[0.0; 2]; 3], [[0.0; 2]; 3]);
        a.field(&input)?.query(&pts, &mut va).unwrap();
        b.field(&input)?.query(&pts, &mut vb).unwrap();
        assert_eq!(va, vb);
        assert!(va.iter().flatten().all(|v| v.is_finite()));
        assert!(a.head_param_count() < a.param_count());
        let c = TinyPredictor::random(&cfg, &enc, 64, 4)?;
        let mut vc = [[0.0; 2]; 3];
        c.field(&input)?.query(&pts, &mut vc).unwrap();
        assert_ne!(va, vc, "a different seed gives different weights");
        std::fs::remove_dir_all(&dir).ok();
        Ok(())
    }

    /// Trailing padding is dropped before the tiny encoders run: the field and the goal
    /// distribution are those of the padded input (the padded keys are masked out).
    #[test]
    fn trailing_padding_changes_nothing() -> Result<()> {
        let cfg = CoflConfig::tiny();
        let enc = TinyEncoderConfig {
            pixel_channels: 8,
            ..TinyEncoderConfig::tiny()
        };
        let p = TinyPredictor::random(&cfg, &enc, 64, 6)?;
        let pixels: Vec<f32> = (0..3 * 64 * 64)
            .map(|i| ((i % 13) as f32 / 6.0) - 1.0)
            .collect();
        let ids = [4u32, 9, 2, 0, 0, 0, 0, 0];
        let mask = [1.0f32, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let padded = HostInput {
            size: 64,
            pixels: &pixels,
            ids: &ids,
            mask: &mask,
        };
        let trimmed = padded.without_trailing_padding();
        assert_eq!((trimmed.ids, trimmed.mask), (&ids[..3], &mask[..3]));
        // The reference: the model on the padded tensors, as training runs it.
        let (img, t_ids, t_mask) = padded.tensors(&p.device)?;
        let full = p.model.encode(&img, &t_ids, t_mask.as_ref())?;
        let mut reference = p.model.context_field(&full)?;
        let pts = [[0.1, 0.2], [0.5, 0.5], [0.9, 0.7], [0.3, 0.95]];
        let (mut want, mut got) = ([[0.0; 2]; 4], [[0.0; 2]; 4]);
        reference.query(&pts, &mut want).unwrap();
        p.field(&padded)?.query(&pts, &mut got).unwrap();
        for (w, g) in want.iter().flatten().zip(got.iter().flatten()) {
            assert!((w - g).abs() <= 1e-5 * (1.0 + w.abs()), "{w} vs {g}");
        }
        let want_goal = candle_nn::ops::softmax(
            &full.pixel.as_ref().unwrap().goal_logits,
            candle_core::D::Minus1,
        )?
        .flatten_all()?
        .to_vec1::<f32>()?;
        let (got_goal, side) = p.goal_distribution(&padded)?.unwrap();
        assert_eq!((got_goal.len(), side), (want_goal.len(), 16));
        for (w, g) in want_goal.iter().zip(&got_goal) {
            assert!((w - g).abs() <= 1e-6, "{w} vs {g}");
        }
        // All padding (an empty instruction) is kept whole.
        let none = HostInput {
            mask: &[0.0; 8],
            ..padded
        };
        assert_eq!(none.without_trailing_padding().ids.len(), 8);
        Ok(())
    }

    #[test]
    fn bad_pixel_count_is_an_error() -> Result<()> {
        let p = TinyPredictor::random(&CoflConfig::tiny(), &TinyEncoderConfig::tiny(), 64, 0)?;
        let input = HostInput {
            size: 64,
            pixels: &[0.0; 10],
            ids: &[1],
            mask: &[],
        };
        assert!(p.field(&input).is_err());
        Ok(())
    }
}

#[cfg(test)]
mod batch_independence {
    use super::*;
    use cofl_rollout::FlowField;

    /// Queries are independent: a point's velocity does not depend on which other points share
    /// its batch (no query self-attention), up to floating-point summation order.
    #[test]
    fn velocities_do_not_depend_on_the_batch() -> Result<()> {
        let p = TinyPredictor::random(&CoflConfig::tiny(), &TinyEncoderConfig::tiny(), 64, 5)?;
        let pixels: Vec<f32> = (0..3 * 64 * 64)
            .map(|i| ((i % 23) as f32 / 11.0) - 1.0)
            .collect();
        let input = HostInput {
            size: 64,
            pixels: &pixels,
            ids: &[4, 9, 2],
            mask: &[],
        };
        let pts: Vec<[f64; 2]> = (0..300)
            .map(|i| [(i % 17) as f64 / 16.0, (i % 13) as f64 / 12.0])
            .collect();
        let mut f = p.field(&input)?;
        let mut all = vec![[0.0; 2]; pts.len()];
        f.query(&pts, &mut all).unwrap();
        let mut worst = 0.0f64;
        for (i, q) in pts.iter().enumerate().step_by(7) {
            let mut one = [[0.0; 2]];
            f.query(std::slice::from_ref(q), &mut one).unwrap();
            for c in 0..2 {
                worst = worst.max((one[0][c] - all[i][c]).abs());
            }
        }
        assert!(worst < 1e-5, "batch-dependent velocities: {worst}");
        Ok(())
    }
}
