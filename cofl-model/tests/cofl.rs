#![allow(clippy::unwrap_used)]
//! Tests of the CoFL fusion stack, query decoder, heads, loss, tiny encoders and context field.

use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use cofl_model::cofl::{
    Activation, CoflConfig, CoflModel, ContextField, SpeedLoss, TinyCofl, TinyEncoderConfig,
    flow_loss, flow_loss_with, seeded_var_builder,
};
use cofl_rollout::{DenseGrid, FlowField, LazyGrid, grid_node_point};

const CPU: Device = Device::Cpu;

/// A deterministic pseudo-random tensor in [-1, 1) (no dependence on Candle's CPU RNG).
fn pseudo_random(shape: &[usize], seed: u64, dtype: DType) -> Tensor {
    let n: usize = shape.iter().product();
    let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let v: Vec<f64> = (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        })
        .collect();
    Tensor::from_vec(v, shape, &CPU)
        .unwrap()
        .to_dtype(dtype)
        .unwrap()
}

/// Points in [0, 1]².
fn points(b: usize, q: usize, seed: u64, dtype: DType) -> Tensor {
    ((pseudo_random(&[b, q, 2], seed, DType::F64) + 1.0).unwrap() * 0.5)
        .unwrap()
        .to_dtype(dtype)
        .unwrap()
}

/// Text mask (B, Nt): sample b has `len[b]` real tokens.
fn text_mask(lens: &[usize], nt: usize, dtype: DType) -> Tensor {
    let v: Vec<f64> = lens
        .iter()
        .flat_map(|&l| (0..nt).map(move |i| if i < l { 1.0 } else { 0.0 }))
        .collect();
    Tensor::from_vec(v, (lens.len(), nt), &CPU)
        .unwrap()
        .to_dtype(dtype)
        .unwrap()
}

struct Inputs {
    vision: Tensor,
    text: Tensor,
    pooled: Tensor,
    mask: Tensor,
}

fn inputs(cfg: &CoflConfig, b: usize, nv: usize, nt: usize, dtype: DType) -> Inputs {
    let lens: Vec<usize> = (0..b).map(|i| nt - (i % nt)).collect();
    Inputs {
        vision: pseudo_random(&[b, nv, cfg.vision_hidden_size], 1, dtype),
        text: pseudo_random(&[b, nt, cfg.text_hidden_size], 2, dtype),
        pooled: pseudo_random(&[b, cfg.text_hidden_size], 3, dtype),
        mask: text_mask(&lens, nt, dtype),
    }
}

fn build(cfg: &CoflConfig, seed: u64, dtype: DType) -> (VarMap, CoflModel) {
    let varmap = VarMap::new();
    let vb = seeded_var_builder(&varmap, seed, dtype, &CPU);
    let model = CoflModel::new(cfg, vb).unwrap();
    (varmap, model)
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_scalar::<f64>()
        .unwrap()
}

fn scalar(t: &Tensor) -> f64 {
    t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
}

#[test]
fn output_shapes_and_head_invariants() {
    let cfg = CoflConfig::tiny();
    let (_vm, model) = build(&cfg, 7, DType::F32);
    let x = inputs(&cfg, 3, 16, 5, DType::F32);
    let c = model
        .context(&x.vision, &x.text, &x.pooled, Some(&x.mask))
        .unwrap();
    assert_eq!(c.dims(), &[3, 16, cfg.hidden_size]);
    let c_nomask = model.context(&x.vision, &x.text, &x.pooled, None).unwrap();
    assert_eq!(c_nomask.dims(), c.dims());
    let pts = points(3, 11, 4, DType::F32);
    let feats = model.decoder().fourier_features(&pts).unwrap();
    assert_eq!(feats.dims(), &[3, 11, 2 * cfg.num_fourier_features]);
    assert_eq!(
        model.decoder().fourier_matrix().dims(),
        &[2, cfg.num_fourier_features]
    );
    let out = model.decode(&pts, &c).unwrap();
    assert_eq!(out.magnitude.dims(), &[3, 11, 1]);
    assert_eq!(out.direction.dims(), &[3, 11, 2]);
    assert_eq!(out.velocity.dims(), &[3, 11, 2]);

    // ‖D‖ = 1 (up to ε/‖MLP_dir‖), M > 0, V = M·D.
    let norms = out
        .direction
        .sqr()
        .unwrap()
        .sum(2)
        .unwrap()
        .sqrt()
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert!(norms.iter().all(|n| (n - 1.0).abs() < 1e-4), "{norms:?}");
    let m = out
        .magnitude
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert!(m.iter().all(|&m| m > 0.0 && m.is_finite()));
    let v = out.direction.broadcast_mul(&out.magnitude).unwrap();
    assert!(max_abs_diff(&v, &out.velocity) < 1e-6);

    // A prepared context decodes to the same values.
    let prepared = model.decoder().prepare(&c).unwrap();
    let again = model.decoder().forward_prepared(&pts, &prepared).unwrap();
    assert_eq!(max_abs_diff(&again.velocity, &out.velocity), 0.0);

    // forward = context + decode.
    let full = model
        .forward(&x.vision, &x.text, &x.pooled, Some(&x.mask), &pts)
        .unwrap();
    assert!(max_abs_diff(&full.velocity, &out.velocity) < 1e-6);

    // The mask matters, and padded tokens do not: changing a padded token leaves C unchanged.
    assert!(max_abs_diff(&c, &c_nomask) > 1e-4);
    let last = x.text.narrow(1, 4, 1).unwrap(); // token 4: padding for samples 1 and 2
    let noise = pseudo_random(last.dims(), 99, DType::F32);
    let text2 = Tensor::cat(&[&x.text.narrow(1, 0, 4).unwrap(), &noise], 1).unwrap();
    let c2 = model
        .context(&x.vision, &text2, &x.pooled, Some(&x.mask))
        .unwrap();
    assert!(max_abs_diff(&c.narrow(0, 1, 2).unwrap(), &c2.narrow(0, 1, 2).unwrap()) < 1e-5);
    assert!(max_abs_diff(&c.narrow(0, 0, 1).unwrap(), &c2.narrow(0, 0, 1).unwrap()) > 1e-5);
}

