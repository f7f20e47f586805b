#![allow(clippy::unwrap_used)]
//! SigLIP towers: parity with Hugging Face transformers on the `siglip-tiny` fixture,
//! preprocessing, position-embedding interpolation, the hub-cache lookup and `run_siglip`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use candle_transformers::models::siglip as ct;
use cofl_model::siglip::{
    PosInterpolation, SiglipConfig, SiglipError, SiglipModel, hub, interpolate_pos_embedding,
    interpolate_pos_embedding_with, load_image, run_siglip,
};

/// The golden SigLIP fixture (Hugging Face transformers' outputs of a tiny random checkpoint; see
/// its README), inside this crate so the published crate tests itself.
fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/siglip-tiny")
}

fn load(path: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu).unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims(), "shape mismatch");
    (a.to_dtype(DType::F32).unwrap() - b.to_dtype(DType::F32).unwrap())
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cofl-siglip-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

const TOL: f32 = 1e-4;

#[test]
fn parity_with_transformers() {
    let dir = fixture_dir();
    let model = SiglipModel::from_dir(&dir, &Device::Cpu).unwrap();
    assert_eq!(model.config(), &SiglipConfig::tiny());
    let inputs = load(&dir.join("inputs.safetensors"));
    let expected = load(&dir.join("expected.safetensors"));

    let vision = model.forward_vision(&inputs["pixel_values"]).unwrap();
    let text = model.forward_text(&inputs["input_ids"]).unwrap();
    let pooled = vision.pooler_output.as_ref().unwrap();
    let diffs = [
        (
            "vision_last_hidden_state",
            max_abs_diff(
                &vision.last_hidden_state,
                &expected["vision_last_hidden_state"],
            ),
        ),
        (
            "vision_pooler_output",
            max_abs_diff(pooled, &expected["vision_pooler_output"]),
        ),
        (
            "text_last_hidden_state",
            max_abs_diff(&text.last_hidden_state, &expected["text_last_hidden_state"]),
        ),
        (
            "text_pooler_output",
            max_abs_diff(&text.pooler_output, &expected["text_pooler_output"]),
        ),
        (
            "logits_per_image",
            max_abs_diff(
                &model
                    .logits_per_image(&inputs["pixel_values"], &inputs["input_ids"])
                    .unwrap(),
                &expected["logits_per_image"],
            ),
        ),
    ];
    for (name, diff) in diffs {
        eprintln!("{name}: max abs diff {diff:.3e}");
        assert!(diff <= TOL, "{name}: max abs diff {diff} > {TOL}");
    }
}

#[test]
fn image_preprocessing_matches_siglip_image_processor() {
    let dir = fixture_dir();
    let model = SiglipModel::from_dir(&dir, &Device::Cpu).unwrap();
    let expected = load(&dir.join("expected.safetensors"));
    let size = model.config().vision_config.image_size;
    let ours = load_image(&dir.join("image.png"), size, &Device::Cpu).unwrap();
    let reference = &expected["image_png_pixel_values"];
    // Normalised values are (x - 0.5) / 0.5, so a difference d there is d / 2 in [0, 1].
    let diff = max_abs_diff(&ours, reference) / 2.0;
    eprintln!(
        "image.png preprocessing: max abs diff {:.2}/255",
        diff * 255.0
    );
    assert!(
        diff <= 2.0 / 255.0 + 1e-6,
        "preprocessing differs by {} / 255",
        diff * 255.0
    );

    // The tower on Hugging Face's pixels reproduces its hidden states exactly.
    let hf = model.forward_vision(reference).unwrap();
    let exact = max_abs_diff(
        &hf.last_hidden_state,
        &expected["image_png_vision_last_hidden_state"],
    );
    eprintln!("image_png_vision_last_hidden_state: max abs diff {exact:.3e}");
    assert!(exact <= TOL);
    // Our preprocessing is bit-exact with Pillow, so the hidden states match as well.
    let own = model.forward_vision(&ours).unwrap();
    let close = max_abs_diff(
        &own.last_hidden_state,
        &expected["image_png_vision_last_hidden_state"],
    );
    eprintln!("own preprocessing → vision_last_hidden_state: max abs diff {close:.3e}");
    assert!(close <= TOL, "{close}");
}

