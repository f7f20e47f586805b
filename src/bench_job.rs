//! `cofl bench`: latency of (I, ℓ, x0) → τ over query-grid sizes (the paper's Fig. 5 sweep), with
//! the dense grid (every node decoded first) against the lazy grid (only the nodes the rollout
//! touches), for the tiny checkpoint and the paper configuration (SigLIP 2 base/16 towers + the
//! d = 768 head, freshly initialised: same shapes and cost, no download).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;

use cofl_model::cofl::ContextField;
use cofl_model::predictor::{HostInput, PaperPredictor, Predictor, on_pool};
use cofl_rollout::{DenseGrid, LazyGrid, RolloutParams, rollout};

use crate::checkpoint::{Checkpoint, model_pixels};
use crate::io::read_rgb;

/// The paper's grid sizes.
pub const PAPER_GRIDS: [usize; 7] = [50, 75, 100, 125, 150, 175, 200];

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchJob {
    /// Tiny checkpoint (`None`: skip the tiny configuration).
    pub checkpoint: Option<PathBuf>,
    /// Also the paper configuration.
    pub paper: bool,
    /// BEV image.
    pub image: PathBuf,
    /// Instruction.
    pub instruction: String,
    /// Start.
    pub start: [f64; 2],
    /// Grid sizes.
    pub grids: Vec<usize>,
    /// Halo of the lazy grid.
    pub halo: usize,
    /// Rollout (T = 100 in the paper).
    pub rollout: RolloutParams,
    /// Timed repetitions per point for the tiny model (median reported); the paper
    /// configuration uses `max(1, repeat / 5)`.
    pub repeat: usize,
    /// Write `bench.json` and `bench.png` here.
    pub out: PathBuf,
    /// Append a Markdown section to this file.
    pub append: Option<PathBuf>,
}

/// One measured point.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRow {
    /// `tiny` or `paper`.
    pub config: String,
    /// `dense` or `lazy`.
    pub query_grid: String,
    /// `g̃`.
    pub grid: usize,
    /// Median total latency (ms): context + decoding + rollout.
    pub total_ms: f64,
    /// Median context latency (ms): encoders + fusion.
    pub context_ms: f64,
    /// Nodes decoded.
    pub nodes: usize,
    /// Decoder batches.
    pub batches: usize,
}

/// The result.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Every point.
    pub rows: Vec<BenchRow>,
    /// Machine description.
    pub machine: String,
    /// The Markdown table.
    pub markdown: String,
}

impl BenchReport {
    /// What `cofl bench` prints after running `job`: the Markdown table and the files written
    /// (newline-terminated lines).
    pub fn summary_text(&self, job: &BenchJob) -> String {
        let mut text = self.markdown.clone();
        text.push_str(&format!(
            "wrote {} and {} (median latency against g̃, one line per model and query grid)\n",
            job.out.join("bench.json").display(),
            job.out.join("bench.png").display()
        ));
        if let Some(p) = &job.append {
            text.push_str(&format!("appended to {}\n", p.display()));
        }
        text
    }
}

fn median(v: Vec<f64>) -> f64 {
    cofl_metrics::median(v).unwrap_or(f64::NAN)
}

/// A short description of this machine (CPU model, cores, the thread setting).
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    match std::env::var("RAYON_NUM_THREADS") {
        Ok(t) if !t.is_empty() => format!("{cpu}, {cores} cores, RAYON_NUM_THREADS={t}"),
        _ => format!("{cpu}, {cores} cores"),
    }
}

