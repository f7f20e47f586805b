//! A few minutes of training from scratch: synthesise a small set of procedural scenes, train the
//! tiny preset on it (the shipped configuration, one short epoch), then evaluate CoFL against
//! the ground-truth rollout, the straight line and the oracle planner on its validation scenes.
//!
//! ```text
//! cargo run --release --example train_tiny            # data, run and eval under out/train_tiny
//! cargo run --release --example train_tiny -- SCENES  # more scenes: longer, better
//! ```
//! Expected output (numbers vary with the machine; a few minutes of training is far from the
//! shipped model, which trained for hours):
//! ```text
//! synthesised 3816 samples from 24 scenes in 14.3 s
//! trained 1106979 parameters for 198 steps at 38.3 samples/s; validation loss 0.6702
//!     cofl: FGE 0.341  CR 0.88  AE 56.4°
//!       gt: FGE 0.029  CR 0.03  AE --
//!    naive: FGE 0.000  CR 0.54  AE --
//!  planner: FGE 0.189  CR 0.00  AE --
//! wrote out/train_tiny/eval/gallery.png
//! ```

use anyhow::Result;
use cofl::checkpoint::tiny_checkpoint_dir;
use cofl::data::dataset::{Shard, SynthConfig};
use cofl::data::loader::Split;
use cofl::data_job::run_synth;
use cofl::eval_job::{EvalJob, run_eval};
use cofl::methods::{MethodSettings, default_method_names};
use cofl::train_job::{RunOptions, TrainConfig, run_train};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> Result<()> {
    let scenes: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(24);
    let root = std::path::PathBuf::from("out/train_tiny");
    let data = root.join("data");
    let synth = SynthConfig {
        scenes,
        seed: 31,
        val_fraction: 0.15,
        ..SynthConfig::default()
    };
    let s = run_synth(&data, &synth, Shard::ALL, false)?;
    println!(
        "synthesised {} samples from {scenes} scenes in {:.1} s",
        s.manifest.counts.samples, s.seconds
    );
    // The shipped model's configuration, one epoch.
    let shipped: TrainConfig = serde_json::from_str(&std::fs::read_to_string(
        tiny_checkpoint_dir().join("config.json"),
    )?)?;
    let cfg = TrainConfig {
        epochs: 1,
        ..shipped
    };
    let run = root.join("run");
    let r = run_train(&data, &cfg, &run, &RunOptions::new(true, None))?;
    println!(
        "trained {} parameters for {} steps at {:.1} samples/s; validation loss {:.4}",
        r.parameters,
        r.state.step,
        r.samples_per_s,
        r.state.best_val_loss.unwrap_or(f64::NAN)
    );
    let e = run_eval(
        &EvalJob {
            data: data.clone(),
            split: Split::Val,
            checkpoint: Some(run.clone()),
            methods: default_method_names()
                .iter()
                .map(|s| s.to_string())
                .collect(),
            settings: MethodSettings::default(),
            method_options: Default::default(),
            limit: Some(100),
            json: None,
            episodes: None,
            out: Some(root.join("eval")),
            gallery_rows: 4,
            goal_hint: false,
        },
        false,
    )?;
    for (name, s) in &e.summaries {
        println!(
            "{name:>8}: FGE {:.3}  CR {:.2}  AE {}",
            s.fge,
            s.cr,
            s.ae.map_or("--".into(), |v| format!("{v:.1}°"))
        );
    }
    println!("wrote {}", root.join("eval/gallery.png").display());
    Ok(())
}
