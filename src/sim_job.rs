//! `cofl sim`: the closed-loop simulator of the paper's real-robot protocol ([`crate::sim`]) on
//! a scene file or a synthesised scene, for any methods of the registry; writes `results.json`
//! (per method: per case and aggregated `on_target`, `cr`, `pn`, `clr`, `tts`, `pl`,
//! `latency_ms`, `null` where a metric has no trial), `table.md` in the paper's layout,
//! `trials.jsonl` (one record per trial) and, with `--render`, one PNG strip per trial.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;

use cofl_annotate::{AnnotateParams, LabelMap, vocabulary_for};
use cofl_data::scene::{RoomType, Scene};
use cofl_data::scene_gen::{SceneConfig, generate_scene};

use crate::checkpoint::Checkpoint;
use crate::io::{StagedDir, write_png};
use crate::limits::{MAX_SCENE_BYTES, MAX_SIM_TRIALS, MAX_VIEW_SIZE, check_range};
use crate::methods::{MethodContext, MethodOptions, MethodSettings, build_method};
use crate::sim::SimSettings;
use crate::sim::adversary::AdversarySettings;
use crate::sim::metrics::{Summary, TrialRecord, summarize};
use crate::sim::protocol::{Protocol, ProtocolSetup, build_cases};
use crate::sim::render::trial_strip;
use crate::sim::trial::run_trial;
use crate::vlm::VlmOptions;

/// Where the scene comes from.
#[derive(Debug, Clone)]
pub enum SceneSource {
    /// A scene JSON (`scene.json` of a synthesised dataset).
    File(PathBuf),
    /// Scene 0 of the procedural generator with this seed.
    Synth(u64),
}

/// What to run.
#[derive(Debug, Clone)]
pub struct SimJob {
    /// Checkpoint for the methods that need one.
    pub checkpoint: Option<PathBuf>,
    /// The scene.
    pub scene: SceneSource,
    /// The room (default: the room with the most targetable categories).
    pub room: Option<usize>,
    /// E1 or E2.
    pub protocol: Protocol,
    /// Trials per case.
    pub trials: usize,
    /// Only these cases (`C1`…`C8`), when given.
    pub cases: Option<Vec<String>>,
    /// Methods, by registry name.
    pub methods: Vec<String>,
    /// `--method-opt` options per method.
    pub method_options: BTreeMap<String, MethodOptions>,
    /// Shared method settings (query grid, rollout).
    pub method_settings: MethodSettings,
    /// The closed loop.
    pub settings: SimSettings,
    /// View side, pixels.
    pub size: u32,
    /// Seed of renders, starts, instructions.
    pub seed: u64,
    /// Output directory.
    pub out: PathBuf,
    /// Write a PNG strip per trial.
    pub render: bool,
    /// Progress bar.
    pub progress: bool,
}

/// One method's results.
#[derive(Debug, Clone, Serialize)]
pub struct MethodResults {
    /// Per case.
    pub cases: BTreeMap<String, CaseResult>,
    /// All trials pooled.
    pub avg: Summary,
}

/// One case's results.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    /// The case's label.
    pub label: String,
    /// Its metrics.
    #[serde(flatten)]
    pub summary: Summary,
}

/// What `cofl sim` wrote.
#[derive(Debug, Clone, Serialize)]
pub struct SimReport {
    /// `e1` or `e2`.
    pub protocol: Protocol,
    /// Scene id and room.
    pub scene: String,
    /// The room.
    pub room: usize,
    /// Per method.
    pub methods: BTreeMap<String, MethodResults>,
    /// Settings used.
    pub settings: SimSettings,
    /// Trials per case.
    pub trials_per_case: usize,
    /// The methods' query grid side.
    pub grid: usize,
    /// Euler steps of a rollout.
    pub steps: usize,
    /// Seed of renders, starts and instructions.
    pub seed: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Method order as given.
    #[serde(skip)]
    pub order: Vec<String>,
    /// The markdown table.
    #[serde(skip)]
    pub table: String,
}