#[test]
fn tiny_encoders_shapes() {
    let cfg = CoflConfig::tiny();
    let enc = TinyEncoderConfig::tiny();
    let varmap = VarMap::new();
    let tiny = TinyCofl::new(&cfg, &enc, seeded_var_builder(&varmap, 1, DType::F32, &CPU)).unwrap();
    println!("{}", tiny.summary());
    for side in [224, 128, 64] {
        let img = pseudo_random(&[2, 3, side, side], 5, DType::F32);
        let tokens = tiny.image_encoder().forward(&img).unwrap();
        assert_eq!(tokens.dims(), &[2, 64, cfg.vision_hidden_size], "{side}");
    }
    let ids = Tensor::new(&[[1u32, 5, 9, 0], [3, 4, 0, 0]], &CPU).unwrap();
    let mask = text_mask(&[3, 2], 4, DType::F32);
    let (tok, pooled) = tiny.text_encoder().forward(&ids, Some(&mask)).unwrap();
    assert_eq!(tok.dims(), &[2, 4, cfg.text_hidden_size]);
    assert_eq!(pooled.dims(), &[2, cfg.text_hidden_size]);
    let img = pseudo_random(&[2, 3, 128, 128], 6, DType::F32);
    let out = tiny
        .forward(&img, &ids, Some(&mask), &points(2, 9, 1, DType::F32))
        .unwrap();
    assert_eq!(out.velocity.dims(), &[2, 9, 2]);
    // Every created variable is counted (the Fourier matrix is a buffer).
    let stored: usize = varmap
        .data()
        .lock()
        .unwrap()
        .iter()
        .filter(|(k, _)| !k.ends_with("fourier.b"))
        .map(|(_, v)| v.elem_count())
        .sum();
    assert_eq!(stored, tiny.param_count());
}

#[test]
fn paper_parameter_counts() {
    let cfg = CoflConfig::paper();
    let (varmap, model) = build(&cfg, 0, DType::F32);
    println!("{}", model.summary());
    let head = model.head_param_count() as f64;
    let fusion = model.fusion_param_count() as f64;
    assert!((head / 15.36e6 - 1.0).abs() < 0.01, "head {head}");
    assert!((fusion / 39.0e6 - 1.0).abs() < 0.01, "fusion {fusion}");
    // Exact values of the documented layer choices.
    assert_eq!(model.head_param_count(), 15_359_619);
    assert_eq!(model.fusion_param_count(), 38_991_360);
    // The paper's ablation rows: L̃ = 1 → 8.27 M, L̃ = 3 → 22.45 M; L = 2 / 6 change the encoder
    // by ∓18.90 M.
    let per_decoder_layer = 4 * 768 * 768 + 4 * 768 + 2 * 768 * 3072 + 3072 + 768 + 4 * 768;
    assert_eq!(
        ((15_359_619 - per_decoder_layer) as f64 / 1e4).round() / 100.0,
        8.27
    );
    assert_eq!(
        ((15_359_619 + per_decoder_layer) as f64 / 1e4).round() / 100.0,
        22.45
    );
    // The counts agree with the variables the builder created.
    let data = varmap.data().lock().unwrap();
    let count = |prefix: &str| -> usize {
        data.iter()
            .filter(|(k, _)| k.starts_with(prefix) && !k.ends_with("fourier.b"))
            .map(|(_, v)| v.elem_count())
            .sum()
    };
    assert_eq!(count("decoder."), model.head_param_count());
    assert_eq!(count("fusion."), model.fusion_param_count());
}

fn grad_check_config() -> CoflConfig {
    CoflConfig {
        hidden_size: 16,
        num_fusion_layers: 2,
        num_decoder_layers: 2,
        num_attention_heads: 2,
        intermediate_size: 32,
        vision_hidden_size: 12,
        text_hidden_size: 10,
        num_fourier_features: 8,
        fourier_scale: 2.0,
        magnitude_hidden_sizes: vec![8],
        direction_hidden_sizes: vec![8, 6],
        hidden_act: Activation::Gelu,
        head_act: Activation::GeluErf,
        ..CoflConfig::tiny()
    }
}

