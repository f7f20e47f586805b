//! A trainer for the tiny preset that takes plain host batches, so callers (the `cofl train`
//! pipeline) need no Candle types: forward, loss, backward, AdamW step with clipping, validation
//! loss, and checkpoints (weights + config + tokenizer + optimiser state) that resume exactly.

use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Result, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use crate::cofl::pixel::{
    class_balance_weights, semantic_cross_entropy, semantic_nll, soft_cross_entropy, weighted_mean,
};
use crate::cofl::{CoflConfig, TinyCofl, TinyEncoderConfig, seeded_var_builder};
use crate::optim::{AdamW, AdamWConfig, weighted_sum};

/// One batch in host memory.
#[derive(Debug, Clone)]
pub struct HostBatch {
    /// Batch size `B`.
    pub batch: usize,
    /// Image side `S` (images are square).
    pub size: usize,
    /// `[B, 3, S, S]` normalised pixels (SigLIP's `(x/255 − 0.5)/0.5`).
    pub pixels: Vec<f32>,
    /// `[B, Nt]` token ids.
    pub ids: Vec<u32>,
    /// `[B, Nt]` attention mask (1 = token).
    pub mask: Vec<f32>,
    /// `Nt`.
    pub text_len: usize,
    /// `[B, Q, 2]` query points.
    pub queries: Vec<f32>,
    /// `[B, Q, 2]` target vectors.
    pub targets: Vec<f32>,
    /// `Q`.
    pub num_queries: usize,
    /// `[B, Nv]` share of the goal in each context token's cell (empty: no goal loss).
    pub goal_grid: Vec<f32>,
    /// Weight of the goal loss in the optimised total.
    pub goal_weight: f64,
    /// `[B, (S/4)²]` share of the goal in each stride-4 cell, for the pixel path's dense goal
    /// head (empty: no dense goal loss).
    pub dense_goal: Vec<f32>,
    /// Weight of the dense goal loss in the optimised total.
    pub dense_goal_weight: f64,
    /// `[B, (S/4)²]` semantic class of each stride-4 cell, for the pixel path's semantic head
    /// (empty: no semantic loss).
    pub semantic: Vec<u32>,
    /// Weight of the semantic loss in the optimised total.
    pub semantic_weight: f64,
    /// Class balance of the optimised semantic loss: each cell weighs `c_k^(−power)` by its
    /// class's count in the batch (`pixel::class_balance_weights`; 0: the plain cross-entropy).
    /// With gradient slices each slice counts its own cells. The reported `loss_semantic` is
    /// always the plain cross-entropy.
    pub semantic_balance: f64,
    /// `[B, K]` distribution of the target's semantic class (uniform over the label indices of
    /// its category), for the target mask's category head (empty: no target loss).
    pub target_class: Vec<f32>,
    /// Weight of the target-category loss in the optimised total.
    pub target_weight: f64,
}

/// `v`'s rows `lo..hi` of a `batch`-row array (empty stays empty).
fn rows<T: Clone>(v: &[T], batch: usize, lo: usize, hi: usize) -> Vec<T> {
    if v.is_empty() || batch == 0 {
        return Vec::new();
    }
    let per = v.len() / batch;
    v[lo * per..hi * per].to_vec()
}

impl HostBatch {
    /// Samples `lo..hi` (`lo < hi ≤ batch`) as a batch of their own, with the same weights.
    pub fn slice(&self, lo: usize, hi: usize) -> HostBatch {
        let b = self.batch;
        HostBatch {
            batch: hi - lo,
            size: self.size,
            pixels: rows(&self.pixels, b, lo, hi),
            ids: rows(&self.ids, b, lo, hi),
            mask: rows(&self.mask, b, lo, hi),
            text_len: self.text_len,
            queries: rows(&self.queries, b, lo, hi),
            targets: rows(&self.targets, b, lo, hi),
            num_queries: self.num_queries,
            goal_grid: rows(&self.goal_grid, b, lo, hi),
            goal_weight: self.goal_weight,
            dense_goal: rows(&self.dense_goal, b, lo, hi),
            dense_goal_weight: self.dense_goal_weight,
            semantic: rows(&self.semantic, b, lo, hi),
            semantic_weight: self.semantic_weight,
            semantic_balance: self.semantic_balance,
            target_class: rows(&self.target_class, b, lo, hi),
            target_weight: self.target_weight,
        }
    }
}

