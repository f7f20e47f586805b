//! The runners of the `cofl` commands: each turns its parsed arguments (defined in `main.rs`)
//! into a job of the `cofl` library crate and prints the job's report.

use anyhow::Result;

use super::*;

pub(super) fn annotate(a: AnnotateArgs) -> Result<()> {
    let mut params = match &a.params {
        Some(p) => AnnotateParams::from_toml_path(p)?,
        None => AnnotateParams::default(),
    };
    let set = |dst: &mut f64, v: Option<f64>| {
        if let Some(v) = v {
            *dst = v;
        }
    };
    set(&mut params.lambda_safe, a.lambda_safe);
    set(&mut params.rho_safe, a.rho_safe);
    set(&mut params.w_goal, a.w_goal);
    set(&mut params.w_obs, a.w_obs);
    set(&mut params.sigma, a.sigma);
    set(&mut params.band, a.band);
    set(&mut params.epsilon, a.epsilon);
    if let Some(k) = a.points {
        params.points = k;
    }
    let start = a.start.as_deref().map(parse_point).transpose()?;
    let job = AnnotateJob {
        semantic: a.semantic,
        labels: a.labels,
        target: match (a.instruction, a.target) {
            (Some(text), _) => TargetSource::Instruction(text),
            (None, Some(category)) => TargetSource::Spec(TargetSpec {
                category,
                instance: a.instance,
                side: a.side.map(Side::from),
            }),
            (None, None) => anyhow::bail!("give --target NAME or --instruction TEXT"),
        },
        start,
        params,
        out: a.out,
    };
    let report = run_annotate(&job)?;
    println!(
        "wrote {} ({}): {} goal sources, {} reachable pixels, annotated in {:.2} ms",
        report.out.display(),
        report.files.join(", "),
        report.sources,
        report.reachable,
        report.annotate_ms
    );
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
    let out = run_render(&job)?;
    println!("wrote {}", out.display());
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
    println!(
        "wrote {} ({n} trajector{} of {} points, {})",
        job.out.display(),
        if n == 1 { "y" } else { "ies" },
        job.params.steps + 1,
        job.params.rule
    );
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
    let m = run_metrics(&job)?;
    println!("{}", serde_json::to_string(&m)?);
    Ok(())
}

pub(super) fn data(cmd: DataCommand) -> Result<()> {
    use cofl::data::dataset::{Shard, SynthConfig};
    use cofl::data_job::{run_import, run_merge, run_preview, run_synth, stats_markdown};
    match cmd {
        DataCommand::Synth(a) => {
            let mut cfg: SynthConfig = match &a.config {
                Some(p) => {
                    let text = std::fs::read_to_string(p)
                        .map_err(|e| anyhow::anyhow!("{}: cannot read ({e})", p.display()))?;
                    toml::from_str(&text)
                        .map_err(|e| anyhow::anyhow!("{}: {}", p.display(), e.message()))?
                }
                None => SynthConfig::default(),
            };
            if let Some(n) = a.scenes {
                cfg.scenes = n;
            } else if a.config.is_none() {
                anyhow::bail!("--scenes N is required (or a --config file that sets scenes)");
            }
            if let Some(s) = a.seed {
                cfg.seed = s;
            }
            anyhow::ensure!(cfg.scenes >= 1, "--scenes must be at least 1");
            if let Some(s) = a.size {
                cfg.render.size = s;
            }
            if let Some(v) = a.views {
                anyhow::ensure!(v >= 1, "--views must be at least 1 (one top-down view)");
                cfg.render.oblique_views = v - 1;
            }
            if let Some(d) = a.difficulty {
                anyhow::ensure!(
                    (0.0..=1.0).contains(&d),
                    "--difficulty {d} is not in [0, 1]"
                );
                cfg.render.difficulty = d;
            }
            if let Some(k) = a.samples_per_view {
                cfg.samples.per_view = k;
            }
            let shard = match &a.shard {
                Some(s) => Shard::parse(s)?,
                None => Shard::ALL,
            };
            let r = run_synth(&a.out, &cfg, shard, !a.quiet)?;
            let c = &r.manifest.counts;
            println!(
                "wrote {}: {} scenes, {} regions, {} views, {} samples in {:.1} s ({:.1} samples/s, {:.1} KB per sample)",
                a.out.display(),
                c.scenes,
                c.regions,
                c.views,
                c.samples,
                r.seconds,
                c.samples as f64 / r.seconds.max(1e-9),
                r.bytes as f64 / 1024.0 / c.samples.max(1) as f64
            );
        }
        DataCommand::Merge { out, shards } => {
            let m = run_merge(&out, &shards)?;
            println!(
                "wrote {}: {} scenes, {} samples",
                out.display(),
                m.counts.scenes,
                m.counts.samples
            );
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
            println!(
                "wrote {}: {} scenes, {} views, {} samples ({} views skipped)",
                out.display(),
                r.manifest.counts.scenes,
                r.manifest.counts.views,
                r.manifest.counts.samples,
                r.skipped.len()
            );
        }
        DataCommand::Preview { dir, out, count } => {
            let p = run_preview(&dir, &out, count)?;
            println!("wrote {}", p.display());
        }
    }
    Ok(())
}

