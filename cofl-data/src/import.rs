//! Import external semantic BEV renders (e.g. Matterport3D / ScanNet renders a user has) as a
//! dataset.
//!
//! Layout of the input directory:
//!
//! ```text
//! labels.tsv            label table (index, name, role, [targetable]) — cofl annotate's format
//! rgb/<name>.png        RGB views
//! semantic/<name>.png   semantic maps (8/16-bit grayscale, label indices), same names and sizes
//! instructions.jsonl    optional: {"image": "<name>", "instruction": "...", "start": [x, y]}
//! ```
//!
//! `<name>` is `<scene>_<view>`: the scene id is everything before the last `_` (the whole name
//! when there is none), so splits stay scene-wise. Views without instructions get synthesised
//! ones, as `cofl data synth` does. A view whose files are missing, unreadable, of different sizes
//! or with labels absent from the table is reported and skipped — or stops the import in strict
//! mode.

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

use rand::SeedableRng;
use serde::Deserialize;

use cofl_annotate::{LabelMap, annotate, target_from_instruction, vocabulary_for};

use crate::dataset::{Manifest, SampleRecord, SplitRule, atomic_write, finalize};
use crate::error::{Result, format_err, io_err};
use crate::loader::read_semantic;
use crate::samples::{SampleConfig, samples_for_view};

/// One line of `instructions.jsonl` (unknown keys are refused, naming the file and line).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct InstructionLine {
    image: String,
    instruction: String,
    #[serde(default)]
    start: Option<[f64; 2]>,
    /// Its 1-based line number in `instructions.jsonl` (for messages).
    #[serde(skip)]
    line: usize,
}

/// What the import did.
#[derive(Debug, Clone)]
pub struct ImportReport {
    /// The manifest written.
    pub manifest: Manifest,
    /// Views skipped, with the reason (path: problem).
    pub skipped: Vec<String>,
}

fn scene_of(name: &str) -> &str {
    name.rsplit_once('_').map_or(name, |(s, _)| s)
}

/// Import `layout` into the dataset directory `out`. `strict` turns the first bad view into an
/// error; `seed` drives the synthesised instructions, starts and the split.
pub fn import(
    layout: &Path,
    out: &Path,
    cfg: &SampleConfig,
    seed: u64,
    val_fraction: f64,
    strict: bool,
) -> Result<ImportReport> {
    let staged = crate::outdir::StagedOut::begin(out, "data import")?;
    let labels = LabelMap::from_tsv_path(&layout.join("labels.tsv"))?;
    let vocab = vocabulary_for(&labels)?;
    let rgb_dir = layout.join("rgb");
    let mut names: Vec<String> = fs::read_dir(&rgb_dir)
        .map_err(|e| io_err(&rgb_dir, e))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter_map(|n| n.strip_suffix(".png").map(str::to_string))
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(format_err(&rgb_dir, "no .png views"));
    }
    let mut instructions: BTreeMap<String, Vec<InstructionLine>> = BTreeMap::new();
    let ipath = layout.join("instructions.jsonl");
    if ipath.exists() {
        let text = fs::read_to_string(&ipath).map_err(|e| io_err(&ipath, e))?;
        for (i, line) in text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            let mut l: InstructionLine = serde_json::from_str(line)
                .map_err(|e| format_err(&ipath, format!("line {}: {e}", i + 1)))?;
            l.line = i + 1;
            instructions
                .entry(l.image.trim_end_matches(".png").to_string())
                .or_default()
                .push(l);
        }
    }
    let mut skipped = Vec::new();
    let mut per_scene: BTreeMap<String, Vec<SampleRecord>> = BTreeMap::new();
    for (vi, name) in names.iter().enumerate() {
        let scene = scene_of(name).to_string();
        let result = import_view(
            layout,
            staged.path(),
            name,
            &scene,
            &labels,
            &vocab,
            cfg,
            instructions.get(name),
            seed ^ vi as u64,
        );
        match result {
            Ok(records) => per_scene.entry(scene).or_default().extend(records),
            Err(e) if !strict => skipped.push(e.to_string()),
            Err(e) => return Err(e),
        }
    }
    if per_scene.is_empty() {
        return Err(format_err(
            layout,
            format!(
                "no view could be imported ({} skipped; the first: {})",
                skipped.len(),
                skipped.first().map_or("-", String::as_str)
            ),
        ));
    }
    for (scene, records) in &per_scene {
        let dir = staged.path().join("scenes").join(scene);
        let mut text = String::new();
        for r in records {
            text.push_str(&serde_json::to_string(r).map_err(|e| io_err(&dir, e))?);
            text.push('\n');
        }
        atomic_write(&dir.join("samples.jsonl"), text.as_bytes())?;
    }
    let manifest = finalize(
        staged.path(),
        None,
        &labels,
        SplitRule { seed, val_fraction },
        None,
        None,
    )?;
    staged.commit()?;
    Ok(ImportReport { manifest, skipped })
}

