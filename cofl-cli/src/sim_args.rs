//! The flags of `cofl sim` (the closed-loop simulator of the paper's real-robot protocol).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use cofl::limits::{MAX_GRID, MAX_REPLAN_HZ, MAX_STEPS, check_range, check_real};
use cofl::methods::{MethodSettings, parse_method_opts};
use cofl::rollout::RolloutParams;
use cofl::sim::SimSettings;
use cofl::sim_job::{SceneSource, SimJob, run_sim};

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("world").required(true).args(["scene", "synth"])))]
pub(crate) struct SimArgs {
    /// Checkpoint of the methods that need one (cofl).
    #[arg(long, value_name = "RUN")]
    checkpoint: Option<PathBuf>,
    /// A scene JSON (a synthesised dataset's scenes/ID/scene.json).
    #[arg(long, value_name = "SCENE.json")]
    scene: Option<PathBuf>,
    /// Or scene 0 of the procedural generator with this seed.
    #[arg(long, value_name = "SEED")]
    synth: Option<u64>,
    /// The room to drive in (default: the room with the most targetable categories).
    #[arg(long, value_name = "K")]
    room: Option<usize>,
    /// e1 (no extra obstacles: C1–C4) or e2 (static layouts and a reactive adversary: C5–C8).
    #[arg(long, value_name = "e1|e2")]
    protocol: String,
    /// Trials per case (the paper: 5).
    #[arg(long, default_value_t = 5, value_name = "N")]
    trials: usize,
    /// Only these cases, e.g. C1,C3.
    #[arg(long, value_delimiter = ',', value_name = "C1,…")]
    cases: Option<Vec<String>>,
    /// Methods of the registry, comma-separated (see `cofl eval --help`).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "cofl",
        value_name = "A,B"
    )]
    methods: Vec<String>,
    /// A method's own option, NAME.KEY=VALUE (repeatable).
    #[arg(long = "method-opt", value_name = "NAME.KEY=VALUE")]
    method_opt: Vec<String>,
    /// Output directory: results.json, table.md, trials.jsonl (and strips with --render).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Write a PNG strip of every trial.
    #[arg(long)]
    render: bool,
    /// Replanning rate in Hz of simulated time (the control loop runs at 30 Hz).
    #[arg(long, default_value_t = 30.0, value_name = "HZ")]
    replan_hz: f64,
    /// Apply each trajectory only after the method's measured latency.
    #[arg(long)]
    charge_latency: bool,
    /// The robot's body in the view: masked (blurred box, the paper's) or visible.
    #[arg(long, default_value = "masked", value_name = "masked|visible")]
    robot_body: String,
    /// How each step's view is rendered: composite (static room raymarched once, moving bodies
    /// drawn over it) or raymarch (the whole view raymarched every step; slow).
    #[arg(long, default_value = "composite", value_name = "composite|raymarch")]
    view: String,
    /// View side in pixels.
    #[arg(long, default_value_t = 224, value_name = "PX")]
    size: u32,
    /// Query grid side g̃ of the field methods.
    #[arg(long, default_value_t = 100, value_name = "G")]
    grid: usize,
    /// Euler steps of the rollout (the paper's deployment: 50).
    #[arg(long, default_value_t = 50, value_name = "T")]
    steps: usize,
    /// Seed of renders, starts and instructions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

impl SimArgs {
    /// Run `cofl sim` and print its table.
    pub(crate) fn run(self) -> Result<()> {
        check_range("--grid", self.grid, 2, MAX_GRID)?;
        check_range("--steps", self.steps, 1, MAX_STEPS)?;
        check_real("--replan-hz", self.replan_hz, 1e-3, MAX_REPLAN_HZ)?;
        let scene = match (self.scene, self.synth) {
            (Some(p), _) => SceneSource::File(p),
            (None, Some(s)) => SceneSource::Synth(s),
            (None, None) => anyhow::bail!("--scene or --synth is required"),
        };
        let job = SimJob {
            checkpoint: self.checkpoint,
            scene,
            room: self.room,
            protocol: self.protocol.parse()?,
            trials: self.trials,
            cases: self.cases,
            methods: self.methods,
            method_options: parse_method_opts(&self.method_opt)?,
            method_settings: MethodSettings {
                grid: self.grid,
                rollout: RolloutParams {
                    steps: self.steps,
                    ..RolloutParams::default()
                },
                ..MethodSettings::default()
            },
            settings: SimSettings {
                replan_hz: self.replan_hz,
                charge_latency: self.charge_latency,
                body: self.robot_body.parse()?,
                view: self.view.parse()?,
                ..SimSettings::default()
            },
            size: self.size,
            seed: self.seed,
            out: self.out,
            render: self.render,
            progress: !self.quiet,
        };
        let report = run_sim(&job)?;
        print!("{}", report.table);
        println!(
            "wrote {} ({:.0} s)",
            job.out.join("results.json").display(),
            report.seconds
        );
        Ok(())
    }
}
