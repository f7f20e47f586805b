//! The DP-C denoiser: the official Diffusion Policy `ConditionalUnet1D` (Chi et al., "Diffusion
//! Policy", RSS 2023; `diffusion_policy/model/diffusion/conditional_unet1d.py`) written again in
//! Candle: a diffusion-step encoder (sinusoidal embedding → Linear(e, 4e) → Mish → Linear(4e,
//! e)), down stages of two conditional residual blocks and a stride-2 downsampling convolution
//! (none after the last stage), two middle blocks, up stages over the skip connections, and a
//! final convolution block with a 1×1 projection. Every residual block applies FiLM (scale and
//! bias) from the global condition `[time embedding ‖ mean-pooled C ‖ x0]`.
//!
//! One deviation: Candle has no backward pass for transposed convolutions, so each 2× upsampling
//! is a nearest-neighbour repeat followed by a width-3 convolution (the official code uses
//! `ConvTranspose1d(dim, dim, 4, 2, 1)`; both map length L to 2L). The convolutions run as
//! height-1 2-D convolutions over explicitly padded input, stride 2 as stride 1 followed by taking
//! every other output: Candle 0.11's `conv1d` backward gives wrong weight gradients (checked
//! against finite differences) and its strided `conv2d` backward fails on such shapes; the
//! function computed is the same.

use candle_core::{Module, Result, Tensor};
use candle_nn::{GroupNorm, VarBuilder, group_norm};
use serde::{Deserialize, Serialize};

use super::{mish, sinusoidal_embedding};
use crate::nn::layers::{Dense, linear};

/// Sizes of the temporal U-Net.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UnetConfig {
    /// Width of the diffusion-step embedding (`diffusion_step_embed_dim`).
    pub time_embed_dim: usize,
    /// Channels of each resolution stage (`down_dims`).
    pub down_dims: Vec<usize>,
    /// Convolution kernel size.
    pub kernel_size: usize,
    /// Groups of every GroupNorm.
    pub n_groups: usize,
}

impl Default for UnetConfig {
    fn default() -> Self {
        Self::tiny()
    }
}

impl UnetConfig {
    /// The paper's: time embedding 128, stages 256/512/1024, kernel 5, GroupNorm(8).
    pub fn paper() -> Self {
        Self {
            time_embed_dim: 128,
            down_dims: vec![256, 512, 1024],
            kernel_size: 5,
            n_groups: 8,
        }
    }

    /// The same design at an eighth of the widths for a CPU: time embedding 32, stages
    /// 32/64/128, kernel 5, GroupNorm(8).
    pub fn tiny() -> Self {
        Self {
            time_embed_dim: 32,
            down_dims: vec![32, 64, 128],
            kernel_size: 5,
            n_groups: 8,
        }
    }

    /// Checks the sizes (widths up to [`crate::cofl::MAX_WIDTH`], 1 to 6 stages, each a multiple
    /// of the groups, an odd kernel up to 15, an even time embedding).
    pub fn validate(&self) -> Result<()> {
        use crate::cofl::MAX_WIDTH;
        if self.down_dims.is_empty() || self.down_dims.len() > 6 {
            candle_core::bail!(
                "unet.down_dims: 1 to 6 stages, not {}",
                self.down_dims.len()
            );
        }
        if self.n_groups == 0 || self.n_groups > 1024 {
            candle_core::bail!("unet.n_groups = {} must be in [1, 1024]", self.n_groups);
        }
        if let Some(d) = self
            .down_dims
            .iter()
            .find(|&&d| d == 0 || d > MAX_WIDTH || d % self.n_groups != 0)
        {
            candle_core::bail!(
                "unet.down_dims: {d} must be in [1, {MAX_WIDTH}] and a multiple of n_groups = {}",
                self.n_groups
            );
        }
        if self.kernel_size % 2 == 0 || self.kernel_size > 15 {
            candle_core::bail!(
                "unet.kernel_size = {} must be odd and at most 15",
                self.kernel_size
            );
        }
        if self.time_embed_dim < 2
            || self.time_embed_dim % 2 != 0
            || self.time_embed_dim > MAX_WIDTH
        {
            candle_core::bail!(
                "unet.time_embed_dim = {} must be even, in [2, {MAX_WIDTH}]",
                self.time_embed_dim
            );
        }
        Ok(())
    }
}

