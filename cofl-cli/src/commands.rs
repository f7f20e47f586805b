//! The runners of the `cofl` commands: each turns its parsed arguments (defined in `main.rs`)
//! into a job of the `cofl` library crate and prints the job's report.

use anyhow::Result;

use super::*;

pub(super) fn annotate(a: AnnotateArgs) -> Result<()> {
    let overrides = ParamOverrides {
        lambda_safe: a.lambda_safe,
        rho_safe: a.rho_safe,
        w_goal: a.w_goal,
        w_obs: a.w_obs,
        sigma: a.sigma,
        band: a.band,
        epsilon: a.epsilon,
        points: a.points,
    };
    let params = overrides.apply_to_file(a.params.as_deref())?;
    let start = a.start.as_deref().map(parse_point).transpose()?;
    let job = AnnotateJob {
        semantic: a.semantic,
        labels: a.labels,
        target: TargetSource::from_flags(
            a.instruction,
            a.target,
            a.instance,
            a.side.map(Side::from),
        )?,
        start,
        params,
        out: a.out,
    };
    println!("{}", run_annotate(&job)?.summary_line());
    Ok(())
}

pub(super) fn render(a: RenderArgs) -> Result<()> {
    let job = RenderJob {
        annotation: a.annotation,
        semantic: a.semantic,
        labels: a.labels,
        image: a.image,
        flow: a.flow,
        free: a.free,
        sources: a.sources,
        trajectories: a.trajectories,
        style: match a.style {
            StyleArg::Arrows => FlowStyle::Arrows,
            StyleArg::Streamlines => FlowStyle::Streamlines,
            StyleArg::None => FlowStyle::None,
        },
        scale: a.scale,
        step: a.step,
        out: a.out,
    };
    println!("wrote {}", run_render(&job)?.display());
    Ok(())
}

pub(super) fn rollout(a: RolloutArgs) -> Result<()> {
    let job = RolloutJob {
        field: a.field,
        start: a.start.as_deref().map(parse_point).transpose()?,
        starts: a.starts,
        params: a.rule.params()?,
        out: a.out,
    };
    let n = run_rollout(&job)?;
    println!("{}", job.summary_line(n));
    Ok(())
}

pub(super) fn metrics(a: MetricsArgs) -> Result<()> {
    let job = MetricsJob {
        pred: a.pred,
        reference: a.reference,
        obstacles: a.obstacles,
        fields: a.field_pred.zip(a.field_ref),
        k: a.k,
    };
    println!("{}", serde_json::to_string(&run_metrics(&job)?)?);
    Ok(())
}

pub(super) fn data(cmd: DataCommand) -> Result<()> {
    use cofl::data::dataset::Shard;
    use cofl::data_job::{
        SynthOverrides, import_summary_line, merge_summary_line, run_import, run_merge,
        run_preview, run_synth, stats_markdown,
    };
    match cmd {
        DataCommand::Synth(a) => {
            let overrides = SynthOverrides {
                scenes: a.scenes,
                seed: a.seed,
                size: a.size,
                views: a.views,
                difficulty: a.difficulty,
                samples_per_view: a.samples_per_view,
            };
            let cfg = overrides.apply_to_file(a.config.as_deref())?;
            let shard = a.shard.as_deref().map(Shard::parse).transpose()?;
            let r = run_synth(&a.out, &cfg, shard.unwrap_or(Shard::ALL), !a.quiet)?;
            println!("{}", r.summary_line(&a.out));
        }
        DataCommand::Merge { out, shards } => {
            println!("{}", merge_summary_line(&out, &run_merge(&out, &shards)?));
        }
        DataCommand::Stats { dir } => print!("{}", stats_markdown(&dir)?),
        DataCommand::Import {
            layout,
            out,
            seed,
            val_fraction,
            strict,
        } => {
            let r = run_import(&layout, &out, seed, val_fraction, strict)?;
            for s in &r.skipped {
                eprintln!("skipped: {s}");
            }
            println!("{}", import_summary_line(&out, &r));
        }
        DataCommand::Hints {
            data,
            checkpoint,
            split,
            limit,
            out,
            score,
            quiet,
        } => {
            let split = split.parse().map_err(|e| anyhow::anyhow!("--split: {e}"))?;
            let job = cofl::hints_job::HintsJob {
                data,
                checkpoint,
                split,
                limit,
                out,
                score,
                progress: !quiet,
            };
            let r = cofl::hints_job::run_hints(&job)?;
            println!("{}", r.summary_line(&job.out));
        }
        DataCommand::Preview { dir, out, count } => {
            println!("wrote {}", run_preview(&dir, &out, count)?.display());
        }
    }
    Ok(())
}

