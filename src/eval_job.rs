//! `cofl eval`: every method on every episode of a dataset split, scored with the paper's metrics
//! and aggregated in the layout of Table I (Markdown + JSON), plus a gallery like Fig. 7.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use image::RgbImage;
use ndarray::Array3;
use serde_json::json;

use cofl_data::loader::{Dataset, Split};
use cofl_geom::bilinear::VectorSampler;
pub use cofl_metrics::Outcome;
use cofl_metrics::{
    DEFAULT_K, EpisodeMetrics, EpisodeRecord, OutcomeThresholds, Table, classify, classify_path,
    episode_metrics, mean,
};

use crate::checkpoint::Checkpoint;
use crate::eval_grounding::GroundingScore;
use crate::eval_regions::{RegionMasks, RegionScores, region_scores};
use crate::io::{OutputFiles, check_output};
use crate::methods::{
    Episode, Method, MethodContext, MethodOptions, MethodOutput, MethodSettings, build_method,
};
use crate::render::{FlowStyle, Overlay, render};

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalJob {
    /// Dataset directory.
    pub data: PathBuf,
    /// Split.
    pub split: Split,
    /// Checkpoint directory (needed by `cofl`).
    pub checkpoint: Option<PathBuf>,
    /// Method names, in table order.
    pub methods: Vec<String>,
    /// Grid and rollout settings shared by the methods.
    pub settings: MethodSettings,
    /// Each method's own options, by method name (`--method-opt NAME.KEY=VALUE`).
    pub method_options: BTreeMap<String, MethodOptions>,
    /// Evaluate at most this many episodes, evenly spaced over the split (all when `None`).
    pub limit: Option<usize>,
    /// Write the JSON summary here.
    pub json: Option<PathBuf>,
    /// Write one JSON line per (episode, method) here: id, instruction, metrics, outcome, end
    /// point and goal.
    pub episodes: Option<PathBuf>,
    /// Write `table.md` and `gallery.png` into this directory.
    pub out: Option<PathBuf>,
    /// Episodes (rows) in the gallery.
    pub gallery_rows: usize,
    /// The goal-input diagnostic: paint the true goal band into every view before any method
    /// sees it (`cofl_data::hint`), for models trained with `goal_hint = true`.
    pub goal_hint: bool,
}

/// Mean metrics of one method over all evaluated episodes.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MethodSummary {
    /// Mean FGE.
    pub fge: f64,
    /// Collision rate.
    pub cr: f64,
    /// Mean curvature.
    pub curv: f64,
    /// Mean PLR over the episodes where it is defined.
    pub plr: Option<f64>,
    /// Mean angular error (degrees), for methods with a field.
    pub ae: Option<f64>,
    /// Mean magnitude error, for methods with a field.
    pub me: Option<f64>,
    /// Mean latency per episode (ms).
    pub latency_ms: Option<f64>,
    /// Episodes.
    pub episodes: usize,
    /// Sampling seeds per episode (1 for a deterministic method): every mean is over episodes
    /// and seeds.
    pub seeds: usize,
    /// Fraction of episodes with FGE ≤ 0.1.
    pub success_01: f64,
    /// Median FGE.
    pub fge_median: f64,
    /// Mean AE inside obstacles (degrees), for methods with a field (see [`crate::eval_regions`]).
    pub ae_obstacle: Option<f64>,
    /// Mean AE in free space along the reference path.
    pub ae_path: Option<f64>,
    /// Mean AE in free space within 0.1 of the goal.
    pub ae_goal: Option<f64>,
    /// Mean distance from the goal to where the predicted field comes to rest.
    pub goal_loc: Option<f64>,
    /// Fraction of episodes per [`Outcome`] (`success`, `short`, `elsewhere`, `unsettled`):
    /// what limits FGE.
    pub outcomes: BTreeMap<String, f64>,
    /// For the methods that ask a VLM: failed episodes, episodes parsed after a retry, …
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vlm: Option<crate::vlm::ReplyCounts>,
    /// For the methods that predict the goal first: how well it matched the annotation's goal.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grounding: Option<crate::eval_grounding::GroundingSummary>,
}

