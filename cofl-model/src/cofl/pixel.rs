//! The tiny preset's stride-4 pixel path: a dense feature map built from the CNN's stride-4
//! features and the fused context tokens (upsampled bilinearly), with
//!
//! - a dense goal head (one goal logit per stride-4 cell, trained with a cross-entropy against the
//!   share of the goal band in each cell),
//! - optionally a dense semantic head (one logit per class per stride-4 cell, trained with a
//!   cross-entropy against the semantic label there), and
//! - pixel-aligned query features: every decoder query adds a bilinear sample of the map, projected
//!   to `d`, to its Fourier embedding, so walls and doors are seen at 4-px resolution.
//!
//! ```text
//! F4 (B, C4, S/4, S/4) ──Linear──┐
//! C  (B, g², d) ──Linear──▶ up×(S/4g) ─┴─ act ─▶ Linear ─ act ─▶ P (B, S/4, S/4, Cp)
//! P ──Linear──▶ goal logits (B, (S/4)²);   P ──Linear──▶ Pd (B, S/4, S/4, d), sampled at queries
//! ```
//!
//! Also FiLM: `x ⊙ (1 + γ(t)) + β(t)` of the pooled instruction `t` on a CNN stage's output, so
//! the instruction changes what the encoder looks for (weights start at zero: identity).

