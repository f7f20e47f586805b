//! What the studies share: the validation episodes streamed one at a time (the same ones
//! `cofl eval --split val --limit N` scores), the scoring of one rollout, and a method's means
//! as a row's values.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use cofl_data::loader::{Dataset, Split};
use cofl_metrics::{
    DEFAULT_K, EpisodeRecord, Outcome, OutcomeThresholds, classify, episode_metrics,
};

use crate::eval_job::{MethodSummary, spread, summarize};
use crate::methods::Episode;

/// Calls `f` on each of `limit` validation episodes of `data`, evenly spaced over the split;
/// returns how many there were.
pub(super) fn for_each_val_episode(
    data: &Path,
    limit: usize,
    progress: bool,
    mut f: impl FnMut(&Episode) -> Result<()>,
) -> Result<usize> {
    let ds = Dataset::open(data)?;
    let recs = ds.split(Split::Val);
    if recs.is_empty() {
        bail!("{}: the val split is empty", data.display());
    }
    let chosen = spread(recs.len(), Some(limit));
    let pb = indicatif::ProgressBar::new(chosen.len() as u64);
    if !progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    for &i in &chosen {
        let ep = Episode::from_record(&ds, recs[i])?;
        f(&ep).with_context(|| format!("episode {}", ep.id))?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(chosen.len())
}

/// The evaluation of `methods` (on `checkpoint`) over the study's validation episodes: `cofl eval
/// --split val --limit N` with the study's grid and rollout — under the checkpoint's own time
/// rule when its `config.json` names one, as `cofl eval` does — nothing written.
pub(super) fn val_eval_job(
    job: &super::StudyJob,
    checkpoint: PathBuf,
    methods: Vec<String>,
) -> Result<crate::eval_job::EvalJob> {
    let rollout = crate::checkpoint::rollout_for(job.settings.rollout, false, Some(&checkpoint))?;
    Ok(crate::eval_job::EvalJob {
        data: job.data.clone(),
        split: Split::Val,
        checkpoint: Some(checkpoint),
        methods,
        settings: crate::methods::MethodSettings {
            rollout,
            ..job.settings
        },
        method_options: BTreeMap::new(),
        limit: Some(job.limit),
        json: None,
        episodes: None,
        out: None,
        gallery_rows: 0,
        goal_hint: false,
    })
}

/// Scores from many methods' rollouts, summarised per method key.
#[derive(Default)]
pub(super) struct Scores {
    records: Vec<EpisodeRecord>,
    outcomes: Vec<Outcome>,
}

impl Scores {
    /// Scores `trajectory` (a rollout of a field) of `ep` under the method key `key`.
    pub(super) fn add(
        &mut self,
        key: &str,
        ep: &Episode,
        trajectory: &[[f64; 2]],
        latency_ms: Option<f64>,
    ) -> Result<()> {
        let metrics = episode_metrics(
            trajectory,
            &ep.reference,
            ep.obstacles.view(),
            None,
            DEFAULT_K,
        )
        .with_context(|| format!("scoring {key}"))?;
        let outcome = classify(trajectory, &ep.reference, &OutcomeThresholds::default())
            .with_context(|| format!("classifying {key}"))?;
        self.records.push(EpisodeRecord {
            dataset: String::new(),
            section: ep.section.clone(),
            method: key.to_string(),
            metrics,
            latency_ms,
        });
        self.outcomes.push(outcome);
        Ok(())
    }

    /// The means of method key `key`.
    pub(super) fn summary(&self, key: &str) -> MethodSummary {
        summarize(&self.records, &self.outcomes, &[], key)
    }
}

/// A method's means as row values, each key prefixed with `prefix` (`fge`, `fge_median`,
/// `success` (share with FGE ≤ 0.1), `cr`, `curv`, `plr`, `ae`, `me`, `latency_ms`, `episodes`).
pub(super) fn summary_values(s: &MethodSummary, prefix: &str) -> BTreeMap<String, Option<f64>> {
    [
        ("fge", Some(s.fge)),
        ("fge_median", Some(s.fge_median)),
        ("success", Some(s.success_01)),
        ("cr", Some(s.cr)),
        ("curv", Some(s.curv)),
        ("plr", s.plr),
        ("ae", s.ae),
        ("me", s.me),
        ("latency_ms", s.latency_ms),
        ("episodes", Some(s.episodes as f64)),
    ]
    .into_iter()
    .map(|(k, v)| (format!("{prefix}{k}"), v))
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A study evaluates a checkpoint under the time rule its `config.json` names (the shipped
    /// pipeline's β = 0.1), as `cofl eval` does, and under the study's rule otherwise.
    #[test]
    fn the_validation_job_takes_the_checkpoints_time_rule() {
        let job = super::super::StudyJob {
            study: "dp-steps".into(),
            data: PathBuf::from("data"),
            out: PathBuf::from("out"),
            budget_s: 60.0,
            limit: 3,
            checkpoint: None,
            config: None,
            jobs: 1,
            preset: super::super::StudyPreset::Tiny,
            siglip: None,
            settings: crate::methods::MethodSettings::default(),
            progress: false,
        };
        let shipped = crate::checkpoint::shipped_checkpoint_dir();
        let want = crate::checkpoint::configured_rule(&shipped)
            .unwrap()
            .unwrap();
        let e = val_eval_job(&job, shipped, vec!["cofl".into()]).unwrap();
        assert_eq!(e.settings.rollout.rule, want);
        assert_ne!(
            want, job.settings.rollout.rule,
            "the shipped rule is not the default"
        );
        let tiny = crate::checkpoint::tiny_checkpoint_dir();
        let e = val_eval_job(&job, tiny, vec!["cofl".into()]).unwrap();
        assert_eq!(e.settings.rollout, job.settings.rollout);
        assert_eq!((e.limit, e.split), (Some(3), Split::Val));
    }
}
