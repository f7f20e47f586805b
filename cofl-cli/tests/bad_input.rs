//! The bad-input battery: every size a flag, a config key or a checkpoint's `config.json` can set
//! is refused up front — exit code 1, one line on stderr naming the flag or the key, no panic
//! text, no backtrace, within a 4 GiB address space and 60 s, and the output path untouched.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// A fresh scratch directory under the target dir.
fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("bad_input")
        .join(name);
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Run `cofl ARGS` in `dir` under a 4 GiB address-space limit and a 60 s timeout, with
/// `RUST_BACKTRACE=1` (so a backtrace would show); expect exit code 1 and one line naming `want`,
/// and `out` (relative to `dir`) not created.
fn refused(dir: &Path, args: &[&str], want: &str, out: Option<&str>) {
    let o = Command::new("sh")
        .arg("-c")
        .arg(r#"ulimit -v 4194304; exec timeout 60 "$0" "$@""#)
        .arg(env!("CARGO_BIN_EXE_cofl"))
        .args(args)
        .current_dir(dir)
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{args:?}: not one line: {err:?}"
    );
    assert!(err.starts_with("error: "), "{args:?}: {err:?}");
    assert!(err.contains(want), "{args:?}: {err:?} should name {want:?}");
    for bad in ["panicked", "backtrace", "memory allocation", " at /"] {
        assert!(!err.contains(bad), "{args:?}: {err:?}");
    }
    if let Some(out) = out {
        assert!(!dir.join(out).exists(), "{args:?} created {out}");
    }
}

fn run_ok(dir: &Path, args: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_cofl"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A 48×64 room (mpcat40: wall 1, floor 2, bed 11) as an 8-bit label PNG.
fn write_map(path: &Path) {
    let (h, w) = (48u32, 64u32);
    let img = image::GrayImage::from_fn(w, h, |x, y| {
        let v = if x < 2 || y < 2 || x >= w - 2 || y >= h - 2 {
            1
        } else if (30..40).contains(&x) && (10..20).contains(&y) {
            11
        } else {
            2
        };
        image::Luma([v])
    });
    img.save(path).unwrap();
}

/// The CRC-32 of PNG chunks (IEEE, reflected).
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 == 1 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG whose header declares `w × h` RGB pixels and whose data is missing: only a reader that
/// trusts the header before decoding can refuse it cheaply.
fn write_huge_png_header(path: &Path, w: u32, h: u32) {
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend_from_slice(&13u32.to_be_bytes());
    png.extend_from_slice(&ihdr);
    png.extend_from_slice(&crc32(&ihdr).to_be_bytes());
    std::fs::write(path, png).unwrap();
}

fn shipped() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("models")
        .join("cofl-tiny")
}

/// A copy of the shipped checkpoint with one key of its `config.json` set to `value`.
fn checkpoint_with(
    dir: &Path,
    section: Option<&str>,
    key: &str,
    value: serde_json::Value,
) -> PathBuf {
    let ck = dir.join(format!("ck_{key}"));
    std::fs::create_dir_all(&ck).unwrap();
    for f in ["model.safetensors", "tokenizer.json"] {
        std::fs::copy(shipped().join(f), ck.join(f)).unwrap();
    }
    let mut cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shipped().join("config.json")).unwrap())
            .unwrap();
    match section {
        Some(s) => cfg[s][key] = value,
        None => cfg[key] = value,
    }
    std::fs::write(ck.join("config.json"), cfg.to_string()).unwrap();
    ck
}