/// Conv1d → GroupNorm → Mish (keys `conv`, `norm`).
#[derive(Debug, Clone)]
struct ConvBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

/// A 1-D convolution with "same" padding `k/2` and stride 1 or 2 (keys `weight` (out, in, k),
/// `bias` (out); PyTorch's `Conv1d` initialisation).
#[derive(Debug, Clone)]
pub struct Conv1d {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
}

fn conv1d(c_in: usize, c_out: usize, k: usize, stride: usize, vb: VarBuilder) -> Result<Conv1d> {
    let weight = vb.get_with_hints(
        (c_out, c_in, k),
        "weight",
        candle_nn::init::DEFAULT_KAIMING_NORMAL,
    )?;
    let bound = 1.0 / ((c_in * k) as f64).sqrt();
    let bias = vb.get_with_hints(
        c_out,
        "bias",
        candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        },
    )?;
    Ok(Conv1d {
        weight,
        bias,
        stride,
    })
}

impl Conv1d {
    /// The layer of `weight` `(O, C, k)` (k odd), `bias` `(O)` and stride 1 or 2.
    pub fn new(weight: Tensor, bias: Tensor, stride: usize) -> Self {
        Self {
            weight,
            bias,
            stride,
        }
    }

    fn out_channels(&self) -> usize {
        self.weight.dims()[0]
    }
    /// x: (B, C_in, L) → (B, C_out, L) (stride 1) or (B, C_out, L/2) (stride 2, L even).
    ///
    /// As one batched matrix product `W (O, C·k) · cols (B, C·k, L')` over the `k` shifted views
    /// of the padded input (stride 2 keeps every other column before the product): the backward
    /// pass is two GEMMs and copies, where Candle's `conv2d` backward runs a direct convolution
    /// (see `benches/train_ops.rs`, `unet_conv`).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (c_out, c_w, k) = self.weight.dims3()?;
        let (b, c, l) = x.dims3()?;
        if c != c_w {
            candle_core::bail!("conv1d: input has {c} channels, kernel {c_w}");
        }
        if self.stride == 2 && l % 2 != 0 {
            candle_core::bail!("a stride-2 convolution needs an even length, not {l}");
        }
        let xp = x.pad_with_zeros(2, k / 2, k / 2)?;
        let taps = (0..k)
            .map(|j| xp.narrow(2, j, l))
            .collect::<Result<Vec<_>>>()?;
        let cols = Tensor::stack(&taps, 2)?.reshape((b, c * k, l))?;
        let cols = if self.stride == 2 {
            cols.reshape((b, c * k, l / 2, 2))?
                .narrow(3, 0, 1)?
                .squeeze(3)?
        } else {
            cols
        };
        self.weight
            .reshape((c_out, c * k))?
            .broadcast_matmul(&cols)?
            .broadcast_add(&self.bias.reshape((1, c_out, 1))?)
    }

    /// The same convolution by Candle's `conv2d` over the padded input as a height-1 image (the
    /// reference the tests and `benches/train_ops.rs` compare with).
    pub fn forward_reference(&self, x: &Tensor) -> Result<Tensor> {
        let k = self.weight.dim(2)?;
        let (b, _, l) = x.dims3()?;
        let xp = x.pad_with_zeros(2, k / 2, k / 2)?.unsqueeze(2)?;
        let y = xp
            .conv2d(&self.weight.unsqueeze(2)?, 0, 1, 1, 1)?
            .squeeze(2)?;
        let c = self.out_channels();
        let y = if self.stride == 2 {
            y.reshape((b, c, l / 2, 2))?.narrow(3, 0, 1)?.squeeze(3)?
        } else {
            y
        };
        y.broadcast_add(&self.bias.reshape((1, c, 1))?)
    }
}

