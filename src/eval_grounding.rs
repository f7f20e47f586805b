//! How well a predicted goal matches the annotated one, for the methods that predict the goal
//! before the field (the grounded pipeline, [`crate::methods::Method::predicted_goal`]).
//!
//! The truth is the annotation's goal cells on the predicted grid (`cofl_data::hint::goal_cells`
//! of the goal sources: a cell is a goal cell when it holds a goal pixel). Per episode: whether
//! the most probable cell is a goal cell (`top1_hit`), how far its centre lies from the nearest
//! goal cell's centre (normalized units, 0 on a hit), the probability mass on the goal cells, and
//! the precision and recall of the painted cells. Averaged over episodes, with the navigation
//! metrics split by `top1_hit`: what the pipeline scores when the grounder finds the goal and
//! when it does not — which separates grounding errors from what the field does with a hint.

use ndarray::Array2;
use serde::Serialize;

use cofl_metrics::EpisodeMetrics;

use crate::checkpoint::grounded::PredictedGoal;

/// The grounding of one episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GroundingScore {
    /// The most probable cell, row-major on the predicted grid.
    pub top_cell: usize,
    /// The most probable cell is a goal cell.
    pub top1_hit: bool,
    /// Distance from the most probable cell's centre to the nearest goal cell's centre
    /// (normalized units; 0 on a hit; `None` when the annotation has no goal cell).
    pub top1_distance: Option<f64>,
    /// Probability mass on the goal cells.
    pub goal_mass: f64,
    /// Painted cells.
    pub painted: usize,
    /// Share of the painted cells that are goal cells (`None` when nothing was painted).
    pub precision: Option<f64>,
    /// Share of the goal cells that were painted (`None` when there is no goal cell).
    pub recall: Option<f64>,
}

/// Score `goal` against the goal sources `sources` of the annotation (any resolution).
pub fn score(goal: &PredictedGoal, sources: &Array2<bool>) -> GroundingScore {
    let side = goal.side;
    let truth = cofl_data::hint::goal_cells(sources, side);
    let n = side * side;
    let ok = goal.probs.len() == n && goal.painted.len() == n && truth.len() == n && n > 0;
    if !ok {
        return GroundingScore {
            top_cell: 0,
            top1_hit: false,
            top1_distance: None,
            goal_mass: 0.0,
            painted: 0,
            precision: None,
            recall: None,
        };
    }
    let top = goal
        .probs
        .iter()
        .enumerate()
        .fold(0usize, |b, (k, &p)| if p > goal.probs[b] { k } else { b });
    let centre = |k: usize| [(k % side) as f64 + 0.5, (k / side) as f64 + 0.5];
    let t = centre(top);
    let top1_distance = truth
        .iter()
        .enumerate()
        .filter(|(_, g)| **g)
        .map(|(k, _)| {
            let c = centre(k);
            (c[0] - t[0]).hypot(c[1] - t[1]) / side as f64
        })
        .min_by(f64::total_cmp);
    let goal_mass = goal
        .probs
        .iter()
        .zip(&truth)
        .filter(|(_, g)| **g)
        .map(|(&p, _)| f64::from(p))
        .sum();
    let painted = goal.painted.iter().filter(|&&p| p).count();
    let goal_count = truth.iter().filter(|&&g| g).count();
    let both = goal
        .painted
        .iter()
        .zip(&truth)
        .filter(|(p, g)| **p && **g)
        .count();
    GroundingScore {
        top_cell: top,
        top1_hit: truth[top],
        top1_distance,
        goal_mass,
        painted,
        precision: (painted > 0).then(|| both as f64 / painted as f64),
        recall: (goal_count > 0).then(|| both as f64 / goal_count as f64),
    }
}

/// Means over a method's episodes, and its navigation metrics split by `top1_hit`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroundingSummary {
    /// Episodes scored.
    pub episodes: usize,
    /// Fraction whose most probable cell is a goal cell.
    pub top1_hit: f64,
    /// Mean distance of the most probable cell to the goal cells (normalized units).
    pub top1_distance: Option<f64>,
    /// The same over the misses only.
    pub top1_distance_miss: Option<f64>,
    /// Mean probability mass on the goal cells.
    pub goal_mass: f64,
    /// Mean painted cells.
    pub painted: f64,
    /// Mean precision of the painted cells.
    pub precision: Option<f64>,
    /// Mean recall of the goal cells.
    pub recall: Option<f64>,
    /// Mean FGE over the hits / the misses.
    pub fge_hit: Option<f64>,
    /// Mean FGE over the misses.
    pub fge_miss: Option<f64>,
    /// Fraction within 0.1 of the goal over the hits.
    pub success_hit: Option<f64>,
    /// Fraction within 0.1 of the goal over the misses.
    pub success_miss: Option<f64>,
    /// Collision rate over the hits.
    pub cr_hit: Option<f64>,
    /// Collision rate over the misses.
    pub cr_miss: Option<f64>,
}

