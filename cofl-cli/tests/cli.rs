//! The `cofl` binary against the command-line contract of DESIGN.md.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use ndarray::{Array2, Array3};
use ndarray_npy::read_npy;

fn cofl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cofl"))
}

/// A fresh scratch directory under the target dir.
fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("cli")
        .join(name);
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// An 80×96 two-room map (mpcat40 labels): walls, a doorway, a sofa and two chairs.
fn map() -> Array2<u8> {
    let (h, w) = (80, 96);
    let mut m = Array2::from_elem((h, w), 1u8);
    for r in 2..h - 2 {
        for c in 2..w - 2 {
            m[[r, c]] = 2;
        }
    }
    for r in 0..h {
        if !(30..40).contains(&r) {
            m[[r, 50]] = 1;
            m[[r, 51]] = 1;
        }
    }
    for r in 10..20 {
        for c in 65..85 {
            m[[r, c]] = 10; // sofa
        }
    }
    for (r0, c0) in [(60, 10), (60, 30)] {
        for r in r0..r0 + 5 {
            for c in c0..c0 + 5 {
                m[[r, c]] = 3; // chair
            }
        }
    }
    m
}

fn write_gray(path: &Path, m: &Array2<u8>) {
    let (h, w) = m.dim();
    image::GrayImage::from_raw(w as u32, h as u32, m.iter().copied().collect())
        .unwrap()
        .save(path)
        .unwrap();
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Run, expect failure with one line on stderr containing `want`.
fn run_err(cmd: &mut Command, want: &str) {
    let out = cmd.output().unwrap();
    assert!(!out.status.success(), "unexpected success");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err:?}");
    assert!(err.contains(want), "{err:?} should mention {want:?}");
}

#[test]
fn annotate_writes_the_contract_files() {
    let d = scratch("contract");
    write_gray(&d.join("map.png"), &map());
    let out = d.join("ann");
    let stdout = run_ok(
        cofl()
            .args(["annotate", "--labels", "mpcat40", "--target", "sofa"])
            .args([
                "--semantic".as_ref(),
                d.join("map.png").as_os_str(),
                "--side".as_ref(),
                "left".as_ref(),
                "--start".as_ref(),
                "0.1,0.9".as_ref(),
                "--points".as_ref(),
                "50".as_ref(),
                "--sigma".as_ref(),
                "1.5".as_ref(),
                "--out".as_ref(),
                out.as_os_str(),
            ]),
    );
    assert!(stdout.contains("goal sources"), "{stdout}");
    let flow: Array3<f32> = read_npy(out.join("flow.npy")).unwrap();
    assert_eq!(flow.shape(), &[80, 96, 2]);
    assert!(flow.iter().all(|v| v.is_finite()));
    let dpix: Array2<f32> = read_npy(out.join("dist_to_go_px.npy")).unwrap();
    let dw: Array2<f32> = read_npy(out.join("geodesic_cost.npy")).unwrap();
    let free: Array2<u8> = read_npy(out.join("free.npy")).unwrap();
    let src: Array2<u8> = read_npy(out.join("goal_sources.npy")).unwrap();
    let traj: Array2<f32> = read_npy(out.join("trajectory.npy")).unwrap();
    assert_eq!(dpix.dim(), (80, 96));
    assert_eq!(traj.dim(), (50, 2));
    assert_eq!(free[[0, 0]], 0);
    assert_eq!(free[[5, 5]], 1);
    assert!(dpix[[0, 0]].is_infinite() && dw[[0, 0]].is_infinite());
    // Sources are left of the sofa (columns < 65) and have zero distance.
    for ((r, c), &s) in src.indexed_iter() {
        if s == 1 {
            assert!(c < 65, "source at {r},{c}");
            assert_eq!(dpix[[r, c]], 0.0);
        }
    }
    // The trajectory starts at the start pixel and ends on a source.
    assert!((traj[[0, 0]] - 9.0 / 96.0).abs() < 1e-6 && (traj[[0, 1]] - 72.0 / 80.0).abs() < 1e-6);
    let (ex, ey) = (traj[[49, 0]], traj[[49, 1]]);
    let cell = ((ey * 80.0).round() as usize, (ex * 96.0).round() as usize);
    assert_eq!(src[cell], 1);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("annotation.json")).unwrap())
            .unwrap();
    assert_eq!(meta["params"]["sigma"], 1.5);
    assert_eq!(meta["params"]["points"], 50);
    assert_eq!(meta["target"]["side"], "left");
    assert_eq!(meta["shape"], serde_json::json!([80, 96]));
    assert_eq!(
        meta["counts"]["goal_sources"],
        src.iter().filter(|&&s| s == 1).count()
    );
    assert!(meta["timings_ms"]["stages"]["total_ms"].as_f64().unwrap() > 0.0);
    // Render it (arrows and streamlines).
    for style in ["arrows", "streamlines"] {
        let png = d.join(format!("{style}.png"));
        run_ok(cofl().args(["render", "--style", style]).args([
            "--annotation".as_ref(),
            out.as_os_str(),
            "--semantic".as_ref(),
            d.join("map.png").as_os_str(),
            "--out".as_ref(),
            png.as_os_str(),
        ]));
        let img = image::open(&png).unwrap();
        assert_eq!((img.width(), img.height()), (96 * 8, 80 * 8));
    }
}

