//! Training utilities: AdamW with savable state (so a resumed run continues exactly), the cosine
//! learning-rate schedule with linear warmup, and gradient-norm clipping. On the CPU in `f32` the
//! update is one in-place pass per variable ([`fused`]); elsewhere it is composed of Candle
//! operations ([`AdamW::step_reference`]).

mod fused;

use std::collections::HashMap;
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{DType, Result, Tensor, Var};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

/// AdamW hyper-parameters (PyTorch's decoupled weight decay). Defaults: the paper's lr 1e-4 and
/// weight decay 1e-5, β = (0.9, 0.999), ε = 1e-8.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamWConfig {
    /// Peak learning rate.
    pub lr: f64,
    /// β₁.
    pub beta1: f64,
    /// β₂.
    pub beta2: f64,
    /// ε.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-5,
        }
    }
}

/// Cosine decay from the peak rate to `min_ratio · peak` over `total_steps`, after a linear warmup
/// of `warmup_steps` from 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CosineSchedule {
    /// Warmup steps.
    pub warmup_steps: usize,
    /// Total steps (warmup included).
    pub total_steps: usize,
    /// Final rate as a fraction of the peak.
    pub min_ratio: f64,
}

impl CosineSchedule {
    /// The learning-rate multiplier at `step` (0-based): `(step+1)/warmup` during warmup, then
    /// `min + (1 − min)·½(1 + cos(π·progress))`.
    pub fn factor(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.total_steps.saturating_sub(self.warmup_steps).max(1);
        let p = ((step - self.warmup_steps) as f64 / span as f64).min(1.0);
        self.min_ratio + (1.0 - self.min_ratio) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
    }
}

/// AdamW over the named variables of a [`VarMap`], with its moments addressable by name so they
/// can be saved and restored.
pub struct AdamW {
    cfg: AdamWConfig,
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: usize,
    composed: bool,
}

