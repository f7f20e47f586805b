//! Frozen SigLIP (2) features for training the paper configuration's head: the towers run once
//! per image and once per instruction, their outputs are cached by the caller, and
//! [`HeadTrainer`] trains the fusion stack and query decoder on them.
//!
//! Everything crosses this boundary as host `f32` buffers, so callers need no Candle types.

use std::path::Path;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::VarMap;

use crate::cofl::{CoflConfig, CoflModel, seeded_var_builder};
use crate::optim::{AdamW, AdamWConfig};
use crate::siglip::{SiglipError, SiglipModel, preprocess_image};
use crate::tiny_trainer::StepStats;

/// Host features of one image: `[n, d]` row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Tokens {
    /// Values.
    pub data: Vec<f32>,
    /// Rows (tokens).
    pub n: usize,
    /// Columns (width).
    pub d: usize,
}

/// Host features of one instruction.
#[derive(Debug, Clone, PartialEq)]
pub struct TextFeatures {
    /// Last hidden states `[Nt, Dt]`.
    pub tokens: Tokens,
    /// Pooled output `[Dt]`.
    pub pooled: Vec<f32>,
}

/// A SigLIP checkpoint with its tokenizer, as a frozen feature extractor.
pub struct FrozenSiglip {
    model: SiglipModel,
    device: Device,
}

impl FrozenSiglip {
    /// Load a Hugging Face SigLIP / SigLIP 2 directory or hub id ([`SiglipModel::open`]); it
    /// must hold `tokenizer.json`.
    pub fn from_dir(dir: &Path) -> std::result::Result<Self, SiglipError> {
        let device = crate::device::select().map_err(|e| SiglipError::Compute {
            path: dir.to_path_buf(),
            message: e.to_string(),
        })?;
        let model = SiglipModel::open(dir, &device)?;
        if model.tokenizer().is_none() {
            return Err(SiglipError::Tokenizer {
                path: dir.join("tokenizer.json"),
                message: "missing (the text tower needs the checkpoint's tokenizer)".into(),
            });
        }
        Ok(Self { model, device })
    }

    /// The model.
    pub fn model(&self) -> &SiglipModel {
        &self.model
    }

    /// Width of the vision tokens.
    pub fn vision_width(&self) -> usize {
        self.model.config().vision_config.hidden_size
    }

    /// Width of the text tokens.
    pub fn text_width(&self) -> usize {
        self.model.config().text_config.hidden_size
    }

    /// Vision last hidden states of `img` (SiglipImageProcessor preprocessing).
    pub fn encode_image(&self, img: &image::RgbImage) -> Result<Tokens> {
        let size = self.model.config().vision_config.image_size;
        let px = preprocess_image(
            &image::DynamicImage::ImageRgb8(img.clone()),
            size,
            &self.device,
        )?;
        let h = self
            .model
            .forward_vision(&px)?
            .last_hidden_state
            .squeeze(0)?;
        let (n, d) = h.dims2()?;
        Ok(Tokens {
            data: h.flatten_all()?.to_vec1()?,
            n,
            d,
        })
    }

    /// Text last hidden states and pooled output of `text` (padded to the model's length).
    pub fn encode_text(&self, text: &str) -> Result<TextFeatures> {
        let tok = self
            .model
            .tokenizer()
            .ok_or_else(|| candle_core::Error::Msg("no tokenizer".into()))?;
        let ids = tok
            .encode_batch(&[text], &self.device)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let out = self.model.forward_text(&ids)?;
        let h = out.last_hidden_state.squeeze(0)?;
        let (n, d) = h.dims2()?;
        Ok(TextFeatures {
            tokens: Tokens {
                data: h.flatten_all()?.to_vec1()?,
                n,
                d,
            },
            pooled: out.pooler_output.flatten_all()?.to_vec1()?,
        })
    }
}

/// One training batch of cached features in host memory.
#[derive(Debug, Clone)]
pub struct FeatureBatch {
    /// `B`.
    pub batch: usize,
    /// `[B, Nv, Dv]`.
    pub vision: Vec<f32>,
    /// `Nv`.
    pub nv: usize,
    /// `[B, Nt, Dt]`.
    pub text: Vec<f32>,
    /// `Nt`.
    pub nt: usize,
    /// `[B, Dt]`.
    pub pooled: Vec<f32>,
    /// `[B, Q, 2]`.
    pub queries: Vec<f32>,
    /// `[B, Q, 2]`.
    pub targets: Vec<f32>,
    /// `Q`.
    pub num_queries: usize,
}

/// The CoFL head (fusion stack + query decoder) trained on frozen features.
pub struct HeadTrainer {
    varmap: VarMap,
    model: CoflModel,
    opt: AdamW,
    device: Device,
}

impl HeadTrainer {
    /// A fresh head from `seed`.
    pub fn new(cfg: &CoflConfig, optim: AdamWConfig, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let device = crate::device::select()?;
        let varmap = VarMap::new();
        let vb = seeded_var_builder(&varmap, seed, DType::F32, &device);
        let model = CoflModel::new(cfg, vb)?;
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
        self.model.fusion_param_count() + self.model.head_param_count()
    }

