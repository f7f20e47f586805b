//! Criterion benches of the inference path's convolutions at batch 1 (one view, 128² input):
//! the round-9 segmenter's layers and the whole segmenter, Candle's `conv2d` against
//! [`cofl_model::nn::conv::Conv`]'s im2col forward, and the two ways to lay out its GEMM
//! (`(O, K)·(K, N)`, the layer's, against `(N, K)·(K, O)`, the unfolded columns as the long side).
//!
//! ```text
//! RAYON_NUM_THREADS=1 cargo bench -p cofl-model --bench infer_ops
//! ```

#![allow(clippy::unwrap_used)] // a bench on fixed, valid input

mod common;

use std::hint::black_box;
use std::time::Duration;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use cofl_model::cofl::Activation;
use cofl_model::cofl::TinyEncoderConfig;
use cofl_model::cofl::segment::Segmenter;
use cofl_model::nn::conv::{Conv, Im2Col};
use cofl_model::predictor::{HostInput, Predictor, TinyPredictor};
use cofl_rollout::FlowField;
use criterion::{Criterion, criterion_group, criterion_main};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("infer_ops");
    group.sample_size(30);
    group.measurement_time(Duration::from_secs(3));
    let dev = Device::Cpu;
    // (name, C, O, side, stride): the segmenter's [24, 48, 64, 96, 128] stages at 128² and its head.
    for (name, ci, co, side, s) in [
        ("down0_3to24_s2", 3, 24, 128, 2),
        ("block0_24_64", 24, 24, 64, 1),
        ("down1_24to48_s2", 24, 48, 64, 2),
        ("block1_48_32", 48, 48, 32, 1),
        ("down2_48to64_s2", 48, 64, 32, 2),
        ("block2_64_16", 64, 64, 16, 1),
    ] {
        let x = Tensor::randn(0f32, 1.0, (1, ci, side, side), &dev).unwrap();
        let w = Tensor::randn(0f32, 0.1, (co, ci, 3, 3), &dev).unwrap();
        let b = Tensor::randn(0f32, 0.1, co, &dev).unwrap();
        let conv = Conv::new(w.clone(), Some(b.clone()), s, 1);
        group.bench_function(format!("conv/{name}/candle"), |bch| {
            bch.iter(|| black_box(conv.forward_reference(&x).unwrap()))
        });
        group.bench_function(format!("conv/{name}/im2col"), |bch| {
            bch.iter(|| black_box(conv.forward(&x).unwrap()))
        });
        let op = Im2Col::new(ci, side, side, 3, s, 1, true).unwrap();
        let wm = Tensor::cat(
            &[
                w.reshape((co, ci * 9)).unwrap(),
                b.reshape((co, 1)).unwrap(),
            ],
            1,
        )
        .unwrap()
        .t()
        .unwrap()
        .contiguous()
        .unwrap();
        let out = (side + 2 - 3) / s + 1;
        group.bench_function(format!("conv/{name}/im2col_nk_ko"), |bch| {
            bch.iter(|| {
                let cols = x.apply_op1_no_bwd(&op).unwrap();
                let y = cols.t().unwrap().matmul(&wm).unwrap(); // (N, O)
                black_box(
                    y.reshape((1, out, out, co))
                        .unwrap()
                        .permute((0, 3, 1, 2))
                        .unwrap()
                        .contiguous()
                        .unwrap(),
                )
            })
        });
    }
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
    let seg = Segmenter::new(&[24, 48, 64, 96, 128], 42, Activation::Relu, 1, vb).unwrap();
    let img = Tensor::randn(0f32, 1.0, (1, 3, 128, 128), &dev).unwrap();
    group.bench_function("segmenter/24-48-64-96-128/b1", |bch| {
        bch.iter(|| black_box(seg.forward(&img).unwrap()))
    });
    pipeline(&mut group);
    group.finish();
}

/// The shipped pipeline's two models (random weights, the shipped sizes): the hinted field's
/// context, the grounder's goal distribution without and with the segmenter (an instruction of
/// 8 tokens padded to 32, as the tokenizer gives it), and the field's queries by batch size.
fn pipeline(group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>) {
    let cfg = common::field_config();
    let hinted = common::field_encoders(123);
    let grounder = TinyEncoderConfig {
        pixel_channels: 32,
        semantic_classes: 42,
        target_mask: true,
        goal_grounder: 32,
        ..hinted.clone()
    };
    let segmented = TinyEncoderConfig {
        segmenter_channels: vec![24, 48, 64, 96, 128],
        ..grounder.clone()
    };
    let pixels: Vec<f32> = (0..3 * 128 * 128)
        .map(|i| ((i * 7919) % 255) as f32 / 255.0 - 0.5)
        .collect();
    let padded: Vec<u32> = (0..32).map(|i| if i < 8 { 5 + i } else { 0 }).collect();
    let mask: Vec<f32> = (0..32).map(|i| if i < 8 { 1.0 } else { 0.0 }).collect();
    let input = HostInput {
        size: 128,
        pixels: &pixels,
        ids: &padded,
        mask: &mask,
    };
    let h = TinyPredictor::random(&cfg, &hinted, 128, 1).unwrap();
    // The lazy rollout's field queries: a few new grid nodes per call.
    let mut field = h.field(&input).unwrap();
    for q in [1usize, 2, 4, 6, 8, 16, 100] {
        let pts: Vec<[f64; 2]> = (0..q)
            .map(|i| [(i as f64 * 0.37) % 1.0, (i as f64 * 0.61) % 1.0])
            .collect();
        let mut out = vec![[0.0; 2]; q];
        group.bench_function(format!("pipeline/hinted_query/q{q}"), |bch| {
            bch.iter(|| field.query(black_box(&pts), &mut out).unwrap())
        });
    }
    group.bench_function("pipeline/hinted_context", |bch| {
        bch.iter(|| black_box(h.field(&input).unwrap()))
    });
    for (name, enc) in [("grounder", &grounder), ("grounder_segmenter", &segmented)] {
        let g = TinyPredictor::random(&cfg, enc, 128, 2).unwrap();
        group.bench_function(format!("pipeline/{name}_goal"), |bch| {
            bch.iter(|| black_box(g.goal_distribution(&input).unwrap()))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
