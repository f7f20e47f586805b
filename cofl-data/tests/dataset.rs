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
        // Rooms of a few metres fill a 96-px view: tens of pixels per metre.
        let ppm = s.px_per_m.unwrap();
        assert!((3.0..200.0).contains(&ppm), "{}: {ppm} px/m", s.id);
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
    // A second run, on a pool of three loader threads: the same examples in the same order.
    let three = LoaderConfig {
        workers: 3,
        prefetch: 5,
        ..lc.clone()
    };
    let b: Vec<_> = ds
        .loader(Split::All, &three, 0)
        .map(|e| e.unwrap())
        .collect();
    assert_eq!(a.len(), ds.samples().len());
    assert_eq!(b.len(), a.len());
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
    // The rest of an interrupted epoch is the whole epoch's tail, example for example.
    let skip = a.len() / 2;
    let rest: Vec<_> = ds
        .loader_from(Split::All, &three, 0, skip)
        .map(|e| e.unwrap())
        .collect();
    assert_eq!(rest.len(), a.len() - skip);
    for (x, y) in a[skip..].iter().zip(&rest) {
        assert_eq!(
            (&x.id, &x.queries, &x.targets),
            (&y.id, &y.queries, &y.targets)
        );
    }
    assert_eq!(ds.loader_from(Split::All, &lc, 0, a.len() + 7).count(), 0);
    // Mirroring on: every example is the plain one or exactly its mirror image, seeded per
    // example (the same ones in every run).
    let mirror = LoaderConfig {
        mirror: true,
        ..lc.clone()
    };
    let mut mirrored = 0;
    for (x, y) in a.iter().zip(ds.loader(Split::All, &mirror, 0)) {
        let y = y.unwrap();
        let same = |e: &cofl_data::loader::Example| {
            (&e.id, &e.image, &e.instruction, &e.queries, &e.targets)
                == (&y.id, &y.image, &y.instruction, &y.queries, &y.targets)
        };
        if !same(x) {
            assert!(same(&x.mirrored()), "{}: neither plain nor mirrored", x.id);
            mirrored += 1;
        }
    }
    assert!(
        mirrored > 0 && mirrored < a.len(),
        "{mirrored} of {}",
        a.len()
    );
    // Translation on: every example is the plain one or that one shifted by whole cells of its
    // 16 × 16 grids (4 pixels each), with all of its goal inside.
    let grids = LoaderConfig {
        goal_grid: 16,
        semantic_grid: 16,
        ..lc.clone()
    };
    let shift = LoaderConfig {
        shift: 0.25,
        ..grids.clone()
    };
    let plain: Vec<_> = ds
        .loader(Split::All, &grids, 0)
        .map(|e| e.unwrap())
        .collect();
    let mut shifted = 0;
    for (x, y) in plain.iter().zip(ds.loader(Split::All, &shift, 0)) {
        let y = y.unwrap();
        let key = |e: &cofl_data::loader::Example| {
            (
                e.image.clone(),
                e.queries.clone(),
                e.targets.clone(),
                e.goal_grid.clone(),
                e.semantic.clone(),
            )
        };
        if key(x) == key(&y) {
            continue;
        }
        let found = (-4..=4)
            .flat_map(|dx| (-4..=4).map(move |dy| (dx, dy)))
            .any(|(dx, dy)| key(&x.shifted(dx, dy)) == key(&y));
        assert!(found, "{}: neither plain nor shifted", x.id);
        let mass: f32 = y.goal_grid.iter().sum();
        assert!(
            (mass - x.goal_grid.iter().sum::<f32>()).abs() < 1e-5,
            "{}",
            x.id
        );
        shifted += 1;
    }
    assert!(
        shifted > 0 && shifted < plain.len(),
        "{shifted} of {}",
        plain.len()
    );
    let c: Vec<_> = ds
        .loader(Split::All, &lc, 1)
        .map(|e| e.unwrap().id)
        .collect();
    let ids: Vec<_> = a.iter().map(|e| e.id.clone()).collect();
    if ids.len() > 2 {
        assert_ne!(c, ids, "another epoch, another order");
    }
    // With cached float16 fields the loader reads them instead of annotating: same queries, targets
    // within float16 rounding.
    let mut cached = cfg.clone();
    cached.cache_fields = true;
    let cdir = scratch("loader_cached");
    synth(&cdir, &cached, Shard::ALL, &|_, _| {}).unwrap();
    let cds = Arc::new(Dataset::open(&cdir).unwrap());
    assert!(cds.samples().iter().all(|s| s.field.is_some()));
    let cex: Vec<_> = cds.loader(Split::All, &lc, 0).map(|e| e.unwrap()).collect();
    for (x, y) in a.iter().zip(&cex) {
        assert_eq!((&x.id, &x.queries), (&y.id, &y.queries));
        for (t, u) in x.targets.iter().zip(&y.targets) {
            assert!(
                (t[0] - u[0]).abs() <= 2e-3 * t[0].abs().max(1.0)
                    && (t[1] - u[1]).abs() <= 2e-3 * t[1].abs().max(1.0)
            );
        }
    }
    let train = ds.loader(Split::Train, &lc, 0).count();
    let val = ds.loader(Split::Val, &lc, 0).count();
    assert_eq!(train + val, ids.len());
}