#[test]
fn run_siglip_writes_the_expected_tensors() {
    let dir = fixture_dir();
    let tmp = temp_dir("run");
    let out = tmp.join("out.safetensors");
    let report = run_siglip(&dir, &dir.join("inputs.safetensors"), &out).unwrap();
    assert_eq!(report.len(), 4);
    let got = load(&out);
    let expected = load(&dir.join("expected.safetensors"));
    for name in [
        "vision_last_hidden_state",
        "vision_pooler_output",
        "text_last_hidden_state",
        "text_pooler_output",
    ] {
        assert_eq!(got[name].dtype(), DType::F32);
        let diff = max_abs_diff(&got[name], &expected[name]);
        assert!(diff <= TOL, "{name}: {diff}");
    }
    // No temporary file is left beside the output.
    let leftovers: Vec<_> = std::fs::read_dir(&tmp)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .filter(|n| n != "out.safetensors")
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    // Errors are one line and name the file.
    let missing = tmp.join("missing.safetensors");
    let err = run_siglip(&dir, &missing, &out).unwrap_err().to_string();
    assert!(
        err.contains("missing.safetensors") && !err.contains('\n'),
        "{err}"
    );
    let err = run_siglip(&tmp, &dir.join("inputs.safetensors"), &out)
        .unwrap_err()
        .to_string();
    assert!(err.contains("config.json") && !err.contains('\n'), "{err}");
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn vision_tower_runs_at_other_image_sizes() {
    let dir = fixture_dir();
    let model = SiglipModel::from_dir(&dir, &Device::Cpu).unwrap();
    let px = Tensor::randn(0f32, 1f32, (2, 3, 48, 40), &Device::Cpu).unwrap();
    let out = model.forward_vision(&px).unwrap();
    assert_eq!(out.last_hidden_state.dims(), &[2, 6 * 5, 32]);
    assert_eq!(out.pooler_output.unwrap().dims(), &[2, 32]);
}

#[test]
fn pos_embedding_interpolation_is_identity_at_native_size() {
    let w = Tensor::randn(0f32, 1f32, (16, 8), &Device::Cpu).unwrap();
    let same = interpolate_pos_embedding(&w, 4, 4).unwrap();
    assert_eq!(max_abs_diff(&same, &w), 0.0);
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn assert_close(got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len());
    for (g, e) in got.iter().zip(want) {
        assert!((g - e).abs() < 1e-5, "{got:?} vs {want:?}");
    }
}

#[test]
fn pos_embedding_interpolation_matches_torch_bicubic() {
    // F.interpolate(size=4, mode="bicubic", align_corners=False) of the 1-D ramp [0, 1]
    // (cubic convolution, A = -0.75, replicated borders) gives
    // [-0.10546875, 0.2265625, 0.7734375, 1.10546875]; the 2-D grid [[0, 1], [2, 3]] is
    // separable: value(r, c) = 2 * u[r] + u[c].
    let u = [-0.105_468_75_f64, 0.226_562_5, 0.773_437_5, 1.105_468_75].map(|v| v as f32);
    let w = Tensor::new(&[[0f32], [1.], [2.], [3.]], &Device::Cpu).unwrap();
    let up = interpolate_pos_embedding(&w, 4, 4).unwrap();
    let want: Vec<f32> = u
        .iter()
        .flat_map(|r| u.iter().map(move |c| 2.0 * r + c))
        .collect();
    assert_close(&values(&up), &want);
    // A constant grid stays constant at any size (the weights sum to one).
    let ones = Tensor::ones((9, 3), DType::F32, &Device::Cpu).unwrap();
    let resized = interpolate_pos_embedding(&ones, 5, 2).unwrap();
    assert_eq!(resized.dims(), &[10, 3]);
    assert_close(&values(&resized), &[1.0; 30]);
}

#[test]
fn pos_embedding_interpolation_bilinear_mode() {
    // torch bilinear, align_corners=False: [0, 1] → [0, .25, .75, 1].
    let ramp = [0f32, 0.25, 0.75, 1.0];
    let w = Tensor::new(&[[0f32], [1.], [2.], [3.]], &Device::Cpu).unwrap();
    let up = interpolate_pos_embedding_with(&w, 4, 4, PosInterpolation::Bilinear).unwrap();
    let want: Vec<f32> = ramp
        .iter()
        .flat_map(|r| ramp.iter().map(move |c| 2.0 * r + c))
        .collect();
    assert_close(&values(&up), &want);
    // Down-sampling 4×4 → 2×2 picks the midpoints of the 2×2 blocks.
    let w = Tensor::arange(0f32, 16., &Device::Cpu)
        .unwrap()
        .reshape((16, 1))
        .unwrap();
    let down = interpolate_pos_embedding_with(&w, 2, 2, PosInterpolation::Bilinear).unwrap();
    assert_close(&values(&down), &[2.5, 4.5, 10.5, 12.5]);
    // Identity at the native size in both modes.
    for mode in [PosInterpolation::Bilinear, PosInterpolation::Bicubic] {
        let same = interpolate_pos_embedding_with(&w, 4, 4, mode).unwrap();
        assert_eq!(values(&same), values(&w));
    }
}

#[test]
fn config_reads_hugging_face_json_with_defaults() {
    let cfg = SiglipConfig::from_json_str(
        r#"{"model_type": "siglip", "text_config": {"vocab_size": 256000, "projection_size": null,
            "unknown": [1, 2]}, "vision_config": {"patch_size": 14, "image_size": 384}}"#,
    )
    .unwrap();
    assert_eq!(cfg.text_config.vocab_size, 256000);
    assert_eq!(cfg.text_config.projection_dim(), 768);
    assert_eq!(cfg.text_config.max_position_embeddings, 64);
    assert_eq!(cfg.vision_config.hidden_size, 768);
    assert!(cfg.vision_config.vision_use_head);
    assert_eq!(cfg.vision_config.num_patches(), 27 * 27);
    let base = SiglipConfig::siglip2_base_patch16_224();
    assert_eq!(base.vision_config.num_patches(), 196);
    assert_eq!(base.text_config.projection_dim(), 768);
    let json = serde_json::to_string(&base).unwrap();
    assert_eq!(SiglipConfig::from_json_str(&json).unwrap(), base);
}

