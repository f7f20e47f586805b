//! The VLM baselines (`vlm`, `vlm-planner`) against a loopback stand-in of an OpenAI-compatible
//! server that answers from the episodes' ground truth: the requests (model, decoding settings,
//! image, prompts), the parsing and retries of malformed replies, HTTP failures, the metrics of
//! the resulting paths (with oracle boxes VLM+Planner equals the oracle-perception planner),
//! the key kept out of every output, and `--vlm-replay` reproducing a logged run exactly.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use base64::Engine;
use serde_json::Value;

use cofl::data::loader::Split;
use cofl::data_job::run_import;
use cofl::eval_job::{EvalJob, EvalReport, run_eval_with};
use cofl::methods::MethodSettings;
use cofl::vlm::stub::{Oracle, Received, Reply, Stub};
use cofl::vlm::{ApiKey, VlmClient, VlmConfig, VlmOptions};

/// The loopback stub, started.
fn start_stub(handler: impl Fn(&Received, usize) -> Reply + Send + Sync + 'static) -> Stub {
    Stub::start(handler).unwrap()
}

const KEY: &str = "sk-test-SECRET-0123456789";

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("vlm")
        .join(name);
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Two 100 × 100 views of open floor with a chair, a table and a sofa (no walls: the
/// oracle-perception planner's structure layer is empty, so it plans on boxes alone), imported
/// as a dataset.
fn boxes_dataset(dir: &Path) -> PathBuf {
    let layout = dir.join("layout");
    for sub in ["rgb", "semantic"] {
        std::fs::create_dir_all(layout.join(sub)).unwrap();
    }
    std::fs::write(
        layout.join("labels.tsv"),
        "index\tname\trole\ttargetable\n0\tfloor\tfree\tno\n1\tchair\tobstacle\tyes\n2\ttable\tobstacle\tyes\n3\tsofa\tobstacle\tyes\n",
    )
    .unwrap();
    let colours = [
        [200u8, 190, 170],
        [150, 60, 40],
        [90, 60, 30],
        [40, 70, 150],
    ];
    for (v, shift) in [("roomA_0", 0u32), ("roomB_0", 12)] {
        let rects: [(u8, u32, u32, u32, u32); 3] = [
            (1, 20, 35, 60 - shift, 75 - shift),
            (2, 55 + shift / 2, 80, 20, 45),
            (3, 40, 50, 70, 95),
        ];
        let label = |x: u32, y: u32| {
            rects
                .iter()
                .find(|&&(_, r0, r1, c0, c1)| (r0..r1).contains(&y) && (c0..c1).contains(&x))
                .map_or(0, |r| r.0)
        };
        let sem = image::GrayImage::from_fn(100, 100, |x, y| image::Luma([label(x, y)]));
        let rgb = image::RgbImage::from_fn(100, 100, |x, y| {
            let c = colours[label(x, y) as usize];
            let n = ((x * 7 + y * 13) % 9) as u8;
            image::Rgb([c[0].saturating_add(n), c[1], c[2].saturating_sub(n)])
        });
        sem.save(layout.join("semantic").join(format!("{v}.png")))
            .unwrap();
        rgb.save(layout.join("rgb").join(format!("{v}.png")))
            .unwrap();
    }
    let data = dir.join("data");
    let r = run_import(&layout, &data, 3, 0.0, true).unwrap();
    assert!(r.skipped.is_empty(), "{:?}", r.skipped);
    data
}

fn job(data: &Path, methods: &[&str], out: &Path, limit: Option<usize>) -> EvalJob {
    EvalJob {
        data: data.to_path_buf(),
        split: Split::All,
        checkpoint: None,
        methods: methods.iter().map(|m| m.to_string()).collect(),
        settings: MethodSettings {
            grid: 16,
            ..MethodSettings::default()
        },
        method_options: Default::default(),
        limit,
        json: Some(out.join("eval.json")),
        episodes: Some(out.join("episodes.jsonl")),
        out: None,
        gallery_rows: 1,
        goal_hint: false,
    }
}

fn live(stub: &Stub, log: Option<PathBuf>) -> VlmOptions {
    VlmOptions {
        base_url: Some(stub.base_url()),
        model: Some("stub-model".into()),
        api_key: ApiKey::new(KEY),
        timeout_s: Some(30),
        log,
        replay: None,
    }
}

fn oracle_stub(data: &Path) -> Stub {
    let oracle = Oracle::new(data, Split::All).unwrap();
    start_stub(move |req, _| match oracle.answer(req) {
        Some(a) => Reply::Content(a),
        None => Reply::Status(404, r#"{"error": "no such episode"}"#.into()),
    })
}

fn episode_lines(path: &Path, method: &str) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|v| v["method"] == method)
        .collect()
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(files_under(&p));
        } else {
            out.push(p);
        }
    }
    out
}

