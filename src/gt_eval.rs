//! The ground-truth upper bound: annotate random floor plans, roll the annotated field out from the
//! annotated start with a time rule, and score it with the paper's metrics. Used by the rollout
//! acceptance test, the rule study (`examples/rollout_rules.rs`) and, later, `cofl eval`.

use anyhow::Result;
use ndarray::Array2;
use rand::{RngExt, SeedableRng};
use serde::Serialize;

use cofl_annotate::demo::random_floor_plan;
use cofl_annotate::goal::present_targets;
use cofl_annotate::{AnnotateParams, Annotation, LabelMap, TargetSpec, annotate};
use cofl_metrics::{DEFAULT_K, EpisodeMetrics, episode_metrics};
use cofl_rollout::{RasterField, RolloutParams, rollout};

/// One annotated episode: the map's annotation, its obstacle mask and a reference trajectory.
pub struct GtEpisode {
    /// The seed that produced it.
    pub seed: u64,
    /// The annotation (flow field, free mask, …).
    pub annotation: Annotation,
    /// `true` = obstacle.
    pub obstacles: Array2<bool>,
    /// The annotated reference trajectory τ*, normalized.
    pub reference: Vec<[f64; 2]>,
}

/// Map sizes cycled through by [`random_episode`] (rows, columns).
pub const EPISODE_SIZES: [(usize, usize); 6] = [
    (128, 128),
    (160, 224),
    (224, 224),
    (128, 192),
    (224, 160),
    (192, 128),
];

/// The episode of `seed`: a random floor plan (size from [`EPISODE_SIZES`]), a random targetable
/// category present in it, the default annotation, and a reference trajectory from a sampled
/// start. `None` when the map has no start far enough from the goal.
pub fn random_episode(seed: u64, labels: &LabelMap) -> Result<Option<GtEpisode>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (h, w) = EPISODE_SIZES[seed as usize % EPISODE_SIZES.len()];
    let map = random_floor_plan(h, w, seed);
    let present = present_targets(labels, &map.view());
    let category = present[rng.random_range(0..present.len())].clone();
    let annotation = annotate(
        &map.view(),
        labels,
        &TargetSpec::category(category),
        &AnnotateParams::default(),
    )?;
    let Ok(t) = annotation.sample_trajectory(&mut rng) else {
        return Ok(None);
    };
    let reference = t
        .points
        .iter()
        .map(|p| [f64::from(p[0]), f64::from(p[1])])
        .collect();
    let obstacles = annotation.free.mapv(|f| !f);
    Ok(Some(GtEpisode {
        seed,
        annotation,
        obstacles,
        reference,
    }))
}

/// Roll the episode's ground-truth field out from its reference start and score it.
pub fn score(
    episode: &GtEpisode,
    params: &RolloutParams,
) -> Result<(EpisodeMetrics, Vec<[f64; 2]>)> {
    let mut field = RasterField::new(episode.annotation.flow.view())?;
    let traj = rollout(&mut field, &[episode.reference[0]], params)?;
    let m = episode_metrics(
        traj.get(0),
        &episode.reference,
        episode.obstacles.view(),
        None,
        DEFAULT_K,
    )?;
    Ok((m, traj.get(0).to_vec()))
}

/// Mean metrics of one rule over many episodes.
#[derive(Debug, Clone, Serialize)]
pub struct RuleSummary {
    /// Episodes scored.
    pub episodes: usize,
    /// Mean FGE.
    pub fge: f64,
    /// Median FGE.
    pub fge_median: f64,
    /// Mean CR.
    pub cr: f64,
    /// Mean Curv.
    pub curv: f64,
    /// Mean PLR.
    pub plr: f64,
}

/// Score `params` on every episode.
pub fn summarize(episodes: &[GtEpisode], params: &RolloutParams) -> Result<RuleSummary> {
    let mut fges = Vec::with_capacity(episodes.len());
    let (mut cr, mut curv, mut plr, mut n_plr) = (0.0, 0.0, 0.0, 0usize);
    for e in episodes {
        let (m, _) = score(e, params)?;
        fges.push(m.fge);
        cr += f64::from(m.cr);
        curv += m.curv;
        if let Some(p) = m.plr {
            plr += p;
            n_plr += 1;
        }
    }
    let n = episodes.len().max(1) as f64;
    Ok(RuleSummary {
        episodes: episodes.len(),
        fge: fges.iter().sum::<f64>() / n,
        fge_median: cofl_metrics::median(fges.iter().copied()).unwrap_or(f64::NAN),
        cr: cr / n,
        curv: curv / n,
        plr: plr / n_plr.max(1) as f64,
    })
}
