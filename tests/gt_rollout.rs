//! The ground-truth field rolled out from the annotated start reaches the goal: on 240 random
//! floor plans annotated by cofl-annotate (`cofl::gt_eval`), each of the paper's three time rules
//! (Table VII) is scored with cofl-metrics. The default (stabilized) rule must reach mean
//! FGE ≤ 0.02 and CR ≤ 0.05. Run with `--nocapture` for the table (recorded in BENCHMARKS.md;
//! `cargo run --release --example rollout_rules` prints it with the (α, β) study).
#![allow(clippy::unwrap_used)]

use cofl::annotate::LabelMap;
use cofl::gt_eval::{random_episode, summarize};
use cofl::rollout::{RolloutParams, TimeRule};

#[test]
fn ground_truth_rollout_reaches_the_goal() {
    let labels = LabelMap::mpcat40();
    let episodes: Vec<_> = (0..240)
        .filter_map(|s| random_episode(s, &labels).unwrap())
        .collect();
    assert!(episodes.len() >= 200, "only {} episodes", episodes.len());
    println!("| rule | FGE | CR | Curv | PLR |");
    println!("|---|---:|---:|---:|---:|");
    let mut rows = Vec::new();
    for rule in [
        TimeRule::default(),
        TimeRule::InverseTime,
        TimeRule::UnitSpeed,
    ] {
        let s = summarize(&episodes, &RolloutParams { steps: 100, rule }).unwrap();
        println!(
            "| {rule} | {:.4} | {:.3} | {:.3} | {:.3} |",
            s.fge, s.cr, s.curv, s.plr
        );
        rows.push(s);
    }
    let (d, unit) = (&rows[0], &rows[2]);
    assert!(d.fge <= 0.02, "default rule: mean FGE {}", d.fge);
    assert!(d.cr <= 0.05, "default rule: mean CR {}", d.cr);
    // As in the paper's Table VII, unit speed cannot slow down near the goal: it oscillates there.
    assert!(
        unit.curv > 5.0 * d.curv && unit.plr > d.plr,
        "{unit:?} vs {d:?}"
    );
}