/// Central finite differences of `loss` against autograd for a few entries of named variables.
fn check_gradients(varmap: &VarMap, names: &[&str], loss: &dyn Fn() -> Tensor) -> f64 {
    let l = loss();
    let grads = l.backward().unwrap();
    let vars: Vec<(String, Var)> = {
        let data = varmap.data().lock().unwrap();
        names
            .iter()
            .map(|n| {
                let v = data
                    .get(*n)
                    .unwrap_or_else(|| panic!("no variable {n}"))
                    .clone();
                (n.to_string(), v)
            })
            .collect()
    };
    let h = 1e-5;
    let mut worst: f64 = 0.0;
    for (name, var) in vars {
        let g = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"))
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let orig = var
            .as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let shape = var.as_tensor().shape().clone();
        let n = orig.len();
        for &i in &[0, n / 3, n / 2, n - 1] {
            let eval = |delta: f64| {
                let mut p = orig.clone();
                p[i] += delta;
                var.set(&Tensor::from_vec(p, shape.clone(), &CPU).unwrap())
                    .unwrap();
                scalar(&loss())
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * h);
            var.set(&Tensor::from_vec(orig.clone(), shape.clone(), &CPU).unwrap())
                .unwrap();
            let err = (fd - g[i]).abs() / (fd.abs() + g[i].abs()).max(1e-3);
            println!(
                "{name}[{i}]: autograd {:+.9e} fd {fd:+.9e} rel {err:.2e}",
                g[i]
            );
            worst = worst.max(err);
        }
    }
    worst
}

#[test]
fn gradients_match_finite_differences_f64() {
    let cfg = grad_check_config();
    let (varmap, model) = build(&cfg, 3, DType::F64);
    let x = inputs(&cfg, 2, 6, 4, DType::F64);
    let pts = points(2, 9, 8, DType::F64);
    let target = pseudo_random(&[2, 9, 2], 9, DType::F64);
    let loss = || {
        let out = model
            .forward(&x.vision, &x.text, &x.pooled, Some(&x.mask), &pts)
            .unwrap();
        model.loss(&out.velocity, &target).unwrap().total
    };
    let names = [
        "fusion.vision_proj.linear.weight",
        "fusion.text_proj.norm.weight",
        "fusion.layers.0.self_attn.q_proj.weight",
        "fusion.layers.0.cross_attn.k_proj.bias",
        "fusion.layers.1.ffn.fc1.weight",
        "fusion.layers.1.norm3.bias",
        "decoder.query_proj.linear.weight",
        "decoder.layers.0.cross_attn.v_proj.weight",
        "decoder.layers.1.ffn.fc2.bias",
        "decoder.magnitude_head.layers.1.weight",
        "decoder.direction_head.layers.0.weight",
    ];
    let worst = check_gradients(&varmap, &names, &loss);
    println!("worst relative error (CoflModel, f64): {worst:.2e}");
    assert!(worst < 1e-5, "{worst}");
}

#[test]
fn tiny_encoder_gradients_match_finite_differences_f64() {
    let cfg = CoflConfig {
        vision_hidden_size: 8,
        text_hidden_size: 8,
        ..grad_check_config()
    };
    let enc = TinyEncoderConfig {
        cnn_channels: vec![4],
        cnn_blocks: 1,
        grid_size: 2,
        vocab_size: 11,
        max_text_len: 5,
        num_text_layers: 1,
        num_text_heads: 2,
        text_intermediate_size: 16,
        ..TinyEncoderConfig::tiny()
    };
    let varmap = VarMap::new();
    let tiny = TinyCofl::new(&cfg, &enc, seeded_var_builder(&varmap, 4, DType::F64, &CPU)).unwrap();
    let img = pseudo_random(&[2, 3, 24, 24], 1, DType::F64); // 24 → 6 → 3 → pooled to 2
    let ids = Tensor::new(&[[1u32, 5, 9, 0], [3, 4, 10, 0]], &CPU).unwrap();
    let mask = text_mask(&[3, 2], 4, DType::F64);
    let pts = points(2, 5, 3, DType::F64);
    let target = pseudo_random(&[2, 5, 2], 2, DType::F64);
    let loss = || {
        let out = tiny.forward(&img, &ids, Some(&mask), &pts).unwrap();
        tiny.model().loss(&out.velocity, &target).unwrap().total
    };
    let names = [
        "image_encoder.convs.0.weight",
        "image_encoder.convs.1.bias",
        "image_encoder.pos_embed",
        "text_encoder.token_embed",
        "text_encoder.layers.0.self_attn.k_proj.weight",
        "text_encoder.layers.0.ffn.fc1.weight",
    ];
    let worst = check_gradients(&varmap, &names, &loss);
    println!("worst relative error (tiny encoders, f64): {worst:.2e}");
    assert!(worst < 1e-5, "{worst}");
}

