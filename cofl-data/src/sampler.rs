//! Training-query samplers of the paper (§III-C and the §V-C ablation): stratified over a grid,
//! within a tube around the reference path, and on the path itself.

use cofl_geom::polyline::project_on_segment;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// Where the `N_s` training queries of a sample are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum QuerySampler {
    /// The paper's default: the workspace cut into `grid × grid` cells,
    /// `N_bin = ⌈N_s / grid²⌉` uniform points per cell, `N_s` kept — one point of every cell first,
    /// then second points, …, so every cell is covered when `N_s ≥ grid²`.
    Stratified {
        /// Cells per side `g`.
        grid: usize,
    },
    /// Uniform in the set of points within `half_width` (normalized) of the reference polyline,
    /// clipped to `[0, 1]²` (the paper's local-supervision ablation uses 0.15).
    Tube {
        /// Half width of the tube.
        half_width: f64,
    },
    /// Uniform in arc length on the reference polyline (trajectory-only supervision).
    OnTrajectory,
    /// Full coverage with extra supervision where navigation is decided: `⌊tube_share · N_s⌋`
    /// points in the tube of `half_width` around the reference path (which ends at the goal), the
    /// rest stratified over `grid × grid` cells.
    Mixed {
        /// Cells per side of the stratified part.
        grid: usize,
        /// Half width of the tube.
        half_width: f64,
        /// Share of the queries in the tube, in `[0, 1]`.
        tube_share: f64,
    },
}

impl Default for QuerySampler {
    fn default() -> Self {
        QuerySampler::Stratified { grid: 16 }
    }
}

impl QuerySampler {
    /// Draw `n` query points in `[0, 1]²`.
    pub fn sample<R: Rng + ?Sized>(
        &self,
        n: usize,
        reference: &[[f32; 2]],
        rng: &mut R,
    ) -> Vec<[f32; 2]> {
        match *self {
            QuerySampler::Stratified { grid } => stratified(n, grid.max(1), rng),
            QuerySampler::Tube { half_width } => tube(n, reference, half_width, rng),
            QuerySampler::OnTrajectory => on_trajectory(n, reference, rng),
            QuerySampler::Mixed {
                grid,
                half_width,
                tube_share,
            } => {
                let k = ((n as f64 * tube_share.clamp(0.0, 1.0)).floor() as usize).min(n);
                let mut out = stratified(n - k, grid.max(1), rng);
                out.extend(tube(k, reference, half_width, rng));
                out
            }
        }
    }
}

/// Stratified sampling, see [`QuerySampler::Stratified`].
pub fn stratified<R: Rng + ?Sized>(n: usize, g: usize, rng: &mut R) -> Vec<[f32; 2]> {
    let cells = g * g;
    let per_cell = n.div_ceil(cells).max(1);
    let mut order: Vec<usize> = (0..cells).collect();
    let mut out = Vec::with_capacity(n);
    'rounds: for _ in 0..per_cell {
        // A fresh random cell order per round, so truncation drops random cells' extra points.
        for i in (1..order.len()).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        for &c in &order {
            if out.len() == n {
                break 'rounds;
            }
            let (r, col) = (c / g, c % g);
            let x = (col as f64 + rng.random_range(0.0..1.0)) / g as f64;
            let y = (r as f64 + rng.random_range(0.0..1.0)) / g as f64;
            out.push([x as f32, y as f32]);
        }
    }
    out
}

/// Distance from `p` to the polyline.
pub fn distance_to_polyline(p: [f64; 2], line: &[[f32; 2]]) -> f64 {
    let pt = |q: [f32; 2]| [f64::from(q[0]), f64::from(q[1])];
    match line {
        [] => f64::INFINITY,
        [a] => {
            let a = pt(*a);
            (p[0] - a[0]).hypot(p[1] - a[1])
        }
        _ => line
            .windows(2)
            .map(|s| project_on_segment(p, pt(s[0]), pt(s[1])).1)
            .fold(f64::INFINITY, f64::min),
    }
}

/// Tube sampling by rejection from the tube's bounding box (clipped to the unit square).
pub fn tube<R: Rng + ?Sized>(
    n: usize,
    reference: &[[f32; 2]],
    half_width: f64,
    rng: &mut R,
) -> Vec<[f32; 2]> {
    if reference.is_empty() {
        return stratified(n, 1, rng);
    }
    if half_width.is_nan() || half_width <= 0.0 {
        // A tube of no width is the path itself (rejection would never accept a point).
        return on_trajectory(n, reference, rng);
    }
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for p in reference {
        x0 = x0.min(f64::from(p[0]));
        y0 = y0.min(f64::from(p[1]));
        x1 = x1.max(f64::from(p[0]));
        y1 = y1.max(f64::from(p[1]));
    }
    let hw = half_width.max(0.0);
    let (x0, y0) = ((x0 - hw).max(0.0), (y0 - hw).max(0.0));
    let (x1, y1) = ((x1 + hw).min(1.0), (y1 + hw).min(1.0));
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let p = [rng.random_range(x0..=x1), rng.random_range(y0..=y1)];
        if distance_to_polyline(p, reference) <= hw {
            out.push([p[0] as f32, p[1] as f32]);
        }
    }
    out
}

