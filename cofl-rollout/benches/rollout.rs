//! Criterion benches of the rollout: 1000 starts × 100 Euler steps on a 224² ground-truth field
//! (the raster directly, and through dense and lazy query grids), and the node counts of lazy vs
//! dense grids for g̃ ∈ {50, 100, 200}.
//!
//! ```text
//! cargo bench -p cofl-rollout --bench rollout
//! ```
//! The node counts are printed to stderr before the timings.

#![allow(clippy::unwrap_used)] // a bench on fixed, valid input

use std::hint::black_box;

use cofl_annotate::demo::apartment;
use cofl_annotate::{AnnotateParams, LabelMap, TargetSpec, annotate};
use cofl_rollout::{DenseGrid, LazyGrid, RasterField, RolloutParams, rollout};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;

fn bench(c: &mut Criterion) {
    let labels = LabelMap::mpcat40();
    let map = apartment(224, 7);
    let ann = annotate(
        &map.view(),
        &labels,
        &TargetSpec::category("sofa"),
        &AnnotateParams::default(),
    )
    .unwrap();
    let field = RasterField::new(ann.flow.view()).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let starts: Vec<[f64; 2]> = (0..1000)
        .map(|_| {
            let (r, c) = ann.sample_start(&mut rng).unwrap();
            [c as f64 / 224.0, r as f64 / 224.0]
        })
        .collect();
    let params = RolloutParams::default();

    for g in [50, 100, 200] {
        for n in [1, 10, 1000] {
            let mut lazy = LazyGrid::new(field.clone(), g).unwrap();
            rollout(&mut lazy, &starts[..n], &params).unwrap();
            eprintln!(
                "grid {g}x{g}: {n} start(s) x 100 steps -> lazy evaluates {} of {} nodes ({:.1} %) in {} batches",
                lazy.evaluated_nodes(),
                g * g,
                100.0 * lazy.evaluated_nodes() as f64 / (g * g) as f64,
                lazy.batches()
            );
        }
    }

    let mut group = c.benchmark_group("rollout224");
    group.bench_function("raster/1000x100", |b| {
        let mut f = field.clone();
        b.iter(|| rollout(&mut f, black_box(&starts), &params).unwrap())
    });
    group.bench_function("raster/1x100", |b| {
        let mut f = field.clone();
        b.iter(|| rollout(&mut f, black_box(&starts[..1]), &params).unwrap())
    });
    for g in [50, 100, 200] {
        group.bench_function(format!("dense{g}_build_and_rollout/1000x100"), |b| {
            let mut base = field.clone();
            b.iter(|| {
                let mut d = DenseGrid::new(&mut base, g).unwrap();
                rollout(&mut d, black_box(&starts), &params).unwrap()
            })
        });
        group.bench_function(format!("lazy{g}_rollout/1x100"), |b| {
            let mut base = field.clone();
            b.iter(|| {
                let mut l = LazyGrid::new(&mut base, g).unwrap();
                rollout(&mut l, black_box(&starts[..1]), &params).unwrap()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
