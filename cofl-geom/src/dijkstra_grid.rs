//! Cost-weighted multi-source Dijkstra on the 8-connected pixel grid restricted to free cells.
//!
//! Moving between neighbouring free cells `p` and `q` costs `½(C(p) + C(q))·‖p − q‖` with
//! `‖p − q‖ ∈ {1, √2}` (the paper's Appendix A, and the edge cost of
//! `skimage.graph.MCP_Geometric`). The search runs on the implicit grid graph. When every free
//! cell costs at least some `c_min > 0` (the annotator's costs are ≥ 1) every edge costs at least
//! `c_min`, so it uses a bucket queue with buckets narrower than `c_min` (Dial's algorithm: the
//! cells of a bucket are final when it is reached); otherwise a monotone radix heap. Both give
//! exact distances. The result holds the cost-weighted distance to the nearest source, the
//! predecessor map (the next cell toward that source) and the order in which cells were settled.

use std::borrow::Cow;

use ndarray::{Array2, ArrayView2};

use crate::error::{GeomError, Result, check_nonempty, check_shape};
use crate::math::{Cell, NEIGHBORS_8, Real};
use crate::radix_heap::RadixHeap;

/// `pred` value of cells that have no predecessor: sources, obstacles and unreachable cells.
pub const NO_PRED: u32 = u32::MAX;

/// The result of [`dijkstra_grid`].
#[derive(Debug, Clone, PartialEq)]
pub struct GridGeodesic {
    /// Cost-weighted distance from each cell to the nearest source; 0 on sources, `+inf` on
    /// obstacles and on free cells that cannot reach a source.
    pub dist: Array2<f64>,
    /// Flat index `row * W + col` of the next cell on the cheapest route to a source;
    /// [`NO_PRED`] on sources, obstacles and unreachable cells.
    pub pred: Array2<u32>,
    /// Flat indices of every reached cell in the order Dijkstra settled them: every cell comes
    /// after its predecessor, and `dist` is non-decreasing along it up to the cheapest edge cost
    /// (cells of one bucket of the bucket queue settle in any order among themselves).
    pub order: Vec<u32>,
}

impl GridGeodesic {
    /// Raster shape `(H, W)`.
    pub fn shape(&self) -> (usize, usize) {
        self.dist.dim()
    }

    /// Whether `cell` reaches a source.
    pub fn is_reachable(&self, cell: Cell) -> bool {
        self.dist[cell].is_finite()
    }

    /// The next cell from `cell` toward its source, `None` on sources and unreachable cells.
    pub fn pred_cell(&self, cell: Cell) -> Option<Cell> {
        let p = self.pred[cell];
        (p != NO_PRED).then(|| {
            let w = self.shape().1;
            (p as usize / w, p as usize % w)
        })
    }

    /// The cells from `cell` to its source, both included, following `pred`; empty when `cell`
    /// is unreachable.
    pub fn path_to_source(&self, cell: Cell) -> Vec<Cell> {
        if !self.is_reachable(cell) {
            return Vec::new();
        }
        let mut path = vec![cell];
        let mut cur = cell;
        while let Some(next) = self.pred_cell(cur) {
            path.push(next);
            cur = next;
        }
        path
    }

    /// `D_pix`: the geometric length, in pixels, of the predecessor chain from each cell to its
    /// source (sum of the 1 / √2 steps); 0 on sources, `+inf` where unreachable. Computed by the
    /// recursion `D(p) = ‖p − pred(p)‖ + D(pred(p))` in settle order.
    pub fn path_length_along_pred(&self) -> Array2<f64> {
        let (_, w) = self.shape();
        let mut len = Array2::from_elem(self.shape(), f64::INFINITY);
        let flat = len
            .as_slice_mut()
            .expect("freshly allocated, standard layout");
        let pred = self.pred.as_slice().expect("built in standard layout");
        for &i in &self.order {
            let i = i as usize;
            let p = pred[i];
            flat[i] = if p == NO_PRED {
                0.0
            } else {
                let p = p as usize;
                let diagonal = (i % w != p % w) && (i / w != p / w);
                flat[p]
                    + if diagonal {
                        std::f64::consts::SQRT_2
                    } else {
                        1.0
                    }
            };
        }
        len
    }
}

