//! The Diffusion-Policy baselines end to end through the library (the code behind `cofl train
//! --preset dp-*` and `cofl eval --methods dp-*`): synthesise a few scenes, train each tiny
//! baseline a few steps (resuming once), evaluate it beside the straight line with several
//! seeds and the pseudo receding horizon, and refuse bad flags with one clear error.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cofl::checkpoint::{Checkpoint, DpModel};
use cofl::data::dataset::{Shard, SynthConfig};
use cofl::data::loader::Split;
use cofl::data_job::run_synth;
use cofl::eval_job::{EvalJob, run_eval};
use cofl::methods::MethodSettings;
use cofl::methods::dp::{DpFlags, DpSettings, apply_dp_flags, evaluate_dp};
use cofl::model::dp::{DpMethod, DpSize, TransformerConfig, UnetConfig};
use cofl::presets::DpTrainConfig;
use cofl::train_job::{PresetConfig, RunOptions, TrainJob, TrainOverrides, TrainPreset};

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("dp")
        .join(name);
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn tiny_synth(data: &Path) {
    let mut synth: SynthConfig = toml::from_str(
        "val_fraction = 0.5\n[render]\nsize = 48\noblique_views = 1\n[samples]\nper_view = 1\nmin_target_pixels = 6\n",
    )
    .unwrap();
    synth.scenes = 4;
    synth.seed = 21;
    run_synth(data, &synth, Shard::ALL, false).unwrap();
}

/// Every tensor of a safetensors file as its raw bytes, read from the format itself (an 8-byte
/// little-endian header length, a JSON header of `data_offsets`, the data).
fn tensor_bytes(path: &Path) -> BTreeMap<String, Vec<u8>> {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: BTreeMap<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let data = &bytes[8 + n..];
    header
        .into_iter()
        .filter(|(k, _)| k != "__metadata__")
        .map(|(k, v)| {
            let o = &v["data_offsets"];
            let (a, b) = (
                o[0].as_u64().unwrap() as usize,
                o[1].as_u64().unwrap() as usize,
            );
            (k, data[a..b].to_vec())
        })
        .collect()
}

/// The recipe shrunk for a test: 32² images, d = 32, small denoisers, T = 16.
fn small(method: DpMethod) -> DpTrainConfig {
    let mut c = DpTrainConfig::recipe(method, DpSize::Tiny);
    c.epochs = 1;
    c.batch_size = 4;
    c.image_size = 32;
    c.warmup_steps = 2;
    c.model.hidden_size = 32;
    c.model.vision_hidden_size = 32;
    c.model.text_hidden_size = 32;
    c.model.intermediate_size = 64;
    c.model.num_fusion_layers = 1;
    c.encoders.cnn_channels = vec![8, 16];
    c.encoders.grid_size = 4;
    c.dp.horizon = 16;
    c.dp.unet = UnetConfig {
        time_embed_dim: 16,
        down_dims: vec![16, 32],
        kernel_size: 5,
        n_groups: 8,
    };
    c.dp.transformer = TransformerConfig {
        num_layers: 1,
        num_heads: 4,
        hidden_size: 32,
    };
    c
}