#[test]
fn loss_definitions() {
    let pred = Tensor::new(&[[[1.0f64, 0.0], [3.0, 4.0]]], &CPU).unwrap();
    let target = Tensor::new(&[[[0.0f64, 2.0], [3.0, 4.0]]], &CPU).unwrap();
    let l = flow_loss(&pred, &target, 0.5, 1e-6).unwrap();
    // Query 0: cos = 0, (1 − 2)² = 1. Query 1: cos = 25/(25 + ε), 0.
    let dir = (1.0 + (1.0 - 25.0 / (25.0 + 1e-6))) / 2.0;
    assert!((scalar(&l.direction) - dir).abs() < 1e-12);
    assert!((scalar(&l.magnitude) - 0.5).abs() < 1e-12);
    assert!((scalar(&l.total) - (dir + 0.25)).abs() < 1e-12);
    assert!(flow_loss(&pred, &target.narrow(1, 0, 1).unwrap(), 1.0, 1e-6).is_err());
    // The relative magnitude term: query 0 has (1 − 2)/(2 + 0.5), query 1 zero error.
    let rel = |c| SpeedLoss {
        relative_floor: c,
        ..SpeedLoss::default()
    };
    let r = flow_loss_with(&pred, &target, 0.5, 1e-6, rel(Some(0.5))).unwrap();
    let want = (1.0f64 / 2.5).powi(2) / 2.0;
    assert!((scalar(&r.magnitude) - want).abs() < 1e-12);
    assert!((scalar(&r.direction) - dir).abs() < 1e-12);
    assert!((scalar(&r.total) - (dir + 0.5 * want)).abs() < 1e-12);
    // A small remaining distance weighs the same speed error more.
    let near = Tensor::new(&[[[0.05f64, 0.0]]], &CPU).unwrap();
    let near_t = Tensor::new(&[[[0.01f64, 0.0]]], &CPU).unwrap();
    let far = Tensor::new(&[[[0.54f64, 0.0]]], &CPU).unwrap();
    let far_t = Tensor::new(&[[[0.5f64, 0.0]]], &CPU).unwrap();
    let m = |p: &Tensor, t: &Tensor, c| {
        scalar(&flow_loss_with(p, t, 1.0, 1e-6, rel(c)).unwrap().magnitude)
    };
    assert!((m(&near, &near_t, None) - m(&far, &far_t, None)).abs() < 1e-12);
    assert!(m(&near, &near_t, Some(0.02)) > 20.0 * m(&far, &far_t, Some(0.02)));
}

#[test]
fn log_ratio_speed_term() {
    let log = SpeedLoss {
        relative_floor: None,
        log_weight: 0.3,
        log_offset: 0.02,
    };
    let l = |p: f64, t: f64| {
        let p = Tensor::new(&[[[p, 0.0f64]]], &CPU).unwrap();
        let t = Tensor::new(&[[[t, 0.0f64]]], &CPU).unwrap();
        let with = scalar(&flow_loss_with(&p, &t, 1.0, 1e-6, log).unwrap().magnitude);
        let without = scalar(&flow_loss(&p, &t, 1.0, 1e-6).unwrap().magnitude);
        with - without
    };
    // Hand value: 0.3·ln(0.07/0.03)².
    let want = 0.3 * (0.07f64 / 0.03).ln().powi(2);
    assert!((l(0.05, 0.01) - want).abs() < 1e-12, "{}", l(0.05, 0.01));
    // Symmetric in the ratio: (|V̂| + c) twice too high costs what half costs.
    assert!((l(0.08, 0.03) - l(0.005, 0.03)).abs() < 1e-12);
    // Exact speed costs nothing; near the goal the same absolute error costs more than far away.
    assert!(l(0.4, 0.4).abs() < 1e-15);
    assert!(l(0.05, 0.01) > 30.0 * l(0.54, 0.5));
    // Bounded where the target vanishes: a zero speed at ‖V*‖ = 0 costs nothing.
    assert!(l(0.0, 0.0).abs() < 1e-15);
    // The total adds λ times the whole speed term.
    let p = Tensor::new(&[[[0.3f64, 0.4]]], &CPU).unwrap();
    let t = Tensor::new(&[[[0.0f64, 1.0]]], &CPU).unwrap();
    let f = flow_loss_with(&p, &t, 0.5, 1e-6, log).unwrap();
    let total = scalar(&f.direction) + 0.5 * scalar(&f.magnitude);
    assert!((scalar(&f.total) - total).abs() < 1e-12);
}

