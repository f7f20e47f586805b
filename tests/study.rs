//! `cofl study` end to end through the library (`cofl::study::run_study`): the rollout-rule and
//! grid-size studies on a tiny synthetic dataset and the shipped tiny checkpoint (no training),
//! and one training study (query self-attention off / on) at a budget of a few seconds per
//! variant, resumed without retraining and extended with a larger budget.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use cofl::checkpoint::tiny_checkpoint_dir;
use cofl::data::dataset::{Shard, SynthConfig};
use cofl::data_job::run_synth;
use cofl::methods::MethodSettings;
use cofl::study::{StudyJob, StudyPreset, run_study};
use cofl::train_job::TrainState;

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("study")
        .join(name);
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn tiny_synth(data: &Path, seed: u64) {
    let mut synth: SynthConfig = toml::from_str(
        "val_fraction = 0.5\n[render]\nsize = 48\noblique_views = 1\n[samples]\nper_view = 1\nmin_target_pixels = 6\n",
    )
    .unwrap();
    synth.scenes = 4;
    synth.seed = seed;
    run_synth(data, &synth, Shard::ALL, false).unwrap();
}

fn job(study: &str, data: &Path, out: &Path) -> StudyJob {
    StudyJob {
        study: study.into(),
        data: data.to_path_buf(),
        out: out.to_path_buf(),
        budget_s: 1800.0,
        limit: 4,
        checkpoint: None,
        config: None,
        jobs: 1,
        preset: StudyPreset::Tiny,
        siglip: None,
        settings: MethodSettings {
            grid: 24,
            ..MethodSettings::default()
        },
        progress: false,
    }
}

/// Every row's `keys` are finite numbers; the three files are in `out`.
fn check_outputs(out: &Path, rows: usize, keys: &[&str]) -> serde_json::Value {
    for f in ["table.md", "study.json", "plot.png"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("study.json")).unwrap()).unwrap();
    let got = doc["table"]["rows"].as_array().unwrap();
    assert_eq!(got.len(), rows);
    for r in got {
        for k in keys {
            let v = r["values"][k].as_f64();
            assert!(
                v.is_some_and(f64::is_finite),
                "{}: {k} = {v:?}",
                r["variant"]
            );
        }
    }
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(md.lines().filter(|l| l.starts_with("| ")).count() > rows);
    assert!(image::open(out.join("plot.png")).unwrap().width() > 400);
    doc
}

#[test]
fn rollout_rule_and_grid_size_run_on_a_checkpoint_without_training() {
    let d = scratch("inference");
    let data = d.join("data");
    tiny_synth(&data, 21);
    let out = d.join("rollout-rule");
    let mut j = job("rollout-rule", &data, &out);
    j.checkpoint = Some(tiny_checkpoint_dir());
    let report = run_study(&j).unwrap();
    // 4 α × 5 β, no stabilizer, unit speed; on the model's field and on the ground truth.
    let keys = ["fge", "cr", "curv", "success", "gt_fge", "gt_cr", "gt_curv"];
    let doc = check_outputs(&out, 22, &keys);
    assert_eq!(doc["table"]["rows"][0]["values"]["episodes"], 4.0);
    assert!(report.markdown.contains("unit speed"));
    // The rules do differ: unit speed ignores the predicted magnitude.
    let row = |name: &str| {
        report
            .table
            .rows
            .iter()
            .find(|r| r.variant.starts_with(name))
            .unwrap()
            .values["curv"]
            .unwrap()
    };
    assert_ne!(row("unit speed"), row("stabilized α=1, β=0.01"));
    assert!(
        !out.join("runs").exists(),
        "an inference study trains nothing"
    );

    let out = d.join("grid-size");
    let mut j = job("grid-size", &data, &out);
    j.checkpoint = Some(tiny_checkpoint_dir());
    let report = run_study(&j).unwrap();
    check_outputs(&out, 7, &["fge", "cr", "latency_ms", "nodes"]);
    let nodes: Vec<f64> = report
        .table
        .rows
        .iter()
        .map(|r| r.values["nodes"].unwrap())
        .collect();
    assert!(
        nodes[6] > nodes[0],
        "a finer grid decodes more nodes: {nodes:?}"
    );
}

