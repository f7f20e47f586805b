//! Fused CPU inference kernels.
//!
//! **Linear layers** ([`linear`]) compute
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
//! **Attention** ([`attention()`], in [`mod@attention`]) runs head by head on packed keys and
//! values, reading every operand in place and writing each head's output straight into its
//! columns; its softmax is compiled for AVX-512 and AVX2 and picked at run time, as the GELU of
//! the linear epilogue is ([`activations`]).
//!
//! **Threads.** The kernels use Candle's thread count, except inside [`serial`] (a caller that
//! already spreads independent work over rayon's pool, as the query decoder does with its
//! chunks). [`on_pool`] moves a whole forward pass onto the pool, so that the kernels' parallel
//! parts are handed between workers that are already awake.
//!
//! **Unsafe code.** The one unsafe GEMM entry point and the strided views and shared output
//! pointer it is called with are in [`raw_gemm`]; the unsafe calls into it (with their bounds
//! asserted first) are in [`linear`] and [`mod@attention`], the run-time dispatch to the
//! vectorized loops in [`mod@attention`] and [`activations`].
//!
//! This is an inference-only path: it has no backward pass, so the layers take it only when
//! nothing involved tracks gradients, everything is f32 on the CPU and the inputs are contiguous.
//! Everything else goes through Candle's differentiable operations, which compute the same
//! function (tests in `nn/layers.rs` and `tests/cofl.rs` check that they agree).

mod activations;
mod attention;
mod linear;
mod raw_gemm;

use std::cell::Cell;

use candle_core::{CpuStorage, Layout, Result, Storage, Tensor};

pub(crate) use attention::attention;
pub(crate) use linear::{Act, Epilogue, LinearOp, Panels, WeightRef};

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

/// The contiguous f32 elements of a CPU tensor, with the read guard that keeps them alive.
fn with_slice<T>(t: &Tensor, what: &str, f: impl FnOnce(&[f32]) -> Result<T>) -> Result<T> {
    let (storage, layout) = t.storage_and_layout();
    f(contiguous(cpu_f32(&storage, what)?, layout, what)?)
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

/// Runs `f` on a worker of rayon's pool (the calling thread waits once), so that the parallel
/// parts inside it — the fused kernels', and those of Candle's own CPU ops (LayerNorm, softmax),
/// which split their rows with rayon whatever the thread count — run on a worker that is
/// already awake instead of each waking the pool from outside and waiting for it. With one
/// thread they then run in place; from outside, every such op costs two thread hand-overs,
/// which on an otherwise idle machine doubled the tiny pipeline's latency (BENCHMARKS.md).
pub(crate) fn on_pool<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    if rayon::current_thread_index().is_none() {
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
