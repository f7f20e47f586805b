//! Draws a small floor plan, runs the cost-weighted geodesic from the free band around a sofa and
//! writes a picture of it.
//!
//! ```text
//! cargo run --release --example geodesic            # writes out/geodesic.png
//! cargo run --release --example geodesic -- my.png  # or any path
//! ```
//! Expected output (timings vary):
//! ```text
//! map 256x256: 5xxxx free cells, 1 sofa instance, 2xx goal-source cells
//! clearance (EDT) 0.xx ms, geodesic (Dijkstra) x.xx ms, smoothing + Sobel 0.xx ms
//! path from (20, 230) to the sofa: 2xx cells, 3xx.x px long, cost 3xx.x
//! wrote out/geodesic.png
//! ```
//! The picture: obstacles dark, free space shaded by the cost-weighted distance to the goal
//! (bright = near), the goal band red, the predecessor path from the start white.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use cofl::geom::connected_components::{Connectivity, instances_of};
use cofl::geom::dijkstra_grid::try_dijkstra_grid;
use cofl::geom::distance_transform::{distance_to_obstacles, distance_to_sources};
use cofl::geom::filters::{gaussian_filter, sobel_gradient};
use cofl::geom::math::PixelPoint;
use cofl::geom::rasterize::{
    fill_disc, fill_polygon, fill_rect, fill_rotated_rect, fill_thick_line,
};
use ndarray::Array2;

const N: usize = 256;
const FLOOR: u8 = 0;
const WALL: u8 = 1;
const SOFA: u8 = 2;
const TABLE: u8 = 3;
const PLANT: u8 = 4;

fn p(x: f64, y: f64) -> PixelPoint {
    PixelPoint::new(x, y)
}

/// A two-room flat with a corridor door, a sofa, a table and plants, as a label map.
fn floor_plan() -> Result<Array2<u8>> {
    let mut labels = Array2::from_elem((N, N), WALL);
    let mut v = labels.view_mut();
    fill_rect(&mut v, p(6.0, 6.0), p(250.0, 250.0), FLOOR)?;
    // Interior wall with a doorway.
    fill_thick_line(&mut v, p(140.0, 0.0), p(140.0, 110.0), 6.0, WALL)?;
    fill_thick_line(&mut v, p(140.0, 150.0), p(140.0, 256.0), 6.0, WALL)?;
    fill_thick_line(&mut v, p(140.0, 180.0), p(200.0, 180.0), 6.0, WALL)?;
    // Furniture.
    fill_rotated_rect(&mut v, p(200.0, 60.0), 34.0, 12.0, 0.15, SOFA)?;
    fill_rotated_rect(&mut v, p(70.0, 120.0), 22.0, 16.0, -0.4, TABLE)?;
    fill_polygon(
        &mut v,
        &[
            p(30.0, 200.0),
            p(60.0, 190.0),
            p(75.0, 225.0),
            p(40.0, 240.0),
        ],
        TABLE,
    )?;
    for (x, y) in [(20.0, 20.0), (120.0, 230.0), (230.0, 230.0), (170.0, 140.0)] {
        fill_disc(&mut v, p(x, y), 7.0, PLANT)?;
    }
    Ok(labels)
}

/// A perceptual-ish ramp from dark blue to yellow for t in [0, 1].
fn ramp(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let stops = [
        [48.0, 18.0, 59.0],
        [33.0, 145.0, 140.0],
        [253.0, 231.0, 37.0],
    ];
    let (a, b, s) = if t < 0.5 {
        (stops[0], stops[1], t * 2.0)
    } else {
        (stops[1], stops[2], t * 2.0 - 1.0)
    };
    [0, 1, 2].map(|k| (a[k] + (b[k] - a[k]) * s) as u8)
}

fn main() -> Result<()> {
    let out: PathBuf = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| "out/geodesic.png".into());
    let labels = floor_plan()?;
    let free = labels.mapv(|l| l == FLOOR);

    // Goal sources: the free band (3 px) around the sofa instance.
    let sofas = instances_of(&labels.view(), SOFA, Connectivity::Eight)?;
    let sofa = sofas.mask_of(1);
    let around_sofa = distance_to_sources(&sofa.view())?; // distance to the sofa, in pixels
    let sources = Array2::from_shape_fn((N, N), |c| free[c] && around_sofa[c] <= 3.0);

    let t0 = Instant::now();
    let clearance = distance_to_obstacles(&free.view())?;
    let t_edt = t0.elapsed();
    let cost = clearance.mapv(|d| 1.0 + 4.0 * (8.0 - d).max(0.0));
    let t1 = Instant::now();
    let geo = try_dijkstra_grid(&free.view(), &cost.view(), &sources.view())?;
    let t_dij = t1.elapsed();
    let potential = geo
        .dist
        .mapv(|d| if d.is_finite() { d as f32 } else { 0.0 });
    let t2 = Instant::now();
    let smooth = gaussian_filter(&potential.view(), 2.0)?;
    let (_gx, _gy) = sobel_gradient(&smooth.view())?;
    let t_filt = t2.elapsed();

    println!(
        "map {N}x{N}: {} free cells, {} sofa instance, {} goal-source cells",
        free.iter().filter(|&&f| f).count(),
        sofas.components.len(),
        sources.iter().filter(|&&s| s).count()
    );
    println!(
        "clearance (EDT) {:.2} ms, geodesic (Dijkstra) {:.2} ms, smoothing + Sobel {:.2} ms",
        t_edt.as_secs_f64() * 1e3,
        t_dij.as_secs_f64() * 1e3,
        t_filt.as_secs_f64() * 1e3
    );
    let start = (230, 20);
    let path = geo.path_to_source(start);
    anyhow::ensure!(!path.is_empty(), "the start cannot reach the sofa");
    let length = geo.path_length_along_pred()[start];
    println!(
        "path from ({}, {}) to the sofa: {} cells, {length:.1} px long, cost {:.1}",
        start.1,
        start.0,
        path.len(),
        geo.dist[start]
    );

    let dmax = geo
        .dist
        .iter()
        .filter(|d| d.is_finite())
        .fold(0.0f64, |a, &b| a.max(b));
    let mut img = image::RgbImage::new(N as u32, N as u32);
    for ((r, c), &l) in labels.indexed_iter() {
        let px = if sources[[r, c]] {
            [220, 40, 40]
        } else if l != FLOOR {
            [
                [40, 40, 40],
                [40, 40, 40],
                [110, 70, 60],
                [90, 80, 50],
                [40, 90, 40],
            ][l as usize]
        } else if geo.dist[[r, c]].is_finite() {
            ramp(1.0 - (geo.dist[[r, c]] / dmax) as f32)
        } else {
            [80, 80, 80]
        };
        img.put_pixel(c as u32, r as u32, image::Rgb(px));
    }
    for &(r, c) in &path {
        img.put_pixel(c as u32, r as u32, image::Rgb([255, 255, 255]));
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    // Write to a temporary file and rename, so a failed run leaves nothing half-written.
    let tmp = out.with_extension("png.tmp");
    img.save_with_format(&tmp, image::ImageFormat::Png)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &out).with_context(|| format!("renaming to {}", out.display()))?;
    println!("wrote {}", out.display());
    Ok(())
}
