//! Criterion bench of the SigLIP 2 base vision tower (patch 16, 224 × 224, f32, CPU, one image):
//! ours against candle-transformers' SigLIP on the same weights (the second parity oracle of
//! `tests/siglip.rs`), so the choice to keep our towers rests on a measurement.
//!
//! ```text
//! cargo bench -p cofl-model --bench siglip
//! ```

#![allow(clippy::unwrap_used)] // a bench on fixed, valid input

use std::collections::HashMap;
use std::hint::black_box;
use std::time::Duration;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use candle_transformers::models::siglip as ct;
use cofl_model::cofl::seeded_var_builder;
use cofl_model::siglip::{SiglipConfig, SiglipVisionModel};
use criterion::{Criterion, criterion_group, criterion_main};

// As the `cofl` binary: mimalloc keeps Candle's per-op buffers mapped.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn bench(c: &mut Criterion) {
    let dev = Device::Cpu;
    let cfg = SiglipConfig::siglip2_base_patch16_224().vision_config;
    let varmap = VarMap::new();
    SiglipVisionModel::new(
        &cfg,
        seeded_var_builder(&varmap, 0, DType::F32, &dev).pp("vision_model"),
    )
    .unwrap();
    let weights: HashMap<String, Tensor> = varmap
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
        .collect();
    let ours = SiglipVisionModel::new(
        &cfg,
        VarBuilder::from_tensors(weights.clone(), DType::F32, &dev).pp("vision_model"),
    )
    .unwrap();
    let theirs = ct::VisionModel::new(
        &ct::Config::base_patch16_224().vision_config,
        true,
        VarBuilder::from_tensors(weights, DType::F32, &dev).pp("vision_model"),
    )
    .unwrap();
    let pixels = Tensor::randn(0f32, 1.0, (1, 3, 224, 224), &dev).unwrap();
    let a = ours.forward(&pixels).unwrap().pooler_output.unwrap();
    let b = theirs.forward(&pixels).unwrap();
    let diff: f32 = (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar()
        .unwrap();
    eprintln!(
        "pooled output, ours vs candle-transformers: max |Δ| = {diff:.2e}; candle threads: {}",
        candle_core::utils::get_num_threads()
    );

    let mut group = c.benchmark_group("siglip2_base_vision");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(3))
        .measurement_time(Duration::from_secs(15));
    group.bench_function("ours/b1", |bch| {
        bch.iter(|| ours.forward(black_box(&pixels)).unwrap())
    });
    group.bench_function("candle_transformers/b1", |bch| {
        bch.iter(|| theirs.forward(black_box(&pixels)).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
