//! AdamW as one pass per variable over host memory (the CPU, `f32` path of [`super::AdamW`]).
//!
//! The composed update ([`super::AdamW::step_reference`]) runs about fifteen Candle operations per
//! variable — the clipping scale, both moments, their bias corrections, the square root, the
//! division, the decay — each a pass over the variable with a buffer of its own, and the gradient
//! norm converts every gradient to `f64` first. For the tiny preset's 1.1 M parameters in ~200
//! variables that is a few milliseconds of memory traffic and allocation on the training thread,
//! after the data-parallel slices ([`crate::tiny_trainer::TinyTrainer::train_step_parts`]) have
//! joined, so it does not shrink with a second core. Here each variable is read and written once,
//! in place: the slices' gradients are summed with their weights inside the same loop (no summed
//! gradient is stored), and the variables are spread over rayon's pool.
//!
//! The arithmetic is the reference's, in `f32` per element: the same formula, the same scalars
//! (formed in `f64`, as Candle's scalar operations take them), the same order of the slice sum;
//! the gradient norm is summed in another order (tests: within 1e-6 of the reference over several
//! steps with clipping and weight decay). Measured on the shipped field's step: 1–2 % of it
//! (BENCHMARKS.md, issue 22).

use std::cell::RefCell;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, DType, InplaceOp1, Layout, Result, Storage, Tensor, Var};

/// The constants of one update.
#[derive(Debug, Clone, Copy)]
pub(super) struct Update {
    /// Clipping scale of the summed gradient.
    pub scale: f32,
    pub b1: f32,
    pub b2: f32,
    /// `1 − β₁`, `1 − β₂` (formed in `f64`, as the reference's scalars are).
    pub one_minus_b1: f32,
    pub one_minus_b2: f32,
    /// Reciprocals of the bias corrections `1 − βᵗ` (the reference multiplies by them).
    pub inv_c1: f32,
    pub inv_c2: f32,
    pub eps: f32,
    pub lr: f32,
    /// `1 − lr · weight_decay`.
    pub decay: f32,
}

/// Whether `t` is an `f32` CPU tensor.
pub(super) fn is_cpu_f32(t: &Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == DType::F32
}

/// Runs `f` on the contiguous `f32` data of the CPU tensor `t`, read only.
fn with_slice<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> Result<R>) -> Result<R> {
    let (storage, layout) = t.storage_and_layout();
    match (&*storage, layout.contiguous_offsets()) {
        (Storage::Cpu(CpuStorage::F32(data)), Some((start, end))) => f(&data[start..end]),
        _ => {
            drop(storage);
            let c = t.contiguous()?.to_dtype(DType::F32)?.flatten_all()?;
            f(&c.to_vec1::<f32>()?)
        }
    }
}

/// A closure over one tensor's data, writable.
type OnData<'f> = &'f mut dyn FnMut(&mut [f32]) -> Result<()>;

/// A closure over a variable's data and its two moments, writable.
type OnState<'f> = &'f mut dyn FnMut(&mut [f32], &mut [f32], &mut [f32]);

/// An in-place operation that hands the tensor's contiguous `f32` data to a closure.
struct WithMut<'f> {
    f: RefCell<OnData<'f>>,
}

impl InplaceOp1 for WithMut<'_> {
    fn name(&self) -> &'static str {
        "cofl-adamw"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> Result<()> {
        let (CpuStorage::F32(data), Some((start, end))) = (storage, layout.contiguous_offsets())
        else {
            candle_core::bail!("cofl-adamw: a contiguous f32 tensor is needed");
        };
        (self.f.borrow_mut())(&mut data[start..end])
    }
}

/// Runs `f` on the contiguous `f32` data of the CPU tensor `t`, writable in place.
fn with_mut(t: &Tensor, f: OnData<'_>) -> Result<()> {
    t.inplace_op1(&WithMut { f: RefCell::new(f) })
}