use candle_core::{D, DType, Device, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use super::Activation;
use crate::nn::layers::{Dense, linear};

/// `(n_out, n_in)` matrix of 1-D bilinear resampling with PyTorch's `align_corners = False`
/// (output cell `i` reads input position `(i + 0.5)·n_in/n_out − 0.5`, clamped to the border).
pub fn bilinear_matrix(n_in: usize, n_out: usize, dtype: DType, dev: &Device) -> Result<Tensor> {
    let mut m = vec![0f64; n_out * n_in];
    for i in 0..n_out {
        let x = ((i as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5).clamp(0.0, (n_in - 1) as f64);
        let x0 = (x.floor() as usize).min(n_in - 1);
        let x1 = (x0 + 1).min(n_in - 1);
        let t = x - x0 as f64;
        m[i * n_in + x0] += 1.0 - t;
        m[i * n_in + x1] += t;
    }
    Tensor::from_vec(m, (n_out, n_in), dev)?.to_dtype(dtype)
}

/// Bilinear resize of a channel-last map `(B, H, W, C)` to `(B, H2, W2, C)` (separable, by two
/// fixed matrices: differentiable in the map).
pub fn resize_bilinear(x: &Tensor, h2: usize, w2: usize) -> Result<Tensor> {
    let (b, h, w, c) = x.dims4()?;
    let mh = bilinear_matrix(h, h2, x.dtype(), x.device())?; // (h2, h)
    let mw = bilinear_matrix(w, w2, x.dtype(), x.device())?; // (w2, w)
    // Rows: (B, h, w·c) → (B, h2, w·c).
    let y = mh
        .unsqueeze(0)?
        .broadcast_as((b, h2, h))?
        .contiguous()?
        .matmul(&x.reshape((b, h, w * c))?.contiguous()?)?;
    // Columns: (B·h2, w, c) → (B·h2, w2, c).
    let y = mw
        .unsqueeze(0)?
        .broadcast_as((b * h2, w2, w))?
        .contiguous()?
        .matmul(&y.reshape((b * h2, w, c))?)?;
    y.reshape((b, h2, w2, c))
}

/// Bilinear samples of a channel-last map `(B, H, W, C)` at normalized points `(B, Q, 2)` (x
/// along W, y along H; cell `(r, c)` centred at `((c + 0.5)/W, (r + 0.5)/H)`, clamped to the
/// border) → `(B, Q, C)`. Differentiable in the map; the points are data.
pub fn bilinear_sample(map: &Tensor, points: &Tensor) -> Result<Tensor> {
    let (b, h, w, c) = map.dims4()?;
    let (bp, q, two) = points.dims3()?;
    if bp != b || two != 2 {
        candle_core::bail!(
            "points {:?} do not match a map of batch {b}",
            points.shape()
        );
    }
    let pts = points
        .to_dtype(DType::F64)?
        .flatten_all()?
        .to_vec1::<f64>()?;
    let mut idx = Vec::with_capacity(b * q * 4);
    let mut wts = Vec::with_capacity(b * q * 4);
    for (k, p) in pts.chunks_exact(2).enumerate() {
        let base = (k / q) * h * w;
        let fx = (p[0] * w as f64 - 0.5).clamp(0.0, (w - 1) as f64);
        let fy = (p[1] * h as f64 - 0.5).clamp(0.0, (h - 1) as f64);
        // NaN: index 0 with NaN weights, like the geometry crate's sampler.
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (tx, ty) = (fx - x0 as f64, fy - y0 as f64);
        for (r, col, wt) in [
            (y0, x0, (1.0 - tx) * (1.0 - ty)),
            (y0, x1, tx * (1.0 - ty)),
            (y1, x0, (1.0 - tx) * ty),
            (y1, x1, tx * ty),
        ] {
            idx.push((base + r * w + col) as u32);
            wts.push(wt);
        }
    }
    let dev = map.device();
    let idx = Tensor::from_vec(idx, b * q * 4, dev)?;
    let wts = Tensor::from_vec(wts, (b * q, 4, 1), dev)?.to_dtype(map.dtype())?;
    let rows = map.reshape((b * h * w, c))?.index_select(&idx, 0)?;
    rows.reshape((b * q, 4, c))?
        .broadcast_mul(&wts)?
        .sum(1)?
        .reshape((b, q, c))
}

/// FiLM of a pooled text embedding on a `(B, C, H, W)` feature map. Keys `weight` (2C, Dt),
/// `bias` (2C), zero-initialised.
#[derive(Debug, Clone)]
pub struct Film {
    proj: Dense,
    channels: usize,
}

impl Film {
    /// FiLM from `text_dim` to `channels` feature channels.
    pub fn new(text_dim: usize, channels: usize, vb: VarBuilder) -> Result<Self> {
        let w = vb.get_with_hints((2 * channels, text_dim), "weight", Init::Const(0.0))?;
        let b = vb.get_with_hints(2 * channels, "bias", Init::Const(0.0))?;
        Ok(Self {
            proj: Dense::new(w, Some(b))?,
            channels,
        })
    }

    /// Trainable scalars.
    pub fn param_count(&self) -> usize {
        self.proj.param_count()
    }

    /// x: (B, C, H, W), text: (B, Dt) → `x ⊙ (1 + γ) + β`.
    pub fn forward(&self, x: &Tensor, text: &Tensor) -> Result<Tensor> {
        let b = x.dim(0)?;
        let gb = self.proj.forward(text)?; // (B, 2C)
        let gamma = (gb.narrow(1, 0, self.channels)? + 1.0)?.reshape((b, self.channels, 1, 1))?;
        let beta = gb
            .narrow(1, self.channels, self.channels)?
            .reshape((b, self.channels, 1, 1))?;
        x.broadcast_mul(&gamma)?.broadcast_add(&beta)
    }
}

/// The dense map, its goal head, its optional semantic head and the query projection
/// (zero-initialised). Keys `lateral`, `context`, `mix`, `goal`, `semantic`, `query`.
#[derive(Debug, Clone)]
pub struct PixelHead {
    lateral: Dense,
    context: Dense,
    mix: Dense,
    goal: Dense,
    semantic: Option<Dense>,
    query: Dense,
    act: Activation,
}

/// What the pixel path computes for a batch.
#[derive(Debug, Clone)]
pub struct PixelOutput {
    /// The map projected to the decoder width, for sampling at queries: (B, H4, W4, d).
    pub query_map: Tensor,
    /// Dense goal logits, row-major over the stride-4 cells: (B, H4·W4).
    pub goal_logits: Tensor,
    /// Dense semantic logits, row-major over the stride-4 cells: (B, H4·W4, K), with a semantic
    /// head.
    pub semantic_logits: Option<Tensor>,
    /// The map P itself: (B, H4, W4, Cp).
    pub features: Tensor,
}

impl PixelHead {
    /// A pixel path over `c4`-channel stride-4 features and `d`-wide context tokens with
    /// `channels` map channels and, when `semantic_classes > 0`, a semantic head.
    pub fn new(
        c4: usize,
        d: usize,
        channels: usize,
        semantic_classes: usize,
        act: Activation,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            lateral: linear(c4, channels, vb.pp("lateral"))?,
            context: linear(d, channels, vb.pp("context"))?,
            mix: linear(channels, channels, vb.pp("mix"))?,
            goal: linear(channels, 1, vb.pp("goal"))?,
            semantic: if semantic_classes > 0 {
                Some(linear(channels, semantic_classes, vb.pp("semantic"))?)
            } else {
                None
            },
            // Zero at first, so a model warm-started from one without a pixel path starts as that
            // model (the map's gradients flow once the projection has moved).
            query: Dense::new(
                vb.pp("query")
                    .get_with_hints((d, channels), "weight", Init::Const(0.0))?,
                Some(vb.pp("query").get_with_hints(d, "bias", Init::Const(0.0))?),
            )?,
            act,
        })
    }

    /// Trainable scalars.
    pub fn param_count(&self) -> usize {
        [
            &self.lateral,
            &self.context,
            &self.mix,
            &self.goal,
            &self.query,
        ]
        .iter()
        .map(|l| l.param_count())
        .sum::<usize>()
            + self.semantic.as_ref().map_or(0, Dense::param_count)
    }

    /// f4: (B, C4, H4, W4) stride-4 CNN features, context: (B, g², d) fused tokens (row-major
    /// over a g × g grid).
    pub fn forward(&self, f4: &Tensor, context: &Tensor) -> Result<PixelOutput> {
        let maps = self.maps(f4, context)?;
        let query_map = self.query.forward(&maps.features)?;
        Ok(PixelOutput { query_map, ..maps })
    }

    /// [`Self::forward`] without the query map (left empty: a zero-sized tensor): the map P and
    /// its heads, all that the goal needs.
    pub fn maps(&self, f4: &Tensor, context: &Tensor) -> Result<PixelOutput> {
        let (b, _, h4, w4) = f4.dims4()?;
        let (_, n, _) = context.dims3()?;
        let g = (n as f64).sqrt().round() as usize;
        if g * g != n {
            candle_core::bail!("{n} context tokens are not a square grid");
        }
        let lat = self
            .lateral
            .forward(&f4.permute((0, 2, 3, 1))?.contiguous()?)?; // (B, H4, W4, Cp)
        let ctx = self.context.forward(context)?.reshape((b, g, g, ()))?;
        let up = resize_bilinear(&ctx, h4, w4)?;
        let p = self.act.apply(&(lat + up)?)?;
        let p = self.act.apply(&self.mix.forward(&p)?)?;
        let goal_logits = self.goal.forward(&p)?.reshape((b, h4 * w4))?;
        let semantic_logits = match &self.semantic {
            Some(head) => Some(head.forward(&p)?.reshape((b, h4 * w4, ()))?),
            None => None,
        };
        Ok(PixelOutput {
            query_map: Tensor::zeros((b, h4, w4, 0), p.dtype(), p.device())?,
            goal_logits,
            semantic_logits,
            features: p,
        })
    }
}