fn read_scene(src: &SceneSource) -> Result<Scene> {
    match src {
        SceneSource::Synth(seed) => Ok(generate_scene(&SceneConfig::default(), *seed, 0)),
        SceneSource::File(p) => {
            let meta = std::fs::metadata(p)
                .with_context(|| format!("{}: cannot read (--scene)", p.display()))?;
            if meta.len() > MAX_SCENE_BYTES as u64 {
                bail!(
                    "{}: {} bytes, more than the {MAX_SCENE_BYTES} a scene may hold (--scene)",
                    p.display(),
                    meta.len()
                );
            }
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("{}: cannot read (--scene)", p.display()))?;
            let scene: Scene = serde_json::from_str(&text)
                .with_context(|| format!("{}: not a scene JSON (--scene)", p.display()))?;
            cofl_data::render::check_scene_extent(
                &format!("{} (--scene): ", p.display()),
                scene.width_m,
                scene.height_m,
                cofl_data::render::HeightFieldConfig::default().px_per_m,
            )
            .map_err(anyhow::Error::msg)?;
            if scene.rooms.is_empty() {
                bail!("{}: the scene has no room (--scene)", p.display());
            }
            Ok(scene)
        }
    }
}

/// The rooms of `scene`, best first for the protocols: most distinct targetable categories,
/// then largest; corridors last.
pub fn rank_rooms(scene: &Scene, labels: &LabelMap) -> Result<Vec<usize>> {
    let vocab = vocabulary_for(labels)?;
    let mut score: Vec<(usize, usize, f64, bool)> = scene
        .rooms
        .iter()
        .map(|r| {
            let mut cats: Vec<&str> = scene
                .objects
                .iter()
                .filter(|o| o.room == r.index && vocab.contains(&o.category))
                .filter(|o| labels.get(u32::from(o.label)).is_some_and(|e| e.targetable))
                .map(|o| o.category.as_str())
                .collect();
            cats.sort_unstable();
            cats.dedup();
            let b = r.bounds;
            (
                r.index,
                cats.len(),
                (b[2] - b[0]) * (b[3] - b[1]),
                r.kind == RoomType::Corridor,
            )
        })
        .collect();
    score.sort_by(|a, b| a.3.cmp(&b.3).then(b.1.cmp(&a.1)).then(b.2.total_cmp(&a.2)));
    Ok(score.into_iter().map(|s| s.0).collect())
}

fn fmt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "--".to_string(), |x| format!("{x:.digits$}"))
}

/// The table in the paper's layout (one block per method).
pub fn table_markdown(report: &SimReport, labels: &BTreeMap<String, String>) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "Closed-loop simulation, {} (scene {}, room {}; {} trial(s) per case)\n",
        report.protocol.label(),
        report.scene,
        report.room,
        report.trials_per_case
    );
    let _ = writeln!(
        t,
        "| Method | Setting | Case | On-Target↑ | CR↓ | PN (m) | CLR (m) | TTS (s) | PL (m) | Lat. (ms) |"
    );
    let _ = writeln!(t, "|---|---|---|---|---|---|---|---|---|---|");
    let row = |t: &mut String, m: &str, case: &str, s: &Summary, bold: bool| {
        let b = |x: String| if bold { format!("**{x}**") } else { x };
        let _ = writeln!(
            t,
            "| {m} | {} | {case} | {} | {} | {} | {} | {} | {} | {} |",
            report.protocol.label(),
            b(fmt(s.on_target, 2)),
            b(fmt(s.cr, 2)),
            b(fmt(s.pn, 2)),
            b(fmt(s.clr, 2)),
            b(fmt(s.tts, 2)),
            b(fmt(s.pl, 2)),
            b(fmt(s.latency_ms, 2)),
        );
    };
    for m in &report.order {
        let Some(r) = report.methods.get(m) else {
            continue;
        };
        for (id, c) in &r.cases {
            let label = labels.get(id).cloned().unwrap_or_default();
            row(&mut t, m, &format!("{id}: {label}"), &c.summary, false);
        }
        row(&mut t, m, "**Avg**", &r.avg, true);
    }
    t
}

