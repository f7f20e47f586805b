//! `cofl train --preset paper`: the paper's configuration — frozen SigLIP (2) towers and the
//! d = 768 CoFL head — trained on features computed once per image and once per instruction and
//! cached in the run directory (`features/`), so the towers never run twice on the same input.
//!
//! The run directory is a checkpoint like the tiny preset's (`config.json` with `"preset":
//! "paper"` and the SigLIP directory, `model.safetensors` with the head, `optimizer.safetensors`,
//! `state.json`, `log.jsonl`, `curves.png`, `best/`); `cofl eval` and `cofl navigate` load it with
//! the towers from the recorded SigLIP directory.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use ndarray::{Array1, Array2, Ix1, Ix2};

use cofl_data::dataset::SampleRecord;
use cofl_data::loader::{Dataset, Example, LoaderConfig, Split};
use cofl_model::paper_trainer::{FeatureBatch, FrozenSiglip, HeadTrainer, TextFeatures, Tokens};
use cofl_model::tiny_trainer::StepStats;

use crate::io::{read_npy, write_atomic, write_atomic_npy};
use crate::train_job::{LoopSettings, Preset, RunOptions, TrainReport, resume_state, train_loop};

pub use crate::presets::PaperTrainConfig;

/// FNV-1a of `text`, as 16 hex digits (cache file names).
fn key(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Features of views and instructions, computed on first use and kept as `.npy` files.
pub struct FeatureCache {
    dir: PathBuf,
    towers: FrozenSiglip,
    ds: Arc<Dataset>,
    by_id: HashMap<String, usize>,
    /// Tower runs so far (views, instructions).
    pub computed: (usize, usize),
}

impl FeatureCache {
    /// A cache in `dir` for the samples of `ds`.
    pub fn new(dir: &Path, towers: FrozenSiglip, ds: Arc<Dataset>) -> Result<Self> {
        for sub in ["views", "texts"] {
            std::fs::create_dir_all(dir.join(sub))
                .with_context(|| format!("{}: cannot create", dir.join(sub).display()))?;
        }
        let by_id = ds
            .samples()
            .iter()
            .enumerate()
            .map(|(i, r)| (r.id.clone(), i))
            .collect();
        Ok(Self {
            dir: dir.to_path_buf(),
            towers,
            ds,
            by_id,
            computed: (0, 0),
        })
    }

    fn record(&self, id: &str) -> Result<&SampleRecord> {
        let i = *self
            .by_id
            .get(id)
            .ok_or_else(|| anyhow::anyhow!("sample {id} is not in the dataset"))?;
        Ok(&self.ds.samples()[i])
    }

    /// Vision tokens of the view of sample `id`.
    pub fn vision(&mut self, id: &str) -> Result<Tokens> {
        let rec = self.record(id)?.clone();
        let p = self
            .dir
            .join("views")
            .join(format!("{}.npy", key(&rec.image)));
        if p.is_file() {
            let a: Array2<f32> = read_npy::<f32, Ix2>(&p, "cached vision features")?;
            let (n, d) = a.dim();
            return Ok(Tokens {
                data: a.into_raw_vec_and_offset().0,
                n,
                d,
            });
        }
        let img = self.ds.image(&rec)?;
        let t = self
            .towers
            .encode_image(&img)
            .map_err(|e| anyhow::anyhow!("{}: vision tower: {e}", rec.image))?;
        write_atomic_npy(&p, &Array2::from_shape_vec((t.n, t.d), t.data.clone())?)?;
        self.computed.0 += 1;
        Ok(t)
    }

    /// Text tokens and pooled output of `instruction`.
    pub fn text(&mut self, instruction: &str) -> Result<TextFeatures> {
        let k = key(instruction);
        let (p, pp) = (
            self.dir.join("texts").join(format!("{k}.npy")),
            self.dir.join("texts").join(format!("{k}.pooled.npy")),
        );
        if p.is_file() && pp.is_file() {
            let a: Array2<f32> = read_npy::<f32, Ix2>(&p, "cached text features")?;
            let pooled: Array1<f32> = read_npy::<f32, Ix1>(&pp, "cached pooled text features")?;
            let (n, d) = a.dim();
            return Ok(TextFeatures {
                tokens: Tokens {
                    data: a.into_raw_vec_and_offset().0,
                    n,
                    d,
                },
                pooled: pooled.to_vec(),
            });
        }
        let t = self
            .towers
            .encode_text(instruction)
            .map_err(|e| anyhow::anyhow!("text tower on {instruction:?}: {e}"))?;
        write_atomic_npy(
            &p,
            &Array2::from_shape_vec((t.tokens.n, t.tokens.d), t.tokens.data.clone())?,
        )?;
        write_atomic_npy(&pp, &Array1::from_vec(t.pooled.clone()))?;
        self.computed.1 += 1;
        Ok(t)
    }

    /// The feature batch of `examples`.
    pub fn batch(&mut self, examples: &[Example]) -> Result<FeatureBatch> {
        let mut b = FeatureBatch {
            batch: examples.len(),
            vision: Vec::new(),
            nv: 0,
            text: Vec::new(),
            nt: 0,
            pooled: Vec::new(),
            queries: Vec::new(),
            targets: Vec::new(),
            num_queries: examples.first().map_or(0, |e| e.queries.len()),
        };
        for e in examples {
            let v = self.vision(&e.id)?;
            let t = self.text(&e.instruction)?;
            b.nv = v.n;
            b.nt = t.tokens.n;
            b.vision.extend(v.data);
            b.text.extend(t.tokens.data);
            b.pooled.extend(t.pooled);
            b.queries.extend(e.queries.iter().flatten());
            b.targets.extend(e.targets.iter().flatten());
        }
        Ok(b)
    }
}

struct PaperPreset {
    cfg: PaperTrainConfig,
    cache: FeatureCache,
    trainer: HeadTrainer,
}

impl Preset for PaperPreset {
    fn step(&mut self, examples: &[Example], lr: f64, clip: f64) -> Result<StepStats> {
        let b = self.cache.batch(examples)?;
        Ok(self.trainer.train_step(&b, lr, clip)?)
    }
    fn eval(&mut self, examples: &[Example]) -> Result<StepStats> {
        let b = self.cache.batch(examples)?;
        Ok(self.trainer.eval(&b)?)
    }
    fn save(&self, dir: &Path, with_optimizer: bool) -> Result<()> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        write_atomic(
            &dir.join("config.json"),
            serde_json::to_string_pretty(&self.cfg)?.as_bytes(),
        )?;
        Ok(self.trainer.save(dir, with_optimizer)?)
    }
    fn param_count(&self) -> usize {
        self.trainer.param_count()
    }
}