#[test]
fn annotate_without_start_and_with_a_tsv() {
    let d = scratch("tsv");
    write_gray(&d.join("map.png"), &map());
    let tsv = "index\tname\trole\ttargetable\n1\twall\tobstacle\tno\n2\tfloor\tfree\tno\n3\tchair\tobstacle\tyes\n10\tcouch\tobstacle\tyes\n";
    std::fs::write(d.join("labels.tsv"), tsv).unwrap();
    let out = d.join("ann");
    run_ok(
        cofl()
            .args(["annotate", "--target", "chair", "--instance", "1"])
            .args([
                "--semantic".as_ref(),
                d.join("map.png").as_os_str(),
                "--labels".as_ref(),
                d.join("labels.tsv").as_os_str(),
                "--out".as_ref(),
                out.as_os_str(),
            ]),
    );
    assert!(!out.join("trajectory.npy").exists());
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("annotation.json")).unwrap())
            .unwrap();
    assert_eq!(meta["instances"].as_array().unwrap().len(), 2);
    assert_eq!(meta["chosen_instances"], serde_json::json!([1]));
}

#[test]
fn annotate_from_an_instruction() {
    let d = scratch("instruction");
    write_gray(&d.join("map.png"), &map());
    let out = d.join("ann");
    run_ok(
        cofl()
            .args(["annotate", "--labels", "mpcat40"])
            .args([
                "--instruction",
                "Please go to the top side of the second chair from the left",
            ])
            .arg("--semantic")
            .arg(d.join("map.png"))
            .arg("--out")
            .arg(&out),
    );
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("annotation.json")).unwrap())
            .unwrap();
    assert_eq!(meta["target"]["category"], "chair");
    assert_eq!(meta["target"]["instance"], 1);
    assert_eq!(meta["target"]["side"], "top");
    let src: Array2<u8> = read_npy(out.join("goal_sources.npy")).unwrap();
    for ((r, c), &s) in src.indexed_iter() {
        if s == 1 {
            assert!(r < 60 && (28..37).contains(&c), "source at {r},{c}");
        }
    }
    run_err(
        cofl()
            .args([
                "annotate",
                "--labels",
                "mpcat40",
                "--instruction",
                "go to the bed",
            ])
            .arg("--semantic")
            .arg(d.join("map.png"))
            .arg("--out")
            .arg(d.join("never")),
        "categories present",
    );
}

