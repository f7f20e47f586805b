//! Criterion benches of the cofl-geom kernels at 224² and 512², on a free map and a cluttered map.
//!
//! ```text
//! cargo bench -p cofl-geom --bench geom
//! ```
//! With `COFL_BENCH_MAPS=DIR` the maps are also written to `DIR/{name}_free.npy` (u8, 1 = free),
//! `{name}_cost.npy` (f32), `{name}_sources.npy` (u8) and `{name}_field.npy` (f32) so that
//! `tools/bench_geom.sh` can time the Python peers (scipy, scikit-image) on the very same input.

#![allow(clippy::unwrap_used)] // a bench on fixed, valid input

use std::hint::black_box;

use cofl_geom::dijkstra_grid::try_dijkstra_grid;
use cofl_geom::distance_transform::distance_to_obstacles;
use cofl_geom::filters::{gaussian_filter, sobel_gradient};
use cofl_geom::math::PixelPoint;
use cofl_geom::rasterize::{fill_disc, fill_rect, fill_rotated_rect, fill_thick_line};
use criterion::{Criterion, criterion_group, criterion_main};
use ndarray::Array2;

/// Safety-band parameters of the bench cost map `1 + λ·[ρ − D_free]₊`.
const LAMBDA_SAFE: f32 = 2.0;
const RHO_SAFE: f32 = 6.0;
/// σ of the bench Gaussian, in pixels.
const SIGMA: f64 = 2.0;

/// A tiny deterministic generator so the maps need no dependency.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A map of size `n×n`: walls around the border and, when `cluttered`, two interior walls with
/// doorways and furniture-sized rectangles and discs.
fn make_map(n: usize, cluttered: bool) -> Array2<bool> {
    let mut free = Array2::from_elem((n, n), false);
    let s = n as f64;
    let t = (s / 112.0).max(1.0) * 2.0; // wall thickness
    fill_rect(
        &mut free.view_mut(),
        PixelPoint::new(t, t),
        PixelPoint::new(s - t, s - t),
        true,
    )
    .unwrap();
    if cluttered {
        let mut v = free.view_mut();
        let mid = s * 0.45;
        fill_thick_line(
            &mut v,
            PixelPoint::new(0.0, mid),
            PixelPoint::new(s * 0.3, mid),
            t,
            false,
        )
        .unwrap();
        fill_thick_line(
            &mut v,
            PixelPoint::new(s * 0.42, mid),
            PixelPoint::new(s, mid),
            t,
            false,
        )
        .unwrap();
        fill_thick_line(
            &mut v,
            PixelPoint::new(mid, mid),
            PixelPoint::new(mid, s * 0.75),
            t,
            false,
        )
        .unwrap();
        let mut rng = Lcg(0x5eed_c0f1);
        let count = (s * s / 2500.0) as usize;
        for _ in 0..count {
            let c = PixelPoint::new(rng.next() * s, rng.next() * s);
            if rng.next() < 0.6 {
                let (hx, hy) = (2.0 + rng.next() * s / 25.0, 2.0 + rng.next() * s / 25.0);
                fill_rotated_rect(&mut v, c, hx, hy, rng.next() * std::f64::consts::PI, false)
                    .unwrap();
            } else {
                fill_disc(&mut v, c, 1.5 + rng.next() * s / 40.0, false).unwrap();
            }
        }
    }
    free
}

struct Case {
    name: String,
    free: Array2<bool>,
    cost: Array2<f32>,
    sources: Array2<bool>,
    field: Array2<f32>,
}

fn make_case(n: usize, cluttered: bool) -> Case {
    let mut free = make_map(n, cluttered);
    // Goal sources: a small disc in the lower right quadrant, carved free.
    let goal = PixelPoint::new(n as f64 * 0.8, n as f64 * 0.8);
    let mut sources = Array2::from_elem((n, n), false);
    fill_disc(&mut sources.view_mut(), goal, n as f64 / 60.0, true).unwrap();
    free.zip_mut_with(&sources, |f, &s| *f |= s);
    let d = distance_to_obstacles(&free.view()).unwrap();
    let cost = d.mapv(|v| 1.0 + LAMBDA_SAFE * (RHO_SAFE - v).max(0.0));
    let field = d.mapv(|v| v.min(1e3));
    let name = format!("{}{n}", if cluttered { "clutter" } else { "free" });
    Case {
        name,
        free,
        cost,
        sources,
        field,
    }
}

fn write_maps(cases: &[Case]) {
    let Ok(dir) = std::env::var("COFL_BENCH_MAPS") else {
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    std::fs::create_dir_all(&dir).unwrap();
    for c in cases {
        let u8s = |m: &Array2<bool>| m.mapv(|b| b as u8);
        ndarray_npy::write_npy(dir.join(format!("{}_free.npy", c.name)), &u8s(&c.free)).unwrap();
        ndarray_npy::write_npy(
            dir.join(format!("{}_sources.npy", c.name)),
            &u8s(&c.sources),
        )
        .unwrap();
        ndarray_npy::write_npy(dir.join(format!("{}_cost.npy", c.name)), &c.cost).unwrap();
        ndarray_npy::write_npy(dir.join(format!("{}_field.npy", c.name)), &c.field).unwrap();
    }
}

fn bench(c: &mut Criterion) {
    let cases: Vec<Case> = [224, 512]
        .iter()
        .flat_map(|&n| [make_case(n, false), make_case(n, true)])
        .collect();
    write_maps(&cases);
    for case in &cases {
        let mut g = c.benchmark_group(case.name.clone());
        g.bench_function("edt", |b| {
            b.iter(|| distance_to_obstacles(black_box(&case.free.view())).unwrap())
        });
        g.bench_function("dijkstra", |b| {
            b.iter(|| {
                try_dijkstra_grid(
                    black_box(&case.free.view()),
                    &case.cost.view(),
                    &case.sources.view(),
                )
                .unwrap()
            })
        });
        g.bench_function("gaussian_sobel", |b| {
            b.iter(|| {
                let s = gaussian_filter(black_box(&case.field.view()), SIGMA).unwrap();
                sobel_gradient(&s.view()).unwrap()
            })
        });
        g.finish();
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(40).measurement_time(std::time::Duration::from_secs(2)).warm_up_time(std::time::Duration::from_millis(500));
    targets = bench
}
criterion_main!(benches);