/// The SigLIP checkpoint as the run records it: a directory made absolute, or a hub id pinned to
/// the commit of the snapshot it resolves to (`ORG/NAME@COMMIT`), so the run reloads the same
/// towers.
fn pinned_siglip(spec: &Path) -> Result<PathBuf> {
    if spec.is_dir() {
        return std::fs::canonicalize(spec)
            .with_context(|| format!("{}: cannot resolve", spec.display()));
    }
    let dir = cofl_model::siglip::hub::resolve(spec)?;
    let id = spec.to_string_lossy();
    let repo = id.split_once('@').map_or(id.as_ref(), |(r, _)| r);
    match dir.file_name().and_then(|n| n.to_str()) {
        Some(commit) => Ok(PathBuf::from(format!("{repo}@{commit}"))),
        None => Ok(dir),
    }
}

/// Train the paper preset's head on `data` with the frozen towers of `cfg.siglip`, into `out`
/// (resumable like the tiny preset; cached features are reused by every epoch and every rerun).
pub fn run_train_paper(
    data: &Path,
    cfg: &PaperTrainConfig,
    out: &Path,
    opts: &RunOptions,
) -> Result<TrainReport> {
    if cfg.siglip.as_os_str().is_empty() {
        bail!(
            "--preset paper needs --siglip DIR|ORG/NAME (a Hugging Face SigLIP 2 checkpoint directory or hub id)"
        );
    }
    let siglip = pinned_siglip(&cfg.siglip)?;
    let towers = FrozenSiglip::from_dir(&siglip)?;
    let ds = Arc::new(Dataset::open(data)?);
    if ds.split(Split::Train).is_empty() {
        bail!("{}: the train split is empty", data.display());
    }
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let _lock = crate::run_dir::RunLock::take(out)?;
    let mut cfg = cfg.clone();
    cfg.siglip = siglip;
    cfg.preset = "paper".into();
    cfg.model.vision_hidden_size = towers.vision_width();
    cfg.model.text_hidden_size = towers.text_width();
    let mut trainer = HeadTrainer::new(&cfg.model, cfg.optim, cfg.seed)?;
    let resumed = resume_state(
        out,
        &cfg,
        |a, b| {
            *a == PaperTrainConfig {
                epochs: a.epochs,
                budget_s: a.budget_s,
                ..b.clone()
            }
        },
        &ds,
    )?;
    if let Some(r) = &resumed {
        trainer.load(&r.dir)?;
    }
    let state = resumed.map(|r| r.state).unwrap_or_default();
    let settings = LoopSettings {
        epochs: cfg.epochs,
        batch_size: cfg.batch_size,
        lr: cfg.optim.lr,
        warmup_steps: cfg.warmup_steps,
        min_lr_ratio: cfg.min_lr_ratio,
        clip: cfg.clip,
        budget_s: cfg.budget_s,
        val_queries: cfg.val_sampler.map(|v| (v, cfg.queries)),
        loader: LoaderConfig {
            // The loader's copy of the image is not used: features come from the original view.
            image_size: 8,
            queries: cfg.queries,
            sampler: cfg.sampler,
            seed: cfg.seed,
            shuffle: true,
            prefetch: cfg.batch_size * 2,
            workers: 1,
            goal_grid: 0,
            goal_hint: false,
            goal_hint_cells: 0,
            semantic_grid: 0,
            mirror: false,
            shift: 0.0,
            shift_rule: cofl_data::shift::ShiftRule::Category,
            hint_jitter: 0.0,
            ..LoaderConfig::default()
        },
    };
    let cache = FeatureCache::new(&out.join("features"), towers, Arc::clone(&ds))?;
    let mut preset = PaperPreset {
        cfg,
        cache,
        trainer,
    };
    train_loop(&ds, &settings, &mut preset, out, state, opts)
}
