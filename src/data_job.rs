//! The `cofl data …` jobs: synthesis with a progress bar, merging, statistics, import and preview
//! contact sheets.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use image::RgbImage;
use indicatif::{ProgressBar, ProgressStyle};

use cofl_annotate::annotate;
use cofl_data::dataset::{Manifest, Shard, SynthConfig, merge, read_manifest, synth};
use cofl_data::import::{ImportReport, import};
use cofl_data::loader::Dataset;
use cofl_data::samples::SampleConfig;

use crate::io::{read_toml_or_default, write_png};
use crate::render::{FlowStyle, Overlay, colorize_semantic, free_background, render};

/// What a synthesis run reports.
#[derive(Debug, Clone)]
pub struct SynthReport {
    /// The manifest written.
    pub manifest: Manifest,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Bytes on disk of the dataset directory.
    pub bytes: u64,
}

fn progress_bar(total: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(total as u64);
    if let Ok(style) = ProgressStyle::with_template(&format!(
        "{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {what} ({{per_sec}}, ETA {{eta}})"
    )) {
        pb.set_style(style.progress_chars("=> "));
    }
    pb
}

impl SynthReport {
    /// The one-line summary `cofl data synth` prints for the dataset written to `out`.
    pub fn summary_line(&self, out: &Path) -> String {
        let c = &self.manifest.counts;
        format!(
            "wrote {}: {} scenes, {} regions, {} views, {} samples in {:.1} s ({:.1} samples/s, {:.1} KB per sample)",
            out.display(),
            c.scenes,
            c.regions,
            c.views,
            c.samples,
            self.seconds,
            c.samples as f64 / self.seconds.max(1e-9),
            self.bytes as f64 / 1024.0 / c.samples.max(1) as f64
        )
    }
}

/// Flags that override single fields of a [`SynthConfig`] file.
#[derive(Debug, Clone, Default)]
pub struct SynthOverrides {
    /// Scenes (required without a file).
    pub scenes: Option<usize>,
    /// Master seed.
    pub seed: Option<u64>,
    /// Image side in pixels.
    pub size: Option<u32>,
    /// Views per region (one top-down, the rest oblique).
    pub views: Option<usize>,
    /// Appearance difficulty in [0, 1].
    pub difficulty: Option<f64>,
    /// Samples per view.
    pub samples_per_view: Option<usize>,
}

impl SynthOverrides {
    /// The configuration of `path` (the defaults without one), with every flag given applied
    /// over it and checked.
    pub fn apply_to_file(&self, path: Option<&Path>) -> Result<SynthConfig> {
        let mut cfg: SynthConfig = read_toml_or_default(path)?;
        if let Some(n) = self.scenes {
            cfg.scenes = n;
        } else if path.is_none() {
            anyhow::bail!("--scenes N is required (or a --config file that sets scenes)");
        }
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        use crate::limits::check_range;
        use cofl_data::dataset::{
            MAX_OBLIQUE_VIEWS, MAX_SAMPLES_PER_VIEW, MAX_SCENES, VIEW_SIZE_RANGE,
        };
        check_range("--scenes", cfg.scenes, 1, MAX_SCENES)?;
        if let Some(s) = self.size {
            let (lo, hi) = VIEW_SIZE_RANGE;
            check_range("--size", s as usize, lo as usize, hi as usize)?;
            cfg.render.size = s;
        }
        if let Some(v) = self.views {
            check_range("--views", v, 1, MAX_OBLIQUE_VIEWS + 1)?;
            cfg.render.oblique_views = v - 1;
        }
        if let Some(d) = self.difficulty {
            anyhow::ensure!(
                (0.0..=1.0).contains(&d),
                "--difficulty {d} is not in [0, 1]"
            );
            cfg.render.difficulty = d;
        }
        if let Some(k) = self.samples_per_view {
            check_range("--samples-per-view", k, 1, MAX_SAMPLES_PER_VIEW)?;
            cfg.samples.per_view = k;
        }
        // Every key of the file (the flags above are checked where they are applied).
        let prefix = path.map_or_else(String::new, |p| format!("{}: ", p.display()));
        cfg.validate().map_err(|e| anyhow::anyhow!("{prefix}{e}"))?;
        Ok(cfg)
    }
}

/// The one-line summary `cofl data merge` prints.
pub fn merge_summary_line(out: &Path, m: &Manifest) -> String {
    format!(
        "wrote {}: {} scenes, {} samples",
        out.display(),
        m.counts.scenes,
        m.counts.samples
    )
}

/// The one-line summary `cofl data import` prints.
pub fn import_summary_line(out: &Path, r: &ImportReport) -> String {
    format!(
        "wrote {}: {} scenes, {} views, {} samples ({} views skipped)",
        out.display(),
        r.manifest.counts.scenes,
        r.manifest.counts.views,
        r.manifest.counts.samples,
        r.skipped.len()
    )
}

/// Bytes under `dir`.
pub fn dir_size(dir: &Path) -> u64 {
    let mut total = 0;
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            total += if p.is_dir() {
                dir_size(&p)
            } else {
                e.metadata().map(|m| m.len()).unwrap_or(0)
            };
        }
    }
    total
}

