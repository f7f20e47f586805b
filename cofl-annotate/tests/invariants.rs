//! Property tests of the annotator's invariants on random maps.
#![allow(clippy::unwrap_used)]

use cofl_annotate::goal::on_side;
use cofl_annotate::{AnnotateParams, Annotation, LabelMap, Side, TargetSpec, annotate};
use ndarray::{Array2, s};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const FLOOR: u16 = 2;
const WALL: u16 = 1;
const SOFA: u16 = 10;
const CHAIR: u16 = 3;

/// A random room: wall border, a few wall segments, one to three sofas, a few chairs.
#[derive(Debug, Clone)]
struct Room {
    map: Array2<u16>,
}

fn room_strategy() -> impl Strategy<Value = Room> {
    (24usize..56, 24usize..56)
        .prop_flat_map(|(h, w)| {
            let rect = move |label: u16| {
                (1..h - 2, 1..w - 2, 2usize..10, 2usize..12).prop_map(move |(r, c, rh, rw)| {
                    (r, c, (r + rh).min(h - 1), (c + rw).min(w - 1), label)
                })
            };
            (
                Just((h, w)),
                prop::collection::vec(rect(WALL), 0..4),
                prop::collection::vec(rect(SOFA), 1..3),
                prop::collection::vec(rect(CHAIR), 0..3),
            )
        })
        .prop_map(|((h, w), walls, sofas, chairs)| {
            let mut map = Array2::from_elem((h, w), FLOOR);
            map.row_mut(0).fill(WALL);
            map.column_mut(0).fill(WALL);
            for (r0, c0, r1, c1, label) in walls.into_iter().chain(chairs).chain(sofas) {
                map.slice_mut(s![r0..r1, c0..c1]).fill(label);
            }
            Room { map }
        })
}

fn params_strategy() -> impl Strategy<Value = AnnotateParams> {
    (
        0.0f64..3.0,
        0.0f64..8.0,
        prop::sample::select(vec![0.0, 0.7, 1.0, 2.0]),
        1.0f64..3.5,
    )
        .prop_map(|(lambda_safe, rho_safe, sigma, band)| AnnotateParams {
            lambda_safe,
            rho_safe,
            sigma,
            band,
            min_start_goal_px: 0.0,
            min_start_clearance_px: 0.0,
            ..AnnotateParams::default()
        })
}

fn side_strategy() -> impl Strategy<Value = Option<Side>> {
    prop::option::of(prop::sample::select(Side::ALL.to_vec()))
}

fn run(room: &Room, params: &AnnotateParams, side: Option<Side>) -> Annotation {
    let labels = LabelMap::mpcat40();
    let target = TargetSpec {
        category: "sofa".into(),
        instance: Some(0),
        side,
    };
    annotate(&room.map.view(), &labels, &target, params).unwrap()
}

