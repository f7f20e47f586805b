#![allow(clippy::unwrap_used)]
//! The decoder's optional query self-attention (`CoflConfig::query_self_attention`, the paper's
//! decoder ablation): its weights, that it couples the queries of one pass, and that the frozen
//! inference model computes what the trainable one does.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use cofl_model::cofl::{CoflConfig, CoflModel, frozen_var_builder, seeded_var_builder};

const CPU: Device = Device::Cpu;

fn pseudo_random(shape: &[usize], seed: u64) -> Tensor {
    let n: usize = shape.iter().product();
    let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let v: Vec<f32> = (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) as f32
        })
        .collect();
    Tensor::from_vec(v, shape, &CPU).unwrap()
}

fn config(on: bool) -> CoflConfig {
    CoflConfig {
        query_self_attention: on,
        num_decoder_layers: 2,
        ..CoflConfig::tiny()
    }
}

fn build(cfg: &CoflConfig) -> (VarMap, CoflModel) {
    let varmap = VarMap::new();
    let model = CoflModel::new(cfg, seeded_var_builder(&varmap, 3, DType::F32, &CPU)).unwrap();
    (varmap, model)
}

fn context(cfg: &CoflConfig, model: &CoflModel) -> Tensor {
    let vision = pseudo_random(&[1, 9, cfg.vision_hidden_size], 1);
    let text = pseudo_random(&[1, 4, cfg.text_hidden_size], 2);
    let pooled = pseudo_random(&[1, cfg.text_hidden_size], 3);
    model.context(&vision, &text, &pooled, None).unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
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

/// The velocity of the first query when decoded together with `others`.
fn first_velocity(model: &CoflModel, ctx: &Tensor, others: &[[f32; 2]]) -> Tensor {
    let mut pts = vec![0.3f32, 0.6];
    pts.extend(others.iter().flatten());
    let n = pts.len() / 2;
    let p = Tensor::from_vec(pts, (1, n, 2), &CPU).unwrap();
    model
        .decode(&p, ctx)
        .unwrap()
        .velocity
        .narrow(1, 0, 1)
        .unwrap()
}

#[test]
fn the_switch_adds_one_self_attention_and_norm_per_decoder_layer() {
    let (off_map, off) = build(&config(false));
    let (on_map, on) = build(&config(true));
    let d = config(true).hidden_size;
    // Four d×d projections with biases and one LayerNorm (weight, bias) per layer.
    let per_layer = 4 * (d * d + d) + 2 * d;
    assert_eq!(
        on.decoder().param_count(),
        off.decoder().param_count() + 2 * per_layer
    );
    let names = |m: &VarMap| -> Vec<String> { m.data().lock().unwrap().keys().cloned().collect() };
    let off_names = names(&off_map);
    let on_names = names(&on_map);
    assert!(
        !off_names
            .iter()
            .any(|k| k.contains("self_attn") && k.contains("decoder"))
    );
    for l in 0..2 {
        for key in [
            "self_attn.q_proj.weight",
            "self_attn.out_proj.bias",
            "norm0.weight",
        ] {
            let name = format!("decoder.layers.{l}.{key}");
            assert!(on_names.contains(&name), "{name} missing");
        }
    }
}

#[test]
fn with_self_attention_a_query_depends_on_the_others_and_without_it_not() {
    for on in [false, true] {
        let cfg = config(on);
        let (_m, model) = build(&cfg);
        let ctx = context(&cfg, &model);
        let a = first_velocity(&model, &ctx, &[[0.9, 0.1], [0.2, 0.2]]);
        let b = first_velocity(&model, &ctx, &[[0.5, 0.95]]);
        let diff = max_abs_diff(&a, &b);
        if on {
            assert!(
                diff > 1e-4,
                "self-attention on: the first query ignored the others"
            );
        } else {
            assert!(diff < 1e-6, "self-attention off: queries interact ({diff})");
        }
    }
}

#[test]
fn frozen_inference_with_self_attention_matches_the_trainable_model() {
    let cfg = config(true);
    let (vm, model) = build(&cfg);
    let frozen = CoflModel::new(&cfg, frozen_var_builder(&vm, DType::F32, &CPU).unwrap()).unwrap();
    let ctx = context(&cfg, &model);
    let ctx_f = context(&cfg, &frozen);
    let p = ((pseudo_random(&[1, 300, 2], 7) + 1.0).unwrap() * 0.5).unwrap();
    let a = model.decode(&p, &ctx).unwrap();
    let b = frozen.decode(&p, &ctx_f).unwrap();
    let d = max_abs_diff(&a.velocity, &b.velocity);
    assert!(d < 1e-4, "frozen and trainable decoders differ by {d}");
}
