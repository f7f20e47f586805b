//! The annotation bench of `annotate.rs` with the platform's allocator.
//!
//! ```text
//! cargo bench -p cofl-annotate --bench annotate_system_alloc
//! ```

#![allow(clippy::unwrap_used)] // a bench on fixed, valid input

mod common;

fn bench(c: &mut criterion::Criterion) {
    common::bench(c, "system");
}

criterion::criterion_group!(benches, bench);
criterion::criterion_main!(benches);
