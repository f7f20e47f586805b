//! The `cofl` command-line tool. Argument parsing only: every command is a job of the `cofl`
//! library crate.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Parser, Subcommand, ValueEnum};

use cofl::annotate::Side;
use cofl::annotate_job::{AnnotateJob, ParamOverrides, TargetSource, run_annotate};
use cofl::io::parse_point;
use cofl::metrics_job::{MetricsJob, run_metrics};
use cofl::render::FlowStyle;
use cofl::render_job::{RenderJob, run_render};
use cofl::rollout_job::{RolloutJob, RuleMode, rollout_params, run_rollout};

// The pipelines allocate and free megabytes of rasters per call; mimalloc keeps those pages
// mapped where glibc's allocator returns them to the kernel and faults them in again (BENCHMARKS.md).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `mi_option_purge_delay` (index 15 of `mi_option_e` in its `mimalloc.h`).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Keeps freed memory mapped for reuse. By default mimalloc returns ("purges") freed pages to
/// the kernel after a delay, and each reuse then costs a page fault and the kernel zeroing the
/// page. Candle allocates every operation's output fresh, so a forward pass of the paper head
/// took 92 510 page faults in its bench; with purging off, 672 (and 5 % less time, BENCHMARKS.md).
/// The price is that the process keeps its peak memory until it exits.
#[allow(unsafe_code)]
fn keep_freed_memory() {
    // SAFETY: `mi_option_set` is not thread-safe; this runs first in `main`, before any thread
    // is started.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) }
}

/// Continuous flow fields for language-conditioned navigation (CoFL).
#[derive(Debug, Parser)]
#[command(name = "cofl", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Annotate a semantic map: ground-truth flow field, distances, goal sources and (with
    /// --start) a reference trajectory, as .npy files plus annotation.json.
    Annotate(AnnotateArgs),
    /// Draw a map or BEV image with a flow field, goal sources and trajectories as a PNG.
    Render(RenderArgs),
    /// Integrate a raster flow field with the paper's Euler rule; writes [T+1, 2] (or [N, T+1, 2]
    /// with --starts).
    Rollout(RolloutArgs),
    /// Score a predicted trajectory (and field) against the reference: prints one JSON object with
    /// fge, cr, curv, plr (and ae, me with --field-pred/--field-ref).
    Metrics(MetricsArgs),
    /// Datasets: synthesise procedural BEV scenes, merge shards, import external renders,
    /// statistics, preview sheets.
    #[command(subcommand)]
    Data(DataCommand),
    /// Train CoFL on a dataset (resumable; JSONL log, curves.png, best checkpoint in RUN/best).
    Train(TrainArgs),
    /// Evaluate methods on a dataset split: the paper's Table I (Markdown, JSON) and a gallery.
    Eval(EvalArgs),
    /// Closed-loop simulation of the paper's real-robot protocol (E1/E2) for registry methods:
    /// results.json, table.md, trials.jsonl and, with --render, a PNG strip per trial.
    Sim(sim_args::SimArgs),
    /// The paper's ablations and sweeps: every variant trained at the same budget (or, for
    /// rollout-rule, grid-size, dp-steps and rh-segments, one checkpoint) and evaluated on the same
    /// validation episodes; writes table.md, study.json and plot.png.
    Study(study_args::StudyArgs),
    /// Trajectories of a checkpoint from one or many starts on one BEV image and instruction.
    Navigate(NavigateArgs),
    /// Latency sweep over query-grid sizes (dense vs lazy; tiny and paper configurations).
    Bench(BenchArgs),
    /// Synthesise unseen scenes, evaluate the shipped model on them, print the table, write a
    /// gallery (no downloads; --train trains from scratch first).
    Demo(DemoArgs),
    /// Run the SigLIP (2) towers of a Hugging Face checkpoint directory on `pixel_values` and
    /// `input_ids` from a safetensors file; writes vision/text last hidden states and pooled outputs.
    Siglip {
        /// Checkpoint directory (config.json, model.safetensors) or hub id ORG/NAME[@REV] (HF cache; HF_HUB_OFFLINE=1: no download).
        #[arg(long, value_name = "DIR|ORG/NAME")]
        model: PathBuf,
        /// Inputs safetensors with `pixel_values` [B,3,H,W] f32 and `input_ids` [B,T] int.
        #[arg(long, value_name = "INPUTS.safetensors")]
        inputs: PathBuf,
        /// Output safetensors.
        #[arg(long, value_name = "OUT.safetensors")]
        out: PathBuf,
    },
}