/// A raster as a row-major slice, borrowed when it already is one.
fn flat<'a, T: Copy>(a: &'a ArrayView2<T>) -> Cow<'a, [T]> {
    match a.as_slice() {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(a.iter().copied().collect()),
    }
}

fn validate<T: Real>(free: &[bool], cost: &[T], sources: &[bool], cols: usize) -> Result<()> {
    let cell = |i: usize| (i / cols, i % cols);
    for (i, (&f, &c)) in free.iter().zip(cost).enumerate() {
        if f && !(c.finite() && c >= T::default()) {
            let (row, col) = cell(i);
            return Err(GeomError::InvalidCost {
                row,
                col,
                value: c.to_f64() as f32,
            });
        }
    }
    let mut any = false;
    for (i, (&s, &f)) in sources.iter().zip(free).enumerate() {
        if s {
            if !f {
                let (row, col) = cell(i);
                return Err(GeomError::SourceNotFree { row, col });
            }
            any = true;
        }
    }
    if !any {
        return Err(GeomError::EmptySources { what: "sources" });
    }
    Ok(())
}

/// Multi-source Dijkstra over the free cells of `free`, from every `true` cell of `sources`, with
/// per-cell traversal cost `cost` (`f32` or `f64`; only free cells are read). Distances are summed
/// in `f64`.
///
/// Ties are broken canonically, independent of the queue: when several neighbours give a cell the
/// same (bit-identical) distance, its `pred` is the one with the smallest distance, then the
/// smallest flat index — the predecessor a binary heap of `(distance, row, col)` entries with strict
/// improvement would pick (for edges of positive cost; across zero-cost edges the first wins).
///
/// Errors: an empty raster, shapes that differ, a NaN / infinite / negative cost on a free cell,
/// no source, or a source on an obstacle.
pub fn try_dijkstra_grid<T: Real>(
    free: &ArrayView2<bool>,
    cost: &ArrayView2<T>,
    sources: &ArrayView2<bool>,
) -> Result<GridGeodesic> {
    let shape = free.dim();
    check_nonempty("free", shape)?;
    check_shape("cost", shape, cost.dim())?;
    check_shape("sources", shape, sources.dim())?;
    let (free, cost, sources) = (flat(free), flat(cost), flat(sources));
    validate(&free, &cost, &sources, shape.1)?;
    Ok(dijkstra_unchecked(&free, &cost, &sources, shape))
}

/// [`try_dijkstra_grid`] for input that is known to be valid.
///
/// # Panics
/// When the input violates the contract of [`try_dijkstra_grid`].
pub fn dijkstra_grid<T: Real>(
    free: &ArrayView2<bool>,
    cost: &ArrayView2<T>,
    sources: &ArrayView2<bool>,
) -> GridGeodesic {
    match try_dijkstra_grid(free, cost, sources) {
        Ok(g) => g,
        Err(e) => panic!("dijkstra_grid: {e}"),
    }
}

/// One cell of the padded working grid: everything a relaxation reads or writes.
#[derive(Clone, Copy)]
struct Node {
    /// Tentative distance.
    dist: f64,
    /// Traversal cost; `+inf` on blocked cells, so a relaxation into them yields `+inf` and never
    /// improves a distance.
    cost: f64,
    /// Unpadded index of the predecessor, [`NO_PRED`] when none.
    pred: u32,
}