/// Losses of one batch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StepStats {
    /// `L_dir + λ·L_mag`.
    pub loss: f64,
    /// `L_dir`.
    pub loss_dir: f64,
    /// `L_mag`.
    pub loss_mag: f64,
    /// Gradient norm before clipping (0 for validation).
    pub grad_norm: f64,
    /// Auxiliary goal-localisation cross-entropy (0 when not trained with it).
    #[serde(default)]
    pub loss_goal: f64,
    /// Dense (stride-4) goal cross-entropy of the pixel path (0 when not trained with it).
    #[serde(default)]
    pub loss_dense_goal: f64,
    /// Dense (stride-4) semantic cross-entropy of the pixel path (0 when not trained with it).
    #[serde(default)]
    pub loss_semantic: f64,
    /// Cross-entropy of the target mask's category head (0 when not trained with it).
    #[serde(default)]
    pub loss_target: f64,
}

impl StepStats {
    /// The scalars of `loss` with the gradient norm.
    pub fn from_loss(loss: &crate::cofl::FlowLoss, grad_norm: f64) -> Result<Self> {
        Ok(Self {
            loss: f64::from(loss.total.to_scalar::<f32>()?),
            loss_dir: f64::from(loss.direction.to_scalar::<f32>()?),
            loss_mag: f64::from(loss.magnitude.to_scalar::<f32>()?),
            grad_norm,
            loss_goal: 0.0,
            loss_dense_goal: 0.0,
            loss_semantic: 0.0,
            loss_target: 0.0,
        })
    }
}

/// Warm start: copy every tensor of the safetensors file `weights` whose name and shape match a
/// variable of `varmap` (the rest keep their values). Returns (copied, variables). Errors when
/// nothing matches (the file is not a checkpoint of a related model).
pub fn copy_matching(varmap: &VarMap, weights: &Path, device: &Device) -> Result<(usize, usize)> {
    let tensors = candle_core::safetensors::load(weights, device)?;
    let data = varmap
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("var map lock poisoned".into()))?;
    let mut copied = 0;
    for (name, var) in data.iter() {
        let Some(t) = tensors.get(name) else {
            continue;
        };
        if t.shape() == var.shape() {
            var.set(&t.to_dtype(var.dtype())?)?;
            copied += 1;
        } else if let Some(k) = unshuffled_stem(name, t.dims(), var.dims()) {
            // A scale-1 segmenter's first convolution into an unshuffled one: exact.
            let w = crate::cofl::segment::expand_stem_weight(t, k)?;
            var.set(&w.to_dtype(var.dtype())?)?;
            copied += 1;
        }
    }
    if copied == 0 {
        candle_core::bail!(
            "{}: no tensor matches a variable of this model",
            weights.display()
        );
    }
    Ok((copied, data.len()))
}

/// `Some(k)` when `name` is a segmenter's first convolution and `to` is `from` with k² times its
/// input channels (a scale-1 segmenter's stem into one that unshuffles by k).
fn unshuffled_stem(name: &str, from: &[usize], to: &[usize]) -> Option<usize> {
    if !name.ends_with("segment.down.0.weight") || from.len() != 4 || to.len() != 4 {
        return None;
    }
    let (o, c, h, w) = (from[0], from[1], from[2], from[3]);
    if c == 0 || (to[0], to[2], to[3]) != (o, h, w) || to[1] % c != 0 {
        return None;
    }
    let kk = to[1] / c;
    let k = (kk as f64).sqrt().round() as usize;
    (k >= 2 && k * k == kk).then_some(k)
}

/// Write `model.safetensors` (and, with an optimiser, `optimizer.safetensors`) into `dir`, each
/// through a temporary name.
pub fn save_state(varmap: &VarMap, opt: Option<&AdamW>, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join("model.safetensors.partial");
    varmap.save(&tmp)?;
    std::fs::rename(&tmp, dir.join("model.safetensors"))?;
    if let Some(opt) = opt {
        let tmp = dir.join("optimizer.safetensors.partial");
        opt.save(&tmp)?;
        std::fs::rename(&tmp, dir.join("optimizer.safetensors"))?;
    }
    Ok(())
}