#[derive(Debug, Args)]
struct EvalArgs {
    /// Dataset directory.
    #[arg(long, value_name = "DIR")]
    data: PathBuf,
    /// Split.
    #[arg(long, default_value = "val", value_parser = ["val", "train", "all"])]
    split: String,
    /// Checkpoint directory (config.json, tokenizer.json, model.safetensors), e.g. models/cofl-tiny
    /// or a training run directory (RUN/best holds its best-validation weights).
    #[arg(long, value_name = "RUN")]
    checkpoint: Option<PathBuf>,
    /// Methods, comma-separated (default: every registered method; those that need one only
    /// with --checkpoint).
    #[arg(long, value_delimiter = ',', long_help = cofl::eval_job::methods_long_help())]
    methods: Option<Vec<String>>,
    /// A method's own option, NAME.KEY=VALUE (repeatable), e.g. planner.grid=64.
    #[arg(long, value_name = "NAME.KEY=VALUE")]
    method_opt: Vec<String>,
    /// Sampler steps of the DP methods (DDPM reverse steps or Euler steps; default 10).
    #[arg(long, value_name = "K")]
    dp_steps: Option<usize>,
    /// Sampling seeds of the DP methods; their metrics are averaged over them (default 5).
    #[arg(long, value_name = "N")]
    dp_seeds: Option<usize>,
    /// Pseudo receding-horizon segments of the DP methods (default 1: one open-loop chunk).
    #[arg(long, value_name = "n")]
    rh_segments: Option<usize>,
    /// A DP method's checkpoint, NAME=DIR (repeatable; default models/NAME-tiny).
    #[arg(long, value_name = "NAME=DIR")]
    method_checkpoint: Vec<String>,
    /// Query grid side g̃ (also the grid of AE and ME).
    #[arg(long, default_value_t = 100)]
    grid: usize,
    /// Halo of CoFL's lazy query grid.
    #[arg(long, default_value_t = cofl::methods::DEFAULT_HALO)]
    halo: usize,
    #[command(flatten)]
    rule: RuleArgs,
    /// Evaluate at most N episodes, evenly spread over the split.
    #[arg(long, value_name = "N")]
    limit: Option<usize>,
    /// Write the summary JSON here.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Write one JSON line per episode and method here (metrics, outcome, end point, goal).
    #[arg(long, value_name = "FILE.jsonl")]
    episodes: Option<PathBuf>,
    /// Write table.md and gallery.png into this directory.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Episodes (rows) in the gallery.
    #[arg(long, default_value_t = 6)]
    gallery: usize,
    /// Diagnostic: paint the true goal into every view (for models trained with goal_hint = true).
    #[arg(long)]
    goal_hint: bool,
    #[command(flatten)]
    vlm: vlm_args::VlmArgs,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Debug, Args)]
