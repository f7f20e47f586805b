//! Fused CPU inference kernels.
//!
//! **Linear layers** compute
//!
//! ```text
//! out = act(α · (x · Wᵀ + b) + r)
//! ```
//!
//! in one output buffer. Candle computes `x.matmul(w.t())` into a fresh zeroed buffer and then
//! adds the bias, the residual and the activation as three more passes, each with a buffer of its
//! own. Here the buffer is written once with `r + α·b`, the GEMM accumulates `α · x · Wᵀ` into
//! it (`gemm`'s `dst := dst + β·lhs·rhs`), and ReLU is applied in place. The weight is read
//! through its strides (frozen weights are stored transposed, see [`super::layers::Dense`]), or
//! from [`Panels`]: Wᵀ cut into contiguous, aligned 64-column blocks, for the layers that see few
//! rows per call and read their weights from memory every time (the fusion stack). With several
//! threads the output columns are split into one block per thread.
//!
//! **Attention** ([`attention`]) runs head by head on packed keys and values, reading every
//! operand in place and writing each head's output straight into its columns.
//!
//! **Threads.** The kernels use Candle's thread count, except inside [`serial`] (a caller that
//! already spreads independent work over rayon's pool, as the query decoder does with its
//! chunks). [`on_pool`] moves a whole forward pass onto the pool, so that the kernels' parallel
//! parts are handed between workers that are already awake.
//!
//! This is an inference-only path: it has no backward pass, so the layers take it only when
//! nothing involved tracks gradients, everything is f32 on the CPU and the inputs are contiguous.
//! Everything else goes through Candle's differentiable operations, which compute the same
//! function (tests in `layers.rs` and `tests/cofl.rs` check that they agree).
//!
//! Size: just over 1,000 lines with its tests: the kernels share one threading scheme and one
//! unsafe GEMM entry point, kept in one file so the unsafe surface is reviewed in one place.

use std::cell::Cell;

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Storage, Tensor};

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
    pub weight: WeightRef<'a>,
    pub bias: Option<&'a Tensor>,
    pub epilogue: Epilogue<'a>,
}

/// The f32 host buffer of a CPU storage.
fn cpu_f32<'s>(storage: &'s Storage, what: &str) -> Result<&'s [f32]> {
    match storage {
        Storage::Cpu(CpuStorage::F32(v)) => Ok(v),
        _ => candle_core::bail!("fused linear: {what} is not an f32 CPU tensor"),
    }
}

/// The contiguous elements of `layout` in `data`, or an error naming `what`.
fn contiguous<'s>(data: &'s [f32], layout: &Layout, what: &str) -> Result<&'s [f32]> {
    match layout.contiguous_offsets() {
        Some((start, end)) if end <= data.len() => Ok(&data[start..end]),
        _ => candle_core::bail!("fused linear: {what} is not contiguous"),
    }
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

/// `*mut f32` that may cross threads: the column blocks below write disjoint elements.
#[derive(Clone, Copy)]
struct SharedDst(*mut f32);

impl SharedDst {
    /// The pointer to element `i` (a method, so that closures capture the whole wrapper).
    fn at(self, i: usize) -> *mut f32 {
        self.0.wrapping_add(i)
    }
}
// SAFETY: only used by `LinearParts::compute` and `attention`, whose parallel tasks write
// disjoint elements.
#[allow(unsafe_code)]
unsafe impl Send for SharedDst {}
#[allow(unsafe_code)]
unsafe impl Sync for SharedDst {}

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

/// A strided f32 matrix view: element (i, j) is `data[offset + i·rs + j·cs]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct MatRef<'a> {
    pub data: &'a [f32],
    pub offset: usize,
    pub rs: usize,
    pub cs: usize,
}

impl MatRef<'_> {
    /// Whether every element of a rows × cols view lies inside `data`.
    fn fits(&self, rows: usize, cols: usize) -> bool {
        rows == 0
            || cols == 0
            || self.offset + (rows - 1) * self.rs + (cols - 1) * self.cs < self.data.len()
    }
}

thread_local! {
    /// Set while this thread runs one part of a caller's coarser-grained parallel loop.
    static SERIAL: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with the fused kernels single-threaded on this thread: for a caller that already
/// spreads independent work (query chunks) over rayon's pool.
pub(crate) fn serial<T>(f: impl FnOnce() -> T) -> T {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            SERIAL.set(self.0);
        }
    }
    let _restore = Restore(SERIAL.replace(true));
    f()
}