/// Load what [`save_state`] wrote (the optimiser state only when present).
pub fn load_state(varmap: &mut VarMap, opt: &mut AdamW, dir: &Path) -> Result<()> {
    varmap.load(dir.join("model.safetensors"))?;
    let p = dir.join("optimizer.safetensors");
    if p.exists() {
        opt.load(&p)?;
    }
    Ok(())
}

/// Semantic labels must be `batch × cells` classes below `classes`.
fn check_semantic(labels: &[u32], batch: usize, cells: usize, classes: usize) -> Result<()> {
    if labels.len() != batch * cells {
        candle_core::bail!(
            "semantic grids of {} values for {batch} samples of {cells} cells",
            labels.len()
        );
    }
    if let Some(&c) = labels.iter().find(|&&c| c as usize >= classes) {
        candle_core::bail!("semantic class {c} out of the head's {classes} classes");
    }
    Ok(())
}

/// The flow loss and the optional auxiliary losses of one batch (no flow loss in a
/// segmenter-only step).
struct Losses {
    flow: Option<crate::cofl::FlowLoss>,
    goal: Option<Tensor>,
    dense: Option<Tensor>,
    semantic: Option<Tensor>,
    /// The class-balanced semantic loss optimised instead of `semantic` (`semantic_balance > 0`).
    semantic_balanced: Option<Tensor>,
    target: Option<Tensor>,
}

/// The tiny model with its variables and optimiser.
pub struct TinyTrainer {
    varmap: VarMap,
    model: TinyCofl,
    opt: AdamW,
    device: Device,
    segmenter_only: bool,
}

impl TinyTrainer {
    /// A fresh model initialised from `seed`.
    pub fn new(
        cfg: &CoflConfig,
        enc: &TinyEncoderConfig,
        optim: AdamWConfig,
        seed: u64,
    ) -> Result<Self> {
        let device = crate::device::select()?;
        let varmap = VarMap::new();
        let vb = seeded_var_builder(&varmap, seed, DType::F32, &device);
        let model = TinyCofl::new(cfg, enc, vb)?;
        let opt = AdamW::new(&varmap, optim)?;
        Ok(Self {
            varmap,
            model,
            opt,
            device,
            segmenter_only: false,
        })
    }

    /// Segmenter-only training: every step computes the segmenter alone on the batch's images
    /// and optimises its semantic cross-entropy, so no other variable receives a gradient (AdamW
    /// leaves them untouched) and the reported loss — the validation loss too — is that
    /// cross-entropy. Errors when the model has no segmenter.
    pub fn set_segmenter_only(&mut self, on: bool) -> Result<()> {
        if on && !self.model.has_segmenter() {
            candle_core::bail!("segmenter-only training needs a model with a segmenter");
        }
        self.segmenter_only = on;
        Ok(())
    }

    /// Trainable parameters.
    pub fn param_count(&self) -> usize {
        self.model.param_count()
    }

    /// With `on`, AdamW takes its composed path instead of the fused CPU pass
    /// ([`AdamW::set_composed`]): the same update, for benchmarks that compare the two.
    pub fn set_composed_optimizer(&mut self, on: bool) {
        self.opt.set_composed(on);
    }

    /// The model.
    pub fn model(&self) -> &TinyCofl {
        &self.model
    }

    fn tensors(&self, b: &HostBatch) -> Result<[Tensor; 5]> {
        let d = &self.device;
        Ok([
            Tensor::from_slice(&b.pixels, (b.batch, 3, b.size, b.size), d)?,
            Tensor::from_slice(&b.ids, (b.batch, b.text_len), d)?,
            Tensor::from_slice(&b.mask, (b.batch, b.text_len), d)?,
            Tensor::from_slice(&b.queries, (b.batch, b.num_queries, 2), d)?,
            Tensor::from_slice(&b.targets, (b.batch, b.num_queries, 2), d)?,
        ])
    }

