//! A second, independent parity oracle for the SigLIP towers: candle-transformers' own SigLIP
//! implementation, loaded from the same golden fixture as the Hugging Face comparison in
//! `siglip.rs`. Ours must agree with it, and it with the transformers outputs, so a mistake shared
//! by our code and our reading of `modeling_siglip.py` would have to be made a third time.
#![allow(clippy::unwrap_used)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use candle_transformers::models::siglip as ct;
use cofl_model::siglip::SiglipModel;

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