#[test]
fn context_field_matches_decoder_and_feeds_grids() {
    let cfg = CoflConfig::tiny();
    let (_vm, model) = build(&cfg, 11, DType::F32);
    let x = inputs(&cfg, 1, 16, 5, DType::F32);
    let c = model
        .context(&x.vision, &x.text, &x.pooled, Some(&x.mask))
        .unwrap();
    let pts: Vec<[f64; 2]> = (0..23)
        .map(|i| [(i as f64 * 0.37).fract(), (i as f64 * 0.61).fract()])
        .collect();
    let flat: Vec<f32> = pts
        .iter()
        .flat_map(|p| [p[0] as f32, p[1] as f32])
        .collect();
    let direct = model
        .decode(
            &Tensor::from_vec(flat, (1, pts.len(), 2), &CPU).unwrap(),
            &c,
        )
        .unwrap()
        .velocity
        .squeeze(0)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    let mut field: ContextField = model.context_field(&c).unwrap().with_chunk_size(5);
    let mut out = vec![[0.0; 2]; pts.len()];
    field.query(&pts, &mut out).unwrap();
    for (o, d) in out.iter().zip(&direct) {
        assert!((o[0] - f64::from(d[0])).abs() < 1e-5 && (o[1] - f64::from(d[1])).abs() < 1e-5);
    }
    // (Nv, d) contexts are accepted; batched ones are not; mismatched buffers are an error.
    assert!(model.context_field(&c.squeeze(0).unwrap()).is_ok());
    assert!(
        model
            .context_field(&Tensor::cat(&[&c, &c], 0).unwrap())
            .is_err()
    );
    assert!(field.query(&pts, &mut out[..3]).is_err());

    // The dense and lazy grids sample the decoder at their nodes.
    let g = 6;
    let nodes: Vec<[f64; 2]> = (0..g)
        .flat_map(|i| (0..g).map(move |j| grid_node_point(i, j, g)))
        .collect();
    let mut at_nodes = vec![[0.0; 2]; nodes.len()];
    field.query(&nodes, &mut at_nodes).unwrap();
    let mut dense = DenseGrid::new(&mut field, g).unwrap();
    let mut got = vec![[0.0; 2]; nodes.len()];
    dense.query(&nodes, &mut got).unwrap();
    let mut lazy = LazyGrid::new(model.context_field(&c).unwrap(), g).unwrap();
    let mut got_lazy = vec![[0.0; 2]; nodes.len()];
    lazy.query(&nodes, &mut got_lazy).unwrap();
    for ((a, b), l) in at_nodes.iter().zip(&got).zip(&got_lazy) {
        for k in 0..2 {
            assert!((a[k] - b[k]).abs() < 1e-5, "{a:?} {b:?}");
            assert!((a[k] - l[k]).abs() < 1e-5, "{a:?} {l:?}");
        }
    }
}

#[test]
fn mean_and_mirrored_fields() {
    let cfg = CoflConfig::tiny();
    let (_vm, model) = build(&cfg, 12, DType::F32);
    let x = inputs(&cfg, 1, 16, 5, DType::F32);
    let c = model
        .context(&x.vision, &x.text, &x.pooled, Some(&x.mask))
        .unwrap();
    // Another instruction length: another context.
    let x2 = inputs(&cfg, 1, 16, 3, DType::F32);
    let c2 = model
        .context(&x2.vision, &x2.text, &x2.pooled, Some(&x2.mask))
        .unwrap();
    let pts: Vec<[f64; 2]> = (0..11)
        .map(|i| [(i as f64 * 0.37).fract(), (i as f64 * 0.61).fract()])
        .collect();
    let at = |f: &mut ContextField, p: &[[f64; 2]]| {
        let mut out = vec![[0.0; 2]; p.len()];
        f.query(p, &mut out).unwrap();
        out
    };
    let mirror =
        |p: &[[f64; 2]]| -> Vec<[f64; 2]> { p.iter().map(|q| [1.0 - q[0], q[1]]).collect() };
    let close = |a: &[[f64; 2]], b: &[[f64; 2]], what: &str| {
        for (u, v) in a.iter().zip(b) {
            assert!(
                (u[0] - v[0]).abs() < 1e-6 && (u[1] - v[1]).abs() < 1e-6,
                "{what}: {u:?} {v:?}"
            );
        }
    };
    let mut f = model.context_field(&c).unwrap();
    let mut g = model.context_field(&c2).unwrap();
    let (vf, vg) = (at(&mut f, &pts), at(&mut g, &pts));
    // A mirrored field reads the field at (1 − u, v) with x negated; twice is the field.
    let mut fm = f.clone().mirrored().with_chunk_size(4);
    let flipped: Vec<[f64; 2]> = at(&mut f, &mirror(&pts))
        .iter()
        .map(|v| [-v[0], v[1]])
        .collect();
    close(&at(&mut fm, &pts), &flipped, "mirrored");
    close(
        &at(&mut f.clone().mirrored().mirrored(), &pts),
        &vf,
        "twice",
    );
    // A mean averages its members point by point (chunks of 4 across 11 points); a mean with
    // itself is the field exactly; means of means count every member once.
    let mut fg = ContextField::mean(vec![f.clone().with_chunk_size(4), g.clone()]).unwrap();
    assert_eq!((fg.members(), fg.chunk_size()), (2, 4));
    let want: Vec<[f64; 2]> = vf
        .iter()
        .zip(&vg)
        .map(|(a, b)| [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0])
        .collect();
    close(&at(&mut fg, &pts), &want, "mean");
    let mut ff = ContextField::mean(vec![f.clone(), f.clone()]).unwrap();
    assert_eq!(at(&mut ff, &pts), vf);
    let mut nested = ContextField::mean(vec![fg.clone(), f.clone()]).unwrap();
    assert_eq!(nested.members(), 3);
    let want3: Vec<[f64; 2]> = vf
        .iter()
        .zip(&vg)
        .map(|(a, b)| [(2.0 * a[0] + b[0]) / 3.0, (2.0 * a[1] + b[1]) / 3.0])
        .collect();
    close(&at(&mut nested, &pts), &want3, "nested");
    // A field averaged with its mirror is exactly mirror-equivariant.
    let mut sym = ContextField::mean(vec![f.clone(), f.clone().mirrored()]).unwrap();
    let back: Vec<[f64; 2]> = at(&mut sym, &mirror(&pts))
        .iter()
        .map(|v| [-v[0], v[1]])
        .collect();
    close(&at(&mut sym, &pts), &back, "equivariant");
    // No member, or too many, is an error.
    assert!(ContextField::mean(Vec::new()).is_err());
    assert!(ContextField::mean(vec![f.clone(); cofl_model::cofl::MAX_FIELD_MEMBERS + 1]).is_err());
}

