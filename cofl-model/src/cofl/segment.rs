//! The tiny preset's segmenter: a recognition network of its own for the semantic map that the
//! target mask ([`super::target`]) reads.
//!
//! The pixel path's semantic head is a linear map of a single 4 × 4 stride-4 patch convolution
//! plus the 8 × 8 context tokens, so no stride-4 feature sees more than its own 4 × 4 pixels; its
//! cross-entropy plateaus near 1.0 and a third of the grounder's goals land on no instance of the
//! instructed category (TRAINING.md, round 8). The segmenter is a small feature pyramid instead:
//! stride-2 3 × 3 convolutions down to stride `2^n` (each followed by one residual 3 × 3
//! convolution), then a top-down path — 1 × 1 laterals from stride 4 up, the coarser sum
//! upsampled bilinearly and added — and a 3 × 3 convolution and a linear classifier at stride 4:
//!
//! ```text
//! image ─down.0─▶ S/2 ─down.1─▶ S/4 ─down.2─▶ S/8 ─ … ─down.n-1─▶ S/2^n
//!                     lateral.1 │       lateral.2 │           lateral.n-1 │
//!                               + ◀── up×2 ── + ◀── … ◀── up×2 ─────────┘
//!                               └─head (3×3)─act─classes─▶ logits (B, (S/4)², K)
//! ```
//!
//! Its logits replace the pixel path's semantic logits (the same loss trains them), so every cell's
//! class is read from a receptive field that spans the view. It does not read the instruction:
//! recognition is instruction-free, and the target mask binds the instruction's category to it.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use super::Activation;
use super::pixel::resize_bilinear;
use crate::nn::conv::Conv;
use crate::nn::layers::{Dense, linear};

/// The initial scale of the residual convolutions against a He-initialised one.
const RESIDUAL_SCALE: f64 = 0.3;

/// Largest pooling of the stride-4 features ([`Segmenter::new`]).
pub const MAX_POOL: usize = 4;

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// The segmenter. Keys `down.{i}`, `block.{i}`, `lateral.{i}` (i ≥ 1), `head`, `classes`.
#[derive(Debug, Clone)]
pub struct Segmenter {
    down: Vec<Conv>,
    blocks: Vec<Conv>,
    laterals: Vec<Dense>,
    head: Conv,
    classes: Dense,
    act: Activation,
    pool: usize,
    unshuffle: usize,
}

/// A 3 × 3 convolution with He-uniform weights scaled by `scale` (variance `2·scale²/fan_in`, which
/// keeps a ReLU network's activations at their scale without normalisation) and a zero bias.
fn he_conv(c_in: usize, c_out: usize, stride: usize, scale: f64, vb: VarBuilder) -> Result<Conv> {
    let bound = scale * (6.0 / (c_in * 9) as f64).sqrt();
    let w = vb.get_with_hints(
        (c_out, c_in, 3, 3),
        "weight",
        Init::Uniform {
            lo: -bound,
            up: bound,
        },
    )?;
    let b = vb.get_with_hints(c_out, "bias", Init::Const(0.0))?;
    Ok(Conv::new(w, Some(b), stride, 1))
}

/// The first convolution's weight `(O, 3, kh, kw)` of a plain segmenter, repeated over the k²
/// sub-pixels of an unshuffled one and divided by k²: `(O, 3k², kh, kw)`
/// ([`Segmenter::unshuffled`]).
pub fn expand_stem_weight(weight: &Tensor, k: usize) -> Result<Tensor> {
    let (o, c, kh, kw) = weight.dims4()?;
    let kk = k * k;
    weight
        .unsqueeze(2)?
        .broadcast_as((o, c, kk, kh, kw))?
        .contiguous()?
        .reshape((o, c * kk, kh, kw))?
        .affine(1.0 / kk as f64, 0.0)
}

impl Segmenter {
    /// A segmenter with stages of `channels` (at least two: the second is the stride-4 stage)
    /// and `classes` output classes, whose stride-4 features are average-pooled by `pool` (1: not
    /// at all) before the classifier: a segmenter that reads the view at `pool` times the
    /// resolution of the rest of the model gives its cells on the same grid.
    pub fn new(
        channels: &[usize],
        classes: usize,
        act: Activation,
        pool: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        Self::build(channels, classes, act, pool, 1, vb)
    }

