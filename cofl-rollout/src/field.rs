//! Flow fields that answer batched velocity queries: a raster, and dense or lazily evaluated query
//! grids over any other field.

use ndarray::{Array3, ArrayView3};

use cofl_geom::bilinear::BilinearStencil;

use crate::error::{Result, RolloutError};

/// A velocity field over the normalized workspace `[0, 1]²` (x right, y down), queried in batches.
///
/// `out[i]` receives the velocity at `points[i]`, in normalized units (the paper's `v(x | I, ℓ)`).
/// Implementations may cache (the lazy grid does), hence `&mut self`.
pub trait FlowField {
    /// Velocities at `points`; `points` and `out` have the same length.
    fn query(&mut self, points: &[[f64; 2]], out: &mut [[f64; 2]]) -> Result<()>;
}

impl<F: FlowField + ?Sized> FlowField for &mut F {
    fn query(&mut self, points: &[[f64; 2]], out: &mut [[f64; 2]]) -> Result<()> {
        (**self).query(points, out)
    }
}

/// A closure as a field: `FnField(|p| velocity)`, evaluated point by point.
pub struct FnField<F>(pub F);

impl<F: FnMut([f64; 2]) -> [f64; 2]> FlowField for FnField<F> {
    fn query(&mut self, points: &[[f64; 2]], out: &mut [[f64; 2]]) -> Result<()> {
        check_len(points.len(), out.len())?;
        for (o, &p) in out.iter_mut().zip(points) {
            *o = (self.0)(p);
        }
        Ok(())
    }
}

fn check_len(points: usize, out: usize) -> Result<()> {
    if points == out {
        Ok(())
    } else {
        Err(RolloutError::InvalidParameter(format!(
            "{points} query points but an output buffer of {out}"
        )))
    }
}

/// An `[H, W, 2]` raster read with DESIGN.md's bilinear rule (`fx = u·W`, `fy = v·H`, clamped),
/// in `f64`.
#[derive(Debug, Clone)]
pub struct RasterField {
    data: Vec<f32>,
    rows: usize,
    cols: usize,
}

impl RasterField {
    /// A field over `raster`, which must be `[H, W, 2]` with `H, W > 0` and finite values.
    pub fn new(raster: ArrayView3<'_, f32>) -> Result<Self> {
        let (rows, cols, k) = raster.dim();
        if rows == 0 || cols == 0 || k != 2 {
            return Err(RolloutError::InvalidField(format!(
                "a flow field must be [H, W, 2] with H, W > 0, got {:?}",
                raster.shape()
            )));
        }
        if let Some(((r, c, _), v)) = raster.indexed_iter().find(|(_, v)| !v.is_finite()) {
            return Err(RolloutError::InvalidField(format!(
                "non-finite value {v} at row {r}, column {c}"
            )));
        }
        let data = match raster.as_slice() {
            Some(s) => s.to_vec(),
            None => raster.iter().copied().collect(),
        };
        Ok(Self { data, rows, cols })
    }

    /// Raster shape `(H, W)`.
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// The velocity at one point.
    #[inline]
    pub fn sample(&self, p: [f64; 2]) -> [f64; 2] {
        let s = BilinearStencil::new(p, self.rows, self.cols);
        let at = |y: usize, x: usize, k: usize| f64::from(self.data[2 * (y * self.cols + x) + k]);
        [0, 1].map(|k| {
            s.interpolate(
                at(s.y0, s.x0, k),
                at(s.y0, s.x1, k),
                at(s.y1, s.x0, k),
                at(s.y1, s.x1, k),
            )
        })
    }
}

impl FlowField for RasterField {
    fn query(&mut self, points: &[[f64; 2]], out: &mut [[f64; 2]]) -> Result<()> {
        check_len(points.len(), out.len())?;
        for (o, &p) in out.iter_mut().zip(points) {
            *o = self.sample(p);
        }
        Ok(())
    }
}

/// The normalized point of node `(i, j)` of a `g × g` query grid: `(j/g, i/g)` — the grid is a
/// `g × g` raster in DESIGN.md's convention.
#[inline]
pub fn grid_node_point(i: usize, j: usize, g: usize) -> [f64; 2] {
    [j as f64 / g as f64, i as f64 / g as f64]
}

/// Interpolate a `g × g` grid of node velocities at `p` (DESIGN.md's bilinear rule).
#[inline]
fn interpolate_grid(values: &[[f64; 2]], g: usize, p: [f64; 2]) -> [f64; 2] {
    let s = BilinearStencil::new(p, g, g);
    let at = |y: usize, x: usize| values[y * g + x];
    let (a, b, c, d) = (
        at(s.y0, s.x0),
        at(s.y0, s.x1),
        at(s.y1, s.x0),
        at(s.y1, s.x1),
    );
    [0, 1].map(|k| s.interpolate(a[k], b[k], c[k], d[k]))
}

fn check_grid(g: usize) -> Result<()> {
    if g == 0 {
        return Err(RolloutError::InvalidParameter(
            "the query grid size must be positive".into(),
        ));
    }
    Ok(())
}

/// The paper's dense query grid: all `g × g` nodes of a base field evaluated once (one batch),
/// then read bilinearly.
#[derive(Debug, Clone)]
pub struct DenseGrid {
    g: usize,
    values: Vec<[f64; 2]>,
}