#[test]
fn sizes_from_flags_are_refused_before_anything_is_allocated() {
    let d = scratch("flags");
    write_map(&d.join("map.png"));
    run_ok(
        &d,
        &[
            "annotate",
            "--semantic",
            "map.png",
            "--labels",
            "mpcat40",
            "--target",
            "bed",
            "--start",
            "0.2,0.5",
            "--out",
            "ann",
        ],
    );
    let annotate = |extra: &[&str], want: &str| {
        let mut a = vec![
            "annotate",
            "--semantic",
            "map.png",
            "--labels",
            "mpcat40",
            "--target",
            "bed",
            "--start",
            "0.2,0.5",
            "--out",
            "a_out",
        ];
        a.extend_from_slice(extra);
        refused(&d, &a, want, Some("a_out"));
    };
    annotate(&["--points", "1000000000"], "points");
    annotate(&["--points", "1"], "points");
    annotate(&["--band", "1e9"], "band");
    annotate(&["--rho-safe", "1e9"], "rho_safe");
    annotate(&["--sigma", "1e9"], "sigma");
    refused(
        &d,
        &[
            "rollout",
            "--field",
            "ann/flow.npy",
            "--start",
            "0.2,0.5",
            "--steps",
            "1000000000",
            "--out",
            "r.npy",
        ],
        "--steps",
        Some("r.npy"),
    );
    refused(
        &d,
        &[
            "metrics",
            "--pred",
            "ann/trajectory.npy",
            "--ref",
            "ann/trajectory.npy",
            "--obstacles",
            "map.png",
            "--k",
            "1000000000",
        ],
        "--k",
        None,
    );
    refused(
        &d,
        &[
            "render",
            "--semantic",
            "map.png",
            "--scale",
            "1000",
            "--out",
            "r.png",
        ],
        "--scale",
        Some("r.png"),
    );
    let ck = shipped();
    let ck = ck.to_str().unwrap();
    write_huge_png_header(&d.join("huge.png"), 20_000, 20_000);
    refused(
        &d,
        &[
            "navigate",
            "--checkpoint",
            ck,
            "--image",
            "huge.png",
            "--instruction",
            "go to the bed",
            "--start",
            "0.5,0.5",
        ],
        "huge.png",
        None,
    );
    let view = d.join("view.png");
    image::RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90]))
        .save(&view)
        .unwrap();
    refused(
        &d,
        &[
            "navigate",
            "--checkpoint",
            ck,
            "--image",
            "view.png",
            "--instruction",
            "go to the bed",
            "--start",
            "0.5,0.5",
            "--grid",
            "1000000",
            "--json",
            "n.json",
        ],
        "--grid",
        Some("n.json"),
    );
    refused(
        &d,
        &["bench", "--no-paper", "--grids", "1000000", "--out", "b"],
        "--grids",
        Some("b"),
    );
    // An --append target that cannot be written is found before the sweep: no bench.json left.
    refused(
        &d,
        &[
            "bench",
            "--no-paper",
            "--grids",
            "8",
            "--append",
            "nodir/b.md",
            "--out",
            "b",
        ],
        "--append",
        Some("b"),
    );
    for (flag, value) in [
        ("--size", "100000"),
        ("--size", "8"),
        ("--views", "1000000"),
        ("--samples-per-view", "0"),
    ] {
        refused(
            &d,
            &["data", "synth", "--scenes", "1", flag, value, "--out", "s"],
            flag,
            Some("s"),
        );
    }
    refused(
        &d,
        &["data", "synth", "--scenes", "0", "--out", "s"],
        "--scenes",
        Some("s"),
    );
    std::fs::write(d.join("afile"), "x").unwrap();
    refused(&d, &["demo", "--out", "afile"], "afile", None);
    refused(
        &d,
        &["demo", "--checkpoint", "nowhere", "--out", "demo"],
        "nowhere",
        Some("demo"),
    );
    for v in ["nan", "2"] {
        refused(
            &d,
            &[
                "data",
                "import",
                "--layout",
                ".",
                "--out",
                "imp",
                "--val-fraction",
                v,
            ],
            "--val-fraction",
            Some("imp"),
        );
    }
    // A layout whose every view is corrupt: the error names the layout and the first reason.
    let lay = d.join("layout");
    for sub in ["rgb", "semantic"] {
        std::fs::create_dir_all(lay.join(sub)).unwrap();
        std::fs::write(lay.join(sub).join("v0.png"), "not a png").unwrap();
    }
    std::fs::write(
        lay.join("labels.tsv"),
        "index\tname\trole\n0\tfloor\tfree\n1\twall\tobstacle\n",
    )
    .unwrap();
    refused(
        &d,
        &["data", "import", "--layout", "layout", "--out", "imp"],
        "no view could be imported (1 skipped",
        Some("imp"),
    );
}