fn measure(
    config: &str,
    field: &(dyn Fn() -> Result<ContextField> + Sync),
    job: &BenchJob,
    repeat: usize,
    rows: &mut Vec<BenchRow>,
) -> Result<()> {
    for &g in &job.grids {
        for dense in [true, false] {
            let (mut tot, mut ctx) = (Vec::new(), Vec::new());
            let (mut nodes, mut batches) = (0, 0);
            // One untimed warm-up, then the timed repetitions.
            for rep in 0..=repeat.max(1) {
                // The whole trajectory in one hand-over to rayon's pool, as `cofl eval` runs
                // it (see `on_pool`); the hand-over is timed.
                let t0 = Instant::now();
                let (t1, t2);
                (t1, t2, nodes, batches) = on_pool(|| -> Result<_> {
                    let mut base = field()?;
                    let t1 = Instant::now();
                    let (nodes, batches) = if dense {
                        let mut grid = DenseGrid::new(&mut base, g)?;
                        rollout(&mut grid, &[job.start], &job.rollout)?;
                        (grid.evaluated_nodes(), 1)
                    } else {
                        let mut grid = LazyGrid::new(base, g)?.with_halo(job.halo);
                        rollout(&mut grid, &[job.start], &job.rollout)?;
                        (grid.evaluated_nodes(), grid.batches())
                    };
                    Ok((t1, Instant::now(), nodes, batches))
                })?;
                if rep > 0 {
                    tot.push((t2 - t0).as_secs_f64() * 1e3);
                    ctx.push((t1 - t0).as_secs_f64() * 1e3);
                }
            }
            rows.push(BenchRow {
                config: config.into(),
                query_grid: if dense { "dense" } else { "lazy" }.into(),
                grid: g,
                total_ms: median(tot),
                context_ms: median(ctx),
                nodes,
                batches,
            });
        }
    }
    Ok(())
}

/// Run the sweep.
pub fn run_bench(job: &BenchJob) -> Result<BenchReport> {
    if job.grids.is_empty() {
        bail!("--grids needs at least one size");
    }
    use crate::limits::{MAX_BENCH_GRIDS, MAX_GRID, MAX_REPEAT, check_range};
    if job.grids.len() > MAX_BENCH_GRIDS {
        bail!(
            "--grids: {} values, more than the {MAX_BENCH_GRIDS} one sweep may hold",
            job.grids.len()
        );
    }
    for &g in &job.grids {
        check_range("--grids", g, 2, MAX_GRID)?;
    }
    check_range("--repeat", job.repeat, 1, MAX_REPEAT)?;
    if job.checkpoint.is_none() && !job.paper {
        bail!(
            "nothing to measure: --no-tiny and --no-paper together leave neither the tiny checkpoint nor the paper configuration (drop one, or give --checkpoint)"
        );
    }
    // Every output is checked before the sweep, so a failure leaves nothing behind.
    crate::io::check_output("--out", &job.out, true)?;
    if let Some(p) = &job.append {
        check_appendable(p)?;
    }
    let image = read_rgb(&job.image)?;
    let mut rows = Vec::new();
    if let Some(dir) = &job.checkpoint {
        let ckpt = Checkpoint::open(dir)?;
        let name = ckpt.preset();
        measure(
            name,
            &|| ckpt.field(&image, &job.instruction),
            job,
            job.repeat,
            &mut rows,
        )?;
    }
    if job.paper {
        let p = PaperPredictor::random(0)
            .map_err(|e| anyhow::anyhow!("building the paper configuration: {e}"))?;
        let size = p.image_size();
        let pixels = model_pixels(&image, size);
        // Token ids of a padded instruction (the weights are random, so any ids of the right
        // length cost the same).
        let ids: Vec<u32> = (0..p.text_len() as u32).map(|i| 1 + i % 97).collect();
        let input = HostInput {
            size,
            pixels: &pixels,
            ids: &ids,
            mask: &[],
        };
        let field = || {
            p.field(&input)
                .map_err(|e| anyhow::anyhow!("paper configuration: {e}"))
        };
        measure("paper", &field, job, (job.repeat / 5).max(1), &mut rows)?;
    }
    let markdown = to_markdown(&rows, job);
    let report = BenchReport {
        rows,
        machine: machine(),
        markdown,
    };
    let json = serde_json::to_string_pretty(&report)?;
    let png = plot(&report.rows)?;
    // bench.json and bench.png are staged, the table appended, and only then are the two moved
    // into place: a failed append leaves the previous ones.
    let mut files = crate::io::OutputFiles::new();
    files.add(&job.out.join("bench.json"), json.as_bytes())?;
    files.add_png(&job.out.join("bench.png"), &png)?;
    if let Some(p) = &job.append {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(p)
            .with_context(|| format!("{}: cannot open for appending (--append)", p.display()))?;
        f.write_all(report.markdown.as_bytes())
            .with_context(|| format!("{}: cannot append (--append)", p.display()))?;
    }
    files.commit()?;
    Ok(report)
}

