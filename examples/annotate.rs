//! The annotator end to end on the built-in demo apartment: synthesise an instruction for a random
//! target, parse it back into a target, annotate the map (Algorithm 1 of the paper) and draw the
//! ground-truth flow field with reference trajectories.
//!
//! ```text
//! cargo run --release --example annotate                 # writes out/annotate.png
//! cargo run --release --example annotate -- SEED OUT.png
//! ```
//! Expected output (instruction and timings vary with the seed and machine):
//! ```text
//! instruction: "please navigate to the left side of the sofa"
//!   parsed: category sofa, side left, instance 0
//! annotated 224x224 in 4.1 ms (goal 0.3, geodesic 2.6, repulsion 0.3, flow 0.8): 41 sources, ...
//! wrote out/annotate.png
//! ```

use std::path::PathBuf;

use anyhow::Result;
use cofl::annotate::demo::apartment;
use cofl::annotate::instruction::synthesize;
use cofl::annotate::{
    AnnotateParams, LabelMap, Side, annotate, goal::find_instances, target_from_instruction,
    vocabulary_for,
};
use cofl::io::write_png;
use cofl::render::{FlowStyle, Overlay, colorize_semantic, render};
use rand::{RngExt, SeedableRng};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(1);
    let out = args
        .next()
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("out/annotate.png"));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let labels = LabelMap::mpcat40();
    let map = apartment(224, seed);

    // An instruction in the paper's register, with its structured meaning.
    let vocab = vocabulary_for(&labels)?;
    let categories = ["sofa", "bed", "table", "chair", "cabinet", "plant"];
    let category = categories[rng.random_range(0..categories.len())];
    let (_, instances, _) = find_instances(&map.view(), &labels, category)?;
    let centroids: Vec<[f64; 2]> = instances.iter().map(|i| i.centroid).collect();
    let instance = rng.random_range(0..centroids.len());
    let side = [
        None,
        Some(Side::Left),
        Some(Side::Right),
        Some(Side::Top),
        Some(Side::Bottom),
    ][rng.random_range(0..5)];
    let instruction = synthesize(&vocab, category, &centroids, instance, side, &mut rng)?;
    println!("instruction: {:?}", instruction.text);

    // Back from text to a target, then the annotation.
    let (target, _) = target_from_instruction(&map.view(), &labels, &instruction.text)?;
    println!(
        "  parsed: category {}, side {}, instance {}",
        target.category,
        target.side.map_or("any", Side::as_str),
        target.instance.map_or("any".into(), |k| k.to_string())
    );
    let params = AnnotateParams::default();
    let ann = annotate(&map.view(), &labels, &target, &params)?;
    let t = &ann.timings;
    println!(
        "annotated 224x224 in {:.1} ms (goal {:.1}, geodesic {:.1}, repulsion {:.1}, flow {:.1}): \
         {} sources, {} reachable pixels",
        t.total_ms,
        t.goal_ms,
        t.geodesic_ms,
        t.repulsion_ms,
        t.flow_ms,
        ann.goal.source_count(),
        ann.reachable_count()
    );
    let trajectories = (0..4)
        .map(|_| ann.sample_trajectory(&mut rng).map(|t| t.points))
        .collect::<Result<Vec<_>, _>>()?;
    let img = render(
        &colorize_semantic(&map.view(), &labels),
        &Overlay {
            flow: Some(ann.flow.clone()),
            free: Some(ann.free.clone()),
            sources: Some(ann.goal.sources.clone()),
            trajectories,
            style: FlowStyle::Arrows,
            scale: 4,
            step: 8,
        },
    );
    write_png(&out, &img)?;
    println!("wrote {}", out.display());
    Ok(())
}