/// The DP studies on the shipped tiny DP-T-DDPM: a row per step count (segment count) beside the
/// shipped CoFL's reference row, and a CoFL checkpoint is refused.
#[test]
fn the_dp_studies_sweep_steps_and_segments_of_a_dp_checkpoint() {
    let d = scratch("dp");
    let data = d.join("data");
    tiny_synth(&data, 23);
    let dp = cofl::methods::dp::default_checkpoint(cofl::model::dp::DpMethod::TDdpm);
    let keys = ["fge", "cr", "curv", "success", "latency_ms"];
    let out = d.join("dp-steps");
    let mut j = job("dp-steps", &data, &out);
    j.limit = 2;
    j.checkpoint = Some(dp.clone());
    let report = run_study(&j).unwrap();
    let doc = check_outputs(&out, 9, &keys);
    assert_eq!(
        doc["table"]["rows"][0]["variant"],
        "CoFL (shipped, reference)"
    );
    assert_eq!(doc["table"]["rows"][1]["values"]["episodes"], 2.0);
    // The step count changes the samples (the noise seed is fixed): K = 1 and K = 20 differ.
    let fge1: Vec<f64> = report.table.rows[1..]
        .iter()
        .map(|r| r.values["fge"].unwrap())
        .collect();
    assert_ne!(fge1[0], fge1[7], "{fge1:?}");
    let out = d.join("rh-segments");
    let mut j = job("rh-segments", &data, &out);
    j.limit = 2;
    j.checkpoint = Some(dp);
    let report = run_study(&j).unwrap();
    check_outputs(&out, 7, &keys);
    assert!(report.markdown.contains("n = 10"));
    // The segments re-query the policy: the trajectories differ from one open-loop chunk.
    let fge = |i: usize| report.table.rows[i].values["fge"].unwrap();
    assert_ne!(fge(1), fge(6));
    // Without --checkpoint: each shipped baseline is a series of its own.
    let out = d.join("rh-all");
    let mut j = job("rh-segments", &data, &out);
    j.limit = 1;
    let report = run_study(&j).unwrap();
    check_outputs(&out, 1 + 3 * 6, &keys);
    let series: std::collections::BTreeSet<&str> = report
        .table
        .rows
        .iter()
        .map(|r| r.series.as_str())
        .collect();
    assert_eq!(series.len(), 4, "CoFL and the three baselines: {series:?}");
    assert!(
        report.markdown.contains("DP-C-Flow/ODE n = 10"),
        "{}",
        report.markdown
    );
    let mut j = job("dp-steps", &data, &d.join("wrong"));
    j.checkpoint = Some(tiny_checkpoint_dir());
    let e = cofl::io::error_line(&run_study(&j).unwrap_err());
    assert!(e.contains("DP baseline"), "{e}");
}

fn state(run: &Path) -> TrainState {
    serde_json::from_str(&std::fs::read_to_string(run.join("state.json")).unwrap()).unwrap()
}

#[test]
fn a_training_study_trains_each_variant_at_the_budget_and_resumes_per_variant() {
    let d = scratch("training");
    let data = d.join("data");
    tiny_synth(&data, 22);
    let config = d.join("tiny.toml");
    std::fs::write(
        &config,
        "batch_size = 4\nqueries = 32\nimage_size = 32\nwarmup_steps = 2\nseed = 3\n[model]\nhidden_size = 32\nnum_attention_heads = 2\nintermediate_size = 64\nvision_hidden_size = 32\ntext_hidden_size = 32\nnum_fourier_features = 8\n[encoders]\ncnn_channels = [8, 16]\ngrid_size = 4\n",
    )
    .unwrap();
    let out = d.join("qsa");
    let mut j = job("query-self-attention", &data, &out);
    j.config = Some(config);
    j.budget_s = 2.0;
    run_study(&j).unwrap();
    let keys = [
        "fge",
        "cr",
        "val_loss",
        "samples",
        "params_m",
        "head_params_m",
    ];
    let doc = check_outputs(&out, 2, &keys);
    let rows = doc["table"]["rows"].as_array().unwrap();
    // Self-attention adds decoder weights.
    let head = |i: usize| rows[i]["values"]["head_params_m"].as_f64().unwrap();
    assert!(head(1) > head(0));
    let runs =
        ["query-self-attention-off", "query-self-attention-on"].map(|r| out.join("runs").join(r));
    let first: Vec<TrainState> = runs.iter().map(|r| state(r)).collect();
    for s in &first {
        assert!(s.elapsed_s >= 2.0 && s.step > 0, "{s:?}");
    }
    // Rerun: finished variants are neither retrained nor re-evaluated.
    let evals: Vec<String> = runs
        .iter()
        .map(|r| std::fs::read_to_string(r.join("study-eval.json")).unwrap())
        .collect();
    let log_len = |r: &Path| std::fs::read_to_string(r.join("log.jsonl")).unwrap().len();
    let logs: Vec<usize> = runs.iter().map(|r| log_len(r)).collect();
    run_study(&j).unwrap();
    for (i, r) in runs.iter().enumerate() {
        assert_eq!(state(r), first[i], "variant {i} was retrained");
        assert_eq!(log_len(r), logs[i]);
        assert_eq!(
            std::fs::read_to_string(r.join("study-eval.json")).unwrap(),
            evals[i]
        );
    }
    // A larger budget resumes each variant where it stopped (two at once) and re-evaluates it.
    j.budget_s = 3.5;
    j.jobs = 2;
    run_study(&j).unwrap();
    for (i, r) in runs.iter().enumerate() {
        let s = state(r);
        assert!(s.step > first[i].step && s.elapsed_s >= 3.5, "{s:?}");
        assert!(log_len(r) > logs[i]);
    }
    check_outputs(&out, 2, &keys);
    // Another base configuration into the same --out is refused, naming the run directory.
    let other = d.join("other.toml");
    let text = std::fs::read_to_string(j.config.as_ref().unwrap()).unwrap();
    std::fs::write(&other, text.replace("seed = 3", "seed = 4")).unwrap();
    j.config = Some(other);
    let e = cofl::io::error_line(&run_study(&j).unwrap_err());
    assert!(
        e.contains("different configuration") && e.contains("query-self-attention-o"),
        "{e}"
    );
}

