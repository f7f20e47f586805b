//! End to end through the library's jobs (the code behind `cofl data synth`, `cofl train`,
//! `cofl eval` and `cofl navigate`): synthesise a tiny dataset, train a tiny model for a few
//! steps, evaluate every method, and navigate the shipped model on the shipped example image.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use cofl::checkpoint::{shipped_checkpoint_dir, shipped_example};
use cofl::data::dataset::{Shard, SynthConfig};
use cofl::data::loader::Split;
use cofl::data_job::run_synth;
use cofl::eval_job::{EvalJob, run_eval};
use cofl::methods::{MethodSettings, method_names};
use cofl::navigate_job::{NavigateJob, run_navigate};
use cofl::rollout::RolloutParams;
use cofl::train_job::{RunOptions, TrainConfig, run_train};

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("e2e")
        .join(name);
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn tiny_train_config() -> TrainConfig {
    let mut cfg: TrainConfig = toml::from_str(
        "epochs = 1\nbatch_size = 4\nqueries = 32\nimage_size = 32\nwarmup_steps = 2\n[model]\nhidden_size = 32\nnum_attention_heads = 2\nintermediate_size = 64\nvision_hidden_size = 32\ntext_hidden_size = 32\nnum_fourier_features = 8\n[encoders]\ncnn_channels = [8, 16]\ngrid_size = 4\n",
    )
    .unwrap();
    cfg.seed = 3;
    cfg
}

/// [`tiny_train_config`] as a goal grounder: pixel path, semantic head (64 classes), target mask,
/// goal grounder, and the semantic, target and dense goal losses.
fn tiny_grounder_config() -> TrainConfig {
    let mut g = tiny_train_config();
    g.encoders.pixel_channels = 8;
    g.encoders.semantic_classes = 64;
    g.encoders.target_mask = true;
    g.encoders.goal_grounder = 8;
    g.semantic_weight = 0.5;
    g.target_weight = 0.5;
    g.dense_goal_weight = 1.0;
    g
}

/// The registered methods that run with `--checkpoint` alone (the VLM baselines need an
/// endpoint: `tests/vlm_baselines.rs` runs them against a loopback stub).
fn single_checkpoint_methods() -> Vec<&'static str> {
    method_names()
        .into_iter()
        .filter(|n| {
            !matches!(
                *n,
                "cofl-grounded" | "vlm" | "vlm-planner" | "dp-c-ddpm" | "dp-t-ddpm" | "dp-c-flow"
            )
        })
        .collect()
}

fn tiny_synth(data: &std::path::Path, seed: u64) {
    let mut synth: SynthConfig = toml::from_str(
        "val_fraction = 0.5\n[render]\nsize = 48\noblique_views = 1\n[samples]\nper_view = 1\nmin_target_pixels = 6\n",
    )
    .unwrap();
    synth.scenes = 4;
    synth.seed = seed;
    run_synth(data, &synth, Shard::ALL, false).unwrap();
}

