//! The tiny preset's goal grounder: where, among the cells the target mask marks, the goal is.
//!
//! The target mask ([`super::target`]) marks every cell that shows the instructed *category*; the
//! goal is one side of one *instance* of it, singled out by a descriptor ("the chair in the lower
//! left", "the second table from the left") and a side ("the left side of the sofa"). The grounder
//! is a small convolutional network over the stride-4 grid that reads the mask beside the pixel
//! path's features, the cell coordinates and the mask's directional shares — the fraction of the
//! mask's mass in the columns left of the cell, right of it, in the rows above and below (a
//! cumulative sum over the view, in the spirit of CornerNet's directional pooling), which is what
//! "the leftmost chair" or "the second table from the left" compares — modulated by the
//! instruction (FiLM after every convolution), with one coarse stage (pooled by 4 and upsampled
//! back) for context at the scale of furniture. It replaces the pixel path's dense goal logits, so
//! the dense goal loss (`dense_goal_weight`) trains it:
//!
//! ```text
//! [P (Cp), M, x, y, left, right, above, below]
//!     ─conv3─FiLM─act─conv3─FiLM─act─┬───────────────────────────┬─ + ─conv3─FiLM─act─conv1─▶ goal logits
//!                                     └─avgpool4─conv3─act─up×4──┘
//! ```
//!
//! The goal logits (one per stride-4 cell, a softmax over the view) are what the grounded
//! pipeline paints into the view of a hinted model (`cofl_data::hint::paint_cell_hint`).

