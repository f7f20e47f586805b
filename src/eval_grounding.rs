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
//!
//! A miss is sorted by the instances of the instructed category ([`Miss`]): near the goal, at
//! another instance of the category, or at no instance of it (the category was not recognised).

use ndarray::Array2;
use serde::Serialize;

use cofl_annotate::Goal;
use cofl_metrics::EpisodeMetrics;

use crate::checkpoint::grounded::PredictedGoal;

/// Where a top cell that is not a goal cell lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Miss {
    /// Within [`NEAR`] of a goal cell.
    NearGoal,
    /// Not near the goal, nearer to an instance of the instructed category that is not a goal
    /// instance than to a goal instance, and within [`NEAR`] of its box: the wrong instance.
    OtherInstance,
    /// Not near the goal, within [`NEAR`] of a goal instance's box and nearer to it than to any
    /// other instance: the right object, the wrong side of it.
    GoalInstance,
    /// Farther than [`NEAR`] from every instance of the category: the category was not found.
    OffCategory,
}

/// The distance (normalized units) under which a miss counts as near a goal cell or an instance.
pub const NEAR: f64 = 0.1;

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
    /// Where the top cell lies when it is not a goal cell.
    pub miss: Option<Miss>,
}

/// Score `goal` against the annotation's goal (`truth`: its sources at any resolution, and the
/// category's instances on the same map).
pub fn score(goal: &PredictedGoal, truth: &Goal) -> GroundingScore {
    let mut s = score_cells(goal, &truth.sources);
    if s.top1_hit || s.top1_distance.is_none() {
        return s;
    }
    let (h, w) = truth.sources.dim();
    let side = goal.side.max(1) as f64;
    let t = [
        ((s.top_cell % goal.side.max(1)) as f64 + 0.5) / side,
        ((s.top_cell / goal.side.max(1)) as f64 + 0.5) / side,
    ];
    // Distance from t to an instance's box, in normalized units.
    let to_box = |b: [usize; 4]| {
        let x0 = b[1] as f64 / w as f64;
        let x1 = (b[3] + 1) as f64 / w as f64;
        let y0 = b[0] as f64 / h as f64;
        let y1 = (b[2] + 1) as f64 / h as f64;
        let dx = (x0 - t[0]).max(t[0] - x1).max(0.0);
        let dy = (y0 - t[1]).max(t[1] - y1).max(0.0);
        dx.hypot(dy)
    };
    let nearest = |chosen: bool| {
        truth
            .instances
            .iter()
            .enumerate()
            .filter(|(k, _)| truth.chosen.contains(k) == chosen)
            .map(|(_, i)| to_box(i.bbox))
            .min_by(f64::total_cmp)
    };
    let inf = f64::INFINITY;
    let (other, mine) = (nearest(false).unwrap_or(inf), nearest(true).unwrap_or(inf));
    s.miss = Some(if s.top1_distance.is_some_and(|d| d <= NEAR) {
        Miss::NearGoal
    } else if other.min(mine) > NEAR {
        Miss::OffCategory
    } else if mine <= other {
        Miss::GoalInstance
    } else {
        Miss::OtherInstance
    });
    s
}

/// The semantic value covering most pixels of `cell` (row-major) of a `side × side` grid laid
/// over `semantic` (the lowest value on a tie; `None` for a cell outside the grid or a cell that
/// holds no pixel). What the grounder's top cell looked at: the category it confused the
/// instructed one with, or the floor.
pub fn cell_label(semantic: &Array2<u16>, side: usize, cell: usize) -> Option<u16> {
    let (h, w) = semantic.dim();
    if side == 0 || cell >= side * side {
        return None;
    }
    let (r, c) = (cell / side, cell % side);
    let rows = (r * h / side)..((r + 1) * h / side);
    let cols = (c * w / side)..((c + 1) * w / side);
    let mut counts = std::collections::BTreeMap::<u16, usize>::new();
    for y in rows {
        for x in cols.clone() {
            *counts.entry(semantic[(y, x)]).or_default() += 1;
        }
    }
    // The largest count; among equal counts the lowest value (the map iterates in order).
    counts
        .into_iter()
        .fold(None, |best: Option<(u16, usize)>, (v, n)| match best {
            Some((_, m)) if m >= n => best,
            _ => Some((v, n)),
        })
        .map(|(v, _)| v)
}

