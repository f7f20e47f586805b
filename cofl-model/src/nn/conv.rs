//! 2-D convolution as im2col + one batched matrix product, with a backward pass that is matrix
//! products too.
//!
//! Candle's CPU `conv2d` runs its forward through im2col, but its backward runs the input gradient
//! through a direct `conv_transpose2d` and the kernel gradient through a convolution whose kernel
//! is the whole output gradient; at the tiny preset's stride-4 maps (16 × 32 × 32 × 32, 3 × 3) one
//! forward and backward costs about 300 ms on one core, where the arithmetic is about 1 GFLOP.
//! Here the convolution is `[W | b] · [cols; 1]`: [`Im2Col`] (a custom op whose backward is the
//! adjoint [`Col2Im`]) unfolds the input, the bias rides as a row of ones, and Candle's matmul
//! backward gives both parameter gradients by GEMM. Outside the CPU or for non-`f32` tensors the
//! layer falls back to Candle's `conv2d` (same weights, same result up to rounding).
//! `benches/model.rs` (`conv_train`) measures the two; `tests` pin that their gradients agree.

use candle_core::{CpuStorage, CustomOp1, DType, Layout, Module, Result, Shape, Tensor};

/// A convolution with `weight` `(O, C, k, k)`, `bias` `(O)`, square stride and zero padding.
#[derive(Debug, Clone)]
pub struct Conv {
    weight: Tensor,
    bias: Option<Tensor>,
    stride: usize,
    padding: usize,
}

impl Conv {
    /// The layer of `weight` `(O, C, k, k)` and an optional `bias` `(O)`.
    pub fn new(weight: Tensor, bias: Option<Tensor>, stride: usize, padding: usize) -> Self {
        Self {
            weight,
            bias,
            stride: stride.max(1),
            padding,
        }
    }

    /// The kernel `(O, C, k, k)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias `(O)`.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// Candle's own convolution of `x` (the reference, and the path off the CPU).
    pub fn forward_reference(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.conv2d(&self.weight, self.padding, self.stride, 1, 1)?;
        match &self.bias {
            Some(b) => y.broadcast_add(&b.reshape((1, (), 1, 1))?),
            None => Ok(y),
        }
    }

    fn forward_im2col(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let (o, c_w, kh, kw) = self.weight.dims4()?;
        if c != c_w || kh != kw {
            candle_core::bail!(
                "conv: input has {c} channels, kernel {:?}",
                self.weight.dims()
            );
        }
        let op = Im2Col::new(c, h, w, kh, self.stride, self.padding, self.bias.is_some())?;
        let cols = x.contiguous()?.apply_op1(op)?; // (C·k·k [+1], B·Ho·Wo)
        let mut wm = self.weight.reshape((o, c * kh * kw))?;
        if let Some(bias) = &self.bias {
            wm = Tensor::cat(&[wm, bias.reshape((o, 1))?], 1)?;
        }
        // One GEMM over the whole batch: (O, rows) · (rows, B·Ho·Wo).
        wm.matmul(&cols)?
            .reshape((o, b, op.ho, op.wo))?
            .transpose(0, 1)?
            .contiguous()
    }
}

impl Module for Conv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 && self.weight.dtype() == DType::F32 {
            self.forward_im2col(x)
        } else {
            self.forward_reference(x)
        }
    }
}

/// The unfolding of a `(B, C, H, W)` input into `(C·k·k [+1], B·Ho·Wo)` columns: row
/// `c·k² + i·k + j` holds input `(b, c, y·s + i − p, x·s + j − p)` (0 outside) at column
/// `b·Ho·Wo + y·Wo + x`; with `ones`, a last row of ones (the bias).
#[derive(Debug, Clone, Copy)]
pub struct Im2Col {
    c: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    pad: usize,
    ones: bool,
    ho: usize,
    wo: usize,
}

impl Im2Col {
    /// The unfolding of a `c × h × w` input by a `k × k` kernel.
    pub fn new(
        c: usize,
        h: usize,
        w: usize,
        k: usize,
        stride: usize,
        pad: usize,
        ones: bool,
    ) -> Result<Self> {
        if k == 0 || stride == 0 || h + 2 * pad < k || w + 2 * pad < k {
            candle_core::bail!(
                "im2col: a {k}×{k} kernel does not fit a {h}×{w} input padded by {pad}"
            );
        }
        Ok(Self {
            c,
            h,
            w,
            k,
            stride,
            pad,
            ones,
            ho: (h + 2 * pad - k) / stride + 1,
            wo: (w + 2 * pad - k) / stride + 1,
        })
    }