#[test]
fn each_baseline_trains_resumes_and_evaluates() {
    let d = scratch("e2e");
    let data = d.join("data");
    tiny_synth(&data);
    let mut ckpts = Vec::new();
    for m in DpMethod::ALL {
        let run = d.join(m.name());
        let job = TrainJob {
            data: data.clone(),
            config: PresetConfig::Dp(small(m)),
            out: run.clone(),
            options: RunOptions::default(),
        };
        let r = job.run().unwrap();
        assert!(r.state.step > 0 && r.state.best_val_loss.unwrap().is_finite());
        // A second invocation with more epochs resumes from the first's state.
        let mut more = small(m);
        more.epochs = 2;
        let r2 = TrainJob {
            config: PresetConfig::Dp(more),
            ..job.clone()
        }
        .run()
        .unwrap();
        assert_eq!(r2.state.epoch, 2);
        assert_eq!(r2.state.step, 2 * r.state.step);
        let best = run.join("best");
        let ck = Checkpoint::open(&best).unwrap();
        assert_eq!(ck.preset(), "dp");
        let model = ck.model::<DpModel>().unwrap();
        assert_eq!(model.config.method, m);
        assert!(
            model.s_delta > 0.0 && model.s_delta < 0.1,
            "{}",
            model.s_delta
        );
        ckpts.push((m, best));
    }
    // A warm start on another checkpoint's encoders, kept frozen: the encoders leave the run
    // exactly as they came in.
    let source = ckpts[0].1.clone();
    let mut warm = small(DpMethod::CFlow);
    warm.init_from = Some(source.clone());
    warm.freeze_encoders = true;
    let run = d.join("warm");
    TrainJob {
        data: data.clone(),
        config: PresetConfig::Dp(warm),
        out: run.clone(),
        options: RunOptions::default(),
    }
    .run()
    .unwrap();
    let (before, after) = (
        tensor_bytes(&source.join("model.safetensors")),
        tensor_bytes(&run.join("best/model.safetensors")),
    );
    let encoders: Vec<&String> = after
        .keys()
        .filter(|k| k.starts_with("image_encoder.") || k.starts_with("text_encoder."))
        .collect();
    assert!(!encoders.is_empty());
    for k in encoders {
        assert_eq!(after[k], before[k], "{k} changed");
    }
    assert!(
        after
            .iter()
            .any(|(k, v)| k.starts_with("denoiser.") && before.get(k) != Some(v)),
        "the denoiser did not train"
    );
    let mut options = BTreeMap::new();
    let methods: Vec<String> = ["naive"]
        .iter()
        .map(|s| s.to_string())
        .chain(DpMethod::ALL.iter().map(|m| m.name().to_string()))
        .collect();
    apply_dp_flags(
        &DpFlags {
            steps: Some(3),
            seeds: Some(2),
            rh_segments: Some(2),
            checkpoints: ckpts
                .iter()
                .map(|(m, p)| format!("{}={}", m.name(), p.display()))
                .collect(),
        },
        &methods,
        &mut options,
    )
    .unwrap();
    let job = EvalJob {
        data: data.clone(),
        split: Split::Val,
        checkpoint: None,
        methods: methods.clone(),
        settings: MethodSettings::default(),
        method_options: options,
        limit: Some(3),
        json: Some(d.join("eval.json")),
        episodes: Some(d.join("episodes.jsonl")),
        out: None,
        gallery_rows: 2,
        goal_hint: false,
    };
    let report = run_eval(&job, false).unwrap();
    let episodes = report.summaries[0].1.episodes;
    assert!(episodes > 0);
    for (name, s) in &report.summaries {
        assert!(
            s.fge.is_finite() && s.cr.is_finite() && s.curv.is_finite(),
            "{name}"
        );
        assert_eq!(s.episodes, episodes, "{name}: the same episodes as naive");
        assert!(s.latency_ms.unwrap() >= 0.0);
        let want = if name == "naive" { 1 } else { 2 };
        assert_eq!(s.seeds, want, "{name}");
    }
    // One line per (episode, method, seed).
    let lines = std::fs::read_to_string(d.join("episodes.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), episodes * (1 + 3 * 2));
    // The sweep building block: one seed, two settings of the step count.
    let base = EvalJob {
        methods: vec!["naive".into()],
        method_options: BTreeMap::new(),
        json: None,
        episodes: None,
        ..job.clone()
    };
    let (m, dir) = &ckpts[1];
    let one = |steps| {
        let s = DpSettings {
            checkpoint: Some(dir.clone()),
            steps,
            seeds: 1,
            seed: 42,
            rh_segments: 1,
        };
        evaluate_dp(&base, *m, &s, false).unwrap()
    };
    let (a, b) = (one(1), one(1));
    let fge = |r: &cofl::eval_job::EvalReport| {
        r.summaries
            .iter()
            .find(|(n, _)| n == m.name())
            .unwrap()
            .1
            .fge
    };
    assert_eq!(fge(&a), fge(&b), "a fixed seed is deterministic");
    assert!(fge(&one(4)).is_finite());
}

#[test]
fn bad_flags_and_configs_are_one_clear_error() {
    let methods = vec!["dp-c-ddpm".to_string()];
    let mut o = BTreeMap::new();
    for (flags, want) in [
        (
            DpFlags {
                checkpoints: vec!["dp-c-ddpm".into()],
                ..DpFlags::default()
            },
            "expected NAME=DIR",
        ),
        (
            DpFlags {
                checkpoints: vec!["cofl=x".into()],
                ..DpFlags::default()
            },
            "not a DP method",
        ),
        (
            DpFlags {
                checkpoints: vec!["dp-t-ddpm=x".into()],
                ..DpFlags::default()
            },
            "not among --methods",
        ),
    ] {
        let e = apply_dp_flags(&flags, &methods, &mut o)
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "{e}");
    }
    let e = DpSettings {
        steps: 0,
        ..DpSettings::default()
    }
    .validate("dp-c-ddpm")
    .unwrap_err()
    .to_string();
    assert!(e.contains("--dp-steps"), "{e}");
    let e = cofl::methods::dp::DpPolicyMethod::open(
        DpMethod::CDdpm,
        DpSettings {
            checkpoint: Some(PathBuf::from("/nonexistent/dp")),
            ..DpSettings::default()
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("dp-c-ddpm") && e.contains("checkpoint"), "{e}");
    // A configuration file naming another method than --preset, and --size with a file.
    let d = scratch("configs");
    let f = d.join("dp.toml");
    std::fs::write(&f, "method = \"dp-c-flow\"\n").unwrap();
    let e = TrainJob::config_from_file_and_overrides(
        TrainPreset::Dp(DpMethod::CDdpm),
        Some(&f),
        &TrainOverrides::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("differs from --preset dp-c-ddpm"), "{e}");
    std::fs::write(&f, "method = \"dp-c-ddpm\"\nbogus = 1\n").unwrap();
    let e = TrainJob::config_from_file_and_overrides(
        TrainPreset::Dp(DpMethod::CDdpm),
        Some(&f),
        &TrainOverrides::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("bogus"), "{e}");
    // Frozen encoders need weights to freeze.
    std::fs::write(&f, "method = \"dp-c-ddpm\"\nfreeze_encoders = true\n").unwrap();
    let e = TrainJob::config_from_file_and_overrides(
        TrainPreset::Dp(DpMethod::CDdpm),
        Some(&f),
        &TrainOverrides::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("freeze_encoders") && e.contains("init_from"),
        "{e}"
    );
    // The DP recipe shares the shipped CoFL tiny encoder and fusion widths.
    let shipped: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(cofl::checkpoint::tiny_checkpoint_dir().join("config.json"))
            .unwrap(),
    )
    .unwrap();
    let r = DpTrainConfig::recipe(DpMethod::TDdpm, DpSize::Tiny);
    let enc = &shipped["encoders"];
    assert_eq!(
        enc["cnn_channels"],
        serde_json::json!(r.encoders.cnn_channels)
    );
    assert_eq!(enc["grid_size"], serde_json::json!(r.encoders.grid_size));
    assert_eq!(
        enc["text_intermediate_size"],
        serde_json::json!(r.encoders.text_intermediate_size)
    );
    for k in [
        "hidden_size",
        "num_fusion_layers",
        "num_attention_heads",
        "intermediate_size",
    ] {
        let ours = serde_json::to_value(&r.model).unwrap()[k].clone();
        assert_eq!(shipped["model"][k], ours, "{k}");
    }
    assert_eq!(shipped["image_size"], serde_json::json!(r.image_size));
}