#[test]
fn random_model_builds_from_a_varmap() {
    let cfg = SiglipConfig::tiny();
    let varmap = candle_nn::VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = SiglipModel::new(&cfg, vb).unwrap();
    let ids = Tensor::new(&[[2u32, 7, 9, 1]], &Device::Cpu).unwrap();
    let out = model.forward_text(&ids).unwrap();
    assert_eq!(out.last_hidden_state.dims(), &[1, 4, 32]);
    assert_eq!(out.pooler_output.dims(), &[1, 32]);
}

/// Lays out `files` of `src` in `cache` as `huggingface_hub` and hf-hub write them: content in
/// `blobs/`, the snapshot `snapshots/COMMIT/` of symbolic links to the blobs, `refs/main`.
fn lay_out_hf_cache(cache: &Path, repo: &str, commit: &str, src: &Path, files: &[&str]) -> PathBuf {
    let root = cache.join(format!("models--{}", repo.replace('/', "--")));
    let snap = root.join("snapshots").join(commit);
    std::fs::create_dir_all(root.join("blobs")).unwrap();
    std::fs::create_dir_all(root.join("refs")).unwrap();
    std::fs::create_dir_all(&snap).unwrap();
    for (k, f) in files.iter().enumerate() {
        let blob = format!("{k:040x}");
        std::fs::copy(src.join(f), root.join("blobs").join(&blob)).unwrap();
        #[cfg(unix)]
        std::os::unix::fs::symlink(Path::new("../../blobs").join(&blob), snap.join(f)).unwrap();
        #[cfg(not(unix))]
        std::fs::copy(src.join(f), snap.join(f)).unwrap();
    }
    std::fs::write(root.join("refs").join("main"), commit).unwrap();
    snap
}