/// The result of an evaluation.
#[derive(Debug, Clone)]
pub struct EvalReport {
    /// Table I layout.
    pub table: Table,
    /// Per-method means, in method order.
    pub summaries: Vec<(String, MethodSummary)>,
    /// The `--json` document.
    pub json: serde_json::Value,
    /// Every episode's record.
    pub records: Vec<EpisodeRecord>,
    /// Every record's [`Outcome`], aligned with `records`.
    pub outcomes: Vec<Outcome>,
    /// Where the gallery was written.
    pub gallery: Option<PathBuf>,
}

/// Means per method name (the JSON summary); `outcomes` and `regions` are aligned with
/// `records` (`regions` may be empty: no region scores).
pub fn summarize(
    records: &[EpisodeRecord],
    outcomes: &[Outcome],
    regions: &[Option<RegionScores>],
    name: &str,
) -> MethodSummary {
    let rs: Vec<&EpisodeRecord> = records.iter().filter(|r| r.method == name).collect();
    let reg: Vec<RegionScores> = records
        .iter()
        .zip(regions)
        .filter(|(r, _)| r.method == name)
        .filter_map(|(_, s)| *s)
        .collect();
    let mine: Vec<Outcome> = records
        .iter()
        .zip(outcomes)
        .filter(|(r, _)| r.method == name)
        .map(|(_, o)| *o)
        .collect();
    let outcome_shares = Outcome::ALL
        .iter()
        .map(|&o| {
            let n = mine.iter().filter(|&&m| m == o).count();
            (o.name().to_string(), n as f64 / mine.len().max(1) as f64)
        })
        .collect();
    let mut fges: Vec<f64> = rs.iter().map(|r| r.metrics.fge).collect();
    fges.sort_by(f64::total_cmp);
    MethodSummary {
        fge: mean(rs.iter().map(|r| r.metrics.fge)).unwrap_or(f64::NAN),
        cr: mean(rs.iter().map(|r| f64::from(r.metrics.cr))).unwrap_or(f64::NAN),
        curv: mean(rs.iter().map(|r| r.metrics.curv)).unwrap_or(f64::NAN),
        plr: mean(rs.iter().filter_map(|r| r.metrics.plr)),
        ae: mean(rs.iter().filter_map(|r| r.metrics.ae)),
        me: mean(rs.iter().filter_map(|r| r.metrics.me)),
        latency_ms: mean(rs.iter().filter_map(|r| r.latency_ms)),
        episodes: rs.len(),
        seeds: 1,
        success_01: mean(rs.iter().map(|r| f64::from(u8::from(r.metrics.fge <= 0.1))))
            .unwrap_or(f64::NAN),
        fge_median: fges.get(fges.len() / 2).copied().unwrap_or(f64::NAN),
        ae_obstacle: mean(reg.iter().filter_map(|s| s.ae_obstacle)),
        ae_path: mean(reg.iter().filter_map(|s| s.ae_path)),
        ae_goal: mean(reg.iter().filter_map(|s| s.ae_goal)),
        goal_loc: mean(reg.iter().filter_map(|s| s.goal_loc)),
        outcomes: outcome_shares,
        vlm: None,
        grounding: None,
    }
}

/// The methods evaluated without `--methods`: every registered one, those that need a
/// checkpoint only when there is one.
pub fn default_methods(has_checkpoint: bool) -> Vec<String> {
    crate::methods::REGISTRY
        .iter()
        .filter(|e| e.default && (!e.needs_checkpoint || has_checkpoint))
        .map(|e| e.name.to_string())
        .collect()
}

/// `cofl eval --methods`'s long help: the registry, one line per method.
pub fn methods_long_help() -> String {
    let mut text = String::from(
        "Methods, comma-separated (default: every registered method but the diagnostics; those \
         that need one only with --checkpoint). Registered:",
    );
    for e in crate::methods::REGISTRY {
        text.push_str(&format!("\n  {:<8} {}", e.name, e.help));
        if !e.default {
            text.push_str(" (not run by default)");
        }
        if !e.options.is_empty() {
            text.push_str(&format!(" [--method-opt {}.KEY: {}]", e.name, e.options));
        }
    }
    text
}

