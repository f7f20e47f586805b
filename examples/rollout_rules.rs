//! The paper's Table VII on ground-truth fields, and the (α, β) study behind the default of the
//! stabilized rule: 240 random annotated floor plans, the annotated field rolled out (100 Euler
//! steps) from the annotated start, scored with cofl-metrics.
//!
//! ```text
//! cargo run --release --example rollout_rules
//! ```

use anyhow::Result;
use cofl::annotate::LabelMap;
use cofl::gt_eval::{GtEpisode, random_episode, summarize};
use cofl::rollout::{RolloutParams, TimeRule};

fn main() -> Result<()> {
    let labels = LabelMap::mpcat40();
    let episodes: Vec<GtEpisode> = (0..240)
        .map(|s| random_episode(s, &labels))
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .flatten()
        .collect();
    println!(
        "{} episodes (ground-truth field, 100 Euler steps)\n",
        episodes.len()
    );
    println!("| rule | FGE (mean) | FGE (median) | CR | Curv | PLR |");
    println!("|---|---:|---:|---:|---:|---:|");
    for rule in [
        TimeRule::default(),
        TimeRule::InverseTime,
        TimeRule::UnitSpeed,
    ] {
        let s = summarize(&episodes, &RolloutParams { steps: 100, rule })?;
        println!(
            "| {rule} | {:.4} | {:.4} | {:.3} | {:.3} | {:.3} |",
            s.fge, s.fge_median, s.cr, s.curv, s.plr
        );
    }
    println!("\nstabilized rule, mean FGE / CR for each (alpha, beta):\n");
    let betas = [0.005, 0.01, 0.02, 0.05, 0.1];
    print!("| alpha \\ beta |");
    for b in betas {
        print!(" {b} |");
    }
    println!("\n|---|{}", "---:|".repeat(betas.len()));
    for alpha in [0.5, 1.0, 2.0, 4.0, 8.0] {
        print!("| {alpha} |");
        for beta in betas {
            let s = summarize(
                &episodes,
                &RolloutParams {
                    steps: 100,
                    rule: TimeRule::Stabilized { alpha, beta },
                },
            )?;
            print!(" {:.4} / {:.3} |", s.fge, s.cr);
        }
        println!();
    }
    Ok(())
}