fn read_toml<T: serde::de::DeserializeOwned + Default>(
    path: Option<&std::path::Path>,
) -> Result<T> {
    match path {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| anyhow::anyhow!("{}: cannot read ({e})", p.display()))?;
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", p.display(), e.message()))
        }
        None => Ok(T::default()),
    }
}

pub(super) fn train(a: TrainArgs) -> Result<()> {
    use cofl::paper_train::{PaperTrainConfig, run_train_paper};
    use cofl::train_job::{TrainConfig, run_train};
    if let Some(b) = a.batch_size {
        anyhow::ensure!(b >= 1, "--batch-size must be at least 1");
    }
    if matches!(a.preset, PresetArg::Paper) {
        anyhow::ensure!(a.budget.is_none(), "--budget applies only to --preset tiny");
        let mut cfg: PaperTrainConfig = read_toml(a.config.as_deref())?;
        if let Some(d) = a.siglip.clone() {
            cfg.siglip = d;
        }
        a.override_loop(&mut cfg.epochs, &mut cfg.batch_size, &mut cfg.seed);
        let r = run_train_paper(&a.data, &cfg, &a.out, !a.quiet, a.stop_after)?;
        return report_training(&r);
    }
    anyhow::ensure!(
        a.siglip.is_none(),
        "--siglip applies only to --preset paper"
    );
    let mut cfg: TrainConfig = read_toml(a.config.as_deref())?;
    a.override_loop(&mut cfg.epochs, &mut cfg.batch_size, &mut cfg.seed);
    if a.budget.is_some() {
        cfg.budget_s = a.budget;
    }
    let r = run_train(&a.data, &cfg, &a.out, !a.quiet, a.stop_after)?;
    report_training(&r)
}

impl TrainArgs {
    /// The flags that override either preset's configuration file.
    fn override_loop(&self, epochs: &mut usize, batch_size: &mut usize, seed: &mut u64) {
        if let Some(e) = self.epochs {
            *epochs = e;
        }
        if let Some(b) = self.batch_size {
            *batch_size = b;
        }
        if let Some(s) = self.seed {
            *seed = s;
        }
    }
}

fn report_training(r: &cofl::train_job::TrainReport) -> Result<()> {
    println!(
        "trained {} parameters to step {} (epoch {}): best validation loss {}, {:.1} samples/s; run in {}",
        r.parameters,
        r.state.step,
        r.state.epoch,
        r.state
            .best_val_loss
            .map_or("n/a".into(), |v| format!("{v:.4}")),
        r.samples_per_s,
        r.out.display()
    );
    Ok(())
}

pub(super) fn eval(a: EvalArgs) -> Result<()> {
    use cofl::eval_job::{EvalJob, run_eval};
    use cofl::methods::{MethodSettings, REGISTRY, parse_method_opts};
    let methods = match a.methods {
        Some(m) => m,
        None => REGISTRY
            .iter()
            .filter(|e| !e.needs_checkpoint || a.checkpoint.is_some())
            .map(|e| e.name.to_string())
            .collect(),
    };
    anyhow::ensure!(a.grid >= 2, "--grid must be at least 2");
    let job = EvalJob {
        data: a.data,
        split: a.split.parse()?,
        checkpoint: a.checkpoint,
        methods,
        settings: MethodSettings {
            grid: a.grid,
            halo: a.halo,
            rollout: a.rule.params()?,
        },
        method_options: parse_method_opts(&a.method_opt)?,
        limit: a.limit,
        json: a.json,
        episodes: a.episodes,
        out: a.out,
        gallery_rows: a.gallery,
        goal_hint: a.goal_hint,
    };
    let r = run_eval(&job, !a.quiet)?;
    print!("{}", r.table.to_markdown());
    for (name, s) in &r.summaries {
        println!(
            "{name}: {} episodes, FGE {:.4} (median {:.4}, {:.0}% within 0.1), CR {:.3}, AE {}, latency {} ms",
            s.episodes,
            s.fge,
            s.fge_median,
            100.0 * s.success_01,
            s.cr,
            s.ae.map_or("--".into(), |v| format!("{v:.2}°")),
            s.latency_ms.map_or("--".into(), |v| format!("{v:.2}"))
        );
        println!("  {}", outcome_line(s));
        if s.ae.is_some() {
            let deg = |v: Option<f64>| v.map_or("--".into(), |v| format!("{v:.1}°"));
            println!(
                "  AE by region: obstacles {}, along the path {}, near the goal {}; goal localisation {}",
                deg(s.ae_obstacle),
                deg(s.ae_path),
                deg(s.ae_goal),
                s.goal_loc.map_or("--".into(), |v| format!("{v:.3}"))
            );
        }
    }
    for p in job.json.iter().chain(&job.episodes) {
        println!("wrote {}", p.display());
    }
    if let Some(p) = &r.gallery {
        println!(
            "wrote {} (rows: episodes; columns: ground truth, then {})",
            p.display(),
            job.methods.join(", ")
        );
    }
    Ok(())
}