/// `cofl data synth`: generate the scenes of `shard` into `out` (resumable).
pub fn run_synth(
    out: &Path,
    cfg: &SynthConfig,
    shard: Shard,
    show_progress: bool,
) -> Result<SynthReport> {
    let t = Instant::now();
    let total = shard.scenes(cfg.scenes).len();
    let pb = progress_bar(total, "scenes");
    if !show_progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let manifest = synth(out, cfg, shard, &|done, _| pb.set_position(done as u64))?;
    pb.finish_and_clear();
    Ok(SynthReport {
        manifest,
        seconds: t.elapsed().as_secs_f64(),
        bytes: dir_size(out),
    })
}

/// `cofl data merge`.
pub fn run_merge(out: &Path, shards: &[PathBuf]) -> Result<Manifest> {
    Ok(merge(out, shards)?)
}

/// `cofl data import`.
pub fn run_import(
    layout: &Path,
    out: &Path,
    seed: u64,
    val_fraction: f64,
    strict: bool,
) -> Result<ImportReport> {
    crate::limits::check_real("--val-fraction", val_fraction, 0.0, 1.0)?;
    Ok(import(
        layout,
        out,
        &SampleConfig::default(),
        seed,
        val_fraction,
        strict,
    )?)
}

/// `cofl data stats`: the paper's Table II columns per split and the per-category sample counts,
/// as Markdown.
pub fn stats_markdown(dir: &Path) -> Result<String> {
    let m = read_manifest(dir)?;
    // The manifest's counts are reported only when samples.jsonl is there and agrees with them.
    let ds = Dataset::open(dir)?;
    if ds.samples().len() != m.counts.samples {
        anyhow::bail!(
            "{}: holds {} samples, manifest.json says {} (an unfinished or damaged dataset)",
            dir.join("samples.jsonl").display(),
            ds.samples().len(),
            m.counts.samples
        );
    }
    let mut s = format!(
        "{} ({} v{}, {}×{} px)\n\n| split | scenes | regions | views | samples |\n|---|---:|---:|---:|---:|\n",
        dir.display(),
        m.format,
        m.version,
        m.image_size[1],
        m.image_size[0]
    );
    for (name, c) in &m.split_counts {
        s.push_str(&format!(
            "| {name} | {} | {} | {} | {} |\n",
            c.scenes, c.regions, c.views, c.samples
        ));
    }
    let c = &m.counts;
    s.push_str(&format!(
        "| total | {} | {} | {} | {} |\n\n| category | samples |\n|---|---:|\n",
        c.scenes, c.regions, c.views, c.samples
    ));
    let mut cats: Vec<_> = m.categories.iter().collect();
    cats.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
    for (k, v) in cats {
        s.push_str(&format!("| {k} | {v} |\n"));
    }
    Ok(s)
}

/// `cofl data preview`: a contact sheet of `count` samples (evenly spread over the dataset), one
/// row each: image | semantic map | annotated field | trajectory over the image.
pub fn run_preview(dir: &Path, out: &Path, count: usize) -> Result<PathBuf> {
    crate::limits::check_range("--count", count, 1, crate::limits::MAX_PREVIEW_COUNT)?;
    crate::io::check_output("--out", out, false)?;
    let ds = Arc::new(Dataset::open(dir)?);
    let samples = ds.samples();
    anyhow::ensure!(
        !samples.is_empty(),
        "{}: the dataset has no samples",
        dir.display()
    );
    let count = count.min(samples.len());
    let picks: Vec<usize> = (0..count).map(|i| i * samples.len() / count).collect();
    let mut rows: Vec<[RgbImage; 4]> = Vec::new();
    for &i in &picks {
        let rec = &samples[i];
        let semantic = ds.semantic(rec)?;
        let rgb = ds.image(rec)?;
        let ann = annotate(
            &semantic.view(),
            ds.labels(),
            &rec.target,
            &Default::default(),
        )
        .with_context(|| format!("{}: annotating {}", dir.display(), rec.id))?;
        let traj: Vec<[f32; 2]> = rec.trajectory.clone();
        let sem = colorize_semantic(&semantic.view(), ds.labels());
        let field = render(
            &free_background(&ann.free.view()),
            &Overlay {
                flow: Some(ann.flow.clone()),
                free: Some(ann.free.clone()),
                sources: Some(ann.goal.sources.clone()),
                style: FlowStyle::Arrows,
                scale: 1,
                step: 12,
                ..Overlay::default()
            },
        );
        let over = render(
            &rgb,
            &Overlay {
                sources: Some(ann.goal.sources.clone()),
                trajectories: vec![traj],
                scale: 1,
                style: FlowStyle::None,
                ..Overlay::default()
            },
        );
        rows.push([rgb, sem, field, over]);
    }
    let (pw, ph) = (rows[0][0].width(), rows[0][0].height());
    let gap = 4;
    let mut sheet = RgbImage::from_pixel(
        4 * pw + 3 * gap,
        rows.len() as u32 * (ph + gap),
        image::Rgb([255, 255, 255]),
    );
    for (r, row) in rows.iter().enumerate() {
        for (c, panel) in row.iter().enumerate() {
            let panel = if panel.width() != pw || panel.height() != ph {
                image::imageops::resize(panel, pw, ph, image::imageops::FilterType::Triangle)
            } else {
                panel.clone()
            };
            image::imageops::replace(
                &mut sheet,
                &panel,
                i64::from(c as u32 * (pw + gap)),
                i64::from(r as u32 * (ph + gap)),
            );
        }
    }
    write_png(out, &sheet)?;
    Ok(out.to_path_buf())
}
