//! The fused linear layer `act(α · (x · Wᵀ + b) + r)` as a Candle custom op: its epilogue, the
//! weight as strided Wᵀ or as column [`Panels`], and the GEMM split into one column block per
//! thread.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

use super::activations::gelu_tanh_in_place;
use super::raw_gemm::{MatRef, SharedDst, gemm_raw};
use super::{contiguous, cpu_f32, gemm_parallelism, kernel_threads};

/// What happens to `x · Wᵀ + b` before it is returned.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Epilogue<'a> {
    /// α, multiplying `x · Wᵀ + b` (the attention scale folded into the query projection).
    pub scale: f32,
    /// r, added after scaling; the same shape as the output.
    pub residual: Option<&'a Tensor>,
    /// The activation applied last.
    pub act: Act,
}

/// An activation fused into a linear layer's pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Act {
    /// None.
    Identity,
    /// `max(x, 0)`.
    Relu,
    /// GELU, tanh approximation (`gelu_pytorch_tanh`, Candle's `gelu`):
    /// `x/2 · (1 + tanh(√(2/π) · (x + 0.044715 x³)))`.
    GeluTanh,
}

impl Epilogue<'_> {
    /// No scaling, no residual, no activation: a plain linear layer.
    pub(crate) const NONE: Epilogue<'static> = Epilogue {
        scale: 1.0,
        residual: None,
        act: Act::Identity,
    };
}

/// A frozen weight W (N, K) as the fused kernel reads it.
#[derive(Debug, Clone, Copy)]
pub(crate) enum WeightRef<'a> {
    /// A CPU f32 tensor in any layout (read through its strides).
    Strided(&'a Tensor),
    /// Column panels of Wᵀ.
    Panels(&'a Panels),
}

/// The custom op: applied to `x` (…, K), it holds `W` (N, K) and `b` (N).
pub(crate) struct LinearOp<'a> {
    /// W (N, K).
    pub weight: WeightRef<'a>,
    /// b (N), if the layer has one.
    pub bias: Option<&'a Tensor>,
    /// Scale, residual and activation applied to `x · Wᵀ + b`.
    pub epilogue: Epilogue<'a>,
}

impl CustomOp1 for LinearOp<'_> {
    fn name(&self) -> &'static str {
        "cofl-fused-linear"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = match storage {
            CpuStorage::F32(v) => contiguous(v, layout, "the input")?,
            _ => candle_core::bail!("fused linear: the input is not f32"),
        };
        let dims = layout.dims();
        let Some((&k, rows)) = dims.split_last() else {
            candle_core::bail!("fused linear: the input is a scalar");
        };
        let m: usize = rows.iter().product();

        let w_guard = match self.weight {
            WeightRef::Strided(w) => Some(w.storage_and_layout()),
            WeightRef::Panels(_) => None,
        };
        let (w, (n, wk)) = match (&w_guard, self.weight) {
            (Some((storage, layout)), _) => {
                let data = cpu_f32(storage, "the weight")?;
                let (n, wk) = layout.shape().dims2()?;
                // Wᵀ (k × n): row stride = W's column stride, column stride = its row stride.
                let wt = MatRef {
                    data,
                    offset: layout.start_offset(),
                    rs: layout.stride()[1],
                    cs: layout.stride()[0],
                };
                (Weights::Strided(wt), (n, wk))
            }
            (None, WeightRef::Panels(p)) => (Weights::Panels(p), p.dims()),
            (None, WeightRef::Strided(_)) => unreachable!("a strided weight has its guard"),
        };
        if wk != k {
            candle_core::bail!("fused linear: input has {k} features, weight expects {wk}");
        }

        let mut out_dims = rows.to_vec();
        out_dims.push(n);
        let Epilogue {
            scale,
            residual,
            act,
        } = self.epilogue;

        let bias_guard = self.bias.map(Tensor::storage_and_layout);
        let bias = match &bias_guard {
            Some((s, l)) => {
                let b = contiguous(cpu_f32(s, "the bias")?, l, "the bias")?;
                if b.len() != n {
                    candle_core::bail!("fused linear: bias has {} entries, not {n}", b.len());
                }
                Some(b)
            }
            None => None,
        };
        let residual_guard = residual.map(Tensor::storage_and_layout);
        let residual = match &residual_guard {
            Some((s, l)) => {
                let r = contiguous(cpu_f32(s, "the residual")?, l, "the residual")?;
                if l.dims() != out_dims.as_slice() {
                    candle_core::bail!(
                        "fused linear: residual shape {:?} is not the output shape {out_dims:?}",
                        l.dims()
                    );
                }
                Some(r)
            }
            None => None,
        };

        let parts = LinearParts {
            x,
            w,
            bias,
            residual,
            scale,
            act,
        };
        let dst = parts.compute((m, n, k));
        Ok((CpuStorage::F32(dst), Shape::from(out_dims)))
    }
}

