//! The body of the annotation benches, shared by `annotate` (mimalloc, as the `cofl` binary) and
//! `annotate_system_alloc` (the platform allocator).

use std::hint::black_box;

use cofl_annotate::demo::apartment;
use cofl_annotate::{AnnotateParams, LabelMap, TargetSpec, annotate};
use criterion::{Criterion, Throughput};
use rayon::prelude::*;

const TARGETS: [&str; 5] = ["sofa", "bed", "table", "chair", "cabinet"];

/// Bench the pipeline; `alloc` names the allocator in the bench ids.
pub fn bench(c: &mut Criterion, alloc: &str) {
    let labels = LabelMap::mpcat40();
    let params = AnnotateParams::default();
    let map = apartment(224, 7);
    if let Ok(dir) = std::env::var("COFL_BENCH_MAPS") {
        std::fs::create_dir_all(&dir).unwrap();
        ndarray_npy::write_npy(format!("{dir}/apartment224.npy"), &map).unwrap();
    }
    let mut g = c.benchmark_group(format!("annotate224_{alloc}"));
    for target in ["sofa", "chair"] {
        let spec = TargetSpec::category(target);
        g.bench_function(format!("single_thread/{target}"), |b| {
            b.iter(|| annotate(black_box(&map.view()), &labels, &spec, &params).unwrap())
        });
    }
    // 20 (map, target) pairs on the rayon pool (all cores).
    let maps: Vec<_> = (0..4).map(|seed| apartment(224, seed)).collect();
    let jobs: Vec<(usize, &str)> = (0..maps.len())
        .flat_map(|m| TARGETS.iter().map(move |&t| (m, t)))
        .collect();
    g.throughput(Throughput::Elements(jobs.len() as u64));
    g.bench_function(
        format!(
            "rayon_batch{}/{}_threads",
            jobs.len(),
            rayon::current_num_threads()
        ),
        |b| {
            b.iter(|| {
                jobs.par_iter()
                    .map(|&(m, t)| {
                        annotate(&maps[m].view(), &labels, &TargetSpec::category(t), &params)
                            .unwrap()
                            .goal
                            .source_count()
                    })
                    .sum::<usize>()
            })
        },
    );
    g.finish();
}