/// The index of the first largest value (0 for an empty slice).
fn argmax(v: &[f32]) -> usize {
    v.iter()
        .enumerate()
        .fold(0usize, |b, (k, &x)| if x > v[b] { k } else { b })
}

/// How well the grounder's target mask (`PredictedGoal::target`) marks the instructed category:
/// the category's cells are those whose majority label ([`cell_label`]) is one of its labels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TargetScore {
    /// Cells of the category.
    pub cells: usize,
    /// Whether the mask's largest value lies on a cell of the category.
    pub top_on_category: bool,
    /// Share of the category's cells where the mask is at least one half.
    pub recall: Option<f64>,
    /// Share of the cells where the mask is at least one half that are the category's.
    pub precision: Option<f64>,
    /// The mask's mean over the category's cells.
    pub mean_on: Option<f64>,
    /// The mask's mean over the other cells.
    pub mean_off: Option<f64>,
    /// Whether the instruction's category head puts its largest probability on one of the
    /// category's labels (`None` without the head's distribution).
    pub category_hit: Option<bool>,
}

/// Score the target mask of `goal` against the semantic map (`None` without a mask, or for a
/// mask of the wrong size). `labels` are the instructed category's label values.
pub fn score_target(
    goal: &PredictedGoal,
    semantic: &Array2<u16>,
    labels: &[u32],
) -> Option<TargetScore> {
    let side = goal.side;
    let mask = goal.target.as_ref()?;
    if side == 0 || mask.len() != side * side {
        return None;
    }
    let on: Vec<bool> = (0..side * side)
        .map(|k| cell_label(semantic, side, k).is_some_and(|v| labels.contains(&u32::from(v))))
        .collect();
    let top = argmax(mask);
    let cells = on.iter().filter(|&&o| o).count();
    let high = mask.iter().filter(|&&v| v >= 0.5).count();
    let both = mask
        .iter()
        .zip(&on)
        .filter(|(v, o)| **v >= 0.5 && **o)
        .count();
    let mean = |want: bool| {
        let v: Vec<f64> = mask
            .iter()
            .zip(&on)
            .filter(|(_, o)| **o == want)
            .map(|(&m, _)| f64::from(m))
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let category_hit = goal
        .category
        .as_ref()
        .filter(|c| !c.is_empty())
        .map(|c| labels.contains(&(argmax(c) as u32)));
    Some(TargetScore {
        category_hit,
        cells,
        top_on_category: on[top],
        recall: (cells > 0).then(|| both as f64 / cells as f64),
        precision: (high > 0).then(|| both as f64 / high as f64),
        mean_on: mean(true),
        mean_off: mean(false),
    })
}

/// Score `goal` against goal sources alone (any resolution); `miss` is left `None`.
pub fn score_cells(goal: &PredictedGoal, sources: &Array2<bool>) -> GroundingScore {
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
            miss: None,
        };
    }
    let top = argmax(&goal.probs);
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
        miss: None,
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
    /// Fraction of the episodes per [`Miss`] kind (`near_goal`, `other_instance`,
    /// `goal_instance`, `off_category`).
    pub misses: std::collections::BTreeMap<String, f64>,
    /// Mean FGE over the hits.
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
            "grounding: top cell on the goal {} (misses {} away: near it {}, at another instance {}, \
             at the goal instance {}, off the category {}), goal mass {:.3}, {:.1} cells painted \
             (precision {}, recall {}); FGE {} / {} and within 0.1 {} / {} on hits / misses",
            pct(Some(self.top1_hit)),
            f(self.top1_distance_miss, 3),
            pct(self.misses.get("near_goal").copied()),
            pct(self.misses.get("other_instance").copied()),
            pct(self.misses.get("goal_instance").copied()),
            pct(self.misses.get("off_category").copied()),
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
        misses: [
            Miss::NearGoal,
            Miss::OtherInstance,
            Miss::GoalInstance,
            Miss::OffCategory,
        ]
        .iter()
        .map(|&k| {
            let n = scored.iter().filter(|(s, _)| s.miss == Some(k)).count();
            let name = serde_json::to_value(k)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default();
            (name, n as f64 / scored.len() as f64)
        })
        .collect(),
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
            target: None,
            category: None,
        }
    }

    /// A 4×4 grid over an 8×8 source mask whose goal pixels fill cell (row 1, col 2).
    fn sources() -> Array2<bool> {
        Array2::from_shape_fn((8, 8), |(r, c)| r / 2 == 1 && c / 2 == 2)
    }

    #[test]
    fn a_hit_scores_zero_distance_and_exact_precision() {
        let s = score_cells(&goal(4, 6, &[6, 7]), &sources());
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
        let s = score_cells(&goal(4, 12, &[12]), &sources());
        assert!(!s.top1_hit);
        let d = s.top1_distance.unwrap();
        assert!((d - 8f64.sqrt() / 4.0).abs() < 1e-12, "{d}");
        assert_eq!(s.precision, Some(0.0));
        assert_eq!(s.recall, Some(0.0));
    }

    /// A 40×40 map with two instances of the category: the goal instance (box rows 4–7, cols
    /// 20–23; its goal pixels in cell row 1, col 2 of a 4-cell grid: rows 10–19, cols 20–29) and
    /// another one (box rows 32–35, cols 4–7).
    fn two_instances() -> Goal {
        let inst = |index, bbox: [usize; 4]| cofl_annotate::Instance {
            index,
            pixel_count: 16,
            bbox,
            centroid_px: [0.0, 0.0],
            centroid: [0.0, 0.0],
            sources: 1,
            fallback: false,
        };
        Goal {
            instances: vec![inst(0, [4, 20, 7, 23]), inst(1, [32, 4, 35, 7])],
            chosen: vec![0],
            sources: Array2::from_shape_fn((40, 40), |(r, c)| r / 10 == 1 && c / 10 == 2),
            role: cofl_annotate::Role::Obstacle,
        }
    }

    #[test]
    fn misses_are_sorted_by_the_instances_of_the_category() {
        let g = two_instances();
        let at = |cell| score(&goal(4, cell, &[cell]), &g);
        // Cell (1, 2) holds the goal pixels.
        assert!(at(6).top1_hit);
        assert_eq!(at(6).miss, None);
        // Cell (3, 0) (centre 0.125, 0.875) lies on the other instance's box (0.1–0.2, 0.8–0.9).
        assert_eq!(at(12).miss, Some(Miss::OtherInstance));
        // Cell (0, 2) (centre 0.625, 0.125) lies on the goal instance's box, 0.25 from the goal cell
        // centres of row 1 (the wrong side of the right object).
        assert_eq!(at(2).top1_distance, Some(0.25));
        assert_eq!(at(2).miss, Some(Miss::GoalInstance));
        // Cell (3, 3) (centre 0.875, 0.875) is far from both boxes.
        assert_eq!(at(15).miss, Some(Miss::OffCategory));
    }

    #[test]
    fn a_cell_is_labelled_by_its_majority_value() {
        // 6×6 map on a 2-cell grid: cell 0 (rows 0–2, cols 0–2) holds five 7s and four 3s.
        let mut m = Array2::<u16>::zeros((6, 6));
        for (y, x) in [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1)] {
            m[(y, x)] = 7;
        }
        for (y, x) in [(1, 2), (2, 0), (2, 1), (2, 2)] {
            m[(y, x)] = 3;
        }
        assert_eq!(cell_label(&m, 2, 0), Some(7));
        // Cell 3 is all zeros.
        assert_eq!(cell_label(&m, 2, 3), Some(0));
        for y in 0..3 {
            for x in 3..6 {
                m[(y, x)] = if x < 4 || (x == 4 && y < 2) { 9 } else { 4 };
            }
        }
        // Column 3 and (0,4),(1,4) are 9 (5 pixels); the rest 4 (4 pixels).
        assert_eq!(cell_label(&m, 2, 1), Some(9));
        m[(2, 3)] = 1; // four 9s, four 4s, one 1
        assert_eq!(
            cell_label(&m, 2, 1),
            Some(4),
            "a tie goes to the lower value"
        );
        assert_eq!(cell_label(&m, 2, 4), None);
        assert_eq!(cell_label(&m, 0, 0), None);
        // A grid finer than the map: cells without a pixel.
        assert_eq!(cell_label(&Array2::<u16>::zeros((2, 2)), 4, 0), None);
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
        let hit = score_cells(&goal(4, 6, &[6]), &sources());
        let miss = GroundingScore {
            miss: Some(Miss::OffCategory),
            ..score_cells(&goal(4, 12, &[12]), &sources())
        };
        let s = summarize(&[(hit, m(0.05, 0)), (miss, m(0.4, 1)), (miss, m(0.2, 0))]).unwrap();
        assert_eq!(s.episodes, 3);
        assert!((s.top1_hit - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.fge_hit, Some(0.05));
        assert!((s.fge_miss.unwrap() - 0.3).abs() < 1e-12);
        assert_eq!(s.success_hit, Some(1.0));
        assert_eq!(s.success_miss, Some(0.0));
        assert_eq!(s.cr_miss, Some(0.5));
        assert!((s.misses["off_category"] - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.misses["near_goal"], 0.0);
        assert!(summarize(&[]).is_none());
    }

    #[test]
    fn the_target_mask_is_scored_against_the_category_cells() {
        // A 4 × 4 grid over an 8 × 8 map whose label 7 fills cells (0, 0) and (0, 1).
        let semantic = Array2::from_shape_fn((8, 8), |(r, c)| if r < 2 && c < 4 { 7 } else { 1 });
        let mut g = goal(4, 5, &[5]);
        assert_eq!(score_target(&g, &semantic, &[7]), None, "no mask");
        let mut mask = vec![0.1f32; 16];
        mask[0] = 0.9; // on the category
        mask[9] = 0.95; // the largest, off it
        mask[10] = 0.6; // off it
        g.target = Some(mask);
        let t = score_target(&g, &semantic, &[7]).unwrap();
        assert_eq!(t.cells, 2);
        assert!(!t.top_on_category);
        assert_eq!(t.recall, Some(0.5));
        assert!((t.precision.unwrap() - 1.0 / 3.0).abs() < 1e-12);
        assert!((t.mean_on.unwrap() - 0.5).abs() < 1e-6);
        let off = (0.95 + 0.6 + 0.1 * 12.0) / 14.0;
        assert!((t.mean_off.unwrap() - off).abs() < 1e-6);
        // Another category: no cell of it, no recall.
        let none = score_target(&g, &semantic, &[3]).unwrap();
        assert_eq!((none.cells, none.recall, none.mean_on), (0, None, None));
        assert_eq!(t.category_hit, None, "no category distribution");
        let mut words = vec![0.01f32; 9];
        words[7] = 0.9;
        g.category = Some(words);
        assert_eq!(
            score_target(&g, &semantic, &[7]).unwrap().category_hit,
            Some(true)
        );
        assert_eq!(
            score_target(&g, &semantic, &[3]).unwrap().category_hit,
            Some(false)
        );
        g.target = Some(vec![0.5; 15]);
        assert_eq!(score_target(&g, &semantic, &[7]), None, "wrong size");
    }
}
