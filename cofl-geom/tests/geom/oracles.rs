//! Property tests against independent oracles: brute force and petgraph.

use std::f64::consts::SQRT_2;

use cofl_geom::astar::{AstarParams, astar_grid};
use cofl_geom::bilinear::ScalarSampler;
use cofl_geom::connected_components::{Connectivity, connected_components};
use cofl_geom::dijkstra_grid::{NO_PRED, try_dijkstra_grid};
use cofl_geom::distance_transform::{
    distance_to_free, distance_to_nearest, distance_to_sources, distance_transform_edt,
};
use cofl_geom::math::{PixelPoint, normalized_from_cell};
use cofl_geom::rasterize::{
    fill_polygon, fill_rotated_rect, fill_thick_line, rotated_rect_corners,
};
use ndarray::Array2;
use petgraph::graph::{DiGraph, NodeIndex, UnGraph};
use proptest::prelude::*;

/// A random mask with `rows` and `cols` drawn from the ranges and each pixel set with a probability
/// drawn from `p_set`.
fn mask_in(
    rows: std::ops::RangeInclusive<usize>,
    cols: std::ops::RangeInclusive<usize>,
    p_set: std::ops::Range<f64>,
) -> impl Strategy<Value = Array2<bool>> {
    (rows, cols, p_set).prop_flat_map(|(r, c, p)| {
        proptest::collection::vec(proptest::bool::weighted(p), r * c)
            .prop_map(move |v| Array2::from_shape_vec((r, c), v).unwrap())
    })
}

/// A random mask of up to `max x max` pixels.
fn mask_strategy(max: usize) -> impl Strategy<Value = Array2<bool>> {
    mask_in(1..=max, 1..=max, 0.05..0.95)
}

/// Brute-force distance from every pixel to the nearest pixel where `m == target`.
fn brute_distance(m: &Array2<bool>, target: bool) -> Array2<f64> {
    let targets: Vec<(usize, usize)> = m
        .indexed_iter()
        .filter(|&(_, &v)| v == target)
        .map(|(c, _)| c)
        .collect();
    Array2::from_shape_fn(m.dim(), |(r, c)| {
        targets
            .iter()
            .map(|&(tr, tc)| ((r.abs_diff(tr).pow(2) + c.abs_diff(tc).pow(2)) as f64).sqrt())
            .fold(f64::INFINITY, f64::min)
    })
}

fn assert_close_f32(got: &Array2<f32>, want: &Array2<f64>) -> Result<(), TestCaseError> {
    for ((cell, &g), &w) in got.indexed_iter().zip(want.iter()) {
        if w.is_infinite() {
            prop_assert!(g.is_infinite(), "{cell:?}: {g} vs inf");
        } else {
            prop_assert!(
                (g as f64 - w).abs() <= 1e-5 * w.max(1.0),
                "{cell:?}: {g} vs {w}"
            );
        }
    }
    Ok(())
}

/// Free mask, per-cell cost and a source mask with at least one free source.
fn grid_strategy() -> impl Strategy<Value = (Array2<bool>, Array2<f32>, Array2<bool>)> {
    (1usize..=12, 1usize..=12).prop_flat_map(|(r, c)| {
        let n = r * c;
        (
            proptest::collection::vec(proptest::bool::weighted(0.75), n),
            proptest::collection::vec(0.0f32..5.0, n),
            proptest::collection::vec(proptest::bool::weighted(0.08), n),
            0..n,
            0u8..3,
        )
            .prop_map(move |(free, cost, src, forced, mode)| {
                let mut free = Array2::from_shape_vec((r, c), free).unwrap();
                // Three cost regimes: as drawn (bucket queue with narrow buckets), at least 1 as
                // the annotator's (wide buckets), and some zero costs (the radix-heap fallback).
                let cost: Vec<f32> = match mode {
                    0 => cost,
                    1 => cost.into_iter().map(|v| v.max(1.0)).collect(),
                    _ => cost
                        .into_iter()
                        .enumerate()
                        .map(|(i, v)| if i % 4 == 0 { 0.0 } else { v })
                        .collect(),
                };
                let cost = Array2::from_shape_vec((r, c), cost).unwrap();
                let mut src = Array2::from_shape_vec((r, c), src).unwrap();
                let forced = (forced / c, forced % c);
                free[forced] = true;
                src[forced] = true;
                src.zip_mut_with(&free, |s, &f| *s &= f);
                (free, cost, src)
            })
    })
}

