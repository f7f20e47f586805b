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