#[test]
fn bad_input_is_one_line_and_writes_nothing() {
    let d = scratch("bad");
    let good = d.join("map.png");
    write_gray(&good, &map());
    let out = d.join("never");
    let base = |semantic: &Path, target: &str| {
        let mut c = cofl();
        c.args(["annotate", "--labels", "mpcat40", "--target", target])
            .arg("--semantic")
            .arg(semantic)
            .arg("--out")
            .arg(&out);
        c
    };
    // A label value missing from the table.
    let mut odd = map();
    odd[[5, 5]] = 200;
    write_gray(&d.join("odd.png"), &odd);
    run_err(
        &mut base(&d.join("odd.png"), "sofa"),
        "label value 200 (1 pixels)",
    );
    // A target that is absent: the message lists what is present.
    run_err(&mut base(&good, "bed"), "categories present: chair, sofa");
    run_err(&mut base(&good, "spaceship"), "not a category");
    // A colour PNG.
    let rgb = image::RgbImage::from_pixel(8, 8, image::Rgb([2, 2, 2]));
    rgb.save(d.join("rgb.png")).unwrap();
    run_err(&mut base(&d.join("rgb.png"), "sofa"), "not a label map");
    // Instance out of range.
    run_err(
        base(&good, "chair").args(["--instance", "2"]),
        "2 instance(s)",
    );
    // No free space.
    write_gray(&d.join("walls.png"), &Array2::from_elem((8, 8), 1u8));
    run_err(&mut base(&d.join("walls.png"), "sofa"), "no free space");
    // Start outside the unit square, a bad side, a bad parameter, a missing file.
    run_err(
        base(&good, "sofa").args(["--start", "1.5,0.2"]),
        "outside [0, 1]",
    );
    run_err(base(&good, "sofa").args(["--start", "0.5"]), "expected X,Y");
    run_err(base(&good, "sofa").args(["--side", "up"]), "up");
    run_err(base(&good, "sofa").args(["--sigma", "-1"]), "sigma");
    run_err(&mut base(&d.join("missing.png"), "sofa"), "missing.png");
    // A malformed label table names the file and line.
    std::fs::write(d.join("bad.tsv"), "index\tname\trole\n1\twall\tsolid\n").unwrap();
    run_err(
        cofl()
            .args(["annotate", "--target", "sofa", "--labels"])
            .arg(d.join("bad.tsv"))
            .arg("--semantic")
            .arg(&good)
            .arg("--out")
            .arg(&out),
        "bad.tsv: line 2",
    );
    // An image above the size limit is refused before decoding.
    let huge = image::GrayImage::new(4097, 4097);
    huge.save(d.join("huge.png")).unwrap();
    run_err(&mut base(&d.join("huge.png"), "sofa"), "limit");
    assert!(!out.exists(), "nothing may be written on bad input");
    // A hub id that an offline, empty Hugging Face cache does not hold; a path that is neither.
    // The inputs are valid (a hand-made safetensors file of `input_ids`), so the model is what fails.
    let header = br#"{"input_ids":{"dtype":"I64","shape":[1,2],"data_offsets":[0,16]}}"#;
    let mut st = (header.len() as u64).to_le_bytes().to_vec();
    st.extend_from_slice(header);
    st.extend(2i64.to_le_bytes().iter().chain(1i64.to_le_bytes().iter()));
    std::fs::write(d.join("inputs.safetensors"), st).unwrap();
    let hf = d.join("hf-home");
    let siglip = |model: &str| {
        let mut c = cofl();
        c.args(["siglip", "--model", model])
            .arg("--inputs")
            .arg(d.join("inputs.safetensors"))
            .arg("--out")
            .arg(&out)
            .env("HF_HOME", &hf)
            .env_remove("HF_HUB_CACHE")
            .env("HF_HUB_OFFLINE", "1");
        c
    };
    run_err(&mut siglip("nobody/no-such-siglip"), "HF_HUB_OFFLINE");
    run_err(&mut siglip("no/such/dir"), "hub id");
    assert!(!out.exists(), "nothing may be written on bad input");
    let leftovers: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty());
}

#[test]
fn render_rejects_mismatched_rasters() {
    let d = scratch("render_bad");
    write_gray(&d.join("map.png"), &map());
    let flow = Array3::<f32>::zeros((10, 10, 2));
    ndarray_npy::write_npy(d.join("flow.npy"), &flow).unwrap();
    let out = d.join("x.png");
    run_err(
        cofl()
            .arg("render")
            .arg("--flow")
            .arg(d.join("flow.npy"))
            .arg("--semantic")
            .arg(d.join("map.png"))
            .arg("--out")
            .arg(&out),
        "same size",
    );
    let bad = Array2::<f32>::zeros((10, 3));
    ndarray_npy::write_npy(d.join("traj.npy"), &bad).unwrap();
    run_err(
        cofl()
            .arg("render")
            .arg("--trajectory")
            .arg(d.join("traj.npy"))
            .arg("--semantic")
            .arg(d.join("map.png"))
            .arg("--out")
            .arg(&out),
        "[K, 2]",
    );
    assert!(!out.exists());
}