/// The threads one fused kernel may use: Candle's thread count, or 1 inside [`serial`].
fn kernel_threads() -> usize {
    if SERIAL.get() {
        1
    } else {
        candle_core::utils::get_num_threads()
    }
}

/// Runs `f` on a worker of rayon's pool (the calling thread waits once), so that the fused
/// kernels' parallel parts inside it are handed between workers that are already awake instead
/// of waking the pool from outside for every operation.
pub(crate) fn on_pool<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    if kernel_threads() > 1 && rayon::current_thread_index().is_none() {
        rayon::scope(|_| f())
    } else {
        f()
    }
}

/// The thread count for one GEMM: see [`kernel_threads`].
pub(crate) fn gemm_parallelism() -> gemm::Parallelism {
    let threads = kernel_threads();
    if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    }
}

/// `dst := lhs·rhs` on this thread, for an m × n destination of row stride `dst_rs` (column
/// stride 1), lhs m × k and rhs k × n. Panics if any view does not fit its slice: the bounds that
/// make the raw GEMM call sound.
#[allow(unsafe_code)]
fn gemm_into(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    dst_rs: usize,
    lhs: MatRef,
    rhs: MatRef,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(n <= dst_rs || m == 1, "destination rows overlap");
    assert!(
        (m - 1) * dst_rs + n <= dst.len(),
        "destination out of bounds"
    );
    assert!(lhs.fits(m, k) && rhs.fits(k, n), "operand out of bounds");
    let serial = gemm::Parallelism::None;
    // SAFETY: the asserts above keep every element the kernel reads or writes inside its slice
    // (k = 0 reads no operand); dst is borrowed mutably, so it aliases neither operand.
    unsafe {
        gemm_raw(
            (m, n, k),
            dst.as_mut_ptr(),
            dst_rs,
            false,
            lhs,
            rhs,
            0.0,
            1.0,
            serial,
        )
    }
}

