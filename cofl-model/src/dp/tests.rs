//! Shapes, parameter counts, over-fitting one batch, and seeded sampling of the DP policies.

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::SeedableRng;

use super::*;
use crate::optim::{AdamW, AdamWConfig};

/// A very small encoder for the tests: 32² images, 4×4 tokens of width 32.
fn small_encoder() -> (CoflConfig, TinyEncoderConfig) {
    let model = CoflConfig {
        hidden_size: 32,
        vision_hidden_size: 32,
        text_hidden_size: 32,
        num_fusion_layers: 1,
        intermediate_size: 64,
        ..CoflConfig::tiny()
    };
    let enc = TinyEncoderConfig {
        cnn_channels: vec![8],
        grid_size: 4,
        vocab_size: 16,
        max_text_len: 8,
        text_intermediate_size: 32,
        ..TinyEncoderConfig::tiny()
    };
    (model, enc)
}

fn small_dp(method: DpMethod) -> DpConfig {
    DpConfig {
        horizon: 16,
        unet: UnetConfig {
            time_embed_dim: 16,
            down_dims: vec![16, 32],
            kernel_size: 5,
            n_groups: 8,
        },
        transformer: TransformerConfig {
            num_layers: 1,
            num_heads: 4,
            hidden_size: 32,
        },
        ..DpConfig::new(method, DpSize::Tiny)
    }
}

/// The paper's denoisers over the paper encoder's context (196 SigLIP tokens of d = 768):
/// parameter counts pinned, and printed (`cargo test -p cofl-model paper_param -- --nocapture`).
#[test]
fn paper_denoiser_parameter_counts() -> Result<()> {
    let vb = VarBuilder::zeros(DType::F32, &Device::Cpu);
    let unet = ConditionalUnet1d::new(&UnetConfig::paper(), 2, 768 + 2, vb.pp("u"))?;
    let tr = TransformerDenoiser::new(&TransformerConfig::paper(), 2, 100, 196, 768, vb.pp("t"))?;
    println!(
        "paper DP-C U-Net: {} parameters; paper DP-T transformer: {} parameters",
        unet.param_count(),
        tr.param_count()
    );
    assert_eq!(unet.param_count(), 73_692_034);
    // Per decoder layer: two attentions 2·(4d² + 4d), FFN 8d² + 5d, three LayerNorms 6d.
    let d = 768usize;
    let layer = 2 * (4 * d * d + 4 * d) + (8 * d * d + 5 * d) + 6 * d;
    let rest = (2 * d + d) // input_emb
        + 100 * d // pos_emb
        + (d * d + d) // time_proj
        + (2 * d + d) // start_proj
        + (d * d + d) // context_proj
        + 198 * d // cond_pos_emb
        + (4 * d * d + 4 * d) + (4 * d * d + d) // cond MLP
        + 2 * d // final LayerNorm
        + (2 * d + 2); // head
    assert_eq!(tr.param_count(), 8 * layer + rest);
    assert_eq!(tr.param_count(), 81_754_370);
    Ok(())
}

/// The tiny denoisers over the tiny encoder (64 tokens of d = 128), pinned.
#[test]
fn tiny_denoiser_parameter_counts() -> Result<()> {
    let vb = VarBuilder::zeros(DType::F32, &Device::Cpu);
    let unet = ConditionalUnet1d::new(&UnetConfig::tiny(), 2, 128 + 2, vb.pp("u"))?;
    let tr = TransformerDenoiser::new(&TransformerConfig::tiny(), 2, 100, 64, 128, vb.pp("t"))?;
    println!(
        "tiny DP-C U-Net: {} parameters; tiny DP-T transformer: {} parameters",
        unet.param_count(),
        tr.param_count()
    );
    assert_eq!(unet.param_count(), 1_254_082);
    assert_eq!(tr.param_count(), 716_418);
    Ok(())
}

#[test]
fn policies_have_the_shapes_of_their_configuration() -> Result<()> {
    let (model, enc) = small_encoder();
    for m in DpMethod::ALL {
        let dp = small_dp(m);
        let p = DpPolicy::new(
            &dp,
            &model,
            &enc,
            VarBuilder::zeros(DType::F32, &Device::Cpu),
        )?;
        let dev = Device::Cpu;
        let img = Tensor::zeros((3, 3, 32, 32), DType::F32, &dev)?;
        let ids = Tensor::zeros((3, 5), DType::U32, &dev)?;
        let ctx = p.context(&img, &ids, None)?;
        assert_eq!(ctx.dims(), &[3, 16, 32]);
        let x = Tensor::zeros((3, 16, 2), DType::F32, &dev)?;
        let t = Tensor::zeros(3, DType::F32, &dev)?;
        let s = Tensor::zeros((3, 2), DType::F32, &dev)?;
        assert_eq!(p.predict(&x, &t, &ctx, &s)?.dims(), &[3, 16, 2], "{m:?}");
        assert_eq!(
            p.param_count(),
            p.encoder_param_count() + p.denoiser_param_count()
        );
    }
    // A horizon the U-Net cannot halve is refused before anything is built.
    let bad = DpConfig {
        horizon: 15,
        ..small_dp(DpMethod::CDdpm)
    };
    assert!(bad.validate().is_err());
    Ok(())
}