#[test]
fn fixed_seed_is_deterministic_and_checkpoints_round_trip() {
    let cfg = CoflConfig::tiny();
    let x = inputs(&cfg, 2, 16, 5, DType::F32);
    let pts = points(2, 13, 2, DType::F32);
    let run = |seed| {
        let (vm, model) = build(&cfg, seed, DType::F32);
        let v = model
            .forward(&x.vision, &x.text, &x.pooled, Some(&x.mask), &pts)
            .unwrap()
            .velocity;
        (vm, v)
    };
    let (vm_a, a) = run(42);
    let (_, b) = run(42);
    let (_, other) = run(43);
    assert_eq!(max_abs_diff(&a, &b), 0.0);
    assert!(max_abs_diff(&a, &other) > 1e-3);

    // Save, then load into a model built from another seed: same outputs, Fourier matrix included.
    let path = std::env::temp_dir().join(format!(
        "cofl-model-test-{}.safetensors",
        std::process::id()
    ));
    vm_a.save(&path).unwrap();
    let (mut vm_c, model_c) = build(&cfg, 7, DType::F32);
    vm_c.load(&path).unwrap();
    let c = model_c
        .forward(&x.vision, &x.text, &x.pooled, Some(&x.mask), &pts)
        .unwrap()
        .velocity;
    std::fs::remove_file(&path).unwrap();
    assert_eq!(max_abs_diff(&a, &c), 0.0);

    // The config round-trips through JSON and missing keys take the paper defaults.
    let json = serde_json::to_string(&cfg).unwrap();
    assert_eq!(serde_json::from_str::<CoflConfig>(&json).unwrap(), cfg);
    let partial: CoflConfig = serde_json::from_str(r#"{"hidden_size": 512}"#).unwrap();
    assert_eq!(partial.hidden_size, 512);
    assert_eq!(partial.num_fusion_layers, 4);
    assert!(
        CoflConfig {
            num_attention_heads: 5,
            ..CoflConfig::tiny()
        }
        .validate()
        .is_err()
    );
}

#[test]
fn tiny_model_overfits_one_batch() {
    let cfg = CoflConfig::tiny();
    let enc = TinyEncoderConfig::tiny();
    let varmap = VarMap::new();
    let tiny = TinyCofl::new(&cfg, &enc, seeded_var_builder(&varmap, 0, DType::F32, &CPU)).unwrap();
    let (b, q) = (2, 128);
    let img = pseudo_random(&[b, 3, 128, 128], 21, DType::F32);
    let ids = Tensor::new(&[[7u32, 8, 9, 10, 11, 0], [12, 13, 14, 0, 0, 0]], &CPU).unwrap();
    let mask = text_mask(&[5, 3], 6, DType::F32);
    let pts = points(b, q, 22, DType::F32);
    // v*(x) = goal_b − x: a different goal per sample.
    let goals = Tensor::new(&[[[0.8f32, 0.3]], [[0.2, 0.7]]], &CPU).unwrap();
    let target = goals.broadcast_sub(&pts).unwrap();
    let params = ParamsAdamW {
        lr: 3e-3,
        weight_decay: 1e-5,
        ..Default::default()
    };
    let mut opt = AdamW::new(varmap.all_vars(), params).unwrap();
    let start = Instant::now();
    let mut first = None;
    let mut last = f64::NAN;
    let steps = 150;
    for step in 0..steps {
        let out = tiny.forward(&img, &ids, Some(&mask), &pts).unwrap();
        let loss = tiny.model().loss(&out.velocity, &target).unwrap();
        let l = scalar(&loss.total);
        if step % 25 == 0 || step + 1 == steps {
            println!(
                "step {step:3}: loss {l:.5} (dir {:.5}, mag {:.5})",
                scalar(&loss.direction),
                scalar(&loss.magnitude)
            );
        }
        first.get_or_insert(l);
        last = l;
        opt.backward_step(&loss.total).unwrap();
    }
    let first = first.unwrap();
    println!(
        "over-fit: {first:.4} → {last:.4} ({:.1}×) in {steps} steps, {:.1} s",
        first / last,
        start.elapsed().as_secs_f64()
    );
    assert!(last * 10.0 <= first, "{first} → {last}");
}

/// A model over frozen weights (inference: fused kernels, queries decoded in chunks of
/// `QueryDecoder::INFERENCE_CHUNK`) computes what the trainable one (composed ops, one pass)
/// computes.
#[test]
fn frozen_inference_matches_trainable_model() {
    use cofl_model::cofl::{QueryDecoder, frozen_var_builder};
    let cfg = CoflConfig::tiny();
    let (vm, model) = build(&cfg, 5, DType::F32);
    let frozen = CoflModel::new(&cfg, frozen_var_builder(&vm, DType::F32, &CPU).unwrap()).unwrap();
    let x = inputs(&cfg, 2, 16, 5, DType::F32);
    let c = model
        .context(&x.vision, &x.text, &x.pooled, Some(&x.mask))
        .unwrap();
    let cf = frozen
        .context(&x.vision, &x.text, &x.pooled, Some(&x.mask))
        .unwrap();
    assert!(c.track_op() && !cf.track_op());
    assert!(max_abs_diff(&c, &cf) < 1e-5, "contexts differ");
    let q = 2 * QueryDecoder::INFERENCE_CHUNK + 77;
    let p = points(2, q, 9, DType::F32);
    let a = model.decode(&p, &c).unwrap();
    let b = frozen.decode(&p, &cf).unwrap();
    assert_eq!(b.velocity.dims(), &[2, q, 2]);
    assert_eq!(b.magnitude.dims(), &[2, q, 1]);
    for (u, v) in [
        (&a.velocity, &b.velocity),
        (&a.magnitude, &b.magnitude),
        (&a.direction, &b.direction),
    ] {
        // f32 rounding: the fused LayerNorm sums E[x²] − E[x]² in one pass.
        let d = max_abs_diff(u, v);
        assert!(d < 1e-4, "outputs differ by {d}");
    }
}

/// The pixel path (dense map, dense goal head, pixel-aligned query features) and FiLM: autograd
/// against finite differences in f64, through the flow loss and the dense goal cross-entropy.
#[test]
fn pixel_path_and_film_gradients_match_finite_differences_f64() {
    use cofl_model::cofl::pixel::{semantic_cross_entropy, soft_cross_entropy};
    let cfg = CoflConfig {
        vision_hidden_size: 8,
        text_hidden_size: 8,
        ..grad_check_config()
    };
    let enc = TinyEncoderConfig {
        cnn_channels: vec![4, 6],
        grid_size: 2,
        vocab_size: 11,
        max_text_len: 5,
        num_text_layers: 1,
        num_text_heads: 2,
        text_intermediate_size: 16,
        film: true,
        pixel_channels: 5,
        semantic_classes: 3,
        ..TinyEncoderConfig::tiny()
    };
    let varmap = VarMap::new();
    let tiny = TinyCofl::new(&cfg, &enc, seeded_var_builder(&varmap, 6, DType::F64, &CPU)).unwrap();
    // FiLM starts at the identity (zero weights); move it off zero so its input gradients count.
    for name in ["film.0.weight", "film.1.bias"] {
        let v = varmap.data().lock().unwrap()[name].clone();
        let shape = v.as_tensor().dims().to_vec();
        v.set(
            &pseudo_random(&shape, 30, DType::F64)
                .affine(0.3, 0.0)
                .unwrap(),
        )
        .unwrap();
    }
    let img = pseudo_random(&[2, 3, 32, 32], 1, DType::F64); // stem 8×8, tokens 2×2
    let ids = Tensor::new(&[[1u32, 5, 9, 0], [3, 4, 10, 0]], &CPU).unwrap();
    let mask = text_mask(&[3, 2], 4, DType::F64);
    let pts = points(2, 5, 3, DType::F64);
    let target = pseudo_random(&[2, 5, 2], 2, DType::F64);
    let goal = {
        let raw = pseudo_random(&[2, 64], 4, DType::F64).abs().unwrap();
        raw.broadcast_div(&raw.sum_keepdim(1).unwrap()).unwrap()
    };
    let loss = || {
        let enc = tiny.encode(&img, &ids, Some(&mask)).unwrap();
        let out = tiny.decode(&pts, &enc).unwrap();
        let flow = tiny.model().loss(&out.velocity, &target).unwrap().total;
        let px = enc.pixel.as_ref().unwrap();
        assert_eq!(px.goal_logits.dims(), &[2, 64]);
        let sem = px.semantic_logits.as_ref().unwrap();
        assert_eq!(sem.dims(), &[2, 64, 3]);
        let labels: Vec<u32> = (0..128u32).map(|i| (i * 7 + i / 5) % 3).collect();
        let labels = Tensor::new(labels.as_slice(), &CPU).unwrap();
        let semantic = semantic_cross_entropy(sem, &labels).unwrap();
        ((flow + soft_cross_entropy(&px.goal_logits, &goal).unwrap()).unwrap() + semantic).unwrap()
    };
    let names = [
        "film.0.weight",
        "film.1.bias",
        "image_encoder.convs.0.weight",
        "pixel.lateral.weight",
        "pixel.context.weight",
        "pixel.mix.bias",
        "pixel.goal.weight",
        "pixel.semantic.weight",
        "pixel.semantic.bias",
        "pixel.query.weight",
        "fusion.layers.0.self_attn.q_proj.weight",
        "text_encoder.token_embed",
    ];
    let worst = check_gradients(&varmap, &names, &loss);
    println!("worst relative error (pixel path + FiLM, f64): {worst:.2e}");
    assert!(worst < 1e-5, "{worst}");
}

/// With a pixel path, the field a predictor answers (frozen weights, chunked decoding) is the
/// trainable model's decoder output at the same points.
#[test]
fn pixel_path_field_matches_the_trainable_model() {
    use cofl_model::predictor::{HostInput, Predictor, TinyPredictor};
    use cofl_rollout::FlowField;
    let cfg = CoflConfig::tiny();
    let enc = TinyEncoderConfig {
        film: true,
        pixel_channels: 8,
        ..TinyEncoderConfig::tiny()
    };
    let dir = std::env::temp_dir().join(format!("cofl-pixel-field-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let varmap = VarMap::new();
    let tiny = TinyCofl::new(&cfg, &enc, seeded_var_builder(&varmap, 8, DType::F32, &CPU)).unwrap();
    varmap.save(dir.join("model.safetensors")).unwrap();
    let s = 64;
    let img = pseudo_random(&[1, 3, s, s], 3, DType::F32);
    let ids = [7u32, 8, 9, 0];
    let mask = [1f32, 1.0, 1.0, 0.0];
    let q = 300;
    let pts = points(1, q, 4, DType::F32);
    let want = tiny
        .forward(
            &img,
            &Tensor::new(&[ids], &CPU).unwrap(),
            Some(&Tensor::new(&[mask], &CPU).unwrap()),
            &pts,
        )
        .unwrap()
        .velocity
        .squeeze(0)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    let p = TinyPredictor::load(&dir.join("model.safetensors"), &cfg, &enc, s).unwrap();
    let pixels = img.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let mut field = p
        .field(&HostInput {
            size: s,
            pixels: &pixels,
            ids: &ids,
            mask: &mask,
        })
        .unwrap();
    let qs: Vec<[f64; 2]> = pts
        .squeeze(0)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap()
        .iter()
        .map(|r| [f64::from(r[0]), f64::from(r[1])])
        .collect();
    let mut got = vec![[0.0; 2]; q];
    field.query(&qs, &mut got).unwrap();
    for (g, w) in got.iter().zip(&want) {
        for k in 0..2 {
            assert!((g[k] - f64::from(w[k])).abs() < 1e-4, "{g:?} vs {w:?}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A warm start copies every matching tensor; FiLM and the pixel path start at zero, so the
/// warm-started model with them computes exactly the field of the model it was loaded from.
#[test]
fn warm_start_with_new_parts_keeps_the_loaded_field() {
    use cofl_model::optim::AdamWConfig;
    use cofl_model::tiny_trainer::TinyTrainer;
    let cfg = CoflConfig::tiny();
    let plain = TinyEncoderConfig {
        goal_head: true,
        ..TinyEncoderConfig::tiny()
    };
    let grown = TinyEncoderConfig {
        film: true,
        pixel_channels: 8,
        ..plain.clone()
    };
    let dir = std::env::temp_dir().join(format!("cofl-warm-start-{}", std::process::id()));
    let a = TinyTrainer::new(&cfg, &plain, AdamWConfig::default(), 1).unwrap();
    a.save(&dir, false).unwrap();
    let mut b = TinyTrainer::new(&cfg, &grown, AdamWConfig::default(), 2).unwrap();
    let (copied, total) = b.init_from(&dir.join("model.safetensors")).unwrap();
    assert!(copied > 0 && copied < total, "{copied} of {total}");
    let img = pseudo_random(&[2, 3, 64, 64], 5, DType::F32);
    let ids = Tensor::new(&[[7u32, 8, 9, 0], [3, 4, 0, 0]], &CPU).unwrap();
    let mask = text_mask(&[3, 2], 4, DType::F32);
    let pts = points(2, 50, 6, DType::F32);
    let va = a.model().forward(&img, &ids, Some(&mask), &pts).unwrap();
    let vb = b.model().forward(&img, &ids, Some(&mask), &pts).unwrap();
    assert!(max_abs_diff(&va.velocity, &vb.velocity) < 1e-6);
    // A file of another model family matches nothing: an error, not a silent fresh start.
    let other = dir.join("other.safetensors");
    candle_core::safetensors::save(
        &std::collections::HashMap::from([(
            "x".to_string(),
            Tensor::zeros(3, DType::F32, &CPU).unwrap(),
        )]),
        &other,
    )
    .unwrap();
    assert!(b.init_from(&other).is_err());
    std::fs::remove_dir_all(&dir).ok();
}