/// `gemm::gemm` on row-major-destination views: dst (m × n, row stride `dst_rs`, column stride
/// 1) `:= α·dst + β·lhs·rhs`.
///
/// # Safety
/// Every element of the m × n destination block must be valid for reads and writes and touched
/// by no one else during the call, and lhs (m × k) and rhs (k × n) must fit their slices.
#[allow(unsafe_code)]
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_raw(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    dst_rs: usize,
    read_dst: bool,
    lhs: MatRef,
    rhs: MatRef,
    alpha: f32,
    beta: f32,
    parallelism: gemm::Parallelism,
) {
    // SAFETY: the caller's contract.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_rs as isize,
            read_dst,
            lhs.data.as_ptr().wrapping_add(lhs.offset),
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.data.as_ptr().wrapping_add(rhs.offset),
            rhs.cs as isize,
            rhs.rs as isize,
            alpha,
            beta,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// The contiguous f32 elements of a CPU tensor, with the read guard that keeps them alive.
fn with_slice<T>(t: &Tensor, what: &str, f: impl FnOnce(&[f32]) -> Result<T>) -> Result<T> {
    let (storage, layout) = t.storage_and_layout();
    f(contiguous(cpu_f32(&storage, what)?, layout, what)?)
}

/// Multi-head scaled dot-product attention for inference, `softmax(q_h · k_hᵀ + bias) · v_h` for
/// every batch element and head, in one pass per head: the queries, keys and values are read in
/// place through their strides (no head split copies), the scores and probabilities share one
/// buffer per head, and the heads run in parallel on rayon's pool with single-threaded GEMMs.
///
/// q: (B, Nq, Wq) contiguous, the (already scaled) queries in columns `q_col..q_col + dim`;
/// kv: (B, Nk, Wkv) contiguous, the keys in columns `k_col..k_col + dim` and the values in
/// `v_col..v_col + dim` (q and kv may be the same packed tensor); bias: optional additive
/// (B, 1, 1, Nk) → (B, Nq, dim)
pub(crate) fn attention(
    (q, q_col): (&Tensor, usize),
    (kv, k_col, v_col): (&Tensor, usize, usize),
    dim: usize,
    num_heads: usize,
    bias: Option<&Tensor>,
) -> Result<Tensor> {
    let (b, nq, wq) = q.dims3()?;
    let (kb, nk, wkv) = kv.dims3()?;
    let (h, d) = (num_heads, dim);
    let fits = q_col + d <= wq && k_col + d <= wkv && v_col + d <= wkv;
    if kb != b || !fits || h == 0 || d % h != 0 {
        candle_core::bail!(
            "fused attention: q {:?}, kv {:?}, width {d} and {h} heads do not match",
            q.dims(),
            kv.dims()
        );
    }
    let dh = d / h;
    if let Some(bias) = bias {
        if bias.dims() != [b, 1, 1, nk] {
            candle_core::bail!(
                "fused attention: bias {:?} is not (B, 1, 1, Nk)",
                bias.dims()
            );
        }
    }
    let mut out = vec![0f32; b * nq * d];
    let dst = SharedDst(out.as_mut_ptr());
    with_slice(q, "the queries", |qs| {
        with_slice(kv, "the keys and values", |kvs| {
            let bias_guard = bias.map(Tensor::storage_and_layout);
            let bs = match &bias_guard {
                Some((s, l)) => Some(contiguous(cpu_f32(s, "the bias")?, l, "the bias")?),
                None => None,
            };
            let head = |t: usize| {
                let (bi, hi) = (t / h, t % h);
                SCORES.with_borrow_mut(|p| {
                    // Reused across calls: gemm overwrites it (no read), so no zeroing needed.
                    p.resize(p.len().max(nq * nk), 0.0);
                    let p = &mut p[..nq * nk];
                    let q_h = MatRef {
                        data: qs,
                        offset: bi * nq * wq + q_col + hi * dh,
                        rs: wq,
                        cs: 1,
                    };
                    // k_hᵀ: (dh, Nk), columns hi·dh… of the keys.
                    let k_t = MatRef {
                        data: kvs,
                        offset: bi * nk * wkv + k_col + hi * dh,
                        rs: 1,
                        cs: wkv,
                    };
                    gemm_into((nq, nk, dh), p, nk, q_h, k_t);
                    softmax_rows(p, nk, bs.map(|bs| &bs[bi * nk..(bi + 1) * nk]));
                    let probs = MatRef {
                        data: p,
                        offset: 0,
                        rs: nk,
                        cs: 1,
                    };
                    // v_h: (Nk, dh), columns d + hi·dh… .
                    let v_h = MatRef {
                        data: kvs,
                        offset: bi * nk * wkv + v_col + hi * dh,
                        rs: wkv,
                        cs: 1,
                    };
                    head_product(dst, (bi, hi), (nq, nk, d, dh), probs, v_h);
                });
            };
            if kernel_threads() > 1 {
                use rayon::prelude::*;
                (0..b * h).into_par_iter().for_each(head);
            } else {
                (0..b * h).for_each(head);
            }
            Ok(())
        })
    })?;
    Tensor::from_vec(out, (b, nq, d), q.device())
}

thread_local! {
    /// The attention scores of one head, kept between calls.
    static SCORES: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Writes `probs · v_h` (Nq × dh) into columns hi·dh… of batch element bi of the (B, Nq, d)
/// output behind `dst`, which holds B · Nq · d elements.
#[allow(unsafe_code)]
fn head_product(
    dst: SharedDst,
    (bi, hi): (usize, usize),
    (nq, nk, d, dh): (usize, usize, usize, usize),
    probs: MatRef,
    v_h: MatRef,
) {
    if nq == 0 || dh == 0 {
        return;
    }
    assert!(
        probs.fits(nq, nk) && v_h.fits(nk, dh),
        "operand out of bounds"
    );
    assert!(hi * dh + dh <= d, "head outside the row");
    // SAFETY: the block (nq × dh at column hi·dh of batch element bi, row stride d) lies inside
    // the B · Nq · d output; each (bi, hi) is written by exactly one task, and the blocks of
    // different tasks are disjoint. The operands fit their slices (asserted).
    let serial = gemm::Parallelism::None;
    let at = dst.at(bi * nq * d + hi * dh);
    unsafe { gemm_raw((nq, dh, nk), at, d, false, probs, v_h, 0.0, 1.0, serial) }
}

/// `row := softmax(row + bias)` for every `nk`-long row of `p`, on the widest vector unit the
/// CPU has: the crate is compiled for baseline x86-64 (SSE2), so the loops are compiled again
/// with AVX-512 or AVX2 enabled and picked at run time.
#[allow(unsafe_code)]
fn softmax_rows(p: &mut [f32], nk: usize, bias: Option<&[f32]>) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked just above.
            return unsafe { softmax_rows_avx512(p, nk, bias) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            return unsafe { softmax_rows_avx2(p, nk, bias) };
        }
    }
    softmax_rows_portable(p, nk, bias);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(unsafe_code)]