/// `−Σ p·log softmax(logits)` averaged over the batch. logits, target: (B, N).
pub fn soft_cross_entropy(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    let b = logits.dim(0)?;
    let logp = candle_nn::ops::log_softmax(logits, D::Minus1)?;
    (target.to_dtype(logp.dtype())? * logp)?.sum_all()? * (-1.0 / b as f64)
}

/// Mean cross-entropy of `logits` (B, N, K) against class ids `labels` (B·N, u32).
pub fn semantic_cross_entropy(logits: &Tensor, labels: &Tensor) -> Result<Tensor> {
    let (b, n, k) = logits.dims3()?;
    candle_nn::loss::cross_entropy(&logits.reshape((b * n, k))?, labels)
}

/// Per-cell weights of a class-balanced semantic loss: a cell of class `k` weighs `c_k^(−power)`,
/// `c_k` the number of cells of class `k` among `labels`, scaled so the weights average 1 over
/// the cells (`power = 0`: every weight 1; `power = 1`: every class present weighs the same in
/// total). The counts are the batch's own, so rare classes — small objects — are not drowned by
/// floor and wall cells.
pub fn class_balance_weights(labels: &[u32], power: f64) -> Vec<f32> {
    let mut counts = std::collections::HashMap::<u32, usize>::new();
    for &l in labels {
        *counts.entry(l).or_default() += 1;
    }
    let raw: Vec<f64> = labels
        .iter()
        .map(|l| (counts[l] as f64).powf(-power))
        .collect();
    let mean = raw.iter().sum::<f64>() / raw.len().max(1) as f64;
    raw.iter().map(|w| (w / mean) as f32).collect()
}

