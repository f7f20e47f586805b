//! Seeded inputs and weights for the unit tests: Candle's CPU generator cannot be seeded, so a
//! test drawing from it sees new numbers on every run (and a property such as "every gradient is
//! non-zero" can fail by chance, behind a ReLU). These draw from ChaCha8 instead.

use candle_core::{DType, Device, Result, Shape, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{RngExt, SeedableRng};

/// Normal samples `N(mean, std²)` of `shape` from `seed`, as `dtype` on the CPU.
pub(crate) fn randn(
    seed: u64,
    mean: f64,
    std: f64,
    shape: impl Into<Shape>,
    dtype: DType,
) -> Result<Tensor> {
    let shape = shape.into();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let v: Vec<f64> = crate::dp::schedule::gaussian(&mut rng, shape.elem_count())
        .into_iter()
        .map(|z| mean + std * f64::from(z))
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu)?.to_dtype(dtype)
}

/// Uniform samples in `[lo, hi)` of `shape` from `seed`, as `dtype` on the CPU.
pub(crate) fn uniform(
    seed: u64,
    lo: f64,
    hi: f64,
    shape: impl Into<Shape>,
    dtype: DType,
) -> Result<Tensor> {
    let shape = shape.into();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let v: Vec<f64> = (0..shape.elem_count())
        .map(|_| lo + (hi - lo) * rng.random::<f64>())
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu)?.to_dtype(dtype)
}

/// A [`VarBuilder`] over `vm` whose new variables come from `seed` (see
/// [`crate::nn::seeded_var_builder`]).
pub(crate) fn var_builder(vm: &VarMap, seed: u64, dtype: DType) -> VarBuilder<'static> {
    crate::nn::seeded_var_builder(vm, seed, dtype, &Device::Cpu)
}
