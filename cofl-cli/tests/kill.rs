//! Kill tests: `cofl data synth` and `cofl train` killed (SIGKILL) at pseudo-random instants —
//! inside a scene, inside a checkpoint save — resume to the same bytes as an uninterrupted run,
//! and a resume with another seed, other data or another configuration is refused in one line.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("kill")
        .join(name);
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn cofl(dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cofl"));
    c.args(args).current_dir(dir);
    c
}

fn run_ok(dir: &Path, args: &[&str]) -> String {
    let o = cofl(dir, args).output().unwrap();
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn run_err(dir: &Path, args: &[&str], want: &str) {
    let o = cofl(dir, args).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err:?}");
    assert!(err.contains(want), "{err:?} should contain {want:?}");
}

/// Start `args` and SIGKILL it after `after` (or let it finish first); true when it was killed.
fn kill_after(dir: &Path, args: &[&str], after: Duration) -> bool {
    let mut child = cofl(dir, args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while t.elapsed() < after {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    true
}

/// Deterministic pseudo-random delays in `[lo, hi)` milliseconds.
fn delays(seed: u64, n: usize, lo: u64, hi: u64) -> Vec<Duration> {
    let mut s = seed | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            Duration::from_millis(lo + s % (hi - lo))
        })
        .collect()
}

/// Every file under `root` (relative path → bytes), skipping `skip`ped names.
fn tree(root: &Path, skip: &[&str]) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, dir: &Path, skip: &[&str], out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if skip.contains(&name.as_str()) {
                continue;
            }
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, skip, out);
            } else {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = Vec::new();
    walk(root, root, skip, &mut out);
    out.sort();
    out
}

#[test]
fn killed_synthesis_resumes_to_the_same_bytes_and_refuses_another_seed() {
    let d = scratch("synth");
    let args = |out: &'static str, seed: &'static str| {
        vec![
            "data", "synth", "--scenes", "6", "--size", "64", "--views", "2", "--seed", seed,
            "--quiet", "--out", out,
        ]
    };
    let t = Instant::now();
    run_ok(&d, &args("whole", "3"));
    let whole_ms = t.elapsed().as_millis() as u64;
    for delay in delays(7, 4, whole_ms / 20 + 1, whole_ms / 2 + 2) {
        kill_after(&d, &args("killed", "3"), delay);
    }
    // An unfinished directory refuses another generator instead of mixing scenes.
    let killed = d.join("killed");
    if killed.join("generator.json").exists() && !killed.join("manifest.json").exists() {
        run_err(&d, &args("killed", "4"), "generator");
    }
    run_ok(&d, &args("killed", "3"));
    // manifest.json records the synthesis time; everything else is byte for byte the same.
    let skip = ["manifest.json"];
    assert_eq!(
        tree(&d.join("whole"), &skip),
        tree(&d.join("killed"), &skip)
    );
    // A finished directory refuses another seed too.
    run_err(
        &d,
        &args("killed", "4"),
        "different generator configuration",
    );
}

/// `run`'s state.json without its timing (`elapsed_s`).
fn state_of(run: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("state.json")).unwrap()).unwrap();
    v["elapsed_s"] = serde_json::Value::Null;
    v
}

/// A killed and resumed run `killed` ends as the uninterrupted `whole`: the same weights,
/// optimiser state, best checkpoint and state.
fn assert_same_run(whole: &Path, killed: &Path) {
    for f in [
        "model.safetensors",
        "optimizer.safetensors",
        "best/model.safetensors",
    ] {
        assert_eq!(
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(killed.join(f)).unwrap(),
            "{f}: a killed and resumed run ends with the same bytes"
        );
    }
    assert_eq!(state_of(whole), state_of(killed));
}