    /// The flow loss and the auxiliary goal cross-entropies `−Σ p·log softmax(logits)` averaged
    /// over the batch: of the context tokens (when the batch has goal grids and the model a goal
    /// head) and of the pixel path's dense goal head (when the batch has dense goal grids).
    /// `train`: the image encoder's BatchNorm layers (if any) use the batch's statistics.
    fn losses(&self, b: &HostBatch, train: bool) -> Result<Losses> {
        self.model.set_batch_stats(train);
        if self.segmenter_only {
            return self.segmenter_losses(b);
        }
        let [img, ids, mask, q, t] = self.tensors(b)?;
        let encoded = self.model.encode(&img, &ids, Some(&mask))?;
        let out = self.model.decode(&q, &encoded)?;
        let flow = Some(self.model.model().loss(&out.velocity, &t)?);
        let goal = match self.model.goal_logits(&encoded.context)? {
            Some(logits) if !b.goal_grid.is_empty() => {
                let n = logits.dim(1)?;
                let p = Tensor::from_slice(&b.goal_grid, (b.batch, n), &self.device)?;
                Some(soft_cross_entropy(&logits, &p)?)
            }
            _ => None,
        };
        let dense = match &encoded.pixel {
            Some(px) if !b.dense_goal.is_empty() => {
                let n = px.goal_logits.dim(1)?;
                if b.dense_goal.len() != b.batch * n {
                    candle_core::bail!(
                        "dense goal grids of {} values for {} samples of {n} cells",
                        b.dense_goal.len(),
                        b.batch
                    );
                }
                let p = Tensor::from_slice(&b.dense_goal, (b.batch, n), &self.device)?;
                Some(soft_cross_entropy(&px.goal_logits, &p)?)
            }
            _ => None,
        };
        let (semantic, semantic_balanced) = match &encoded.pixel {
            Some(px) if !b.semantic.is_empty() => {
                let Some(logits) = &px.semantic_logits else {
                    candle_core::bail!("semantic labels given to a model without a semantic head")
                };
                let (plain, balanced) = self.semantic_losses(logits, b)?;
                (Some(plain), balanced)
            }
            _ => (None, None),
        };
        let target = match &encoded.target {
            Some(out) if !b.target_class.is_empty() => {
                let k = out.category_logits.dim(1)?;
                if b.target_class.len() != b.batch * k {
                    candle_core::bail!(
                        "target classes of {} values for {} samples of {k} classes",
                        b.target_class.len(),
                        b.batch
                    );
                }
                let p = Tensor::from_slice(&b.target_class, (b.batch, k), &self.device)?;
                Some(soft_cross_entropy(&out.category_logits, &p)?)
            }
            Some(_) => None,
            None if !b.target_class.is_empty() => {
                candle_core::bail!("target classes given to a model without a target mask")
            }
            None => None,
        };
        Ok(Losses {
            flow,
            goal,
            dense,
            semantic,
            semantic_balanced,
            target,
        })
    }

    /// A segmenter-only step's loss: the segmenter's semantic cross-entropy on the batch.
    fn segmenter_losses(&self, b: &HostBatch) -> Result<Losses> {
        if b.semantic.is_empty() {
            candle_core::bail!("segmenter-only training needs semantic labels in every batch");
        }
        let img = Tensor::from_slice(&b.pixels, (b.batch, 3, b.size, b.size), &self.device)?;
        let Some(logits) = self.model.segment_logits(&img)? else {
            candle_core::bail!("segmenter-only training needs a model with a segmenter");
        };
        let (semantic, semantic_balanced) = self.semantic_losses(&logits, b)?;
        Ok(Losses {
            flow: None,
            goal: None,
            dense: None,
            semantic: Some(semantic),
            semantic_balanced,
            target: None,
        })
    }

    /// The plain semantic cross-entropy of `logits` against the batch's labels and, with
    /// `semantic_balance > 0`, the class-balanced one that is optimised instead.
    fn semantic_losses(&self, logits: &Tensor, b: &HostBatch) -> Result<(Tensor, Option<Tensor>)> {
        let (_, n, k) = logits.dims3()?;
        check_semantic(&b.semantic, b.batch, n, k)?;
        let labels = Tensor::from_slice(&b.semantic, b.batch * n, &self.device)?;
        if b.semantic_balance <= 0.0 {
            return Ok((semantic_cross_entropy(logits, &labels)?, None));
        }
        // One log-softmax for both: the plain mean and the class-balanced mean of the cells'
        // negative log-likelihoods.
        let nll = semantic_nll(logits, &labels)?;
        let w = class_balance_weights(&b.semantic, b.semantic_balance);
        let w = Tensor::from_vec(w, b.batch * n, &self.device)?;
        Ok((nll.mean_all()?, Some(weighted_mean(&nll, &w)?)))
    }

