//! From a semantic map built in code to a flow field and a picture: a 96×128 living room in mpcat40
//! labels (walls, a partition with a doorway, a sofa, a table with two chairs, a cabinet, a plant),
//! an instruction parsed into a target, the paper's annotation with the default
//! `AnnotateParams`, reference trajectories (one from a fixed start, one from a sampled start) and
//! a PNG of the field, the goal band and the trajectories under `std::env::temp_dir()`.
//!
//! ```text
//! cargo run --release --example annotate_map
//! cargo run --release --example annotate_map -- "go to the chair on the right"
//! ```
//! Expected output (timings vary with the machine):
//! ```text
//! map: 96x128 pixels, 8 labels in use, free fraction 0.782
//! instruction: "go to the left side of the sofa"
//!   parsed: category sofa, side left, descriptor none, instance 0
//! annotated in 1.7 ms (goal 0.1, geodesic 1.1, repulsion 0.1, flow 0.4)
//!   goal pixels 24, reachable pixels 9608 of 9608 free
//! trajectory from (0.10, 0.85): 100 points, 92.4 px, ends at (0.609, 0.240)
//! trajectory from sampled start (0.12, 0.24): 100 points, 80.0 px, ends at (0.609, 0.240)
//! wrote /tmp/cofl_annotate_map.png (768x576) in 21.8 ms total
//! ```

use std::time::Instant;

use anyhow::{Context, Result};
use cofl::annotate::demo::label::{CABINET, CHAIR, DOOR, FLOOR, PLANT, SOFA, TABLE, WALL};
use cofl::annotate::{AnnotateParams, LabelMap, Side, annotate, target_from_instruction};
use cofl::geom::math::PixelPoint;
use cofl::geom::rasterize::{fill_disc, fill_rect, fill_thick_line};
use cofl::io::write_png;
use cofl::render::{FlowStyle, Overlay, colorize_semantic, render};
use ndarray::Array2;
use rand::SeedableRng;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Map height and width in pixels.
const H: usize = 96;
const W: usize = 128;

/// A living room with a hall on the left, in mpcat40 labels (pixel coordinates: x right, y down).
fn living_room() -> Result<Array2<u16>> {
    let p = PixelPoint::new;
    let mut m = Array2::from_elem((H, W), WALL);
    let mut v = m.view_mut();
    let (w, h) = (W as f64, H as f64);
    // Floor inside a 3-pixel outer wall.
    fill_rect(&mut v, p(3.0, 3.0), p(w - 3.0, h - 3.0), FLOOR)?;
    // A partition at x = 40 with a doorway between y = 40 and y = 58.
    fill_thick_line(&mut v, p(40.0, 0.0), p(40.0, 40.0), 3.0, WALL)?;
    fill_thick_line(&mut v, p(40.0, 58.0), p(40.0, h), 3.0, WALL)?;
    fill_rect(&mut v, p(38.5, 40.0), p(41.5, 58.0), DOOR)?;
    // The sofa along the top wall; a table in front of it with two chairs.
    fill_rect(&mut v, p(80.0, 12.0), p(112.0, 24.0), SOFA)?;
    fill_rect(&mut v, p(84.0, 46.0), p(106.0, 60.0), TABLE)?;
    fill_rect(&mut v, p(74.0, 49.0), p(80.0, 57.0), CHAIR)?;
    fill_rect(&mut v, p(110.0, 49.0), p(116.0, 57.0), CHAIR)?;
    // A cabinet in the hall and a plant in the living room's corner.
    fill_rect(&mut v, p(3.0, 10.0), p(12.0, 34.0), CABINET)?;
    fill_disc(&mut v, p(116.0, 84.0), 5.0, PLANT)?;
    Ok(m)
}

fn main() -> Result<()> {
    let t0 = Instant::now();
    let text = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "go to the left side of the sofa".to_string());
    let labels = LabelMap::mpcat40();
    let map = living_room()?;
    let free = labels.free_mask(&map.view())?;
    let free_count = free.iter().filter(|&&f| f).count();
    let mut in_use: Vec<u16> = map.iter().copied().collect();
    in_use.sort_unstable();
    in_use.dedup();
    println!(
        "map: {H}x{W} pixels, {} labels in use, free fraction {:.3}",
        in_use.len(),
        free_count as f64 / (H * W) as f64
    );

    // Text → target: category and side from the words, the instance from the map.
    let (target, meaning) = target_from_instruction(&map.view(), &labels, &text)?;
    println!("instruction: {text:?}");
    println!(
        "  parsed: category {}, side {}, descriptor {}, instance {}",
        meaning.category,
        meaning.side.map_or("any", Side::as_str),
        meaning
            .descriptor
            .as_ref()
            .map_or("none".into(), |d| format!("{d:?}")),
        target.instance.map_or("any".into(), |k| k.to_string())
    );

    // Stages 1–5 of Algorithm 1 with the default parameters.
    let params = AnnotateParams::default();
    let ann = annotate(&map.view(), &labels, &target, &params)?;
    let t = &ann.timings;
    println!(
        "annotated in {:.1} ms (goal {:.1}, geodesic {:.1}, repulsion {:.1}, flow {:.1})",
        t.total_ms, t.goal_ms, t.geodesic_ms, t.repulsion_ms, t.flow_ms
    );
    println!(
        "  goal pixels {}, reachable pixels {} of {free_count} free",
        ann.goal.source_count(),
        ann.reachable_count()
    );

    // Stage 6: reference trajectories, one from a fixed start in the hall, one sampled.
    let fixed = ann.trajectory_from([0.1, 0.85], params.points)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let sampled = ann.sample_trajectory(&mut rng)?;
    let (r, c) = sampled.start_cell;
    let sampled_from = format!(
        "sampled start ({:.2}, {:.2})",
        c as f64 / W as f64,
        r as f64 / H as f64
    );
    for (from, traj) in [("(0.10, 0.85)", &fixed), (sampled_from.as_str(), &sampled)] {
        let end = traj.points.last().context("a trajectory has points")?;
        println!(
            "trajectory from {from}{}: {} points, {:.1} px, ends at ({:.3}, {:.3})",
            if traj.snapped { " (snapped)" } else { "" },
            traj.points.len(),
            traj.length_px,
            end[0],
            end[1]
        );
    }

    // Field (arrows coloured by magnitude), goal band (magenta) and both trajectories.
    let img = render(
        &colorize_semantic(&map.view(), &labels),
        &Overlay {
            flow: Some(ann.flow.clone()),
            free: Some(ann.free.clone()),
            sources: Some(ann.goal.sources.clone()),
            trajectories: vec![fixed.points, sampled.points],
            style: FlowStyle::Arrows,
            scale: 6,
            step: 6,
        },
    );
    let out = std::env::temp_dir().join("cofl_annotate_map.png");
    write_png(&out, &img)?;
    println!(
        "wrote {} ({}x{}) in {:.1} ms total",
        out.display(),
        img.width(),
        img.height(),
        t0.elapsed().as_secs_f64() * 1e3
    );
    Ok(())
}