/// `--grid` must be at least 2.
pub fn check_grid(grid: usize) -> Result<()> {
    crate::limits::check_range("--grid", grid, 2, crate::limits::MAX_GRID)
}

impl MethodSummary {
    /// `ended: success 12%, short 30%, elsewhere 40%, unsettled 18%`: how a method's episodes
    /// ended.
    pub fn outcome_line(&self) -> String {
        let parts: Vec<String> = Outcome::ALL
            .iter()
            .map(|o| {
                let share = self.outcomes.get(o.name()).copied().unwrap_or(0.0);
                format!("{} {:.0}%", o.name(), 100.0 * share)
            })
            .collect();
        format!("ended: {}", parts.join(", "))
    }

    /// The lines `cofl eval` prints for method `name`: means, outcomes and (for methods with a
    /// field) AE by region.
    pub fn summary_lines(&self, name: &str) -> Vec<String> {
        let s = self;
        let mut lines = vec![
            format!(
                "{name}: {} episodes, FGE {:.4} (median {:.4}, {:.0}% within 0.1), CR {:.3}, AE {}, latency {} ms",
                s.episodes,
                s.fge,
                s.fge_median,
                100.0 * s.success_01,
                s.cr,
                s.ae.map_or("--".into(), |v| format!("{v:.2}°")),
                s.latency_ms.map_or("--".into(), |v| format!("{v:.2}"))
            ),
            format!("  {}", s.outcome_line()),
        ];
        if let Some(c) = &s.vlm {
            lines.push(format!("  {}", c.line()));
        }
        if s.ae.is_some() {
            let deg = |v: Option<f64>| v.map_or("--".into(), |v| format!("{v:.1}°"));
            lines.push(format!(
                "  AE by region: obstacles {}, along the path {}, near the goal {}; goal localisation {}",
                deg(s.ae_obstacle),
                deg(s.ae_path),
                deg(s.ae_goal),
                s.goal_loc.map_or("--".into(), |v| format!("{v:.3}"))
            ));
        }
        if let Some(g) = &s.grounding {
            lines.push(format!("  {}", g.line()));
        }
        lines
    }
}

impl EvalReport {
    /// What `cofl eval` prints after running `job`: the Markdown table, each method's summary
    /// lines, and the files written (newline-terminated lines).
    pub fn summary_text(&self, job: &EvalJob) -> String {
        let mut text = self.table.to_markdown();
        let mut line = |l: String| {
            text.push_str(&l);
            text.push('\n');
        };
        for (name, s) in &self.summaries {
            s.summary_lines(name).into_iter().for_each(&mut line);
        }
        for p in job.json.iter().chain(&job.episodes) {
            line(format!("wrote {}", p.display()));
        }
        if let Some(p) = &self.gallery {
            line(format!(
                "wrote {} (rows: episodes; columns: ground truth, then {})",
                p.display(),
                job.methods.join(", ")
            ));
        }
        text
    }
}

/// Indices of `limit` episodes spread evenly over `n` (all when `limit ≥ n`).
pub(crate) fn spread(n: usize, limit: Option<usize>) -> Vec<usize> {
    match limit {
        Some(k) if k < n => (0..k).map(|i| i * n / k).collect(),
        _ => (0..n).collect(),
    }
}

/// Run the evaluation. `progress` draws a progress bar.
pub fn run_eval(job: &EvalJob, progress: bool) -> Result<EvalReport> {
    run_eval_with(job, &crate::vlm::VlmOptions::default(), progress)
}

