//! Criterion bench of the whole annotation pipeline at 224² (one (map, target) per iteration,
//! single thread) and the batch throughput with rayon, with mimalloc as the global allocator (as
//! the `cofl` binary uses). `annotate_system_alloc` is the same with the platform allocator.
//!
//! ```text
//! cargo bench -p cofl-annotate --bench annotate --bench annotate_system_alloc
//! ```
//! With `COFL_BENCH_MAPS=DIR` the bench map is also written to `DIR/apartment224.npy` (u16 label
//! indices, mpcat40) so that `tools/bench_annotate.sh` can time the Python reference on it.

#![allow(clippy::unwrap_used)] // a bench on fixed, valid input

mod common;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn bench(c: &mut criterion::Criterion) {
    common::bench(c, "mimalloc");
}

criterion::criterion_group!(benches, bench);
criterion::criterion_main!(benches);