impl AdamW {
    /// An optimiser over every variable of `varmap` (sorted by name).
    pub fn new(varmap: &VarMap, cfg: AdamWConfig) -> Result<Self> {
        let mut vars: Vec<(String, Var)> = varmap
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("var map lock poisoned".into()))?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m = vars
            .iter()
            .map(|(_, v)| v.zeros_like())
            .collect::<Result<Vec<_>>>()?;
        let v = vars
            .iter()
            .map(|(_, v)| v.zeros_like())
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            cfg,
            vars,
            m,
            v,
            step: 0,
            composed: false,
        })
    }

    /// With `on`, every step takes the composed path ([`Self::step_reference`]) also where the
    /// fused one applies: the same update, for benchmarks that compare the two.
    pub fn set_composed(&mut self, on: bool) {
        self.composed = on;
    }

    /// Steps taken.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// The global L2 norm of the gradients of the optimised variables.
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f64> {
        let mut sq = 0.0f64;
        for (_, var) in &self.vars {
            if let Some(g) = grads.get(var) {
                sq += g
                    .to_dtype(DType::F64)?
                    .sqr()?
                    .sum_all()?
                    .to_scalar::<f64>()?;
            }
        }
        Ok(sq.sqrt())
    }

    /// One update with learning rate `lr`; gradients are scaled so their global norm is at most
    /// `clip` (`None`: no clipping). Returns the gradient norm before clipping.
    pub fn step(&mut self, grads: &GradStore, lr: f64, clip: Option<f64>) -> Result<f64> {
        self.step_parts(&[(grads, 1.0)], lr, clip)
    }

    /// [`Self::step`] on the gradient `Σₖ wₖ·gₖ` of several stores `(gₖ, wₖ)` (the slices of a
    /// data-parallel step and their shares of the batch), without forming the sum: on the CPU in
    /// `f32` the slices are added inside the update's single pass ([`fused`]), spread over
    /// rayon's pool by variable; otherwise the sum is formed and [`Self::step_reference`] runs.
    pub fn step_parts(
        &mut self,
        grads: &[(&GradStore, f64)],
        lr: f64,
        clip: Option<f64>,
    ) -> Result<f64> {
        let fusable = !self.composed
            && self.vars.iter().enumerate().all(|(i, (_, var))| {
                fused::is_cpu_f32(var.as_tensor())
                    && fused::is_cpu_f32(&self.m[i])
                    && fused::is_cpu_f32(&self.v[i])
                    && grads
                        .iter()
                        .all(|(g, _)| g.get(var).is_none_or(fused::is_cpu_f32))
            });
        if !fusable {
            let summed = weighted_sum(self.vars.iter().map(|(_, v)| v.as_tensor()), grads)?;
            return self.step_reference(&summed, lr, clip);
        }
        use rayon::prelude::*;
        let parallel = rayon::current_num_threads() > 1 && self.vars.len() > 1;
        let squares =
            |(_, var): &(String, Var)| fused::sum_of_squares(&fused::parts_of(grads, var));
        // Per variable in parallel, then summed in the variables' order: a reduction on the pool
        // would add in an order that depends on its scheduling, and a resumed run would not repeat
        // the uninterrupted one bit for bit.
        let per_var = if parallel {
            self.vars
                .par_iter()
                .map(squares)
                .collect::<Result<Vec<f64>>>()?
        } else {
            self.vars
                .iter()
                .map(squares)
                .collect::<Result<Vec<f64>>>()?
        };
        let norm = per_var.iter().sum::<f64>().sqrt();
        let (scale, t) = self.advance(norm, clip);
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let u = fused::Update {
            scale: scale as f32,
            b1: b1 as f32,
            b2: b2 as f32,
            one_minus_b1: (1.0 - b1) as f32,
            one_minus_b2: (1.0 - b2) as f32,
            inv_c1: (1.0 / (1.0 - b1.powi(t))) as f32,
            inv_c2: (1.0 / (1.0 - b2.powi(t))) as f32,
            eps: self.cfg.eps as f32,
            lr: lr as f32,
            decay: (1.0 - lr * self.cfg.weight_decay) as f32,
        };
        let one = |i: usize| {
            let var = &self.vars[i].1;
            fused::update(var, &self.m[i], &self.v[i], &fused::parts_of(grads, var), u)
        };
        if parallel {
            (0..self.vars.len()).into_par_iter().try_for_each(one)?;
        } else {
            (0..self.vars.len()).try_for_each(one)?;
        }
        Ok(norm)
    }

    /// The clipping scale for gradient norm `norm`, and the step count after this step.
    fn advance(&mut self, norm: f64, clip: Option<f64>) -> (f64, i32) {
        let scale = match clip {
            Some(c) if norm > c && norm > 0.0 => c / norm,
            _ => 1.0,
        };
        self.step += 1;
        (scale, self.step as i32)
    }

    /// The update composed of Candle operations (any device and dtype): the definition the fused
    /// CPU pass is tested against.
    pub fn step_reference(&mut self, grads: &GradStore, lr: f64, clip: Option<f64>) -> Result<f64> {
        let norm = self.grad_norm(grads)?;
        let (scale, t) = self.advance(norm, clip);
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let (c1, c2) = (1.0 - b1.powi(t), 1.0 - b2.powi(t));
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var) else { continue };
            // Detached: gradients carry the op graph of their step, and moments built from them
            // would chain every step's graph to the next (unbounded memory).
            let g = (g * scale)?.detach();
            let m = ((&self.m[i] * b1)? + (&g * (1.0 - b1))?)?;
            let v = ((&self.v[i] * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let m_hat = (&m / c1)?;
            let v_hat = (&v / c2)?;
            let decayed = (var.as_tensor() * (1.0 - lr * self.cfg.weight_decay))?;
            let update = (m_hat / (v_hat.sqrt()? + self.cfg.eps)?)?;
            var.set(&(decayed - (update * lr)?)?)?;
            self.m[i] = m.detach();
            self.v[i] = v.detach();
        }
        Ok(norm)
    }

    /// Save the moments and the step count (safetensors: `m.<name>`, `v.<name>`, `step`).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut map: HashMap<String, Tensor> = HashMap::new();
        for (i, (name, _)) in self.vars.iter().enumerate() {
            map.insert(format!("m.{name}"), self.m[i].clone());
            map.insert(format!("v.{name}"), self.v[i].clone());
        }
        let dev = self
            .m
            .first()
            .map_or(candle_core::Device::Cpu, |t| t.device().clone());
        map.insert("step".into(), Tensor::new(&[self.step as u32], &dev)?);
        candle_core::safetensors::save(&map, path)
    }

    /// Restore what [`AdamW::save`] wrote (the variables must have the same names and shapes).
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let dev = self
            .m
            .first()
            .map_or(candle_core::Device::Cpu, |t| t.device().clone());
        let map = candle_core::safetensors::load(path, &dev)?;
        for (i, (name, var)) in self.vars.iter().enumerate() {
            for (prefix, slot) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
                let t = map.get(&format!("{prefix}.{name}")).ok_or_else(|| {
                    candle_core::Error::Msg(format!("{}: no {prefix}.{name}", path.display()))
                })?;
                if t.shape() != var.shape() {
                    return Err(candle_core::Error::Msg(format!(
                        "{}: {prefix}.{name} has shape {:?}",
                        path.display(),
                        t.shape()
                    )));
                }
                *slot = t.clone();
            }
        }
        let step = map
            .get("step")
            .ok_or_else(|| candle_core::Error::Msg(format!("{}: no step", path.display())))?;
        self.step = step.to_vec1::<u32>()?.first().copied().unwrap_or(0) as usize;
        Ok(())
    }
}