fn conv_count(c: &Conv1d) -> usize {
    c.weight.elem_count() + c.bias.elem_count()
}

impl ConvBlock {
    fn new(c_in: usize, c_out: usize, k: usize, groups: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            conv: conv1d(c_in, c_out, k, 1, vb.pp("conv"))?,
            norm: group_norm(groups, c_out, 1e-5, vb.pp("norm"))?,
        })
    }
    fn param_count(&self) -> usize {
        conv_count(&self.conv) + 2 * self.norm_channels()
    }
    fn norm_channels(&self) -> usize {
        self.conv.out_channels()
    }
    /// x: (B, C_in, L) → (B, C_out, L)
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        mish(&self.norm.forward(&self.conv.forward(x)?)?)
    }
}

/// The conditional residual block: `block1(FiLM(block0(x), cond)) + residual(x)`, FiLM =
/// `scale·h + bias` from `Linear(Mish(cond))` (keys `block0`, `block1`, `cond`, `residual`).
#[derive(Debug, Clone)]
struct ResBlock {
    block0: ConvBlock,
    block1: ConvBlock,
    cond: Dense,
    residual: Option<Conv1d>,
    channels: usize,
}

impl ResBlock {
    fn new(
        c_in: usize,
        c_out: usize,
        cond_dim: usize,
        cfg: &UnetConfig,
        vb: VarBuilder,
    ) -> Result<Self> {
        let (k, g) = (cfg.kernel_size, cfg.n_groups);
        Ok(Self {
            block0: ConvBlock::new(c_in, c_out, k, g, vb.pp("block0"))?,
            block1: ConvBlock::new(c_out, c_out, k, g, vb.pp("block1"))?,
            cond: linear(cond_dim, 2 * c_out, vb.pp("cond"))?,
            residual: (c_in != c_out)
                .then(|| conv1d(c_in, c_out, 1, 1, vb.pp("residual")))
                .transpose()?,
            channels: c_out,
        })
    }
    fn param_count(&self) -> usize {
        self.block0.param_count()
            + self.block1.param_count()
            + self.cond.param_count()
            + self.residual.as_ref().map_or(0, conv_count)
    }
    /// x: (B, C_in, L), cond: (B, cond_dim) → (B, C_out, L)
    fn forward(&self, x: &Tensor, cond: &Tensor) -> Result<Tensor> {
        let h = self.block0.forward(x)?;
        let film = self.cond.forward(&mish(cond)?)?.unsqueeze(2)?; // (B, 2C, 1)
        let scale = film.narrow(1, 0, self.channels)?;
        let bias = film.narrow(1, self.channels, self.channels)?;
        let h = h.broadcast_mul(&scale)?.broadcast_add(&bias)?;
        let h = self.block1.forward(&h)?;
        let r = match &self.residual {
            Some(c) => c.forward(x)?,
            None => x.clone(),
        };
        h + r
    }
}

/// One stage: two residual blocks and an optional resampling convolution.
#[derive(Debug, Clone)]
struct Stage {
    blocks: [ResBlock; 2],
    resample: Option<Conv1d>,
}

/// The temporal U-Net ε/velocity predictor. Keys `time_mlp.{0,1}`, `down.{i}.{block0,block1,
/// resample}`, `mid.{0,1}`, `up.{i}.{…}`, `final_block`, `final_conv`.
#[derive(Debug, Clone)]
pub struct ConditionalUnet1d {
    time_mlp: [Dense; 2],
    down: Vec<Stage>,
    mid: [ResBlock; 2],
    up: Vec<Stage>,
    final_block: ConvBlock,
    final_conv: Conv1d,
    time_embed_dim: usize,
    input_dim: usize,
    global_cond_dim: usize,
}

