//! Samples of one view: a target (category, instance, side) present in its semantic map, an
//! instruction in the paper's register with its structured meaning, a reachable start and the
//! annotated reference trajectory.

use ndarray::ArrayView2;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use cofl_annotate::goal::find_instances;
use cofl_annotate::instruction::{Meaning, Vocabulary, synthesize};
use cofl_annotate::{AnnotateParams, Annotation, LabelMap, Side, TargetSpec, annotate};

use crate::error::Result;

/// How samples are drawn from a view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SampleConfig {
    /// Samples per view (default 4); fewer when the view has fewer usable targets.
    pub per_view: usize,
    /// Probability that an instruction names a side of the target (default 0.4).
    pub side_probability: f64,
    /// Instances smaller than this many pixels in the view are not used as targets (default 40).
    pub min_target_pixels: usize,
    /// Annotation parameters (reference trajectories have `annotate.points` points).
    pub annotate: AnnotateParams,
}

impl Default for SampleConfig {
    fn default() -> Self {
        Self {
            per_view: 4,
            side_probability: 0.4,
            min_target_pixels: 40,
            annotate: AnnotateParams::default(),
        }
    }
}

/// One drawn sample of a view (before it gets file paths).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewSample {
    /// The instruction text.
    pub instruction: String,
    /// Its structured meaning (category, side, descriptor, instance).
    pub meaning: Meaning,
    /// The annotation target.
    pub target: TargetSpec,
    /// Start, normalized `(x, y)`.
    pub start: [f64; 2],
    /// Reference trajectory, normalized, `annotate.points` points.
    pub trajectory: Vec<[f32; 2]>,
}

/// Draw up to `cfg.per_view` samples from a view's semantic map. Candidate targets are the
/// instances (≥ `min_target_pixels`) of every targetable category present; each sample takes a
/// distinct (category, instance) at random, a side with probability `side_probability`, annotates
/// the map, samples a start and backtracks the reference trajectory. Targets whose instruction
/// cannot single them out, or without a reachable start, are skipped; so every returned sample's
/// target is present and reachable.
pub fn samples_for_view<R: Rng + ?Sized>(
    semantic: &ArrayView2<u16>,
    labels: &LabelMap,
    vocab: &Vocabulary,
    cfg: &SampleConfig,
    rng: &mut R,
) -> Result<Vec<(ViewSample, Annotation)>> {
    let mut candidates: Vec<(String, usize, Vec<[f64; 2]>)> = Vec::new();
    for category in cofl_annotate::goal::present_targets(labels, semantic) {
        if !vocab.contains(&category) {
            continue;
        }
        let (_, instances, _) = find_instances(semantic, labels, &category)?;
        let centroids: Vec<[f64; 2]> = instances.iter().map(|i| i.centroid).collect();
        for inst in &instances {
            if inst.pixel_count >= cfg.min_target_pixels {
                candidates.push((category.clone(), inst.index, centroids.clone()));
            }
        }
    }
    let mut out = Vec::new();
    while out.len() < cfg.per_view && !candidates.is_empty() {
        let (category, instance, centroids) =
            candidates.swap_remove(rng.random_range(0..candidates.len()));
        let side = (rng.random_range(0.0..1.0) < cfg.side_probability)
            .then(|| Side::ALL[rng.random_range(0..4)]);
        let Ok(instruction) = synthesize(vocab, &category, &centroids, instance, side, rng) else {
            continue; // the instance cannot be singled out by a descriptor
        };
        let target = TargetSpec {
            category: category.clone(),
            instance: Some(instance),
            side,
        };
        let ann = annotate(semantic, labels, &target, &cfg.annotate)?;
        let Ok(traj) = ann.sample_trajectory(rng) else {
            continue; // no start far enough from the goal
        };
        let (h, w) = ann.shape();
        let start = [
            traj.start_cell.1 as f64 / w as f64,
            traj.start_cell.0 as f64 / h as f64,
        ];
        out.push((
            ViewSample {
                instruction: instruction.text,
                meaning: instruction.meaning,
                target,
                start,
                trajectory: traj.points,
            },
            ann,
        ));
    }
    Ok(out)
}
