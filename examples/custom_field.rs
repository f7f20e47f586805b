//! Your own flow field behind the `FlowField` trait: an analytic field over the normalized
//! workspace `[0, 1]²` (x right, y down) that converges to a goal while swirling around a circular
//! obstacle, and that counts the points it is asked for. It is rolled out with the default
//! `RolloutParams` (100 Euler steps, stabilized rule) from several starts three ways: directly,
//! through a `LazyGrid` (g = 100, nodes evaluated only when a lookup touches them) and through a
//! `DenseGrid` (all g² nodes evaluated up front). Lazy and dense trajectories are identical; the
//! lazy grid asks the base field for a small fraction of the nodes. "clearance" is the smallest
//! distance of a trajectory to the obstacle's rim (positive: it went round); the ends miss the goal
//! by a few thousandths because the stabilized rule's β keeps the last steps from jumping onto it.
//!
//! ```text
//! cargo run --release --example custom_field
//! ```
//! Expected output:
//! ```text
//! field: goal (0.85, 0.50), obstacle centre (0.50, 0.50) radius 0.15
//! 6 starts, 100 steps, stabilized (alpha 1, beta 0.01)
//! start          lazy end           to goal    clearance  exact end          to goal
//! (0.10, 0.10)   (0.8439, 0.4963)   7.1e-3     0.0611     (0.8439, 0.4963)   7.1e-3
//! (0.10, 0.50)   (0.8449, 0.4990)   5.3e-3     0.0137     (0.8448, 0.4990)   5.3e-3
//! (0.10, 0.90)   (0.8461, 0.5001)   3.9e-3     0.0878     (0.8461, 0.5001)   3.9e-3
//! (0.50, 0.10)   (0.8474, 0.4973)   3.8e-3     0.1336     (0.8474, 0.4973)   3.7e-3
//! (0.50, 0.95)   (0.8484, 0.5007)   1.8e-3     0.1574     (0.8483, 0.5008)   1.9e-3
//! (0.95, 0.05)   (0.8530, 0.4965)   4.6e-3     0.2030     (0.8530, 0.4965)   4.6e-3
//! lazy grid:  958 base-field points in 98 batches (9.6% of 10000 nodes)
//! dense grid: 10000 base-field points in 1 batch
//! exact:      600 base-field points in 100 batches
//! lazy vs dense trajectories: max |difference| 0.0e0
//! ```

use anyhow::Result;
use cofl::rollout::{DenseGrid, FlowField, LazyGrid, RolloutParams, Trajectories, rollout};

/// Goal point (normalized).
const GOAL: [f64; 2] = [0.85, 0.5];
/// Obstacle centre and radius (normalized).
const CENTRE: [f64; 2] = [0.5, 0.5];
const RADIUS: f64 = 0.15;
/// Strength of the swirl that decides which way round the obstacle a trajectory goes.
const SWIRL: f64 = 0.5;

/// `v(x) = M(x)·(g − x) + swirl`, the classic modulation of a linear attractor around a disc:
/// the component of `g − x` towards the obstacle is damped by `1 − 1/Γ` and the tangential one
/// amplified by `1 + 1/Γ`, with `Γ = (d/r)²` (`d` the distance to the centre), plus a
/// counter-clockwise (on screen) swirl that fades as `1/Γ`. Every term scales with `‖g − x‖`, so
/// the velocity vanishes at the goal like the paper's distance-to-go magnitude, and the
/// stabilized rule lands trajectories on it. Inside the disc the field points straight out.
struct SwirlField {
    /// Points this field was asked for.
    points: usize,
    /// `query` calls.
    batches: usize,
}

impl SwirlField {
    fn new() -> Self {
        Self {
            points: 0,
            batches: 0,
        }
    }

    fn velocity(p: [f64; 2]) -> [f64; 2] {
        let f = [GOAL[0] - p[0], GOAL[1] - p[1]];
        let speed = f[0].hypot(f[1]);
        let (dx, dy) = (p[0] - CENTRE[0], p[1] - CENTRE[1]);
        let d = dx.hypot(dy);
        if d <= RADIUS {
            // Inside the obstacle: straight out (any direction at the very centre).
            let n = if d > 0.0 {
                [dx / d, dy / d]
            } else {
                [1.0, 0.0]
            };
            return [n[0] * speed, n[1] * speed];
        }
        let n = [dx / d, dy / d];
        // Tangent: n turned by −90° in x-right, y-down coordinates, i.e. counter-clockwise on screen.
        let t = [n[1], -n[0]];
        let inv_gamma = (RADIUS / d).powi(2);
        let a = f[0] * n[0] + f[1] * n[1];
        let b = f[0] * t[0] + f[1] * t[1];
        // Only the approach towards the obstacle is damped; moving away is left alone.
        let a = if a < 0.0 { a * (1.0 - inv_gamma) } else { a };
        let b = b * (1.0 + inv_gamma) + SWIRL * inv_gamma * speed;
        [a * n[0] + b * t[0], a * n[1] + b * t[1]]
    }
}