impl DenseGrid {
    /// Evaluate `base` on the `g × g` grid of [`grid_node_point`]s.
    pub fn new<F: FlowField + ?Sized>(base: &mut F, g: usize) -> Result<Self> {
        check_grid(g)?;
        let points: Vec<[f64; 2]> = (0..g * g)
            .map(|n| grid_node_point(n / g, n % g, g))
            .collect();
        let mut values = vec![[0.0; 2]; g * g];
        base.query(&points, &mut values)?;
        Ok(Self { g, values })
    }

    /// Grid size `g`.
    pub fn size(&self) -> usize {
        self.g
    }

    /// Nodes evaluated (always `g²`).
    pub fn evaluated_nodes(&self) -> usize {
        self.g * self.g
    }

    /// The node values as an `[g, g, 2]` raster (f32), e.g. to save or render.
    pub fn to_raster(&self) -> Array3<f32> {
        Array3::from_shape_fn((self.g, self.g, 2), |(i, j, k)| {
            self.values[i * self.g + j][k] as f32
        })
    }
}

impl FlowField for DenseGrid {
    fn query(&mut self, points: &[[f64; 2]], out: &mut [[f64; 2]]) -> Result<()> {
        check_len(points.len(), out.len())?;
        for (o, &p) in out.iter_mut().zip(points) {
            *o = interpolate_grid(&self.values, self.g, p);
        }
        Ok(())
    }
}

/// A `g × g` query grid whose nodes are evaluated only when a bilinear lookup touches them:
/// each [`FlowField::query`] collects the not-yet-known corner nodes of all its points, evaluates
/// them in one batch of the base field, memoises them, and interpolates exactly as [`DenseGrid`]
/// does — so trajectories are identical while far fewer nodes are evaluated.
pub struct LazyGrid<F> {
    base: F,
    g: usize,
    values: Vec<[f64; 2]>,
    known: Vec<bool>,
    evaluated: usize,
    batches: usize,
    pending: Vec<usize>,
    halo: usize,
}

impl<F: FlowField> LazyGrid<F> {
    /// A lazy `g × g` grid over `base`.
    pub fn new(base: F, g: usize) -> Result<Self> {
        check_grid(g)?;
        Ok(Self {
            base,
            g,
            values: vec![[0.0; 2]; g * g],
            known: vec![false; g * g],
            evaluated: 0,
            batches: 0,
            pending: Vec::new(),
            halo: 0,
        })
    }

    /// Also evaluate the unknown nodes within `halo` rows and columns of every node a lookup
    /// misses, in the same batch. Trajectories do not change (node values are the base field's);
    /// a rollout then sends far fewer, slightly larger batches — what a model with a per-call
    /// cost wants. 0 (the default) evaluates exactly the corners touched.
    pub fn with_halo(mut self, halo: usize) -> Self {
        self.halo = halo;
        self
    }

    /// Nodes evaluated so far.
    pub fn evaluated_nodes(&self) -> usize {
        self.evaluated
    }

    /// Batches sent to the base field so far.
    pub fn batches(&self) -> usize {
        self.batches
    }

    /// Grid size `g`.
    pub fn size(&self) -> usize {
        self.g
    }

    /// The base field back.
    pub fn into_inner(self) -> F {
        self.base
    }
}

impl<F: FlowField> FlowField for LazyGrid<F> {
    fn query(&mut self, points: &[[f64; 2]], out: &mut [[f64; 2]]) -> Result<()> {
        check_len(points.len(), out.len())?;
        let g = self.g;
        self.pending.clear();
        for &p in points {
            let s = BilinearStencil::new(p, g, g);
            for n in [
                s.y0 * g + s.x0,
                s.y0 * g + s.x1,
                s.y1 * g + s.x0,
                s.y1 * g + s.x1,
            ] {
                if !self.known[n] {
                    self.known[n] = true; // marked now, filled below
                    self.pending.push(n);
                    if self.halo > 0 {
                        let (r, c, h) = (n / g, n % g, self.halo);
                        for rr in r.saturating_sub(h)..(r + h + 1).min(g) {
                            for cc in c.saturating_sub(h)..(c + h + 1).min(g) {
                                let m = rr * g + cc;
                                if !self.known[m] {
                                    self.known[m] = true;
                                    self.pending.push(m);
                                }
                            }
                        }
                    }
                }
            }
        }
        if !self.pending.is_empty() {
            let nodes: Vec<[f64; 2]> = self
                .pending
                .iter()
                .map(|&n| grid_node_point(n / g, n % g, g))
                .collect();
            let mut vals = vec![[0.0; 2]; nodes.len()];
            if let Err(e) = self.base.query(&nodes, &mut vals) {
                for &n in &self.pending {
                    self.known[n] = false;
                }
                return Err(e);
            }
            for (&n, v) in self.pending.iter().zip(vals) {
                self.values[n] = v;
            }
            self.evaluated += self.pending.len();
            self.batches += 1;
        }
        for (o, &p) in out.iter_mut().zip(points) {
            *o = interpolate_grid(&self.values, g, p);
        }
        Ok(())
    }
}
