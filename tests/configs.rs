//! Every committed training configuration parses as a `TrainConfig` (the study rows of
//! `tools/study/` and the shipped `models/cofl-tiny/train.toml`) or, with `preset = "dp"`, as a
//! valid `DpTrainConfig`, and a misspelt key is an error instead of a silently ignored setting.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use cofl::presets::DpTrainConfig;
use cofl::train_job::TrainConfig;

fn parse(text: &str) -> Result<TrainConfig, toml::de::Error> {
    toml::from_str(text)
}

#[test]
fn committed_configs_parse_and_unknown_keys_are_refused() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = vec![root.join("models/cofl-tiny/train.toml")];
    let mut study: Vec<_> = std::fs::read_dir(root.join("tools/study"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    study.sort();
    assert!(study.len() >= 4, "{study:?}");
    files.extend(study);
    let mut dp = 0;
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        if text.lines().any(|l| l.trim() == "preset = \"dp\"") {
            let cfg: DpTrainConfig =
                toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            cfg.validate("")
                .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            dp += 1;
            continue;
        }
        let cfg = parse(&text).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        assert!(cfg.batch_size > 0, "{}", f.display());
    }
    assert!(dp >= 3, "the three DP baselines' configurations");
    let shipped = std::fs::read_to_string(&files[0]).unwrap();
    for (typo, at) in [
        ("pixel_channel = 32\n", "[encoders]\n"),
        ("hiden_size = 64\n", "[model]\n"),
        ("lr_peak = 1.0\n", "[optim]\n"),
        ("grids = 3\n", "[sampler]\n"),
        ("budget = 60\n", ""),
    ] {
        let text = if at.is_empty() {
            format!("{typo}{shipped}")
        } else {
            shipped.replacen(at, &format!("{at}{typo}"), 1)
        };
        let err = parse(&text).expect_err(typo).to_string();
        assert!(err.contains("unknown"), "{typo}: {err}");
    }
}

#[test]
fn augmentation_settings_are_range_checked() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let hinted = std::fs::read_to_string(root.join("tools/study/hinted-jitter.toml")).unwrap();
    let cfg = parse(&hinted).unwrap();
    assert!(cfg.hint_jitter > 0.0 && cfg.goal_hint_cells > 0);
    cfg.validate("").unwrap();
    for (bad, why) in [
        (
            TrainConfig {
                hint_jitter: 1.5,
                ..cfg.clone()
            },
            "hint_jitter",
        ),
        (
            TrainConfig {
                hint_jitter: 0.5,
                goal_hint_cells: 0,
                ..cfg.clone()
            },
            "only with goal_hint_cells",
        ),
        (
            TrainConfig {
                hint_file: Some("hints.jsonl".into()),
                goal_hint_cells: 0,
                hint_jitter: 0.0,
                ..cfg.clone()
            },
            "hint_file: only with goal_hint_cells",
        ),
        (
            TrainConfig {
                hint_file_share: 1.5,
                ..cfg.clone()
            },
            "hint_file_share",
        ),
        (
            TrainConfig {
                shift: 0.7,
                ..cfg.clone()
            },
            "shift",
        ),
    ] {
        let err = bad.validate("").expect_err(why).to_string();
        assert!(err.contains(why), "{why}: {err}");
    }
    let cut = std::fs::read_to_string(root.join("tools/study/ground-cut.toml")).unwrap();
    assert_eq!(
        parse(&cut).unwrap().shift_rule,
        cofl_data::shift::ShiftRule::Instances
    );
    let err = parse(&cut.replace("\"instances\"", "\"objects\""))
        .expect_err("an unknown rule")
        .to_string();
    assert!(err.contains("unknown variant"), "{err}");
}

/// The segmenter-only mode and the class-balanced semantic loss: the study configs parse and
/// validate, and every combination the trainer cannot honour is refused naming the key.
#[test]
fn segmenter_only_and_semantic_balance_are_checked() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("tools/study/seg-balance.toml")).unwrap();
    let cfg = parse(&text).unwrap();
    assert!(cfg.segmenter_only && cfg.semantic_balance == 0.5);
    cfg.validate("").unwrap();
    let plain = std::fs::read_to_string(root.join("tools/study/seg-only.toml")).unwrap();
    let plain = parse(&plain).unwrap();
    assert!(plain.segmenter_only && plain.semantic_balance == 0.0);
    plain.validate("").unwrap();
    let mut no_segmenter = cfg.clone();
    no_segmenter.encoders.segmenter_channels.clear();
    for (bad, why) in [
        (
            TrainConfig {
                semantic_balance: 1.5,
                ..cfg.clone()
            },
            "semantic_balance",
        ),
        (
            TrainConfig {
                semantic_weight: 0.0,
                ..cfg.clone()
            },
            "semantic_balance",
        ),
        (
            TrainConfig {
                semantic_balance: 0.0,
                semantic_weight: 0.0,
                ..cfg.clone()
            },
            "segmenter_only",
        ),
        (
            TrainConfig {
                dense_goal_weight: 1.0,
                ..cfg.clone()
            },
            "segmenter_only",
        ),
        (no_segmenter, "segmenter_only"),
    ] {
        let err = bad.validate("").expect_err(why).to_string();
        assert!(err.contains(why), "{why}: {err}");
    }
}
