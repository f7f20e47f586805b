//! Stage 1: target instances and goal sources (band, side restriction, fallback).

use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

use cofl_geom::connected_components::{Components, Connectivity, connected_components};

use crate::error::{AnnotateError, Result};
use crate::labels::{LabelMap, Role};
use crate::side::Side;

/// What to annotate toward: a category, optionally one of its instances and a side.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    /// Category name as in the label table (case-insensitive, `_` and spaces equivalent).
    pub category: String,
    /// 0-based instance index in raster order of first pixels; `None` = every instance.
    #[serde(default)]
    pub instance: Option<usize>,
    /// Restrict the goal to one side of the instance.
    #[serde(default)]
    pub side: Option<Side>,
}

impl TargetSpec {
    /// Every instance of `category`, any side.
    pub fn category(category: impl Into<String>) -> Self {
        Self {
            category: category.into(),
            instance: None,
            side: None,
        }
    }

    /// Only instance `k`.
    pub fn with_instance(mut self, k: usize) -> Self {
        self.instance = Some(k);
        self
    }

    /// Only the given side.
    pub fn with_side(mut self, side: Side) -> Self {
        self.side = Some(side);
        self
    }
}

/// One connected instance of the target category.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    /// 0-based index (raster order of the first pixel).
    pub index: usize,
    /// Number of pixels.
    pub pixel_count: usize,
    /// Inclusive bounding box `[row_min, col_min, row_max, col_max]`.
    pub bbox: [usize; 4],
    /// Mean pixel index `(col, row)`, i.e. `(x, y)` in pixel units.
    pub centroid_px: [f64; 2],
    /// Centroid in normalized coordinates `(col/W, row/H)`.
    pub centroid: [f64; 2],
    /// Number of goal source pixels of this instance (its band on the requested side, or 1 after a
    /// fallback); pixels shared with another instance's band count for both.
    pub sources: usize,
    /// Whether the instance had no band pixel (on the requested side) and fell back to the single
    /// free pixel nearest its centroid.
    pub fallback: bool,
}

/// The goal of one annotation.
#[derive(Debug, Clone, PartialEq)]
pub struct Goal {
    /// Every instance of the category in the map.
    pub instances: Vec<Instance>,
    /// Indices of the instances used as goals.
    pub chosen: Vec<usize>,
    /// Goal source pixels (free).
    pub sources: Array2<bool>,
    /// Role of the target category.
    pub role: Role,
}

impl Goal {
    /// Number of source pixels.
    pub fn source_count(&self) -> usize {
        self.sources.iter().filter(|&&s| s).count()
    }

    /// How many chosen instances fell back to a single source.
    pub fn fallback_count(&self) -> usize {
        self.chosen
            .iter()
            .filter(|&&i| self.instances[i].fallback)
            .count()
    }
}

/// Whether pixel `(r, c)` lies on `side` of the box `[r0, c0, r1, c1]` (crate README, stage 1).
pub fn on_side(bbox: [usize; 4], side: Side, r: usize, c: usize) -> bool {
    let [r0, c0, r1, c1] = bbox.map(|v| v as f64);
    let (cx, cy) = ((c0 + c1) / 2.0, (r0 + r1) / 2.0);
    let (hx, hy) = ((c1 - c0) / 2.0 + 0.5, (r1 - r0) / 2.0 + 0.5);
    let dx = (c as f64 - cx) / hx;
    let dy = (r as f64 - cy) / hy;
    match side {
        Side::Left => dx < 0.0 && -dx >= dy.abs(),
        Side::Right => dx > 0.0 && dx >= dy.abs(),
        Side::Top => dy < 0.0 && -dy >= dx.abs(),
        Side::Bottom => dy > 0.0 && dy >= dx.abs(),
    }
}