#[test]
fn killed_training_resumes_to_the_same_weights_and_refuses_other_data() {
    let d = scratch("train");
    std::fs::write(
        d.join("s.toml"),
        "val_fraction = 0.5\n[render]\nsize = 48\noblique_views = 0\n[samples]\nper_view = 2\nmin_target_pixels = 6\n",
    )
    .unwrap();
    for (seed, out) in [("2", "data"), ("5", "other")] {
        run_ok(
            &d,
            &[
                "data", "synth", "--scenes", "4", "--config", "s.toml", "--seed", seed, "--quiet",
                "--out", out,
            ],
        );
    }
    std::fs::write(
        d.join("t.toml"),
        "epochs = 6\nbatch_size = 4\nqueries = 16\nimage_size = 32\nwarmup_steps = 2\n[model]\nhidden_size = 16\nnum_attention_heads = 2\nintermediate_size = 32\nvision_hidden_size = 16\ntext_hidden_size = 16\nnum_fourier_features = 4\nmagnitude_hidden_sizes = [8]\ndirection_hidden_sizes = [8]\n[encoders]\ncnn_channels = [4, 8]\ngrid_size = 4\ntext_intermediate_size = 32\n",
    )
    .unwrap();
    let train = |out: &'static str, data: &'static str| {
        vec![
            "train", "--quiet", "--data", data, "--config", "t.toml", "--out", out,
        ]
    };
    let t = Instant::now();
    run_ok(&d, &train("whole", "data"));
    let whole_ms = t.elapsed().as_millis() as u64;
    let mut kills = 0;
    // Each kill lands within the first half of a whole run's time, so every invocation is killed
    // (resumed ones restart from their last checkpoint and need less).
    for delay in delays(11, 6, whole_ms / 20 + 1, whole_ms / 2 + 2) {
        kills += usize::from(kill_after(&d, &train("killed", "data"), delay));
    }
    assert!(kills > 0, "no run was killed (whole run: {whole_ms} ms)");
    run_ok(&d, &train("killed", "data"));
    assert_same_run(&d.join("whole"), &d.join("killed"));
    let state = |run: &str| state_of(&d.join(run));
    // Resuming with other data, or without the optimiser state, is refused.
    run_err(&d, &train("whole", "other"), "other data");
    let ck = state("whole")["checkpoint"].as_str().unwrap().to_string();
    std::fs::remove_file(d.join("whole").join(&ck).join("optimizer.safetensors")).unwrap();
    std::fs::write(
        d.join("t8.toml"),
        std::fs::read_to_string(d.join("t.toml"))
            .unwrap()
            .replace("epochs = 6", "epochs = 8"),
    )
    .unwrap();
    run_err(
        &d,
        &[
            "train", "--quiet", "--data", "data", "--config", "t8.toml", "--out", "whole",
        ],
        "optimizer.safetensors",
    );
}

/// The log's lines without their timings (`samples_per_s`, `elapsed_s`).
fn log_lines(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["samples_per_s"] = serde_json::Value::Null;
            v["elapsed_s"] = serde_json::Value::Null;
            v
        })
        .collect()
}

#[test]
fn training_killed_inside_an_epoch_resumes_from_its_checkpoint_there() {
    let d = scratch("train_mid");
    std::fs::write(
        d.join("s.toml"),
        "val_fraction = 0.25\n[render]\nsize = 48\noblique_views = 0\n[samples]\nper_view = 2\nmin_target_pixels = 6\n",
    )
    .unwrap();
    run_ok(
        &d,
        &[
            "data", "synth", "--scenes", "6", "--config", "s.toml", "--seed", "3", "--quiet",
            "--out", "data",
        ],
    );
    std::fs::write(
        d.join("t.toml"),
        "epochs = 3\nbatch_size = 2\nqueries = 16\nimage_size = 32\nwarmup_steps = 2\n[model]\nhidden_size = 16\nnum_attention_heads = 2\nintermediate_size = 32\nvision_hidden_size = 16\ntext_hidden_size = 16\nnum_fourier_features = 4\nmagnitude_hidden_sizes = [8]\ndirection_hidden_sizes = [8]\n[encoders]\ncnn_channels = [4, 8]\ngrid_size = 4\ntext_intermediate_size = 32\n",
    )
    .unwrap();
    let train = |out: &'static str| {
        vec![
            "train", "--quiet", "--data", "data", "--config", "t.toml", "--out", out,
        ]
    };
    run_ok(&d, &train("whole"));
    // Checkpoints after every step; killed as soon as state.json names one inside an epoch.
    let mut args = train("killed");
    args.extend(["--checkpoint-every", "0.001s"]);
    let mut child = cofl(&d, &args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let state_at = |run: &str| -> Option<serde_json::Value> {
        serde_json::from_str(&std::fs::read_to_string(d.join(run).join("state.json")).ok()?).ok()
    };
    let mut mid = None;
    while mid.is_none() && child.try_wait().unwrap().is_none() {
        mid = state_at("killed").filter(|s| s["epoch_examples"].as_u64().unwrap_or(0) > 0);
        std::thread::sleep(Duration::from_millis(1));
    }
    let _ = child.kill();
    child.wait().unwrap();
    let mid = mid.expect("state.json named a checkpoint inside an epoch before the run ended");
    assert!(mid["step"].as_u64().unwrap() > 0, "{mid}");
    // The resume continues that epoch: the same weights, optimiser, best checkpoint, state and log.
    run_ok(&d, &train("killed"));
    assert_same_run(&d.join("whole"), &d.join("killed"));
    assert_eq!(state_of(&d.join("killed"))["epoch_examples"], 0);
    assert_eq!(log_lines(&d.join("whole")), log_lines(&d.join("killed")));
}
