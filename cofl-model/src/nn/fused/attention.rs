//! Multi-head attention for inference: per-head scores, softmax and product, read in place from
//! packed queries, keys and values, with the softmax on the widest vector unit the CPU has.

use candle_core::{Result, Tensor};

use super::activations::exp_nonpositive;
use super::raw_gemm::{MatRef, SharedDst, gemm_into, gemm_raw};
use super::{contiguous, cpu_f32, kernel_threads, with_slice};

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