unsafe fn softmax_rows_avx512(p: &mut [f32], nk: usize, bias: Option<&[f32]>) {
    softmax_rows_portable(p, nk, bias);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
unsafe fn softmax_rows_avx2(p: &mut [f32], nk: usize, bias: Option<&[f32]>) {
    softmax_rows_portable(p, nk, bias);
}

#[inline(always)]
fn softmax_rows_portable(p: &mut [f32], nk: usize, bias: Option<&[f32]>) {
    for row in p.chunks_exact_mut(nk.max(1)) {
        softmax_in_place(row, bias);
    }
}

/// `row := gelu_tanh(row)` ([`Act::GeluTanh`]) on the widest vector unit the CPU has (as
/// [`softmax_rows`]), in the pass that writes the layer's output instead of a pass and a buffer
/// of its own: 0.38 ms for the (196, 3072) activations of one SigLIP 2 base layer on one thread.
#[allow(unsafe_code)]
fn gelu_tanh_in_place(row: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked just above.
            return unsafe { gelu_tanh_avx512(row) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            return unsafe { gelu_tanh_avx2(row) };
        }
    }
    gelu_tanh_portable(row);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(unsafe_code)]
unsafe fn gelu_tanh_avx512(row: &mut [f32]) {
    gelu_tanh_portable(row);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
unsafe fn gelu_tanh_avx2(row: &mut [f32]) {
    gelu_tanh_portable(row);
}

#[inline(always)]
fn gelu_tanh_portable(row: &mut [f32]) {
    for v in row {
        *v = gelu_tanh(*v);
    }
}

/// `x/2 · (1 + tanh(u))` with u = √(2/π)·(x + 0.044715 x³), written as `x · σ(2u)` and
/// σ(2u) from e = e^(−2|u|) ≤ 1 ([`exp_nonpositive`]): `1/(1 + e)` for u ≥ 0, `e/(1 + e)` below,
/// so that nothing overflows and every step is a vector instruction.
#[inline(always)]
fn gelu_tanh(x: f32) -> f32 {
    const SQRT_2_OVER_PI: f32 = 0.797_884_6;
    let u = SQRT_2_OVER_PI * (x + 0.044_715 * x * x * x);
    let e = exp_nonpositive(-2.0 * u.abs());
    let inv = 1.0 / (1.0 + e);
    let sigmoid = if u >= 0.0 { inv } else { e * inv };
    x * sigmoid
}

/// Lanes of the reductions in [`softmax_in_place`]: one AVX-512 register of f32.
const LANES: usize = 16;

/// `row := softmax(row + bias)`, max-subtracted as Candle's kernel. The max and the sum are
/// reduced in [`LANES`] independent accumulators, so that they vectorize (a single running sum is
/// a chain the compiler must keep in order).
#[inline(always)]
fn softmax_in_place(row: &mut [f32], bias: Option<&[f32]>) {
    if let Some(bias) = bias {
        for (x, b) in row.iter_mut().zip(bias) {
            *x += b;
        }
    }
    let mut lanes = [f32::NEG_INFINITY; LANES];
    let mut chunks = row.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (m, &x) in lanes.iter_mut().zip(chunk) {
            *m = if x > *m { x } else { *m };
        }
    }
    let max = lanes
        .iter()
        .chain(chunks.remainder())
        .copied()
        .fold(f32::NEG_INFINITY, f32::max);
    let mut sums = [0f32; LANES];
    let mut chunks = row.chunks_exact_mut(LANES);
    for chunk in &mut chunks {
        for (s, x) in sums.iter_mut().zip(chunk) {
            *x = exp_nonpositive(*x - max);
            *s += *x;
        }
    }
    let mut sum = 0.0;
    for x in chunks.into_remainder() {
        *x = exp_nonpositive(*x - max);
        sum += *x;
    }
    let inv = 1.0 / (sums.iter().sum::<f32>() + sum);
    for x in row.iter_mut() {
        *x *= inv;
    }
}

