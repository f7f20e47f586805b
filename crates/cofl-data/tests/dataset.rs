//! The dataset pipeline end to end on a small configuration: determinism, shards + merge = one
//! run, resuming, scene-wise splits, reachable targets, the loader and the on-disk round trip.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use cofl_annotate::{LabelMap, annotate};
use cofl_data::dataset::{Shard, SynthConfig, merge, read_manifest, read_samples, synth};
use cofl_data::loader::{Dataset, LoaderConfig, Split, read_semantic};
use cofl_data::sampler::QuerySampler;

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("dataset")
        .join(name);
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn small() -> SynthConfig {
    let mut c = SynthConfig {
        scenes: 4,
        seed: 7,
        val_fraction: 0.5,
        ..SynthConfig::default()
    };
    c.render.size = 96;
    c.render.oblique_views = 1;
    c.samples.per_view = 2;
    c.samples.min_target_pixels = 10;
    c
}

/// Every file under `dir` (relative path → bytes), for byte-for-byte comparisons.
fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, d: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

#[test]
fn synthesis_is_deterministic_and_shards_merge_into_the_single_run() {
    let cfg = small();
    let (a, b) = (scratch("single_a"), scratch("single_b"));
    let m = synth(&a, &cfg, Shard::ALL, &|_, _| {}).unwrap();
    synth(&b, &cfg, Shard::ALL, &|_, _| {}).unwrap();
    assert_eq!(tree(&a), tree(&b), "same seed, same bytes");
    assert_eq!(m.counts.scenes, 4);
    assert!(m.counts.samples > 0);

    let shards: Vec<PathBuf> = (0..3).map(|k| scratch(&format!("shard{k}"))).collect();
    for (k, dir) in shards.iter().enumerate() {
        synth(dir, &cfg, Shard { index: k, count: 3 }, &|_, _| {}).unwrap();
        assert!(read_manifest(dir).unwrap().shard.is_some());
    }
    let merged = scratch("merged");
    merge(&merged, &shards).unwrap();
    assert_eq!(tree(&a), tree(&merged), "shards + merge = single run");
}

#[test]
fn an_interrupted_run_resumes() {
    let cfg = small();
    let dir = scratch("resume");
    synth(&dir, &cfg, Shard::ALL, &|_, _| {}).unwrap();
    let full = tree(&dir);
    // Lose one scene and the top-level files, as if the run had been killed.
    std::fs::remove_dir_all(dir.join("scenes/scene_00002")).unwrap();
    std::fs::remove_file(dir.join("samples.jsonl")).unwrap();
    std::fs::create_dir_all(dir.join("scenes/.scene_00002.partial-1")).unwrap(); // debris
    synth(&dir, &cfg, Shard::ALL, &|_, _| {}).unwrap();
    std::fs::remove_dir_all(dir.join("scenes/.scene_00002.partial-1")).ok();
    assert_eq!(tree(&dir), full);
    // A different configuration is refused.
    let mut other = cfg.clone();
    other.seed = 8;
    assert!(synth(&dir, &other, Shard::ALL, &|_, _| {}).is_err());
}

#[test]
fn splits_are_scene_wise_and_every_target_is_present_and_reachable() {
    let cfg = small();
    let dir = scratch("splits");
    let m = synth(&dir, &cfg, Shard::ALL, &|_, _| {}).unwrap();
    let (train, val) = (&m.splits["train"], &m.splits["val"]);
    assert!(train.iter().all(|s| !val.contains(s)));
    assert_eq!(train.len() + val.len(), 4);
    let labels = LabelMap::mpcat40();
    let samples = read_samples(&dir).unwrap();
    assert_eq!(samples.len(), m.counts.samples);
    for s in &samples {
        let sem = read_semantic(&dir.join(&s.semantic)).unwrap();
        assert_eq!([sem.nrows(), sem.ncols()], s.size);
        let ann = annotate(&sem.view(), &labels, &s.target, &cfg.samples.annotate).unwrap();
        let (h, w) = ann.shape();
        let start = (
            (s.start[1] * h as f64) as usize,
            (s.start[0] * w as f64) as usize,
        );
        assert!(ann.is_reachable(start), "{}: start not reachable", s.id);
        assert_eq!(s.trajectory.len(), cfg.samples.annotate.points);
        assert!(dir.join(&s.image).exists() && dir.join(s.calibration.as_ref().unwrap()).exists());
        // The stored instruction parses back to the stored target.
        let (t, _) =
            cofl_annotate::target_from_instruction(&sem.view(), &labels, &s.instruction).unwrap();
        assert_eq!(t, s.target, "{}: {}", s.id, s.instruction);
    }
}

#[test]
fn the_loader_is_deterministic_and_samples_the_annotated_field() {
    let cfg = small();
    let dir = scratch("loader");
    synth(&dir, &cfg, Shard::ALL, &|_, _| {}).unwrap();
    let ds = Arc::new(Dataset::open(&dir).unwrap());
    let lc = LoaderConfig {
        image_size: 64,
        queries: 300,
        sampler: QuerySampler::Stratified { grid: 8 },
        seed: 3,
        ..LoaderConfig::default()
    };
    let a: Vec<_> = ds.loader(Split::All, &lc, 0).map(|e| e.unwrap()).collect();
    let b: Vec<_> = ds.loader(Split::All, &lc, 0).map(|e| e.unwrap()).collect();
    assert_eq!(a.len(), ds.samples().len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(
            (&x.id, &x.queries, &x.targets),
            (&y.id, &y.queries, &y.targets)
        );
        assert_eq!(x.image.dimensions(), (64, 64));
        assert_eq!(x.queries.len(), 300);
        assert!(
            x.targets
                .iter()
                .all(|t| t[0].is_finite() && t[1].is_finite())
        );
    }
    let c: Vec<_> = ds
        .loader(Split::All, &lc, 1)
        .map(|e| e.unwrap().id)
        .collect();
    let ids: Vec<_> = a.iter().map(|e| e.id.clone()).collect();
    if ids.len() > 2 {
        assert_ne!(c, ids, "another epoch, another order");
    }
    let train = ds.loader(Split::Train, &lc, 0).count();
    let val = ds.loader(Split::Val, &lc, 0).count();
    assert_eq!(train + val, ids.len());
}