use candle_core::{D, DType, Device, Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::Activation;
use super::pixel::{Film, resize_bilinear};
use super::tiny_cnn::conv;
use crate::nn::conv::Conv;

/// Factor by which the coarse stage pools the grid.
const COARSE: usize = 4;

/// The grounder. Keys `conv.{0..3}`, `film.{0..2}`, `out`.
#[derive(Debug, Clone)]
pub struct GoalGrounder {
    convs: Vec<Conv>,
    films: Vec<Film>,
    out: Conv,
    act: Activation,
}

/// `(n, n)` matrix `T` with `T[i][j] = 1` where `j < i` (`lower`) or `j > i`: `v·Tᵀ` sums each
/// entry's predecessors (successors).
fn strict_triangle(n: usize, lower: bool, dtype: DType, dev: &Device) -> Result<Tensor> {
    let v: Vec<f64> = (0..n * n)
        .map(|k| {
            let (i, j) = (k / n, k % n);
            f64::from(u8::from(if lower { j < i } else { j > i }))
        })
        .collect();
    Tensor::from_vec(v, (n, n), dev)?.to_dtype(dtype)
}

/// The mask's directional shares `(B, 4, h, w)`: the fraction of its mass in the columns left of
/// each cell, right of it, in the rows above and below.
fn directional_shares(mask: &Tensor, h: usize, w: usize) -> Result<Tensor> {
    let b = mask.dim(0)?;
    let (dt, dev) = (mask.dtype(), mask.device());
    let m = mask.reshape((b, h, w))?;
    let total = (m.sum_keepdim(1)?.sum_keepdim(2)?.reshape((b, 1))? + 1e-6)?;
    let cols = m.sum(1)?; // (B, w)
    let rows = m.sum(2)?; // (B, h)
    let share = |v: &Tensor, n: usize, lower: bool| -> Result<Tensor> {
        v.matmul(&strict_triangle(n, lower, dt, dev)?.t()?)?
            .broadcast_div(&total)
    };
    let left = share(&cols, w, true)?
        .reshape((b, 1, 1, w))?
        .broadcast_as((b, 1, h, w))?;
    let right = share(&cols, w, false)?
        .reshape((b, 1, 1, w))?
        .broadcast_as((b, 1, h, w))?;
    let above = share(&rows, h, true)?
        .reshape((b, 1, h, 1))?
        .broadcast_as((b, 1, h, w))?;
    let below = share(&rows, h, false)?
        .reshape((b, 1, h, 1))?
        .broadcast_as((b, 1, h, w))?;
    Tensor::cat(&[left, right, above, below], 1)
}

/// `(1, 2, h, w)` cell-centre coordinates in `[0, 1]` (x along the width, then y).
fn coordinates(h: usize, w: usize, dtype: DType, dev: &Device) -> Result<Tensor> {
    let mut v = Vec::with_capacity(2 * h * w);
    for _ in 0..h {
        for c in 0..w {
            v.push((c as f64 + 0.5) / w as f64);
        }
    }
    for r in 0..h {
        for _ in 0..w {
            v.push((r as f64 + 0.5) / h as f64);
        }
    }
    Tensor::from_vec(v, (1, 2, h, w), dev)?.to_dtype(dtype)
}

impl GoalGrounder {
    /// A grounder of `channels` channels over `pixel_channels`-wide pixel features, FiLM from
    /// `text_dim`-wide pooled text.
    pub fn new(
        pixel_channels: usize,
        channels: usize,
        text_dim: usize,
        act: Activation,
        vb: VarBuilder,
    ) -> Result<Self> {
        if channels == 0 || pixel_channels == 0 {
            candle_core::bail!("the goal grounder needs channels and the pixel path");
        }
        let c_in = pixel_channels + 7;
        let convs = vec![
            conv(c_in, channels, 3, 1, 1, vb.pp("conv.0"))?,
            conv(channels, channels, 3, 1, 1, vb.pp("conv.1"))?,
            conv(channels, channels, 3, 1, 1, vb.pp("conv.2"))?,
            conv(channels, channels, 3, 1, 1, vb.pp("conv.3"))?,
        ];
        let films = (0..3)
            .map(|i| Film::new(text_dim, channels, vb.pp(format!("film.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            convs,
            films,
            out: conv(channels, 1, 1, 1, 0, vb.pp("out"))?,
            act,
        })
    }

    /// Trainable scalars.
    pub fn param_count(&self) -> usize {
        self.convs
            .iter()
            .chain(std::iter::once(&self.out))
            .map(|c| c.weight().elem_count() + c.bias().map_or(0, Tensor::elem_count))
            .sum::<usize>()
            + self.films.iter().map(Film::param_count).sum::<usize>()
    }

    /// features: the pixel path's map (B, H4, W4, Cp), mask: the target mask (B, H4·W4), text:
    /// pooled instruction (B, Dt) → goal logits (B, H4·W4), row-major.
    pub fn forward(&self, features: &Tensor, mask: &Tensor, text: &Tensor) -> Result<Tensor> {
        let (b, h4, w4, _) = features.dims4()?;
        if mask.dims() != [b, h4 * w4] {
            candle_core::bail!(
                "a target mask {:?} for a {h4}×{w4} grid of batch {b}",
                mask.shape()
            );
        }
        if h4 % COARSE != 0 || w4 % COARSE != 0 {
            candle_core::bail!(
                "the goal grounder needs a grid divisible by {COARSE}, not {h4}×{w4}"
            );
        }
        let dt = features.dtype();
        let mask = mask.to_dtype(dt)?;
        let x = Tensor::cat(
            &[
                features.permute((0, 3, 1, 2))?,
                mask.reshape((b, 1, h4, w4))?,
                coordinates(h4, w4, dt, features.device())?.broadcast_as((b, 2, h4, w4))?,
                directional_shares(&mask, h4, w4)?,
            ],
            1,
        )?
        .contiguous()?;
        let a = |t: Tensor| self.act.apply(&t);
        let h = a(self.films[0].forward(&self.convs[0].forward(&x)?, text)?)?;
        let h = a(self.films[1].forward(&self.convs[1].forward(&h)?, text)?)?;
        let coarse = a(self.convs[2].forward(&h.avg_pool2d(COARSE)?)?)?;
        let up = resize_bilinear(&coarse.permute((0, 2, 3, 1))?.contiguous()?, h4, w4)?
            .permute((0, 3, 1, 2))?;
        let h = (h + up)?;
        let h = a(self.films[2].forward(&self.convs[3].forward(&h)?, text)?)?;
        self.out.forward(&h)?.reshape((b, h4 * w4))
    }

    /// The goal distribution over the cells: softmax of [`Self::forward`]'s logits along the last
    /// axis.
    pub fn probabilities(logits: &Tensor) -> Result<Tensor> {
        candle_nn::ops::softmax(logits, D::Minus1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;
    use candle_nn::VarMap;

    fn grounder(vm: &VarMap) -> Result<GoalGrounder> {
        let vb = crate::testing::var_builder(vm, 11, DType::F64);
        GoalGrounder::new(5, 6, 3, Activation::Relu, vb)
    }

    /// Brute force: each share is the mask's mass strictly left / right / above / below.
    #[test]
    fn directional_shares_are_the_brute_force_fractions() -> Result<()> {
        let (h, w) = (3usize, 4usize);
        let m: Vec<f64> = (0..h * w).map(|k| ((k * 7) % 5) as f64 * 0.1).collect();
        let total: f64 = m.iter().sum();
        let mask = Tensor::from_vec(m.clone(), (1, h * w), &Device::Cpu)?;
        let s = directional_shares(&mask, h, w)?
            .flatten_all()?
            .to_vec1::<f64>()?;
        let at = |ch: usize, r: usize, c: usize| s[(ch * h + r) * w + c];
        for r in 0..h {
            for c in 0..w {
                let sum = |f: &dyn Fn(usize, usize) -> bool| -> f64 {
                    (0..h * w)
                        .filter(|&k| f(k / w, k % w))
                        .map(|k| m[k])
                        .sum::<f64>()
                        / (total + 1e-6)
                };
                let want = [
                    sum(&|_, cc| cc < c),
                    sum(&|_, cc| cc > c),
                    sum(&|rr, _| rr < r),
                    sum(&|rr, _| rr > r),
                ];
                for (ch, w) in want.iter().enumerate() {
                    assert!(
                        (at(ch, r, c) - w).abs() < 1e-12,
                        "channel {ch} at ({r}, {c})"
                    );
                }
            }
        }
        Ok(())
    }

    #[test]
    fn coordinates_are_cell_centres() -> Result<()> {
        let v = coordinates(2, 4, DType::F64, &Device::Cpu)?
            .flatten_all()?
            .to_vec1::<f64>()?;
        assert_eq!(&v[..4], &[0.125, 0.375, 0.625, 0.875]);
        assert_eq!(&v[8..12], &[0.25, 0.25, 0.25, 0.25]);
        assert_eq!(&v[12..16], &[0.75, 0.75, 0.75, 0.75]);
        Ok(())
    }

    #[test]
    fn shapes_and_gradients_reach_the_mask_and_the_text() -> Result<()> {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let g = grounder(&vm)?;
        let feats = Var::from_tensor(&crate::testing::randn(
            106,
            0.0,
            1.0,
            (2, 8, 8, 5),
            DType::F64,
        )?)?;
        let mask = Var::from_tensor(&crate::testing::uniform(
            107,
            0.0,
            1.0,
            (2, 64),
            DType::F64,
        )?)?;
        let text = Var::from_tensor(&crate::testing::randn(108, 0.0, 1.0, (2, 3), DType::F64)?)?;
        let logits = g.forward(feats.as_tensor(), mask.as_tensor(), text.as_tensor())?;
        assert_eq!(logits.dims(), &[2, 64]);
        let p = GoalGrounder::probabilities(&logits)?
            .sum(1)?
            .to_vec1::<f64>()?;
        assert!(p.iter().all(|s| (s - 1.0).abs() < 1e-12));
        // A loss on one cell of each sample reaches every input.
        let loss = logits.narrow(1, 10, 1)?.sum_all()?;
        let grads = loss.backward()?;
        for v in [&feats, &mask] {
            let n: f64 = grads
                .get(v.as_tensor())
                .expect("gradient")
                .abs()?
                .sum_all()?
                .to_scalar()?;
            assert!(n > 0.0);
        }
        // FiLM starts as the identity, so the text's gradient flows through the FiLM weights.
        let film_w = vm
            .data()
            .lock()
            .unwrap()
            .get("film.0.weight")
            .cloned()
            .expect("film weight");
        assert!(grads.get(film_w.as_tensor()).is_some());
        assert!(g.param_count() > 0);
        // A grid that does not pool whole is refused.
        let odd = Tensor::zeros((1, 6, 6, 5), DType::F64, &dev)?;
        assert!(
            g.forward(
                &odd,
                &Tensor::zeros((1, 36), DType::F64, &dev)?,
                &text.as_tensor().narrow(0, 0, 1)?
            )
            .is_err()
        );
        Ok(())
    }

    /// Every cell's logit depends on mask cells far away (through the directional shares), so
    /// relations such as "the leftmost" can be learned.
    #[test]
    fn the_receptive_field_spans_the_grid() -> Result<()> {
        let g = grounder(&VarMap::new())?;
        let feats = crate::testing::randn(109, 0.0, 1.0, (1, 16, 16, 5), DType::F64)?;
        let mask = Var::from_tensor(&crate::testing::uniform(
            110,
            0.0,
            1.0,
            (1, 256),
            DType::F64,
        )?)?;
        let text = crate::testing::randn(111, 0.0, 1.0, (1, 3), DType::F64)?;
        let logits = g.forward(&feats, mask.as_tensor(), &text)?;
        let grads = logits.narrow(1, 0, 1)?.sum_all()?.backward()?;
        let gm = grads
            .get(mask.as_tensor())
            .expect("gradient")
            .to_vec2::<f64>()?;
        // Cell 0 (top-left) feels every cell, the bottom-right one included.
        assert!(gm[0].iter().all(|g| g.abs() > 0.0));
        Ok(())
    }
}