fn dijkstra_unchecked<T: Real>(
    free: &[bool],
    cost: &[T],
    sources: &[bool],
    (h, w): (usize, usize),
) -> GridGeodesic {
    // Work on a grid padded by one blocked cell on every side: no bounds checks in the hot loop.
    let (ph, pw) = (h + 2, w + 2);
    let padded = |r: usize, c: usize| (r + 1) * pw + c + 1;
    let blocked = Node {
        dist: f64::INFINITY,
        cost: f64::INFINITY,
        pred: NO_PRED,
    };
    let mut cell = vec![blocked; ph * pw];
    let mut seeds: Vec<u32> = Vec::new();
    for r in 0..h {
        let row = padded(r, 0);
        let (f, c, s) = (
            &free[r * w..(r + 1) * w],
            &cost[r * w..(r + 1) * w],
            &sources[r * w..(r + 1) * w],
        );
        for (k, dst) in cell[row..row + w].iter_mut().enumerate() {
            if f[k] {
                dst.cost = c[k].to_f64();
            }
            if s[k] {
                dst.dist = 0.0;
                seeds.push((row + k) as u32);
            }
        }
    }
    // The edge cost ½(C(p) + C(q))·len is computed as (C(p) + C(q))·(½len): scaling by a power of
    // two commutes with rounding, so both give the same bits.
    let offsets: [(isize, f64); 8] =
        NEIGHBORS_8.map(|(dr, dc, len)| (dr * pw as isize + dc, 0.5 * len));

    // Padded index → unpadded index: the row comes from a multiply by 1/pw, corrected once.
    let inv = 1.0 / pw as f64;
    let unpadded = |p: usize| {
        let mut pr = (p as f64 * inv) as usize;
        if (pr + 1) * pw <= p {
            pr += 1;
        } else if pr * pw > p {
            pr -= 1;
        }
        p - pr * pw - 1 + (pr - 1) * w
    };

    let (cmin, cmax) = free
        .iter()
        .zip(cost)
        .filter(|&(&f, _)| f)
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), (_, &c)| {
            (lo.min(c.to_f64()), hi.max(c.to_f64()))
        });
    let reachable_bound = free.iter().filter(|&&f| f).count() as f64;
    // Unpadded index → padded index, for the tie rule's look-up of the current predecessor.
    let padded_of = |u: u32| {
        let u = u as usize;
        (u / w + 1) * pw + u % w + 1
    };
    let grid = Grid {
        offsets,
        unpadded: &unpadded,
        padded: &padded_of,
    };
    let order = match BucketPlan::new(cmin, cmax, reachable_bound) {
        Some(plan) => settle_buckets(&mut cell, &seeds, &grid, plan),
        None => settle_radix(&mut cell, &seeds, &grid),
    };

    let mut out_dist = Vec::with_capacity(h * w);
    let mut out_pred = Vec::with_capacity(h * w);
    for r in 0..h {
        let row = padded(r, 0);
        let cells = &cell[row..row + w];
        out_dist.extend(cells.iter().map(|c| c.dist));
        out_pred.extend(cells.iter().map(|c| c.pred));
    }
    GridGeodesic {
        dist: Array2::from_shape_vec((h, w), out_dist).expect("h * w distances"),
        pred: Array2::from_shape_vec((h, w), out_pred).expect("h * w predecessors"),
        order,
    }
}

/// The bucket queue of [`settle_buckets`]: buckets of width `width` in a ring of `ring` slots.
#[derive(Debug, Clone, Copy)]
struct BucketPlan {
    inv_width: f64,
    ring: usize,
}

impl BucketPlan {
    /// Buckets narrower than the cheapest edge, when that is positive and the ring stays small.
    ///
    /// Every edge costs at least `cmin` (`½(C(p)+C(q))·len` with `len ≥ 1`), so a relaxation from a
    /// cell in bucket `k` lands in a later bucket: the cells of a bucket are final when it is
    /// reached, in any order within it (Dial / Dinitz). The width is shrunk by 1e-5 so the floating
    /// point bucket index of `d + edge` stays strictly above that of `d` for every distance below
    /// `4·10¹⁰` widths, which `bound` (free cells × the dearest edge) must respect.
    fn new(cmin: f64, cmax: f64, free_cells: f64) -> Option<Self> {
        if !(cmin > 0.0 && cmax.is_finite()) {
            return None;
        }
        let width = cmin * (1.0 - 1e-5);
        let max_edge = cmax * std::f64::consts::SQRT_2;
        let ring = (max_edge / width).ceil() as usize + 2;
        let bound = free_cells * max_edge / width;
        (ring <= 1 << 16 && bound < 4e10).then_some(Self {
            inv_width: 1.0 / width,
            ring,
        })
    }
}