/// Wᵀ (k × n) as [`LinearParts`] reads it.
#[derive(Clone, Copy)]
enum Weights<'a> {
    Strided(MatRef<'a>),
    Panels(&'a Panels),
}

/// The operands of one fused linear layer: x (m × k) row-major, Wᵀ (k × n), b (n), r (m × n)
/// row-major.
struct LinearParts<'a> {
    x: &'a [f32],
    w: Weights<'a>,
    bias: Option<&'a [f32]>,
    residual: Option<&'a [f32]>,
    scale: f32,
    act: Act,
}

/// Columns of Wᵀ per panel: the AVX-512 micro-kernel's 64-row tile (of the transposed product
/// `gemm` computes), so that a panel is exactly one block of what `gemm` packs.
pub(crate) const PANEL: usize = 64;

/// A frozen weight W (n × k), stored as Wᵀ cut into column panels: panel p holds columns
/// p·[`PANEL`] … of Wᵀ (rows of W) as one k × width row-major block, 64-byte aligned.
///
/// `gemm` packs a strided weight into such blocks on every call, reading one cache line per row
/// of the (k × n) matrix; from panels the packing reads contiguous memory, which the hardware
/// prefetcher streams. That matters where a weight is read from memory on every call for few
/// rows (the fusion stack: 196 rows, 156 MB of weights); for thousands of rows (the query
/// decoder) the strided layout measured faster.
pub(crate) struct Panels {
    data: Vec<f32>,
    /// Index of the first element: the 64-byte aligned one.
    start: usize,
    n: usize,
    k: usize,
}

impl std::fmt::Debug for Panels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Panels({} x {})", self.n, self.k)
    }
}

impl Panels {
    /// Elements per cache line: panels start on one.
    const ALIGN: usize = 64 / size_of::<f32>();

    /// The panels of `weight` (n, k): f32, any layout, any device.
    pub(crate) fn new(weight: &Tensor) -> Result<Self> {
        let (n, k) = weight.dims2()?;
        let w = weight
            .to_device(&candle_core::Device::Cpu)?
            .to_dtype(candle_core::DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let mut data = vec![0f32; n * k + Self::ALIGN];
        // Moving the Vec later does not move its heap buffer, so `start` stays aligned.
        let start = data.as_ptr().align_offset(64).min(Self::ALIGN);
        let panels = data[start..start + n * k].chunks_mut((PANEL * k).max(1));
        for (p, panel) in panels.enumerate().filter(|_| k > 0) {
            let width = panel.len() / k;
            for (i, row) in panel.chunks_exact_mut(width).enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = w[(p * PANEL + j) * k + i];
                }
            }
        }
        Ok(Self { data, start, n, k })
    }

    /// (n, k): outputs, inputs.
    pub(crate) fn dims(&self) -> (usize, usize) {
        (self.n, self.k)
    }

    /// W (n, k) as a tensor again.
    pub(crate) fn to_weight(&self, device: &candle_core::Device) -> Result<Tensor> {
        let (n, k) = (self.n, self.k);
        let mut w = vec![0f32; n * k];
        for c in 0..n {
            let panel = self.panel(c / PANEL);
            for i in 0..k {
                w[c * k + i] = panel.data[panel.offset + i * panel.rs + c % PANEL];
            }
        }
        Tensor::from_vec(w, (n, k), device)
    }

    /// Panel p: a k × width view (width = PANEL except for the last).
    fn panel(&self, p: usize) -> MatRef<'_> {
        let c0 = p * PANEL;
        MatRef {
            data: &self.data,
            offset: self.start + c0 * self.k,
            rs: PANEL.min(self.n - c0),
            cs: 1,
        }
    }
}