fn counts(report: &EvalReport, method: &str) -> Value {
    report.json["methods"][method]["vlm"].clone()
}

#[test]
fn oracle_answers_match_the_reference_and_the_oracle_planner_and_replay_exactly() {
    let d = scratch("oracle");
    let data = boxes_dataset(&d);
    let stub = oracle_stub(&data);
    let log = d.join("log");
    let live_out = d.join("live");
    let j = job(&data, &["planner", "vlm", "vlm-planner"], &live_out, None);
    let report = run_eval_with(&j, &live(&stub, Some(log.clone())), false).unwrap();
    let m = &report.json["methods"];
    let episodes = m["planner"]["episodes"].as_u64().unwrap();
    assert!(episodes >= 4, "{episodes} episodes");

    // With the ground-truth boxes, VLM+Planner is the oracle-perception planner.
    let (a, b) = (
        m["planner"].as_object().unwrap(),
        m["vlm-planner"].as_object().unwrap(),
    );
    for (k, v) in a {
        if k != "latency_ms" {
            assert_eq!(&b[k], v, "{k}");
        }
    }
    let planner_ends: Vec<Value> = episode_lines(&live_out.join("episodes.jsonl"), "planner")
        .iter()
        .map(|l| l["end"].clone())
        .collect();
    let vlm_planner_ends: Vec<Value> =
        episode_lines(&live_out.join("episodes.jsonl"), "vlm-planner")
            .iter()
            .map(|l| l["end"].clone())
            .collect();
    assert_eq!(planner_ends, vlm_planner_ends);
    // With the reference as waypoints, Pure VLM reaches the goal (2-decimal rounding aside).
    assert!(m["vlm"]["fge"].as_f64().unwrap() < 0.01, "{}", m["vlm"]);
    assert_eq!(m["vlm"]["success_01"].as_f64(), Some(1.0));
    for method in ["vlm", "vlm-planner"] {
        let c = counts(&report, method);
        assert_eq!(c["episodes"].as_u64(), Some(episodes), "{c}");
        assert_eq!(c["requests"].as_u64(), Some(episodes), "{c}");
        assert_eq!(
            (c["failed"].as_u64(), c["parsed_after_retry"].as_u64()),
            (Some(0), Some(0))
        );
        assert!(m[method]["latency_ms"].as_f64().unwrap() > 0.0);
    }
    let table = report.summary_text(&j);
    eprintln!("{table}");
    assert!(table.contains("VLM replies:"));

    // The requests: endpoint, model, decoding settings, key, image, prompts.
    let reqs = stub.requests();
    assert_eq!(reqs.len() as u64, 2 * episodes);
    for r in &reqs {
        assert_eq!(r.line, "POST /v1/chat/completions HTTP/1.1");
        assert_eq!(r.body["model"], "stub-model");
        assert_eq!(r.body["temperature"].as_f64(), Some(0.0));
        assert_eq!(r.body["top_p"].as_f64(), Some(1.0));
        assert_eq!(r.body["max_tokens"].as_u64(), Some(8192));
        assert_eq!(r.body["response_format"]["type"], "json_object");
        assert_eq!(
            r.header("authorization"),
            Some(format!("Bearer {KEY}").as_str())
        );
        assert_eq!(r.body["messages"][0]["role"], "system");
        let b64 = r
            .image_url()
            .strip_prefix("data:image/png;base64,")
            .unwrap();
        let png = base64::engine::general_purpose::STANDARD
            .decode(b64)
            .unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (100, 100));
        let user = r.user_text();
        assert!(user.starts_with("Instruction: "), "{user}");
        let green = img.pixels().filter(|p| p.0 == [0, 255, 0]).count();
        if r.is_pure_vlm() {
            assert!(r.system().contains("exactly 100 waypoints"));
            assert!(user.contains("\nSTART: ("), "{user}");
            assert!(green > 0, "the start dot is drawn");
        } else {
            assert!(r.system().contains("\"bbox\"") && r.system().contains("\"obstacles\""));
            assert!(!user.contains("START"), "{user}");
            assert_eq!(green, 0, "no start dot for VLM+Planner");
        }
    }

    // The key is in no log file and no output.
    let logged = files_under(&log);
    assert!(
        logged.len() as u64 >= 2 * (3 * episodes + 1),
        "{} files",
        logged.len()
    );
    for p in logged.iter().chain([
        &live_out.join("eval.json"),
        &live_out.join("episodes.jsonl"),
    ]) {
        let text = String::from_utf8_lossy(&std::fs::read(p).unwrap()).into_owned();
        assert!(!text.contains(KEY), "{} holds the key", p.display());
    }
    assert!(!report.summary_text(&j).contains(KEY));
    drop(stub);

    // Offline replay: the same evaluation, bit for bit (latency included: the logged one).
    let replay_out = d.join("replay");
    let replay = VlmOptions {
        replay: Some(log.clone()),
        ..VlmOptions::default()
    };
    let j2 = job(&data, &["vlm", "vlm-planner"], &replay_out, None);
    let again = run_eval_with(&j2, &replay, false).unwrap();
    for method in ["vlm", "vlm-planner"] {
        assert_eq!(again.json["methods"][method], m[method], "{method}");
        assert_eq!(
            episode_lines(&replay_out.join("episodes.jsonl"), method),
            episode_lines(&live_out.join("episodes.jsonl"), method),
            "{method}"
        );
    }
    // A replay whose requests differ from the log's is refused, in one line.
    let other = VlmOptions {
        model: Some("another-model".into()),
        ..replay.clone()
    };
    let e = run_eval_with(&j2, &other, false).unwrap_err();
    let line = cofl::io::error_line(&e);
    assert!(line.contains("differs from the logged one"), "{line}");
    let e = run_eval_with(
        &j2,
        &VlmOptions {
            replay: Some(d.join("nowhere")),
            ..VlmOptions::default()
        },
        false,
    )
    .unwrap_err();
    assert!(cofl::io::error_line(&e).contains("--vlm-replay"), "{e:#}");
}