/// Whether `--append FILE` can be appended to, checked without creating or changing it: an
/// existing regular file opened for appending, or a missing one in an existing directory.
fn check_appendable(p: &Path) -> Result<()> {
    if p.exists() {
        if !p.is_file() {
            bail!("{}: not a regular file (--append)", p.display());
        }
        std::fs::OpenOptions::new()
            .append(true)
            .open(p)
            .with_context(|| format!("{}: cannot open for appending (--append)", p.display()))?;
        return Ok(());
    }
    match p.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(d) if !d.is_dir() => bail!("{}: no such directory (--append)", d.display()),
        _ => crate::io::check_output("--append", p, false),
    }
}

fn to_markdown(rows: &[BenchRow], job: &BenchJob) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\n## `cofl bench` — latency of (I, ℓ, x0) → τ, T = {}, one start\n",
        job.rollout.steps
    );
    let _ = writeln!(
        s,
        "Machine: {}. Command: `cofl bench{}{}`. Median of the repetitions; total = encoders + fusion + query decoding + Euler rollout.\n",
        machine(),
        job.checkpoint
            .as_ref()
            .map_or(String::new(), |c| format!(" --checkpoint {}", c.display())),
        if job.paper { " --paper" } else { "" }
    );
    let _ = writeln!(
        s,
        "| config | g̃ | dense total (ms) | dense nodes | lazy total (ms) | lazy nodes | lazy batches | context (ms) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for d in rows.iter().filter(|r| r.query_grid == "dense") {
        if let Some(l) = rows
            .iter()
            .find(|r| r.query_grid == "lazy" && r.config == d.config && r.grid == d.grid)
        {
            let _ = writeln!(
                s,
                "| {} | {} | {:.2} | {} | {:.2} | {} | {} | {:.2} |",
                d.config, d.grid, d.total_ms, d.nodes, l.total_ms, l.nodes, l.batches, l.context_ms
            );
        }
    }
    s
}

/// Colours of the plot's lines: tiny dense, tiny lazy, paper dense, paper lazy.
pub const PLOT_COLORS: [[u8; 3]; 4] = [
    [31, 119, 180],
    [174, 199, 232],
    [214, 39, 40],
    [255, 152, 150],
];

/// Latency (log scale) against grid size: one line per (config, query grid), colours
/// [`PLOT_COLORS`], with axes, ticks and a legend.
pub fn plot(rows: &[BenchRow]) -> Result<image::RgbImage> {
    use crate::plot::{Chart, Series, draw};
    let series = [
        ("tiny", "dense"),
        ("tiny", "lazy"),
        ("paper", "dense"),
        ("paper", "lazy"),
    ]
    .iter()
    .zip(PLOT_COLORS)
    .filter_map(|(&(c, q), color)| {
        let points: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.config == c && r.query_grid == q)
            .map(|r| (r.grid as f64, r.total_ms.max(1e-3)))
            .collect();
        (!points.is_empty()).then(|| Series {
            name: format!("{c}, {q} grid"),
            color,
            width: 2,
            markers: true,
            points,
        })
    })
    .collect();
    draw(&Chart {
        title: "one query (I, l, x0) -> trajectory".into(),
        x_label: "rollout grid g (nodes per side)".into(),
        y_label: "median latency, ms".into(),
        log_y: true,
        size: (720, 440),
        series,
    })
}
