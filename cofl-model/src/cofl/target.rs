//! The tiny preset's target mask: an explicit binding of the instruction to the view.
//!
//! The instruction's pooled embedding predicts the target's category (`category`, trained with a
//! cross-entropy against the sample's target label), the pixel path's semantic head predicts the
//! category of every stride-4 cell, and their product is the probability that a cell shows the
//! instructed category:
//!
//! ```text
//! M[b, cell] = Σ_k softmax(S[b, cell])_k · softmax(T[b])_k
//! ```
//!
//! The binding is structural (no layer has to learn to match a word to a look), so once both
//! factor heads are trained — simple supervised tasks — `M` marks the target. It reaches the
//! decoder twice: every context token adds `token([mean M, max M] over its cell)` and the
//! pixel-aligned query map adds `query(M)`, both zero-initialised so a model warm-started from
//! one without the mask starts as that model.

use candle_core::{D, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::nn::layers::{Dense, linear};

/// The category head and the two zero-initialised injections. Keys `category`, `token`, `query`.
#[derive(Debug, Clone)]
pub struct TargetMask {
    category: Dense,
    token: Dense,
    query: Dense,
}

/// What the target mask computes for a batch.
#[derive(Debug, Clone)]
pub struct TargetOutput {
    /// Category logits of the instruction: (B, K).
    pub category_logits: Tensor,
    /// The mask over the stride-4 cells, row-major: (B, H4·W4), values in [0, 1].
    pub mask: Tensor,
    /// The semantic head's class distribution of every stride-4 cell: (B, H4·W4, K).
    pub cells: Tensor,
}

fn zero_dense(n_in: usize, n_out: usize, vb: VarBuilder) -> Result<Dense> {
    Dense::new(
        vb.get_with_hints((n_out, n_in), "weight", Init::Const(0.0))?,
        Some(vb.get_with_hints(n_out, "bias", Init::Const(0.0))?),
    )
}

impl TargetMask {
    /// A mask over `classes` semantic classes from `text_dim`-wide pooled text, injected into
    /// `d`-wide tokens and query features.
    pub fn new(text_dim: usize, classes: usize, d: usize, vb: VarBuilder) -> Result<Self> {
        if classes == 0 {
            candle_core::bail!("the target mask needs a semantic head (semantic_classes > 0)");
        }
        Ok(Self {
            category: linear(text_dim, classes, vb.pp("category"))?,
            token: zero_dense(2, d, vb.pp("token"))?,
            query: zero_dense(1, d, vb.pp("query"))?,
        })
    }

    /// Trainable scalars.
    pub fn param_count(&self) -> usize {
        self.category.param_count() + self.token.param_count() + self.query.param_count()
    }

    /// pooled: (B, Dt), semantic_logits: (B, N4, K) → the category logits and the mask.
    pub fn forward(&self, pooled: &Tensor, semantic_logits: &Tensor) -> Result<TargetOutput> {
        let category_logits = self.category.forward(pooled)?; // (B, K)
        let (b, _, k) = semantic_logits.dims3()?;
        if category_logits.dim(1)? != k {
            candle_core::bail!(
                "{} target categories for a semantic head of {k} classes",
                category_logits.dim(1)?
            );
        }
        let cells = candle_nn::ops::softmax(semantic_logits, D::Minus1)?;
        let words = candle_nn::ops::softmax(&category_logits, D::Minus1)?.reshape((b, k, 1))?;
        let mask = cells.matmul(&words)?.squeeze(D::Minus1)?; // (B, N4)
        Ok(TargetOutput {
            category_logits,
            mask,
            cells,
        })
    }

    /// The context tokens (B, g², d) plus the injection of the mask (B, H4·W4) of an
    /// `h4 × w4` grid, pooled to the tokens' `g × g` cells (mean and max).
    pub fn inject_tokens(&self, context: &Tensor, mask: &Tensor, h4: usize) -> Result<Tensor> {
        let (b, n, _) = context.dims3()?;
        let g = (n as f64).sqrt().round() as usize;
        let w4 = mask.dim(1)? / h4.max(1);
        if g * g != n || h4 == 0 || h4 * w4 != mask.dim(1)? || h4 % g != 0 || w4 % g != 0 {
            candle_core::bail!(
                "a {h4}×{w4} target mask does not pool onto {n} context tokens in whole cells"
            );
        }
        let (fh, fw) = (h4 / g, w4 / g);
        let cells = mask
            .reshape((b, g, fh, g, fw))?
            .permute((0, 1, 3, 2, 4))?
            .contiguous()?
            .reshape((b, n, fh * fw))?;
        let pooled = Tensor::cat(
            &[
                cells.mean_keepdim(D::Minus1)?,
                cells.max_keepdim(D::Minus1)?,
            ],
            2,
        )?;
        context + self.token.forward(&pooled)?
    }

    /// The pixel path's query map (B, H4, W4, d) plus the injection of the mask (B, H4·W4).
    pub fn inject_queries(&self, query_map: &Tensor, mask: &Tensor) -> Result<Tensor> {
        let (b, h4, w4, _) = query_map.dims4()?;
        query_map + self.query.forward(&mask.reshape((b, h4, w4, 1))?)?
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    fn mask_of(vm: &VarMap) -> Result<TargetMask> {
        let vb = crate::testing::var_builder(vm, 13, DType::F64);
        TargetMask::new(3, 4, 5, vb)
    }

    /// Brute force: the mask is the probability that a cell's class equals the instruction's.
    #[test]
    fn mask_is_the_probability_of_the_same_class() -> Result<()> {
        let dev = Device::Cpu;
        let tm = mask_of(&VarMap::new())?;
        let pooled = Tensor::from_vec(vec![0.3f64, -1.0, 0.7], (1, 3), &dev)?;
        let s: Vec<f64> = (0..2 * 4)
            .map(|i| ((i * 5) % 7) as f64 * 0.4 - 1.0)
            .collect();
        let sem = Tensor::from_vec(s.clone(), (1, 2, 4), &dev)?;
        let out = tm.forward(&pooled, &sem)?;
        let t = out.category_logits.flatten_all()?.to_vec1::<f64>()?;
        let soft = |z: &[f64]| {
            let e: Vec<f64> = z.iter().map(|v| v.exp()).collect();
            let sum: f64 = e.iter().sum();
            e.into_iter().map(|v| v / sum).collect::<Vec<_>>()
        };
        let pt = soft(&t);
        let got = out.mask.flatten_all()?.to_vec1::<f64>()?;
        for cell in 0..2 {
            let ps = soft(&s[cell * 4..(cell + 1) * 4]);
            let want: f64 = ps.iter().zip(&pt).map(|(a, b)| a * b).sum();
            assert!((got[cell] - want).abs() < 1e-12, "{} vs {want}", got[cell]);
        }
        Ok(())
    }

    /// The injections start at zero (a warm start is the loaded model), and pooling reads the mean
    /// and the max of each token's own cells.
    #[test]
    fn injections_start_at_zero_and_pool_each_tokens_cells() -> Result<()> {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let tm = mask_of(&vm)?;
        let ctx = crate::testing::randn(104, 0.0, 1.0, (1, 4, 5), DType::F64)?;
        // A 4 × 4 mask onto 2 × 2 tokens: only cell (row 3, col 0) is set.
        let mut m = vec![0f64; 16];
        m[3 * 4] = 0.8;
        let mask = Tensor::from_vec(m, (1, 16), &dev)?;
        let same = tm.inject_tokens(&ctx, &mask, 4)?;
        assert_eq!(
            (same - &ctx)?.abs()?.sum_all()?.to_scalar::<f64>()?,
            0.0,
            "zero-initialised"
        );
        // Make token(x) = x[0] + 10·x[1] in channel 0 and look at the token sums.
        for (name, var) in vm.data().lock().unwrap().iter() {
            if name == "token.weight" {
                let mut w = vec![0f64; 10];
                w[0] = 1.0;
                w[1] = 10.0;
                var.set(&Tensor::from_vec(w, (5, 2), &dev)?)?;
            }
        }
        let delta = (tm.inject_tokens(&ctx, &mask, 4)? - &ctx)?
            .narrow(2, 0, 1)?
            .flatten_all()?
            .to_vec1::<f64>()?;
        // Token 2 (row 1, col 0) covers mask rows 2–3, cols 0–1: mean 0.2, max 0.8.
        let want = [0.0, 0.0, 0.2 + 8.0, 0.0];
        for (g, w) in delta.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{delta:?}");
        }
        assert!(
            tm.inject_tokens(&ctx, &mask, 3).is_err(),
            "cells must be whole"
        );
        Ok(())
    }

    /// The flow's gradient reaches both factor heads through the mask.
    #[test]
    fn gradient_reaches_the_category_logits_through_the_mask() -> Result<()> {
        let dev = Device::Cpu;
        let tm = mask_of(&VarMap::new())?;
        let pooled = Var::from_tensor(&Tensor::new(&[[0.5f64, -0.2, 0.1]], &dev)?)?;
        let sem = Var::from_tensor(&crate::testing::randn(
            105,
            0.0,
            1.0,
            (1, 16, 4),
            DType::F64,
        )?)?;
        let out = tm.forward(pooled.as_tensor(), sem.as_tensor())?;
        let loss = (out.mask.sqr()?.sum_all()? + out.category_logits.sum_all()?)?;
        let g = loss.backward()?;
        for v in [&pooled, &sem] {
            let n: f64 = g
                .get(v.as_tensor())
                .expect("gradient")
                .abs()?
                .sum_all()?
                .to_scalar()?;
            assert!(n > 0.0);
        }
        Ok(())
    }
}
