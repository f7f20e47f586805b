//! The samplers' arithmetic on host vectors, shared by training and inference: the DDPM noise
//! schedule (squared cosine, as the official Diffusion Policy code configures diffusers'
//! `DDPMScheduler`: `beta_schedule = "squaredcos_cap_v2"`), the forward noising, the posterior
//! (reverse) step with the "fixed small" variance over a strided subset of the training steps,
//! the flow-matching interpolation and target, the Euler times of the ODE, and the displacement
//! parameterisation `X = x0 + cumsum(s_Δ·ΔX̃)` with its inverse.
//!
//! Noise levels are 0-based as in diffusers: level `t ∈ 0..N` has `ᾱ_t = ∏_{s≤t} (1 − β_s)`
//! (the paper's `n = t + 1`).

use rand::Rng;

/// Offset `s` of the squared-cosine schedule (Nichol & Dhariwal 2021).
pub const COSINE_OFFSET: f64 = 0.008;
/// Largest β of the squared-cosine schedule (its "cap").
pub const MAX_BETA: f64 = 0.999;

/// `ᾱ(τ) = cos²((τ + s)/(1 + s) · π/2) / cos²(s/(1 + s) · π/2)` for `τ ∈ [0, 1]`: the closed form
/// the schedule discretises.
pub fn cosine_alpha_bar(tau: f64) -> f64 {
    let f = |x: f64| {
        ((x + COSINE_OFFSET) / (1.0 + COSINE_OFFSET) * std::f64::consts::FRAC_PI_2)
            .cos()
            .powi(2)
    };
    f(tau) / f(0.0)
}

/// The discrete DDPM schedule of `N` noise levels.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseSchedule {
    /// `β_t`, `t ∈ 0..N`.
    pub betas: Vec<f64>,
    /// `ᾱ_t = ∏_{s≤t} (1 − β_s)`.
    pub alphas_cumprod: Vec<f64>,
}

/// The coefficients of one reverse step from level `t` to the previous sampled level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Posterior {
    /// `x̂0 = (x_t − sqrt_one_minus·ε̂) / sqrt_alpha_bar`: `√ᾱ_t`.
    pub sqrt_alpha_bar: f64,
    /// `√(1 − ᾱ_t)`.
    pub sqrt_one_minus: f64,
    /// Weight of `x̂0` in the posterior mean.
    pub x0_coef: f64,
    /// Weight of `x_t` in the posterior mean.
    pub xt_coef: f64,
    /// Posterior variance (0 at the last step, where no noise is added).
    pub variance: f64,
}

impl NoiseSchedule {
    /// The squared-cosine schedule with `n` levels: `β_i = min(1 − ᾱ((i+1)/n)/ᾱ(i/n), 0.999)`.
    pub fn squared_cosine(n: usize) -> Self {
        let betas: Vec<f64> = (0..n)
            .map(|i| {
                let a = cosine_alpha_bar(i as f64 / n as f64);
                let b = cosine_alpha_bar((i + 1) as f64 / n as f64);
                (1.0 - b / a).min(MAX_BETA)
            })
            .collect();
        let mut acc = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        Self {
            betas,
            alphas_cumprod,
        }
    }

    /// Number of training levels `N`.
    pub fn len(&self) -> usize {
        self.betas.len()
    }