impl ConditionalUnet1d {
    /// A U-Net over `input_dim` channels (2: displacements) with a `global_cond_dim`-wide global
    /// condition (pooled context width + 2 for x0).
    pub fn new(
        cfg: &UnetConfig,
        input_dim: usize,
        global_cond_dim: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        cfg.validate()?;
        let e = cfg.time_embed_dim;
        let cond_dim = e + global_cond_dim;
        let k = cfg.kernel_size;
        let dims: Vec<usize> = std::iter::once(input_dim)
            .chain(cfg.down_dims.iter().copied())
            .collect();
        let pairs: Vec<(usize, usize)> = dims.windows(2).map(|w| (w[0], w[1])).collect();
        let n = pairs.len();
        let mut down = Vec::new();
        for (i, &(c_in, c_out)) in pairs.iter().enumerate() {
            let vb = vb.pp(format!("down.{i}"));
            down.push(Stage {
                blocks: [
                    ResBlock::new(c_in, c_out, cond_dim, cfg, vb.pp("block0"))?,
                    ResBlock::new(c_out, c_out, cond_dim, cfg, vb.pp("block1"))?,
                ],
                resample: (i + 1 < n)
                    .then(|| conv1d(c_out, c_out, 3, 2, vb.pp("resample")))
                    .transpose()?,
            });
        }
        let mid_dim = *cfg.down_dims.last().unwrap_or(&input_dim);
        let mid = [
            ResBlock::new(mid_dim, mid_dim, cond_dim, cfg, vb.pp("mid.0"))?,
            ResBlock::new(mid_dim, mid_dim, cond_dim, cfg, vb.pp("mid.1"))?,
        ];
        let mut up = Vec::new();
        for (i, &(c_in, c_out)) in pairs.iter().skip(1).rev().enumerate() {
            let vb = vb.pp(format!("up.{i}"));
            up.push(Stage {
                blocks: [
                    ResBlock::new(2 * c_out, c_in, cond_dim, cfg, vb.pp("block0"))?,
                    ResBlock::new(c_in, c_in, cond_dim, cfg, vb.pp("block1"))?,
                ],
                resample: Some(conv1d(c_in, c_in, 3, 1, vb.pp("resample"))?),
            });
        }
        let start = cfg.down_dims[0];
        Ok(Self {
            time_mlp: [
                linear(e, 4 * e, vb.pp("time_mlp.0"))?,
                linear(4 * e, e, vb.pp("time_mlp.1"))?,
            ],
            down,
            mid,
            up,
            final_block: ConvBlock::new(start, start, k, cfg.n_groups, vb.pp("final_block"))?,
            final_conv: conv1d(start, input_dim, 1, 1, vb.pp("final_conv"))?,
            time_embed_dim: e,
            input_dim,
            global_cond_dim,
        })
    }

    /// Number of trainable scalars.
    pub fn param_count(&self) -> usize {
        let stage = |s: &Stage| {
            s.blocks.iter().map(ResBlock::param_count).sum::<usize>()
                + s.resample.as_ref().map_or(0, conv_count)
        };
        self.time_mlp.iter().map(Dense::param_count).sum::<usize>()
            + self.down.iter().map(stage).sum::<usize>()
            + self.mid.iter().map(ResBlock::param_count).sum::<usize>()
            + self.up.iter().map(stage).sum::<usize>()
            + self.final_block.param_count()
            + conv_count(&self.final_conv)
    }

    /// The length the input must be a multiple of (2 per downsampling).
    pub fn length_multiple(&self) -> usize {
        1 << self.down.len().saturating_sub(1)
    }