/// Σ over the elements of (Σₖ wₖ·gₖ)², in `f64`, for the gradients `parts` of one variable
/// (each summand formed in `f32` as the reference forms the summed gradient).
pub(super) fn sum_of_squares(parts: &[(&Tensor, f32)]) -> Result<f64> {
    match parts {
        [] => Ok(0.0),
        [(g, w)] => with_slice(g, |a| {
            Ok(a.iter()
                .map(|&x| {
                    let s = f64::from(x * w);
                    s * s
                })
                .sum())
        }),
        [(g0, w0), (g1, w1)] => with_slice(g0, |a| {
            with_slice(g1, |b| {
                check_len(a.len(), b.len())?;
                Ok(a.iter()
                    .zip(b)
                    .map(|(&x, &y)| {
                        let s = f64::from(x * w0 + y * w1);
                        s * s
                    })
                    .sum())
            })
        }),
        _ => {
            let g = summed(parts)?;
            sum_of_squares(&[(&g, 1.0)])
        }
    }
}

/// The weighted sum of more than two slices' gradients, in the reference's order.
fn summed(parts: &[(&Tensor, f32)]) -> Result<Tensor> {
    let mut iter = parts.iter();
    let Some((g, w)) = iter.next() else {
        candle_core::bail!("cofl-adamw: no gradient to sum");
    };
    let mut s = (*g * f64::from(*w))?;
    for (g, w) in iter {
        s = (s + (*g * f64::from(*w))?)?;
    }
    Ok(s)
}

fn check_len(a: usize, b: usize) -> Result<()> {
    if a != b {
        candle_core::bail!("cofl-adamw: gradients of {a} and {b} elements for one variable");
    }
    Ok(())
}

/// The update of one variable's elements `p` and moments `ms`, `vs` from its summed gradient.
fn apply(p: &mut [f32], ms: &mut [f32], vs: &mut [f32], g: impl Iterator<Item = f32>, u: Update) {
    for (((p, m), v), g) in p.iter_mut().zip(ms.iter_mut()).zip(vs.iter_mut()).zip(g) {
        let g = g * u.scale;
        *m = u.b1 * *m + u.one_minus_b1 * g;
        *v = u.b2 * *v + u.one_minus_b2 * (g * g);
        let step = (*m * u.inv_c1) / ((*v * u.inv_c2).sqrt() + u.eps);
        *p = *p * u.decay - step * u.lr;
    }
}

/// Runs `f` on the data of `var`, `m` and `v`, all writable, after checking they hold `n`
/// elements each.
fn with_state(var: &Var, m: &Tensor, v: &Tensor, n: usize, f: OnState<'_>) -> Result<()> {
    with_mut(var.as_tensor(), &mut |p| {
        with_mut(m, &mut |ms| {
            with_mut(v, &mut |vs| {
                if p.len() != n || ms.len() != n || vs.len() != n {
                    candle_core::bail!("cofl-adamw: a variable or moment of another size than {n}");
                }
                f(&mut *p, &mut *ms, vs);
                Ok(())
            })
        })
    })
}

/// One AdamW update of `var` and its moments `m`, `v` (same shape, `f32`, CPU) in place, from
/// the weighted gradients `parts`.
pub(super) fn update(
    var: &Var,
    m: &Tensor,
    v: &Tensor,
    parts: &[(&Tensor, f32)],
    u: Update,
) -> Result<()> {
    let n = var.elem_count();
    match parts {
        [] => Ok(()),
        [(g, w)] => with_slice(g, |a| {
            check_len(a.len(), n)?;
            with_state(var, m, v, n, &mut |p, ms, vs| {
                apply(p, ms, vs, a.iter().map(|&x| x * w), u)
            })
        }),
        [(g0, w0), (g1, w1)] => with_slice(g0, |a| {
            with_slice(g1, |b| {
                check_len(a.len(), n)?;
                check_len(b.len(), n)?;
                with_state(var, m, v, n, &mut |p, ms, vs| {
                    apply(
                        p,
                        ms,
                        vs,
                        a.iter().zip(b).map(|(&x, &y)| x * w0 + y * w1),
                        u,
                    )
                })
            })
        }),
        _ => {
            let g = summed(parts)?;
            update(var, m, v, &[(&g, 1.0)], u)
        }
    }
}

/// The weighted gradients of `var` in the stores `grads`.
pub(super) fn parts_of<'a>(grads: &'a [(&GradStore, f64)], var: &Var) -> Vec<(&'a Tensor, f32)> {
    grads
        .iter()
        .filter_map(|(store, w)| store.get(var).map(|g| (g, *w as f32)))
        .collect()
}