/// [`run_eval`] with the `--vlm-*` flags of the `vlm` methods.
pub fn run_eval_with(
    job: &EvalJob,
    vlm: &crate::vlm::VlmOptions,
    progress: bool,
) -> Result<EvalReport> {
    if job.methods.is_empty() {
        bail!("no methods to evaluate");
    }
    if job.limit == Some(0) {
        bail!("--limit 0: expected at least one episode");
    }
    check_grid(job.settings.grid)?;
    // Output paths fail before the evaluation runs, not after; nothing is written until every
    // output is ready (see the end).
    if let Some(p) = &job.json {
        check_output("--json", p, false)?;
    }
    if let Some(p) = &job.episodes {
        check_output("--episodes", p, false)?;
    }
    if let Some(dir) = &job.out {
        check_output("--out", dir, true)?;
    }
    let ds = Dataset::open(&job.data)?;
    let checkpoint = job
        .checkpoint
        .as_deref()
        .map(Checkpoint::open)
        .transpose()?;
    for name in job.method_options.keys() {
        anyhow::ensure!(
            job.methods.contains(name),
            "--method-opt {name}.*: method {name} is not among --methods"
        );
    }
    let no_options = MethodOptions::new();
    let mut methods: Vec<Box<dyn Method + '_>> = job
        .methods
        .iter()
        .map(|m| {
            let ctx = MethodContext {
                checkpoint: checkpoint.as_ref(),
                settings: job.settings,
                labels: ds.labels(),
                options: job.method_options.get(m).unwrap_or(&no_options),
                vlm,
            };
            build_method(m, &ctx)
        })
        .collect::<Result<_>>()?;
    // The hint's format is the one the checkpoint was trained with.
    let hint_cells = checkpoint
        .as_ref()
        .and_then(|c| c.tiny_config())
        .map_or(0, |c| c.goal_hint_cells);
    let recs = ds.split(job.split);
    if recs.is_empty() {
        bail!("{}: the {:?} split is empty", job.data.display(), job.split);
    }
    let chosen = spread(recs.len(), job.limit);
    let gallery_at: Vec<usize> = spread(chosen.len(), Some(job.gallery_rows.max(1)));
    let dataset_name = format!("Synthetic ({})", split_name(job.split));
    let pb = indicatif::ProgressBar::new(chosen.len() as u64);
    if !progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let g = job.settings.grid;
    let mut records = Vec::new();
    let mut outcomes = Vec::new();
    let mut regions: Vec<Option<RegionScores>> = Vec::new();
    let mut groundings: Vec<Option<GroundingScore>> = Vec::new();
    let mut lines = String::new();
    let mut gallery_rows: Vec<Vec<RgbImage>> = Vec::new();
    for (k, &i) in chosen.iter().enumerate() {
        let rec = recs[i];
        let mut ep = Episode::from_record(&ds, rec)?;
        if job.goal_hint {
            if hint_cells > 0 {
                let cells = cofl_data::hint::goal_cells(&ep.annotation.goal.sources, hint_cells);
                cofl_data::hint::paint_cell_hint(&mut ep.image, &cells, hint_cells);
            } else {
                cofl_data::hint::paint_goal_hint(
                    &mut ep.image,
                    &ep.annotation.goal.sources,
                    &ep.annotation.free,
                );
            }
        }
        let reference_grid = ep.reference_grid(g)?;
        let masks = RegionMasks::new(&ep, g);
        let goal = ep.reference.last().copied().unwrap_or(ep.start);
        let mut outputs: Vec<MethodOutput> = Vec::with_capacity(methods.len());
        for m in methods.iter_mut() {
            let mut first = None;
            for seed in 0..m.sampling_seeds().max(1) {
                let out = m
                    .run_seeded(&ep, seed)
                    .with_context(|| format!("{}: method {}", rec.id, m.name()))?;
                let fields = out
                    .field
                    .as_ref()
                    .map(|f| (f.view(), reference_grid.view()));
                let metrics = episode_metrics(
                    &out.trajectory,
                    &ep.reference,
                    ep.obstacles.view(),
                    fields,
                    DEFAULT_K,
                )
                .with_context(|| format!("{}: scoring {}", rec.id, m.name()))?;
                let sort = if m.is_rollout() {
                    classify
                } else {
                    classify_path
                };
                let outcome = sort(
                    &out.trajectory,
                    &ep.reference,
                    &OutcomeThresholds::default(),
                )
                .with_context(|| format!("{}: classifying {}", rec.id, m.name()))?;
                let region = out
                    .field
                    .as_ref()
                    .map(|f| region_scores(f, &reference_grid, &masks, goal))
                    .transpose()
                    .with_context(|| format!("{}: region scores of {}", rec.id, m.name()))?;
                let grounding = m
                    .predicted_goal()
                    .map(|g| crate::eval_grounding::score(g, &ep.annotation.goal));
                if job.episodes.is_some() {
                    let line = json!({
                        "id": rec.id,
                        "section": ep.section,
                        "instruction": ep.instruction,
                        "method": m.name(),
                        "metrics": metrics,
                        "outcome": outcome,
                        "start": ep.start,
                        "end": out.trajectory.last(),
                        "goal": ep.reference.last(),
                        "latency_ms": out.latency_ms,
                        "regions": region,
                        "seed": seed,
                        "grounding": grounding,
                        "category": rec.target.category,
                        "target_mask": m.predicted_goal().and_then(|g| {
                            crate::eval_grounding::score_target(
                                g,
                                &ep.semantic,
                                &ds.labels().indices_named(&rec.target.category),
                            )
                        }),
                        "top_label": m.predicted_goal().and_then(|g| {
                            let v = crate::eval_grounding::cell_label(
                                &ep.semantic,
                                g.side,
                                grounding.map_or(0, |s| s.top_cell),
                            )?;
                            ds.labels().get(u32::from(v)).map(|e| e.name.clone())
                        }),
                    });
                    lines.push_str(&serde_json::to_string(&line)?);
                    lines.push('\n');
                }
                outcomes.push(outcome);
                regions.push(region);
                groundings.push(grounding);
                records.push(EpisodeRecord {
                    dataset: dataset_name.clone(),
                    section: ep.section.clone(),
                    method: m.name().to_string(),
                    metrics,
                    latency_ms: Some(out.latency_ms),
                });
                first.get_or_insert(out);
            }
            // The gallery shows the first seed's trajectory.
            if let Some(out) = first {
                outputs.push(out);
            }
        }
        if job.out.is_some() && gallery_at.contains(&k) {
            gallery_rows.push(gallery_row(&ep, &outputs)?);
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    // Table rows use display names.
    let display: BTreeMap<String, String> = methods
        .iter()
        .map(|m| (m.name().to_string(), m.display_name().to_string()))
        .collect();
    let shown: Vec<EpisodeRecord> = records
        .iter()
        .map(|r| EpisodeRecord {
            method: display[&r.method].clone(),
            ..r.clone()
        })
        .collect();
    let head_params: BTreeMap<String, f64> = methods
        .iter()
        .filter_map(|m| {
            m.head_params()
                .map(|p| (m.display_name().to_string(), p as f64 / 1e6))
        })
        .collect();
    let table = Table::from_records(&shown, &head_params);
    let summaries: Vec<(String, MethodSummary)> = methods
        .iter()
        .map(|m| {
            let mut s = summarize(&records, &outcomes, &regions, m.name());
            s.seeds = m.sampling_seeds().max(1);
            s.episodes /= s.seeds;
            s.vlm = m.reply_counts();
            let scored: Vec<(GroundingScore, EpisodeMetrics)> = records
                .iter()
                .zip(&groundings)
                .filter(|(r, _)| r.method == m.name())
                .filter_map(|(r, g)| g.map(|g| (g, r.metrics)))
                .collect();
            s.grounding = crate::eval_grounding::summarize(&scored);
            (m.name().to_string(), s)
        })
        .collect();
    let mut methods_json = serde_json::Map::new();
    for (name, s) in &summaries {
        methods_json.insert(name.clone(), serde_json::to_value(s)?);
    }
    let doc = json!({
        "dataset": job.data.display().to_string(),
        "split": split_name(job.split),
        "checkpoint": job.checkpoint.as_ref().map(|p| p.display().to_string()),
        "grid": g,
        "steps": job.settings.rollout.steps,
        "methods": methods_json,
        "head_params": methods.iter().map(|m| (m.name().to_string(), m.head_params())).collect::<BTreeMap<_, _>>(),
        "table": serde_json::from_str::<serde_json::Value>(&table.to_json()?)?,
    });
    // Every output staged first, then all moved into place together.
    let mut files = OutputFiles::new();
    if let Some(p) = &job.json {
        files.add(p, serde_json::to_string_pretty(&doc)?.as_bytes())?;
    }
    if let Some(p) = &job.episodes {
        files.add(p, lines.as_bytes())?;
    }
    let mut gallery = None;
    if let Some(dir) = &job.out {
        files.add(&dir.join("table.md"), table.to_markdown().as_bytes())?;
        if !gallery_rows.is_empty() {
            let p = dir.join("gallery.png");
            files.add_png(&p, &compose(&gallery_rows, 4))?;
            gallery = Some(p);
        }
    }
    files.commit()?;
    Ok(EvalReport {
        table,
        summaries,
        json: doc,
        records,
        outcomes,
        gallery,
    })
}

/// `val`, `train` or `all`.
pub fn split_name(s: Split) -> &'static str {
    match s {
        Split::Train => "train",
        Split::Val => "val",
        Split::All => "all",
    }
}

/// Side of a gallery tile.
pub const TILE: u32 = 224;

/// The flow of a `[g, g, 2]` node grid at every pixel of an `h × w` raster.
pub fn upsample_grid(grid: &Array3<f32>, h: usize, w: usize) -> Result<Array3<f32>> {
    let s = VectorSampler::new(grid.view())?;
    Ok(Array3::from_shape_fn((h, w, 2), |(r, c, k)| {
        // Node (i, j) sits at ((j)/g, (i)/g); the sampler reads the raster with the same rule.
        s.sample_f64([(c as f64 + 0.5) / w as f64, (r as f64 + 0.5) / h as f64])[k] as f32
    }))
}

fn to_f32(t: &[[f64; 2]]) -> Vec<[f32; 2]> {
    t.iter().map(|p| [p[0] as f32, p[1] as f32]).collect()
}

/// One gallery row: ground truth (its field and τ*), then each method's trajectory (orange)
/// beside τ* (white), with the method's field when it has one.
pub fn gallery_row(ep: &Episode, outputs: &[MethodOutput]) -> Result<Vec<RgbImage>> {
    let (h, w) = ep.obstacles.dim();
    let bg = if ep.image.width() as usize == w && ep.image.height() as usize == h {
        ep.image.clone()
    } else {
        image::imageops::resize(
            &ep.image,
            w as u32,
            h as u32,
            image::imageops::FilterType::Triangle,
        )
    };
    let reference = to_f32(&ep.reference);
    let tile = |flow: Option<Array3<f32>>, trajs: Vec<Vec<[f32; 2]>>| {
        let img = render(
            &bg,
            &Overlay {
                flow,
                trajectories: trajs,
                style: FlowStyle::Arrows,
                scale: 1,
                step: (w.max(h) / 14).max(4),
                ..Overlay::default()
            },
        );
        image::imageops::resize(&img, TILE, TILE, image::imageops::FilterType::Triangle)
    };
    let mut row = vec![tile(
        Some(ep.annotation.flow.clone()),
        vec![reference.clone()],
    )];
    for out in outputs {
        let flow = out
            .field
            .as_ref()
            .map(|f| upsample_grid(f, h, w))
            .transpose()?;
        row.push(tile(flow, vec![reference.clone(), to_f32(&out.trajectory)]));
    }
    Ok(row)
}

/// Tiles in rows, `gap` white pixels apart.
pub fn compose(rows: &[Vec<RgbImage>], gap: u32) -> RgbImage {
    let cols = rows.iter().map(Vec::len).max().unwrap_or(0) as u32;
    let (tw, th) = rows
        .first()
        .and_then(|r| r.first())
        .map_or((TILE, TILE), |t| (t.width(), t.height()));
    let mut out = RgbImage::from_pixel(
        cols * (tw + gap) + gap,
        rows.len() as u32 * (th + gap) + gap,
        image::Rgb([255, 255, 255]),
    );
    for (r, row) in rows.iter().enumerate() {
        for (c, t) in row.iter().enumerate() {
            image::imageops::replace(
                &mut out,
                t,
                i64::from(gap + c as u32 * (tw + gap)),
                i64::from(gap + r as u32 * (th + gap)),
            );
        }
    }
    out
}

/// Check that `path` can take an output file (its parent exists or can be made).
pub fn check_output_parent(path: &Path) -> Result<()> {
    if let Some(p) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(p).with_context(|| format!("{}: cannot create", p.display()))?;
    }
    Ok(())
}