#[test]
fn configs_and_checkpoints_are_validated_at_load() {
    let d = scratch("configs");
    run_ok(
        &d,
        &[
            "data", "synth", "--scenes", "2", "--size", "48", "--views", "1", "--seed", "5",
            "--quiet", "--out", "data",
        ],
    );
    let train = |name: &str, toml: &str, want: &str| {
        std::fs::write(d.join(name), toml).unwrap();
        refused(
            &d,
            &[
                "train", "--data", "data", "--config", name, "--out", "run", "--quiet",
            ],
            want,
            Some("run"),
        );
    };
    train("bs0.toml", "batch_size = 0\n", "bs0.toml: batch_size");
    train("bsbig.toml", "batch_size = 1000000000\n", "batch_size");
    train("is0.toml", "image_size = 0\n", "image_size");
    train("isbig.toml", "image_size = 100000\n", "image_size");
    train("q.toml", "queries = 1000000000\n", "queries");
    train("lr.toml", "[optim]\nlr = nan\n", "optim.lr");
    train("w.toml", "goal_weight = -1.0\n", "goal_weight");
    train("unknown.toml", "bogus = 1\n", "bogus");
    train(
        "width.toml",
        "[model]\nhidden_size = 1000000000\n",
        "hidden_size",
    );
    train(
        "text.toml",
        "[encoders]\nmax_text_len = 1000000000\n",
        "max_text_len",
    );
    train(
        "grid.toml",
        "[encoders]\ngrid_size = 1000000\n",
        "grid_size",
    );
    train("hint.toml", "goal_hint_cells = 32\n", "goal_hint_cells");
    refused(
        &d,
        &[
            "train",
            "--data",
            "data",
            "--batch-size",
            "1000000000",
            "--out",
            "run",
        ],
        "--batch-size",
        Some("run"),
    );
    refused(
        &d,
        &[
            "eval",
            "--data",
            "data",
            "--methods",
            "gt",
            "--limit",
            "0",
            "--json",
            "e.json",
        ],
        "--limit",
        Some("e.json"),
    );
    let view = d.join("view.png");
    image::RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90]))
        .save(&view)
        .unwrap();
    let big = serde_json::json!(1_000_000_000u64);
    for (section, key) in [
        (Some("model"), "hidden_size"),
        (Some("model"), "intermediate_size"),
        (Some("encoders"), "max_text_len"),
        (Some("encoders"), "grid_size"),
        (Some("encoders"), "vocab_size"),
        (None, "image_size"),
    ] {
        let ck = checkpoint_with(&d, section, key, big.clone());
        refused(
            &d,
            &[
                "navigate",
                "--checkpoint",
                ck.to_str().unwrap(),
                "--image",
                "view.png",
                "--instruction",
                "go to the bed",
                "--start",
                "0.5,0.5",
            ],
            key,
            None,
        );
    }
    let ck = checkpoint_with(&d, None, "image_size", serde_json::json!(0));
    refused(
        &d,
        &[
            "navigate",
            "--checkpoint",
            ck.to_str().unwrap(),
            "--image",
            "view.png",
            "--instruction",
            "go to the bed",
            "--start",
            "0.5,0.5",
        ],
        "image_size",
        None,
    );
}