fn step_len(a: (usize, usize), b: (usize, usize)) -> f64 {
    if a.0 != b.0 && a.1 != b.1 {
        std::f64::consts::SQRT_2
    } else {
        1.0
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    /// D_pix is 0 on sources and drops by exactly the step length along pred; D_w strictly
    /// decreases along pred by exactly the edge cost.
    #[test]
    fn distances_along_pred(room in room_strategy(), params in params_strategy(), side in side_strategy()) {
        let ann = run(&room, &params, side);
        let (h, w) = ann.shape();
        for r in 0..h {
            for c in 0..w {
                let p = (r, c);
                if ann.goal.sources[p] {
                    prop_assert_eq!(ann.d_pix[p], 0.0);
                    prop_assert_eq!(ann.geodesic.dist[p], 0.0);
                    continue;
                }
                match ann.geodesic.pred_cell(p) {
                    None => {
                        prop_assert!(!ann.d_pix[p].is_finite());
                        prop_assert!(!ann.geodesic.dist[p].is_finite());
                    }
                    Some(q) => {
                        let len = step_len(p, q);
                        prop_assert!((ann.d_pix[p] - ann.d_pix[q] - len).abs() < 1e-9);
                        let edge = 0.5 * (ann.cost[p] + ann.cost[q]) * len;
                        prop_assert!(ann.geodesic.dist[q] < ann.geodesic.dist[p]);
                        prop_assert!((ann.geodesic.dist[p] - ann.geodesic.dist[q] - edge).abs() < 1e-6 * (1.0 + ann.geodesic.dist[p]));
                    }
                }
            }
        }
    }

    /// Backtracked trajectories stay in free space, end on a source, and resample to K points
    /// that start at the start pixel and end at the source.
    #[test]
    fn trajectories_stay_free_and_end_on_sources(room in room_strategy(), params in params_strategy(), seed in 0u64..1000) {
        let ann = run(&room, &params, None);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (h, w) = ann.shape();
        for _ in 0..5 {
            let t = ann.sample_trajectory(&mut rng).unwrap();
            prop_assert!(t.raw.iter().all(|&c| ann.free[c]));
            prop_assert!(ann.goal.sources[*t.raw.last().unwrap()]);
            prop_assert_eq!(t.points.len(), params.points);
            prop_assert!((t.length_px - ann.d_pix[t.start_cell]).abs() < 1e-6);
            let first = t.points[0];
            let (r, c) = t.start_cell;
            prop_assert!((first[0] - c as f32 / w as f32).abs() < 1e-6 && (first[1] - r as f32 / h as f32).abs() < 1e-6);
            // Every resampled point lies within half a pixel of... the polyline: its cell or a
            // neighbour of a raw cell is free.
            for p in &t.points {
                let (pr, pc) = ((p[1] * h as f32).round() as usize, (p[0] * w as f32).round() as usize);
                let near = t.raw.iter().any(|&(rr, cc)| rr.abs_diff(pr.min(h - 1)) <= 1 && cc.abs_diff(pc.min(w - 1)) <= 1);
                prop_assert!(near);
            }
        }
    }

    /// V* is finite everywhere; |V*| in pixel units is D_pix on reachable free pixels (up to the
    /// ε of the normalisation), 0 on unreachable free pixels, ≤ 1 in obstacles; away from
    /// obstacles and from cut loci it points within 90° of the pred direction.
    #[test]
    fn flow_direction_and_magnitude(room in room_strategy(), params in params_strategy(), side in side_strategy()) {
        let ann = run(&room, &params, side);
        let (h, w) = ann.shape();
        prop_assert!(ann.flow.iter().all(|v| v.is_finite()));
        let radius = (4.0 * params.sigma + 0.5).floor() as usize + 1;
        let dir = |p: (usize, usize)| ann.geodesic.pred_cell(p).map(|q| {
            let (dy, dx) = (q.0 as f64 - p.0 as f64, q.1 as f64 - p.1 as f64);
            let n = dx.hypot(dy);
            (dx / n, dy / n)
        });
        for r in 0..h {
            for c in 0..w {
                let p = (r, c);
                let (vx, vy) = (f64::from(ann.flow[[r, c, 0]]), f64::from(ann.flow[[r, c, 1]]));
                let (px, py) = (vx * w as f64, vy * h as f64);
                let m = px.hypot(py);
                if !ann.free[p] {
                    prop_assert!(vx.hypot(vy) <= 1.0 + 1e-6);
                    continue;
                }
                if !ann.d_pix[p].is_finite() {
                    prop_assert_eq!((vx, vy), (0.0, 0.0));
                    continue;
                }
                let d = ann.d_pix[p];
                prop_assert!(m <= d * (1.0 + 1e-6) + 1e-6);
                if h == w {
                    prop_assert!((vx.hypot(vy) - m / w as f64).abs() < 1e-6);
                }
                let Some((ex, ey)) = dir(p) else { continue };
                // Away from obstacles, sources and cut loci within the smoothing window.
                if r < radius || c < radius || r + radius >= h || c + radius >= w {
                    continue;
                }
                let regular = (r - radius..=r + radius).all(|rr| (c - radius..=c + radius).all(|cc| {
                    let q = (rr, cc);
                    ann.free[q] && !ann.goal.sources[q] && ann.d_pix[q].is_finite()
                        && dir(q).is_some_and(|(qx, qy)| qx * ex + qy * ey > 0.7)
                }));
                if !regular {
                    continue;
                }
                // The gradient is non-zero here, so |u| ≈ 1 and |V*| = D_pix.
                prop_assert!((m - d).abs() <= 1e-3 * d, "|V*| {} vs D_pix {}", m, d);
                prop_assert!(px * ex + py * ey > 0.0, "V* ({px}, {py}) vs pred ({ex}, {ey}) at {:?}", p);
            }
        }
    }

    /// With a side, every band source lies on that side of the instance's box.
    #[test]
    fn sources_are_on_the_requested_side(room in room_strategy(), params in params_strategy(), side in prop::sample::select(Side::ALL.to_vec())) {
        let ann = run(&room, &params, Some(side));
        let inst = &ann.goal.instances[0];
        prop_assert!(ann.goal.source_count() >= 1);
        if !inst.fallback {
            for ((r, c), &src) in ann.goal.sources.indexed_iter() {
                if src {
                    prop_assert!(on_side(inst.bbox, side, r, c));
                    prop_assert!(ann.free[[r, c]]);
                }
            }
        } else {
            prop_assert_eq!(ann.goal.source_count(), 1);
        }
    }
}

#[test]
fn the_direction_check_has_cases_on_an_open_room() {
    // Guard against the regular-pixel filter above excluding everything: on an open room with a
    // small sofa, most pixels far from walls are checked and pass.
    let mut map = Array2::from_elem((64, 64), FLOOR);
    map.row_mut(0).fill(WALL);
    map.slice_mut(s![5..9, 5..9]).fill(SOFA);
    let room = Room { map };
    let ann = run(&room, &AnnotateParams::default(), None);
    let mut agree = 0;
    for r in 20..60 {
        for c in 20..60 {
            let q = ann.geodesic.pred_cell((r, c)).unwrap();
            let (ex, ey) = (q.1 as f64 - c as f64, q.0 as f64 - r as f64);
            let (vx, vy) = (
                f64::from(ann.flow[[r, c, 0]]),
                f64::from(ann.flow[[r, c, 1]]),
            );
            if vx * ex + vy * ey > 0.0 {
                agree += 1;
            }
        }
    }
    assert_eq!(agree, 40 * 40);
}