/// The two-stage pipeline: a goal grounder (pixel path, semantic head, target mask, grounder,
/// dense goal loss) and a model trained on cell hints of the grounder's grid, evaluated as
/// `cofl-grounded` beside the hinted model's diagnostic.
#[test]
fn grounded_pipeline_trains_both_stages_and_evaluates() {
    let d = scratch("grounded");
    let data = d.join("data");
    tiny_synth(&data, 12);
    let grounder = tiny_grounder_config();
    let g = run_train(
        &data,
        &grounder,
        &d.join("grounder"),
        &RunOptions::default(),
    )
    .unwrap();
    assert!(g.state.step > 0);
    let log = std::fs::read_to_string(d.join("grounder").join("log.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
    let ce = first["loss_dense_goal"].as_f64().unwrap();
    assert!(ce.is_finite() && ce > 0.0, "{first}");
    // Grounding with the mirror average is exactly mirror-equivariant: the flipped view under the
    // mirrored instruction gets the flipped distribution.
    {
        use cofl::checkpoint::grounded::{GoalCells, PaintRule, predict_goal};
        let ck = cofl::checkpoint::Checkpoint::open(&d.join("grounder")).unwrap();
        let view = image::RgbImage::from_fn(40, 40, |x, y| {
            image::Rgb([(x * 6) as u8, (y * 5) as u8, ((x * y) % 251) as u8])
        });
        let text = "go to the left side of the second chair from the right";
        let rule = PaintRule {
            threshold: 0.3,
            cells: GoalCells::All,
            mirror: true,
            gate: false,
        };
        let a = predict_goal(&ck, &view, text, 8, rule).unwrap();
        let mirrored = cofl::annotate::instruction::mirror_text(text);
        let flipped = image::imageops::flip_horizontal(&view);
        let b = predict_goal(&ck, &flipped, &mirrored, 8, rule).unwrap();
        let flip =
            |v: &[f32]| -> Vec<f32> { (0..64).map(|k| v[(k / 8) * 8 + 7 - k % 8]).collect() };
        assert_eq!(flip(&a.probs), b.probs);
        let plain = predict_goal(
            &ck,
            &view,
            text,
            8,
            PaintRule {
                mirror: false,
                gate: false,
                ..rule
            },
        )
        .unwrap();
        assert_ne!(
            plain.probs, a.probs,
            "the mirror pass changes the prediction"
        );
        assert!((a.probs.iter().sum::<f32>() - 1.0).abs() < 1e-4);
    }
    let mut hinted = tiny_train_config();
    hinted.goal_hint = true;
    hinted.goal_hint_cells = 8; // image_size 32 / 4: the grounder's grid
    hinted.model.magnitude_log_weight = 0.3;
    run_train(&data, &hinted, &d.join("hinted"), &RunOptions::default()).unwrap();
    let json = d.join("eval.json");
    let mut options = std::collections::BTreeMap::new();
    let mut o = serde_json::Map::new();
    o.insert(
        "grounder".into(),
        serde_json::Value::String(d.join("grounder").display().to_string()),
    );
    options.insert("cofl-grounded".to_string(), o);
    let job = EvalJob {
        data: data.clone(),
        split: Split::Val,
        checkpoint: Some(d.join("hinted")),
        methods: vec!["cofl-grounded".into()],
        settings: MethodSettings {
            grid: 24,
            rollout: RolloutParams::default(),
            ..MethodSettings::default()
        },
        method_options: options,
        limit: Some(4),
        json: Some(json.clone()),
        episodes: None,
        out: None,
        gallery_rows: 1,
        goal_hint: false,
    };
    run_eval(&job, false).unwrap();
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let m = &doc["methods"]["cofl-grounded"];
    for key in ["fge", "cr", "ae", "latency_ms"] {
        let v = m[key].as_f64().unwrap_or(f64::NAN);
        assert!(v.is_finite() && v >= 0.0, "{key} = {}", m[key]);
    }
    // The predicted goal is scored against the annotation's goal cells.
    let g = &m["grounding"];
    assert_eq!(g["episodes"].as_u64(), Some(4), "{g}");
    for key in ["top1_hit", "goal_mass", "painted"] {
        let v = g[key].as_f64().unwrap_or(f64::NAN);
        assert!(v.is_finite() && v >= 0.0, "grounding.{key} = {}", g[key]);
    }
    assert!(g["top1_hit"].as_f64().unwrap() <= 1.0);
    assert!(g["goal_mass"].as_f64().unwrap() <= 1.0 + 1e-6);
    // A hinted model without cell hints, or a grounder without a pixel path, is refused.
    let mut wrong = job.clone();
    wrong.checkpoint = Some(d.join("grounder"));
    let e = run_eval(&wrong, false).unwrap_err();
    assert!(format!("{e:#}").contains("goal_hint_cells"), "{e:#}");
    // The same two stages as one checkpoint of kind `grounded`: the plain `cofl` method on it
    // scores exactly what `cofl-grounded` scored.
    let both = d.join("both");
    std::fs::create_dir_all(&both).unwrap();
    std::fs::write(
        both.join("config.json"),
        format!(
            "{{\"preset\": \"grounded\", \"grounder\": {:?}, \"hinted\": {:?}, \"threshold\": 0.3}}",
            d.join("grounder").display().to_string(),
            d.join("hinted").display().to_string()
        ),
    )
    .unwrap();
    let ck = cofl::checkpoint::Checkpoint::open(&both).unwrap();
    assert_eq!(ck.preset(), "grounded");
    let mut plain = job.clone();
    plain.checkpoint = Some(both.clone());
    plain.methods = vec!["cofl".into()];
    plain.method_options = Default::default();
    let json2 = d.join("eval2.json");
    plain.json = Some(json2.clone());
    run_eval(&plain, false).unwrap();
    let doc2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json2).unwrap()).unwrap();
    for key in ["fge", "cr", "ae"] {
        assert_eq!(doc2["methods"]["cofl"][key], m[key], "{key}");
    }
    assert_eq!(doc2["methods"]["cofl"]["grounding"], m["grounding"]);
    // `cofl data hints`: the pipeline's painted cells recorded for every training sample are what
    // the pipeline predicts for it; a field trains with them as its `hint_file`; a table of
    // another grid and a checkpoint that is not a grounded pipeline are refused naming the key.
    {
        use cofl::checkpoint::grounded::GroundedModel;
        use cofl::hints_job::{HintsJob, run_hints};
        let table_path = d.join("hints.jsonl");
        let hj = HintsJob {
            data: data.clone(),
            checkpoint: both.clone(),
            split: Split::Train,
            limit: None,
            out: table_path.clone(),
            score: true,
            progress: false,
        };
        let r = run_hints(&hj).unwrap();
        let ds = cofl::data::loader::Dataset::open(&data).unwrap();
        let train = ds.split(Split::Train);
        assert_eq!(r.samples, train.len());
        let (hit, precision, recall) = r.scored.unwrap();
        for v in [hit, precision, recall] {
            assert!((0.0..=1.0).contains(&v), "{r:?}");
        }
        let table = cofl::data::hint_table::HintTable::read(&table_path).unwrap();
        assert_eq!((table.len(), table.side()), (train.len(), 8));
        let pipeline = ck.model::<GroundedModel>().unwrap();
        for rec in &train {
            let goal = pipeline
                .predict(&ds.image(rec).unwrap(), &rec.instruction)
                .unwrap();
            let (top, painted) = table.get(&rec.id).unwrap();
            assert_eq!(painted, goal.painted, "{}", rec.id);
            let max = goal.probs.iter().copied().fold(0.0f32, f32::max);
            assert_eq!(goal.probs[top], max, "{}", rec.id);
        }
        let mut from_table = hinted.clone();
        from_table.hint_file = Some(table_path.clone());
        from_table.hint_file_share = 1.0;
        let run = run_train(
            &data,
            &from_table,
            &d.join("hinted-table"),
            &RunOptions::default(),
        )
        .unwrap();
        assert!(run.state.step > 0);
        let other_grid = TrainConfig {
            goal_hint_cells: 16,
            ..from_table.clone()
        };
        let e = run_train(
            &data,
            &other_grid,
            &d.join("hinted-table-16"),
            &RunOptions::default(),
        )
        .unwrap_err();
        assert!(format!("{e:#}").contains("hint_file"), "{e:#}");
        let e = run_hints(&HintsJob {
            checkpoint: d.join("grounder"),
            ..hj.clone()
        })
        .unwrap_err();
        assert!(format!("{e:#}").starts_with("--checkpoint"), "{e:#}");
        let leftovers = std::fs::read_dir(&d)
            .unwrap()
            .filter(|e| {
                let e = e.as_ref().unwrap();
                e.file_name().to_string_lossy().contains("partial")
            })
            .count();
        assert_eq!(leftovers, 0, "nothing half-written");
    }
    // An ensemble of the grounder with itself is the grounder (the mean of two equal
    // distributions); with the gate, the method's options and a checkpoint's config agree.
    let g_dir = d.join("grounder").display().to_string();
    let with_opts = |extra: &[(&str, serde_json::Value)], out: &str| {
        let mut o = serde_json::Map::new();
        o.insert("grounder".into(), serde_json::Value::String(g_dir.clone()));
        for (k, v) in extra {
            o.insert((*k).into(), v.clone());
        }
        let mut j = job.clone();
        j.method_options = [("cofl-grounded".to_string(), o)].into_iter().collect();
        j.json = Some(d.join(out));
        run_eval(&j, false).unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(out)).unwrap()).unwrap();
        v["methods"]["cofl-grounded"].clone()
    };
    let twice = with_opts(&[("ensemble", g_dir.clone().into())], "twice.json");
    for key in ["fge", "cr", "ae"] {
        assert_eq!(twice[key], m[key], "{key}");
    }
    let gated = with_opts(
        &[("ensemble", g_dir.clone().into()), ("gate", true.into())],
        "gated.json",
    );
    let gated_ck = d.join("gated");
    std::fs::create_dir_all(&gated_ck).unwrap();
    std::fs::write(
        gated_ck.join("config.json"),
        format!(
            "{{\"preset\": \"grounded\", \"grounder\": {g_dir:?}, \"ensemble\": [{g_dir:?}], \
             \"gate\": true, \"hinted\": {:?}, \"threshold\": 0.3}}",
            d.join("hinted").display().to_string()
        ),
    )
    .unwrap();
    let mut plain_gated = plain.clone();
    plain_gated.checkpoint = Some(gated_ck.clone());
    plain_gated.json = Some(d.join("gated2.json"));
    run_eval(&plain_gated, false).unwrap();
    let doc3: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("gated2.json")).unwrap()).unwrap();
    for key in ["fge", "cr", "ae"] {
        assert_eq!(doc3["methods"]["cofl"][key], gated[key], "{key}");
    }
    assert_eq!(doc3["methods"]["cofl"]["grounding"], gated["grounding"]);
    // A mean of the hinted model's field with itself is its field; the mirror-averaged field
    // (method option and checkpoint key) agree, and a second stage that is not a hinted model is
    // refused naming the key.
    let h_dir = d.join("hinted").display().to_string();
    let same = with_opts(&[("fields", h_dir.clone().into())], "fields.json");
    for key in ["fge", "cr", "ae"] {
        assert_eq!(same[key], m[key], "{key}");
    }
    let mirrored = with_opts(
        &[
            ("fields", h_dir.clone().into()),
            ("field_mirror", true.into()),
        ],
        "field-mirror.json",
    );
    std::fs::write(
        gated_ck.join("config.json"),
        serde_json::json!({"preset": "grounded", "grounder": g_dir, "hinted": h_dir,
            "fields": [h_dir], "field_mirror": true})
        .to_string(),
    )
    .unwrap();
    let mut plain_mirror = plain.clone();
    plain_mirror.checkpoint = Some(gated_ck.clone());
    plain_mirror.json = Some(d.join("field-mirror2.json"));
    run_eval(&plain_mirror, false).unwrap();
    let doc4: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("field-mirror2.json")).unwrap())
            .unwrap();
    for key in ["fge", "cr", "ae"] {
        assert!(mirrored[key].as_f64().unwrap().is_finite(), "{key}");
        assert_eq!(doc4["methods"]["cofl"][key], mirrored[key], "{key}");
    }
    for bad in [
        serde_json::json!({"preset": "grounded", "grounder": g_dir, "hinted": h_dir,
            "fields": [g_dir]}),
        serde_json::json!({"preset": "grounded", "grounder": g_dir, "hinted": h_dir,
            "fields": vec![h_dir.clone(); 8]}),
    ] {
        std::fs::write(gated_ck.join("config.json"), bad.to_string()).unwrap();
        let e = cofl::checkpoint::Checkpoint::open(&gated_ck).unwrap_err();
        assert!(format!("{e:#}").contains("fields"), "{e:#}");
    }
    // An ensemble past the limit is refused, naming the key.
    let many = vec![serde_json::Value::String(g_dir.clone()); 8];
    std::fs::write(
        gated_ck.join("config.json"),
        serde_json::json!({"preset": "grounded", "grounder": g_dir, "ensemble": many,
            "hinted": d.join("hinted")})
        .to_string(),
    )
    .unwrap();
    let e = cofl::checkpoint::Checkpoint::open(&gated_ck).unwrap_err();
    assert!(format!("{e:#}").contains("ensemble"), "{e:#}");
    // A grounded checkpoint whose second stage is not a cell-hinted model is refused.
    std::fs::write(
        both.join("config.json"),
        format!(
            "{{\"preset\": \"grounded\", \"grounder\": {:?}, \"hinted\": {:?}}}",
            d.join("grounder").display().to_string(),
            d.join("grounder").display().to_string()
        ),
    )
    .unwrap();
    let e = cofl::checkpoint::Checkpoint::open(&both).unwrap_err();
    assert!(format!("{e:#}").contains("goal_hint_cells"), "{e:#}");
}

