//! Candle's backward pass against central finite differences, in f64.
//!
//! The workspace builds candle-core with a patched gradient accumulation (the first gradient of
//! a tensor is stored directly instead of added into zeros; `vendor/README.md`). This test pins
//! that the gradients are still those of the function: one graph with fan-out (a tensor read by
//! several ops, so its gradient is a real sum), subtraction and negation (the rules that
//! accumulate with a minus sign), division, broadcasting, reductions, narrowing and
//! concatenation, gathering, transposition, and the activations and normalisations the models
//! use. Whatever the crate graph resolves candle-core to, the same checks hold.

use candle_core::{D, DType, Device, Result, Tensor, Var};

/// A deterministic stream of numbers in (-1, 1) (xorshift64), so the test needs no RNG crate.
fn values(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        })
        .collect()
}

/// The scalar function of the parameters (x: (4, 5), w1: (5, 6), bias: (6,), w2: (6, 3)).
fn loss(x: &Tensor, w1: &Tensor, bias: &Tensor, w2: &Tensor) -> Result<Tensor> {
    let h = x.matmul(w1)?.broadcast_add(bias)?;
    // h has four consumers: relu, exp, sqr and the maximum below.
    let a = h.relu()?;
    let b = (h.exp()? * 0.1)?;
    let c = ((&a + &b)? - (h.sqr()? * 0.05)?)?;
    let c = c.maximum(&(&h * 0.5)?)?;
    // Row normalisation: broadcast division by a reduced, square-rooted norm.
    let norm = (c.sqr()?.sum_keepdim(1)? + 1.0)?.sqrt()?;
    let d = c.broadcast_div(&norm)?;
    let e = d.matmul(w2)?;
    // Overlapping narrows concatenated: the middle column's gradient is a sum of two.
    let g = Tensor::cat(&[e.narrow(1, 0, 2)?, e.narrow(1, 1, 2)?], 1)?;
    let ids = Tensor::new(&[3u32, 0, 3, 1], x.device())?;
    let sel = g.index_select(&ids, 0)?;
    let t1 = (sel.tanh()? * sel.gelu_erf()?)?.sum_all()?;
    // The differentiable softmax the models train with (`softmax_last_dim` has no backward).
    let soft = candle_nn::ops::softmax(&e.t()?, D::Minus1)?;
    let t2 = soft.sqr()?.mean_all()?;
    // A layer norm written as the models write it, over the last dimension.
    let mean = e.mean_keepdim(D::Minus1)?;
    let centred = e.broadcast_sub(&mean)?;
    let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
    let ln = centred.broadcast_div(&(var + 1e-5)?.sqrt()?)?;
    let t3 = (ln.silu()? / 3.0)?.sum_all()?;
    // x read again (fan-out of a leaf), and a subtraction whose right side is a parameter.
    let t4 = (x.sqr()?.sum_all()? * 0.01)?;
    let t5 = (w2.sum_all()? - w1.abs()?.sum_all()?)?;
    let t6 = ((&a - &b)?.neg()?.sum_all()? * 0.02)?;
    t1 + t2 + t3 + t4 + t5 + t6
}

#[test]
fn backward_matches_central_differences() -> Result<()> {
    let dev = Device::Cpu;
    let shapes: [&[usize]; 4] = [&[4, 5], &[5, 6], &[6], &[6, 3]];
    let vars = shapes
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let n = s.iter().product();
            Var::from_tensor(&Tensor::from_vec(values(n, i as u64 + 1), *s, &dev)?)
        })
        .collect::<Result<Vec<_>>>()?;
    let eval =
        |ts: &[Tensor]| -> Result<f64> { loss(&ts[0], &ts[1], &ts[2], &ts[3])?.to_scalar::<f64>() };
    let base: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let grads = loss(&base[0], &base[1], &base[2], &base[3])?.backward()?;

    let eps = 1e-6;
    let mut worst = 0f64;
    for (k, var) in vars.iter().enumerate() {
        let grad = grads
            .get(var.as_tensor())
            .expect("every parameter has a gradient");
        assert_eq!(grad.dims(), var.dims());
        assert_eq!(grad.dtype(), DType::F64);
        let analytic = grad.flatten_all()?.to_vec1::<f64>()?;
        let flat = var.as_tensor().flatten_all()?.to_vec1::<f64>()?;
        for i in 0..flat.len() {
            let at = |delta: f64| -> Result<f64> {
                let mut p = flat.clone();
                p[i] += delta;
                let mut ts = base.clone();
                ts[k] = Tensor::from_vec(p, var.dims(), &dev)?;
                eval(&ts)
            };
            let numeric = (at(eps)? - at(-eps)?) / (2.0 * eps);
            let err = (analytic[i] - numeric).abs() / numeric.abs().max(1.0);
            worst = worst.max(err);
            assert!(
                err < 1e-6,
                "parameter {k} element {i}: backward {} against central difference {numeric}",
                analytic[i]
            );
        }
    }
    assert!(worst.is_finite());
    Ok(())
}

/// A tensor with a single consumer gets exactly the gradient that reaches it, and one read twice
/// gets the sum of both (the two paths of the patched accumulation).
#[test]
fn single_and_shared_consumers() -> Result<()> {
    let dev = Device::Cpu;
    let x = Var::new(&[1.5f32, -2.0, 0.25], &dev)?;
    let once = (x.as_tensor() * 3.0)?.sum_all()?.backward()?;
    let g = once.get(x.as_tensor()).unwrap().to_vec1::<f32>()?;
    assert_eq!(g, vec![3.0, 3.0, 3.0]);
    let twice = ((x.as_tensor() * 3.0)? - x.as_tensor().sqr()?)?
        .sum_all()?
        .backward()?;
    let g = twice.get(x.as_tensor()).unwrap().to_vec1::<f32>()?;
    assert_eq!(g, vec![3.0 - 3.0, 3.0 + 4.0, 3.0 - 0.5]);
    // Subtracting a leaf: its gradient is negated, not lost.
    let sub = (Tensor::zeros(3, DType::F32, &dev)? - x.as_tensor())?
        .sum_all()?
        .backward()?;
    let g = sub.get(x.as_tensor()).unwrap().to_vec1::<f32>()?;
    assert_eq!(g, vec![-1.0, -1.0, -1.0]);
    Ok(())
}