/// `cofl study`: an unknown study, a missing checkpoint, sizes over their limits and flags of the
/// other kind of study are one line each, and leave no output directory.
#[test]
fn study_arguments_are_checked_before_anything_runs() {
    let d = scratch("study");
    let base = ["study", "--data", "nodata", "--out", "s"];
    let with = |extra: &[&'static str]| -> Vec<&'static str> {
        base.iter().copied().chain(extra.iter().copied()).collect()
    };
    for (args, want) in [
        (with(&["fusion-width"]), "unknown study"),
        (with(&["rollout-rule"]), "needs --checkpoint"),
        (with(&["width", "--jobs", "99"]), "--jobs"),
        (with(&["width", "--limit", "0"]), "--limit"),
        (with(&["grid-size", "--grid", "1000000"]), "--grid"),
        (with(&["coverage", "--steps", "0"]), "--steps"),
        (
            with(&["grid-size", "--checkpoint", "ck", "--config", "c.toml"]),
            "--config applies only",
        ),
    ] {
        refused(&d, &args, want, Some("s"));
    }
}

/// Every file under `dir` with its bytes (sorted), to show a refused command changed nothing.
fn tree(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

const SMALL: [&str; 7] = ["--size", "48", "--views", "1", "--seed", "5", "--quiet"];

fn synth_small(d: &Path, out: &str, extra: &[&str]) {
    let mut a = vec!["data", "synth", "--scenes", "2", "--out", out];
    a.extend_from_slice(&SMALL);
    a.extend_from_slice(extra);
    run_ok(d, &a);
}

/// A one-view import layout (the 48×64 room of `write_map` and a grey view).
fn write_layout(lay: &Path, instructions: Option<&str>) {
    for sub in ["rgb", "semantic"] {
        std::fs::create_dir_all(lay.join(sub)).unwrap();
    }
    write_map(&lay.join("semantic").join("room_v0.png"));
    image::RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90]))
        .save(lay.join("rgb").join("room_v0.png"))
        .unwrap();
    std::fs::write(
        lay.join("labels.tsv"),
        "index\tname\trole\n1\twall\tobstacle\n2\tfloor\tfree\n11\tbed\tobstacle\n",
    )
    .unwrap();
    if let Some(text) = instructions {
        std::fs::write(lay.join("instructions.jsonl"), text).unwrap();
    }
}

/// Issue 17, class 1 and 5: an output directory holding a dataset of another origin (another
/// generator, shard, an import, scene folders without a record) is refused naming --out; merge
/// takes every shard exactly once into a new directory; unknown keys in the dataset files are
/// refused naming the file and line.
#[test]
fn dataset_outputs_never_mix_origins() {
    let d = scratch("origins");
    synth_small(&d, "a", &[]);
    let before = tree(&d.join("a"));
    let synth = |out: &'static str, extra: &[&'static str]| -> Vec<&'static str> {
        let mut a = vec!["data", "synth", "--scenes", "2", "--out", out];
        a.extend_from_slice(&SMALL);
        a.extend_from_slice(extra);
        a
    };
    refused(&d, &synth("a", &["--difficulty", "0.9"]), "--out a", None);
    refused(&d, &synth("a", &["--shard", "1/2"]), "--out a", None);
    synth_small(&d, "sh0", &["--shard", "0/2"]);
    synth_small(&d, "sh1", &["--shard", "1/2"]);
    refused(&d, &synth("sh0", &["--shard", "1/2"]), "--out sh0", None);
    let merge = |args: &[&'static str]| -> Vec<&'static str> {
        let mut a = vec!["data", "merge"];
        a.extend_from_slice(args);
        a
    };
    refused(&d, &merge(&["--out", "a", "sh0", "sh1"]), "--out a", None);
    refused(
        &d,
        &merge(&["--out", "m", "sh0", "sh0"]),
        "given twice",
        Some("m"),
    );
    refused(
        &d,
        &merge(&["--out", "m", "sh0"]),
        "shard 1/2 is missing",
        Some("m"),
    );
    refused(
        &d,
        &merge(&["--out", "m", "sh0", "a"]),
        "records no shard",
        Some("m"),
    );
    run_ok(&d, &merge(&["--out", "m", "sh0", "sh1"]));
    // Scenes left without manifest.json and generator.json: of an unknown generator.
    synth_small(&d, "b", &[]);
    std::fs::remove_file(d.join("b/manifest.json")).unwrap();
    refused(&d, &synth("b", &["--difficulty", "0.3"]), "--out b", None);
    // data import never adds to a dataset; data synth never adds to an imported one.
    write_layout(&d.join("lay"), None);
    refused(
        &d,
        &["data", "import", "--layout", "lay", "--out", "a"],
        "--out a",
        None,
    );
    run_ok(&d, &["data", "import", "--layout", "lay", "--out", "imp"]);
    refused(&d, &synth("imp", &[]), "--out imp", None);
    assert_eq!(tree(&d.join("a")), before, "refused commands changed a/");
    // instructions.jsonl: an unknown key, a start outside the square: file and line named.
    write_layout(
        &d.join("lay2"),
        Some("{\"image\": \"room_v0\", \"instruction\": \"go to the bed\", \"bogus\": 1}\n"),
    );
    refused(
        &d,
        &["data", "import", "--layout", "lay2", "--out", "i2"],
        "instructions.jsonl: line 1: unknown field `bogus`",
        Some("i2"),
    );
    write_layout(
        &d.join("lay3"),
        Some(
            "{\"image\": \"room_v0\", \"instruction\": \"go to the bed\", \"start\": [7.0, -2.0]}\n",
        ),
    );
    refused(
        &d,
        &[
            "data", "import", "--layout", "lay3", "--out", "i3", "--strict",
        ],
        "instructions.jsonl: line 1",
        Some("i3"),
    );
    // Unknown keys in manifest.json and in a samples.jsonl line.
    let m = d.join("m/manifest.json");
    let text = std::fs::read_to_string(&m).unwrap();
    std::fs::write(&m, text.replacen('{', "{\"bogus\": 1, ", 1)).unwrap();
    refused(&d, &["data", "stats", "m"], "manifest.json", None);
    std::fs::write(&m, text).unwrap();
    let s = d.join("m/samples.jsonl");
    let text = std::fs::read_to_string(&s).unwrap();
    std::fs::write(&s, text.replacen('{', "{\"bogus\": 1, ", 1)).unwrap();
    refused(&d, &["data", "stats", "m"], "samples.jsonl: line 1", None);
}