/// Resolve the target's label indices, checking that it exists and may be a target.
fn target_indices(labels: &LabelMap, name: &str) -> Result<(Vec<u32>, Role)> {
    let idx = labels.indices_named(name);
    if idx.is_empty() {
        let names: Vec<&str> = labels
            .entries()
            .iter()
            .filter(|e| e.targetable)
            .map(|e| e.name.as_str())
            .collect();
        return Err(AnnotateError::BadTarget {
            name: name.to_string(),
            reason: format!(
                "not a category of the label table; targetable categories: {}",
                dedup_join(&names)
            ),
        });
    }
    let entries: Vec<_> = idx.iter().filter_map(|&i| labels.get(i)).collect();
    if !entries.iter().any(|e| e.targetable) {
        return Err(AnnotateError::BadTarget {
            name: name.to_string(),
            reason: "the label table marks it as not targetable".into(),
        });
    }
    let role = entries[0].role;
    if entries.iter().any(|e| e.role != role) {
        return Err(AnnotateError::BadTarget {
            name: name.to_string(),
            reason: "its label indices mix free and obstacle roles".into(),
        });
    }
    Ok((idx, role))
}

fn dedup_join(names: &[&str]) -> String {
    let mut out: Vec<&str> = Vec::new();
    for n in names {
        if !out.contains(n) {
            out.push(n);
        }
    }
    out.join(", ")
}

/// The targetable categories that occur in `semantic`, in table order.
pub fn present_targets(labels: &LabelMap, semantic: &ArrayView2<u16>) -> Vec<String> {
    let mut seen = vec![false; labels.lut().len()];
    for &v in semantic {
        if let Some(s) = seen.get_mut(v as usize) {
            *s = true;
        }
    }
    let mut out: Vec<String> = Vec::new();
    for e in labels.entries() {
        if e.targetable && seen[e.index as usize] && !out.contains(&e.name) {
            out.push(e.name.clone());
        }
    }
    out
}

/// The instances of category `name` in `semantic`: 8-connected components of its pixels, in raster
/// order of their first pixel. Errors when the name is unknown or not targetable, or when the map
/// holds no pixel of it (the message lists the targetable categories present).
pub fn find_instances(
    semantic: &ArrayView2<u16>,
    labels: &LabelMap,
    name: &str,
) -> Result<(Components, Vec<Instance>, Role)> {
    let (indices, role) = target_indices(labels, name)?;
    let lut = labels.lut();
    let mut is_target = vec![false; lut.len()];
    for &i in &indices {
        is_target[i as usize] = true;
    }
    let mask = semantic.mapv(|v| is_target.get(v as usize).copied().unwrap_or(false));
    let comps = connected_components(&mask.view(), Connectivity::Eight)?;
    if comps.components.is_empty() {
        return Err(AnnotateError::TargetNotPresent {
            name: name.to_string(),
            present: match present_targets(labels, semantic) {
                p if p.is_empty() => "none".to_string(),
                p => p.join(", "),
            },
        });
    }
    let (h, w) = semantic.dim();
    let instances = comps
        .components
        .iter()
        .enumerate()
        .map(|(k, c)| {
            // The component centroid is in pixel space (+½); instances use pixel indices.
            let cx = c.centroid.x - 0.5;
            let cy = c.centroid.y - 0.5;
            Instance {
                index: k,
                pixel_count: c.pixel_count,
                bbox: [
                    c.bbox.min_row,
                    c.bbox.min_col,
                    c.bbox.max_row,
                    c.bbox.max_col,
                ],
                centroid_px: [cx, cy],
                centroid: [cx / w as f64, cy / h as f64],
                sources: 0,
                fallback: false,
            }
        })
        .collect();
    Ok((comps, instances, role))
}