struct NavigateArgs {
    /// Checkpoint directory.
    #[arg(long, value_name = "RUN")]
    checkpoint: PathBuf,
    /// BEV image (PNG or JPEG).
    #[arg(long, value_name = "BEV.png")]
    image: PathBuf,
    /// Instruction, e.g. "go to the left side of the sofa".
    #[arg(long)]
    instruction: String,
    /// Start, normalized X,Y in [0, 1] (x right, y down).
    #[arg(
        long,
        value_name = "X,Y",
        allow_hyphen_values = true,
        required_unless_present = "starts"
    )]
    start: Option<String>,
    /// Or many starts at once: .npy [N, 2] (float32 or float64).
    #[arg(long, value_name = "STARTS.npy", conflicts_with = "start")]
    starts: Option<PathBuf>,
    /// Query grid side g̃.
    #[arg(long, default_value_t = 100)]
    grid: usize,
    /// Decode the whole grid first (the paper's dense grid) instead of lazily.
    #[arg(long)]
    dense: bool,
    /// Rings of neighbouring nodes the lazy grid decodes with every miss (same trajectories,
    /// fewer decoder calls).
    #[arg(long, default_value_t = cofl::methods::DEFAULT_HALO)]
    halo: usize,
    #[command(flatten)]
    rule: RuleArgs,
    /// Timed repetitions; the latency printed is their median.
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Draw the image, the predicted field and the trajectories into this PNG.
    #[arg(long, value_name = "OUT.png")]
    render: Option<PathBuf>,
    /// Also write the JSON to this file.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct BenchArgs {
    /// Tiny checkpoint to time (default: the shipped models/cofl-tiny).
    #[arg(long, value_name = "RUN")]
    checkpoint: Option<PathBuf>,
    /// Skip the tiny checkpoint.
    #[arg(long)]
    no_tiny: bool,
    /// Skip the paper configuration (SigLIP 2 base/16 + d=768 head, random weights).
    #[arg(long)]
    no_paper: bool,
    /// BEV image (default: the shipped example).
    #[arg(long, value_name = "BEV.png")]
    image: Option<PathBuf>,
    /// Instruction.
    #[arg(long)]
    instruction: Option<String>,
    /// Start X,Y.
    #[arg(long, value_name = "X,Y", allow_hyphen_values = true)]
    start: Option<String>,
    /// Grid sizes (default: the paper's 50,75,...,200).
    #[arg(long, value_delimiter = ',')]
    grids: Option<Vec<usize>>,
    /// Halo of the lazy grid.
    #[arg(long, default_value_t = cofl::methods::DEFAULT_HALO)]
    halo: usize,
    #[command(flatten)]
    rule: RuleArgs,
    /// Timed repetitions per point (the paper configuration uses a fifth of them).
    #[arg(long, default_value_t = 10)]
    repeat: usize,
    /// Output directory for bench.json and bench.png.
    #[arg(long, value_name = "DIR", default_value = "cofl-bench")]
    out: PathBuf,
    /// Append the Markdown table to this file (e.g. BENCHMARKS.md).
    #[arg(long, value_name = "FILE")]
    append: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct DemoArgs {
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "cofl-demo")]
    out: PathBuf,
    /// Train a tiny model from scratch on freshly synthesised scenes instead of loading the
    /// shipped checkpoint.
    #[arg(long)]
    train: bool,
    /// Unseen evaluation scenes to synthesise.
    #[arg(long, default_value_t = 8)]
    scenes: usize,
    /// Episodes to evaluate.
    #[arg(long, default_value_t = 240)]
    episodes: usize,
    /// Checkpoint to evaluate instead of the shipped one.
    #[arg(long, value_name = "RUN", conflicts_with = "train")]
    checkpoint: Option<PathBuf>,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PresetArg {
    Tiny,
    Paper,
    /// The Diffusion-Policy baseline DP-C-DDPM (temporal U-Net, DDPM).
    DpCDdpm,
    /// DP-T-DDPM (transformer, DDPM).
    DpTDdpm,
    /// DP-C-Flow/ODE (temporal U-Net, flow matching, Euler ODE).
    DpCFlow,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SizeArg {
    Tiny,
    Paper,
}

#[derive(Debug, Args)]
struct TrainArgs {
    /// Dataset directory (cofl data synth / import).
    #[arg(long, value_name = "DIR")]
    data: PathBuf,
    /// Model preset: CoFL (tiny, paper) or a Diffusion-Policy baseline (dp-*).
    #[arg(long, value_enum, default_value_t = PresetArg::Tiny)]
    preset: PresetArg,
    /// Denoiser sizes of a dp-* preset: tiny (CPU) or paper (the appendix's widths); the encoder
    /// is the tiny CoFL's in both.
    #[arg(long, value_enum)]
    size: Option<SizeArg>,
    /// SigLIP (2) checkpoint for --preset paper: a directory (config.json, model.safetensors,
    /// tokenizer.json) or a hub id such as google/siglip2-base-patch16-224 (HF cache, else download).
    #[arg(long, value_name = "DIR|ORG/NAME")]
    siglip: Option<PathBuf>,
    /// Training configuration (TOML, fields of TrainConfig or, with --preset paper,
    /// PaperTrainConfig); flags override it.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Run directory (resumed when it holds a run with the same configuration).
    #[arg(long, value_name = "RUN")]
    out: PathBuf,
    /// Epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// Examples per step.
    #[arg(long)]
    batch_size: Option<usize>,
    /// Seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Stop this invocation after K epochs (rerun the same command to continue exactly).
    #[arg(long, value_name = "K")]
    stop_after: Option<usize>,
    /// Wall-clock training budget (e.g. 90s, 30m, 2h; every preset): the cosine schedule runs over
    /// this time and the run ends when it is spent (summed over resumed invocations).
    #[arg(long, value_name = "TIME", value_parser = cofl::io::parse_duration)]
    budget: Option<f64>,
    /// Also checkpoint inside an epoch after this much training time (e.g. 30s, 10m; default 10m),
    /// so a killed run loses at most that much; resuming continues the epoch exactly.
    #[arg(long, value_name = "TIME", value_parser = cofl::io::parse_duration)]
    checkpoint_every: Option<f64>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Debug, Subcommand)]