    /// Whether the schedule has no level.
    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }

    /// The levels visited when sampling with `k` steps (diffusers' "leading" spacing): ratio
    /// `r = ⌊N/k⌋`, levels `(k−1)·r, …, r, 0`. `k` is clamped to `1..=N`.
    pub fn sampling_levels(&self, k: usize) -> Vec<usize> {
        let n = self.len().max(1);
        let k = k.clamp(1, n);
        let r = n / k;
        (0..k).rev().map(|i| i * r).collect()
    }

    /// `(√ᾱ_t, √(1−ᾱ_t))`: the forward process `x_t = √ᾱ_t·x + √(1−ᾱ_t)·ε`.
    pub fn forward_coefs(&self, t: usize) -> (f64, f64) {
        let a = self.alphas_cumprod[t];
        (a.sqrt(), (1.0 - a).sqrt())
    }

    /// The reverse step from level `t` to `prev` (`None`: to the data, `ᾱ_prev = 1`).
    pub fn posterior(&self, t: usize, prev: Option<usize>) -> Posterior {
        let a_t = self.alphas_cumprod[t];
        let a_prev = prev.map_or(1.0, |p| self.alphas_cumprod[p]);
        let (b_t, b_prev) = (1.0 - a_t, 1.0 - a_prev);
        let alpha = a_t / a_prev;
        let beta = 1.0 - alpha;
        Posterior {
            sqrt_alpha_bar: a_t.sqrt(),
            sqrt_one_minus: b_t.sqrt(),
            x0_coef: a_prev.sqrt() * beta / b_t,
            xt_coef: alpha.sqrt() * b_prev / b_t,
            variance: if prev.is_some() {
                (b_prev / b_t * beta).max(1e-20)
            } else {
                0.0
            },
        }
    }

    /// One reverse step: `x̂0` from the predicted noise, the posterior mean, plus `σ·z` (noise
    /// `z` is used only when `prev` is a level). `clip` bounds `x̂0` element-wise when given.
    pub fn ddpm_step(
        &self,
        x_t: &[f32],
        eps: &[f32],
        t: usize,
        prev: Option<usize>,
        z: &[f32],
        clip: Option<f64>,
    ) -> Vec<f32> {
        let p = self.posterior(t, prev);
        let sigma = p.variance.sqrt();
        x_t.iter()
            .zip(eps)
            .zip(z.iter().chain(std::iter::repeat(&0.0)))
            .map(|((&x, &e), &z)| {
                let (x, e) = (f64::from(x), f64::from(e));
                let mut x0 = (x - p.sqrt_one_minus * e) / p.sqrt_alpha_bar;
                if let Some(c) = clip {
                    x0 = x0.clamp(-c, c);
                }
                (p.x0_coef * x0 + p.xt_coef * x + sigma * f64::from(z)) as f32
            })
            .collect()
    }
}

/// Flow matching: `X̃_t = t·z + (1 − t)·X̃` and the target velocity `u = z − X̃`.
pub fn flow_pair(x: &[f32], z: &[f32], t: f64) -> (Vec<f32>, Vec<f32>) {
    x.iter()
        .zip(z)
        .map(|(&x, &z)| {
            let (x, z) = (f64::from(x), f64::from(z));
            ((t * z + (1.0 - t) * x) as f32, (z - x) as f32)
        })
        .unzip()
}

/// The times of `n` Euler steps of the ODE from `t = 1` to `t = 0`: `1, 1 − 1/n, …, 1/n`
/// (each step integrates over `[t − 1/n, t]` with the velocity at `t`).
pub fn euler_times(n: usize) -> Vec<f64> {
    let n = n.max(1);
    (0..n).map(|i| 1.0 - i as f64 / n as f64).collect()
}

/// One Euler step of `dX/dt = v` from `t` to `t − dt`: `X − dt·v`.
pub fn euler_step(x: &[f32], v: &[f32], dt: f64) -> Vec<f32> {
    x.iter()
        .zip(v)
        .map(|(&x, &v)| (f64::from(x) - dt * f64::from(v)) as f32)
        .collect()
}

/// The `T` displacements of `T + 1` waypoints divided by `s_Δ`: `ΔX̃_i = (X_{i+1} − X_i)/s_Δ`
/// (normalized coordinates in, normalized displacements out).
pub fn normalized_displacements(waypoints: &[[f64; 2]], s_delta: f64) -> Vec<[f64; 2]> {
    waypoints
        .windows(2)
        .map(|w| [(w[1][0] - w[0][0]) / s_delta, (w[1][1] - w[0][1]) / s_delta])
        .collect()
}

/// `X = x0 + cumsum(s_Δ·ΔX̃)`: `T` normalized displacements to `T + 1` waypoints (x0 first).
pub fn waypoints_from_displacements(
    x0: [f64; 2],
    displacements: &[[f64; 2]],
    s_delta: f64,
) -> Vec<[f64; 2]> {
    let mut p = x0;
    std::iter::once(x0)
        .chain(displacements.iter().map(|d| {
            p = [p[0] + s_delta * d[0], p[1] + s_delta * d[1]];
            p
        }))
        .collect()
}