#[test]
fn malformed_replies_are_retried_twice_then_count_as_failed_episodes() {
    let d = scratch("malformed");
    let data = boxes_dataset(&d);
    let oracle = Oracle::new(&data, Split::All).unwrap();
    let planner_seen = std::sync::atomic::AtomicUsize::new(0);
    let stub = start_stub(move |req, i| {
        let good = oracle.answer(req).unwrap();
        if !req.is_pure_vlm() {
            // VLM+Planner: the first episode's three replies miss the target box.
            let k = planner_seen.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            return if k < 3 {
                Reply::Content(
                    r#"{"target": {"name": "sofa", "center": [0.5, 0.5]}, "obstacles": []}"#.into(),
                )
            } else {
                Reply::Content(good)
            };
        }
        match i {
            0 => Reply::Content(format!("Sure, here is the trajectory:\n{good}\nGood luck!")),
            1 => Reply::Truncated(good[..good.len() / 2].to_string()),
            2 => Reply::Content(format!("```json\n{good}\n```")),
            3..=5 => Reply::Content(r#"{"waypoints": [[0.1, 0.1], [0.2, 0.2]]}"#.into()),
            _ => Reply::Content(good),
        }
    });
    let out = d.join("out");
    let j = job(&data, &["vlm"], &out, Some(4));
    let report = run_eval_with(&j, &live(&stub, None), false).unwrap();
    let c = counts(&report, "vlm");
    assert_eq!(c["episodes"].as_u64(), Some(4), "{c}");
    assert_eq!(c["requests"].as_u64(), Some(1 + 2 + 3 + 1), "{c}");
    assert_eq!(c["failed"].as_u64(), Some(1), "{c}");
    assert_eq!(c["parsed_after_retry"].as_u64(), Some(1), "{c}");
    let lines = episode_lines(&out.join("episodes.jsonl"), "vlm");
    assert_eq!(lines.len(), 4, "failed episodes are kept, not dropped");
    assert_eq!(c["failed_episodes"][0]["id"], lines[2]["id"], "{c}");
    // A failed episode stays at its start.
    assert_eq!(lines[2]["end"], lines[2]["start"]);
    assert_eq!(
        lines[2]["outcome"], "short",
        "at rest on the route, at its start"
    );
    for k in [0, 1, 3] {
        let fge = lines[k]["metrics"]["fge"].as_f64().unwrap();
        assert!(fge < 0.01, "episode {k}: {fge}");
    }
    let reqs = stub.requests();
    assert!(!reqs[1].user_text().contains("previous reply"));
    assert!(
        reqs[2]
            .user_text()
            .contains("Your previous reply could not be used (the reply was cut off"),
        "{}",
        reqs[2].user_text()
    );
    assert!(
        reqs[5].user_text().contains("\"target\" is missing"),
        "{}",
        reqs[5].user_text()
    );
    assert!(reqs[5].user_text().contains("ONLY the JSON object"));
    let sum = report.summary_text(&j);
    assert!(
        sum.contains("1 failed after 3 attempts, 1 parsed after a retry"),
        "{sum}"
    );

    let j = job(&data, &["vlm-planner"], &d.join("out2"), Some(2));
    let report = run_eval_with(&j, &live(&stub, None), false).unwrap();
    let c = counts(&report, "vlm-planner");
    assert_eq!(
        (c["failed"].as_u64(), c["requests"].as_u64()),
        (Some(1), Some(4)),
        "{c}"
    );
    assert!(
        c["failed_episodes"][0]["problem"]
            .as_str()
            .unwrap()
            .contains("target.bbox"),
        "{c}"
    );
}

fn first_error(stub: &Stub, data: &Path, out: &Path, timeout_s: u64) -> String {
    let j = job(data, &["vlm"], out, Some(1));
    let opts = VlmOptions {
        timeout_s: Some(timeout_s),
        ..live(stub, Some(out.join("log")))
    };
    let e = run_eval_with(&j, &opts, false).unwrap_err();
    let line = cofl::io::error_line(&e);
    assert!(
        !format!("{e:?} {e:#}").contains(KEY),
        "the key in an error: {e:?}"
    );
    assert!(!line.contains('\n'));
    line
}

#[test]
fn http_failures_are_retried_or_one_line_without_the_key() {
    let d = scratch("http");
    let data = boxes_dataset(&d);
    let oracle = Oracle::new(&data, Split::All).unwrap();
    // 429, then 500, then an answer: one attempt, three HTTP tries.
    let stub = start_stub(move |req, i| match i {
        0 => Reply::Status(429, r#"{"error": "slow down"}"#.into()),
        1 => Reply::Status(500, r#"{"error": "oops"}"#.into()),
        _ => Reply::Content(oracle.answer(req).unwrap()),
    });
    let j = job(&data, &["vlm"], &d.join("retry"), Some(1));
    let report = run_eval_with(&j, &live(&stub, Some(d.join("retry-log"))), false).unwrap();
    assert_eq!(stub.requests().len(), 3);
    assert_eq!(counts(&report, "vlm")["requests"].as_u64(), Some(1));
    let meta = files_under(&d.join("retry-log"))
        .into_iter()
        .find(|p| p.file_name().unwrap() == "exchange-1.json")
        .unwrap();
    let meta: Value = serde_json::from_slice(&std::fs::read(meta).unwrap()).unwrap();
    assert_eq!(meta["retried_statuses"], serde_json::json!([429, 500]));
    drop(stub);

    // A server that rejects response_format is asked again without it.
    let oracle = Oracle::new(&data, Split::All).unwrap();
    let stub = start_stub(move |req, _| {
        if req.body.get("response_format").is_some() {
            Reply::Status(400, r#"{"error": "unknown field response_format"}"#.into())
        } else {
            Reply::Content(oracle.answer(req).unwrap())
        }
    });
    let j = job(&data, &["vlm"], &d.join("format"), Some(2));
    run_eval_with(&j, &live(&stub, None), false).unwrap();
    let reqs = stub.requests();
    assert_eq!(reqs.len(), 3, "one refusal, then two plain requests");
    drop(stub);

    // Authentication: one line, the key redacted even where the server echoes it.
    let stub = start_stub(|_, _| {
        Reply::Status(
            401,
            format!(r#"{{"error": {{"message": "Incorrect API key provided: {KEY}"}}}}"#),
        )
    });
    let line = first_error(&stub, &data, &d.join("auth"), 30);
    assert!(
        line.contains("HTTP 401") && line.contains("authentication failed"),
        "{line}"
    );
    assert!(
        line.contains(&stub.base_url()) && line.contains("***"),
        "{line}"
    );
    assert!(
        !d.join("auth").join("log").join("vlm").exists(),
        "nothing logged for a failure"
    );
    drop(stub);

    // Persistent 5xx: retried, then one line.
    let stub = start_stub(|_, _| Reply::Status(503, "overloaded".into()));
    let line = first_error(&stub, &data, &d.join("busy"), 30);
    assert!(
        line.contains("HTTP 503") && line.contains("after 4 tries"),
        "{line}"
    );
    assert_eq!(stub.requests().len(), 4);
    drop(stub);

    // A reply slower than --vlm-timeout.
    let stub = start_stub(|_, _| Reply::Slow(Duration::from_millis(2500), "{}".into()));
    let t = std::time::Instant::now();
    let line = first_error(&stub, &data, &d.join("slow"), 1);
    assert!(
        line.contains("no reply within 1 s (--vlm-timeout)"),
        "{line}"
    );
    assert!(
        t.elapsed() < Duration::from_millis(2400),
        "{:?}",
        t.elapsed()
    );
    drop(stub);

    // Nobody listening.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let j = job(&data, &["vlm"], &d.join("refused"), Some(1));
    let opts = VlmOptions {
        base_url: Some(format!("http://127.0.0.1:{port}/v1")),
        model: Some("m".into()),
        api_key: ApiKey::new(KEY),
        ..VlmOptions::default()
    };
    let e = run_eval_with(&j, &opts, false).unwrap_err();
    let line = cofl::io::error_line(&e);
    assert!(
        line.contains("request failed") && !line.contains(KEY),
        "{line}"
    );

    // Debug output of the settings and the client never shows the key.
    let cfg = VlmConfig::from_env(&opts).unwrap();
    let client = VlmClient::new(cfg.clone(), "vlm").unwrap();
    let shown = format!("{opts:?} {cfg:?} {client:?}");
    assert!(!shown.contains(KEY) && shown.contains("***"), "{shown}");
    // No endpoint at all: one line naming the flags.
    let e = run_eval_with(&j, &VlmOptions::default(), false).unwrap_err();
    let line = cofl::io::error_line(&e);
    assert!(
        line.contains("--vlm-base-url") || line.contains("COFL_VLM_BASE_URL"),
        "{line}"
    );
}