impl GroundingSummary {
    /// `grounding: top cell on the goal 48% (misses 0.21 away), …`: one line for `cofl eval`.
    pub fn line(&self) -> String {
        let f = |v: Option<f64>, p: usize| v.map_or("--".into(), |v| format!("{v:.p$}"));
        let pct = |v: Option<f64>| v.map_or("--".into(), |v| format!("{:.0}%", 100.0 * v));
        format!(
            "grounding: top cell on the goal {} (misses {} away), goal mass {:.3}, {:.1} cells \
             painted (precision {}, recall {}); FGE {} / {} and within 0.1 {} / {} on hits / misses",
            pct(Some(self.top1_hit)),
            f(self.top1_distance_miss, 3),
            self.goal_mass,
            self.painted,
            pct(self.precision),
            pct(self.recall),
            f(self.fge_hit, 3),
            f(self.fge_miss, 3),
            pct(self.success_hit),
            pct(self.success_miss),
        )
    }
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

/// Summarize `(score, metrics)` pairs of one method; `None` when there are none.
pub fn summarize(scored: &[(GroundingScore, EpisodeMetrics)]) -> Option<GroundingSummary> {
    if scored.is_empty() {
        return None;
    }
    let part = |hit: bool| scored.iter().filter(move |(s, _)| s.top1_hit == hit);
    let split = |hit: bool, f: fn(&EpisodeMetrics) -> f64| mean(part(hit).map(|(_, m)| f(m)));
    Some(GroundingSummary {
        episodes: scored.len(),
        top1_hit: mean(scored.iter().map(|(s, _)| f64::from(u8::from(s.top1_hit)))).unwrap_or(0.0),
        top1_distance: mean(scored.iter().filter_map(|(s, _)| s.top1_distance)),
        top1_distance_miss: mean(part(false).filter_map(|(s, _)| s.top1_distance)),
        goal_mass: mean(scored.iter().map(|(s, _)| s.goal_mass)).unwrap_or(0.0),
        painted: mean(scored.iter().map(|(s, _)| s.painted as f64)).unwrap_or(0.0),
        precision: mean(scored.iter().filter_map(|(s, _)| s.precision)),
        recall: mean(scored.iter().filter_map(|(s, _)| s.recall)),
        fge_hit: split(true, |m| m.fge),
        fge_miss: split(false, |m| m.fge),
        success_hit: split(true, |m| f64::from(u8::from(m.fge <= 0.1))),
        success_miss: split(false, |m| f64::from(u8::from(m.fge <= 0.1))),
        cr_hit: split(true, |m| f64::from(m.cr)),
        cr_miss: split(false, |m| f64::from(m.cr)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn goal(side: usize, top: usize, painted: &[usize]) -> PredictedGoal {
        let mut probs = vec![0.01f32; side * side];
        probs[top] = 0.5;
        let mut p = vec![false; side * side];
        for &k in painted {
            p[k] = true;
        }
        PredictedGoal {
            side,
            probs,
            painted: p,
        }
    }

    /// A 4×4 grid over an 8×8 source mask whose goal pixels fill cell (row 1, col 2).
    fn sources() -> Array2<bool> {
        Array2::from_shape_fn((8, 8), |(r, c)| r / 2 == 1 && c / 2 == 2)
    }

    #[test]
    fn a_hit_scores_zero_distance_and_exact_precision() {
        let s = score(&goal(4, 6, &[6, 7]), &sources());
        assert!(s.top1_hit);
        assert_eq!(s.top_cell, 6);
        assert_eq!(s.top1_distance, Some(0.0));
        assert_eq!(s.painted, 2);
        assert_eq!(s.precision, Some(0.5));
        assert_eq!(s.recall, Some(1.0));
        assert!((s.goal_mass - 0.5).abs() < 1e-6);
    }

    #[test]
    fn a_miss_is_measured_to_the_nearest_goal_cell() {
        // Top cell (row 3, col 0); the goal cell is (row 1, col 2): √8 cells of a 4-cell side.
        let s = score(&goal(4, 12, &[12]), &sources());
        assert!(!s.top1_hit);
        let d = s.top1_distance.unwrap();
        assert!((d - 8f64.sqrt() / 4.0).abs() < 1e-12, "{d}");
        assert_eq!(s.precision, Some(0.0));
        assert_eq!(s.recall, Some(0.0));
    }

    #[test]
    fn the_summary_splits_navigation_by_hit() {
        let m = |fge: f64, cr: u8| EpisodeMetrics {
            fge,
            cr,
            curv: 0.0,
            plr: None,
            ae: None,
            me: None,
        };
        let hit = score(&goal(4, 6, &[6]), &sources());
        let miss = score(&goal(4, 12, &[12]), &sources());
        let s = summarize(&[(hit, m(0.05, 0)), (miss, m(0.4, 1)), (miss, m(0.2, 0))]).unwrap();
        assert_eq!(s.episodes, 3);
        assert!((s.top1_hit - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.fge_hit, Some(0.05));
        assert!((s.fge_miss.unwrap() - 0.3).abs() < 1e-12);
        assert_eq!(s.success_hit, Some(1.0));
        assert_eq!(s.success_miss, Some(0.0));
        assert_eq!(s.cr_miss, Some(0.5));
        assert!(summarize(&[]).is_none());
    }
}
