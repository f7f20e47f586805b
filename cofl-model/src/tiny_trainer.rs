//! A trainer for the tiny preset that takes plain host batches, so callers (the `cofl train`
//! pipeline) need no Candle types: forward, loss, backward, AdamW step with clipping, validation
//! loss, and checkpoints (weights + config + tokenizer + optimiser state) that resume exactly.

use std::path::Path;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use crate::cofl::pixel::{semantic_cross_entropy, soft_cross_entropy};
use crate::cofl::{CoflConfig, TinyCofl, TinyEncoderConfig, seeded_var_builder};
use crate::optim::{AdamW, AdamWConfig};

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
    /// `[B, K]` distribution of the target's semantic class (uniform over the label indices of
    /// its category), for the target mask's category head (empty: no target loss).
    pub target_class: Vec<f32>,
    /// Weight of the target-category loss in the optimised total.
    pub target_weight: f64,
}

/// Losses of one batch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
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

/// The flow loss and the optional auxiliary losses of one batch.
struct Losses {
    flow: crate::cofl::FlowLoss,
    goal: Option<Tensor>,
    dense: Option<Tensor>,
    semantic: Option<Tensor>,
    target: Option<Tensor>,
}

/// The tiny model with its variables and optimiser.
pub struct TinyTrainer {
    varmap: VarMap,
    model: TinyCofl,
    opt: AdamW,
    device: Device,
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
        })
    }

    /// Trainable parameters.
    pub fn param_count(&self) -> usize {
        self.model.param_count()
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
    fn losses(&self, b: &HostBatch) -> Result<Losses> {
        let [img, ids, mask, q, t] = self.tensors(b)?;
        let encoded = self.model.encode(&img, &ids, Some(&mask))?;
        let out = self.model.decode(&q, &encoded)?;
        let flow = self.model.model().loss(&out.velocity, &t)?;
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
        let semantic = match &encoded.pixel {
            Some(px) if !b.semantic.is_empty() => {
                let Some(logits) = &px.semantic_logits else {
                    candle_core::bail!("semantic labels given to a model without a semantic head")
                };
                let (_, n, k) = logits.dims3()?;
                if b.semantic.len() != b.batch * n {
                    candle_core::bail!(
                        "semantic grids of {} values for {} samples of {n} cells",
                        b.semantic.len(),
                        b.batch
                    );
                }
                if let Some(&c) = b.semantic.iter().find(|&&c| c as usize >= k) {
                    candle_core::bail!("semantic class {c} out of the head's {k} classes");
                }
                let labels = Tensor::from_slice(&b.semantic, b.batch * n, &self.device)?;
                Some(semantic_cross_entropy(logits, &labels)?)
            }
            _ => None,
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
            target,
        })
    }

    fn stats(l: &Losses, grad_norm: f64) -> Result<StepStats> {
        let mut st = StepStats::from_loss(&l.flow, grad_norm)?;
        if let Some(g) = &l.goal {
            st.loss_goal = f64::from(g.to_scalar::<f32>()?);
        }
        if let Some(g) = &l.dense {
            st.loss_dense_goal = f64::from(g.to_scalar::<f32>()?);
        }
        if let Some(g) = &l.semantic {
            st.loss_semantic = f64::from(g.to_scalar::<f32>()?);
        }
        if let Some(g) = &l.target {
            st.loss_target = f64::from(g.to_scalar::<f32>()?);
        }
        Ok(st)
    }

    /// Forward, backward and one AdamW step at learning rate `lr`, clipping the gradient norm.
    pub fn train_step(&mut self, b: &HostBatch, lr: f64, clip: f64) -> Result<StepStats> {
        let l = self.losses(b)?;
        let mut total = l.flow.total.clone();
        if let Some(g) = &l.goal {
            total = (total + (g * b.goal_weight)?)?;
        }
        if let Some(g) = &l.dense {
            total = (total + (g * b.dense_goal_weight)?)?;
        }
        if let Some(g) = &l.semantic {
            total = (total + (g * b.semantic_weight)?)?;
        }
        if let Some(g) = &l.target {
            total = (total + (g * b.target_weight)?)?;
        }
        let grads = total.backward()?;
        let grad_norm = self.opt.step(&grads, lr, Some(clip))?;
        Self::stats(&l, grad_norm)
    }

    /// Losses without an update.
    pub fn eval(&self, b: &HostBatch) -> Result<StepStats> {
        Self::stats(&self.losses(b)?, 0.0)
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
        let tensors = candle_core::safetensors::load(weights, &self.device)?;
        let data = self
            .varmap
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("var map lock poisoned".into()))?;
        let mut copied = 0;
        for (name, var) in data.iter() {
            if let Some(t) = tensors.get(name)
                && t.shape() == var.shape()
            {
                var.set(&t.to_dtype(var.dtype())?)?;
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

    /// Load what [`TinyTrainer::save`] wrote (the optimiser state only when present).
    pub fn load(&mut self, dir: &Path) -> Result<()> {
        load_state(&mut self.varmap, &mut self.opt, dir)
    }
}