/// Issue 17, class 3: sizes and zeros of synth and train config keys, of a scene file and of
/// demo, navigate, bench, train and preview flags are refused up front, naming the key or flag.
#[test]
fn sizes_and_zeros_are_refused_naming_the_key_or_flag() {
    let d = scratch("sizes");
    for (name, toml, want) in [
        (
            "big.toml",
            "[scene]\nmin_size_m = 100000.0\nmax_size_m = 100000.0\n",
            "big.toml: scene.min_size_m",
        ),
        (
            "rooms.toml",
            "[scene]\nmin_rooms = 1000000\nmax_rooms = 1000000\n",
            "rooms.toml: scene.min_rooms",
        ),
        (
            "order.toml",
            "[scene]\nmin_rooms = 5\nmax_rooms = 2\n",
            "order.toml: scene.max_rooms",
        ),
        (
            "wall.toml",
            "[scene]\nwall_height_m = -2.5\n",
            "wall.toml: scene.wall_height_m",
        ),
        (
            "fov.toml",
            "[render]\nfov_deg = nan\n",
            "fov.toml: render.fov_deg",
        ),
    ] {
        std::fs::write(d.join(name), toml).unwrap();
        refused(
            &d,
            &[
                "data", "synth", "--scenes", "1", "--config", name, "--out", "s",
            ],
            want,
            Some("s"),
        );
    }
    synth_small(&d, "data", &[]);
    for (name, toml, want) in [
        (
            "g.toml",
            "[sampler]\nkind = \"stratified\"\ngrid = 1000000\n",
            "g.toml: sampler.grid",
        ),
        (
            "g0.toml",
            "[sampler]\nkind = \"stratified\"\ngrid = 0\n",
            "g0.toml: sampler.grid",
        ),
        (
            "v.toml",
            "[val_sampler]\nkind = \"mixed\"\ngrid = 8\nhalf_width = 0.1\ntube_share = 2.0\n",
            "v.toml: val_sampler.tube_share",
        ),
    ] {
        std::fs::write(d.join(name), toml).unwrap();
        refused(
            &d,
            &["train", "--data", "data", "--config", name, "--out", "run"],
            want,
            Some("run"),
        );
    }
    refused(
        &d,
        &[
            "train",
            "--data",
            "data",
            "--stop-after",
            "0",
            "--out",
            "run",
        ],
        "--stop-after",
        Some("run"),
    );
    refused(
        &d,
        &["data", "preview", "data", "--count", "0", "--out", "p.png"],
        "--count",
        Some("p.png"),
    );
    // A scene file whose extent would need a raster beyond the limits.
    let scene = d.join("data/scenes/scene_00000/scene.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(scene).unwrap()).unwrap();
    v["width_m"] = serde_json::json!(1e9);
    v["height_m"] = serde_json::json!(1e9);
    std::fs::write(d.join("huge_scene.json"), v.to_string()).unwrap();
    let sim = |scene: &'static str, extra: &[&'static str]| -> Vec<&'static str> {
        let mut a = vec![
            "sim",
            "--scene",
            scene,
            "--protocol",
            "e1",
            "--methods",
            "gt",
            "--out",
            "sim",
        ];
        a.extend_from_slice(extra);
        a
    };
    refused(&d, &sim("huge_scene.json", &[]), "width_m", Some("sim"));
    refused(
        &d,
        &sim(
            "data/scenes/scene_00000/scene.json",
            &["--method-opt", "gt.bogus=1"],
        ),
        "--method-opt",
        Some("sim"),
    );
    for (flag, v) in [
        ("--scenes", "1000000000"),
        ("--scenes", "0"),
        ("--episodes", "0"),
    ] {
        refused(&d, &["demo", flag, v, "--out", "demo"], flag, Some("demo"));
    }
    let ck = shipped();
    let ck = ck.to_str().unwrap();
    image::RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90]))
        .save(d.join("view.png"))
        .unwrap();
    for r in ["0", "1000000000"] {
        refused(
            &d,
            &[
                "navigate",
                "--checkpoint",
                ck,
                "--image",
                "view.png",
                "--instruction",
                "go to the bed",
                "--start",
                "0.5,0.5",
                "--repeat",
                r,
            ],
            "--repeat",
            None,
        );
        refused(
            &d,
            &[
                "bench",
                "--no-paper",
                "--grids",
                "8",
                "--repeat",
                r,
                "--out",
                "b",
            ],
            "--repeat",
            Some("b"),
        );
    }
    let many = vec!["8"; 20_000].join(",");
    refused(
        &d,
        &["bench", "--no-paper", "--grids", &many, "--out", "b"],
        "--grids",
        Some("b"),
    );
    refused(
        &d,
        &["bench", "--no-tiny", "--no-paper", "--out", "b"],
        "--no-tiny and --no-paper",
        Some("b"),
    );
}

