//! `cofl eval --methods vlm,vlm-planner` against a loopback stand-in of an OpenAI-compatible
//! server (`cofl::vlm::stub`, answering from the dataset's ground truth): the
//! flags and environment variables, a logged run replayed offline, and one-line errors that
//! never show the key.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

use cofl::data::loader::Split;
use cofl::vlm::stub::{Oracle, Received, Reply, Stub};

/// The loopback stub, started.
fn start_stub(handler: impl Fn(&Received, usize) -> Reply + Send + Sync + 'static) -> Stub {
    Stub::start(handler).unwrap()
}

const KEY: &str = "sk-cli-SECRET-9876543210";

/// `cofl` with no `COFL_VLM_*` variables from the caller's environment.
fn cofl() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cofl"));
    for v in ["COFL_VLM_BASE_URL", "COFL_VLM_MODEL", "COFL_VLM_API_KEY"] {
        c.env_remove(v);
    }
    c
}

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("cli-vlm")
        .join(name);
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "failed: {}", text(&out));
    assert!(!text(&out).contains(KEY), "the key in the output");
    String::from_utf8(out.stdout).unwrap()
}

/// Expect failure with one line on stderr containing `want` and not the key.
fn run_err(cmd: &mut Command, want: &str) {
    let out = cmd.output().unwrap();
    assert!(!out.status.success(), "unexpected success: {}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err:?}");
    assert!(err.contains(want), "{err:?} should mention {want:?}");
    assert!(!text(&out).contains(KEY), "the key in {err:?}");
}

fn eval(data: &Path, methods: &str) -> Command {
    let mut c = cofl();
    c.args(["eval", "--data"])
        .arg(data)
        .args(["--split", "all", "--limit", "4", "--grid", "16", "--quiet"])
        .args(["--methods", methods]);
    c
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn eval_runs_the_vlm_baselines_against_a_local_server_and_replays_the_log() {
    let d = scratch("e2e");
    let data = d.join("data");
    run_ok(
        cofl()
            .args([
                "data", "synth", "--scenes", "2", "--seed", "7", "--size", "48", "--quiet",
            ])
            .arg("--out")
            .arg(&data),
    );
    let oracle = Oracle::new(&data, Split::All).unwrap();
    let stub = start_stub(move |req, _| match oracle.answer(req) {
        Some(a) => Reply::Content(a),
        None => Reply::Status(404, r#"{"error": "no such episode"}"#.into()),
    });
    let (live, log) = (d.join("live.json"), d.join("log"));
    let out = run_ok(
        eval(&data, "vlm,vlm-planner")
            .args(["--vlm-base-url", &stub.base_url(), "--vlm-model", "M"])
            .arg("--vlm-log")
            .arg(&log)
            .arg("--json")
            .arg(&live)
            .env("COFL_VLM_API_KEY", KEY),
    );
    assert!(
        out.contains("Pure VLM") && out.contains("VLM+Planner"),
        "{out}"
    );
    assert!(
        out.contains("VLM replies: 4 episodes, 4 requests, 0 failed"),
        "{out}"
    );
    let reqs = stub.requests();
    assert_eq!(reqs.len(), 8);
    for r in &reqs {
        assert_eq!(r.body["model"], "M");
        assert_eq!(
            r.header("authorization"),
            Some(format!("Bearer {KEY}").as_str())
        );
    }
    let doc = json(&live);
    let m = &doc["methods"];
    assert!(m["vlm"]["fge"].as_f64().unwrap() < 0.01, "{}", m["vlm"]);
    assert!(m["vlm-planner"]["fge"].as_f64().unwrap().is_finite());
    assert_eq!(m["vlm"]["vlm"]["failed"].as_u64(), Some(0));
    drop(stub);

    // The environment instead of flags; then offline, from the log alone.
    let replayed = d.join("replay.json");
    run_ok(
        eval(&data, "vlm,vlm-planner")
            .arg("--vlm-replay")
            .arg(&log)
            .arg("--json")
            .arg(&replayed),
    );
    let again = json(&replayed);
    for method in ["vlm", "vlm-planner"] {
        assert_eq!(again["methods"][method], m[method], "{method}");
    }
    for p in walk(&log) {
        let t = String::from_utf8_lossy(&std::fs::read(&p).unwrap()).into_owned();
        assert!(!t.contains(KEY), "{} holds the key", p.display());
    }

    // One-line errors.
    run_err(&mut eval(&data, "vlm"), "--vlm-base-url");
    run_err(
        eval(&data, "vlm").args(["--vlm-base-url", "http://127.0.0.1:9/v1"]),
        "--vlm-model",
    );
    run_err(
        eval(&data, "vlm-planner").args(["--vlm-base-url", "ftp://x", "--vlm-model", "M"]),
        "--vlm-base-url",
    );
    run_err(
        eval(&data, "vlm")
            .env("COFL_VLM_BASE_URL", "http://127.0.0.1:9/v1")
            .env("COFL_VLM_MODEL", "M")
            .args(["--vlm-timeout", "0"]),
        "--vlm-timeout",
    );
    run_err(
        eval(&data, "vlm")
            .args(["--vlm-replay"])
            .arg(d.join("none")),
        "--vlm-replay",
    );
    let stub =
        start_stub(|_, _| Reply::Status(401, format!(r#"{{"error": "invalid key {KEY}"}}"#)));
    run_err(
        eval(&data, "vlm")
            .args(["--vlm-base-url", &stub.base_url(), "--vlm-model", "M"])
            .args(["--vlm-api-key", KEY]),
        "HTTP 401 (authentication failed",
    );
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}