    fn stats(l: &Losses, grad_norm: f64) -> Result<StepStats> {
        let mut st = match &l.flow {
            Some(flow) => StepStats::from_loss(flow, grad_norm)?,
            None => StepStats {
                grad_norm,
                ..StepStats::default()
            },
        };
        if let Some(g) = &l.goal {
            st.loss_goal = f64::from(g.to_scalar::<f32>()?);
        }
        if let Some(g) = &l.dense {
            st.loss_dense_goal = f64::from(g.to_scalar::<f32>()?);
        }
        if let Some(g) = &l.semantic {
            st.loss_semantic = f64::from(g.to_scalar::<f32>()?);
            if l.flow.is_none() {
                st.loss = st.loss_semantic;
            }
        }
        if let Some(g) = &l.target {
            st.loss_target = f64::from(g.to_scalar::<f32>()?);
        }
        Ok(st)
    }

    /// The optimised total: the flow loss plus the weighted auxiliary losses.
    /// Without a flow loss (a segmenter-only step) the total is the semantic cross-entropy.
    fn total(l: &Losses, b: &HostBatch) -> Result<Tensor> {
        let semantic = l.semantic_balanced.as_ref().or(l.semantic.as_ref());
        let Some(flow) = &l.flow else {
            return semantic.cloned().ok_or_else(|| {
                candle_core::Error::Msg("a step without a flow loss needs the semantic loss".into())
            });
        };
        let mut total = flow.total.clone();
        if let Some(g) = &l.goal {
            total = (total + (g * b.goal_weight)?)?;
        }
        if let Some(g) = &l.dense {
            total = (total + (g * b.dense_goal_weight)?)?;
        }
        if let Some(g) = semantic {
            total = (total + (g * b.semantic_weight)?)?;
        }
        if let Some(g) = &l.target {
            total = (total + (g * b.target_weight)?)?;
        }
        Ok(total)
    }

    /// Forward, backward and one AdamW step at learning rate `lr`, clipping the gradient norm.
    pub fn train_step(&mut self, b: &HostBatch, lr: f64, clip: f64) -> Result<StepStats> {
        let l = self.losses(b, true)?;
        let grads = Self::total(&l, b)?.backward()?;
        let grad_norm = self.opt.step(&grads, lr, Some(clip))?;
        Self::stats(&l, grad_norm)
    }

    /// The gradients of the batch's total loss and its statistics, computed on `parts`
    /// consecutive slices of the batch in parallel on rayon's pool (data parallelism: each slice
    /// is a graph of its own, so the slices run on separate threads without sharing an operation)
    /// and summed with the slices' shares as weights. Every loss is a mean over the samples, so
    /// the sum is the whole batch's gradient up to rounding.
    pub fn gradients(&self, b: &HostBatch, parts: usize) -> Result<(GradStore, StepStats)> {
        let (mut stores, stats) = self.part_gradients(b, parts)?;
        if stores.len() == 1 {
            let (grads, _) = stores.remove(0);
            return Ok((grads, stats));
        }
        let vars = self.varmap.all_vars();
        let weighted: Vec<(&GradStore, f64)> = stores.iter().map(|(g, w)| (g, *w)).collect();
        let grads = weighted_sum(vars.iter().map(|v| v.as_tensor()), &weighted)?;
        Ok((grads, stats))
    }