#[test]
fn hub_ids_resolve_from_an_offline_hf_cache() {
    let cache = temp_dir("hub");
    let repo = "cofl-test/siglip-tiny";
    let commit = "0123456789abcdef0123456789abcdef01234567";
    let spec = Path::new(repo);

    // Not cached and offline: one line naming the repository and the way out.
    let err = hub::resolve_in(spec, &cache, true).unwrap_err();
    assert!(matches!(err, SiglipError::NotCached { .. }));
    let msg = err.to_string();
    assert!(
        !msg.contains('\n') && msg.contains(repo) && msg.contains("--model"),
        "{msg}"
    );
    // Neither a directory nor a hub id.
    let err = hub::resolve_in(Path::new("no/such/dir"), &cache, true).unwrap_err();
    assert!(matches!(err, SiglipError::NotAModel { .. }), "{err}");

    let snap = lay_out_hf_cache(
        &cache,
        repo,
        commit,
        &fixture_dir(),
        &["config.json", "model.safetensors"],
    );
    // A branch through refs/, a commit directly, a directory as itself.
    assert_eq!(hub::resolve_in(spec, &cache, true).unwrap(), snap);
    let pinned = format!("{repo}@{commit}");
    assert_eq!(
        hub::resolve_in(Path::new(&pinned), &cache, true).unwrap(),
        snap
    );
    assert_eq!(
        hub::resolve_in(&fixture_dir(), &cache, true).unwrap(),
        fixture_dir()
    );
    let err = hub::resolve_in(Path::new(&format!("{repo}@v9")), &cache, true).unwrap_err();
    assert!(matches!(err, SiglipError::NotCached { .. }), "{err}");

    // The resolved snapshot is the model: the golden outputs through the cache's links.
    let model =
        SiglipModel::from_dir(&hub::resolve_in(spec, &cache, true).unwrap(), &Device::Cpu).unwrap();
    let inputs = load(&fixture_dir().join("inputs.safetensors"));
    let expected = load(&fixture_dir().join("expected.safetensors"));
    let text = model.forward_text(&inputs["input_ids"]).unwrap();
    let diff = max_abs_diff(&text.pooler_output, &expected["text_pooler_output"]);
    assert!(diff <= TOL, "{diff}");
    let _ = std::fs::remove_dir_all(&cache);
}