#[allow(clippy::too_many_arguments)]
fn import_view(
    layout: &Path,
    out: &Path,
    name: &str,
    scene: &str,
    labels: &LabelMap,
    vocab: &cofl_annotate::Vocabulary,
    cfg: &SampleConfig,
    lines: Option<&Vec<InstructionLine>>,
    seed: u64,
) -> Result<Vec<SampleRecord>> {
    let rgb_path = layout.join("rgb").join(format!("{name}.png"));
    let sem_path = layout.join("semantic").join(format!("{name}.png"));
    let rgb = image::open(&rgb_path)
        .map_err(|e| io_err(&rgb_path, e))?
        .to_rgb8();
    if !sem_path.exists() {
        return Err(format_err(&sem_path, "missing semantic map for this view"));
    }
    let semantic = read_semantic(&sem_path)?;
    let (h, w) = semantic.dim();
    if (rgb.height() as usize, rgb.width() as usize) != (h, w) {
        return Err(format_err(
            &sem_path,
            format!(
                "is {w}x{h} but {} is {}x{}",
                rgb_path.display(),
                rgb.width(),
                rgb.height()
            ),
        ));
    }
    labels
        .check_map(&semantic.view())
        .map_err(|e| format_err(&sem_path, e.to_string()))?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut samples = Vec::new();
    match lines {
        Some(lines) => {
            let ipath = layout.join("instructions.jsonl");
            for l in lines {
                let at = |e: &dyn std::fmt::Display| {
                    format_err(
                        &ipath,
                        format!("line {} ({}): {e}", l.line, sem_path.display()),
                    )
                };
                let (target, meaning) =
                    target_from_instruction(&semantic.view(), labels, &l.instruction)
                        .map_err(|e| at(&format!("instruction {:?}: {e}", l.instruction)))?;
                let ann = annotate(&semantic.view(), labels, &target, &cfg.annotate)
                    .map_err(|e| at(&e))?;
                let traj = match l.start {
                    Some(s) => ann
                        .trajectory_from(s, cfg.annotate.points)
                        .map_err(|e| at(&e))?,
                    None => ann.sample_trajectory(&mut rng)?,
                };
                let start = [
                    traj.start_cell.1 as f64 / w as f64,
                    traj.start_cell.0 as f64 / h as f64,
                ];
                samples.push((l.instruction.clone(), meaning, target, start, traj.points));
            }
        }
        None => {
            for (s, _) in samples_for_view(&semantic.view(), labels, vocab, cfg, &mut rng)? {
                samples.push((s.instruction, s.meaning, s.target, s.start, s.trajectory));
            }
        }
    }
    let views = out.join("scenes").join(scene).join("views");
    fs::create_dir_all(&views).map_err(|e| io_err(&views, e))?;
    copy_atomic(&rgb_path, &views.join(format!("{name}.png")))?;
    copy_atomic(&sem_path, &views.join(format!("{name}_sem.png")))?;
    let rel = |suffix: &str| format!("scenes/{scene}/views/{name}{suffix}");
    Ok(samples
        .into_iter()
        .enumerate()
        .map(
            |(k, (instruction, meaning, target, start, trajectory))| SampleRecord {
                id: format!("{scene}/{name}/{k}"),
                scene: scene.to_string(),
                region: 0,
                view: name.to_string(),
                kind: "imported".into(),
                image: rel(".png"),
                semantic: rel("_sem.png"),
                calibration: None,
                size: [h, w],
                px_per_m: None,
                instruction,
                meaning,
                target,
                start,
                trajectory,
                field: None,
            },
        )
        .collect())
}

fn copy_atomic(src: &Path, dst: &Path) -> Result<()> {
    let bytes = fs::read(src).map_err(|e| io_err(src, e))?;
    atomic_write(dst, &bytes)
}
