//! Fuzzing, bounded for CI: every parser of a user file — label PNG, RGB image, `.npy`, the train
//! TOML, a checkpoint's `config.json`, a dataset's `manifest.json` and `samples.jsonl`, a label
//! TSV — is fed arbitrary bytes and mutations of a valid file. Each must return `Ok` or an error;
//! none may panic (a panic fails the property) or abort on a size its header declares.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use ndarray::{Ix2, Ix3};
use proptest::prelude::*;

use cofl::checkpoint::Checkpoint;
use cofl::data::loader::Dataset;
use cofl::io::{read_label_png, read_npy, read_rgb, read_toml_or_default};
use cofl::train_job::TrainConfig;

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("fuzz")
        .join(name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A valid file's bytes with `edits` (position, byte) applied and cut to `len` (modulo its size).
fn mutate(valid: &[u8], edits: &[(usize, u8)], len: usize) -> Vec<u8> {
    let mut b = valid.to_vec();
    for &(i, v) in edits {
        if !b.is_empty() {
            let n = b.len();
            b[i % n] = v;
        }
    }
    b.truncate(len % (valid.len() + 1));
    b
}

fn png_bytes() -> Vec<u8> {
    let img = image::GrayImage::from_fn(12, 9, |x, y| image::Luma([((x + y) % 5) as u8]));
    let mut buf = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
        .unwrap();
    buf
}

fn npy_bytes(path: &Path) -> Vec<u8> {
    let a = ndarray::Array3::<f32>::from_shape_fn((3, 4, 2), |(i, j, k)| (i + j + k) as f32);
    ndarray_npy::write_npy(path, &a).unwrap();
    std::fs::read(path).unwrap()
}

/// A `.npy` header whose shape is the given decimal text (possibly huge), with no data.
fn npy_header(shape: &str) -> Vec<u8> {
    let mut h = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({shape}), }}");
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(h.len() as u16).to_le_bytes());
    b.extend_from_slice(h.as_bytes());
    b
}

const TRAIN_TOML: &str = "epochs = 2\nbatch_size = 16\nqueries = 128\nimage_size = 128\n[optim]\nlr = 0.0005\n[model]\nhidden_size = 128\nnum_attention_heads = 4\n[encoders]\ncnn_channels = [32, 64]\ngrid_size = 8\n";

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn images_and_arrays_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..512),
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..8),
        len in any::<usize>(),
        dims in proptest::collection::vec(0u64..u64::MAX, 1..4),
    ) {
        let d = scratch("arrays");
        let p = d.join("f.bin");
        for content in [bytes.clone(), mutate(&png_bytes(), &edits, len)] {
            std::fs::write(&p, &content).unwrap();
            let _ = read_label_png(&p);
            let _ = read_rgb(&p);
            let _ = read_npy::<f32, Ix3>(&p, "a field");
        }
        let valid = npy_bytes(&d.join("valid.npy"));
        std::fs::write(&p, mutate(&valid, &edits, len)).unwrap();
        let _ = read_npy::<f32, Ix3>(&p, "a field");
        let _ = read_npy::<f64, Ix2>(&p, "a trajectory");
        // A header that declares any shape, huge ones included, and holds no data.
        let shape = dims.iter().map(u64::to_string).collect::<Vec<_>>().join(", ");
        std::fs::write(&p, npy_header(&shape)).unwrap();
        let r = read_npy::<f32, Ix3>(&p, "a field");
        if dims.len() == 3 && dims.iter().all(|&v| v > 0) {
            prop_assert!(r.is_err());
        }
    }

    #[test]
    fn configs_never_panic(
        text in "\\PC{0,200}",
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6),
        len in any::<usize>(),
    ) {
        let d = scratch("configs");
        let p = d.join("t.toml");
        for content in [text.clone().into_bytes(), mutate(TRAIN_TOML.as_bytes(), &edits, len)] {
            std::fs::write(&p, &content).unwrap();
            if let Ok(cfg) = read_toml_or_default::<TrainConfig>(Some(&p)) {
                let _ = cfg.validate("t.toml: ");
            }
        }
        // A checkpoint directory whose config.json is arbitrary (the weights are the shipped
        // single-stage model's, so a config that parses may also load).
        let ck = d.join("ck");
        std::fs::create_dir_all(&ck).unwrap();
        let tiny = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/cofl-tiny");
        let shipped = std::fs::read(tiny.join("config.json")).unwrap();
        if !ck.join("model.safetensors").exists() {
            for f in ["model.safetensors", "tokenizer.json"] {
                std::fs::copy(tiny.join(f), ck.join(f)).unwrap();
            }
        }
        for content in [text.clone().into_bytes(), mutate(&shipped, &edits, len)] {
            std::fs::write(ck.join("config.json"), &content).unwrap();
            let _ = Checkpoint::open(&ck);
        }
    }

    #[test]
    fn dataset_files_never_panic(
        text in "\\PC{0,300}",
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6),
        len in any::<usize>(),
    ) {
        let d = scratch("dataset");
        let ds = d.join("ds");
        std::fs::create_dir_all(&ds).unwrap();
        let manifest = br#"{"format":"cofl-dataset","version":1,"image_size":[48,48],"counts":{"scenes":0,"regions":0,"views":0,"samples":0},"labels":[]}"#;
        for (m, s) in [
            (text.clone().into_bytes(), Vec::new()),
            (mutate(manifest, &edits, len), text.clone().into_bytes()),
        ] {
            std::fs::write(ds.join("manifest.json"), &m).unwrap();
            std::fs::write(ds.join("samples.jsonl"), &s).unwrap();
            let _ = Dataset::open(&ds);
        }
        let tsv = d.join("labels.tsv");
        std::fs::write(&tsv, text.as_bytes()).unwrap();
        let _ = cofl::annotate_job::load_labels(&tsv);
    }
}
