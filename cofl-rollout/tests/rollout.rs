//! Rollout rules, fields and grids on analytic fields.
#![allow(clippy::unwrap_used)]

use cofl_rollout::{
    DenseGrid, FlowField, FnField, LazyGrid, RasterField, Replanner, RolloutError, RolloutParams,
    TimeRule, rollout,
};
use ndarray::Array3;
use proptest::prelude::*;

/// Velocity = vector to the goal (magnitude = distance to go, like the annotated fields).
fn to_goal(g: [f64; 2]) -> impl FnMut([f64; 2]) -> [f64; 2] {
    move |p| [g[0] - p[0], g[1] - p[1]]
}

#[test]
fn inverse_time_reaches_the_goal_exactly_on_a_distance_to_go_field() {
    let goal = [0.7, 0.3];
    let params = RolloutParams {
        steps: 50,
        rule: TimeRule::InverseTime,
    };
    let t = rollout(
        &mut FnField(to_goal(goal)),
        &[[0.1, 0.9], [0.95, 0.05]],
        &params,
    )
    .unwrap();
    assert_eq!(t.count(), 2);
    assert_eq!(t.len_each(), 51);
    for traj in t.iter() {
        let end = traj[50];
        assert!(
            (end[0] - goal[0]).abs() < 1e-12 && (end[1] - goal[1]).abs() < 1e-12,
            "{end:?}"
        );
        // Constant speed: equal steps along the straight line.
        let d0 = (traj[1][0] - traj[0][0]).hypot(traj[1][1] - traj[0][1]);
        let d1 = (traj[40][0] - traj[39][0]).hypot(traj[40][1] - traj[39][1]);
        assert!((d0 - d1).abs() < 1e-12);
    }
}

#[test]
fn stabilized_residual_is_the_closed_form_product() {
    // Remaining distance after T steps: Π_k (1 − Δt / ((1 − t_k) + β t_k^α)).
    let (alpha, beta, steps) = (2.0, 0.01, 100usize);
    let params = RolloutParams {
        steps,
        rule: TimeRule::Stabilized { alpha, beta },
    };
    let goal = [0.5, 0.5];
    let start = [0.1, 0.5];
    let t = rollout(&mut FnField(to_goal(goal)), &[start], &params).unwrap();
    let mut r = 0.4;
    for k in 0..steps {
        let tk = k as f64 / steps as f64;
        r *= 1.0 - (1.0 / steps as f64) / ((1.0 - tk) + beta * tk.powf(alpha));
    }
    let end = t.get(0)[steps];
    assert!(
        (goal[0] - end[0] - r).abs() < 1e-12,
        "{} vs {r}",
        goal[0] - end[0]
    );
    assert!(r < 0.01 * 0.4);
}

#[test]
fn unit_speed_moves_dt_per_step_and_stops_on_zero_velocity() {
    let params = RolloutParams {
        steps: 10,
        rule: TimeRule::UnitSpeed,
    };
    let t = rollout(&mut FnField(|_| [3.0, 4.0]), &[[0.0, 0.0]], &params).unwrap();
    let p = t.get(0);
    assert!((p[1][0] - 0.06).abs() < 1e-12 && (p[1][1] - 0.08).abs() < 1e-12);
    let z = rollout(&mut FnField(|_| [0.0, 0.0]), &[[0.3, 0.3]], &params).unwrap();
    assert!(z.get(0).iter().all(|&q| q == [0.3, 0.3]));
}

#[test]
fn states_are_clipped_to_the_unit_square() {
    let params = RolloutParams {
        steps: 20,
        rule: TimeRule::InverseTime,
    };
    let t = rollout(&mut FnField(|_| [5.0, -5.0]), &[[0.5, 0.5]], &params).unwrap();
    assert_eq!(*t.get(0).last().unwrap(), [1.0, 0.0]);
    assert!(
        t.get(0)
            .iter()
            .all(|p| (0.0..=1.0).contains(&p[0]) && (0.0..=1.0).contains(&p[1]))
    );
}

#[test]
fn bad_input_is_a_typed_error() {
    let params = RolloutParams::default();
    let mut f = FnField(|_| [0.0, 0.0]);
    assert!(matches!(
        rollout(&mut f, &[[0.5, 1.5]], &params),
        Err(RolloutError::StartOutOfRange { index: 0, .. })
    ));
    assert!(rollout(&mut f, &[[f64::NAN, 0.5]], &params).is_err());
    let bad = RolloutParams { steps: 0, ..params };
    assert!(rollout(&mut f, &[[0.5, 0.5]], &bad).is_err());
    let bad_rule = RolloutParams {
        rule: TimeRule::Stabilized {
            alpha: 2.0,
            beta: 0.0,
        },
        ..params
    };
    assert!(rollout(&mut f, &[[0.5, 0.5]], &bad_rule).is_err());
    assert!(RasterField::new(Array3::<f32>::zeros((4, 4, 3)).view()).is_err());
    let mut nan = Array3::<f32>::zeros((4, 4, 2));
    nan[[1, 2, 0]] = f32::NAN;
    let e = RasterField::new(nan.view()).unwrap_err().to_string();
    assert!(e.contains("row 1, column 2"), "{e}");
    assert!("sideways".parse::<TimeRule>().is_err());
    assert_eq!(
        "unit-speed".parse::<TimeRule>().unwrap(),
        TimeRule::UnitSpeed
    );
}