    /// A segmenter that reads a view of `k` times the resolution of the rest of the model by
    /// *pixel-unshuffling* it: each k × k block of pixels becomes 3k² channels of one pixel at
    /// the base resolution (channel `c·k² + i·k + j` holds colour `c` of the block's pixel
    /// `(i, j)`), so only the first convolution (`down.0`, 3k² input channels) sees more than
    /// the base resolution's cost, and its cells lie on the base grid without pooling. With
    /// `down.0`'s weights those of a plain segmenter repeated over the k² sub-pixels and divided
    /// by k² ([`expand_stem_weight`]) it computes exactly that segmenter on the view average-pooled
    /// by k (unit test).
    pub fn unshuffled(
        channels: &[usize],
        classes: usize,
        act: Activation,
        k: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        Self::build(channels, classes, act, 1, k, vb)
    }

    fn build(
        channels: &[usize],
        classes: usize,
        act: Activation,
        pool: usize,
        unshuffle: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        if pool == 0 || pool > MAX_POOL {
            candle_core::bail!("the segmenter's pooling must be 1 to {MAX_POOL}, not {pool}");
        }
        if unshuffle == 0 || unshuffle > MAX_POOL {
            candle_core::bail!(
                "the segmenter's unshuffle must be 1 to {MAX_POOL}, not {unshuffle}"
            );
        }
        if channels.len() < 2 || channels.contains(&0) || classes == 0 {
            candle_core::bail!(
                "the segmenter needs at least two stages of channels and classes, not {channels:?} and {classes}"
            );
        }
        let width = channels[1];
        let mut down = Vec::with_capacity(channels.len());
        let mut blocks = Vec::with_capacity(channels.len());
        let mut c_in = 3 * unshuffle * unshuffle;
        for (i, &c) in channels.iter().enumerate() {
            down.push(he_conv(c_in, c, 2, 1.0, vb.pp(format!("down.{i}")))?);
            blocks.push(he_conv(
                c,
                c,
                1,
                RESIDUAL_SCALE,
                vb.pp(format!("block.{i}")),
            )?);
            c_in = c;
        }
        let laterals = channels
            .iter()
            .enumerate()
            .skip(1)
            .map(|(i, &c)| linear(c, width, vb.pp(format!("lateral.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            down,
            blocks,
            laterals,
            head: he_conv(width, width, 1, 1.0, vb.pp("head"))?,
            classes: linear(width, classes, vb.pp("classes"))?,
            act,
            pool,
            unshuffle,
        })
    }

    /// The factor by which the input must be divisible (`2^stages`, and `4 × pool`).
    pub fn divisor(&self) -> usize {
        let d = 1usize << self.down.len();
        let p = 4 * self.pool;
        // Both are powers of two times `pool`'s odd part at most: the larger multiple of both.
        (d / gcd(d, p) * p) * self.unshuffle
    }

    /// Trainable scalars.
    pub fn param_count(&self) -> usize {
        self.down
            .iter()
            .chain(&self.blocks)
            .chain(std::iter::once(&self.head))
            .map(|c| c.weight().elem_count() + c.bias().map_or(0, Tensor::elem_count))
            .sum::<usize>()
            + self
                .laterals
                .iter()
                .chain(std::iter::once(&self.classes))
                .map(Dense::param_count)
                .sum::<usize>()
    }

    /// images: (B, 3, S, S) with S divisible by [`Self::divisor`] → class logits
    /// (B, (S/(4·pool))², K), row-major over the cells.
    pub fn forward(&self, images: &Tensor) -> Result<Tensor> {
        let (b, _, h, w) = images.dims4()?;
        let d = self.divisor();
        if h % d != 0 || w % d != 0 {
            candle_core::bail!("the segmenter needs a view divisible by {d}, not {h}×{w}");
        }
        let mut x = if self.unshuffle > 1 {
            let k = self.unshuffle;
            let c = images.dim(1)?;
            images
                .reshape((b, c, h / k, k, w / k, k))?
                .permute((0, 1, 3, 5, 2, 4))?
                .reshape((b, c * k * k, h / k, w / k))?
        } else {
            images.clone()
        };
        let mut levels = Vec::with_capacity(self.down.len());
        for (conv, block) in self.down.iter().zip(&self.blocks) {
            x = self.act.apply(&conv.forward(&x)?)?;
            x = (&x + self.act.apply(&block.forward(&x)?)?)?;
            levels.push(x.clone());
        }
        // Top-down, channel-last: the coarsest lateral, then each finer one plus the upsampled sum.
        let last = |i: usize| levels[i].permute((0, 2, 3, 1))?.contiguous();
        let mut top = self.laterals[self.laterals.len() - 1].forward(&last(levels.len() - 1)?)?;
        for i in (1..levels.len() - 1).rev() {
            let (_, _, hi, wi) = levels[i].dims4()?;
            top = (resize_bilinear(&top, hi, wi)? + self.laterals[i - 1].forward(&last(i)?)?)?;
        }
        let top = top.permute((0, 3, 1, 2))?.contiguous()?;
        let mut h4 = self.act.apply(&self.head.forward(&top)?)?;
        if self.pool > 1 {
            h4 = h4.avg_pool2d(self.pool)?;
        }
        let (_, _, hh, ww) = h4.dims4()?;
        let logits = self
            .classes
            .forward(&h4.permute((0, 2, 3, 1))?.contiguous()?)?;
        logits.reshape((b, hh * ww, ()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    /// `a` and `b` agree to `tol` everywhere.
    fn assert_close(a: &Tensor, b: &Tensor, tol: f32) -> Result<()> {
        let diff: f32 = (a - b)?.abs()?.max_all()?.to_scalar()?;
        assert!(diff < tol, "{diff}");
        Ok(())
    }

    /// Whether `s` refuses a random `side × side` view.
    fn refuses_view(s: &Segmenter, side: usize) -> Result<bool> {
        let x = crate::testing::randn(side as u64, 0.0, 1.0, (1, 3, side, side), DType::F32)?;
        Ok(s.forward(&x).is_err())
    }

    fn segmenter(vm: &VarMap, channels: &[usize]) -> Result<Segmenter> {
        let vb = crate::testing::var_builder(vm, 12, DType::F32);
        Segmenter::new(channels, 5, Activation::Relu, 1, vb)
    }

    #[test]
    fn logits_cover_the_stride_4_cells_and_bad_sizes_are_refused() -> Result<()> {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let s = segmenter(&vm, &[4, 6, 8, 8])?;
        assert_eq!(s.divisor(), 16);
        let x = crate::testing::randn(101, 0.0, 1.0, (2, 3, 32, 32), DType::F32)?;
        assert_eq!(s.forward(&x)?.dims(), &[2, 64, 5]);
        let odd = Tensor::zeros((1, 3, 24, 24), DType::F32, &dev)?;
        assert!(s.forward(&odd).is_err());
        assert!(segmenter(&VarMap::new(), &[4]).is_err());
        // The parameter count is the sum of the variables' sizes.
        let total: usize = vm
            .all_vars()
            .iter()
            .map(|v| v.as_tensor().elem_count())
            .sum();
        assert_eq!(s.param_count(), total);
        Ok(())
    }

    /// A segmenter pooled by 2 gives, on a view of twice the side, the mean over each 2 × 2 block
    /// of what the same weights give unpooled (the classifier is linear), so its cells lie on the
    /// grid of a model that reads the view at half the resolution.
    #[test]
    fn pooling_averages_the_unpooled_logits_over_each_block() -> Result<()> {
        let vm = VarMap::new();
        let plain = segmenter(&vm, &[4, 6, 8])?;
        let vb = crate::testing::var_builder(&vm, 12, DType::F32);
        let pooled = Segmenter::new(&[4, 6, 8], 5, Activation::Relu, 2, vb)?;
        assert_eq!((plain.divisor(), pooled.divisor()), (8, 8));
        let x = crate::testing::randn(104, 0.0, 1.0, (2, 3, 64, 64), DType::F32)?;
        let a = plain.forward(&x)?; // (2, 16², 5)
        let b = pooled.forward(&x)?; // (2, 8², 5)
        assert_eq!(b.dims(), &[2, 64, 5]);
        let a = a
            .reshape((2, 16, 16, 5))?
            .permute((0, 3, 1, 2))?
            .avg_pool2d(2)?
            .permute((0, 2, 3, 1))?
            .reshape((2, 64, 5))?;
        assert_close(&a, &b, 1e-5)?;
        // A view the pooling cannot split into whole blocks is refused; so is a pooling of 0.
        assert!(refuses_view(&pooled, 36)?);
        let vb = crate::testing::var_builder(&VarMap::new(), 12, DType::F32);
        assert!(Segmenter::new(&[4, 6], 5, Activation::Relu, 0, vb).is_err());
        Ok(())
    }

    /// An unshuffled segmenter whose first convolution is a plain one's repeated over the 2 × 2
    /// sub-pixels and divided by 4 computes the plain segmenter on the view average-pooled by 2:
    /// the warm start from a scale-1 grounder is exact.
    #[test]
    fn unshuffling_with_the_expanded_stem_is_the_plain_segmenter_on_the_pooled_view() -> Result<()>
    {
        let plain_vm = VarMap::new();
        let plain = segmenter(&plain_vm, &[4, 6, 8])?;
        let vm = VarMap::new();
        let vb = crate::testing::var_builder(&vm, 13, DType::F32);
        let un = Segmenter::unshuffled(&[4, 6, 8], 5, Activation::Relu, 2, vb)?;
        assert_eq!((plain.divisor(), un.divisor()), (8, 16));
        let src = plain_vm.data().lock().unwrap();
        for (name, var) in vm.data().lock().unwrap().iter() {
            let w = src[name].as_tensor();
            if name == "down.0.weight" {
                assert_eq!(
                    (w.dims(), var.dims()),
                    (&[4, 3, 3, 3][..], &[4, 12, 3, 3][..])
                );
                var.set(&expand_stem_weight(w, 2)?)?;
            } else {
                var.set(w)?;
            }
        }
        let x = crate::testing::randn(106, 0.0, 1.0, (2, 3, 64, 64), DType::F32)?;
        let a = plain.forward(&x.avg_pool2d(2)?)?;
        let b = un.forward(&x)?;
        assert_eq!(b.dims(), &[2, 64, 5]);
        assert_close(&a, &b, 1e-4)?;
        // A view the unshuffle cannot split, and an unshuffle of 0, are refused.
        assert!(refuses_view(&un, 40)?);
        let vb = crate::testing::var_builder(&VarMap::new(), 12, DType::F32);
        assert!(Segmenter::unshuffled(&[4, 6], 5, Activation::Relu, 0, vb).is_err());
        Ok(())
    }

    /// The point of the network: a stride-4 cell's class depends on pixels far outside its own
    /// 4 × 4 patch (the opposite corner of the view, through the coarsest stage).
    #[test]
    fn a_cell_sees_the_whole_view() -> Result<()> {
        let s = segmenter(&VarMap::new(), &[4, 6, 8, 8, 8])?;
        let x = Var::from_tensor(&crate::testing::randn(
            102,
            0.0,
            1.0,
            (1, 3, 64, 64),
            DType::F32,
        )?)?;
        let logits = s.forward(x.as_tensor())?;
        let grads = logits.narrow(1, 0, 1)?.sum_all()?.backward()?;
        let g = grads.get(x.as_tensor()).expect("gradient");
        let corner: f32 = g
            .narrow(2, 48, 16)?
            .narrow(3, 48, 16)?
            .abs()?
            .sum_all()?
            .to_scalar()?;
        assert!(
            corner > 0.0,
            "the top-left cell does not see the bottom-right corner"
        );
        Ok(())
    }

    /// A few steps of plain gradient descent on one labelled view lower the cross-entropy: the
    /// gradients reach every stage with the right sign.
    #[test]
    fn gradient_steps_lower_the_cross_entropy() -> Result<()> {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let s = segmenter(&vm, &[4, 6, 8])?;
        let x = crate::testing::randn(103, 0.0, 1.0, (2, 3, 32, 32), DType::F32)?;
        let labels: Vec<u32> = (0..2 * 64).map(|i| ((i / 8) % 5) as u32).collect();
        let labels = Tensor::from_vec(labels, 2 * 64, &dev)?;
        let loss = |s: &Segmenter| -> Result<Tensor> {
            let l = s.forward(&x)?;
            candle_nn::loss::cross_entropy(&l.reshape((2 * 64, 5))?, &labels)
        };
        let first: f32 = loss(&s)?.to_scalar()?;
        for _ in 0..20 {
            let grads = loss(&s)?.backward()?;
            for v in vm.all_vars() {
                if let Some(g) = grads.get(v.as_tensor()) {
                    v.set(&(v.as_tensor() - (g * 0.05)?)?)?;
                }
            }
        }
        let after: f32 = loss(&s)?.to_scalar()?;
        assert!(after < first - 0.05, "{first} → {after}");
        Ok(())
    }
}