/// Each policy fits one fixed batch (fixed levels and noise): within 300 AdamW steps the loss
/// falls by at least 100×.
#[test]
fn a_small_policy_overfits_one_batch() -> Result<()> {
    let (model, enc) = small_encoder();
    let dev = Device::Cpu;
    for m in DpMethod::ALL {
        let dp = small_dp(m);
        let varmap = VarMap::new();
        let p = DpPolicy::new(
            &dp,
            &model,
            &enc,
            seeded_var_builder(&varmap, 3, DType::F32, &dev),
        )?;
        let mut opt = AdamW::new(
            &varmap,
            AdamWConfig {
                lr: 2e-3,
                weight_decay: 0.0,
                ..AdamWConfig::default()
            },
        )?;
        let b = 2;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let img = Tensor::from_vec(
            schedule::gaussian(&mut rng, b * 3 * 32 * 32),
            (b, 3, 32, 32),
            &dev,
        )?;
        let ids = Tensor::new(&[[1u32, 2, 3, 4], [5, 6, 7, 8]], &dev)?;
        let start = Tensor::new(&[[0.2f32, 0.3], [0.7, 0.6]], &dev)?;
        let clean: Vec<f32> = (0..b * 16 * 2).map(|i| ((i as f32) * 0.37).sin()).collect();
        let noisy = p.noisy_batch(&clean, b, &mut rng);
        let (mut first, mut last) = (None, 0.0);
        for _ in 0..300 {
            let ctx = p.context(&img, &ids, None)?;
            let loss = p.loss(&noisy, &ctx, &start)?;
            last = f64::from(loss.to_scalar::<f32>()?);
            first.get_or_insert(last);
            if first.is_some_and(|f| last * 100.0 <= f) {
                break;
            }
            opt.step(&loss.backward()?, 2e-3, Some(1.0))?;
        }
        let first = first.unwrap_or(f64::NAN);
        assert!(
            last * 100.0 <= first,
            "{m:?}: loss {first:.4} -> {last:.6}, less than 100x"
        );
    }
    Ok(())
}

#[test]
fn sampling_with_a_fixed_seed_is_deterministic() -> Result<()> {
    let (model, enc) = small_encoder();
    let dev = Device::Cpu;
    for m in DpMethod::ALL {
        let varmap = VarMap::new();
        let p = DpPolicy::new(
            &small_dp(m),
            &model,
            &enc,
            seeded_var_builder(&varmap, 5, DType::F32, &dev),
        )?;
        let img = Tensor::zeros((1, 3, 32, 32), DType::F32, &dev)?;
        let ids = Tensor::new(&[[1u32, 2]], &dev)?;
        let ctx = p.context(&img, &ids, None)?;
        let start = Tensor::new(&[[0.5f32, 0.5]], &dev)?;
        let draw = |seed: u64, steps: usize| -> Result<Vec<f32>> {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            p.sample(&ctx, &start, steps, &mut rng)
        };
        let a = draw(42, 5)?;
        assert_eq!(a.len(), 16 * 2);
        assert!(a.iter().all(|v| v.is_finite()));
        assert_eq!(a, draw(42, 5)?, "{m:?}");
        assert_ne!(a, draw(43, 5)?, "{m:?}");
        assert_ne!(a, draw(42, 2)?, "{m:?}");
    }
    Ok(())
}

/// A warm start copies the encoders and the fusion stack of another checkpoint, and frozen
/// encoders stay bit for bit what was copied while the fusion stack and the denoiser train.
#[test]
fn a_warm_started_policy_keeps_frozen_encoders() -> Result<()> {
    use super::trainer::{DpBatch, DpTrainer};
    let (model, enc) = small_encoder();
    let dp = small_dp(DpMethod::CFlow);
    let opt = AdamWConfig {
        lr: 1e-2,
        ..AdamWConfig::default()
    };
    let dir = std::env::temp_dir().join(format!("cofl-dp-warm-{}", std::process::id()));
    let source = DpTrainer::new(&dp, &model, &enc, opt, 1)?;
    source.save(&dir, false)?;
    let weights = dir.join("model.safetensors");
    let mut t = DpTrainer::new(&dp, &model, &enc, opt, 2)?;
    let (copied, total) = t.init_from(&weights)?;
    assert_eq!(copied, total, "the same architecture copies every tensor");
    t.freeze_encoders(true);
    let b = 2;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let batch = DpBatch {
        batch: b,
        size: 32,
        pixels: schedule::gaussian(&mut rng, b * 3 * 32 * 32),
        ids: vec![1, 2, 3, 4, 5, 6, 7, 8],
        mask: vec![1.0; 8],
        text_len: 4,
        starts: vec![0.2, 0.3, 0.7, 0.6],
        displacements: (0..b * 16 * 2).map(|i| ((i as f32) * 0.37).sin()).collect(),
    };
    for _ in 0..3 {
        t.train_step(&batch, 1e-2, 1.0)?;
    }
    t.save(&dir.join("after"), false)?;
    let before = candle_core::safetensors::load(&weights, &Device::Cpu)?;
    let after = candle_core::safetensors::load(dir.join("after/model.safetensors"), &Device::Cpu)?;
    let (mut frozen, mut moved) = (0, 0);
    for (name, a) in &after {
        let same =
            a.flatten_all()?.to_vec1::<f32>()? == before[name].flatten_all()?.to_vec1::<f32>()?;
        if name.starts_with("image_encoder.") || name.starts_with("text_encoder.") {
            assert!(same, "{name} changed although the encoders are frozen");
            frozen += 1;
        } else if !same {
            moved += 1;
        }
    }
    assert!(frozen > 0, "no encoder tensor in the checkpoint");
    assert!(
        moved > 0,
        "neither the fusion stack nor the denoiser trained"
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
