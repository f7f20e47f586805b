//! Training-path helpers that keep Candle's backward off its slow reductions.
//!
//! Candle's backward of a broadcast (`broadcast_add`, `broadcast_mul`, a matmul against a weight
//! broadcast over the batch) sums the gradient over the broadcast dimensions. When those are the
//! *leading* dimensions — a bias or a LayerNorm scale broadcast over `(batch, tokens)`, a weight
//! broadcast over the batch — its CPU reduction takes a per-element index computation, the
//! largest single cost of a tiny-preset training step. Here the same products are written so
//! that every such sum is a matrix product instead:
//!
//! - [`linear_2d`]: `x · Wᵀ + b` with `x` flattened to `(N, in)` (one GEMM, no broadcast weight)
//!   and the bias added as the rank-1 product `1ₙ · bᵀ`, whose gradient `1ₙᵀ · G` is a GEMM;
//! - [`expand_rows`]: a vector `(C)` repeated over `N` rows as `1ₙ · vᵀ`, for the scale and shift
//!   of a LayerNorm.
//!
//! The values are those of the broadcast forms up to rounding; `tests` pin the gradients.

use candle_core::{Result, Tensor};

/// `v` `(C)` repeated as the rows of an `(n, C)` matrix, as the product `1ₙ · vᵀ`.
pub fn expand_rows(v: &Tensor, n: usize) -> Result<Tensor> {
    let c = v.elem_count();
    Tensor::ones((n, 1), v.dtype(), v.device())?.matmul(&v.reshape((1, c))?)
}

/// `x · Wᵀ (+ b)` for `x` `(…, in)`, `w` `(out, in)`, `b` `(out)`: `(…, out)`.
pub fn linear_2d(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    let (out, inp) = w.dims2()?;
    let mut dims = x.dims().to_vec();
    let n = x.elem_count() / inp.max(1);
    let mut y = x.reshape((n, inp))?.matmul(&w.t()?)?;
    if let Some(b) = b {
        y = (y + expand_rows(b, n)?)?;
    }
    if let Some(last) = dims.last_mut() {
        *last = out;
    }
    y.reshape(dims)
}

/// `x ⊙ w + b` for `x` `(…, C)` and `w`, `b` `(C)`.
pub fn scale_shift(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    let c = w.elem_count();
    let dims = x.dims().to_vec();
    let n = x.elem_count() / c.max(1);
    let x2 = x.reshape((n, c))?;
    ((x2 * expand_rows(w, n)?)? + expand_rows(b, n)?)?.reshape(dims)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Var};

    fn close(a: &Tensor, b: &Tensor) -> f32 {
        let d = (a - b).unwrap().abs().unwrap().max_all().unwrap();
        d.to_scalar::<f32>().unwrap()
    }

    #[test]
    fn linear_2d_matches_the_broadcast_linear_with_its_gradients() {
        let x =
            Var::from_tensor(&crate::testing::randn(124, 0.0, 1.0, (3, 5, 7), DType::F32).unwrap())
                .unwrap();
        let w =
            Var::from_tensor(&crate::testing::randn(125, 0.0, 0.3, (4, 7), DType::F32).unwrap())
                .unwrap();
        let b = Var::from_tensor(&crate::testing::randn(126, 0.0, 0.3, 4, DType::F32).unwrap())
            .unwrap();
        let g = crate::testing::randn(127, 0.0, 1.0, (3, 5, 4), DType::F32).unwrap();
        let reference = candle_nn::Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone()));
        let y0 = candle_core::Module::forward(&reference, x.as_tensor()).unwrap();
        let y1 = linear_2d(x.as_tensor(), w.as_tensor(), Some(b.as_tensor())).unwrap();
        assert!(close(&y0, &y1) < 1e-5);
        let g0 = (&y0 * &g).unwrap().sum_all().unwrap().backward().unwrap();
        let g1 = (&y1 * &g).unwrap().sum_all().unwrap().backward().unwrap();
        for v in [&x, &w, &b] {
            let e = close(
                g0.get(v.as_tensor()).unwrap(),
                g1.get(v.as_tensor()).unwrap(),
            );
            assert!(e < 1e-5, "gradient differs by {e}");
        }
        let y2 = linear_2d(x.as_tensor(), w.as_tensor(), None).unwrap();
        assert_eq!(y2.dims(), &[3, 5, 4]);
    }

    #[test]
    fn scale_shift_matches_the_broadcast_form_with_its_gradients() {
        let x = Var::from_tensor(
            &crate::testing::randn(128, 0.0, 1.0, (2, 3, 4, 6), DType::F32).unwrap(),
        )
        .unwrap();
        let w = Var::from_tensor(&crate::testing::randn(129, 0.0, 1.0, 6, DType::F32).unwrap())
            .unwrap();
        let b = Var::from_tensor(&crate::testing::randn(130, 0.0, 1.0, 6, DType::F32).unwrap())
            .unwrap();
        let g = crate::testing::randn(131, 0.0, 1.0, (2, 3, 4, 6), DType::F32).unwrap();
        let y0 = x
            .as_tensor()
            .broadcast_mul(w.as_tensor())
            .unwrap()
            .broadcast_add(b.as_tensor())
            .unwrap();
        let y1 = scale_shift(x.as_tensor(), w.as_tensor(), b.as_tensor()).unwrap();
        assert!(close(&y0, &y1) < 1e-6);
        let g0 = (&y0 * &g).unwrap().sum_all().unwrap().backward().unwrap();
        let g1 = (&y1 * &g).unwrap().sum_all().unwrap().backward().unwrap();
        for v in [&x, &w, &b] {
            let e = close(
                g0.get(v.as_tensor()).unwrap(),
                g1.get(v.as_tensor()).unwrap(),
            );
            assert!(e < 1e-5, "gradient differs by {e}");
        }
    }
}
