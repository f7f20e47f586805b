//! Criterion bench of one training step of the shipped stage-2 tiny model: the configuration of
//! `tools/study/hinted-more.toml` (the "hinted" field of `models/cofl-grounded`: CNN 3 → 32 → 64
//! → 128 to 8 × 8 tokens, one text layer, d = 128, 2 fusion layers, 1 decoder layer, 4 heads,
//! FFN 512, ReLU, goal head, log-ratio speed term μ = 0.3, goal cross-entropy at 0.2), built here
//! in code, with the vocabulary of 123 tokens `cofl train` sets from the dataset (as the shipped
//! checkpoint's `config.json`). One step is [`TinyTrainer::train_step_parts`] on a fixed synthetic
//! [`HostBatch`] of 16 samples (128² input, 32 text tokens, 128 queries, goal grids): forward,
//! losses, backward, gradient clipping at 1.0 and AdamW at lr 4e-4, with the batch cut into 1 or
//! 2 slices whose graphs run in parallel on rayon's pool (`grad_workers`). Samples/s = 16 / step
//! time. `step_composed_adamw/…` is the same step with AdamW composed of Candle operations
//! ([`cofl_model::optim::AdamW::step_reference`]) instead of its fused CPU pass.
//!
//! ```text
//! RAYON_NUM_THREADS=1 cargo bench -p cofl-model --bench tiny_train -- tiny_train/step/slices1
//! RAYON_NUM_THREADS=2 cargo bench -p cofl-model --bench tiny_train -- tiny_train/step/slices2
//! python3 tools/bench_train_pair.py   # alternating rounds against tools/bench_train_torch.py
//! ```
//!
//! As `cofl train`: mimalloc with freed pages kept, and `CANDLE_NUM_THREADS=1` (Candle's pool for
//! element-wise ops) unless set; Candle's matmuls use `RAYON_NUM_THREADS` threads. The 2-slice
//! bench is meant for `RAYON_NUM_THREADS=2` (one slice per core); with one thread its slices run
//! one after the other. The parameter count and thread settings are printed to stderr first.
//!
//! With `COFL_TINY_TRAIN_DUMP=DIR` the bench also writes into DIR its initial weights
//! (`model.safetensors`), its batch (`batch.safetensors`), the losses and gradient norm of its
//! first step (`first_step.json`) and the weights after that step
//! (`after_step/model.safetensors`), for `tools/bench_train_torch.py --compare-rust DIR`, which
//! loads the same weights into the PyTorch model and checks that it computes the same step.

#![allow(clippy::unwrap_used)] // a bench on fixed, valid input

mod common;

use std::hint::black_box;
use std::time::Duration;

use cofl_model::optim::AdamWConfig;
use cofl_model::tiny_trainer::{HostBatch, TinyTrainer};
use criterion::{Criterion, SamplingMode};

// As the `cofl` binary: mimalloc keeps Candle's per-op buffers mapped instead of returning them
// to the kernel after every op.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Batch, queries, image side and text tokens of hinted-more.toml (32 = `max_text_len`).
const BATCH: usize = 16;
const QUERIES: usize = 128;
const SIZE: usize = 128;
const TEXT: usize = 32;
/// The vocabulary `cofl train` derives from the dataset's labels (hinted checkpoint: 123).
const VOCAB: usize = 123;
const LR: f64 = 4e-4;
const CLIP: f64 = 1.0;
const GOAL_WEIGHT: f64 = 0.2;

/// As `cofl`'s `main`: freed memory stays mapped (mimalloc's `mi_option_purge_delay`, index 15
/// of `mi_option_e`, set to -1), and Candle's element-wise pool has one thread unless the caller
/// chose a value (training runs one graph per core instead).
#[allow(unsafe_code)]
fn as_cofl_train() {
    // SAFETY: both run first in `main`, before criterion, Candle or rayon start any thread.
    unsafe {
        libmimalloc_sys::mi_option_set(15, -1);
        if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
            std::env::set_var("CANDLE_NUM_THREADS", "1");
        }
    }
}

/// A deterministic stream of uniform numbers in [0, 1) (xorshift64).
struct Uniform(u64);

impl Uniform {
    fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1)
    }

    fn next(&mut self) -> f32 {
        let s = &mut self.0;
        *s ^= *s << 13;
        *s ^= *s >> 7;
        *s ^= *s << 17;
        ((*s >> 11) as f64 / (1u64 << 53) as f64) as f32
    }
}