/// A segmenter-only run (`segmenter_only`, class-balanced): warm-started from a grounder with a
/// segmenter, every logged loss is the segmenter's plain semantic cross-entropy (no flow loss),
/// the validation loss is too, and the result opens as a grounder that predicts a goal.
#[test]
fn segmenter_only_run_trains_the_segmenter_of_a_grounder() {
    let d = scratch("segmenter-only");
    let data = d.join("data");
    tiny_synth(&data, 12);
    let mut grounder = tiny_grounder_config();
    grounder.encoders.segmenter_channels = vec![4, 6, 8];
    run_train(
        &data,
        &grounder,
        &d.join("grounder"),
        &RunOptions::default(),
    )
    .unwrap();
    let seg = TrainConfig {
        segmenter_only: true,
        semantic_balance: 0.5,
        semantic_weight: 1.0,
        target_weight: 0.0,
        dense_goal_weight: 0.0,
        init_from: Some(d.join("grounder")),
        epochs: 2,
        ..grounder.clone()
    };
    let r = run_train(&data, &seg, &d.join("seg"), &RunOptions::default()).unwrap();
    assert!(r.state.step > 0);
    let log = std::fs::read_to_string(d.join("seg").join("log.jsonl")).unwrap();
    for line in log.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let (loss, sem) = (
            v["loss"].as_f64().unwrap(),
            v["loss_semantic"].as_f64().unwrap(),
        );
        assert!(loss.is_finite() && loss > 0.0 && loss == sem, "{v}");
        assert_eq!(v["loss_dir"].as_f64(), Some(0.0), "{v}");
        assert_eq!(v["loss_dense_goal"].as_f64(), Some(0.0), "{v}");
    }
    let val = r.state.best_val_loss.unwrap();
    assert!(
        val.is_finite() && val > 0.0 && val < 64f64.ln() + 1.0,
        "{val}"
    );
    use cofl::checkpoint::grounded::{GoalCells, PaintRule, predict_goal};
    let ck = cofl::checkpoint::Checkpoint::open(&d.join("seg").join("best")).unwrap();
    let view = image::RgbImage::from_fn(40, 40, |x, y| {
        image::Rgb([(x * 6) as u8, (y * 5) as u8, 90])
    });
    let rule = PaintRule {
        threshold: 0.3,
        cells: GoalCells::All,
        mirror: false,
        gate: false,
    };
    let g = predict_goal(&ck, &view, "go to the chair", 8, rule).unwrap();
    assert!((g.probs.iter().sum::<f32>() - 1.0).abs() < 1e-4);
    // An ensemble of the grounder before and after the segmenter run predicts the mean of the
    // two distributions, and paints from the mean.
    use cofl::checkpoint::grounded::{painted_cells, predict_goal_ensemble};
    let before = cofl::checkpoint::Checkpoint::open(&d.join("grounder")).unwrap();
    let f = predict_goal(&before, &view, "go to the chair", 8, rule).unwrap();
    let after = cofl::checkpoint::Checkpoint::open(&d.join("seg").join("best")).unwrap();
    let both = predict_goal_ensemble(&[before, after], &view, "go to the chair", 8, rule).unwrap();
    assert_ne!(f.probs, g.probs, "the segmenter run changed the grounder");
    for ((m, a), b) in both.probs.iter().zip(&f.probs).zip(&g.probs) {
        assert!((m - (a + b) / 2.0).abs() < 1e-6, "{m} {a} {b}");
    }
    assert_eq!(both.painted, painted_cells(&both.probs, 8, rule));
    // The gate, by hand from the grounder's own outputs: p · min(1, P(floor) + target), renormalised.
    let tiny = ck.model::<cofl::checkpoint::tiny::TinyModel>().unwrap();
    let out = tiny
        .goal_outputs(&view, "go to the chair")
        .unwrap()
        .unwrap();
    let (semantic, classes) = out.semantic.clone().unwrap();
    let target = out.target.clone().unwrap();
    let floor = cofl::checkpoint::grounded::FLOOR_CLASS;
    let w: Vec<f32> = (0..64)
        .map(|k| out.probs[k] * (semantic[k * classes + floor] + target[k]).min(1.0))
        .collect();
    let total: f32 = w.iter().sum();
    let gated = predict_goal(
        &ck,
        &view,
        "go to the chair",
        8,
        PaintRule { gate: true, ..rule },
    )
    .unwrap();
    assert_ne!(gated.probs, g.probs, "the gate moves the distribution");
    for (a, b) in gated.probs.iter().zip(&w) {
        assert!((a - b / total).abs() < 1e-6, "{a} {}", b / total);
    }
    // A segmenter at twice the resolution (`segmenter_scale = 2`, a 64² view, the other paths
    // at 32²), warm-started from the grounder: every tensor carries over, the semantic labels
    // and the goal stay on the 8 × 8 grid, the segmenter trains alone and then the whole
    // grounder, and the result grounds on the same 8 × 8 cells.
    let scaled = TrainConfig {
        image_size: 64,
        init_from: Some(d.join("grounder")),
        ..grounder.clone()
    };
    let mut scaled = scaled;
    scaled.encoders.segmenter_scale = 2;
    assert_eq!(scaled.cell_grid(), 8);
    let seg2 = TrainConfig {
        init_from: Some(d.join("seg").join("best")),
        ..seg.clone()
    };
    let mut seg2 = seg2;
    seg2.image_size = 64;
    seg2.encoders.segmenter_scale = 2;
    let r = run_train(&data, &seg2, &d.join("seg2"), &RunOptions::default()).unwrap();
    let val2 = r.state.best_val_loss.unwrap();
    assert!(val2.is_finite() && val2 > 0.0, "{val2}");
    let whole = TrainConfig {
        init_from: Some(d.join("seg2").join("best")),
        ..scaled.clone()
    };
    run_train(&data, &whole, &d.join("scaled"), &RunOptions::default()).unwrap();
    let ck2 = cofl::checkpoint::Checkpoint::open(&d.join("scaled")).unwrap();
    let g2 = predict_goal(
        &ck2,
        &view,
        "go to the chair",
        8,
        PaintRule { gate: true, ..rule },
    )
    .unwrap();
    assert_eq!((g2.side, g2.probs.len()), (8, 64));
    assert!((g2.probs.iter().sum::<f32>() - 1.0).abs() < 1e-4);
    // The same segmenter reading the 64² view by pixel-unshuffling it
    // (`segmenter_unshuffle`): warm-started from the scale-1 grounder (its first convolution
    // expanded), it trains alone and grounds on the same 8 × 8 cells.
    let mut un = seg2.clone();
    un.init_from = Some(d.join("grounder"));
    un.encoders.segmenter_unshuffle = true;
    let r = run_train(&data, &un, &d.join("unshuffled"), &RunOptions::default()).unwrap();
    assert!(r.state.best_val_loss.unwrap().is_finite());
    let ck3 = cofl::checkpoint::Checkpoint::open(&d.join("unshuffled")).unwrap();
    let g3 = predict_goal(&ck3, &view, "go to the chair", 8, rule).unwrap();
    assert_eq!((g3.side, g3.probs.len()), (8, 64));
    // A view the scale cannot split is refused where the configuration is read.
    let mut odd = scaled.clone();
    odd.image_size = 36;
    let e = odd.validate("").unwrap_err();
    assert!(format!("{e:#}").contains("image_size"), "{e:#}");
}