impl FlowField for SwirlField {
    fn query(&mut self, points: &[[f64; 2]], out: &mut [[f64; 2]]) -> cofl::rollout::Result<()> {
        if points.len() != out.len() {
            return Err(cofl::rollout::RolloutError::InvalidParameter(format!(
                "{} query points but an output buffer of {}",
                points.len(),
                out.len()
            )));
        }
        self.points += points.len();
        self.batches += 1;
        for (o, &p) in out.iter_mut().zip(points) {
            *o = Self::velocity(p);
        }
        Ok(())
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The smallest distance of a trajectory's points to the obstacle's rim (negative inside).
fn clearance(traj: &[[f64; 2]]) -> f64 {
    traj.iter()
        .map(|&p| dist(p, CENTRE) - RADIUS)
        .fold(f64::INFINITY, f64::min)
}

fn end(traj: &[[f64; 2]]) -> [f64; 2] {
    traj[traj.len() - 1]
}

fn main() -> Result<()> {
    let g = 100;
    let params = RolloutParams::default();
    let starts = [
        [0.1, 0.1],
        [0.1, 0.5], // straight behind the obstacle: only the swirl picks a side
        [0.1, 0.9],
        [0.5, 0.1],
        [0.5, 0.95],
        [0.95, 0.05],
    ];
    println!(
        "field: goal ({:.2}, {:.2}), obstacle centre ({:.2}, {:.2}) radius {RADIUS:.2}",
        GOAL[0], GOAL[1], CENTRE[0], CENTRE[1]
    );
    println!(
        "{} starts, {} steps, {}",
        starts.len(),
        params.steps,
        params.rule
    );

    // Lazy: the grid asks the base field only for the nodes its bilinear lookups touch.
    let mut lazy_base = SwirlField::new();
    let mut lazy = LazyGrid::new(&mut lazy_base, g)?;
    let lazy_trajs = rollout(&mut lazy, &starts, &params)?;
    let lazy_nodes = lazy.evaluated_nodes();
    assert_eq!(
        lazy_nodes, lazy_base.points,
        "the grid counts what the field counts"
    );

    // Dense: all g² nodes in one batch, then the same bilinear lookups.
    let mut dense_base = SwirlField::new();
    let mut dense = DenseGrid::new(&mut dense_base, g)?;
    let dense_trajs = rollout(&mut dense, &starts, &params)?;

    // Exact: the analytic field at the trajectory points themselves, no grid.
    let mut exact = SwirlField::new();
    let exact_trajs = rollout(&mut exact, &starts, &params)?;

    println!(
        "{:<14} {:<18} {:<10} {:<10} {:<18} to goal",
        "start", "lazy end", "to goal", "clearance", "exact end"
    );
    for (i, s) in starts.iter().enumerate() {
        let (l, e) = (lazy_trajs.get(i), exact_trajs.get(i));
        let (le, ee) = (end(l), end(e));
        println!(
            "{:<14} {:<18} {:<10} {:<10} {:<18} {:.1e}",
            format!("({:.2}, {:.2})", s[0], s[1]),
            format!("({:.4}, {:.4})", le[0], le[1]),
            format!("{:.1e}", dist(le, GOAL)),
            format!("{:.4}", clearance(l)),
            format!("({:.4}, {:.4})", ee[0], ee[1]),
            dist(ee, GOAL)
        );
    }
    let nodes = g * g;
    println!(
        "lazy grid:  {} base-field points in {} batches ({:.1}% of {nodes} nodes)",
        lazy_base.points,
        lazy_base.batches,
        100.0 * lazy_base.points as f64 / nodes as f64
    );
    println!(
        "dense grid: {} base-field points in {} batch",
        dense_base.points, dense_base.batches
    );
    println!(
        "exact:      {} base-field points in {} batches",
        exact.points, exact.batches
    );
    println!(
        "lazy vs dense trajectories: max |difference| {:.1e}",
        max_difference(&lazy_trajs, &dense_trajs)
    );
    Ok(())
}

fn max_difference(a: &Trajectories, b: &Trajectories) -> f64 {
    a.iter()
        .zip(b.iter())
        .flat_map(|(ta, tb)| ta.iter().zip(tb))
        .map(|(p, q)| (p[0] - q[0]).abs().max((p[1] - q[1]).abs()))
        .fold(0.0, f64::max)
}