enum DataCommand {
    /// Generate, render and annotate procedural indoor scenes into a dataset directory
    /// (resumable: completed scenes are skipped).
    Synth(SynthArgs),
    /// Join shard directories into one dataset (identical to a single run).
    Merge {
        /// Output dataset directory.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Shard directories.
        #[arg(required = true, value_name = "SHARD_DIR")]
        shards: Vec<PathBuf>,
    },
    /// Print the paper's Table II columns (scenes, regions, views, samples) and per-category counts.
    Stats {
        /// Dataset directory.
        #[arg(value_name = "DIR")]
        dir: PathBuf,
    },
    /// Import external BEV renders: LAYOUT/rgb/*.png, LAYOUT/semantic/*.png, LAYOUT/labels.tsv,
    /// optional LAYOUT/instructions.jsonl.
    Import {
        /// Layout directory.
        #[arg(long, value_name = "DIR")]
        layout: PathBuf,
        /// Output dataset directory.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Seed of synthesised instructions, starts and the split.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Fraction of scenes in the validation split.
        #[arg(long, default_value_t = 0.2)]
        val_fraction: f64,
        /// Stop at the first corrupt or mismatched view instead of skipping it.
        #[arg(long)]
        strict: bool,
    },
    /// Record the cells a grounded pipeline's grounder paints for every sample of a split (a
    /// hint table: a field's `hint_file`, so it trains on the hints it will be given).
    Hints {
        /// Dataset directory.
        #[arg(long, value_name = "DIR")]
        data: PathBuf,
        /// The grounded pipeline whose grounder and painting rule make the hints.
        #[arg(long, value_name = "DIR", default_value = "models/cofl-grounded")]
        checkpoint: PathBuf,
        /// Which samples: train, val or all.
        #[arg(long, default_value = "train")]
        split: String,
        /// At most this many samples, evenly spread over the split.
        #[arg(long, value_name = "N")]
        limit: Option<usize>,
        /// The hint table to write (JSON lines).
        #[arg(long, value_name = "FILE.jsonl")]
        out: PathBuf,
        /// Also annotate every sample and score the hints against the true goal.
        #[arg(long)]
        score: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Write a contact sheet (image | semantic | field | trajectory) of a few samples.
    Preview {
        /// Dataset directory.
        #[arg(value_name = "DIR")]
        dir: PathBuf,
        /// Output PNG.
        #[arg(long, value_name = "SHEET.png")]
        out: PathBuf,
        /// Number of samples (rows).
        #[arg(long, default_value_t = 6)]
        count: usize,
    },
}

#[derive(Debug, Args)]
struct SynthArgs {
    /// Output dataset directory.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Number of scenes (required unless the --config file sets `scenes`).
    #[arg(long, value_name = "N")]
    scenes: Option<usize>,
    /// Master seed (default: the --config file's `seed`, else 0).
    #[arg(long, value_name = "S")]
    seed: Option<u64>,
    /// Image side in pixels.
    #[arg(long, value_name = "PX")]
    size: Option<u32>,
    /// Views per region (1 top-down + the rest oblique).
    #[arg(long, value_name = "V")]
    views: Option<usize>,
    /// Only the scenes i with i mod N == K (a job of a job array).
    #[arg(long, value_name = "K/N")]
    shard: Option<String>,
    /// Generator configuration (TOML, fields of SynthConfig); flags override it.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Appearance difficulty in [0, 1].
    #[arg(long, value_name = "F")]
    difficulty: Option<f64>,
    /// Samples per view.
    #[arg(long, value_name = "K")]
    samples_per_view: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Debug, Args)]
