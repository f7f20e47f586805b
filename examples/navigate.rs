//! The shipped tiny CoFL model (`models/cofl-tiny/`) on the shipped BEV image
//! (`assets/example_bev.png`, a procedural room no training scene contains): one instruction,
//! a few starts, trajectories from the lazy query grid, latency, and a picture.
//!
//! ```text
//! cargo run --release --example navigate                     # writes out/navigate.png
//! cargo run --release --example navigate -- "go to the bed"  # another instruction
//! ```
//! Expected output (latencies vary with the machine):
//! ```text
//! instruction: "can you get to the front side of the couch?"
//!   start (0.45, 0.52) -> end (0.544, 0.560)
//!   start (0.15, 0.85) -> end (0.608, 0.451)
//!   start (0.85, 0.15) -> end (0.381, 0.412)
//!   start (0.50, 0.90) -> end (0.608, 0.443)
//!   annotated goal (0.201, 0.393); final goal error from the example's start 0.382
//! latency for 4 starts (median of 5): context 6.19 ms + rollout 35.90 ms = 42.09 ms; 567 of 10000 grid nodes decoded
//! wrote out/navigate.png
//! ```

use std::path::PathBuf;

use anyhow::Result;
use cofl::checkpoint::{shipped_checkpoint_dir, shipped_example};
use cofl::navigate_job::{NavigateJob, run_navigate};
use cofl::rollout::RolloutParams;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> Result<()> {
    let ex = shipped_example();
    let instruction = std::env::args().nth(1).unwrap_or(ex.instruction.clone());
    let out = PathBuf::from("out");
    std::fs::create_dir_all(&out)?;
    let starts = vec![ex.start, [0.15, 0.85], [0.85, 0.15], [0.5, 0.9]];
    let job = NavigateJob {
        checkpoint: shipped_checkpoint_dir(),
        image: ex.image.clone(),
        instruction: instruction.clone(),
        starts: starts.clone(),
        grid: 100,
        rollout: RolloutParams::default(),
        dense: false,
        halo: cofl::methods::DEFAULT_HALO,
        repeat: 5,
        render: Some(out.join("navigate.png")),
        json: None,
    };
    let r = run_navigate(&job)?;
    println!("instruction: {instruction:?}");
    for (s, t) in starts.iter().zip(&r.trajectories) {
        let end = t[t.len() - 1];
        println!(
            "  start ({:.2}, {:.2}) -> end ({:.3}, {:.3})",
            s[0], s[1], end[0], end[1]
        );
    }
    if instruction == ex.instruction {
        // The reference trajectory of the example's annotation, for comparison.
        let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(
            ex.image.with_file_name("example.json"),
        )?)?;
        if let Some(goal) = meta["reference_trajectory"]
            .as_array()
            .and_then(|a| a.last())
        {
            let (gx, gy) = (
                goal[0].as_f64().unwrap_or(0.0),
                goal[1].as_f64().unwrap_or(0.0),
            );
            let end = r.trajectories[0][r.trajectories[0].len() - 1];
            println!(
                "  annotated goal ({gx:.3}, {gy:.3}); final goal error from the example's start {:.3}",
                ((end[0] - gx).powi(2) + (end[1] - gy).powi(2)).sqrt()
            );
        }
    }
    println!(
        "latency for {} starts (median of {}): context {:.2} ms + rollout {:.2} ms = {:.2} ms; {} of {} grid nodes decoded",
        starts.len(),
        job.repeat,
        r.latency.context_ms,
        r.latency.rollout_ms,
        r.latency.total_ms,
        r.evaluated_nodes,
        job.grid * job.grid
    );
    println!("wrote {}", out.join("navigate.png").display());
    Ok(())
}