/// `s_Δ`: the median of the step lengths `‖Δx‖` (the lower median of an even count), over
/// every step of every trajectory; `None` when there are none or the median is not positive.
pub fn median_step(steps: &mut [f64]) -> Option<f64> {
    if steps.is_empty() {
        return None;
    }
    let mid = (steps.len() - 1) / 2;
    let (_, m, _) = steps.select_nth_unstable_by(mid, f64::total_cmp);
    (*m > 0.0 && m.is_finite()).then_some(*m)
}

/// `n` standard normal samples (Box–Muller over the generator's uniforms).
pub fn gaussian(rng: &mut impl Rng, n: usize) -> Vec<f32> {
    use rand::RngExt;
    let mut out = Vec::with_capacity(n + 1);
    while out.len() < n {
        let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
        let u2: f64 = rng.random::<f64>();
        let r = (-2.0 * u1.ln()).sqrt();
        let a = std::f64::consts::TAU * u2;
        out.push((r * a.cos()) as f32);
        out.push((r * a.sin()) as f32);
    }
    out.truncate(n);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn squared_cosine_matches_its_closed_form() {
        let s = NoiseSchedule::squared_cosine(100);
        assert_eq!(s.len(), 100);
        for t in 0..100 {
            let want = cosine_alpha_bar((t + 1) as f64 / 100.0);
            if s.betas[t] < MAX_BETA {
                assert!(
                    (s.alphas_cumprod[t] - want).abs() < 1e-12,
                    "t {t}: {} vs {want}",
                    s.alphas_cumprod[t]
                );
            }
            assert!(s.betas[t] > 0.0 && s.betas[t] <= MAX_BETA);
        }
        // Only the last level is capped, and it leaves almost no signal.
        assert!(s.betas[..99].iter().all(|&b| b < MAX_BETA));
        assert_eq!(s.betas[99], MAX_BETA);
        assert!(s.alphas_cumprod[99] < 1e-6);
        // β grows monotonically, ᾱ falls.
        assert!(s.betas.windows(2).all(|w| w[1] >= w[0]));
        assert!(s.alphas_cumprod.windows(2).all(|w| w[1] < w[0]));
        // The first β of the closed form: 1 − ᾱ(1/100).
        assert!((s.betas[0] - (1.0 - cosine_alpha_bar(0.01))).abs() < 1e-15);
    }

    #[test]
    fn sampling_levels_are_strided_and_end_at_zero() {
        let s = NoiseSchedule::squared_cosine(100);
        assert_eq!(s.sampling_levels(100), (0..100).rev().collect::<Vec<_>>());
        assert_eq!(s.sampling_levels(5), vec![80, 60, 40, 20, 0]);
        assert_eq!(s.sampling_levels(3), vec![66, 33, 0]);
        assert_eq!(s.sampling_levels(1), vec![0]);
        assert_eq!(s.sampling_levels(0), vec![0]);
        assert_eq!(s.sampling_levels(500).len(), 100);
    }

    /// A two-level schedule with β = (0.1, 0.5), the step from level 1 to level 0 worked by
    /// hand: ᾱ = (0.9, 0.45); x̂0 = (x − √0.55·ε)/√0.45; mean = √0.9·0.5/0.55·x̂0 +
    /// √0.5·0.1/0.55·x; variance = 0.1/0.55·0.5.
    #[test]
    fn posterior_step_matches_a_hand_computed_case() {
        let s = NoiseSchedule {
            betas: vec![0.1, 0.5],
            alphas_cumprod: vec![0.9, 0.45],
        };
        let p = s.posterior(1, Some(0));
        assert!((p.sqrt_alpha_bar - 0.45f64.sqrt()).abs() < 1e-15);
        assert!((p.sqrt_one_minus - 0.55f64.sqrt()).abs() < 1e-15);
        assert!((p.x0_coef - 0.9f64.sqrt() * 0.5 / 0.55).abs() < 1e-15);
        assert!((p.xt_coef - 0.5f64.sqrt() * 0.1 / 0.55).abs() < 1e-15);
        assert!((p.variance - 0.1 / 0.55 * 0.5).abs() < 1e-15);
        let (x, e, z) = (0.8f64, -0.3f64, 0.25f64);
        let x0 = (x - 0.55f64.sqrt() * e) / 0.45f64.sqrt();
        let want = p.x0_coef * x0 + p.xt_coef * x + p.variance.sqrt() * z;
        let got = s.ddpm_step(&[x as f32], &[e as f32], 1, Some(0), &[z as f32], None);
        assert!((f64::from(got[0]) - want).abs() < 1e-6, "{got:?} vs {want}");
        // The last step (to the data) adds no noise and returns x̂0: ᾱ_prev = 1.
        let last = s.ddpm_step(&[x as f32], &[e as f32], 0, None, &[z as f32], None);
        let x0_last = (x - 0.1f64.sqrt() * e) / 0.9f64.sqrt();
        assert!((f64::from(last[0]) - x0_last).abs() < 1e-6);
        assert_eq!(s.posterior(0, None).variance, 0.0);
        // Clipping bounds x̂0.
        let clipped = s.ddpm_step(&[5.0], &[0.0], 0, None, &[0.0], Some(1.0));
        assert!((clipped[0] - 1.0).abs() < 1e-6);
    }

    /// With the true noise, one step from any level straight to the data recovers the data.
    #[test]
    fn the_true_noise_denoises_exactly() {
        let s = NoiseSchedule::squared_cosine(100);
        let x = [0.3f32, -1.2, 0.7];
        let e = [1.0f32, 0.5, -2.0];
        for t in [0, 10, 50, 98] {
            let (a, b) = s.forward_coefs(t);
            let xt: Vec<f32> = x
                .iter()
                .zip(&e)
                .map(|(&x, &e)| (a * f64::from(x) + b * f64::from(e)) as f32)
                .collect();
            let back = s.ddpm_step(&xt, &e, t, None, &[], None);
            for (g, w) in back.iter().zip(&x) {
                assert!((g - w).abs() < 1e-4, "t {t}: {g} vs {w}");
            }
        }
    }

    #[test]
    fn flow_target_is_noise_minus_data_and_the_path_interpolates() {
        let x = [1.0f32, -2.0];
        let z = [0.5f32, 0.5];
        let (xt, u) = flow_pair(&x, &z, 0.25);
        assert_eq!(u, vec![-0.5, 2.5]);
        assert!((xt[0] - 0.875).abs() < 1e-6 && (xt[1] + 1.375).abs() < 1e-6);
        assert_eq!(flow_pair(&x, &z, 0.0).0, x.to_vec());
        assert_eq!(flow_pair(&x, &z, 1.0).0, z.to_vec());
        // Euler with the exact (constant) velocity goes from z back to x in any step count.
        for n in [1, 3, 10] {
            let mut cur = z.to_vec();
            for _ in euler_times(n) {
                cur = euler_step(&cur, &u, 1.0 / n as f64);
            }
            assert!((cur[0] - x[0]).abs() < 1e-5 && (cur[1] - x[1]).abs() < 1e-5);
        }
        assert_eq!(euler_times(4), vec![1.0, 0.75, 0.5, 0.25]);
    }

    #[test]
    fn displacements_and_cumsum_round_trip() {
        let wp = vec![[0.1, 0.2], [0.15, 0.2], [0.15, 0.3], [0.4, 0.35]];
        let s = 0.05;
        let d = normalized_displacements(&wp, s);
        assert_eq!(d.len(), 3);
        assert!((d[0][0] - 1.0).abs() < 1e-12 && d[0][1].abs() < 1e-12);
        assert!((d[1][1] - 2.0).abs() < 1e-12);
        let back = waypoints_from_displacements(wp[0], &d, s);
        assert_eq!(back.len(), wp.len());
        for (a, b) in back.iter().zip(&wp) {
            assert!((a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12);
        }
        let mut steps = vec![3.0, 1.0, 2.0, 5.0];
        assert_eq!(median_step(&mut steps), Some(2.0));
        assert_eq!(median_step(&mut []), None);
        assert_eq!(median_step(&mut [0.0, 0.0, 1.0]), None);
    }

    #[test]
    fn gaussian_noise_is_seeded_and_standard() {
        let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        let mut b = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        let (x, y) = (gaussian(&mut a, 20_001), gaussian(&mut b, 20_001));
        assert_eq!(x, y);
        assert_eq!(x.len(), 20_001);
        let m = x.iter().map(|&v| f64::from(v)).sum::<f64>() / x.len() as f64;
        let v = x.iter().map(|&v| (f64::from(v) - m).powi(2)).sum::<f64>() / x.len() as f64;
        assert!(
            m.abs() < 0.03 && (v - 1.0).abs() < 0.05,
            "mean {m}, var {v}"
        );
    }
}