/// `eˣ` for x ≤ 0 (softmax after max subtraction), branch-free so that the loops around it
/// vectorize, where `f32::exp` is a libm call per element. x = n·ln 2 + r with |r| ≤ ln 2 / 2,
/// `eʳ` by its degree-6 Taylor polynomial (truncation error below 2e-8 relative), `2ⁿ` by building
/// the exponent bits. Within 4 ulp of `f32::exp` (a test checks); 0 below ln of f32's smallest
/// normal (about -87.34), NaN stays NaN.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    // ln(f32::MIN_POSITIVE): from here down, 2ⁿ would leave the normal range.
    const MIN_X: f32 = -87.336_54;
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split so that n · LN2_HI is exact for the n that occur (|n| ≤ 126).
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // 1.5 · 2²³: adding and subtracting it rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    // Comparisons and selects only (no saturating float-to-int cast), so that every step maps
    // to a vector instruction. A NaN x takes MIN_X here and is put back at the end.
    let xc = if x > MIN_X { x } else { MIN_X };
    let shifted = xc * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // `shifted` holds n + 1.5·2²³, so its low mantissa bits are n (two's complement, n ≥ -126):
    // adding 127 gives 2ⁿ's biased exponent.
    let biased = shifted
        .to_bits()
        .wrapping_sub(ROUND.to_bits())
        .wrapping_add(127);
    let y = p * f32::from_bits(biased << 23);
    let y = if x < MIN_X { 0.0 } else { y };
    if x.is_nan() { x } else { y }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The polynomial exponential against libm's on a dense sweep of [-90, 0].
    #[test]
    fn exp_nonpositive_matches_libm() {
        let mut worst = 0f32;
        for i in 0..=900_000 {
            let x = -(i as f32) * 1e-4;
            let (got, want) = (exp_nonpositive(x), x.exp());
            if want > f32::MIN_POSITIVE {
                let ulp = (got.to_bits() as i64 - want.to_bits() as i64).abs() as f32;
                worst = worst.max(ulp);
            } else {
                assert!(got <= f32::MIN_POSITIVE * 2.0, "e^{x} = {got}, want {want}");
            }
        }
        assert!(worst <= 4.0, "worst error {worst} ulp");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(f32::NEG_INFINITY), 0.0);
        assert!(exp_nonpositive(f32::NAN).is_nan());
    }

    /// The dispatched softmax (widest vector unit of this CPU) and the portable one against an
    /// f64 reference, on rows shorter than, equal to and longer than the lane count, with and
    /// without a padding bias.
    #[test]
    fn softmax_rows_match_f64_reference() {
        for nk in [1, 5, 16, 17, 40, 196] {
            let rows = 3;
            let p: Vec<f32> = (0..rows * nk)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.21)
                .collect();
            let bias: Vec<f32> = (0..nk)
                .map(|j| if j % 3 == 2 { -1e9 } else { 0.0 })
                .collect();
            for with_bias in [false, true] {
                let b = with_bias.then_some(&bias[..]);
                let (mut got, mut portable) = (p.clone(), p.clone());
                softmax_rows(&mut got, nk, b);
                softmax_rows_portable(&mut portable, nk, b);
                got.extend(portable);
                for (row, out) in p.chunks_exact(nk).cycle().zip(got.chunks_exact(nk)) {
                    let z: Vec<f64> = row
                        .iter()
                        .zip(&bias)
                        .map(|(&x, &bj)| f64::from(x) + if with_bias { f64::from(bj) } else { 0.0 })
                        .collect();
                    let max = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    let sum: f64 = z.iter().map(|v| (v - max).exp()).sum();
                    for (v, &o) in z.iter().zip(out) {
                        let want = (v - max).exp() / sum;
                        assert!((f64::from(o) - want).abs() < 1e-6, "nk {nk}: {o} vs {want}");
                    }
                }
            }
        }
    }

    /// The vectorized GELU (tanh form) against the formula in f64 on a dense sweep of
    /// [-12, 12], and its limits.
    #[test]
    fn gelu_tanh_matches_f64_formula() {
        let xs: Vec<f32> = (-120_000..=120_000).map(|i| i as f32 * 1e-4).collect();
        let mut got = xs.clone();
        gelu_tanh_in_place(&mut got);
        let mut portable = xs.clone();
        gelu_tanh_portable(&mut portable);
        for ((&x, &g), &p) in xs.iter().zip(&got).zip(&portable) {
            let xd = f64::from(x);
            let u = (2.0 / std::f64::consts::PI).sqrt() * (xd + 0.044715 * xd.powi(3));
            let want = 0.5 * xd * (1.0 + u.tanh());
            let tol = 2e-7 * xd.abs().max(1.0);
            assert!(
                (f64::from(g) - want).abs() < tol,
                "gelu({x}) = {g}, want {want}"
            );
            assert_eq!(
                g.to_bits(),
                p.to_bits(),
                "dispatched and portable differ at {x}"
            );
        }
        let mut edge = [-1e30, 0.0, 1e30, f32::INFINITY, f32::NAN];
        gelu_tanh_in_place(&mut edge);
        assert_eq!(&edge[..4], &[0.0, 0.0, 1e30, f32::INFINITY]);
        assert!(edge[4].is_nan());
    }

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