/// `success 12%, short 30%, elsewhere 40%, unsettled 18%`: how a method's episodes ended.
fn outcome_line(s: &cofl::eval_job::MethodSummary) -> String {
    let parts: Vec<String> = cofl::eval_job::Outcome::ALL
        .iter()
        .map(|o| {
            let share = s.outcomes.get(o.name()).copied().unwrap_or(0.0);
            format!("{} {:.0}%", o.name(), 100.0 * share)
        })
        .collect();
    format!("ended: {}", parts.join(", "))
}

pub(super) fn navigate(a: NavigateArgs) -> Result<()> {
    use cofl::navigate_job::{NavigateJob, run_navigate};
    use cofl::rollout_job::read_starts;
    let starts = read_starts(
        a.start.as_deref().map(parse_point).transpose()?,
        a.starts.as_deref(),
    )?;
    let job = NavigateJob {
        checkpoint: a.checkpoint,
        image: a.image,
        instruction: a.instruction,
        starts,
        grid: a.grid,
        rollout: a.rule.params()?,
        dense: a.dense,
        halo: a.halo,
        repeat: a.repeat,
        render: a.render,
        json: a.json,
    };
    let r = run_navigate(&job)?;
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}

pub(super) fn bench(a: BenchArgs) -> Result<()> {
    use cofl::bench_job::{BenchJob, PAPER_GRIDS, run_bench};
    use cofl::checkpoint::shipped_checkpoint_dir;
    let ex = cofl::checkpoint::shipped_example();
    let job = BenchJob {
        checkpoint: if a.no_tiny {
            None
        } else {
            Some(a.checkpoint.unwrap_or_else(shipped_checkpoint_dir))
        },
        paper: !a.no_paper,
        image: a.image.unwrap_or(ex.image),
        instruction: a.instruction.unwrap_or(ex.instruction),
        start: a
            .start
            .as_deref()
            .map(parse_point)
            .transpose()?
            .unwrap_or(ex.start),
        grids: a.grids.unwrap_or_else(|| PAPER_GRIDS.to_vec()),
        halo: a.halo,
        rollout: a.rule.params()?,
        repeat: a.repeat,
        out: a.out,
        append: a.append,
    };
    let r = run_bench(&job)?;
    print!("{}", r.markdown);
    println!(
        "wrote {} and {} (lines: tiny dense dark blue, tiny lazy light blue, paper dense red, paper lazy pink; log latency against g̃)",
        job.out.join("bench.json").display(),
        job.out.join("bench.png").display()
    );
    if let Some(p) = &job.append {
        println!("appended to {}", p.display());
    }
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
    let r = run_demo(&job)?;
    print!("{}", r.eval.table.to_markdown());
    for (name, s) in &r.eval.summaries {
        println!(
            "{name}: FGE {:.3}, CR {:.3}, {:.0}% of episodes within 0.1 of the goal; {}",
            s.fge,
            s.cr,
            100.0 * s.success_01,
            outcome_line(s)
        );
    }
    println!(
        "checkpoint {}; synthesis {:.0} s, training {:.0} s, evaluation {:.0} s",
        r.checkpoint.display(),
        r.seconds[0],
        r.seconds[1],
        r.seconds[2]
    );
    if let Some(p) = &r.eval.gallery {
        println!(
            "wrote {} (rows: episodes; columns: ground truth, CoFL, ground-truth rollout, straight line, oracle planner; white = reference, orange = method)",
            p.display()
        );
    }
    println!("wrote {}", job.out.join("table.md").display());
    Ok(())
}