    fn rows(&self) -> usize {
        self.c * self.k * self.k + usize::from(self.ones)
    }

    /// For output column index `y` (or `x`) and kernel offset `i`: the input index, if inside.
    #[inline]
    fn src(&self, out: usize, i: usize, n: usize) -> Option<usize> {
        (out * self.stride + i)
            .checked_sub(self.pad)
            .filter(|&v| v < n)
    }

    /// The output indices `x0..x1` (of `n_out`) whose input `x·s + j − p` lies inside `0..n`.
    #[inline]
    fn valid(&self, j: usize, n: usize, n_out: usize) -> (usize, usize) {
        let s = self.stride;
        let x0 = self.pad.saturating_sub(j).div_ceil(s);
        let x1 = (n + self.pad).saturating_sub(j).div_ceil(s).min(n_out);
        (x0.min(x1), x1)
    }

    /// Fill row `r` (`b · ho·wo` entries, one block per image) of the columns of the batch `x`.
    fn unfold_row(&self, x: &[f32], r: usize, row: &mut [f32]) {
        let hw_out = self.ho * self.wo;
        if r == self.c * self.k * self.k {
            row.fill(1.0);
            return;
        }
        let (c, i, j) = (r / (self.k * self.k), (r / self.k) % self.k, r % self.k);
        let plane = self.h * self.w;
        for (bi, block) in row.chunks_mut(hw_out).enumerate() {
            let img = &x[(bi * self.c + c) * plane..][..plane];
            for y in 0..self.ho {
                let dst = &mut block[y * self.wo..(y + 1) * self.wo];
                match self.src(y, i, self.h) {
                    None => dst.fill(0.0),
                    Some(sy) => {
                        let line = &img[sy * self.w..(sy + 1) * self.w];
                        let (x0, x1) = self.valid(j, self.w, self.wo);
                        dst[..x0].fill(0.0);
                        dst[x1..].fill(0.0);
                        if x0 < x1 {
                            let first = x0 * self.stride + j - self.pad;
                            if self.stride == 1 {
                                dst[x0..x1].copy_from_slice(&line[first..first + (x1 - x0)]);
                            } else {
                                for (d, sx) in
                                    dst[x0..x1].iter_mut().zip((first..).step_by(self.stride))
                                {
                                    *d = line[sx];
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// The adjoint of the unfolding for image `bi` of `batch`: add the columns `cols` back onto
    /// its gradient `img` (`c·h·w`).
    fn fold_image(&self, cols: &[f32], batch: usize, bi: usize, img: &mut [f32]) {
        let (hw_out, k) = (self.ho * self.wo, self.k);
        let plane = self.h * self.w;
        for c in 0..self.c {
            let chan = &mut img[c * plane..(c + 1) * plane];
            for i in 0..k {
                for j in 0..k {
                    let r = (c * k + i) * k + j;
                    let block = &cols[(r * batch + bi) * hw_out..][..hw_out];
                    for y in 0..self.ho {
                        let Some(sy) = self.src(y, i, self.h) else {
                            continue;
                        };
                        let src = &block[y * self.wo..(y + 1) * self.wo];
                        let line = &mut chan[sy * self.w..(sy + 1) * self.w];
                        let (x0, x1) = self.valid(j, self.w, self.wo);
                        if x0 < x1 {
                            let first = x0 * self.stride + j - self.pad;
                            for (&v, sx) in src[x0..x1].iter().zip((first..).step_by(self.stride)) {
                                line[sx] += v;
                            }
                        }
                    }
                }
            }
        }
    }
}

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{what}: only f32 is supported");
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("{what}: the input must be contiguous"),
    }
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, "im2col")?;
        let (b, c, h, w) = l.shape().dims4()?;
        if (c, h, w) != (self.c, self.h, self.w) {
            candle_core::bail!(
                "im2col: built for {:?}, given {:?}",
                (self.c, self.h, self.w),
                (c, h, w)
            );
        }
        let n = b * self.ho * self.wo;
        let mut out = vec![0f32; self.rows() * n];
        use rayon::prelude::*;
        out.par_chunks_mut(n.max(1))
            .enumerate()
            .for_each(|(r, row)| self.unfold_row(x, r, row));
        Ok((CpuStorage::F32(out), Shape::from((self.rows(), n))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&Col2Im(*self))?))
    }
}

/// The adjoint of [`Im2Col`]: columns `(rows, B·Ho·Wo)` summed back into `(B, C, H, W)`.
#[derive(Debug, Clone, Copy)]
pub struct Col2Im(pub Im2Col);

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let op = &self.0;
        let cols = f32_slice(s, l, "col2im")?;
        let (rows, n) = l.shape().dims2()?;
        let hw_out = op.ho * op.wo;
        if rows != op.rows() || hw_out == 0 || n % hw_out != 0 {
            candle_core::bail!(
                "col2im: built for {} rows of Ho·Wo = {hw_out} blocks, given {:?}",
                op.rows(),
                (rows, n)
            );
        }
        let b = n / hw_out;
        let per_out = op.c * op.h * op.w;
        let mut out = vec![0f32; b * per_out];
        use rayon::prelude::*;
        out.par_chunks_mut(per_out.max(1))
            .enumerate()
            .for_each(|(bi, img)| op.fold_image(cols, b, bi, img));
        Ok((CpuStorage::F32(out), Shape::from((b, op.c, op.h, op.w))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    /// Forward values and every gradient of the im2col path against Candle's conv2d.
    #[allow(clippy::too_many_arguments)]
    fn agree(
        b: usize,
        c: usize,
        o: usize,
        h: usize,
        w: usize,
        k: usize,
        s: usize,
        p: usize,
        bias: bool,
    ) {
        let x = Var::from_tensor(
            &crate::testing::randn(120, 0.0, 1.0, (b, c, h, w), DType::F32).unwrap(),
        )
        .unwrap();
        let wt = Var::from_tensor(
            &crate::testing::randn(121, 0.0, 0.2, (o, c, k, k), DType::F32).unwrap(),
        )
        .unwrap();
        let bs = Var::from_tensor(&crate::testing::randn(122, 0.0, 0.2, o, DType::F32).unwrap())
            .unwrap();
        let conv = Conv::new(
            wt.as_tensor().clone(),
            bias.then(|| bs.as_tensor().clone()),
            s,
            p,
        );
        let y0 = conv.forward_reference(x.as_tensor()).unwrap();
        let y1 = conv.forward(x.as_tensor()).unwrap();
        assert_eq!(y0.dims(), y1.dims());
        let g = crate::testing::randn(123, 0.0, 1.0, y0.dims(), DType::F32).unwrap();
        let grads = |y: &Tensor| {
            let gr = (y * &g).unwrap().sum_all().unwrap().backward().unwrap();
            let mut v = vec![
                gr.get(x.as_tensor()).unwrap().clone(),
                gr.get(wt.as_tensor()).unwrap().clone(),
            ];
            if bias {
                v.push(gr.get(bs.as_tensor()).unwrap().clone());
            }
            v
        };
        let max_rel = |a: &Tensor, b: &Tensor| {
            let d = (a - b)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            let m = a
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
                .max(1.0);
            d / m
        };
        assert!(max_rel(&y0, &y1) < 1e-5, "forward differs");
        for (k, (a, b)) in grads(&y0).iter().zip(&grads(&y1)).enumerate() {
            let e = max_rel(a, b);
            assert!(e < 1e-5, "gradient {k} differs by {e} (relative)");
        }
    }

    #[test]
    fn same_padding_stride_one_matches_candle() {
        agree(3, 5, 4, 9, 7, 3, 1, 1, true);
        agree(2, 3, 2, 6, 6, 1, 1, 0, false);
    }

    #[test]
    fn strided_patchify_and_odd_shapes_match_candle() {
        agree(2, 3, 8, 16, 16, 4, 4, 0, true);
        agree(2, 4, 6, 11, 9, 3, 2, 1, true);
        agree(1, 2, 3, 5, 5, 5, 1, 2, false);
    }

    #[test]
    fn a_kernel_larger_than_the_padded_input_is_an_error() {
        assert!(Im2Col::new(1, 2, 2, 5, 1, 1, false).is_err());
    }
}