/// `Σₖ wₖ·gₖ` of the gradient stores `grads` (the slices of a data-parallel step and their
/// weights), for each of `vars` that has a gradient in any of them; a weight of 1 keeps the
/// gradient as it is.
pub fn weighted_sum<'a>(
    vars: impl IntoIterator<Item = &'a Tensor>,
    grads: &[(&GradStore, f64)],
) -> Result<GradStore> {
    let mut out = GradStore::default();
    for t in vars {
        let mut sum: Option<Tensor> = None;
        for (store, w) in grads {
            if let Some(g) = store.get(t) {
                let g = if *w == 1.0 { g.clone() } else { (g * *w)? };
                sum = Some(match sum {
                    Some(s) => (s + g)?,
                    None => g,
                });
            }
        }
        if let Some(s) = sum {
            out.insert(t, s);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::Init;

    fn quadratic(varmap: &VarMap) -> Result<(Var, Tensor)> {
        let vb = crate::testing::var_builder(varmap, 16, DType::F32);
        let w = vb.get_with_hints(3, "w", Init::Const(1.0))?;
        let target = Tensor::new(&[0.5f32, -1.0, 2.0], &Device::Cpu)?;
        let var = varmap
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("lock".into()))?["w"]
            .clone();
        Ok((var, (w - target)?.sqr()?.sum_all()?))
    }

    #[test]
    fn schedule_warms_up_then_decays() {
        let s = CosineSchedule {
            warmup_steps: 10,
            total_steps: 110,
            min_ratio: 0.1,
        };
        assert!((s.factor(0) - 0.1).abs() < 1e-12);
        assert!((s.factor(9) - 1.0).abs() < 1e-12);
        assert!((s.factor(10) - 1.0).abs() < 1e-12);
        assert!((s.factor(60) - 0.55).abs() < 1e-12);
        assert!((s.factor(110) - 0.1).abs() < 1e-12);
        assert!((s.factor(500) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn first_step_matches_the_formula_and_resume_is_exact() -> Result<()> {
        let varmap = VarMap::new();
        let (var, loss) = quadratic(&varmap)?;
        let cfg = AdamWConfig {
            lr: 0.1,
            weight_decay: 0.01,
            ..AdamWConfig::default()
        };
        let mut opt = AdamW::new(&varmap, cfg)?;
        let grads = loss.backward()?;
        opt.step(&grads, 0.1, None)?;
        // Step 1: m̂ = g, v̂ = g², so the update is lr·g/(|g| + ε) ≈ lr·sign(g); g = 2(w − t).
        let w = var.as_tensor().to_vec1::<f32>()?;
        let want = [
            1.0 * (1.0 - 0.1 * 0.01) - 0.1,
            1.0 * (1.0 - 0.001) - 0.1,
            1.0 * (1.0 - 0.001) + 0.1,
        ];
        for (a, b) in w.iter().zip(want) {
            assert!((f64::from(*a) - b).abs() < 1e-6, "{a} vs {b}");
        }
        // Resume: save after 5 steps, continue 5 more in a fresh optimiser = 10 uninterrupted.
        let run = |steps: usize, resume: Option<&Path>, save: Option<&Path>| -> Result<Vec<f32>> {
            let varmap = VarMap::new();
            let (var, _) = quadratic(&varmap)?;
            if let Some(p) = resume {
                varmap.clone().load(p.with_extension("weights"))?;
            }
            let mut opt = AdamW::new(&varmap, cfg)?;
            if let Some(p) = resume {
                opt.load(p)?;
            }
            for _ in 0..steps {
                let (_, loss) = quadratic_loss(&var)?;
                opt.step(&loss.backward()?, 0.05, Some(1.0))?;
            }
            if let Some(p) = save {
                varmap.save(p.with_extension("weights"))?;
                opt.save(p)?;
            }
            var.as_tensor().to_vec1::<f32>()
        };
        let dir = std::env::temp_dir().join(format!("cofl-adamw-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let p = dir.join("opt.safetensors");
        let straight = run(10, None, None)?;
        run(5, None, Some(&p))?;
        let resumed = run(5, Some(&p), None)?;
        assert_eq!(straight, resumed);
        std::fs::remove_dir_all(&dir).ok();
        Ok(())
    }

    /// Variables of several shapes (one of a single element) with seeded values, and a loss
    /// whose gradients differ by element and by variable: `Σ c₁·w² + c₂·w` over every variable.
    type Model = (VarMap, Vec<Var>, Vec<(Tensor, Tensor)>);

    fn model(seed: u64) -> Result<Model> {
        let varmap = VarMap::new();
        let mut vars = Vec::new();
        let mut coeffs = Vec::new();
        for (i, shape) in [vec![1], vec![1000], vec![17, 31], vec![4, 3, 3, 3]]
            .into_iter()
            .enumerate()
        {
            let k = seed + 10 * i as u64;
            let w = crate::testing::randn(k, 0.0, 1.0, shape.as_slice(), DType::F32)?;
            let var = Var::from_tensor(&w)?;
            varmap
                .data()
                .lock()
                .map_err(|_| candle_core::Error::Msg("lock".into()))?
                .insert(format!("v{i}"), var.clone());
            vars.push(var);
            coeffs.push((
                crate::testing::randn(k + 1, 0.5, 0.3, shape.as_slice(), DType::F32)?,
                crate::testing::randn(k + 2, 0.0, 2.0, shape.as_slice(), DType::F32)?,
            ));
        }
        Ok((varmap, vars, coeffs))
    }

    fn loss(vars: &[Var], coeffs: &[(Tensor, Tensor)], k: f64) -> Result<Tensor> {
        let mut total = Tensor::new(0f32, &Device::Cpu)?;
        for (v, (c1, c2)) in vars.iter().zip(coeffs) {
            let w = v.as_tensor();
            let term = ((w.sqr()? * c1)? + (w * c2)?)?.sum_all()?;
            total = (total + (term * k)?)?;
        }
        Ok(total)
    }

    /// The gradients of `n` slices: slice k's loss is the model's scaled by 1 + k, so each
    /// slice's gradient differs.
    fn slice_gradients(
        vars: &[Var],
        coeffs: &[(Tensor, Tensor)],
        n: usize,
    ) -> Result<Vec<GradStore>> {
        (0..n)
            .map(|k| loss(vars, coeffs, 1.0 + k as f64)?.backward())
            .collect()
    }

    fn max_rel_diff(a: &[Var], b: &[Var]) -> Result<f32> {
        let mut worst = 0f32;
        for (x, y) in a.iter().zip(b) {
            let d: f32 = (x.as_tensor() - y.as_tensor())?
                .abs()?
                .max_all()?
                .to_scalar()?;
            let s: f32 = x.as_tensor().abs()?.max_all()?.to_scalar()?;
            worst = worst.max(d / s.max(1e-3));
        }
        Ok(worst)
    }

    /// The fused CPU pass follows the composed update: six steps with weight decay and an active
    /// clip leave every variable within 1e-6 (relative) of it, with the same gradient norms.
    #[test]
    fn the_fused_update_follows_the_composed_one() -> Result<()> {
        let cfg = AdamWConfig {
            lr: 0.05,
            weight_decay: 0.01,
            ..AdamWConfig::default()
        };
        let (vm_a, vars_a, coeffs) = model(3)?;
        let (vm_b, vars_b, _) = model(3)?;
        let (mut fused, mut reference) = (AdamW::new(&vm_a, cfg)?, AdamW::new(&vm_b, cfg)?);
        for step in 0..6 {
            let lr = 0.05 / (1.0 + step as f64);
            let na = fused.step(&loss(&vars_a, &coeffs, 1.0)?.backward()?, lr, Some(5.0))?;
            let nb = reference.step_reference(
                &loss(&vars_b, &coeffs, 1.0)?.backward()?,
                lr,
                Some(5.0),
            )?;
            assert!(nb > 5.0, "the clip must be active: {nb}");
            assert!(
                (na - nb).abs() <= 1e-5 * nb,
                "step {step}: norm {na} vs {nb}"
            );
        }
        let d = max_rel_diff(&vars_a, &vars_b)?;
        assert!(d < 1e-6, "{d}");
        // The moments too (they are what a resumed run continues from).
        for (a, b) in fused
            .m
            .iter()
            .chain(&fused.v)
            .zip(reference.m.iter().chain(&reference.v))
        {
            let diff: f32 = (a - b)?.abs()?.max_all()?.to_scalar()?;
            let scale: f32 = b.abs()?.max_all()?.to_scalar()?;
            assert!(diff <= 1e-5 * scale, "{diff} of {scale}");
        }
        // And it moved the variables: the test could fail.
        let (_, start, _) = model(3)?;
        assert!(max_rel_diff(&vars_a, &start)? > 1e-2);
        Ok(())
    }

    /// Slices' gradients are summed inside the update: two weighted stores (the fused two-slice
    /// loop) and three (summed first) step as the composed update on their weighted sum does,
    /// serially and on a two-thread pool.
    #[test]
    fn weighted_slices_step_like_their_sum() -> Result<()> {
        let cfg = AdamWConfig {
            lr: 0.02,
            weight_decay: 0.001,
            ..AdamWConfig::default()
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        for (weights, threads) in [
            (&[0.25, 0.75][..], 1),
            (&[0.25, 0.75][..], 2),
            (&[0.5, 0.3, 0.2][..], 1),
        ] {
            let (vm_a, vars_a, coeffs) = model(8)?;
            let (vm_b, vars_b, _) = model(8)?;
            let (mut fused, mut reference) = (AdamW::new(&vm_a, cfg)?, AdamW::new(&vm_b, cfg)?);
            for _ in 0..3 {
                let stores = slice_gradients(&vars_a, &coeffs, weights.len())?;
                let parts: Vec<(&GradStore, f64)> =
                    stores.iter().zip(weights).map(|(g, w)| (g, *w)).collect();
                let na = if threads == 1 {
                    fused.step_parts(&parts, 0.02, Some(1.0))?
                } else {
                    pool.install(|| fused.step_parts(&parts, 0.02, Some(1.0)))?
                };
                let stores_b = slice_gradients(&vars_b, &coeffs, weights.len())?;
                let parts_b: Vec<(&GradStore, f64)> =
                    stores_b.iter().zip(weights).map(|(g, w)| (g, *w)).collect();
                let summed = weighted_sum(vars_b.iter().map(Var::as_tensor), &parts_b)?;
                let nb = reference.step_reference(&summed, 0.02, Some(1.0))?;
                assert!(
                    (na - nb).abs() <= 1e-5 * nb,
                    "{weights:?}, {threads}: {na} vs {nb}"
                );
            }
            let d = max_rel_diff(&vars_a, &vars_b)?;
            assert!(d < 1e-6, "{weights:?}, {threads} threads: {d}");
        }
        Ok(())
    }

    fn quadratic_loss(var: &Var) -> Result<((), Tensor)> {
        let target = Tensor::new(&[0.5f32, -1.0, 2.0], &Device::Cpu)?;
        Ok(((), (var.as_tensor() - target)?.sqr()?.sum_all()?))
    }
}