#[test]
fn run_siglip_handles_other_shapes() {
    // A random checkpoint of another shape: wider vision tower with 3 heads, 40×40 images with
    // 10-pixel patches, a text tower with its own width and a narrower projection.
    let mut cfg = SiglipConfig::tiny();
    cfg.vision_config.hidden_size = 48;
    cfg.vision_config.num_attention_heads = 3;
    cfg.vision_config.num_hidden_layers = 3;
    cfg.vision_config.intermediate_size = 80;
    cfg.vision_config.image_size = 40;
    cfg.vision_config.patch_size = 10;
    cfg.text_config.hidden_size = 24;
    cfg.text_config.num_attention_heads = 2;
    cfg.text_config.intermediate_size = 40;
    cfg.text_config.vocab_size = 100;
    cfg.text_config.max_position_embeddings = 8;
    cfg.text_config.projection_size = Some(48);
    let dir = temp_dir("shape");
    let varmap = candle_nn::VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let reference = SiglipModel::new(&cfg, vb).unwrap();
    varmap.save(dir.join("model.safetensors")).unwrap();
    std::fs::write(
        dir.join("config.json"),
        serde_json::to_string_pretty(&cfg).unwrap(),
    )
    .unwrap();

    let px = Tensor::randn(0f32, 1f32, (2, 3, 40, 40), &Device::Cpu).unwrap();
    let ids = Tensor::new(
        &[[2i64, 5, 7, 1, 0, 0, 0, 0], [2, 9, 1, 0, 0, 0, 0, 0]],
        &Device::Cpu,
    )
    .unwrap();
    let inputs = dir.join("inputs.safetensors");
    candle_core::safetensors::save(
        &HashMap::from([("pixel_values", px.clone()), ("input_ids", ids.clone())]),
        &inputs,
    )
    .unwrap();
    let out = dir.join("out.safetensors");
    let report = run_siglip(&dir, &inputs, &out).unwrap();
    let shapes: HashMap<_, _> = report.into_iter().collect();
    assert_eq!(shapes["vision_last_hidden_state"], vec![2, 16, 48]);
    assert_eq!(shapes["vision_pooler_output"], vec![2, 48]);
    assert_eq!(shapes["text_last_hidden_state"], vec![2, 8, 24]);
    assert_eq!(shapes["text_pooler_output"], vec![2, 48]);

    let got = load(&out);
    let v = reference.forward_vision(&px).unwrap();
    let t = reference.forward_text(&ids).unwrap();
    assert!(max_abs_diff(&got["vision_last_hidden_state"], &v.last_hidden_state) <= TOL);
    assert!(max_abs_diff(&got["vision_pooler_output"], &v.pooler_output.unwrap()) <= TOL);
    assert!(max_abs_diff(&got["text_last_hidden_state"], &t.last_hidden_state) <= TOL);
    assert!(max_abs_diff(&got["text_pooler_output"], &t.pooler_output) <= TOL);

    // Out-of-vocabulary ids are a one-line error naming the inputs file.
    let bad = Tensor::new(&[[2i64, 500]], &Device::Cpu).unwrap();
    candle_core::safetensors::save(&HashMap::from([("input_ids", bad)]), &inputs).unwrap();
    let err = run_siglip(&dir, &inputs, &out).unwrap_err().to_string();
    assert!(err.contains("inputs.safetensors") && err.contains("500") && !err.contains('\n'));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tokenizer_pads_and_truncates_to_the_max_length() {
    use tokenizers::models::wordlevel::WordLevel;
    use tokenizers::pre_tokenizers::whitespace::Whitespace;

    let vocab: HashMap<String, u32> = ["<pad>", "<unk>", "go", "to", "the", "red", "door"]
        .iter()
        .enumerate()
        .map(|(i, w)| (w.to_string(), i as u32))
        .collect();
    let model = WordLevel::builder()
        .vocab(vocab.into_iter().collect())
        .unk_token("<unk>".into())
        .build()
        .unwrap();
    let mut tokenizer = tokenizers::Tokenizer::new(model);
    tokenizer.with_pre_tokenizer(Some(Whitespace {}));
    let dir = temp_dir("tok");
    let path = dir.join("tokenizer.json");
    tokenizer.save(&path, false).unwrap();

    let tok = cofl_model::siglip::SiglipTokenizer::from_file(&path, 4, 0).unwrap();
    assert_eq!(tok.encode("go to").unwrap(), vec![2, 3, 0, 0]);
    assert_eq!(tok.encode("go to the red door").unwrap(), vec![2, 3, 4, 5]);
    assert_eq!(tok.encode("go blue").unwrap(), vec![2, 1, 0, 0]);
    let batch = tok
        .encode_batch(&["door", "red door"], &Device::Cpu)
        .unwrap();
    assert_eq!(
        batch.to_vec2::<u32>().unwrap(),
        vec![vec![6, 0, 0, 0], vec![5, 6, 0, 0]]
    );
    let err = cofl_model::siglip::SiglipTokenizer::from_file(&dir.join("nope.json"), 4, 0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("nope.json") && !err.contains('\n'), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A second, independent parity oracle: candle-transformers' own SigLIP, loaded from the same
/// golden fixture. Ours must agree with it, and it with the transformers outputs, so a mistake
/// shared by our code and our reading of `modeling_siglip.py` would have to be made a third time.
#[test]
fn candle_transformers_siglip_agrees_with_ours_and_with_transformers() {
    let dir = fixture_dir();
    let cfg: ct::Config =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    let vb = VarBuilder::from_tensors(
        load(&dir.join("model.safetensors")),
        DType::F32,
        &Device::Cpu,
    );
    let theirs = ct::Model::new(&cfg, vb).unwrap();
    let ours = SiglipModel::from_dir(&dir, &Device::Cpu).unwrap();
    let inputs = load(&dir.join("inputs.safetensors"));
    let expected = load(&dir.join("expected.safetensors"));
    let (pixels, ids) = (&inputs["pixel_values"], &inputs["input_ids"]);

    let image_theirs = theirs.get_image_features(pixels).unwrap();
    let image_ours = ours.forward_vision(pixels).unwrap().pooler_output.unwrap();
    let text_theirs = theirs.get_text_features(ids).unwrap();
    let text_ours = ours.forward_text(ids).unwrap().pooler_output;
    for (name, a, b) in [
        (
            "image features, ours vs candle-transformers",
            &image_ours,
            &image_theirs,
        ),
        (
            "text features, ours vs candle-transformers",
            &text_ours,
            &text_theirs,
        ),
        (
            "image features, candle-transformers vs transformers",
            &image_theirs,
            &expected["vision_pooler_output"],
        ),
        (
            "text features, candle-transformers vs transformers",
            &text_theirs,
            &expected["text_pooler_output"],
        ),
    ] {
        let d = max_abs_diff(a, b);
        assert!(d <= 1e-4, "{name}: max |Δ| = {d}");
    }
    // The oracle is not vacuous: a different image gives different features.
    let other = (pixels * -1.0).unwrap();
    let moved = max_abs_diff(&theirs.get_image_features(&other).unwrap(), &image_theirs);
    assert!(moved > 1e-3, "{moved}");
}