/// A valid batch of the training loop's shapes: pixels in [-1, 1), instructions of 6 to 13
/// tokens padded to 32, queries in [0, 1)², target velocities of speed 0 to 0.5 in any
/// direction, and each sample's goal spread over 1 to 4 of the 64 token cells.
fn synthetic_batch() -> HostBatch {
    let mut u = Uniform::new(2026);
    let pixels = (0..BATCH * 3 * SIZE * SIZE)
        .map(|_| u.next() * 2.0 - 1.0)
        .collect();
    let (mut ids, mut mask) = (Vec::new(), Vec::new());
    for i in 0..BATCH {
        let len = 6 + i % 8;
        for t in 0..TEXT {
            let real = t < len;
            ids.push(if real {
                2 + (u.next() * (VOCAB - 2) as f32) as u32
            } else {
                0
            });
            mask.push(if real { 1.0 } else { 0.0 });
        }
    }
    let queries = (0..BATCH * QUERIES * 2).map(|_| u.next()).collect();
    let mut targets = Vec::with_capacity(BATCH * QUERIES * 2);
    for _ in 0..BATCH * QUERIES {
        let speed = 0.5 * u.next();
        let angle = std::f32::consts::TAU * u.next();
        targets.extend([speed * angle.cos(), speed * angle.sin()]);
    }
    let cells = 64;
    let mut goal_grid = vec![0f32; BATCH * cells];
    for i in 0..BATCH {
        let n = 1 + i % 4;
        let first = (u.next() * (cells - n) as f32) as usize;
        for c in first..first + n {
            goal_grid[i * cells + c] = 1.0 / n as f32;
        }
    }
    HostBatch {
        batch: BATCH,
        size: SIZE,
        pixels,
        ids,
        mask,
        text_len: TEXT,
        queries,
        targets,
        num_queries: QUERIES,
        goal_grid,
        goal_weight: GOAL_WEIGHT,
        dense_goal: Vec::new(),
        dense_goal_weight: 0.0,
        semantic: Vec::new(),
        semantic_weight: 0.0,
        target_class: Vec::new(),
        target_weight: 0.0,
        semantic_balance: 0.0,
    }
}

/// The batch as named tensors (`pixels`, `ids` u32, `mask`, `queries`, `targets`, `goal_grid`).
fn save_batch(b: &HostBatch, path: &std::path::Path) {
    use candle_core::{Device, Tensor};
    let dev = &Device::Cpu;
    let (n, s, t, q) = (b.batch, b.size, b.text_len, b.num_queries);
    let cells = b.goal_grid.len() / n;
    let tensors = std::collections::HashMap::from([
        (
            "pixels",
            Tensor::from_slice(&b.pixels, (n, 3, s, s), dev).unwrap(),
        ),
        ("ids", Tensor::from_slice(&b.ids, (n, t), dev).unwrap()),
        ("mask", Tensor::from_slice(&b.mask, (n, t), dev).unwrap()),
        (
            "queries",
            Tensor::from_slice(&b.queries, (n, q, 2), dev).unwrap(),
        ),
        (
            "targets",
            Tensor::from_slice(&b.targets, (n, q, 2), dev).unwrap(),
        ),
        (
            "goal_grid",
            Tensor::from_slice(&b.goal_grid, (n, cells), dev).unwrap(),
        ),
    ]);
    candle_core::safetensors::save(&tensors, path).unwrap();
}

fn bench(c: &mut Criterion) {
    let optim = AdamWConfig {
        lr: LR,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 1e-5,
    };
    let mut trainer = TinyTrainer::new(
        &common::field_config(),
        &common::field_encoders(VOCAB),
        optim,
        13,
    )
    .unwrap();
    eprintln!("{}", trainer.model().summary());
    eprintln!("rust parameters: {}", trainer.param_count());
    eprintln!(
        "threads: rayon {}, candle matmul {}, CANDLE_NUM_THREADS={:?}",
        rayon::current_num_threads(),
        candle_core::utils::get_num_threads(),
        std::env::var("CANDLE_NUM_THREADS").ok()
    );
    let batch = synthetic_batch();
    let dump = std::env::var_os("COFL_TINY_TRAIN_DUMP").map(std::path::PathBuf::from);
    if let Some(dir) = &dump {
        trainer.save(dir, false).unwrap();
        save_batch(&batch, &dir.join("batch.safetensors"));
    }
    let first = trainer.train_step(&batch, LR, CLIP).unwrap();
    eprintln!(
        "first step: loss {:.4} (dir {:.4}, mag {:.4}, goal {:.4}), grad norm {:.3}",
        first.loss, first.loss_dir, first.loss_mag, first.loss_goal, first.grad_norm
    );
    if let Some(dir) = &dump {
        let stats = serde_json::json!({
            "loss_dir": first.loss_dir,
            "loss_mag": first.loss_mag,
            "loss_goal": first.loss_goal,
            "total": first.loss + GOAL_WEIGHT * first.loss_goal,
            "grad_norm": first.grad_norm,
        });
        std::fs::write(dir.join("first_step.json"), stats.to_string()).unwrap();
        trainer.save(&dir.join("after_step"), false).unwrap();
        eprintln!(
            "wrote the weights, the batch and the first step into {}",
            dir.display()
        );
    }

    let mut group = c.benchmark_group("tiny_train");
    // A step takes a few hundred milliseconds: the same iteration count in every sample.
    group
        .sampling_mode(SamplingMode::Flat)
        .sample_size(10)
        .warm_up_time(Duration::from_secs(3))
        .measurement_time(Duration::from_secs(15));
    // The fused AdamW pass against the composed one ("composed_adamw"), the rest of the step alike.
    for slices in [1usize, 2] {
        for composed in [false, true] {
            let name = if composed {
                "step_composed_adamw"
            } else {
                "step"
            };
            group.bench_function(format!("{name}/slices{slices}"), |b| {
                trainer.set_composed_optimizer(composed);
                b.iter(|| {
                    trainer
                        .train_step_parts(black_box(&batch), LR, CLIP, slices)
                        .unwrap()
                })
            });
        }
    }
    trainer.set_composed_optimizer(false);
    group.finish();
}

fn main() {
    as_cofl_train();
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
    c.final_summary();
}
