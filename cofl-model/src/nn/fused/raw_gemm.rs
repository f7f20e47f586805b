//! The raw GEMM entry point of the fused kernels: strided f32 matrix views, the output pointer
//! that parallel tasks writing disjoint elements share, and the two calls into `gemm` (a bounds-
//! checked one for a whole destination slice, and the raw one behind it).

/// `*mut f32` that may cross threads: the column blocks of the linear layers and the heads of
/// the attention write disjoint elements.
#[derive(Clone, Copy)]
pub(super) struct SharedDst(pub(super) *mut f32);

impl SharedDst {
    /// The pointer to element `i` (a method, so that closures capture the whole wrapper).
    pub(super) fn at(self, i: usize) -> *mut f32 {
        self.0.wrapping_add(i)
    }
}
// SAFETY: only used by `LinearParts::compute` (`linear.rs`) and `attention` (`attention.rs`),
// whose parallel tasks write disjoint elements.
#[allow(unsafe_code)]
unsafe impl Send for SharedDst {}
#[allow(unsafe_code)]
unsafe impl Sync for SharedDst {}

/// A strided f32 matrix view: element (i, j) is `data[offset + i·rs + j·cs]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct MatRef<'a> {
    /// The buffer the view reads.
    pub data: &'a [f32],
    /// Index of element (0, 0).
    pub offset: usize,
    /// Row stride.
    pub rs: usize,
    /// Column stride.
    pub cs: usize,
}

impl MatRef<'_> {
    /// Whether every element of a rows × cols view lies inside `data`.
    pub(super) fn fits(&self, rows: usize, cols: usize) -> bool {
        rows == 0
            || cols == 0
            || self.offset + (rows - 1) * self.rs + (cols - 1) * self.cs < self.data.len()
    }
}

/// `dst := lhs·rhs` on this thread, for an m × n destination of row stride `dst_rs` (column
/// stride 1), lhs m × k and rhs k × n. Panics if any view does not fit its slice: the bounds that
/// make the raw GEMM call sound.
#[allow(unsafe_code)]
pub(super) fn gemm_into(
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
pub(super) unsafe fn gemm_raw(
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