/// The column blocks the output is split into, one per thread, each a whole number of panels
/// (multiples of [`PANEL`] columns, the AVX-512 micro-kernel's tile) except the last.
fn column_blocks(n: usize, threads: usize) -> Vec<(usize, usize)> {
    const TILE: usize = PANEL;
    let blocks = threads.clamp(1, n.div_ceil(TILE).max(1));
    let width = n.div_ceil(blocks).div_ceil(TILE) * TILE;
    (0..n)
        .step_by(width.max(1))
        .map(|c0| (c0, width.min(n - c0)))
        .collect()
}

impl LinearParts<'_> {
    /// `dst := act(α·(x·Wᵀ + b) + r)`, dst m × n row-major.
    ///
    /// Off rayon's pool and with several threads, the output columns are split into one block
    /// per thread, each computed start to finish (initialization, GEMM, activation) on its
    /// thread with a single-threaded GEMM: each thread then packs only its own part of the
    /// weight and the blocks never wait for one another. At the fusion stack's 196 rows this is
    /// measured faster than `gemm`'s own threading (which synchronizes at every depth block).
    fn compute(&self, dims: (usize, usize, usize)) -> Vec<f32> {
        self.compute_blocks(dims, kernel_threads())
    }

    /// [`Self::compute`] in `threads` column blocks.
    #[allow(unsafe_code)]
    fn compute_blocks(&self, (m, n, k): (usize, usize, usize), threads: usize) -> Vec<f32> {
        let weight_fits = match self.w {
            Weights::Strided(wt) => wt.fits(k, n),
            Weights::Panels(p) => p.dims() == (n, k),
        };
        assert!(
            self.x.len() >= m * k && weight_fits,
            "operand out of bounds"
        );
        assert!(self.bias.is_none_or(|b| b.len() == n), "bias size");
        assert!(
            self.residual.is_none_or(|r| r.len() == m * n),
            "residual size"
        );
        // r + α·b, written once (no zeroing pass first): the GEMM accumulates into it.
        let mut dst: Vec<f32> = Vec::with_capacity(m * n);
        match (self.residual, self.bias) {
            (Some(r), Some(b)) => {
                for row in r.chunks_exact(n.max(1)) {
                    dst.extend(row.iter().zip(b).map(|(&r, &b)| r + self.scale * b));
                }
            }
            (Some(r), None) => dst.extend_from_slice(r),
            (None, Some(b)) => {
                for _ in 0..m {
                    dst.extend(b.iter().map(|&b| self.scale * b));
                }
            }
            (None, None) => {}
        }
        dst.resize(m * n, 0.0);
        if m == 0 || n == 0 {
            return dst;
        }
        let blocks = column_blocks(n, threads);
        let gemm_par = if blocks.len() == 1 {
            gemm_parallelism()
        } else {
            gemm::Parallelism::None
        };
        let out = SharedDst(dst.as_mut_ptr());
        let run = |&(c0, nc): &(usize, usize)| {
            if k > 0 {
                let x = MatRef {
                    data: self.x,
                    offset: 0,
                    rs: k,
                    cs: 1,
                };
                // (first column, width, Wᵀ's columns there) of each GEMM of this block.
                let products: Vec<(usize, usize, MatRef)> = match self.w {
                    Weights::Strided(wt) => vec![(
                        c0,
                        nc,
                        MatRef {
                            offset: wt.offset + c0 * wt.cs,
                            ..wt
                        },
                    )],
                    Weights::Panels(panels) => (c0 / PANEL..(c0 + nc).div_ceil(PANEL))
                        .map(|p| {
                            let panel = panels.panel(p);
                            (p * PANEL, panel.rs, panel)
                        })
                        .collect(),
                };
                for (col, width, wt) in products {
                    // SAFETY: the destination (m × width at column `col`, row stride n) lies
                    // inside `dst` (m · n elements; the columns are inside this block, inside
                    // 0..n); x is m × k row-major inside its slice and Wᵀ's columns col..col +
                    // width inside their buffer (both asserted above, panels by construction).
                    // Blocks write disjoint columns and read only their own.
                    unsafe {
                        gemm_raw(
                            (m, width, k),
                            out.at(col),
                            n,
                            true,
                            x,
                            wt,
                            1.0,
                            self.scale,
                            gemm_par,
                        )
                    };
                }
            }
            if self.act != Act::Identity {
                for i in 0..m {
                    // SAFETY: row i, columns c0..c0 + nc of the m × n destination: inside `dst`
                    // (its length is m · n), and no other block touches these columns.
                    let row = unsafe { std::slice::from_raw_parts_mut(out.at(i * n + c0), nc) };
                    match self.act {
                        Act::Identity => {}
                        Act::Relu => row.iter_mut().for_each(|v| *v = v.max(0.0)),
                        Act::GeluTanh => gelu_tanh_in_place(row),
                    }
                }
            }
        };
        if blocks.len() > 1 {
            use rayon::prelude::*;
            blocks.par_iter().for_each(run);
        } else {
            blocks.iter().for_each(run);
        }
        dst
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The column blocks tile 0..n in order, in at most `threads` blocks, each a multiple
        /// of 64 columns but the last.
        #[test]
        fn column_blocks_tile_the_output(n in 1usize..2000, threads in 1usize..9) {
            let blocks = column_blocks(n, threads);
            prop_assert!(!blocks.is_empty() && blocks.len() <= threads);
            let mut next = 0;
            for (i, &(c0, nc)) in blocks.iter().enumerate() {
                prop_assert_eq!(c0, next);
                prop_assert!(nc > 0);
                if i + 1 < blocks.len() {
                    prop_assert_eq!(nc % 64, 0);
                }
                next += nc;
            }
            prop_assert_eq!(next, n);
        }
    }

    /// Every epilogue, in 1 to 4 column blocks, against a brute-force loop.
    #[test]
    fn blocks_match_brute_force() -> Result<()> {
        let (m, k, n) = (5, 7, 200);
        let val = |i: usize, s: usize| ((i * 37 + s * 11) % 17) as f32 / 8.0 - 1.0;
        let x: Vec<f32> = (0..m * k).map(|i| val(i, 1)).collect();
        let wt: Vec<f32> = (0..k * n).map(|i| val(i, 2)).collect(); // (k, n) row-major
        let dev = candle_core::Device::Cpu;
        let w = Tensor::from_vec(wt.clone(), (k, n), &dev)?.t()?; // W (n, k), strided
        let panels = Panels::new(&w)?;
        assert_eq!(panels.dims(), (n, k));
        assert_eq!(
            panels.data.as_ptr().wrapping_add(panels.start) as usize % 64,
            0
        );
        let back = panels.to_weight(&dev)?;
        assert_eq!(back.to_vec2::<f32>()?, w.to_vec2::<f32>()?);
        let strided = Weights::Strided(MatRef {
            data: &wt,
            offset: 0,
            rs: n,
            cs: 1,
        });
        let b: Vec<f32> = (0..n).map(|i| val(i, 3)).collect();
        let r: Vec<f32> = (0..m * n).map(|i| val(i, 4)).collect();
        for (threads, w) in (1..=4).flat_map(|t| [(t, strided), (t, Weights::Panels(&panels))]) {
            for (bias, residual, relu) in [
                (false, false, false),
                (true, true, true),
                (true, false, true),
            ] {
                let parts = LinearParts {
                    x: &x,
                    w,
                    bias: bias.then_some(&b[..]),
                    residual: residual.then_some(&r[..]),
                    scale: 0.5,
                    act: if relu { Act::Relu } else { Act::Identity },
                };
                let dst = parts.compute_blocks((m, n, k), threads);
                for i in 0..m {
                    for j in 0..n {
                        let dot: f32 = (0..k).map(|l| x[i * k + l] * wt[l * n + j]).sum();
                        let mut want = 0.5 * (dot + if bias { b[j] } else { 0.0 });
                        if residual {
                            want += r[i * n + j];
                        }
                        if relu {
                            want = want.max(0.0);
                        }
                        let got = dst[i * n + j];
                        assert!(
                            (got - want).abs() < 1e-4,
                            "{threads} blocks ({i}, {j}): {got} vs {want}"
                        );
                    }
                }
            }
        }
        Ok(())
    }
}