#[test]
fn rollout_and_metrics_follow_the_contract() {
    let d = scratch("rollout_metrics");
    // A 20×30 field pointing at (0.8, 0.5) with magnitude = distance to go.
    let (h, w) = (20, 30);
    let field = Array3::from_shape_fn((h, w, 2), |(r, c, k)| {
        let p = [c as f32 / w as f32, r as f32 / h as f32];
        [0.8 - p[0], 0.5 - p[1]][k]
    });
    ndarray_npy::write_npy(d.join("flow.npy"), &field).unwrap();
    let traj = d.join("traj.npy");
    run_ok(
        cofl()
            .args([
                "rollout",
                "--start",
                "0.1,0.1",
                "--steps",
                "40",
                "--mode",
                "inverse-time",
            ])
            .arg("--field")
            .arg(d.join("flow.npy"))
            .arg("--out")
            .arg(&traj),
    );
    let t: Array2<f32> = read_npy(&traj).unwrap();
    assert_eq!(t.dim(), (41, 2));
    assert!(
        (t[[40, 0]] - 0.8).abs() < 0.02 && (t[[40, 1]] - 0.5).abs() < 0.02,
        "{:?}",
        t.row(40)
    );
    // Many starts.
    ndarray_npy::write_npy(
        d.join("starts.npy"),
        &ndarray::array![[0.1f64, 0.1], [0.9, 0.9], [0.5, 0.2]],
    )
    .unwrap();
    run_ok(
        cofl()
            .arg("rollout")
            .arg("--field")
            .arg(d.join("flow.npy"))
            .arg("--starts")
            .arg(d.join("starts.npy"))
            .arg("--out")
            .arg(d.join("many.npy")),
    );
    let many: Array3<f32> = read_npy(d.join("many.npy")).unwrap();
    assert_eq!(many.dim(), (3, 101, 2));

    // Metrics of the reference against itself: zero error, no collision, PLR 1.
    let reference = Array2::from_shape_fn((50, 2), |(i, k)| [0.1 + 0.01 * i as f32, 0.5][k]);
    ndarray_npy::write_npy(d.join("ref.npy"), &reference).unwrap();
    let mask = Array2::<u8>::zeros((h, w));
    ndarray_npy::write_npy(d.join("mask.npy"), &mask).unwrap();
    let out = run_ok(
        cofl()
            .arg("metrics")
            .arg("--pred")
            .arg(d.join("ref.npy"))
            .arg("--ref")
            .arg(d.join("ref.npy"))
            .arg("--obstacles")
            .arg(d.join("mask.npy"))
            .arg("--field-pred")
            .arg(d.join("flow.npy"))
            .arg("--field-ref")
            .arg(d.join("flow.npy")),
    );
    let m: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert!(m["fge"].as_f64().unwrap() < 1e-6, "{m}");
    assert_eq!(m["cr"], 0);
    assert!(m["curv"].as_f64().unwrap() < 1e-9);
    assert!((m["plr"].as_f64().unwrap() - 1.0).abs() < 1e-6);
    assert!(m["me"].as_f64().unwrap() < 1e-12);
    assert!(m["ae"].as_f64().unwrap() < 1.0);
    // A wall across the path is a collision (PNG mask, non-zero = obstacle).
    let mut wall = Array2::<u8>::zeros((h, w));
    wall.column_mut(15).fill(255);
    write_gray(&d.join("wall.png"), &wall);
    let out = run_ok(
        cofl()
            .arg("metrics")
            .arg("--pred")
            .arg(d.join("ref.npy"))
            .arg("--ref")
            .arg(d.join("ref.npy"))
            .arg("--obstacles")
            .arg(d.join("wall.png")),
    );
    let m: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(m["cr"], 1);
    assert!(m.get("ae").is_none());

    // Bad input.
    let never = d.join("never.npy");
    let rollout = |field: &Path, start: &str| {
        let mut c = cofl();
        c.arg("rollout")
            .arg("--field")
            .arg(field)
            .args(["--start", start])
            .arg("--out")
            .arg(&never);
        c
    };
    ndarray_npy::write_npy(d.join("f64.npy"), &field.mapv(f64::from)).unwrap();
    run_err(&mut rollout(&d.join("f64.npy"), "0.5,0.5"), "f64.npy");
    ndarray_npy::write_npy(d.join("three.npy"), &Array3::<f32>::zeros((4, 4, 3))).unwrap();
    run_err(&mut rollout(&d.join("three.npy"), "0.5,0.5"), "[H, W, 2]");
    let mut nan = field.clone();
    nan[[3, 4, 1]] = f32::NAN;
    ndarray_npy::write_npy(d.join("nan.npy"), &nan).unwrap();
    run_err(
        &mut rollout(&d.join("nan.npy"), "0.5,0.5"),
        "row 3, column 4",
    );
    run_err(
        &mut rollout(&d.join("flow.npy"), "1.2,0.5"),
        "outside [0, 1]",
    );
    assert!(!never.exists());
    let mut nan_traj = reference.clone();
    nan_traj[[7, 0]] = f32::NAN;
    ndarray_npy::write_npy(d.join("nan_traj.npy"), &nan_traj).unwrap();
    let metrics = |pred: &Path, mask: &Path| {
        let mut c = cofl();
        c.arg("metrics")
            .arg("--pred")
            .arg(pred)
            .arg("--ref")
            .arg(d.join("ref.npy"))
            .arg("--obstacles")
            .arg(mask);
        c
    };
    run_err(
        &mut metrics(&d.join("nan_traj.npy"), &d.join("mask.npy")),
        "nan_traj.npy",
    );
    ndarray_npy::write_npy(d.join("small_mask.npy"), &Array2::<u8>::zeros((5, 5))).unwrap();
    run_err(
        metrics(&d.join("ref.npy"), &d.join("small_mask.npy"))
            .arg("--field-pred")
            .arg(d.join("flow.npy"))
            .arg("--field-ref")
            .arg(d.join("flow.npy")),
        "small_mask.npy",
    );
}