    /// The gradients of `parts` consecutive slices of the batch ([`Self::gradients`]), each with
    /// its share of the batch as its weight, unsummed, and the batch's statistics.
    fn part_gradients(
        &self,
        b: &HostBatch,
        parts: usize,
    ) -> Result<(Vec<(GradStore, f64)>, StepStats)> {
        use rayon::prelude::*;
        let parts = parts.clamp(1, b.batch.max(1));
        if parts == 1 {
            let l = self.losses(b, true)?;
            let grads = Self::total(&l, b)?.backward()?;
            return Ok((vec![(grads, 1.0)], Self::stats(&l, 0.0)?));
        }
        let pieces: Vec<HostBatch> = (0..parts)
            .map(|i| b.slice(i * b.batch / parts, (i + 1) * b.batch / parts))
            .collect();
        let results = pieces
            .par_iter()
            .map(|p| -> Result<(GradStore, StepStats, f64)> {
                let l = self.losses(p, true)?;
                let grads = Self::total(&l, p)?.backward()?;
                Ok((
                    grads,
                    Self::stats(&l, 0.0)?,
                    p.batch as f64 / b.batch as f64,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut stats = StepStats::default();
        for (_, st, w) in &results {
            stats.loss += w * st.loss;
            stats.loss_dir += w * st.loss_dir;
            stats.loss_mag += w * st.loss_mag;
            stats.loss_goal += w * st.loss_goal;
            stats.loss_dense_goal += w * st.loss_dense_goal;
            stats.loss_semantic += w * st.loss_semantic;
            stats.loss_target += w * st.loss_target;
        }
        let stores = results.into_iter().map(|(g, _, w)| (g, w)).collect();
        Ok((stores, stats))
    }

    /// [`Self::train_step`] with the gradients computed on `parts` slices of the batch in
    /// parallel ([`Self::gradients`]); `parts = 1` is [`Self::train_step`].
    pub fn train_step_parts(
        &mut self,
        b: &HostBatch,
        lr: f64,
        clip: f64,
        parts: usize,
    ) -> Result<StepStats> {
        if parts <= 1 {
            return self.train_step(b, lr, clip);
        }
        let (stores, mut stats) = self.part_gradients(b, parts)?;
        let weighted: Vec<(&GradStore, f64)> = stores.iter().map(|(g, w)| (g, *w)).collect();
        stats.grad_norm = self.opt.step_parts(&weighted, lr, Some(clip))?;
        Ok(stats)
    }

    /// Losses without an update.
    pub fn eval(&self, b: &HostBatch) -> Result<StepStats> {
        Self::stats(&self.losses(b, false)?, 0.0)
    }

    /// Write `model.safetensors` (and, with `with_optimizer`, `optimizer.safetensors`) into
    /// `dir`, each through a temporary name.
    pub fn save(&self, dir: &Path, with_optimizer: bool) -> Result<()> {
        save_state(&self.varmap, with_optimizer.then_some(&self.opt), dir)
    }

    /// Warm start: copy every tensor of the safetensors file `weights` whose name and shape match a
    /// variable of this model (the rest keep their initialisation). Returns (copied, variables).
    /// Errors when nothing matches (the file is not a checkpoint of this family).
    pub fn init_from(&mut self, weights: &Path) -> Result<(usize, usize)> {
        copy_matching(&self.varmap, weights, &self.device)
    }

    /// Load what [`TinyTrainer::save`] wrote (the optimiser state only when present).
    pub fn load(&mut self, dir: &Path) -> Result<()> {
        load_state(&mut self.varmap, &mut self.opt, dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Only a segmenter's first convolution with k² (k ≥ 2) times the input channels is expanded.
    #[test]
    fn the_unshuffled_stem_is_recognised_by_name_and_shape() {
        let name = "segment.down.0.weight";
        assert_eq!(
            unshuffled_stem(name, &[16, 3, 3, 3], &[16, 12, 3, 3]),
            Some(2)
        );
        assert_eq!(
            unshuffled_stem(name, &[16, 3, 3, 3], &[16, 27, 3, 3]),
            Some(3)
        );
        assert_eq!(unshuffled_stem(name, &[16, 3, 3, 3], &[16, 6, 3, 3]), None);
        assert_eq!(unshuffled_stem(name, &[16, 3, 3, 3], &[8, 12, 3, 3]), None);
        assert_eq!(unshuffled_stem(name, &[16, 3, 3, 3], &[16, 3, 3, 3]), None);
        assert_eq!(
            unshuffled_stem("segment.down.1.weight", &[16, 3, 3, 3], &[16, 12, 3, 3]),
            None
        );
        assert_eq!(unshuffled_stem(name, &[16, 3, 3], &[16, 12, 3]), None);
    }

    /// A batch of `b` random samples for a model with the pixel path, the semantic head (5
    /// classes), the target mask and the dense goal loss, at 32² input.
    fn batch(b: usize) -> HostBatch {
        let (s, nt, q, cells) = (32usize, 4usize, 6usize, 64usize);
        let f = |i: usize, m: usize| ((i * 7919 + 13) % m) as f32 / m as f32;
        let mut dense = vec![0f32; b * cells];
        let mut target = vec![0f32; b * 5];
        for i in 0..b {
            dense[i * cells + (i * 11) % cells] = 1.0;
            target[i * 5 + i % 5] = 1.0;
        }
        HostBatch {
            batch: b,
            size: s,
            pixels: (0..b * 3 * s * s).map(|i| f(i, 101) * 2.0 - 1.0).collect(),
            ids: (0..b * nt).map(|i| (i % 7 + 1) as u32).collect(),
            mask: vec![1.0; b * nt],
            text_len: nt,
            queries: (0..b * q * 2).map(|i| f(i, 53)).collect(),
            targets: (0..b * q * 2).map(|i| f(i, 37) - 0.5).collect(),
            num_queries: q,
            goal_grid: Vec::new(),
            goal_weight: 0.0,
            dense_goal: dense,
            dense_goal_weight: 1.0,
            semantic: (0..b * cells).map(|i| (i % 5) as u32).collect(),
            semantic_weight: 0.7,
            semantic_balance: 0.0,
            target_class: target,
            target_weight: 0.5,
        }
    }

    fn trainer() -> Result<TinyTrainer> {
        let enc = TinyEncoderConfig {
            pixel_channels: 8,
            semantic_classes: 5,
            target_mask: true,
            goal_grounder: 4,
            segmenter_channels: vec![4, 6, 8],
            vocab_size: 16,
            ..TinyEncoderConfig::tiny()
        };
        TinyTrainer::new(&CoflConfig::tiny(), &enc, AdamWConfig::default(), 5)
    }

    /// The slices' weighted gradients are the whole batch's: every variable's gradient agrees to
    /// 1e-4 relative (3 uneven slices of 7 samples), and so do the losses.
    #[test]
    fn parallel_slices_give_the_whole_batch_gradient() -> Result<()> {
        let t = trainer()?;
        let b = batch(7);
        let (whole, s1) = t.gradients(&b, 1)?;
        let (parts, s3) = t.gradients(&b, 3)?;
        let mut largest = 0f32;
        for var in t.varmap.all_vars() {
            if let Some(a) = whole.get(var.as_tensor()) {
                largest = largest.max(a.abs()?.max_all()?.to_scalar()?);
            }
        }
        let mut checked = 0;
        for var in t.varmap.all_vars() {
            let v = var.as_tensor();
            let (Some(a), Some(c)) = (whole.get(v), parts.get(v)) else {
                assert!(whole.get(v).is_none() && parts.get(v).is_none());
                continue;
            };
            let scale: f32 = a.abs()?.max_all()?.to_scalar()?;
            let diff: f32 = (a - c)?.abs()?.max_all()?.to_scalar()?;
            // Relative, with a floor (1e-5 of the largest gradient) for gradients that are rounding
            // noise themselves (a bias under a softmax).
            assert!(
                diff <= 1e-4 * scale + 1e-5 * largest,
                "{:?}: {diff} of {scale}",
                v.shape()
            );
            checked += 1;
        }
        assert!(checked > 40, "{checked} variables");
        for (x, y) in [
            (s1.loss, s3.loss),
            (s1.loss_dense_goal, s3.loss_dense_goal),
            (s1.loss_semantic, s3.loss_semantic),
            (s1.loss_target, s3.loss_target),
        ] {
            assert!((x - y).abs() <= 1e-5 * x.abs().max(1.0), "{x} vs {y}");
        }
        // A step on slices moves the weights like a step on the whole batch.
        let (mut a, mut c) = (trainer()?, trainer()?);
        let sa = a.train_step(&b, 1e-3, 1.0)?;
        let sc = c.train_step_parts(&b, 1e-3, 1.0, 2)?;
        assert!((sa.grad_norm - sc.grad_norm).abs() <= 1e-4 * sa.grad_norm);
        Ok(())
    }

    /// A segmenter-only step moves the segmenter's variables and nothing else, and its loss
    /// (also the validation loss) is the segmenter's semantic cross-entropy, which falls.
    #[test]
    fn segmenter_only_steps_train_the_segmenter_alone() -> Result<()> {
        let b = batch(4);
        let mut t = trainer()?;
        let snapshot = |t: &TinyTrainer| -> Result<Vec<(String, Tensor)>> {
            let data = t.varmap.data().lock().expect("var map");
            let mut v: Vec<(String, Tensor)> = data
                .iter()
                .map(|(k, v)| Ok((k.clone(), v.as_tensor().copy()?)))
                .collect::<Result<_>>()?;
            v.sort_by(|a, b| a.0.cmp(&b.0));
            Ok(v)
        };
        let before = snapshot(&t)?;
        let first = t.eval(&b)?;
        assert!(first.loss_semantic > 0.0 && first.loss != first.loss_semantic);
        t.set_segmenter_only(true)?;
        let seg = t.eval(&b)?;
        assert_eq!(seg.loss, seg.loss_semantic);
        assert_eq!(
            (seg.loss_dir, seg.loss_dense_goal, seg.loss_target),
            (0.0, 0.0, 0.0)
        );
        // The full model's semantic loss is the segmenter's: the same logits.
        assert!((seg.loss_semantic - first.loss_semantic).abs() < 1e-6);
        let mut last = seg.loss;
        for _ in 0..5 {
            last = t.train_step(&b, 1e-2, 10.0)?.loss;
        }
        assert!(t.eval(&b)?.loss < seg.loss, "{} → {last}", seg.loss);
        let after = snapshot(&t)?;
        let mut moved = 0;
        for ((name, x), (_, y)) in before.iter().zip(&after) {
            let diff: f32 = (x - y)?.abs()?.max_all()?.to_scalar()?;
            if name.starts_with("segment.") {
                moved += usize::from(diff > 0.0);
            } else {
                assert_eq!(diff, 0.0, "{name} moved");
            }
        }
        assert!(moved > 10, "{moved} segmenter tensors moved");
        // A model without a segmenter refuses the mode.
        let mut plain = TinyTrainer::new(
            &CoflConfig::tiny(),
            &TinyEncoderConfig {
                vocab_size: 16,
                ..TinyEncoderConfig::tiny()
            },
            AdamWConfig::default(),
            5,
        )?;
        assert!(plain.set_segmenter_only(true).is_err());
        Ok(())
    }

    #[test]
    fn slices_keep_every_per_sample_array() {
        let b = batch(5);
        let s = b.slice(1, 3);
        assert_eq!(s.batch, 2);
        assert_eq!(s.pixels, b.pixels[3 * 32 * 32..3 * 3 * 32 * 32]);
        assert_eq!(s.dense_goal.len(), 2 * 64);
        assert_eq!(s.semantic, b.semantic[64..192]);
        assert_eq!(s.target_class, b.target_class[5..15]);
        assert!(s.goal_grid.is_empty());
        assert_eq!((s.semantic_weight, s.num_queries, s.text_len), (0.7, 6, 4));
    }

    /// With BatchNorm in the CNN, a training step folds the batch's statistics into the running
    /// ones and the validation pass leaves them alone and does not depend on the batch it sees.
    #[test]
    fn batch_norm_statistics_follow_training_not_validation() -> Result<()> {
        let enc = TinyEncoderConfig {
            batch_norm: true,
            vocab_size: 16,
            ..TinyEncoderConfig::tiny()
        };
        let mut t = TinyTrainer::new(&CoflConfig::tiny(), &enc, AdamWConfig::default(), 5)?;
        let mut b = batch(4);
        b.dense_goal = Vec::new();
        b.dense_goal_weight = 0.0;
        b.semantic = Vec::new();
        b.semantic_weight = 0.0;
        b.target_class = Vec::new();
        b.target_weight = 0.0;
        let mean = |t: &TinyTrainer| -> Result<Vec<f32>> {
            let data = t.varmap.data().lock().expect("var map");
            data["image_encoder.bn.0.running_mean"]
                .as_tensor()
                .to_vec1::<f32>()
        };
        assert!(mean(&t)?.iter().all(|&m| m == 0.0));
        let before = t.eval(&b)?.loss;
        assert!(
            mean(&t)?.iter().all(|&m| m == 0.0),
            "validation moved the statistics"
        );
        t.train_step(&b, 1e-3, 1.0)?;
        let after_step = mean(&t)?;
        assert!(
            after_step.iter().any(|&m| m != 0.0),
            "training left the statistics"
        );
        let first = t.eval(&b)?.loss;
        assert_eq!(mean(&t)?, after_step, "validation moved the statistics");
        assert_eq!(t.eval(&b)?.loss, first, "validation is not repeatable");
        assert!(before.is_finite() && first.is_finite());
        Ok(())
    }
}