struct MetricsArgs {
    /// Predicted trajectory .npy, [K, 2] float32/float64, normalized.
    #[arg(long, value_name = "TRAJ.npy")]
    pred: PathBuf,
    /// Reference (annotated) trajectory .npy, [K, 2].
    #[arg(long = "ref", value_name = "TRAJ.npy")]
    reference: PathBuf,
    /// Obstacle mask: .npy [H, W] (non-zero = obstacle) or a grayscale PNG (non-zero = obstacle).
    #[arg(long, value_name = "MASK.npy|MASK.png")]
    obstacles: PathBuf,
    /// Predicted flow field .npy, float32 [H, W, 2] on the annotated grid.
    #[arg(long, value_name = "F.npy", requires = "field_ref")]
    field_pred: Option<PathBuf>,
    /// Annotated flow field .npy, float32 [H, W, 2].
    #[arg(long, value_name = "F.npy", requires = "field_pred")]
    field_ref: Option<PathBuf>,
    /// Points of the arc-length resampling.
    #[arg(long, value_name = "K", default_value_t = cofl::metrics::DEFAULT_K)]
    k: usize,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum ModeArg {
    Stabilized,
    InverseTime,
    UnitSpeed,
}

/// Euler integration settings shared by rollout, eval, navigate and bench.
#[derive(Debug, Args)]
struct RuleArgs {
    /// Euler steps T (Δt = 1/T).
    #[arg(long, value_name = "T", default_value_t = cofl::rollout::DEFAULT_STEPS)]
    steps: usize,
    /// α of the stabilized rule v/((1−t)+β·t^α) (default 1).
    #[arg(long, value_name = "A", allow_hyphen_values = true)]
    alpha: Option<f64>,
    /// β of the stabilized rule (default 0.01).
    #[arg(long, value_name = "B", allow_hyphen_values = true)]
    beta: Option<f64>,
    /// Time rescaling rule [default: stabilized]. Without --mode, --alpha and --beta, a
    /// checkpoint whose config.json names the rule it was tuned with (models/cofl-grounded: β =
    /// 0.1) is rolled out with that rule.
    #[arg(long, value_enum)]
    mode: Option<ModeArg>,
}

impl RuleArgs {
    fn params(&self) -> Result<cofl::rollout::RolloutParams> {
        let mode = match self.mode.unwrap_or(ModeArg::Stabilized) {
            ModeArg::Stabilized => RuleMode::Stabilized,
            ModeArg::InverseTime => RuleMode::InverseTime,
            ModeArg::UnitSpeed => RuleMode::UnitSpeed,
        };
        rollout_params(self.steps, mode, self.alpha, self.beta)
    }

    /// The settings for a rollout of the checkpoint in `dir`: the flags', with the checkpoint's
    /// own time rule when no rule flag is given.
    fn params_for(&self, dir: Option<&std::path::Path>) -> Result<cofl::rollout::RolloutParams> {
        let given = self.mode.is_some() || self.alpha.is_some() || self.beta.is_some();
        cofl::checkpoint::rollout_for(self.params()?, given, dir)
    }
}

#[derive(Debug, Args)]
struct RolloutArgs {
    /// Flow field .npy: float32 [H, W, 2] (component 0 = x, 1 = y, normalized units).
    #[arg(long, value_name = "FLOW.npy")]
    field: PathBuf,
    /// Start, normalized X,Y in [0, 1] (x right, y down).
    #[arg(
        long,
        value_name = "X,Y",
        allow_hyphen_values = true,
        required_unless_present = "starts"
    )]
    start: Option<String>,
    /// Or many starts at once: .npy [N, 2] (float32 or float64); the output is then [N, T+1, 2].
    #[arg(long, value_name = "STARTS.npy", conflicts_with = "start")]
    starts: Option<PathBuf>,
    #[command(flatten)]
    rule: RuleArgs,
    /// Output .npy (float32).
    #[arg(long, value_name = "TRAJ.npy")]
    out: PathBuf,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SideArg {
    Left,
    Right,
    Top,
    Bottom,
}