/// The padded grid's neighbourhood and index maps.
struct Grid<'a> {
    /// Padded index offset and half step length of the 8 neighbours.
    offsets: [(isize, f64); 8],
    /// Padded → unpadded index.
    unpadded: &'a dyn Fn(usize) -> usize,
    /// Unpadded → padded index.
    padded: &'a dyn Fn(u32) -> usize,
}

impl Grid<'_> {
    /// Relax the 8 neighbours of padded cell `i` (distance `d`, cost `cp`, unpadded index `iu`),
    /// calling `push(j, nd)` for each improved neighbour. An equal distance replaces the
    /// predecessor when `(d, iu)` is lexicographically smaller than the current one's.
    #[inline]
    fn relax(
        &self,
        cell: &mut [Node],
        i: usize,
        d: f64,
        cp: f64,
        iu: u32,
        mut push: impl FnMut(usize, f64),
    ) {
        for &(off, half_len) in &self.offsets {
            let j = (i as isize + off) as usize;
            let q = cell[j];
            let nd = d + (cp + q.cost) * half_len;
            if nd < q.dist {
                cell[j].dist = nd;
                cell[j].pred = iu;
                push(j, nd);
            } else if nd == q.dist && d < nd && q.pred != NO_PRED && q.pred != iu {
                // (`d < nd`: a zero-cost edge could otherwise re-parent an already settled cell.)
                let old = cell[(self.padded)(q.pred)].dist;
                if d < old || (d == old && iu < q.pred) {
                    cell[j].pred = iu;
                }
            }
        }
    }
}

/// Dijkstra with a bucket queue (see [`BucketPlan`]); returns the settle order (unpadded).
fn settle_buckets(cell: &mut [Node], seeds: &[u32], grid: &Grid<'_>, plan: BucketPlan) -> Vec<u32> {
    let mut order = Vec::with_capacity(cell.len());
    let mut settled = vec![false; cell.len()];
    let mut buckets: Vec<Vec<u32>> = vec![Vec::new(); plan.ring];
    buckets[0].extend_from_slice(seeds);
    let mut pending = seeds.len();
    let mut k = 0usize;
    while pending > 0 {
        let slot = k % plan.ring;
        let mut items = std::mem::take(&mut buckets[slot]);
        pending -= items.len();
        for &i in &items {
            let i = i as usize;
            if settled[i] {
                continue; // a stale duplicate
            }
            settled[i] = true;
            let Node {
                dist: d, cost: cp, ..
            } = cell[i];
            let iu = (grid.unpadded)(i) as u32;
            order.push(iu);
            grid.relax(cell, i, d, cp, iu, |j, nd| {
                let b = (nd * plan.inv_width) as usize;
                debug_assert!(
                    b > k && b < k + plan.ring,
                    "bucket {b} outside ({k}, {k} + ring)"
                );
                buckets[b % plan.ring].push(j as u32);
                pending += 1;
            });
        }
        items.clear();
        buckets[slot] = items;
        k += 1;
    }
    order
}