#[test]
fn data_commands_synthesise_merge_and_describe_a_dataset() {
    let d = scratch("data");
    let cfg = d.join("small.toml");
    std::fs::write(
        &cfg,
        "[render]\nsize = 64\noblique_views = 1\n[samples]\nper_view = 1\nmin_target_pixels = 8\n",
    )
    .unwrap();
    let synth = |out: &Path, extra: &[&str]| {
        let mut c = cofl();
        c.args(["data", "synth", "--scenes", "3", "--seed", "5", "--quiet"])
            .arg("--config")
            .arg(&cfg)
            .arg("--out")
            .arg(out)
            .args(extra);
        c
    };
    let whole = d.join("whole");
    let out = run_ok(&mut synth(&whole, &[]));
    assert!(
        out.contains("3 scenes") && out.contains("samples/s"),
        "{out}"
    );
    let (s0, s1) = (d.join("s0"), d.join("s1"));
    run_ok(&mut synth(&s0, &["--shard", "0/2"]));
    run_ok(&mut synth(&s1, &["--shard", "1/2"]));
    let merged = d.join("merged");
    run_ok(
        cofl()
            .args(["data", "merge", "--out"])
            .arg(&merged)
            .arg(&s0)
            .arg(&s1),
    );
    assert_eq!(
        std::fs::read(whole.join("samples.jsonl")).unwrap(),
        std::fs::read(merged.join("samples.jsonl")).unwrap()
    );
    assert_eq!(
        std::fs::read(whole.join("manifest.json")).unwrap(),
        std::fs::read(merged.join("manifest.json")).unwrap()
    );
    let stats = run_ok(cofl().args(["data", "stats"]).arg(&whole));
    assert!(stats.contains("| total | 3 |"), "{stats}");
    let sheet = d.join("sheet.png");
    run_ok(
        cofl()
            .args(["data", "preview", "--count", "2"])
            .arg(&whole)
            .arg("--out")
            .arg(&sheet),
    );
    assert_eq!(image::open(&sheet).unwrap().width(), 4 * 64 + 12);
    // Bad input.
    run_err(&mut synth(&d.join("x"), &["--shard", "2/2"]), "shard");
    run_err(
        &mut synth(&d.join("x"), &["--difficulty", "2"]),
        "difficulty",
    );
    run_err(
        cofl().args(["data", "stats"]).arg(d.join("nowhere")),
        "manifest.json",
    );
    std::fs::write(d.join("bad.toml"), "[render]\nsize = \"big\"\n").unwrap();
    run_err(
        cofl()
            .args(["data", "synth", "--scenes", "1", "--config"])
            .arg(d.join("bad.toml"))
            .arg("--out")
            .arg(d.join("x")),
        "bad.toml",
    );
    assert!(!d.join("x").exists());
}

