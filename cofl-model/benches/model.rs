//! Criterion benches of the paper-configuration CoFL network in Candle (f32, CPU, B = 1):
//! the head (query decoder + magnitude/direction heads) on a 100×100 query grid (Q = 10 000)
//! against a precomputed context of 196 visual tokens, and the fusion stack on Nv = 196 visual
//! tokens and Nt = 64 text tokens (+ the pooled global token).
//!
//! ```text
//! cargo bench -p cofl-model --bench model
//! python3 tools/bench_model_torch.py   # the PyTorch peer, same architecture
//! ```
//! The parameter counts and Candle's thread count are printed to stderr before the timings.
//! Candle's matmuls use `RAYON_NUM_THREADS` threads (default: the number of physical cores).

#![allow(clippy::unwrap_used)] // a bench on fixed, valid input

use std::hint::black_box;
use std::time::Duration;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use cofl_model::cofl::{CoflConfig, CoflModel, frozen_var_builder, seeded_var_builder};
use criterion::{Criterion, criterion_group, criterion_main};

// As the `cofl` binary: mimalloc keeps Candle's per-op buffers mapped instead of returning them
// to the kernel after every op.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// As the `cofl` binary: freed memory stays mapped (mimalloc's `mi_option_purge_delay`, index 15
/// of `mi_option_e`, set to -1), so reused buffers cost no page faults.
#[allow(unsafe_code)]
fn keep_freed_memory() {
    // SAFETY: `mi_option_set` is not thread-safe; it runs at the start of the first bench, before
    // Candle or criterion start any thread.
    unsafe { libmimalloc_sys::mi_option_set(15, -1) }
}

const NV: usize = 196;
const NT: usize = 64;
const GRID: usize = 100;

/// A deterministic pseudo-random f32 tensor in [-1, 1).
fn pseudo_random(shape: &[usize], seed: u64) -> Tensor {
    let n: usize = shape.iter().product();
    let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let v: Vec<f32> = (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) as f32
        })
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// The node centres of a g×g grid over [0, 1]²: (1, g², 2).
fn grid_points(g: usize) -> Tensor {
    let v: Vec<f32> = (0..g * g)
        .flat_map(|i| {
            let (r, c) = (i / g, i % g);
            [(c as f32 + 0.5) / g as f32, (r as f32 + 0.5) / g as f32]
        })
        .collect();
    Tensor::from_vec(v, (1, g * g, 2), &Device::Cpu).unwrap()
}

fn bench(c: &mut Criterion) {
    keep_freed_memory();
    let cfg = CoflConfig::paper();
    let varmap = VarMap::new();
    let vb = seeded_var_builder(&varmap, 0, DType::F32, &Device::Cpu);
    CoflModel::new(&cfg, vb).unwrap();
    // Inference, as a loaded checkpoint: frozen weights (no autograd graph, fused kernels).
    let frozen = frozen_var_builder(&varmap, DType::F32, &Device::Cpu).unwrap();
    let model = CoflModel::new(&cfg, frozen).unwrap();
    eprintln!("{}", model.summary());
    eprintln!(
        "candle threads: {} (RAYON_NUM_THREADS={:?})",
        candle_core::utils::get_num_threads(),
        std::env::var("RAYON_NUM_THREADS").ok()
    );

    let vision = pseudo_random(&[1, NV, cfg.vision_hidden_size], 1);
    let text = pseudo_random(&[1, NT, cfg.text_hidden_size], 2);
    let pooled = pseudo_random(&[1, cfg.text_hidden_size], 3);
    let context = model.context(&vision, &text, &pooled, None).unwrap();
    let points = grid_points(GRID);
    let q = GRID * GRID;

    let mut group = c.benchmark_group("cofl_paper");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(3))
        .measurement_time(Duration::from_secs(20));

    group.bench_function("fusion/nv196_nt64", |b| {
        b.iter(|| {
            model
                .context(black_box(&vision), &text, &pooled, None)
                .unwrap()
        })
    });

    // The whole head from C: keys/values of C projected in the call (as `decode`).
    group.bench_function(format!("head/decode/q{q}"), |b| {
        b.iter(|| model.decode(black_box(&points), &context).unwrap().velocity)
    });

    // Keys/values projected once per context (as `ContextField`).
    let decoder = model.decoder();
    let prepared = decoder.prepare(&context).unwrap();
    group.bench_function(format!("head/forward_prepared/q{q}"), |b| {
        b.iter(|| {
            decoder
                .forward_prepared(black_box(&points), &prepared)
                .unwrap()
                .velocity
        })
    });

    // The head's largest matrix product alone (the FFN's first layer on the whole grid), as
    // `Linear` computes it: the peer of the GEMM kernel behind every other number here.
    let mm_x = pseudo_random(&[1, q, cfg.hidden_size], 21);
    let mm_w = pseudo_random(&[cfg.intermediate_size, cfg.hidden_size], 22);
    group.bench_function(
        format!("matmul/{q}x{}x{}", cfg.hidden_size, cfg.intermediate_size),
        |b| {
            b.iter(|| {
                black_box(&mm_x)
                    .matmul(&mm_w.broadcast_left(1).unwrap().t().unwrap())
                    .unwrap()
            })
        },
    );

    for chunk in [1024, 4096] {
        group.bench_function(format!("head/forward_prepared_chunk{chunk}/q{q}"), |b| {
            b.iter(|| {
                let mut start = 0;
                let mut outs = Vec::new();
                while start < q {
                    let n = chunk.min(q - start);
                    let pts = points.narrow(1, start, n).unwrap();
                    outs.push(decoder.forward_prepared(&pts, &prepared).unwrap().velocity);
                    start += n;
                }
                Tensor::cat(&outs, 1).unwrap()
            })
        });
    }
    group.finish();
}

/// One training step of the paper-configuration head (fusion stack + query decoder, d = 768) on
/// cached frozen-SigLIP features: forward, backward and AdamW, B = 4 examples of the paper
/// preset's 1000 queries each. Samples/s = 4 / step time.
fn bench_train(c: &mut Criterion) {
    use cofl_model::optim::AdamWConfig;
    use cofl_model::paper_trainer::{FeatureBatch, HeadTrainer};
    let cfg = CoflConfig::paper();
    let (b, nq) = (4, 1000);
    let mut trainer = HeadTrainer::new(
        &cfg,
        AdamWConfig {
            lr: 1e-4,
            weight_decay: 1e-5,
            ..AdamWConfig::default()
        },
        0,
    )
    .unwrap();
    let host = |t: Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let batch = FeatureBatch {
        batch: b,
        vision: host(pseudo_random(&[b, NV, cfg.vision_hidden_size], 11)),
        nv: NV,
        text: host(pseudo_random(&[b, NT, cfg.text_hidden_size], 12)),
        nt: NT,
        pooled: host(pseudo_random(&[b, cfg.text_hidden_size], 13)),
        queries: host(pseudo_random(&[b, nq, 2], 14).affine(0.5, 0.5).unwrap()),
        targets: host(pseudo_random(&[b, nq, 2], 15)),
        num_queries: nq,
    };
    let mut group = c.benchmark_group("cofl_paper_train");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(3))
        .measurement_time(Duration::from_secs(30));
    group.bench_function(format!("step/b{b}_q{nq}"), |bch| {
        bch.iter(|| trainer.train_step(black_box(&batch), 1e-4, 1.0).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench, bench_train);
criterion_main!(benches);