/// Dijkstra with the monotone radix heap (any non-negative costs); returns the settle order.
fn settle_radix(cell: &mut [Node], seeds: &[u32], grid: &Grid<'_>) -> Vec<u32> {
    let mut heap = RadixHeap::new();
    for &s in seeds {
        heap.push(0, s);
    }
    let mut order = Vec::with_capacity(cell.len());
    // Non-negative f64 values order like their bit patterns, so the heap key is an integer.
    while let Some((key, i)) = heap.pop() {
        let i = i as usize;
        let d = f64::from_bits(key);
        let Node {
            dist: di, cost: cp, ..
        } = cell[i];
        if d > di {
            continue; // stale entry
        }
        let iu = (grid.unpadded)(i) as u32;
        order.push(iu);
        grid.relax(cell, i, d, cp, iu, |j, nd| {
            heap.push(nd.to_bits(), j as u32)
        });
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::SQRT_2;

    fn ones(shape: (usize, usize)) -> Array2<f32> {
        Array2::from_elem(shape, 1.0)
    }

    #[test]
    fn open_grid_with_unit_cost_is_octile_distance() {
        let free = Array2::from_elem((6, 9), true);
        let mut src = Array2::from_elem((6, 9), false);
        src[[0, 0]] = true;
        let g = dijkstra_grid(&free.view(), &ones((6, 9)).view(), &src.view());
        for ((r, c), &d) in g.dist.indexed_iter() {
            let (a, b) = (r.max(c) as f64, r.min(c) as f64);
            assert!((d - ((a - b) + b * SQRT_2)).abs() < 1e-12, "({r},{c})");
        }
        assert_eq!(g.order.len(), 54);
        assert_eq!(g.path_to_source((5, 8)).last(), Some(&(0, 0)));
        let len = g.path_length_along_pred();
        assert!((len[[5, 8]] - (3.0 + 5.0 * SQRT_2)).abs() < 1e-12);
    }

    #[test]
    fn walls_block_and_unreachable_is_infinite() {
        // A wall down column 2 separates the left from the right.
        let mut free = Array2::from_elem((4, 5), true);
        for r in 0..4 {
            free[[r, 2]] = false;
        }
        let mut src = Array2::from_elem((4, 5), false);
        src[[0, 0]] = true;
        let g = dijkstra_grid(&free.view(), &ones((4, 5)).view(), &src.view());
        assert!(g.dist[[0, 4]].is_infinite());
        assert!(g.dist[[1, 2]].is_infinite());
        assert_eq!(g.pred[[0, 4]], NO_PRED);
        assert!(g.path_to_source((3, 4)).is_empty());
        assert!(g.path_length_along_pred()[[0, 4]].is_infinite());
        assert!(g.dist[[3, 1]].is_finite());
    }

    #[test]
    fn cost_is_the_mean_of_both_ends() {
        let free = Array2::from_elem((1, 3), true);
        let cost = ndarray::array![[1.0f32, 3.0, 5.0]];
        let mut src = Array2::from_elem((1, 3), false);
        src[[0, 0]] = true;
        let g = dijkstra_grid(&free.view(), &cost.view(), &src.view());
        assert_eq!(g.dist.row(0).to_vec(), vec![0.0, 2.0, 6.0]);
    }

    #[test]
    fn bad_input_is_a_typed_error() {
        let free = Array2::from_elem((3, 3), true);
        let mut src = Array2::from_elem((3, 3), false);
        let cost = ones((3, 3));
        assert_eq!(
            try_dijkstra_grid(&free.view(), &cost.view(), &src.view()),
            Err(GeomError::EmptySources { what: "sources" })
        );
        src[[1, 1]] = true;
        let mut bad = cost.clone();
        bad[[2, 0]] = f32::NAN;
        assert!(matches!(
            try_dijkstra_grid(&free.view(), &bad.view(), &src.view()),
            Err(GeomError::InvalidCost { row: 2, col: 0, .. })
        ));
        bad[[2, 0]] = -1.0;
        assert!(matches!(
            try_dijkstra_grid(&free.view(), &bad.view(), &src.view()),
            Err(GeomError::InvalidCost { .. })
        ));
        let small = ones((2, 3));
        assert!(matches!(
            try_dijkstra_grid(&free.view(), &small.view(), &src.view()),
            Err(GeomError::ShapeMismatch { what: "cost", .. })
        ));
        let mut blocked = free.clone();
        blocked[[1, 1]] = false;
        assert_eq!(
            try_dijkstra_grid(&blocked.view(), &cost.view(), &src.view()),
            Err(GeomError::SourceNotFree { row: 1, col: 1 })
        );
        let empty = Array2::<bool>::from_elem((0, 3), true);
        assert!(matches!(
            try_dijkstra_grid(&empty.view(), &cost.view(), &src.view()),
            Err(GeomError::EmptyRaster { .. })
        ));
    }
}