    fn losses(&self, b: &FeatureBatch) -> Result<crate::cofl::FlowLoss> {
        let d = &self.device;
        let dv = b.vision.len() / (b.batch * b.nv).max(1);
        let dt = b.text.len() / (b.batch * b.nt).max(1);
        let v = Tensor::from_slice(&b.vision, (b.batch, b.nv, dv), d)?;
        let t = Tensor::from_slice(&b.text, (b.batch, b.nt, dt), d)?;
        let p = Tensor::from_slice(&b.pooled, (b.batch, dt), d)?;
        let q = Tensor::from_slice(&b.queries, (b.batch, b.num_queries, 2), d)?;
        let y = Tensor::from_slice(&b.targets, (b.batch, b.num_queries, 2), d)?;
        let out = self.model.forward(&v, &t, &p, None, &q)?;
        self.model.loss(&out.velocity, &y)
    }

    /// Forward, backward and one AdamW step.
    pub fn train_step(&mut self, b: &FeatureBatch, lr: f64, clip: f64) -> Result<StepStats> {
        let l = self.losses(b)?;
        let grads = l.total.backward()?;
        let grad_norm = self.opt.step(&grads, lr, Some(clip))?;
        StepStats::from_loss(&l, grad_norm)
    }

    /// Losses without an update.
    pub fn eval(&self, b: &FeatureBatch) -> Result<StepStats> {
        StepStats::from_loss(&self.losses(b)?, 0.0)
    }

    /// Write `model.safetensors` (and `optimizer.safetensors`) into `dir`.
    pub fn save(&self, dir: &Path, with_optimizer: bool) -> Result<()> {
        crate::tiny_trainer::save_state(&self.varmap, with_optimizer.then_some(&self.opt), dir)
    }

    /// Load what [`HeadTrainer::save`] wrote.
    pub fn load(&mut self, dir: &Path) -> Result<()> {
        crate::tiny_trainer::load_state(&mut self.varmap, &mut self.opt, dir)
    }
}

/// Write a SigLIP checkpoint directory with freshly initialised weights from `seed` —
/// `config.json`, `model.safetensors` and a word-level `tokenizer.json` over `words` (the text
/// vocabulary is widened to hold them) — a stand-in for a downloaded checkpoint in tests and in
/// offline runs of the paper-preset pipeline.
pub fn write_random_siglip(
    dir: &Path,
    config: &crate::siglip::SiglipConfig,
    words: &std::collections::BTreeSet<String>,
    seed: u64,
) -> Result<()> {
    let mut config = config.clone();
    config.text_config.vocab_size = config.text_config.vocab_size.max(words.len() + 2);
    std::fs::create_dir_all(dir)?;
    let varmap = VarMap::new();
    let vb = seeded_var_builder(&varmap, seed, DType::F32, &Device::Cpu);
    SiglipModel::new(&config, vb)?;
    varmap.save(dir.join("model.safetensors"))?;
    let json = serde_json::to_string_pretty(&config).map_err(candle_core::Error::wrap)?;
    std::fs::write(dir.join("config.json"), json)?;
    let tok =
        crate::tokenizer::build_word_tokenizer(words, config.text_config.max_position_embeddings)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    tok.save(dir.join("tokenizer.json"), false)
        .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn head_trainer_overfits_one_batch_of_features() -> Result<()> {
        let cfg = CoflConfig {
            hidden_size: 32,
            num_attention_heads: 2,
            intermediate_size: 64,
            vision_hidden_size: 24,
            text_hidden_size: 16,
            num_fourier_features: 8,
            ..CoflConfig::tiny()
        };
        let mut t = HeadTrainer::new(
            &cfg,
            AdamWConfig {
                lr: 3e-3,
                ..AdamWConfig::default()
            },
            1,
        )?;
        let (b, nv, nt, q) = (2, 9, 5, 16);
        let f = |n: usize, k: usize| -> Vec<f32> {
            (0..n)
                .map(|i| (((i * 7 + k) % 13) as f32 - 6.0) / 6.0)
                .collect()
        };
        let queries = (0..b * q)
            .flat_map(|i| {
                let i = i as f32;
                [(0.1 + i * 0.618_034).fract(), (0.3 + i * 0.414_213).fract()]
            })
            .collect();
        let targets: Vec<f32> = (0..b * q)
            .flat_map(|i| {
                let a = i as f32 * 0.7;
                [0.3 * a.cos(), 0.3 * a.sin()]
            })
            .collect();
        let batch = FeatureBatch {
            batch: b,
            vision: f(b * nv * 24, 2),
            nv,
            text: f(b * nt * 16, 3),
            nt,
            pooled: f(b * 16, 4),
            queries,
            targets,
            num_queries: q,
        };
        let first = t.eval(&batch)?.loss;
        for _ in 0..300 {
            t.train_step(&batch, 3e-3, 1.0)?;
        }
        let last = t.eval(&batch)?.loss;
        assert!(last < first / 10.0, "{first} -> {last}");
        // Save and load round trip.
        let dir = std::env::temp_dir().join(format!("cofl-head-{}", std::process::id()));
        t.save(&dir, true)?;
        let mut u = HeadTrainer::new(&cfg, AdamWConfig::default(), 99)?;
        u.load(&dir)?;
        assert_eq!(u.eval(&batch)?.loss, last);
        std::fs::remove_dir_all(&dir).ok();
        Ok(())
    }
}