    /// x: (B, T, input_dim) noisy displacements, t: (B,) noise level (in training-level units),
    /// global: (B, global_cond_dim) → (B, T, input_dim). T must be a multiple of
    /// [`Self::length_multiple`].
    pub fn forward(&self, x: &Tensor, t: &Tensor, global: &Tensor) -> Result<Tensor> {
        let (_, len, c) = x.dims3()?;
        if c != self.input_dim || len % self.length_multiple() != 0 {
            candle_core::bail!(
                "U-Net input (_, {len}, {c}): expected {} channels and a length that is a multiple of {}",
                self.input_dim,
                self.length_multiple()
            );
        }
        if global.dim(1)? != self.global_cond_dim {
            candle_core::bail!(
                "global condition of width {}, expected {}",
                global.dim(1)?,
                self.global_cond_dim
            );
        }
        let temb = sinusoidal_embedding(t, self.time_embed_dim)?;
        let temb = self.time_mlp[1].forward(&mish(&self.time_mlp[0].forward(&temb)?)?)?;
        let cond = Tensor::cat(&[&temb, global], 1)?;
        let mut h = x.transpose(1, 2)?.contiguous()?; // (B, C, T)
        let mut skips = Vec::new();
        for s in &self.down {
            h = s.blocks[0].forward(&h, &cond)?;
            h = s.blocks[1].forward(&h, &cond)?;
            skips.push(h.clone());
            if let Some(r) = &s.resample {
                h = r.forward(&h)?;
            }
        }
        for b in &self.mid {
            h = b.forward(&h, &cond)?;
        }
        for s in &self.up {
            let skip = skips
                .pop()
                .ok_or_else(|| candle_core::Error::Msg("U-Net skip stack empty".into()))?;
            h = Tensor::cat(&[&h, &skip], 1)?;
            h = s.blocks[0].forward(&h, &cond)?;
            h = s.blocks[1].forward(&h, &cond)?;
            if let Some(r) = &s.resample {
                h = r.forward(&upsample2(&h)?)?;
            }
        }
        let out = self.final_conv.forward(&self.final_block.forward(&h)?)?;
        out.transpose(1, 2)?.contiguous()
    }
}