#[test]
fn training_resumes_exactly_and_keeps_the_best_checkpoint() {
    let d = scratch("train");
    let cfg = d.join("small.toml");
    std::fs::write(
        &cfg,
        "val_fraction = 0.5\n[render]\nsize = 48\noblique_views = 1\n[samples]\nper_view = 1\nmin_target_pixels = 6\n",
    )
    .unwrap();
    let data = d.join("data");
    run_ok(
        cofl()
            .args([
                "data", "synth", "--scenes", "4", "--seed", "2", "--quiet", "--config",
            ])
            .arg(&cfg)
            .arg("--out")
            .arg(&data),
    );
    let tcfg = d.join("train.toml");
    std::fs::write(
        &tcfg,
        "epochs = 2\nbatch_size = 4\nqueries = 32\nimage_size = 32\nwarmup_steps = 2\n[model]\nhidden_size = 32\nnum_attention_heads = 2\nintermediate_size = 64\nvision_hidden_size = 32\ntext_hidden_size = 32\nnum_fourier_features = 8\n[encoders]\ncnn_channels = [8, 16]\ngrid_size = 4\n",
    )
    .unwrap();
    let train = |out: &Path, extra: &[&str]| {
        let mut c = cofl();
        c.args(["train", "--quiet"])
            .arg("--data")
            .arg(&data)
            .arg("--config")
            .arg(&tcfg)
            .arg("--out")
            .arg(out)
            .args(extra);
        c
    };
    let straight = d.join("straight");
    let msg = run_ok(&mut train(&straight, &[]));
    assert!(msg.contains("epoch 2"), "{msg}");
    let resumed = d.join("resumed");
    run_ok(&mut train(&resumed, &["--stop-after", "1"]));
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(resumed.join("state.json")).unwrap())
            .unwrap();
    assert_eq!(state["epoch"], 1);
    run_ok(&mut train(&resumed, &[]));
    assert_eq!(
        std::fs::read(straight.join("model.safetensors")).unwrap(),
        std::fs::read(resumed.join("model.safetensors")).unwrap(),
        "an interrupted and resumed run ends with the same weights"
    );
    for f in [
        "config.json",
        "tokenizer.json",
        "optimizer.safetensors",
        "log.jsonl",
        "curves.png",
        "best/model.safetensors",
    ] {
        assert!(straight.join(f).exists(), "{f}");
    }
    let log = std::fs::read_to_string(straight.join("log.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
    assert!(first["samples_per_s"].as_f64().unwrap() > 0.0);
    // A different configuration is refused instead of silently mixing runs.
    run_err(
        &mut train(&straight, &["--seed", "9"]),
        "different configuration",
    );
    // A tiny configuration given to the paper preset: its keys are refused, not ignored.
    run_err(
        &mut train(&d.join("p"), &["--preset", "paper"]),
        "unknown field `encoders`",
    );
    run_err(
        cofl()
            .args(["train", "--quiet", "--preset", "paper", "--data"])
            .arg(&data)
            .arg("--out")
            .arg(d.join("p")),
        "needs --siglip",
    );
    // A wall-clock budget: the run ends once its training time reaches it, whatever `epochs`
    // says, and validates; here with FiLM, the pixel path and its dense goal loss, warm-started
    // from the run above.
    let grown = d.join("grown.toml");
    let base = std::fs::read_to_string(&tcfg).unwrap();
    std::fs::write(
        &grown,
        base.replacen(
            "epochs = 2\n",
            &format!(
                "epochs = 1\ndense_goal_weight = 0.5\ninit_from = {:?}\n",
                straight.display().to_string()
            ),
            1,
        ) + "film = true\npixel_channels = 4\n",
    )
    .unwrap();
    let budget = d.join("budget");
    let mut c = cofl();
    c.args(["train", "--quiet", "--budget", "3s"])
        .arg("--data")
        .arg(&data)
        .arg("--config")
        .arg(&grown)
        .arg("--out")
        .arg(&budget);
    run_ok(&mut c);
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(budget.join("state.json")).unwrap()).unwrap();
    assert!(state["elapsed_s"].as_f64().unwrap() >= 3.0, "{state}");
    assert!(state["best_val_loss"].as_f64().is_some(), "{state}");
    let log = std::fs::read_to_string(budget.join("log.jsonl")).unwrap();
    let last: serde_json::Value = serde_json::from_str(log.lines().last().unwrap()).unwrap();
    assert!(last["loss_dense_goal"].as_f64().unwrap() > 0.0, "{last}");
    for bad in ["0m", "abc", "1e9s"] {
        run_err(&mut train(&d.join("b"), &["--budget", bad]), "--budget");
    }
}