impl From<SideArg> for Side {
    fn from(s: SideArg) -> Self {
        match s {
            SideArg::Left => Side::Left,
            SideArg::Right => Side::Right,
            SideArg::Top => Side::Top,
            SideArg::Bottom => Side::Bottom,
        }
    }
}

#[derive(Debug, Args)]
struct AnnotateArgs {
    /// Semantic map: 8- or 16-bit grayscale PNG, pixel value = label index.
    #[arg(long, value_name = "MAP.png")]
    semantic: PathBuf,
    /// Label table: TSV with columns index, name, role (free|obstacle) and optionally targetable
    /// (yes|no); `mpcat40` selects the built-in Matterport3D table.
    #[arg(long, value_name = "LABELS.tsv")]
    labels: PathBuf,
    /// Target category name, as in the label table.
    #[arg(long, value_name = "NAME", required_unless_present = "instruction")]
    target: Option<String>,
    /// Or an instruction naming the target ("go to the left side of the second chair from the
    /// left"): parsed, and its descriptor resolved against the map's instances.
    #[arg(long, value_name = "TEXT", conflicts_with_all = ["target", "instance", "side"])]
    instruction: Option<String>,
    /// Instance of the category (0-based, raster order of first pixels); default: all instances.
    #[arg(long, value_name = "K")]
    instance: Option<usize>,
    /// Restrict the goal to one side of the target (image coordinates: top = row 0).
    #[arg(long, value_enum)]
    side: Option<SideArg>,
    /// Start of the reference trajectory, normalized X,Y in [0, 1] (x right, y down).
    #[arg(long, value_name = "X,Y", allow_hyphen_values = true)]
    start: Option<String>,
    /// Parameters file (TOML, fields of AnnotateParams); the flags below override it.
    #[arg(long, value_name = "FILE.toml")]
    params: Option<PathBuf>,
    /// λ_safe: slope of the cost penalty within the safety radius [default: 1].
    #[arg(long, value_name = "F", allow_hyphen_values = true)]
    lambda_safe: Option<f64>,
    /// ρ_safe: safety radius in pixels [default: 5].
    #[arg(long, value_name = "PX", allow_hyphen_values = true)]
    rho_safe: Option<f64>,
    /// w_g: weight of the geodesic in the potential [default: 1].
    #[arg(long, value_name = "F", allow_hyphen_values = true)]
    w_goal: Option<f64>,
    /// w_obs: weight of the inner obstacle distance [default: 10].
    #[arg(long, value_name = "F", allow_hyphen_values = true)]
    w_obs: Option<f64>,
    /// Gaussian smoothing σ of the potential in pixels, 0 = none [default: 1].
    #[arg(long, value_name = "PX", allow_hyphen_values = true)]
    sigma: Option<f64>,
    /// Goal band width in pixels [default: 2].
    #[arg(long, value_name = "PX", allow_hyphen_values = true)]
    band: Option<f64>,
    /// ε of the unit direction −∇Φ/(‖∇Φ‖+ε) [default: 1e-6].
    #[arg(long, value_name = "F", allow_hyphen_values = true)]
    epsilon: Option<f64>,
    /// Points of the resampled trajectory [default: 100].
    #[arg(long, value_name = "K")]
    points: Option<usize>,
    /// Output directory (created; files appear only when all are written).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

#[derive(Debug, Clone, Copy, ValueEnum, Default)]
enum StyleArg {
    #[default]
    Arrows,
    Streamlines,
    None,
}

#[derive(Debug, Args)]
struct RenderArgs {
    /// A `cofl annotate` output directory (its flow, free mask, sources and trajectory).
    #[arg(long, value_name = "DIR")]
    annotation: Option<PathBuf>,
    /// Semantic map PNG, drawn in the label table's colours.
    #[arg(long, value_name = "MAP.png")]
    semantic: Option<PathBuf>,
    /// Label table for --semantic (TSV or `mpcat40`) [default: mpcat40].
    #[arg(long, value_name = "LABELS.tsv")]
    labels: Option<PathBuf>,
    /// RGB BEV image as background (instead of the semantic colours).
    #[arg(long, value_name = "BEV.png")]
    image: Option<PathBuf>,
    /// Flow field .npy (f32 [H, W, 2]).
    #[arg(long, value_name = "FLOW.npy")]
    flow: Option<PathBuf>,
    /// Free mask .npy (u8 [H, W]); obstacles are darkened.
    #[arg(long, value_name = "FREE.npy")]
    free: Option<PathBuf>,
    /// Goal-source mask .npy (u8 [H, W]), drawn in magenta.
    #[arg(long, value_name = "SOURCES.npy")]
    sources: Option<PathBuf>,
    /// Trajectory .npy (f32 [K, 2], normalized); repeat for several.
    #[arg(long = "trajectory", value_name = "TRAJ.npy")]
    trajectories: Vec<PathBuf>,
    /// How to draw the flow.
    #[arg(long, value_enum, default_value_t = StyleArg::Arrows)]
    style: StyleArg,
    /// Canvas pixels per map pixel (0 = longer side ≥ 768 px).
    #[arg(long, default_value_t = 0)]
    scale: usize,
    /// Arrow / streamline-seed spacing in map pixels (0 = about 28 across).
    #[arg(long, default_value_t = 0)]
    step: usize,
    /// Output PNG.
    #[arg(long, value_name = "OUT.png")]
    out: PathBuf,
}

/// Like other Unix tools, stop quietly when the reader of stdout goes away (`cofl … | head`)
/// instead of failing on the next print.
#[cfg(unix)]
#[allow(unsafe_code)]
fn default_sigpipe() {
    // SAFETY: restores the default disposition of SIGPIPE at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Training runs every batch as one slice per core (`grad_workers`, data parallelism), so Candle's
/// own pool for element-wise operations (`CANDLE_NUM_THREADS`, a spinning barrier pool one caller
/// at a time) only gets in the way: with it, two slices on two cores trained at 16.7 samples/s,
/// without it at 31.9 (BENCHMARKS.md). Set to 1 unless the user chose a value.
#[allow(unsafe_code)]
fn single_threaded_elementwise() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: runs in `main` after argument parsing and before any command starts a thread.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") }
    }
}