pub(super) fn train(a: TrainArgs) -> Result<()> {
    use cofl::model::dp::{DpMethod, DpSize};
    use cofl::train_job::{TrainJob, TrainOverrides, TrainPreset};
    let preset = match a.preset {
        PresetArg::Tiny => TrainPreset::Tiny,
        PresetArg::Paper => TrainPreset::Paper,
        PresetArg::DpCDdpm => TrainPreset::Dp(DpMethod::CDdpm),
        PresetArg::DpTDdpm => TrainPreset::Dp(DpMethod::TDdpm),
        PresetArg::DpCFlow => TrainPreset::Dp(DpMethod::CFlow),
    };
    let overrides = TrainOverrides {
        epochs: a.epochs,
        batch_size: a.batch_size,
        seed: a.seed,
        budget: a.budget,
        siglip: a.siglip,
        size: a.size.map(|s| match s {
            SizeArg::Tiny => DpSize::Tiny,
            SizeArg::Paper => DpSize::Paper,
        }),
    };
    let job = TrainJob {
        data: a.data,
        config: TrainJob::config_from_file_and_overrides(preset, a.config.as_deref(), &overrides)?,
        out: a.out,
        options: cofl::train_job::RunOptions {
            progress: !a.quiet,
            stop_after: a.stop_after,
            checkpoint_every_s: a
                .checkpoint_every
                .unwrap_or(cofl::train_job::DEFAULT_CHECKPOINT_EVERY_S),
        },
    };
    println!("{}", job.run()?.summary_line());
    Ok(())
}

pub(super) fn eval(a: EvalArgs) -> Result<()> {
    use cofl::eval_job::{EvalJob, check_grid, default_methods, run_eval_with};
    use cofl::methods::{MethodSettings, parse_method_opts};
    let methods = a
        .methods
        .unwrap_or_else(|| default_methods(a.checkpoint.is_some()));
    check_grid(a.grid)?;
    let mut method_options = parse_method_opts(&a.method_opt)?;
    cofl::methods::dp::apply_dp_flags(
        &cofl::methods::dp::DpFlags {
            steps: a.dp_steps,
            seeds: a.dp_seeds,
            rh_segments: a.rh_segments,
            checkpoints: a.method_checkpoint,
        },
        &methods,
        &mut method_options,
    )?;
    let rollout = a.rule.params_for(a.checkpoint.as_deref())?;
    let job = EvalJob {
        data: a.data,
        split: a.split.parse()?,
        checkpoint: a.checkpoint,
        methods,
        settings: MethodSettings {
            grid: a.grid,
            halo: a.halo,
            rollout,
        },
        method_options,
        limit: a.limit,
        json: a.json,
        episodes: a.episodes,
        out: a.out,
        gallery_rows: a.gallery,
        goal_hint: a.goal_hint,
    };
    let vlm = a.vlm.options();
    print!(
        "{}",
        run_eval_with(&job, &vlm, !a.quiet)?.summary_text(&job)
    );
    Ok(())
}

pub(super) fn navigate(a: NavigateArgs) -> Result<()> {
    use cofl::navigate_job::{NavigateJob, run_navigate};
    use cofl::rollout_job::read_starts;
    let starts = read_starts(
        a.start.as_deref().map(parse_point).transpose()?,
        a.starts.as_deref(),
    )?;
    let rollout = a.rule.params_for(Some(a.checkpoint.as_path()))?;
    let job = NavigateJob {
        checkpoint: a.checkpoint,
        image: a.image,
        instruction: a.instruction,
        starts,
        grid: a.grid,
        rollout,
        dense: a.dense,
        halo: a.halo,
        repeat: a.repeat,
        render: a.render,
        json: a.json,
    };
    println!("{}", serde_json::to_string(&run_navigate(&job)?)?);
    Ok(())
}

pub(super) fn bench(a: BenchArgs) -> Result<()> {
    use cofl::bench_job::{BenchJob, PAPER_GRIDS, run_bench};
    use cofl::checkpoint::{shipped_checkpoint_dir, shipped_example};
    let ex = shipped_example();
    let start = a.start.as_deref().map(parse_point).transpose()?;
    let checkpoint = (!a.no_tiny).then(|| a.checkpoint.unwrap_or_else(shipped_checkpoint_dir));
    let rollout = a.rule.params_for(checkpoint.as_deref())?;
    let job = BenchJob {
        checkpoint,
        paper: !a.no_paper,
        image: a.image.unwrap_or(ex.image),
        instruction: a.instruction.unwrap_or(ex.instruction),
        start: start.unwrap_or(ex.start),
        grids: a.grids.unwrap_or_else(|| PAPER_GRIDS.to_vec()),
        halo: a.halo,
        rollout,
        repeat: a.repeat,
        out: a.out,
        append: a.append,
    };
    print!("{}", run_bench(&job)?.summary_text(&job));
    Ok(())
}

pub(super) fn demo(a: DemoArgs) -> Result<()> {
    use cofl::demo_job::{DemoJob, run_demo};
    let job = DemoJob {
        out: a.out,
        train: a.train,
        scenes: a.scenes,
        episodes: a.episodes,
        checkpoint: a.checkpoint,
        progress: !a.quiet,
        ..DemoJob::default()
    };
    print!("{}", run_demo(&job)?.summary_text(&job));
    Ok(())
}