/// The shipped grounded pipeline (`models/cofl-grounded`) opens as one checkpoint and navigates
/// the shipped example.
#[test]
fn the_shipped_grounded_pipeline_navigates_the_shipped_example() {
    let ckpt = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/cofl-grounded");
    let ex = shipped_example();
    let job = NavigateJob {
        checkpoint: ckpt,
        image: ex.image.clone(),
        instruction: ex.instruction.clone(),
        starts: vec![ex.start],
        grid: 100,
        rollout: RolloutParams::default(),
        dense: false,
        halo: cofl::methods::DEFAULT_HALO,
        repeat: 1,
        render: None,
        json: None,
    };
    let r = run_navigate(&job).unwrap();
    let t = &r.trajectories[0];
    assert_eq!(t.len(), 101);
    assert!(t.iter().all(|p| p.iter().all(|v| (0.0..=1.0).contains(v))));
    let end = t.last().unwrap();
    assert!((end[0] - ex.start[0]).abs() + (end[1] - ex.start[1]).abs() > 1e-3);
}

/// A checkpoint's `config.json` may name the time rule it was tuned with: the commands use it
/// unless a rule flag is given, and a bad rule is an error naming the file.
#[test]
fn a_checkpoint_names_its_time_rule_and_flags_override_it() {
    use cofl::checkpoint::{configured_rule, rollout_for};
    use cofl::rollout::TimeRule;
    let shipped = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/cofl-grounded");
    let tuned = TimeRule::Stabilized {
        alpha: 1.0,
        beta: 0.1,
    };
    assert_eq!(configured_rule(&shipped).unwrap(), Some(tuned));
    let flags = RolloutParams {
        steps: 50,
        ..RolloutParams::default()
    };
    let used = rollout_for(flags, false, Some(&shipped)).unwrap();
    assert_eq!((used.steps, used.rule), (50, tuned));
    assert_eq!(rollout_for(flags, true, Some(&shipped)).unwrap(), flags);
    assert_eq!(rollout_for(flags, false, None).unwrap(), flags);
    let tiny = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/cofl-tiny");
    assert_eq!(rollout_for(flags, false, Some(&tiny)).unwrap(), flags);
    let d = scratch("rule");
    for (rule, want) in [
        (
            r#"{"mode": "stabilized", "alpha": 1.0, "beta": 0.0}"#,
            "beta",
        ),
        (
            r#"{"mode": "stabilized", "alpha": 1.0, "beta": 0.1, "gamma": 2}"#,
            "gamma",
        ),
        (r#"{"mode": "sideways"}"#, "sideways"),
    ] {
        std::fs::write(
            d.join("config.json"),
            format!(
                r#"{{"preset": "grounded", "grounder": "g", "hinted": "h", "rollout": {rule}}}"#
            ),
        )
        .unwrap();
        let e = configured_rule(&d).unwrap_err().to_string();
        assert!(e.contains("config.json") && e.contains(want), "{e}");
    }
}

#[test]
fn synth_train_eval_writes_a_table_a_gallery_and_finite_numbers() {
    let d = scratch("train_eval");
    let mut synth: SynthConfig = toml::from_str(
        "val_fraction = 0.5\n[render]\nsize = 48\noblique_views = 1\n[samples]\nper_view = 1\nmin_target_pixels = 6\n",
    )
    .unwrap();
    synth.scenes = 4;
    synth.seed = 11;
    let data = d.join("data");
    run_synth(&data, &synth, Shard::ALL, false).unwrap();
    let run = d.join("run");
    let report = run_train(&data, &tiny_train_config(), &run, &RunOptions::default()).unwrap();
    assert!(report.state.step > 0);
    assert!(report.samples_per_s > 0.0);
    for f in [
        "config.json",
        "tokenizer.json",
        "model.safetensors",
        "log.jsonl",
        "curves.png",
    ] {
        assert!(run.join(f).is_file(), "{f}");
    }
    let out = d.join("eval");
    let json = d.join("eval.json");
    let job = EvalJob {
        data: data.clone(),
        split: Split::Val,
        checkpoint: Some(run.clone()),
        // Every registered method: the defaults and the diagnostics (the grounded pipeline needs
        // two checkpoints of its own and has its own test below).
        methods: single_checkpoint_methods()
            .iter()
            .map(|s| s.to_string())
            .collect(),
        settings: MethodSettings {
            grid: 24,
            rollout: RolloutParams::default(),
            ..MethodSettings::default()
        },
        method_options: Default::default(),
        limit: Some(8),
        json: Some(json.clone()),
        episodes: Some(out.join("episodes.jsonl")),
        out: Some(out.clone()),
        gallery_rows: 3,
        goal_hint: false,
    };
    let r = run_eval(&job, false).unwrap();
    assert!(out.join("table.md").is_file());
    assert!(out.join("gallery.png").is_file());
    let gallery = image::open(out.join("gallery.png")).unwrap();
    // Three rows; ground truth plus four methods per row.
    assert!(gallery.width() > 5 * 224 && gallery.height() > 3 * 224);
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for name in single_checkpoint_methods() {
        let m = &doc["methods"][name];
        for key in ["fge", "cr", "curv", "latency_ms"] {
            let v = m[key].as_f64().unwrap_or(f64::NAN);
            assert!(v.is_finite() && v >= 0.0, "{name}.{key} = {}", m[key]);
        }
        assert!(m["episodes"].as_u64().unwrap() > 0, "{name}");
        // Only methods with a field (CoFL and its diagnostics) have AE and ME.
        let field = name.starts_with("cofl");
        assert_eq!(m["ae"].is_null(), !field, "{name}.ae");
        assert_eq!(m["me"].is_null(), !field, "{name}.me");
        // The field's AE by region (obstacles and the goal neighbourhood exist in every view)
        // and where it comes to rest.
        for key in ["ae_obstacle", "ae_goal", "goal_loc"] {
            assert_eq!(m[key].is_null(), !field, "{name}.{key}");
        }
        if field {
            let ae = m["ae_goal"].as_f64().unwrap();
            assert!((0.0..=180.0).contains(&ae), "{ae}");
            assert!(m["goal_loc"].as_f64().unwrap() <= 2f64.sqrt());
        }
    }
    let md = r.table.to_markdown();
    assert!(md.contains("CoFL (ours)") && md.contains("Oracle-perception planner"));
    // The naive line ends on the true goal by construction.
    assert!(doc["methods"]["naive"]["fge"].as_f64().unwrap() < 1e-9);
    assert_eq!(doc["methods"]["naive"]["outcomes"]["success"], 1.0);
    for name in single_checkpoint_methods() {
        let shares = doc["methods"][name]["outcomes"].as_object().unwrap();
        let total: f64 = shares.values().map(|v| v.as_f64().unwrap()).sum();
        assert!((total - 1.0).abs() < 1e-9, "{name}: {shares:?}");
    }
    // One line per (episode, method), each with its outcome and end point.
    let lines = std::fs::read_to_string(out.join("episodes.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = lines
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), r.records.len());
    assert_eq!(r.records.len(), r.outcomes.len());
    for l in &lines {
        let o = l["outcome"].as_str().unwrap();
        assert!(
            ["success", "short", "elsewhere", "unsettled"].contains(&o),
            "{l}"
        );
        assert_eq!(l["end"].as_array().unwrap().len(), 2, "{l}");
    }
}

#[test]
fn the_shipped_model_navigates_the_shipped_example() {
    let ckpt = shipped_checkpoint_dir();
    let ex = shipped_example();
    let d = scratch("navigate");
    let picture = d.join("nav.png");
    let mut job = NavigateJob {
        checkpoint: ckpt.clone(),
        image: ex.image.clone(),
        instruction: ex.instruction.clone(),
        starts: vec![ex.start, [0.2, 0.8]],
        grid: 100,
        rollout: RolloutParams::default(),
        dense: false,
        halo: cofl::methods::DEFAULT_HALO,
        repeat: 1,
        render: Some(picture.clone()),
        json: None,
    };
    let lazy = run_navigate(&job).unwrap();
    assert_eq!(lazy.trajectories.len(), 2);
    assert!(lazy.trajectories.iter().all(|t| t.len() == 101));
    assert!(
        lazy.trajectories
            .iter()
            .flatten()
            .all(|p| p.iter().all(|v| (0.0..=1.0).contains(v)))
    );
    assert!(lazy.evaluated_nodes > 0 && lazy.evaluated_nodes < 100 * 100);
    assert!(lazy.latency.total_ms > 0.0);
    assert!(picture.is_file());
    // The dense grid decodes every node. Its trajectories equal the lazy grid's only up to the
    // floating-point summation order of batched decoding: node velocities agree to ~1e-6
    // (cofl-model's batch-independence test; bit-identical for deterministic fields in
    // cofl-rollout's tests), but the Euler steps near t = 1, whose effective step approaches
    // Δt/β, amplify that — measured 3.7e-3 at the end from the example's start and 0.088 from
    // (0.2, 0.8) with the shipped weights, where the learned field has a near-saddle.
    job.dense = true;
    job.render = None;
    let dense = run_navigate(&job).unwrap();
    assert_eq!(dense.evaluated_nodes, 100 * 100);
    assert_eq!(dense.trajectories.len(), lazy.trajectories.len());
    // The trajectories leave their starts (the model produces a field, not zeros).
    for (t, s) in lazy.trajectories.iter().zip(&job.starts) {
        let end = t.last().unwrap();
        assert!(
            (end[0] - s[0]).abs() + (end[1] - s[1]).abs() > 1e-3,
            "stuck at {s:?}"
        );
    }
}

#[test]
fn paper_preset_trains_the_head_on_cached_frozen_features_and_evaluates() {
    use cofl::model::paper_trainer::write_random_siglip;
    use cofl::model::siglip::SiglipConfig;
    use cofl::paper_train::{PaperTrainConfig, run_train_paper};
    let d = scratch("paper");
    let mut synth: SynthConfig = toml::from_str(
        "val_fraction = 0.5\n[render]\nsize = 48\noblique_views = 1\n[samples]\nper_view = 1\nmin_target_pixels = 6\n",
    )
    .unwrap();
    synth.scenes = 2;
    synth.seed = 12;
    let data = d.join("data");
    run_synth(&data, &synth, Shard::ALL, false).unwrap();
    // A stand-in for a downloaded SigLIP 2 checkpoint: the tiny tower shapes, random weights,
    // a word-level tokenizer over the instruction vocabulary.
    let ds = cofl::data::loader::Dataset::open(&data).unwrap();
    let vocab = cofl::annotate::vocabulary_for(ds.labels()).unwrap();
    let words = cofl::model::tokenizer::instruction_words(&vocab, 20);
    let siglip = d.join("siglip");
    write_random_siglip(&siglip, &SiglipConfig::tiny(), &words, 4).unwrap();
    let mut cfg: PaperTrainConfig = toml::from_str(
        "epochs = 1\nbatch_size = 4\nqueries = 32\nwarmup_steps = 2\n[model]\nhidden_size = 32\nnum_fusion_layers = 1\nnum_decoder_layers = 1\nnum_attention_heads = 2\nintermediate_size = 64\nnum_fourier_features = 8\nmagnitude_hidden_sizes = [16]\ndirection_hidden_sizes = [16]\n",
    )
    .unwrap();
    cfg.siglip = siglip.clone();
    let run = d.join("run");
    let r = run_train_paper(&data, &cfg, &run, &RunOptions::default()).unwrap();
    assert!(r.state.step > 0 && r.state.best_val_loss.unwrap().is_finite());
    // One feature file per distinct view and per distinct instruction used.
    let n_files = |sub: &str| {
        std::fs::read_dir(run.join("features").join(sub))
            .unwrap()
            .count()
    };
    let views: std::collections::BTreeSet<&str> =
        ds.samples().iter().map(|s| s.image.as_str()).collect();
    let texts: std::collections::BTreeSet<&str> = ds
        .samples()
        .iter()
        .map(|s| s.instruction.as_str())
        .collect();
    assert_eq!(n_files("views"), views.len());
    assert_eq!(n_files("texts"), 2 * texts.len());
    // Extending the run by an epoch resumes it; the cached features are reused.
    let before = std::fs::metadata(run.join("features/views"))
        .unwrap()
        .modified()
        .unwrap();
    let r2 = run_train_paper(
        &data,
        &PaperTrainConfig {
            epochs: 2,
            ..cfg.clone()
        },
        &run,
        &RunOptions::default(),
    )
    .unwrap();
    assert_eq!(r2.state.epoch, 2);
    assert_eq!(
        std::fs::metadata(run.join("features/views"))
            .unwrap()
            .modified()
            .unwrap(),
        before
    );
    // The run directory is a checkpoint for eval.
    let job = EvalJob {
        data: data.clone(),
        split: Split::All,
        checkpoint: Some(run.clone()),
        methods: vec!["cofl".into(), "gt".into()],
        settings: MethodSettings {
            grid: 16,
            ..MethodSettings::default()
        },
        method_options: Default::default(),
        limit: Some(4),
        json: None,
        episodes: None,
        out: None,
        gallery_rows: 1,
        goal_hint: false,
    };
    let e = run_eval(&job, false).unwrap();
    let (_, s) = &e.summaries[0];
    assert!(s.fge.is_finite() && s.ae.unwrap().is_finite() && s.episodes == 4);
}