#[test]
fn bad_study_arguments_are_one_clear_error() {
    let d = scratch("bad");
    let data = d.join("no-data");
    let err = |j: &StudyJob| cofl::io::error_line(&run_study(j).unwrap_err());
    let e = err(&job("fusion-width", &data, &d.join("a")));
    assert!(
        e.contains("unknown study") && e.contains("fusion-depth"),
        "{e}"
    );
    let e = err(&job("rollout-rule", &data, &d.join("b")));
    assert!(e.contains("needs --checkpoint"), "{e}");
    let mut j = job("coverage", &data, &d.join("c"));
    j.checkpoint = Some(tiny_checkpoint_dir());
    assert!(err(&j).contains("--checkpoint applies only"));
    let mut j = job("grid-size", &data, &d.join("d"));
    j.checkpoint = Some(tiny_checkpoint_dir());
    j.jobs = 2;
    assert!(err(&j).contains("--jobs applies only"));
    let mut j = job("width", &data, &d.join("e"));
    j.jobs = 99;
    assert!(err(&j).contains("--jobs"));
    let mut j = job("width", &data, &d.join("f"));
    j.limit = 0;
    assert!(err(&j).contains("--limit"));
    // A training study on a directory that is no dataset names it.
    let e = err(&job("coverage", &data, &d.join("g")));
    assert!(e.contains("no-data"), "{e}");
    // The paper preset needs its towers; the tiny one and the inference studies take none.
    let mut j = job("width", &data, &d.join("h"));
    j.preset = StudyPreset::Paper;
    assert!(err(&j).contains("needs --siglip"));
    let mut j = job("width", &data, &d.join("i"));
    j.siglip = Some(d.join("siglip"));
    assert!(err(&j).contains("--siglip applies only to --preset paper"));
    let mut j = job("grid-size", &data, &d.join("j"));
    j.checkpoint = Some(tiny_checkpoint_dir());
    j.preset = StudyPreset::Paper;
    assert!(err(&j).contains("--preset applies only"));
}

/// `--preset paper`: the coverage study trains the paper preset's head (on stand-in SigLIP 2
/// towers with random weights, as a downloaded checkpoint is laid out) per variant at the budget,
/// each validated on the stratified queries, and evaluates each run.
#[test]
fn a_training_study_of_the_paper_preset_trains_and_evaluates_each_variant() {
    use cofl::model::paper_trainer::write_random_siglip;
    use cofl::model::siglip::SiglipConfig;
    let d = scratch("paper");
    let data = d.join("data");
    tiny_synth(&data, 22);
    let ds = cofl::data::loader::Dataset::open(&data).unwrap();
    let vocab = cofl::annotate::vocabulary_for(ds.labels()).unwrap();
    let words = cofl::model::tokenizer::instruction_words(&vocab, 20);
    let siglip = d.join("siglip");
    write_random_siglip(&siglip, &SiglipConfig::tiny(), &words, 4).unwrap();
    let config = d.join("paper.toml");
    std::fs::write(
        &config,
        "epochs = 50\nbatch_size = 4\nqueries = 32\nwarmup_steps = 2\nseed = 5\n[model]\nhidden_size = 32\nnum_fusion_layers = 1\nnum_decoder_layers = 1\nnum_attention_heads = 2\nintermediate_size = 64\nnum_fourier_features = 8\nmagnitude_hidden_sizes = [16]\ndirection_hidden_sizes = [16]\n",
    )
    .unwrap();
    let out = d.join("coverage");
    let mut j = job("coverage", &data, &out);
    j.preset = StudyPreset::Paper;
    j.siglip = Some(siglip);
    j.config = Some(config);
    j.budget_s = 2.0;
    let report = run_study(&j).unwrap();
    let keys = ["fge", "cr", "ae", "val_loss", "samples", "params_m"];
    let doc = check_outputs(&out, 3, &keys);
    assert_eq!(doc["table"]["rows"][0]["series"], "CoFL (paper)");
    assert!(report.markdown.contains("the paper preset") || report.markdown.contains("paper.toml"));
    for (r, sampler) in [
        ("coverage-full", "stratified"),
        ("coverage-tube", "tube"),
        ("coverage-on-trajectory", "on_trajectory"),
    ] {
        let run = out.join("runs").join(r);
        let s = state(&run);
        assert!(s.elapsed_s >= 2.0 && s.step > 0, "{r}: {s:?}");
        let cfg: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap())
                .unwrap();
        assert_eq!(cfg["preset"], "paper", "{r}");
        assert_eq!(cfg["sampler"]["kind"], sampler, "{r}");
        assert_eq!(cfg["val_sampler"]["kind"], "stratified", "{r}");
    }
}