/// Nearest-neighbour 2× upsampling along the last axis: (B, C, L) → (B, C, 2L).
fn upsample2(x: &Tensor) -> Result<Tensor> {
    let (b, c, l) = x.dims3()?;
    x.unsqueeze(3)?
        .broadcast_as((b, c, l, 2))?
        .contiguous()?
        .reshape((b, c, 2 * l))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    /// The convolution's weight gradient against central finite differences, for both strides.
    #[test]
    fn convolution_gradients_match_finite_differences() -> Result<()> {
        use candle_core::Var;
        let dev = Device::Cpu;
        let x = Tensor::arange(0f64, 2.0 * 4.0 * 12.0, &dev)?
            .reshape((2, 4, 12))?
            .sin()?;
        for stride in [1usize, 2] {
            let w0 = Tensor::arange(0f64, 3.0 * 4.0 * 5.0, &dev)?
                .reshape((3, 4, 5))?
                .cos()?;
            let w = Var::from_tensor(&w0)?;
            let f = |w: &Tensor| -> Result<Tensor> {
                let c = Conv1d {
                    weight: w.clone(),
                    bias: Tensor::zeros(3, DType::F64, &dev)?,
                    stride,
                };
                (c.forward(&x)?.sqr()? * 0.5)?.sum_all()
            };
            let grads = f(w.as_tensor())?.backward()?;
            let g = grads
                .get(&w)
                .ok_or_else(|| candle_core::Error::Msg("no gradient".into()))?
                .flatten_all()?
                .to_vec1::<f64>()?;
            let base = w0.flatten_all()?.to_vec1::<f64>()?;
            for i in [0usize, 7, 23, 59] {
                let at = |d: f64| -> Result<f64> {
                    let mut v = base.clone();
                    v[i] += d;
                    f(&Tensor::from_vec(v, (3, 4, 5), &dev)?)?.to_scalar::<f64>()
                };
                let num = (at(1e-5)? - at(-1e-5)?) / 2e-5;
                assert!(
                    (num - g[i]).abs() < 1e-5 * num.abs().max(1.0),
                    "stride {stride}, {i}: {num} vs {}",
                    g[i]
                );
            }
        }
        Ok(())
    }

    /// The matrix-product convolution against Candle's `conv2d`: outputs and all three gradients.
    #[test]
    fn convolution_matches_candle_conv2d_with_its_gradients() -> Result<()> {
        use candle_core::Var;
        for (stride, k, l) in [(1usize, 5usize, 12usize), (2, 3, 16), (1, 1, 7), (2, 5, 4)] {
            let x = Var::from_tensor(&crate::testing::randn(31, 0.0, 1.0, (3, 4, l), DType::F64)?)?;
            let c = Conv1d {
                weight: Var::from_tensor(&crate::testing::randn(
                    32,
                    0.0,
                    0.5,
                    (6, 4, k),
                    DType::F64,
                )?)?
                .as_tensor()
                .clone(),
                bias: Var::from_tensor(&crate::testing::randn(33, 0.0, 0.5, 6, DType::F64)?)?
                    .as_tensor()
                    .clone(),
                stride,
            };
            let g = crate::testing::randn(34, 0.0, 1.0, (3, 6, l / stride), DType::F64)?;
            let run = |y: Tensor| -> Result<Vec<Vec<f64>>> {
                let grads = (y.clone() * &g)?.sum_all()?.backward()?;
                let mut out = vec![y.flatten_all()?.to_vec1::<f64>()?];
                for t in [x.as_tensor(), &c.weight, &c.bias] {
                    out.push(
                        grads
                            .get(t)
                            .ok_or_else(|| candle_core::Error::Msg("no gradient".into()))?
                            .flatten_all()?
                            .to_vec1::<f64>()?,
                    );
                }
                Ok(out)
            };
            let got = run(c.forward(x.as_tensor())?)?;
            let want = run(c.forward_reference(x.as_tensor())?)?;
            for (part, (a, b)) in got.iter().zip(&want).enumerate() {
                assert_eq!(a.len(), b.len());
                for (u, v) in a.iter().zip(b) {
                    assert!(
                        (u - v).abs() < 1e-9,
                        "stride {stride}, k {k}, part {part}: {u} vs {v}"
                    );
                }
            }
        }
        Ok(())
    }

    #[test]
    fn upsample_repeats_each_step() -> Result<()> {
        let x = Tensor::new(&[[[1f32, 2., 3.]]], &Device::Cpu)?;
        assert_eq!(
            upsample2(&x)?.to_vec3::<f32>()?,
            vec![vec![vec![1., 1., 2., 2., 3., 3.]]]
        );
        Ok(())
    }

    #[test]
    fn unet_keeps_the_shape_and_rejects_bad_lengths() -> Result<()> {
        let vb = VarBuilder::zeros(DType::F32, &Device::Cpu);
        let net = ConditionalUnet1d::new(&UnetConfig::tiny(), 2, 10, vb)?;
        assert_eq!(net.length_multiple(), 4);
        let x = Tensor::zeros((3, 100, 2), DType::F32, &Device::Cpu)?;
        let t = Tensor::new(&[0f32, 5., 99.], &Device::Cpu)?;
        let g = Tensor::zeros((3, 10), DType::F32, &Device::Cpu)?;
        assert_eq!(net.forward(&x, &t, &g)?.dims(), &[3, 100, 2]);
        let bad = Tensor::zeros((3, 98, 2), DType::F32, &Device::Cpu)?;
        assert!(net.forward(&bad, &t, &g).is_err());
        assert!(
            net.forward(&x, &t, &x.narrow(1, 0, 1)?.squeeze(1)?)
                .is_err()
        );
        Ok(())
    }
}
