//! Rollout through a lazily evaluated query grid: the way a learned field is rolled out, where
//! every node of the `g × g` grid costs one decoder query and only the nodes the trajectories
//! touch are worth evaluating.

use crate::error::Result;
use crate::euler::{RolloutParams, Trajectories, rollout};
use crate::field::{FlowField, LazyGrid};

/// The default halo of the lazy grid: one ring of nodes around every miss (fewer, larger batched
/// field queries; measured in the workspace's BENCHMARKS.md).
pub const DEFAULT_HALO: usize = 1;

/// What [`lazy_rollout`] produced.
#[derive(Debug)]
pub struct LazyRollout<F> {
    /// The trajectories, one per start.
    pub trajectories: Trajectories,
    /// Grid nodes the field was evaluated at.
    pub evaluated_nodes: usize,
    /// The field, handed back for further queries (e.g. a dense raster for metrics).
    pub field: F,
}

/// Roll `field` out from `starts` through a lazy `g × g` grid of bilinearly interpolated nodes
/// (each evaluated on first use, with `halo` rings of neighbours).
pub fn lazy_rollout<F: FlowField>(
    field: F,
    starts: &[[f64; 2]],
    g: usize,
    halo: usize,
    params: &RolloutParams,
) -> Result<LazyRollout<F>> {
    let mut lazy = LazyGrid::new(field, g)?.with_halo(halo);
    let trajectories = rollout(&mut lazy, starts, params)?;
    let evaluated_nodes = lazy.evaluated_nodes();
    Ok(LazyRollout {
        trajectories,
        evaluated_nodes,
        field: lazy.into_inner(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::{DenseGrid, FnField};

    #[test]
    fn the_lazy_rollout_is_the_dense_grids_rollout_for_every_halo() {
        let f = |p: [f64; 2]| [0.6 - p[0] + 0.1 * p[1], 0.4 - p[1] - 0.2 * p[0] * p[0]];
        let starts = [[0.1, 0.2], [0.9, 0.7], [0.5, 0.95]];
        let params = RolloutParams::default();
        let mut base = FnField(f);
        let mut dense = DenseGrid::new(&mut base, 40).unwrap();
        let want = rollout(&mut dense, &starts, &params).unwrap();
        for halo in [0, 1, 3] {
            let got = lazy_rollout(FnField(f), &starts, 40, halo, &params).unwrap();
            assert!(got.evaluated_nodes > 0 && got.evaluated_nodes <= 40 * 40);
            for k in 0..starts.len() {
                assert_eq!(
                    got.trajectories.get(k),
                    want.get(k),
                    "halo {halo}, start {k}"
                );
            }
        }
    }
}