/// Run the job.
pub fn run_sim(job: &SimJob) -> Result<SimReport> {
    check_range("--trials", job.trials, 1, MAX_SIM_TRIALS)?;
    check_range("--size", job.size as usize, 32, MAX_VIEW_SIZE)?;
    if !(job.settings.replan_hz > 0.0 && job.settings.replan_hz <= job.settings.control_hz) {
        bail!(
            "--replan-hz {}: must be in (0, {}]",
            job.settings.replan_hz,
            job.settings.control_hz
        );
    }
    if job.methods.is_empty() {
        bail!("--methods: no method given");
    }
    if job.out.exists() && !job.out.is_dir() {
        bail!(
            "{}: exists and is not a directory (--out)",
            job.out.display()
        );
    }
    let t_start = Instant::now();
    let labels = LabelMap::mpcat40();
    let checkpoint = job
        .checkpoint
        .as_deref()
        .map(Checkpoint::open)
        .transpose()?;
    let vlm = VlmOptions::default();
    let empty = MethodOptions::new();
    let mut methods = Vec::new();
    for name in &job.methods {
        let options = job.method_options.get(name).unwrap_or(&empty);
        let ctx = MethodContext {
            checkpoint: checkpoint.as_ref(),
            settings: job.method_settings,
            labels: &labels,
            options,
            vlm: &vlm,
        };
        methods.push(build_method(name, &ctx).with_context(|| format!("--methods {name}"))?);
    }
    let scene = read_scene(&job.scene)?;
    let rooms = match job.room {
        Some(r) if r < scene.rooms.len() => vec![r],
        Some(r) => bail!("--room {r}: the scene has {} rooms", scene.rooms.len()),
        None => rank_rooms(&scene, &labels)?,
    };
    let params = AnnotateParams::default();
    let mut built = None;
    let mut last_err = None;
    for room in rooms {
        let setup = ProtocolSetup {
            scene: &scene,
            room,
            size: job.size,
            seed: job.seed,
            trials: job.trials,
            labels: &labels,
            annotate: &params,
            adversary: AdversarySettings::default(),
        };
        match build_cases(job.protocol, &setup) {
            Ok(c) => {
                built = Some((room, c));
                break;
            }
            Err(e) => last_err = Some(e),
        }
    }
    let Some((room, mut cases)) = built else {
        return Err(last_err.unwrap_or_else(|| anyhow::anyhow!("no room")));
    };
    if let Some(keep) = &job.cases {
        let keep: Vec<String> = keep.iter().map(|c| c.to_ascii_uppercase()).collect();
        for k in &keep {
            if !cases.iter().any(|c| &c.id == k) {
                bail!(
                    "--cases {k}: not a case of {} here (cases: {})",
                    job.protocol.label(),
                    cases
                        .iter()
                        .map(|c| c.id.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
        }
        cases.retain(|c| keep.contains(&c.id));
    }
    let staged = StagedDir::new(&job.out)?;
    let total: usize = cases.iter().map(|c| c.trials.len()).sum::<usize>() * methods.len();
    let pb = indicatif::ProgressBar::new(total as u64);
    if !job.progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut records: Vec<TrialRecord> = Vec::new();
    let mut jsonl = String::new();
    let dt = 1.0 / job.settings.control_hz;
    for method in methods.iter_mut() {
        for case in &cases {
            for spec in &case.trials {
                let out = run_trial(
                    method.as_mut(),
                    case,
                    spec,
                    &labels,
                    &params,
                    &job.settings,
                    job.render,
                )?;
                if job.render {
                    if let Some(img) = trial_strip(&case.world, &case.target.polygon, &out, dt) {
                        let name =
                            format!("strip_{}_{}_{}.png", method.name(), case.id, spec.index);
                        write_png(&staged.path(&name), &img)?;
                    }
                }
                jsonl.push_str(&serde_json::to_string(&out.record)?);
                jsonl.push('\n');
                records.push(out.record);
                pb.inc(1);
            }
        }
    }
    pb.finish_and_clear();
    let mut by_method = BTreeMap::new();
    let order: Vec<String> = methods.iter().map(|m| m.name().to_string()).collect();
    for m in &order {
        let mine: Vec<&TrialRecord> = records.iter().filter(|r| &r.method == m).collect();
        let mut per_case = BTreeMap::new();
        for c in &cases {
            let rs: Vec<&TrialRecord> = mine.iter().copied().filter(|r| r.case == c.id).collect();
            per_case.insert(
                c.id.clone(),
                CaseResult {
                    label: c.label.clone(),
                    summary: summarize(&rs),
                },
            );
        }
        by_method.insert(
            m.clone(),
            MethodResults {
                cases: per_case,
                avg: summarize(&mine),
            },
        );
    }
    let labels_by_case: BTreeMap<String, String> = cases
        .iter()
        .map(|c| (c.id.clone(), c.label.clone()))
        .collect();
    let mut report = SimReport {
        protocol: job.protocol,
        scene: scene.id.clone(),
        room,
        methods: by_method,
        settings: job.settings,
        trials_per_case: job.trials,
        grid: job.method_settings.grid,
        steps: job.method_settings.rollout.steps,
        seed: job.seed,
        seconds: t_start.elapsed().as_secs_f64(),
        order,
        table: String::new(),
    };
    report.table = table_markdown(&report, &labels_by_case);
    staged.write_text("results.json", &serde_json::to_string_pretty(&report)?)?;
    staged.write_text("table.md", &report.table)?;
    staged.write_text("trials.jsonl", &jsonl)?;
    staged.commit()?;
    Ok(report)
}