#[test]
fn sample_records_round_trip_through_json() {
    let cfg = small();
    let dir = scratch("roundtrip");
    synth(&dir, &cfg, Shard::ALL, &|_, _| {}).unwrap();
    let samples = read_samples(&dir).unwrap();
    assert!(!samples.is_empty());
    for s in &samples {
        let text = serde_json::to_string(s).unwrap();
        let back: cofl_data::dataset::SampleRecord = serde_json::from_str(&text).unwrap();
        assert_eq!(&back, s);
        for key in [
            "id",
            "scene",
            "view",
            "image",
            "semantic",
            "instruction",
            "target",
            "start",
        ] {
            assert!(
                text.contains(&format!("\"{key}\":")),
                "{key} missing in {text}"
            );
        }
    }
    let m = read_manifest(&dir).unwrap();
    let text = serde_json::to_string(&m).unwrap();
    assert_eq!(
        serde_json::from_str::<cofl_data::dataset::Manifest>(&text).unwrap(),
        m
    );
}

#[test]
fn import_takes_external_renders_and_reports_bad_views() {
    use cofl_data::import::import;
    use cofl_data::samples::SampleConfig;
    let cfg = small();
    let src = scratch("import_src");
    synth(&src, &cfg, Shard::ALL, &|_, _| {}).unwrap();
    // Lay two scenes' views out as an external render set would be.
    let layout = scratch("import_layout");
    std::fs::create_dir_all(layout.join("rgb")).unwrap();
    std::fs::create_dir_all(layout.join("semantic")).unwrap();
    std::fs::write(layout.join("labels.tsv"), LabelMap::mpcat40_tsv()).unwrap();
    let samples = read_samples(&src).unwrap();
    let mut names = Vec::new();
    for s in samples.iter().filter(|s| s.view.ends_with("v0")).take(4) {
        let name = format!("{}_{}", s.scene, s.view.replace('_', "-"));
        if names.contains(&name) {
            continue;
        }
        std::fs::copy(
            src.join(&s.image),
            layout.join("rgb").join(format!("{name}.png")),
        )
        .unwrap();
        std::fs::copy(
            src.join(&s.semantic),
            layout.join("semantic").join(format!("{name}.png")),
        )
        .unwrap();
        names.push(name);
    }
    // One instruction given explicitly.
    let first = samples.iter().find(|s| s.view.ends_with("v0")).unwrap();
    let line = serde_json::json!({"image": names[0], "instruction": first.instruction, "start": first.start});
    std::fs::write(layout.join("instructions.jsonl"), format!("{line}\n")).unwrap();
    // A corrupt view and a view without its semantic map.
    std::fs::write(layout.join("rgb/bad_v1.png"), b"not a png").unwrap();
    std::fs::write(layout.join("semantic/bad_v1.png"), b"not a png").unwrap();
    std::fs::copy(
        layout.join("rgb").join(format!("{}.png", names[0])),
        layout.join("rgb/lonely_v1.png"),
    )
    .unwrap();

    let out = scratch("import_out");
    let r = import(&layout, &out, &SampleConfig::default(), 0, 0.5, false).unwrap();
    assert_eq!(r.skipped.len(), 2, "{:?}", r.skipped);
    assert!(r.skipped.iter().any(|s| s.contains("bad_v1.png")));
    assert!(
        r.skipped
            .iter()
            .any(|s| s.contains("lonely_v1.png") && s.contains("missing"))
    );
    assert_eq!(r.manifest.counts.views, names.len());
    let imported = read_samples(&out).unwrap();
    assert!(!imported.is_empty());
    let given = imported.iter().find(|s| s.view == names[0]).unwrap();
    assert_eq!(given.instruction, first.instruction);
    assert_eq!(given.target, first.target);
    // Scenes keep their identity (name before the last `_`), so splits stay scene-wise.
    assert!(imported.iter().all(|s| s.scene.starts_with("scene_")));
    // Strict mode stops at the first bad view.
    let strict = scratch("import_strict");
    assert!(import(&layout, &strict, &SampleConfig::default(), 0, 0.5, true).is_err());
}