/// Issue 17, class 7: every output path is checked before the work, and outputs are written
/// together only once all are ready; a failed study leaves no empty --out behind.
#[test]
fn outputs_are_checked_before_the_work_and_written_together() {
    let d = scratch("outputs");
    synth_small(&d, "data", &[]);
    std::fs::create_dir_all(d.join("adir")).unwrap();
    std::fs::write(d.join("afile"), "x").unwrap();
    let eval = |json: &'static str, episodes: &'static str| -> Vec<&'static str> {
        vec![
            "eval",
            "--data",
            "data",
            "--split",
            "all",
            "--methods",
            "gt",
            "--limit",
            "2",
            "--json",
            json,
            "--episodes",
            episodes,
            "--out",
            "g",
            "--quiet",
        ]
    };
    refused(&d, &eval("adir", "e.jsonl"), "--json adir", Some("g"));
    assert!(!d.join("e.jsonl").exists());
    refused(
        &d,
        &eval("e.json", "afile/e.jsonl"),
        "--episodes",
        Some("g"),
    );
    assert!(!d.join("e.json").exists());
    refused(
        &d,
        &eval("e.json", "adir"),
        "--episodes adir",
        Some("e.json"),
    );
    run_ok(&d, &eval("e.json", "e.jsonl"));
    assert!(d.join("g/table.md").exists() && d.join("e.jsonl").exists());
    let ck = shipped();
    let ck = ck.to_str().unwrap();
    image::RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90]))
        .save(d.join("view.png"))
        .unwrap();
    refused(
        &d,
        &[
            "navigate",
            "--checkpoint",
            ck,
            "--image",
            "view.png",
            "--instruction",
            "go to the bed",
            "--start",
            "0.5,0.5",
            "--json",
            "adir",
            "--render",
            "n.png",
        ],
        "--json adir",
        Some("n.png"),
    );
    refused(
        &d,
        &["bench", "--no-paper", "--grids", "8", "--out", "afile"],
        "--out afile",
        None,
    );
    let bad_ck = checkpoint_with(&d, None, "image_size", serde_json::json!(0));
    for (ck, want) in [
        ("nonexistent", "nonexistent"),
        (bad_ck.to_str().unwrap(), "image_size"),
    ] {
        refused(
            &d,
            &[
                "study",
                "grid-size",
                "--data",
                "data",
                "--checkpoint",
                ck,
                "--out",
                "st",
            ],
            want,
            Some("st"),
        );
    }
    for (name, toml) in [
        ("u.toml", "bogus = 1\n"),
        ("lr.toml", "[optim]\nlr = nan\n"),
    ] {
        std::fs::write(d.join(name), toml).unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_cofl"))
            .args([
                "study", "width", "--data", "data", "--config", name, "--out", "st",
            ])
            .current_dir(&d)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(err.contains(name) && !err.contains("panicked"), "{err}");
        assert!(!d.join("st").exists(), "{name}: st/ left behind");
    }
}