/// The shipped checkpoint and example image, as the `cofl` library finds them (they ship in
/// its package), not through this crate's location in the repository.
fn shipped() -> (PathBuf, PathBuf) {
    (
        cofl::checkpoint::shipped_checkpoint_dir(),
        cofl::checkpoint::shipped_example().image,
    )
}

#[test]
fn eval_navigate_bench_reject_bad_input_in_one_line() {
    let d = scratch("eval_bad");
    let missing = d.join("no-such-dir");
    run_err(
        cofl().args(["eval", "--quiet", "--data"]).arg(&missing),
        "no-such-dir",
    );
    // A dataset to point at.
    let data = d.join("data");
    run_ok(
        cofl()
            .args([
                "data", "synth", "--scenes", "1", "--seed", "5", "--quiet", "--size", "48",
            ])
            .arg("--out")
            .arg(&data),
    );
    run_err(
        cofl()
            .args([
                "eval",
                "--quiet",
                "--split",
                "all",
                "--methods",
                "gt,teleport",
                "--data",
            ])
            .arg(&data),
        "unknown method \"teleport\"",
    );
    run_err(
        cofl()
            .args([
                "eval",
                "--quiet",
                "--split",
                "all",
                "--methods",
                "cofl",
                "--data",
            ])
            .arg(&data),
        "needs --checkpoint",
    );
    // An output under a regular file fails before anything is evaluated, naming the file.
    let blocker = d.join("a-file");
    std::fs::write(&blocker, b"x").unwrap();
    run_err(
        cofl()
            .args(["eval", "--quiet", "--split", "all", "--methods", "gt"])
            .arg("--data")
            .arg(&data)
            .arg("--episodes")
            .arg(blocker.join("e.jsonl")),
        "a-file",
    );
    // A directory that is not a checkpoint: the error names the missing file.
    run_err(
        cofl()
            .args(["eval", "--quiet", "--split", "all", "--data"])
            .arg(&data)
            .arg("--checkpoint")
            .arg(&data),
        "config.json",
    );
    run_err(
        cofl()
            .args(["eval", "--quiet", "--split", "all", "--grid", "1", "--data"])
            .arg(&data),
        "--grid",
    );
    // Navigate: a missing image, a start outside [0, 1]², a missing checkpoint.
    let (ckpt, image) = shipped();
    run_err(
        cofl()
            .args([
                "navigate",
                "--instruction",
                "go to the sofa",
                "--start",
                "0.5,0.5",
            ])
            .arg("--checkpoint")
            .arg(&ckpt)
            .arg("--image")
            .arg(d.join("nope.png")),
        "nope.png",
    );
    run_err(
        cofl()
            .args([
                "navigate",
                "--instruction",
                "go to the sofa",
                "--start",
                "1.5,0.5",
            ])
            .arg("--checkpoint")
            .arg(&ckpt)
            .arg("--image")
            .arg(&image),
        "start",
    );
    run_err(
        cofl()
            .args([
                "navigate",
                "--instruction",
                "go to the sofa",
                "--start",
                "0.5,0.5",
            ])
            .arg("--checkpoint")
            .arg(&missing)
            .arg("--image")
            .arg(&image),
        "no-such-dir",
    );
    let garbage = d.join("garbage.png");
    std::fs::write(&garbage, b"not a png").unwrap();
    run_err(
        cofl()
            .args([
                "navigate",
                "--instruction",
                "go to the sofa",
                "--start",
                "0.5,0.5",
            ])
            .arg("--checkpoint")
            .arg(&ckpt)
            .arg("--image")
            .arg(&garbage),
        "garbage.png",
    );
    run_err(
        cofl().args(["bench", "--no-tiny", "--no-paper"]),
        "nothing to measure",
    );
}

