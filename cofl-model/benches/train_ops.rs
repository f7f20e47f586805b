//! Criterion benches of the training path's hand-written pieces against Candle's own ops, one
//! forward and backward each, at the tiny preset's shapes (batch 16, 128² input: stride-4 maps of
//! 32 × 32):
//!
//! - `conv/…`: [`cofl_model::nn::conv::Conv`] (im2col + one GEMM, GEMM backward) against Candle's
//!   `conv2d` (direct `conv_transpose2d` and whole-gradient-kernel backward);
//! - `linear/…`, `scale_shift/…`: [`cofl_model::nn::rows`] (bias and LayerNorm affine as rank-1
//!   GEMMs) against Candle's `Linear` and broadcast ops, whose backward sums over leading
//!   dimensions element by element.
//!
//! ```text
//! RAYON_NUM_THREADS=1 cargo bench -p cofl-model --bench train_ops
//! ```

#![allow(clippy::unwrap_used)] // a bench on fixed, valid input

use std::hint::black_box;
use std::time::Duration;

use candle_core::{Device, Module, Tensor, Var};
use cofl_model::dp::unet::Conv1d;
use cofl_model::nn::conv::Conv;
use cofl_model::nn::rows::{linear_2d, scale_shift};
use criterion::{Criterion, criterion_group, criterion_main};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn var(shape: &[usize], std: f32) -> Var {
    Var::from_tensor(&Tensor::randn(0f32, std, shape, &Device::Cpu).unwrap()).unwrap()
}

/// Forward, a fixed linear loss, backward.
fn step(y: &Tensor, g: &Tensor) {
    let grads = (y * g).unwrap().sum_all().unwrap().backward().unwrap();
    black_box(grads);
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("train_ops");
    group.sample_size(20);
    group.measurement_time(Duration::from_secs(4));
    // (name, C, O, side, k, stride, padding): the grounder's convolutions, a residual block at
    // stride 4, the CNN's strided stages.
    for (name, ci, co, side, k, s, p) in [
        ("grounder_in_39x32", 39, 32, 32, 3, 1, 1),
        ("block_32x32", 32, 32, 32, 3, 1, 1),
        ("stage_32to64_s2", 32, 64, 32, 3, 2, 1),
        ("stem_4x4_s4", 3, 32, 128, 4, 4, 0),
    ] {
        let x = var(&[16, ci, side, side], 1.0);
        let w = var(&[co, ci, k, k], 0.1);
        let b = var(&[co], 0.1);
        let conv = Conv::new(w.as_tensor().clone(), Some(b.as_tensor().clone()), s, p);
        let out = (side + 2 * p - k) / s + 1;
        let g = Tensor::randn(0f32, 1.0, (16, co, out, out), &Device::Cpu).unwrap();
        group.bench_function(format!("conv/{name}/candle"), |bch| {
            bch.iter(|| step(&conv.forward_reference(x.as_tensor()).unwrap(), &g))
        });
        group.bench_function(format!("conv/{name}/im2col"), |bch| {
            bch.iter(|| step(&conv.forward(x.as_tensor()).unwrap(), &g))
        });
    }
    // The tiny DP-C U-Net's 1-D convolutions (batch 16, T = 100, kernel 5; the stride-2
    // downsampling has kernel 3).
    for (name, ci, co, l, k, s) in [
        ("unet_in_2to32_l100", 2, 32, 100, 5, 1),
        ("unet_block_64_l50", 64, 64, 50, 5, 1),
        ("unet_down_32_l100_s2", 32, 32, 100, 3, 2),
    ] {
        let x = var(&[16, ci, l], 1.0);
        let conv = Conv1d::new(
            var(&[co, ci, k], 0.1).as_tensor().clone(),
            var(&[co], 0.1).as_tensor().clone(),
            s,
        );
        let g = Tensor::randn(0f32, 1.0, (16, co, l / s), &Device::Cpu).unwrap();
        group.bench_function(format!("unet_conv/{name}/candle"), |bch| {
            bch.iter(|| step(&conv.forward_reference(x.as_tensor()).unwrap(), &g))
        });
        group.bench_function(format!("unet_conv/{name}/matmul"), |bch| {
            bch.iter(|| step(&conv.forward(x.as_tensor()).unwrap(), &g))
        });
    }
    // The pixel path's per-cell linear layers: (16, 32, 32, 32) → 32.
    let x = var(&[16, 32, 32, 32], 1.0);
    let w = var(&[32, 32], 0.2);
    let b = var(&[32], 0.2);
    let g = Tensor::randn(0f32, 1.0, (16, 32, 32, 32), &Device::Cpu).unwrap();
    let linear = candle_nn::Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone()));
    group.bench_function("linear/pixel_16x32x32x32/candle", |bch| {
        bch.iter(|| step(&linear.forward(x.as_tensor()).unwrap(), &g))
    });
    group.bench_function("linear/pixel_16x32x32x32/rows", |bch| {
        bch.iter(|| {
            step(
                &linear_2d(x.as_tensor(), w.as_tensor(), Some(b.as_tensor())).unwrap(),
                &g,
            )
        })
    });
    let sc = var(&[32], 1.0);
    group.bench_function("scale_shift/pixel_16x32x32x32/candle", |bch| {
        bch.iter(|| {
            let y = x.as_tensor().broadcast_mul(sc.as_tensor()).unwrap();
            step(&y.broadcast_add(b.as_tensor()).unwrap(), &g)
        })
    });
    group.bench_function("scale_shift/pixel_16x32x32x32/rows", |bch| {
        bch.iter(|| {
            step(
                &scale_shift(x.as_tensor(), sc.as_tensor(), b.as_tensor()).unwrap(),
                &g,
            )
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