mod commands;
mod sim_args;
mod study_args;
mod vlm_args;
use commands::{annotate, bench, data, demo, eval, metrics, navigate, render, rollout, train};

fn main() -> ExitCode {
    keep_freed_memory();
    #[cfg(unix)]
    default_sigpipe();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion)
                || matches!(
                    e.kind(),
                    ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
                )
            {
                let _ = e.print();
                return if e.use_stderr() {
                    ExitCode::from(2)
                } else {
                    ExitCode::SUCCESS
                };
            }
            // One line: clap's first line, without the usage block.
            let text = e.render().to_string();
            let head: Vec<&str> = text
                .lines()
                .take_while(|l| !l.trim().is_empty())
                .map(str::trim)
                .collect();
            let line = if head.is_empty() {
                "error: invalid arguments".to_string()
            } else {
                head.join(" ")
            };
            eprintln!("{line} (see --help)");
            return ExitCode::from(2);
        }
    };
    if matches!(
        cli.command,
        Command::Train(_) | Command::Study(_) | Command::Demo(_)
    ) {
        single_threaded_elementwise();
    }
    let result = match cli.command {
        Command::Annotate(a) => annotate(a),
        Command::Render(a) => render(a),
        Command::Rollout(a) => rollout(a),
        Command::Metrics(a) => metrics(a),
        Command::Data(c) => data(c),
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
        Command::Sim(a) => a.run(),
        Command::Study(a) => a.run(),
        Command::Navigate(a) => navigate(a),
        Command::Bench(a) => bench(a),
        Command::Demo(a) => demo(a),
        Command::Siglip { model, inputs, out } => {
            cofl::siglip_job::run_siglip_report(&model, &inputs, &out).map(|t| print!("{t}"))
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", cofl::io::error_line(&e));
            ExitCode::FAILURE
        }
    }
}