/// Points uniform in arc length on the reference polyline.
pub fn on_trajectory<R: Rng + ?Sized>(
    n: usize,
    reference: &[[f32; 2]],
    rng: &mut R,
) -> Vec<[f32; 2]> {
    if reference.len() < 2 {
        let p = reference.first().copied().unwrap_or([0.5, 0.5]);
        return vec![p; n];
    }
    let seg: Vec<f64> = reference
        .windows(2)
        .map(|w| f64::from(w[1][0] - w[0][0]).hypot(f64::from(w[1][1] - w[0][1])))
        .collect();
    let total: f64 = seg.iter().sum();
    (0..n)
        .map(|_| {
            if total <= 0.0 {
                return reference[0];
            }
            let mut s = rng.random_range(0.0..total);
            for (i, &l) in seg.iter().enumerate() {
                if s <= l || i + 1 == seg.len() {
                    let t = if l > 0.0 { (s / l).min(1.0) } else { 0.0 } as f32;
                    let (a, b) = (reference[i], reference[i + 1]);
                    return [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                }
                s -= l;
            }
            reference[reference.len() - 1]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
        rand_chacha::ChaCha8Rng::seed_from_u64(seed)
    }

    #[test]
    fn stratified_covers_every_cell() {
        let (n, g) = (1000, 16);
        let pts = stratified(n, g, &mut rng(1));
        assert_eq!(pts.len(), n);
        let mut counts = vec![0usize; g * g];
        for p in &pts {
            assert!((0.0..1.0).contains(&p[0]) && (0.0..1.0).contains(&p[1]));
            counts[(p[1] * g as f32) as usize * g + (p[0] * g as f32) as usize] += 1;
        }
        // ⌈1000/256⌉ = 4 points per cell drawn, 1000 kept: every cell keeps 3 or 4.
        assert!(counts.iter().all(|&c| c == 3 || c == 4), "{counts:?}");
        assert_eq!(stratified(n, g, &mut rng(1)), pts, "deterministic by seed");
        // Fewer queries than cells: distinct cells, one point each.
        let few = stratified(10, 16, &mut rng(2));
        let mut cells: Vec<usize> = few
            .iter()
            .map(|p| (p[1] * 16.0) as usize * 16 + (p[0] * 16.0) as usize)
            .collect();
        cells.sort_unstable();
        cells.dedup();
        assert_eq!(cells.len(), 10);
    }

    #[test]
    fn tube_stays_within_its_half_width() {
        let path = [[0.1f32, 0.1], [0.5, 0.1], [0.5, 0.8]];
        let pts = tube(2000, &path, 0.15, &mut rng(3));
        assert_eq!(pts.len(), 2000);
        for p in &pts {
            let d = distance_to_polyline([f64::from(p[0]), f64::from(p[1])], &path);
            assert!(d <= 0.15 + 1e-6, "{p:?} at {d}");
            assert!((0.0..=1.0).contains(&p[0]) && (0.0..=1.0).contains(&p[1]));
        }
        // The tube is filled: some points are far from the path's vertices.
        assert!(
            pts.iter()
                .any(|p| distance_to_polyline([f64::from(p[0]), f64::from(p[1])], &path) > 0.1)
        );
    }

    #[test]
    fn mixed_puts_its_share_in_the_tube_and_covers_the_rest() {
        let path = [[0.1f32, 0.1], [0.5, 0.1], [0.5, 0.8]];
        let s = QuerySampler::Mixed {
            grid: 8,
            half_width: 0.05,
            tube_share: 0.5,
        };
        let pts = s.sample(256, &path, &mut rng(6));
        assert_eq!(pts.len(), 256);
        let near = |p: &[f32; 2]| {
            distance_to_polyline([f64::from(p[0]), f64::from(p[1])], &path) <= 0.05 + 1e-6
        };
        // The tube half: all 128 within the tube; the stratified half: one point in each of the
        // 64 cells first, so far from the path too.
        assert!(pts[128..].iter().all(near));
        assert!(pts[..128].iter().filter(|p| !near(p)).count() > 64);
        assert_eq!(
            s.sample(256, &path, &mut rng(6)),
            pts,
            "deterministic by seed"
        );
        let none = QuerySampler::Mixed {
            grid: 8,
            half_width: 0.05,
            tube_share: 0.0,
        };
        assert_eq!(
            none.sample(100, &path, &mut rng(7)),
            stratified(100, 8, &mut rng(7))
        );
    }

    #[test]
    fn on_trajectory_points_lie_on_the_path() {
        let path = [[0.1f32, 0.1], [0.5, 0.1], [0.5, 0.8]];
        let pts = on_trajectory(500, &path, &mut rng(4));
        assert!(
            pts.iter()
                .all(|p| distance_to_polyline([f64::from(p[0]), f64::from(p[1])], &path) < 1e-6)
        );
        // Uniform in arc length: the second segment (0.7 long) gets ~64 % of 1.1.
        let second = pts.iter().filter(|p| p[1] > 0.1 + 1e-6).count() as f64 / 500.0;
        assert!((second - 0.7 / 1.1).abs() < 0.07, "{second}");
        assert_eq!(
            on_trajectory(3, &[[0.2, 0.3]], &mut rng(5)),
            vec![[0.2, 0.3]; 3]
        );
    }
}