/// Issue 17, class 1: a run refuses data with the same size and ids but other content (naming
/// --data), a checkpoint whose state.json is gone, and a truncated optimiser state (naming it).
#[test]
fn a_run_refuses_other_content_a_lost_state_and_a_truncated_checkpoint() {
    let d = scratch("resume");
    synth_small(&d, "da", &["--difficulty", "0.1"]);
    synth_small(&d, "db", &["--difficulty", "0.9"]);
    std::fs::write(
        d.join("t.toml"),
        "epochs = 2\nbatch_size = 4\nqueries = 32\nimage_size = 32\nwarmup_steps = 2\n[model]\nhidden_size = 32\nnum_attention_heads = 2\nintermediate_size = 64\nvision_hidden_size = 32\ntext_hidden_size = 32\nnum_fourier_features = 8\n[encoders]\ncnn_channels = [8, 16]\ngrid_size = 4\n",
    )
    .unwrap();
    let train = |data: &'static str| {
        vec![
            "train", "--quiet", "--data", data, "--config", "t.toml", "--out", "run",
        ]
    };
    let mut first = train("da");
    first.extend_from_slice(&["--stop-after", "1"]);
    run_ok(&d, &first);
    refused(&d, &train("db"), "--data db", None);
    let opt = d.join("run/optimizer.safetensors");
    let whole = std::fs::read(&opt).unwrap();
    std::fs::write(&opt, &whole[..whole.len() / 2]).unwrap();
    refused(&d, &train("da"), "optimizer.safetensors", None);
    std::fs::write(&opt, &whole).unwrap();
    std::fs::remove_file(d.join("run/state.json")).unwrap();
    refused(&d, &train("da"), "state.json", None);
    assert!(!d.join("run/state.json").exists());
}

/// Issue 17, class 2: a staging directory named after a PID that now belongs to another program
/// (a PID reused after a kill) is removed by the resumed synthesis.
#[test]
fn a_resumed_synthesis_removes_stages_of_reused_pids() {
    let d = scratch("stale");
    synth_small(&d, "mix", &[]);
    let mut other = Command::new("sleep").arg("30").spawn().unwrap();
    let stage = d
        .join("mix/scenes")
        .join(format!(".scene_00000.partial-{}", other.id()));
    std::fs::create_dir_all(stage.join("views")).unwrap();
    synth_small(&d, "mix", &[]);
    other.kill().unwrap();
    other.wait().unwrap();
    assert!(!stage.exists(), "{} left behind", stage.display());
}