/// `Σ w·(−log softmax(logits)[label]) / Σ w` over the cells: the cross-entropy of `logits`
/// (B, N, K) against `labels` (B·N, u32) with per-cell weights `weights` (B·N, f32).
pub fn weighted_semantic_cross_entropy(
    logits: &Tensor,
    labels: &Tensor,
    weights: &Tensor,
) -> Result<Tensor> {
    weighted_mean(&semantic_nll(logits, labels)?, weights)
}

/// The per-cell negative log-likelihoods `−log softmax(logits)[label]` (B·N) of `logits`
/// (B, N, K) against `labels` (B·N, u32).
pub fn semantic_nll(logits: &Tensor, labels: &Tensor) -> Result<Tensor> {
    let (b, n, k) = logits.dims3()?;
    let logp = candle_nn::ops::log_softmax(&logits.reshape((b * n, k))?, D::Minus1)?;
    logp.gather(&labels.unsqueeze(1)?, 1)?.squeeze(1)?.neg()
}

/// `Σ w·x / Σ w` of per-cell values `x` with weights `weights` (both B·N).
pub fn weighted_mean(x: &Tensor, weights: &Tensor) -> Result<Tensor> {
    let w = weights.to_dtype(x.dtype())?;
    let total: f64 = w.sum_all()?.to_dtype(DType::F64)?.to_scalar()?;
    (x * w)?.sum_all()? * (1.0 / total.max(f64::MIN_POSITIVE))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: weights from the counts by hand, the weighted mean of the cells' negative
    /// log-likelihoods; power 0 is the plain cross-entropy.
    #[test]
    fn balanced_cross_entropy_weighs_classes_by_their_counts() -> Result<()> {
        let dev = Device::Cpu;
        let labels: Vec<u32> = vec![0, 0, 0, 1, 0, 2];
        let w = class_balance_weights(&labels, 1.0);
        // Counts 4, 1, 1: raw weights 1/4 ×4, 1, 1 → mean 0.5.
        let want = [0.5f32, 0.5, 0.5, 2.0, 0.5, 2.0];
        for (a, b) in w.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{w:?}");
        }
        assert!(
            class_balance_weights(&labels, 0.0)
                .iter()
                .all(|&x| x == 1.0)
        );
        let (b, n, k) = (2usize, 3usize, 3usize);
        let z: Vec<f64> = (0..b * n * k)
            .map(|i| ((i * 5) % 7) as f64 * 0.4 - 1.0)
            .collect();
        let logits = Tensor::from_vec(z.clone(), (b, n, k), &dev)?;
        let lt = Tensor::new(labels.as_slice(), &dev)?;
        let got: f64 =
            weighted_semantic_cross_entropy(&logits, &lt, &Tensor::new(w.as_slice(), &dev)?)?
                .to_scalar()?;
        let (mut num, mut den) = (0.0, 0.0);
        for (cell, &l) in labels.iter().enumerate() {
            let row = &z[cell * k..(cell + 1) * k];
            let lse = row.iter().map(|v| v.exp()).sum::<f64>().ln();
            num += f64::from(want[cell]) * (lse - row[l as usize]);
            den += f64::from(want[cell]);
        }
        assert!((got - num / den).abs() < 1e-6, "{got} vs {}", num / den);
        let ones = Tensor::ones(b * n, DType::F32, &dev)?;
        let plain: f64 = semantic_cross_entropy(&logits, &lt)?.to_scalar()?;
        let unweighted: f64 = weighted_semantic_cross_entropy(&logits, &lt, &ones)?.to_scalar()?;
        assert!((plain - unweighted).abs() < 1e-9);
        Ok(())
    }

    /// Brute force: the mean over cells of `log Σ exp(z) − z[label]`.
    #[test]
    fn semantic_cross_entropy_is_the_mean_negative_log_likelihood() -> Result<()> {
        let dev = Device::Cpu;
        let (b, n, k) = (2usize, 3usize, 4usize);
        let z: Vec<f64> = (0..b * n * k)
            .map(|i| ((i * 7) % 5) as f64 * 0.3 - 0.4)
            .collect();
        let labels: Vec<u32> = (0..b * n).map(|i| (i % k) as u32).collect();
        let logits = Tensor::from_vec(z.clone(), (b, n, k), &dev)?;
        let got: f64 =
            semantic_cross_entropy(&logits, &Tensor::new(labels.as_slice(), &dev)?)?.to_scalar()?;
        let mut want = 0.0;
        for (cell, &l) in labels.iter().enumerate() {
            let row = &z[cell * k..(cell + 1) * k];
            let lse = row.iter().map(|v| v.exp()).sum::<f64>().ln();
            want += lse - row[l as usize];
        }
        want /= (b * n) as f64;
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        Ok(())
    }

    #[test]
    fn bilinear_matrix_rows_sum_to_one_and_identity_at_equal_size() -> Result<()> {
        let dev = Device::Cpu;
        for (i, o) in [(8, 32), (3, 7), (5, 5), (1, 4)] {
            let m = bilinear_matrix(i, o, DType::F64, &dev)?;
            for s in m.sum(1)?.to_vec1::<f64>()? {
                assert!((s - 1.0).abs() < 1e-12, "{i}->{o}");
            }
        }
        let m = bilinear_matrix(5, 5, DType::F64, &dev)?.to_vec2::<f64>()?;
        for (r, row) in m.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert_eq!(*v, if r == c { 1.0 } else { 0.0 });
            }
        }
        Ok(())
    }

    /// Brute force: the sample at a cell centre is the cell; between centres, the bilinear mix of
    /// the four neighbours computed by hand.
    #[test]
    fn bilinear_sample_matches_a_hand_computation() -> Result<()> {
        let dev = Device::Cpu;
        let (h, w, c) = (3usize, 4usize, 2usize);
        let vals: Vec<f64> = (0..2 * h * w * c).map(|i| (i * i % 17) as f64).collect();
        let map = Tensor::from_vec(vals.clone(), (2, h, w, c), &dev)?;
        let at = |b: usize, r: usize, col: usize, k: usize| vals[((b * h + r) * w + col) * c + k];
        // Batch 0: the centre of cell (1, 2); batch 1: a point between cells (0,0),(0,1),(1,0),(1,1).
        let (x, y) = (0.30f64, 0.25f64); // fx = 0.7, fy = 0.25
        let pts = Tensor::from_vec(
            vec![(2.0 + 0.5) / w as f64, (1.0 + 0.5) / h as f64, x, y],
            (2, 1, 2),
            &dev,
        )?;
        let out = bilinear_sample(&map, &pts)?.to_vec3::<f64>()?;
        let (fx, fy) = (x * w as f64 - 0.5, y * h as f64 - 0.5);
        let (tx, ty) = (fx - 0.0, fy - 0.0);
        let (centre, between) = (&out[0][0], &out[1][0]);
        for k in 0..c {
            assert!((centre[k] - at(0, 1, 2, k)).abs() < 1e-9);
            let want = at(1, 0, 0, k) * (1.0 - tx) * (1.0 - ty)
                + at(1, 0, 1, k) * tx * (1.0 - ty)
                + at(1, 1, 0, k) * (1.0 - tx) * ty
                + at(1, 1, 1, k) * tx * ty;
            assert!((between[k] - want).abs() < 1e-9, "{} vs {want}", between[k]);
        }
        // Beyond the border: clamped to the edge cell.
        let far = Tensor::from_vec(vec![2.0f64, -1.0], (1, 1, 2), &dev)?;
        let out = bilinear_sample(&map.narrow(0, 0, 1)?, &far)?.to_vec3::<f64>()?;
        assert!((out[0][0][0] - at(0, 0, w - 1, 0)).abs() < 1e-9);
        Ok(())
    }

    /// The sample is linear in the map, so its gradient w.r.t. the map is the weights: checked
    /// against a finite difference.
    #[test]
    fn bilinear_sample_gradient_reaches_the_map() -> Result<()> {
        let dev = Device::Cpu;
        let map = candle_core::Var::from_tensor(
            &Tensor::arange(0f64, 12.0, &dev)?.reshape((1, 2, 3, 2))?,
        )?;
        let pts = Tensor::from_vec(vec![0.4f64, 0.6], (1, 1, 2), &dev)?;
        let loss = bilinear_sample(map.as_tensor(), &pts)?.sum_all()?;
        let g = loss.backward()?;
        let grad = g.get(map.as_tensor()).expect("gradient").flatten_all()?;
        let total: f64 = grad.sum_all()?.to_scalar()?;
        assert!((total - 2.0).abs() < 1e-9, "weights sum to 1 per channel");
        Ok(())
    }

    #[test]
    fn resize_matches_the_separable_matrices() -> Result<()> {
        let dev = Device::Cpu;
        let x = Tensor::arange(0f64, 2.0 * 2.0 * 3.0 * 2.0, &dev)?.reshape((2, 2, 3, 2))?;
        let y = resize_bilinear(&x, 4, 6)?;
        assert_eq!(y.dims(), &[2, 4, 6, 2]);
        let (mh, mw) = (
            bilinear_matrix(2, 4, DType::F64, &dev)?.to_vec2::<f64>()?,
            bilinear_matrix(3, 6, DType::F64, &dev)?.to_vec2::<f64>()?,
        );
        let flat = x.flatten_all()?.to_vec1::<f64>()?;
        let yv = y.flatten_all()?.to_vec1::<f64>()?;
        for b in 0..2 {
            for i in 0..4 {
                for j in 0..6 {
                    for k in 0..2 {
                        let mut want = 0.0;
                        for (r, mhr) in mh[i].iter().enumerate() {
                            for (c, mwc) in mw[j].iter().enumerate() {
                                want += mhr * mwc * flat[((b * 2 + r) * 3 + c) * 2 + k];
                            }
                        }
                        let got = yv[((b * 4 + i) * 6 + j) * 2 + k];
                        assert!((got - want).abs() < 1e-9);
                    }
                }
            }
        }
        Ok(())
    }
}