#[test]
fn eval_without_a_model_scores_the_reference_methods() {
    let d = scratch("eval_ok");
    let data = d.join("data");
    run_ok(
        cofl()
            .args(["data", "synth", "--scenes", "2", "--seed", "6", "--quiet"])
            .arg("--out")
            .arg(&data),
    );
    let json = d.join("eval.json");
    let out = run_ok(
        cofl()
            .args([
                "eval", "--quiet", "--split", "all", "--limit", "12", "--data",
            ])
            .arg(&data)
            .arg("--json")
            .arg(&json)
            .arg("--out")
            .arg(d.join("eval")),
    );
    assert!(out.contains("Oracle-perception planner"), "{out}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for m in ["gt", "naive", "planner"] {
        assert_eq!(doc["methods"][m]["episodes"], 12, "{m}");
        assert!(doc["methods"][m]["ae"].is_null());
    }
    assert!(doc["methods"].get("cofl").is_none());
    // The annotated field rolled out is the upper bound on these full-size views.
    assert!(doc["methods"]["gt"]["fge"].as_f64().unwrap() < 0.1);
    assert!(d.join("eval/gallery.png").is_file() && d.join("eval/table.md").is_file());
}

#[test]
fn navigate_and_demo_run_the_shipped_model() {
    let d = scratch("shipped");
    let (ckpt, image) = shipped();
    let picture = d.join("nav.png");
    // `cofl navigate` on the shipped checkpoint and image; the caller adds the rest.
    let navigate = || {
        let mut c = cofl();
        c.args(["navigate", "--instruction", "go to the sofa"])
            .arg("--checkpoint")
            .arg(&ckpt)
            .arg("--image")
            .arg(&image);
        c
    };
    let out = run_ok(
        navigate()
            .args(["--start", "0.3,0.7"])
            .arg("--render")
            .arg(&picture),
    );
    let r: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let t = r["trajectories"][0].as_array().unwrap();
    assert_eq!(t.len(), 101);
    assert_eq!(t[0][0].as_f64().unwrap(), 0.3);
    assert!(r["latency"]["total_ms"].as_f64().unwrap() > 0.0);
    assert!(r["evaluated_nodes"].as_u64().unwrap() > 0);
    assert!(picture.is_file());
    // Many starts from a .npy file.
    let starts = d.join("starts.npy");
    ndarray_npy::write_npy(
        &starts,
        &ndarray::array![[0.2f32, 0.2], [0.8, 0.8], [0.5, 0.1]],
    )
    .unwrap();
    let out = run_ok(navigate().arg("--dense").arg("--starts").arg(&starts));
    let r: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(r["trajectories"].as_array().unwrap().len(), 3);
    assert_eq!(r["evaluated_nodes"], 100 * 100);
    // The demo on a small budget: unseen scenes, every method, table and gallery.
    let demo = d.join("demo");
    let out = run_ok(
        cofl()
            .args([
                "demo",
                "--quiet",
                "--scenes",
                "1",
                "--episodes",
                "6",
                "--out",
            ])
            .arg(&demo),
    );
    assert!(
        out.contains("CoFL (ours)") && out.contains("Oracle-perception planner"),
        "{out}"
    );
    for f in ["table.md", "gallery.png", "eval.json"] {
        assert!(demo.join(f).is_file(), "{f}");
    }
}