#[test]
fn generator_configs_reject_unknown_keys_at_every_level() {
    // A typo in any nested section (the renderer has no `image_size`; it is `size`) is an error
    // naming the key, not a silently ignored setting.
    for (json, key) in [
        (r#"{"render": {"image_size": 96}}"#, "image_size"),
        (r#"{"scene": {"rooms": 3}}"#, "rooms"),
        (r#"{"heightfield": {"cell": 0.02}}"#, "cell"),
        (r#"{"samples": {"per_views": 2}}"#, "per_views"),
        (r#"{"scenes": 2, "sede": 3}"#, "sede"),
    ] {
        let err = serde_json::from_str::<SynthConfig>(json)
            .unwrap_err()
            .to_string();
        assert!(err.contains(key), "{json}: {err}");
    }
    assert!(serde_json::from_str::<SynthConfig>(r#"{"scenes": 2}"#).is_ok());
}

/// A small synthesised dataset and the loader settings of the cell-hint tests: 96-pixel views at
/// their own size (no resampling), 16 × 16 hint cells of 6 × 6 pixels, the true goal's cells.
fn cell_hint_setup(name: &str) -> (Arc<Dataset>, LoaderConfig) {
    let dir = scratch(name);
    synth(&dir, &small(), Shard::ALL, &|_, _| {}).unwrap();
    let ds = Arc::new(Dataset::open(&dir).unwrap());
    let exact = LoaderConfig {
        image_size: 96,
        queries: 50,
        sampler: QuerySampler::Stratified { grid: 8 },
        seed: 5,
        goal_hint: true,
        goal_hint_cells: 16,
        ..LoaderConfig::default()
    };
    (ds, exact)
}

/// The hint cells (row-major, 16 × 16) painted into an example of [`cell_hint_setup`].
fn painted_cells(x: &cofl_data::loader::Example) -> Vec<usize> {
    let magenta = cofl_data::hint::HINT_COLOR;
    (0..256)
        .filter(|k| {
            x.image
                .get_pixel((k % 16 * 6) as u32, (k / 16 * 6) as u32)
                .0
                == magenta
        })
        .collect()
}

#[test]
fn hint_jitter_moves_only_the_painted_cells_and_keeps_the_queries() {
    let (ds, exact) = cell_hint_setup("hint_jitter");
    let plain = LoaderConfig {
        goal_hint: false,
        goal_hint_cells: 0,
        ..exact.clone()
    };
    let load = |c: &LoaderConfig| -> Vec<cofl_data::loader::Example> {
        ds.loader(Split::All, c, 0).map(|e| e.unwrap()).collect()
    };
    let (p, e) = (load(&plain), load(&exact));
    let zero = load(&LoaderConfig {
        hint_jitter: 0.0,
        ..exact.clone()
    });
    let j = load(&LoaderConfig {
        hint_jitter: 1.0,
        ..exact.clone()
    });
    let magenta = cofl_data::hint::HINT_COLOR;
    let painted = painted_cells;
    let mut moved = 0;
    for (((p, e), z), j) in p.iter().zip(&e).zip(&zero).zip(&j) {
        assert_eq!(z.image, e.image, "{}: jitter 0 is the exact hint", e.id);
        assert_eq!((&j.queries, &j.targets), (&e.queries, &e.targets));
        // Every pixel is the hint's colour or the view's own.
        for (a, b) in j.image.pixels().zip(p.image.pixels()) {
            assert!(a.0 == magenta || a == b, "{}", j.id);
        }
        let (ce, cj) = (painted(e), painted(j));
        assert!(!cj.is_empty(), "{}: the jittered hint vanished", j.id);
        for k in &cj {
            let near = ce
                .iter()
                .map(|m| (k / 16).abs_diff(m / 16).max((k % 16).abs_diff(m % 16)))
                .min()
                .unwrap();
            assert!(
                near <= 2,
                "{}: cell {k} is {near} cells from the goal",
                j.id
            );
        }
        moved += usize::from(ce != cj);
    }
    assert!(moved > e.len() / 2, "{moved} of {} hints jittered", e.len());
}

#[test]
fn a_hint_table_replaces_the_true_cells_of_the_examples_it_records_and_draws() {
    use cofl_data::hint_table::HintTable;
    let (ds, exact) = cell_hint_setup("hint_table");
    let load = |c: &LoaderConfig| -> Vec<cofl_data::loader::Example> {
        ds.loader(Split::All, c, 0).map(|e| e.unwrap()).collect()
    };
    let painted = painted_cells;
    let e = load(&exact);
    // Every other example is recorded, with a hint of two corner cells far from most goals; its
    // top cell is one of the true goal's cells for the first half of the recorded ones.
    let corner = [0usize, 17];
    let mut table = HintTable::new(16, "test").unwrap();
    let mut recorded = std::collections::HashMap::new();
    for (i, x) in e.iter().enumerate().filter(|(i, _)| i % 2 == 0) {
        let flags: Vec<bool> = (0..256).map(|k| corner.contains(&k)).collect();
        let hit = i < e.len() / 2;
        let goal = painted(x);
        let top = if hit {
            goal[0]
        } else {
            (0..256).find(|k| !goal.contains(k)).unwrap()
        };
        table.insert(&x.id, top, &flags).unwrap();
        recorded.insert(x.id.clone(), hit);
    }
    let table = Arc::new(table);
    let with = |share: f64, hits_only: bool| LoaderConfig {
        hint_table: Some(Arc::clone(&table)),
        hint_table_share: share,
        hint_table_hits_only: hits_only,
        ..exact.clone()
    };
    let (all, none, half, hits) = (
        load(&with(1.0, false)),
        load(&with(0.0, false)),
        load(&with(0.5, false)),
        load(&with(1.0, true)),
    );
    let mut drawn = 0;
    for (k, x) in e.iter().enumerate() {
        // The queries and their targets never change; only the painted cells do.
        for other in [&all[k], &none[k], &half[k], &hits[k]] {
            assert_eq!(other.id, x.id);
            assert_eq!((&other.queries, &other.targets), (&x.queries, &x.targets));
        }
        assert_eq!(
            none[k].image, x.image,
            "{}: share 0 is the exact hint",
            x.id
        );
        match recorded.get(&x.id) {
            None => {
                assert_eq!(all[k].image, x.image, "{}: not recorded", x.id);
                assert_eq!(hits[k].image, x.image, "{}: not recorded", x.id);
            }
            Some(&hit) => {
                assert_eq!(
                    painted(&all[k]),
                    corner,
                    "{}: share 1 paints the table",
                    x.id
                );
                let want = if hit { corner.to_vec() } else { painted(x) };
                assert_eq!(painted(&hits[k]), want, "{}: hits only", x.id);
                let h = painted(&half[k]);
                assert!(h == corner || half[k].image == x.image, "{}", x.id);
                drawn += usize::from(h == corner);
            }
        }
    }
    assert!(
        drawn > 0 && drawn < recorded.len(),
        "share 0.5 drew {drawn} of {} recorded hints",
        recorded.len()
    );
    // A table of another grid is refused, naming both sizes.
    let other = Arc::new(HintTable::new(8, "").unwrap());
    let err = ds
        .loader(
            Split::All,
            &LoaderConfig {
                hint_table: Some(other),
                hint_table_share: 1.0,
                ..exact.clone()
            },
            0,
        )
        .next()
        .unwrap()
        .unwrap_err()
        .to_string();
    assert!(err.contains("8×8") && err.contains("16"), "{err}");
}
