//! Pictures of what each annotation parameter does, on the demo apartment: for each of `band`,
//! `rho_safe`, `lambda_safe`, `w_obs` and `sigma`, three values side by side (the default in the
//! middle), each with the flow field, the goal band and reference trajectories from fixed starts.
//!
//! ```text
//! cargo run --release --example annotate_params            # writes out/annotate_params/*.png
//! cargo run --release --example annotate_params -- DIR     # or into DIR
//! ```
//! It also prints, for each setting, the mean clearance along the trajectories and where a
//! rollout of the field (plain Euler on the raster, 400 steps) ends relative to the goal band.

use std::path::PathBuf;

use anyhow::Result;
use cofl::annotate::demo::apartment;
use cofl::annotate::{AnnotateParams, Annotation, LabelMap, TargetSpec, annotate};
use cofl::geom::bilinear::VectorSampler;
use cofl::io::write_png;
use cofl::render::{FlowStyle, Overlay, colorize_semantic, render};
use image::RgbImage;

const N: usize = 224;
const STARTS: [[f64; 2]; 3] = [[0.1, 0.9], [0.3, 0.1], [0.9, 0.55]];

/// Follow the field with a small fixed Euler step in pixel units until it stalls; return the final
/// distance (px) to the nearest goal source.
fn settle_distance(ann: &Annotation, start: [f64; 2]) -> Result<f64> {
    let (h, w) = ann.shape();
    let sampler = VectorSampler::new(ann.flow.view())?;
    let mut p = [start[0] as f32, start[1] as f32];
    for _ in 0..4000 {
        let v = sampler.sample(p);
        // Direction in pixel units, step of 0.25 px, scaled down as D_pix vanishes.
        let (dx, dy) = (v[0] * w as f32, v[1] * h as f32);
        let m = dx.hypot(dy);
        if m < 1e-6 {
            break;
        }
        let step = 0.25f32.min(m);
        p = [
            (p[0] + step * dx / m / w as f32).clamp(0.0, 1.0),
            (p[1] + step * dy / m / h as f32).clamp(0.0, 1.0),
        ];
    }
    let (px, py) = (f64::from(p[0]) * w as f64, f64::from(p[1]) * h as f64);
    let mut best = f64::INFINITY;
    for ((r, c), &s) in ann.goal.sources.indexed_iter() {
        if s {
            best = best.min((c as f64 - px).hypot(r as f64 - py));
        }
    }
    Ok(best)
}

fn panel(ann: &Annotation, background: &RgbImage) -> Result<RgbImage> {
    let trajectories = STARTS
        .iter()
        .map(|&s| ann.trajectory_from(s, 100).map(|t| t.points))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(render(
        background,
        &Overlay {
            flow: Some(ann.flow.clone()),
            free: Some(ann.free.clone()),
            sources: Some(ann.goal.sources.clone()),
            trajectories,
            style: FlowStyle::Arrows,
            scale: 2,
            step: 8,
        },
    ))
}

fn main() -> Result<()> {
    let dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("out/annotate_params"));
    let labels = LabelMap::mpcat40();
    let map = apartment(N, 7);
    let background = colorize_semantic(&map.view(), &labels);
    let target = TargetSpec::category("sofa");
    let d = AnnotateParams::default();
    type Set = fn(&mut AnnotateParams, f64);
    let sweeps: [(&str, [f64; 3], Set); 5] = [
        ("band", [1.0, d.band, 5.0], |p, v| p.band = v),
        ("rho_safe", [0.0, d.rho_safe, 12.0], |p, v| p.rho_safe = v),
        ("lambda_safe", [0.2, d.lambda_safe, 5.0], |p, v| {
            p.lambda_safe = v
        }),
        ("w_obs", [1.0, d.w_obs, 100.0], |p, v| p.w_obs = v),
        ("sigma", [0.0, d.sigma, 3.0], |p, v| p.sigma = v),
    ];
    for (name, values, set) in sweeps {
        let mut panels = Vec::new();
        for v in values {
            let mut p = d.clone();
            set(&mut p, v);
            let ann = annotate(&map.view(), &labels, &target, &p)?;
            let mut clearance = 0.0;
            let mut count = 0.0;
            let mut settle = Vec::new();
            for &s in &STARTS {
                let t = ann.trajectory_from(s, 100)?;
                for &c in &t.raw {
                    clearance += ann.d_free[c];
                    count += 1.0;
                }
                settle.push(settle_distance(&ann, s)?);
            }
            println!(
                "{name:>12} = {v:<5}: mean clearance along paths {:.2} px, field settles {:.1} / {:.1} / {:.1} px from the goal band, {} sources",
                clearance / count,
                settle[0],
                settle[1],
                settle[2],
                ann.goal.source_count()
            );
            panels.push(panel(&ann, &background)?);
        }
        let (pw, ph) = (panels[0].width(), panels[0].height());
        let mut sheet = RgbImage::from_pixel(pw * 3 + 16, ph, image::Rgb([255, 255, 255]));
        for (i, p) in panels.iter().enumerate() {
            image::imageops::replace(&mut sheet, p, i64::from(i as u32 * (pw + 8)), 0);
        }
        let path = dir.join(format!("{name}.png"));
        write_png(&path, &sheet)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