/// Stage 1's `ComputeGoal`: instances of the target category, the goal band of the chosen
/// instance(s) on the requested side, and the fallback.
pub fn compute_goal(
    semantic: &ArrayView2<u16>,
    free: &ArrayView2<bool>,
    labels: &LabelMap,
    target: &TargetSpec,
    band: f64,
) -> Result<Goal> {
    let (comps, mut instances, role) = find_instances(semantic, labels, &target.category)?;
    let (h, w) = semantic.dim();
    let chosen: Vec<usize> = match target.instance {
        Some(k) if k >= instances.len() => {
            return Err(AnnotateError::InstanceOutOfRange {
                name: target.category.clone(),
                index: k,
                count: instances.len(),
            });
        }
        Some(k) => vec![k],
        None => (0..instances.len()).collect(),
    };

    let mut sources = Array2::from_elem((h, w), false);
    let reach = band.floor() as isize;
    let band_sq = band * band;
    let offsets: Vec<(isize, isize)> = (-reach..=reach)
        .flat_map(|dr| (-reach..=reach).map(move |dc| (dr, dc)))
        .filter(|&(dr, dc)| (dr != 0 || dc != 0) && ((dr * dr + dc * dc) as f64) <= band_sq)
        .collect();
    for &k in &chosen {
        let label = (k + 1) as u32;
        let inst = &instances[k];
        let [r0, c0, r1, c1] = inst.bbox;
        let mut cand = Vec::new();
        for r in r0..=r1 {
            for c in c0..=c1 {
                if comps.labels[[r, c]] != label {
                    continue;
                }
                if role == Role::Free {
                    cand.push((r, c));
                    continue;
                }
                for &(dr, dc) in &offsets {
                    let (rr, cc) = (r as isize + dr, c as isize + dc);
                    if rr < 0 || cc < 0 || rr >= h as isize || cc >= w as isize {
                        continue;
                    }
                    let (rr, cc) = (rr as usize, cc as usize);
                    if free[[rr, cc]] {
                        cand.push((rr, cc));
                    }
                }
            }
        }
        let side_ok = |r: usize, c: usize| target.side.is_none_or(|s| on_side(inst.bbox, s, r, c));
        // Distinct candidates on the side; a pixel shared with another instance's band still
        // counts for this instance.
        cand.retain(|&(r, c)| side_ok(r, c));
        cand.sort_unstable();
        cand.dedup();
        let mut count = cand.len();
        for &(r, c) in &cand {
            sources[[r, c]] = true;
        }
        let inst = &mut instances[k];
        if count == 0 {
            let [cx, cy] = inst.centroid_px;
            let bbox = inst.bbox;
            let nearest = |restrict: bool| {
                let mut best: Option<(f64, usize, usize)> = None;
                for ((r, c), &f) in free.indexed_iter() {
                    if !f || (restrict && !target.side.is_some_and(|s| on_side(bbox, s, r, c))) {
                        continue;
                    }
                    let d = (c as f64 - cx).powi(2) + (r as f64 - cy).powi(2);
                    if best.is_none_or(|(bd, _, _)| d < bd) {
                        best = Some((d, r, c));
                    }
                }
                best
            };
            let pick = if target.side.is_some() {
                nearest(true).or_else(|| nearest(false))
            } else {
                nearest(false)
            };
            let Some((_, r, c)) = pick else {
                return Err(AnnotateError::NoFreeSpace);
            };
            sources[[r, c]] = true;
            inst.fallback = true;
            count = 1;
        }
        inst.sources = count;
    }
    Ok(Goal {
        instances,
        chosen,
        sources,
        role,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::s;

    fn room() -> (Array2<u16>, LabelMap) {
        let mut m = Array2::from_elem((20, 30), 2u16);
        m.slice_mut(s![8..12, 10..20]).fill(10); // sofa, rows 8..=11, cols 10..=19
        m.slice_mut(s![1..3, 1..3]).fill(3); // chair 0
        m.slice_mut(s![15..18, 25..28]).fill(3); // chair 1
        (m, LabelMap::mpcat40())
    }

    #[test]
    fn band_is_the_free_ring_within_band_px() {
        let (m, l) = room();
        let free = l.free_mask(&m.view()).unwrap();
        let g = compute_goal(
            &m.view(),
            &free.view(),
            &l,
            &TargetSpec::category("sofa"),
            1.0,
        )
        .unwrap();
        // band 1: the 4-neighbour ring: 2 rows of 10 + 2 columns of 4.
        assert_eq!(g.source_count(), 28);
        assert_eq!(g.instances.len(), 1);
        let g2 = compute_goal(
            &m.view(),
            &free.view(),
            &l,
            &TargetSpec::category("sofa"),
            2.0,
        )
        .unwrap();
        // band 2 adds the corners (√2, and the 4 at distance 2 beyond each axis... ) and the 2nd ring.
        let brute = free.indexed_iter().filter(|&((r, c), &f)| {
            f && (8..12).any(|rr: usize| {
                (10..20).any(|cc: usize| {
                    let d = (r as f64 - rr as f64).powi(2) + (c as f64 - cc as f64).powi(2);
                    d <= 4.0
                })
            })
        });
        assert_eq!(g2.source_count(), brute.count());
    }

    #[test]
    fn sides_select_their_triangle() {
        let (m, l) = room();
        let free = l.free_mask(&m.view()).unwrap();
        for side in Side::ALL {
            let t = TargetSpec::category("sofa").with_side(side);
            let g = compute_goal(&m.view(), &free.view(), &l, &t, 2.0).unwrap();
            assert!(g.source_count() > 0);
            for ((r, c), &s) in g.sources.indexed_iter() {
                if s {
                    match side {
                        Side::Left => assert!(c < 10),
                        Side::Right => assert!(c > 19),
                        Side::Top => assert!(r < 8),
                        Side::Bottom => assert!(r > 11),
                    }
                }
            }
        }
    }

    #[test]
    fn instances_and_errors() {
        let (m, l) = room();
        let free = l.free_mask(&m.view()).unwrap();
        let g = compute_goal(
            &m.view(),
            &free.view(),
            &l,
            &TargetSpec::category("chair").with_instance(1),
            2.0,
        )
        .unwrap();
        assert_eq!(g.instances.len(), 2);
        assert_eq!(g.chosen, vec![1]);
        assert!(g.sources.indexed_iter().all(|((r, _), &s)| !s || r > 12));
        for (target, want) in [
            (
                TargetSpec::category("chair").with_instance(2),
                "2 instance(s)",
            ),
            (TargetSpec::category("bed"), "chair, sofa"),
            (TargetSpec::category("wall"), "not targetable"),
            (TargetSpec::category("spaceship"), "not a category"),
        ] {
            let e = compute_goal(&m.view(), &free.view(), &l, &target, 2.0).unwrap_err();
            assert!(e.to_string().contains(want), "{e}");
        }
    }

    #[test]
    fn a_band_shared_with_another_instance_is_not_a_fallback() {
        // Two chairs one free pixel apart: the pixel between them is in both bands.
        let mut m = Array2::from_elem((9, 9), 1u16);
        m[[4, 4]] = 2;
        m[[4, 3]] = 3;
        m[[4, 5]] = 3;
        let l = LabelMap::mpcat40();
        let free = l.free_mask(&m.view()).unwrap();
        let g = compute_goal(
            &m.view(),
            &free.view(),
            &l,
            &TargetSpec::category("chair"),
            1.0,
        )
        .unwrap();
        assert_eq!(g.instances.len(), 2);
        assert_eq!(g.fallback_count(), 0);
        assert_eq!(g.source_count(), 1);
        assert!(g.instances.iter().all(|i| i.sources == 1));
    }

    #[test]
    fn enclosed_target_falls_back_to_nearest_free_pixel() {
        let mut m = Array2::from_elem((15, 15), 2u16);
        m.slice_mut(s![3..12, 3..12]).fill(1); // wall block
        m[[7, 7]] = 18; // toilet inside the wall
        let l = LabelMap::mpcat40();
        let free = l.free_mask(&m.view()).unwrap();
        let g = compute_goal(
            &m.view(),
            &free.view(),
            &l,
            &TargetSpec::category("toilet"),
            2.0,
        )
        .unwrap();
        assert_eq!(g.source_count(), 1);
        assert!(g.instances[0].fallback);
        // Nearest free pixel to (7, 7): distance 5 at (2, 7), (7, 2), (7, 12), (12, 7); raster order.
        assert!(g.sources[[2, 7]]);
        let g = compute_goal(
            &m.view(),
            &free.view(),
            &l,
            &TargetSpec::category("toilet").with_side(Side::Right),
            2.0,
        )
        .unwrap();
        assert!(g.sources[[7, 12]]);
    }
}