#[test]
fn raster_field_reads_cells_at_their_points_and_interpolates_linearly() {
    // v = (x-linear, y-linear) raster: bilinear interpolation reproduces it exactly inside.
    let (h, w) = (8, 10);
    let raster = Array3::from_shape_fn(
        (h, w, 2),
        |(r, c, k)| if k == 0 { c as f32 } else { 2.0 * r as f32 },
    );
    let mut f = RasterField::new(raster.view()).unwrap();
    let mut out = [[0.0; 2]; 2];
    f.query(&[[3.0 / 10.0, 5.0 / 8.0], [0.333, 0.52]], &mut out)
        .unwrap();
    assert_eq!(out[0], [3.0, 10.0]);
    assert!((out[1][0] - 3.33).abs() < 1e-9 && (out[1][1] - 2.0 * 4.16).abs() < 1e-9);
}

/// A smooth swirl toward a goal, standing in for a model.
fn swirl(p: [f64; 2]) -> [f64; 2] {
    let (dx, dy) = (0.6 - p[0], 0.4 - p[1]);
    [dx - 0.3 * dy, dy + 0.3 * dx]
}

/// Counts how many points a base field is asked for.
struct Counting<F> {
    inner: F,
    points: usize,
}

impl<F: FlowField> FlowField for Counting<F> {
    fn query(&mut self, points: &[[f64; 2]], out: &mut [[f64; 2]]) -> cofl_rollout::Result<()> {
        self.points += points.len();
        self.inner.query(points, out)
    }
}

#[test]
fn lazy_and_dense_grids_give_identical_trajectories_with_fewer_nodes() {
    let starts = [[0.05, 0.05], [0.95, 0.9], [0.2, 0.8]];
    for g in [50, 100, 200] {
        let mut dense = DenseGrid::new(&mut FnField(swirl), g).unwrap();
        let a = rollout(&mut dense, &starts, &RolloutParams::default()).unwrap();
        let mut lazy = LazyGrid::new(
            Counting {
                inner: FnField(swirl),
                points: 0,
            },
            g,
        )
        .unwrap();
        let b = rollout(&mut lazy, &starts, &RolloutParams::default()).unwrap();
        assert_eq!(a, b, "g = {g}");
        assert!(lazy.batches() <= 100, "at most one batch per step");
        let asked = lazy.evaluated_nodes();
        assert_eq!(
            lazy.into_inner().points,
            asked,
            "every node is evaluated once"
        );
        assert!(
            asked * 5 < g * g,
            "g = {g}: lazy evaluated {asked} of {} nodes",
            g * g
        );
    }
}

#[test]
fn replanner_commands_the_first_step_of_a_fresh_plan() {
    let mut rp = Replanner::new(RolloutParams::default());
    let mut state = [0.1, 0.1];
    for tick in 0..5 {
        let goal = [0.8, 0.2 + 0.1 * tick as f64]; // the observation changes every tick
        let plan = rp.tick(&mut FnField(to_goal(goal)), state).unwrap();
        assert_eq!(plan.tick, tick);
        assert_eq!(plan.trajectory.len(), 101);
        assert_eq!(plan.trajectory[0], state);
        assert_eq!(plan.next_waypoint, plan.trajectory[1]);
        // First step of the stabilized rule at t = 0: ṽ = v, so the velocity is the field value.
        let expect = [goal[0] - state[0], goal[1] - state[1]];
        assert!(
            (plan.velocity[0] - expect[0]).abs() < 1e-9
                && (plan.velocity[1] - expect[1]).abs() < 1e-9
        );
        state = plan.next_waypoint;
    }
    assert_eq!(rp.ticks(), 5);
}

proptest! {
    /// Lazy and dense agree for random starts, grids and rules.
    #[test]
    fn lazy_equals_dense(starts in prop::collection::vec((0.0f64..=1.0, 0.0f64..=1.0), 1..20),
                         g in 2usize..64,
                         rule in prop::sample::select(vec![TimeRule::default(), TimeRule::InverseTime, TimeRule::UnitSpeed])) {
        let starts: Vec<[f64; 2]> = starts.into_iter().map(|(x, y)| [x, y]).collect();
        let params = RolloutParams { steps: 30, rule };
        let mut dense = DenseGrid::new(&mut FnField(swirl), g).unwrap();
        let a = rollout(&mut dense, &starts, &params).unwrap();
        let mut lazy = LazyGrid::new(FnField(swirl), g).unwrap();
        let b = rollout(&mut lazy, &starts, &params).unwrap();
        prop_assert_eq!(&a, &b);
        prop_assert!(lazy.evaluated_nodes() <= g * g);
        // A halo changes which nodes are evaluated when, never the trajectories, and needs no
        // more batches than the plain lazy grid.
        for halo in [1usize, 2] {
            let mut h = LazyGrid::new(FnField(swirl), g).unwrap().with_halo(halo);
            let c = rollout(&mut h, &starts, &params).unwrap();
            prop_assert_eq!(&a, &c);
            prop_assert!(h.batches() <= lazy.batches());
            prop_assert!(h.evaluated_nodes() >= lazy.evaluated_nodes() && h.evaluated_nodes() <= g * g);
        }
    }
}