fn neighbors(
    cell: (usize, usize),
    shape: (usize, usize),
) -> impl Iterator<Item = ((usize, usize), f64)> {
    (-1isize..=1).flat_map(move |dr| {
        (-1isize..=1).filter_map(move |dc| {
            let (r, c) = (cell.0 as isize + dr, cell.1 as isize + dc);
            ((dr, dc) != (0, 0) && r >= 0 && c >= 0 && r < shape.0 as isize && c < shape.1 as isize)
                .then_some((
                    (r as usize, c as usize),
                    if dr != 0 && dc != 0 { SQRT_2 } else { 1.0 },
                ))
        })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn edt_equals_brute_force(m in mask_strategy(24)) {
        let got = distance_transform_edt(&m.view()).unwrap();
        assert_close_f32(&got, &brute_distance(&m, false))?;
        let inside = distance_to_free(&m.view()).unwrap();
        assert_close_f32(&inside, &brute_distance(&m, true))?;
        if m.iter().any(|&v| v) {
            let to_src = distance_to_sources(&m.view()).unwrap();
            assert_close_f32(&to_src, &brute_distance(&m, true))?;
        }
    }

    #[test]
    fn f64_distances_equal_brute_force_exactly(m in mask_strategy(24)) {
        // Both are the correctly rounded square root of the same integer.
        for target in [false, true] {
            let got = distance_to_nearest(&m.view(), target).unwrap();
            prop_assert_eq!(got, brute_distance(&m, target));
        }
    }

    #[test]
    fn edt_on_long_thin_rasters(m in mask_in(1..=3, 40..=90, 0.7..0.98)) {
        let got = distance_transform_edt(&m.view()).unwrap();
        assert_close_f32(&got, &brute_distance(&m, false))?;
        let t = m.t().to_owned();
        let got_t = distance_transform_edt(&t.view()).unwrap();
        assert_close_f32(&got_t, &brute_distance(&t, false))?;
    }

    #[test]
    fn edt_on_sparse_masks_with_long_column_runs(m in mask_in(30..=64, 30..=64, 0.98..0.999)) {
        // Few unset pixels: column distances exceed the windowed kernel's bound, so the
        // lower-envelope path computes most rows.
        let got = distance_transform_edt(&m.view()).unwrap();
        assert_close_f32(&got, &brute_distance(&m, false))?;
    }

    #[test]
    fn dijkstra_equals_petgraph_and_pred_steps_cost_exactly((free, cost, src) in grid_strategy()) {
        let shape = free.dim();
        let geo = try_dijkstra_grid(&free.view(), &cost.view(), &src.view()).unwrap();

        // Oracle: petgraph's Dijkstra from a super-source joined to every source by a 0 edge.
        let mut g = DiGraph::<(), f64>::new();
        let nodes: Vec<NodeIndex> = (0..shape.0 * shape.1).map(|_| g.add_node(())).collect();
        let root = g.add_node(());
        for ((r, c), &f) in free.indexed_iter() {
            if !f { continue; }
            if src[[r, c]] { g.add_edge(root, nodes[r * shape.1 + c], 0.0); }
            for (q, len) in neighbors((r, c), shape) {
                if free[q] {
                    let w = 0.5 * (cost[[r, c]] as f64 + cost[q] as f64) * len;
                    g.add_edge(nodes[r * shape.1 + c], nodes[q.0 * shape.1 + q.1], w);
                }
            }
        }
        let oracle = petgraph::algo::dijkstra(&g, root, None, |e| *e.weight());
        for ((r, c), &d) in geo.dist.indexed_iter() {
            match oracle.get(&nodes[r * shape.1 + c]) {
                Some(&w) => prop_assert!((d - w).abs() <= 1e-9 * w.max(1.0), "({r},{c}) {d} vs {w}"),
                None => prop_assert!(d.is_infinite()),
            }
        }

        // Every pred step is to a free 8-neighbour and costs exactly the distance it drops.
        let len = geo.path_length_along_pred();
        for ((r, c), &d) in geo.dist.indexed_iter() {
            let p = geo.pred[[r, c]];
            if d.is_infinite() || src[[r, c]] {
                prop_assert_eq!(p, NO_PRED);
                continue;
            }
            let q = geo.pred_cell((r, c)).unwrap();
            let step = neighbors((r, c), shape).find(|&(n, _)| n == q);
            prop_assert!(step.is_some(), "pred of ({r},{c}) is not a neighbour");
            let step_len = step.unwrap().1;
            let w = 0.5 * (cost[[r, c]] as f64 + cost[q] as f64) * step_len;
            prop_assert!((d - geo.dist[q] - w).abs() <= 1e-9 * d.max(1.0));
            prop_assert!((len[[r, c]] - len[q] - step_len).abs() < 1e-9);
            // Canonical ties: among the neighbours that give exactly this distance, pred has the
            // smallest (distance, flat index).
            let best = neighbors((r, c), shape)
                .filter(|&(n, _)| free[n] && geo.dist[n] < d)
                .filter(|&(n, l)| {
                    geo.dist[n] + (cost[n] as f64 + cost[[r, c]] as f64) * (0.5 * l) == d
                })
                .map(|(n, _)| (geo.dist[n], n.0 * shape.1 + n.1))
                .min_by(|a, b| a.partial_cmp(b).unwrap());
            if w > 0.0 {
                prop_assert_eq!(best.map(|b| b.1), Some(q.0 * shape.1 + q.1));
            }
        }
        // Settle order: every reached cell exactly once, after its predecessor, with distances
        // non-decreasing up to the cheapest edge (cells of one bucket settle in any order).
        let reached = geo.dist.iter().filter(|d| d.is_finite()).count();
        prop_assert_eq!(geo.order.len(), reached);
        let dist = geo.dist.as_slice().unwrap();
        let mut position = vec![usize::MAX; dist.len()];
        for (k, &i) in geo.order.iter().enumerate() {
            prop_assert_eq!(position[i as usize], usize::MAX, "cell settled twice");
            position[i as usize] = k;
        }
        let cmin = free.iter().zip(cost.iter()).filter(|(f, _)| **f).map(|(_, &c)| c as f64).fold(f64::INFINITY, f64::min);
        let mut running_max = 0.0f64;
        for &i in &geo.order {
            let p = geo.pred.as_slice().unwrap()[i as usize];
            if p != NO_PRED {
                prop_assert!(position[p as usize] < position[i as usize], "pred settled later");
            }
            prop_assert!(dist[i as usize] + cmin >= running_max);
            running_max = running_max.max(dist[i as usize]);
        }
    }

    #[test]
    fn astar_length_equals_unit_cost_dijkstra((free, _cost, src) in grid_strategy(), goal in 0usize..144) {
        let shape = free.dim();
        let start = src.indexed_iter().find(|&(_, &s)| s).unwrap().0;
        let goal = (goal / shape.1 % shape.0, goal % shape.1);
        if !free[goal] { return Ok(()); }
        let ones = Array2::from_elem(shape, 1.0f32);
        let mut one_src = Array2::from_elem(shape, false);
        one_src[start] = true;
        let geo = try_dijkstra_grid(&free.view(), &ones.view(), &one_src.view()).unwrap();
        let occ = free.mapv(|f| !f);
        let params = AstarParams { inflation_radius: 0.0, allow_corner_cutting: true };
        let path = astar_grid(&occ.view(), start, goal, &params).unwrap();
        match path {
            None => prop_assert!(geo.dist[goal].is_infinite()),
            Some(p) => {
                prop_assert!((p.length - geo.dist[goal]).abs() < 1e-9);
                prop_assert!(p.cells.iter().all(|&c| free[c]));
                for w in p.cells.windows(2) {
                    prop_assert!(w[0].0.abs_diff(w[1].0) <= 1 && w[0].1.abs_diff(w[1].1) <= 1);
                }
            }
        }
        // Without corner cutting the path can only get longer.
        if let Some(p) = astar_grid(&occ.view(), start, goal, &AstarParams::default()).unwrap() {
            prop_assert!(p.length + 1e-9 >= geo.dist[goal]);
        }
    }

    #[test]
    fn components_agree_with_petgraph(m in mask_strategy(20), eight in any::<bool>()) {
        let conn = if eight { Connectivity::Eight } else { Connectivity::Four };
        let cc = connected_components(&m.view(), conn).unwrap();
        let shape = m.dim();
        let mut g = UnGraph::<(), ()>::new_undirected();
        let nodes: Vec<NodeIndex> = (0..shape.0 * shape.1).map(|_| g.add_node(())).collect();
        let mut set = 0;
        for ((r, c), &v) in m.indexed_iter() {
            if !v { continue; }
            set += 1;
            for (q, len) in neighbors((r, c), shape) {
                if m[q] && (eight || len == 1.0) {
                    g.add_edge(nodes[r * shape.1 + c], nodes[q.0 * shape.1 + q.1], ());
                    prop_assert_eq!(cc.labels[[r, c]], cc.labels[q]);
                }
            }
        }
        let unset = shape.0 * shape.1 - set;
        prop_assert_eq!(petgraph::algo::connected_components(&g) - unset, cc.components.len());
        for comp in &cc.components {
            let cells: Vec<_> = cc.labels.indexed_iter().filter(|&(_, &l)| l == comp.label).map(|(c, _)| c).collect();
            prop_assert_eq!(cells.len(), comp.pixel_count);
            prop_assert_eq!(cells[0], comp.first_cell);
            let mr = cells.iter().map(|c| c.0 as f64).sum::<f64>() / cells.len() as f64;
            prop_assert!((comp.centroid.y - mr - 0.5).abs() < 1e-9);
            prop_assert!(cells.iter().all(|c| c.0 >= comp.bbox.min_row && c.0 <= comp.bbox.max_row
                && c.1 >= comp.bbox.min_col && c.1 <= comp.bbox.max_col));
        }
        prop_assert!(cc.labels.iter().zip(m.iter()).all(|(&l, &v)| (l == 0) != v));
    }

    #[test]
    fn bilinear_reproduces_affine_functions(a in -3.0f32..3.0, b in -3.0f32..3.0, k in -5.0f32..5.0,
                                            rows in 2usize..30, cols in 2usize..30,
                                            u in 0.0f32..1.0, v in 0.0f32..1.0) {
        let r = Array2::from_shape_fn((rows, cols), |(y, x)| a * x as f32 + b * y as f32 + k);
        let s = ScalarSampler::new(r.view()).unwrap();
        let fx = (u * cols as f32).min((cols - 1) as f32);
        let fy = (v * rows as f32).min((rows - 1) as f32);
        prop_assert!((s.sample([u, v]) - (a * fx + b * fy + k)).abs() < 1e-3);
        let cell = (((v * rows as f32) as usize).min(rows - 1), ((u * cols as f32) as usize).min(cols - 1));
        prop_assert!((s.sample(normalized_from_cell(cell, (rows, cols))) - r[cell]).abs() < 1e-3);
    }

    #[test]
    fn rotated_rect_and_thick_line_match_point_tests(cx in 0.0f64..30.0, cy in 0.0f64..30.0,
                                                     hx in 0.5f64..8.0, hy in 0.5f64..8.0, angle in -3.2f64..3.2,
                                                     bx in 0.0f64..30.0, by in 0.0f64..30.0, width in 0.0f64..6.0) {
        let center = PixelPoint::new(cx, cy);
        let mut m = Array2::from_elem((30, 30), false);
        fill_rotated_rect(&mut m.view_mut(), center, hx, hy, angle, true).unwrap();
        let (s, c) = angle.sin_cos();
        for ((r, col), &v) in m.indexed_iter() {
            let (dx, dy) = (col as f64 + 0.5 - cx, r as f64 + 0.5 - cy);
            // Coordinates in the rectangle's own frame.
            let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
            let margin = (hx - lx.abs()).min(hy - ly.abs());
            if margin.abs() > 1e-6 {
                prop_assert_eq!(v, margin > 0.0, "cell ({}, {})", r, col);
            }
        }
        // A polygon given by the same corners fills the same cells.
        let mut p = Array2::from_elem((30, 30), false);
        fill_polygon(&mut p.view_mut(), &rotated_rect_corners(center, hx, hy, angle), true).unwrap();
        prop_assert_eq!(&p, &m);

        let b = PixelPoint::new(bx, by);
        let mut l = Array2::from_elem((30, 30), false);
        fill_thick_line(&mut l.view_mut(), center, b, width, true).unwrap();
        for ((r, col), &v) in l.indexed_iter() {
            let (px, py) = (col as f64 + 0.5, r as f64 + 0.5);
            let (ex, ey) = (bx - cx, by - cy);
            let len2 = ex * ex + ey * ey;
            let t = if len2 > 0.0 { (((px - cx) * ex + (py - cy) * ey) / len2).clamp(0.0, 1.0) } else { 0.0 };
            let d = ((cx + t * ex - px).powi(2) + (cy + t * ey - py).powi(2)).sqrt();
            if (d - width / 2.0).abs() > 1e-6 {
                prop_assert_eq!(v, d < width / 2.0);
            }
        }
    }
}
