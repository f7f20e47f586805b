//! The tiny preset's image encoder: a strided CNN that turns an image into `grid_size²` context
//! tokens (in a probe, a small CNN with 64 tokens learned more per CPU-second than a small ViT),
//! with optional residual blocks, FiLM by the instruction and BatchNorm after every activated
//! convolution, and the convolution and pooling helpers the other tiny paths share.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{DType, Device, Module, Result, Tensor};
use candle_nn::{BatchNorm, BatchNormConfig, Init, ModuleT, VarBuilder, batch_norm};

use super::Activation;
use super::pixel::Film;
use super::tiny::TinyEncoderConfig;
use crate::nn::conv::Conv;
use crate::nn::layers::LayerNorm;

/// The BatchNorm layers' settings (PyTorch's defaults: ε = 1e-5, momentum 0.1, affine).
const BN_CONFIG: BatchNormConfig = BatchNormConfig {
    eps: 1e-5,
    remove_mean: true,
    affine: true,
    momentum: 0.1,
};

pub(super) fn conv(
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
    padding: usize,
    vb: VarBuilder,
) -> Result<Conv> {
    conv_scaled(c_in, c_out, k, stride, padding, 1.0, vb)
}

/// The initial scale of the residual blocks' weights against a plain convolution's.
const BLOCK_INIT_SCALE: f64 = 0.1;

/// [`conv`] with its initial weights and bias scaled by `scale`.
fn conv_scaled(
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
    padding: usize,
    scale: f64,
    vb: VarBuilder,
) -> Result<Conv> {
    let bound = scale / ((c_in * k * k) as f64).sqrt();
    let init = Init::Uniform {
        lo: -bound,
        up: bound,
    };
    let w = vb.get_with_hints((c_out, c_in, k, k), "weight", init)?;
    let b = vb.get_with_hints(c_out, "bias", init)?;
    Ok(Conv::new(w, Some(b), stride, padding))
}

/// (n_out, n_in) averaging matrix of adaptive average pooling (PyTorch's windows
/// `[⌊i·n_in/n_out⌋, ⌈(i+1)·n_in/n_out⌉)`).
fn adaptive_pool_matrix(n_in: usize, n_out: usize, dtype: DType, dev: &Device) -> Result<Tensor> {
    let mut m = vec![0f64; n_out * n_in];
    for i in 0..n_out {
        let lo = i * n_in / n_out;
        let hi = ((i + 1) * n_in).div_ceil(n_out).max(lo + 1);
        for j in lo..hi {
            m[i * n_in + j] = 1.0 / (hi - lo) as f64;
        }
    }
    Tensor::from_vec(m, (n_out, n_in), dev)?.to_dtype(dtype)
}

/// A small strided CNN image encoder producing `grid_size²` tokens (not a ViT). Keys
/// `convs.{i}`, `blocks.{i}.{j}`, `bn.{i}` (with `batch_norm`), `pos_embed` (grid², D_v), `norm`.
#[derive(Debug, Clone)]
pub struct TinyCnnEncoder {
    convs: Vec<Conv>,
    blocks: Vec<Vec<Conv>>,
    films: Vec<Film>,
    /// BatchNorm after every activated convolution (`cfg.batch_norm`; empty when off).
    norms: Vec<BatchNorm>,
    /// Whether [`Self::norms`] normalise by the batch's statistics (and update their running
    /// ones) instead of the running ones; shared by the clones of an encoder.
    batch_stats: Arc<AtomicBool>,
    pos_embed: Tensor,
    norm: LayerNorm,
    grid_size: usize,
    act: Activation,
}

impl TinyCnnEncoder {
    /// Builds the encoder with `out_dim`-wide tokens (FiLM from `text_dim`-wide pooled text when
    /// `cfg.film`; keys `film.{i}` outside the encoder's prefix, in `film_vb`).
    pub fn new(
        cfg: &TinyEncoderConfig,
        out_dim: usize,
        text_dim: usize,
        vb: VarBuilder,
        film_vb: VarBuilder,
    ) -> Result<Self> {
        if cfg.cnn_channels.is_empty() || cfg.grid_size == 0 || out_dim == 0 {
            candle_core::bail!("TinyEncoderConfig needs cnn_channels, a grid size and a width");
        }
        let mut convs = Vec::new();
        let mut blocks = Vec::new();
        let mut c_in = 3;
        for (i, &c) in cfg
            .cnn_channels
            .iter()
            .chain(std::iter::once(&out_dim))
            .enumerate()
        {
            let vbi = vb.pp(format!("convs.{i}"));
            convs.push(if i == 0 {
                conv(c_in, c, 4, 4, 0, vbi)?
            } else {
                conv(c_in, c, 3, 2, 1, vbi)?
            });
            blocks.push(
                (0..cfg.cnn_blocks)
                    .map(|j| {
                        conv_scaled(
                            c,
                            c,
                            3,
                            1,
                            1,
                            BLOCK_INIT_SCALE,
                            vb.pp(format!("blocks.{i}.{j}")),
                        )
                    })
                    .collect::<Result<Vec<_>>>()?,
            );
            c_in = c;
        }
        let films = if cfg.film {
            cfg.cnn_channels
                .iter()
                .enumerate()
                .map(|(i, &c)| Film::new(text_dim, c, film_vb.pp(format!("film.{i}"))))
                .collect::<Result<Vec<_>>>()?
        } else {
            Vec::new()
        };
        let norms = if cfg.batch_norm {
            cfg.cnn_channels
                .iter()
                .enumerate()
                .map(|(i, &c)| batch_norm(c, BN_CONFIG, vb.pp(format!("bn.{i}"))))
                .collect::<Result<Vec<_>>>()?
        } else {
            Vec::new()
        };
        let tokens = cfg.grid_size * cfg.grid_size;
        let pos_embed = vb.get_with_hints(
            (tokens, out_dim),
            "pos_embed",
            Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        )?;
        Ok(Self {
            convs,
            blocks,
            films,
            norms,
            batch_stats: Arc::new(AtomicBool::new(false)),
            pos_embed,
            norm: LayerNorm::new(out_dim, cfg.layer_norm_eps, vb.pp("norm"))?,
            grid_size: cfg.grid_size,
            act: cfg.hidden_act,
        })
    }

    /// Number of trainable scalars.
    pub fn param_count(&self) -> usize {
        self.convs
            .iter()
            .chain(self.blocks.iter().flatten())
            .map(|c| c.weight().elem_count() + c.bias().map_or(0, Tensor::elem_count))
            .sum::<usize>()
            + self.films.iter().map(Film::param_count).sum::<usize>()
            + self
                .norms
                .iter()
                .map(|n| {
                    n.weight_and_bias()
                        .map_or(0, |(w, b)| w.elem_count() + b.elem_count())
                })
                .sum::<usize>()
            + self.pos_embed.elem_count()
            + self.norm.param_count()
    }

    /// With `on`, the BatchNorm layers (if any) normalise by the statistics of the batch they
    /// see and fold them into their running statistics (training); off (the default, inference and
    /// validation), by the running statistics, so a trajectory does not depend on its batch.
    pub fn set_batch_stats(&self, on: bool) {
        self.batch_stats.store(on, Ordering::Relaxed);
    }

    /// Whether the encoder has BatchNorm layers.
    pub fn has_batch_norm(&self) -> bool {
        !self.norms.is_empty()
    }

    /// images: (B, 3, H, W), H and W at least 4·2^len(cnn_channels) → tokens (B, grid², D_v),
    /// row-major over the grid (token `i·grid + j` covers row band i, column band j).
    pub fn forward(&self, images: &Tensor) -> Result<Tensor> {
        Ok(self.forward_stages(images, None)?.0)
    }

    /// [`Self::forward`] with FiLM by `text` (pooled instruction, (B, D_t); needed when the
    /// encoder has FiLM layers), also returning the stem's stride-4 features (B, C0, S/4, S/4).
    pub fn forward_stages(
        &self,
        images: &Tensor,
        text: Option<&Tensor>,
    ) -> Result<(Tensor, Tensor)> {
        if !self.films.is_empty() && text.is_none() {
            candle_core::bail!("this image encoder has FiLM layers and needs the pooled text");
        }
        let mut x = images.clone();
        let mut stem = None;
        for (i, c) in self.convs.iter().enumerate() {
            x = c.forward(&x)?;
            if let Some(n) = self.norms.get(i) {
                x = n.forward_t(&x, self.batch_stats.load(Ordering::Relaxed))?;
            }
            if i + 1 < self.convs.len() {
                x = self.act.apply(&x)?;
            }
            for b in &self.blocks[i] {
                x = (&x + self.act.apply(&b.forward(&x)?)?)?;
            }
            if let (Some(f), Some(t)) = (self.films.get(i), text) {
                x = f.forward(&x, t)?;
            }
            if i == 0 {
                stem = Some(x.clone());
            }
        }
        let stem = stem.unwrap_or_else(|| x.clone());
        let (b, c, h, w) = x.dims4()?;
        let g = self.grid_size;
        if h != g || w != g {
            let pw = adaptive_pool_matrix(w, g, x.dtype(), x.device())?.t()?; // (W, g)
            let ph = adaptive_pool_matrix(h, g, x.dtype(), x.device())?.t()?; // (H, g)
            let x1 = x
                .reshape((b * c * h, w))?
                .matmul(&pw)?
                .reshape((b, c, h, g))?;
            let x2 = x1
                .transpose(2, 3)?
                .contiguous()?
                .reshape((b * c * g, h))?
                .matmul(&ph)?
                .reshape((b, c, g, g))?; // (B, C, w_out, h_out)
            x = x2.transpose(2, 3)?;
        }
        let tokens = x.flatten_from(2)?.transpose(1, 2)?.contiguous()?; // (B, g², C)
        Ok((
            self.norm.forward(&tokens.broadcast_add(&self.pos_embed)?)?,
            stem,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::D;
    use candle_nn::VarMap;

    #[test]
    fn pool_matrix_rows_sum_to_one() -> Result<()> {
        for (n_in, n_out) in [(14, 8), (8, 8), (4, 8), (28, 8)] {
            let m = adaptive_pool_matrix(n_in, n_out, DType::F64, &Device::Cpu)?;
            let sums = m.sum(D::Minus1)?.to_vec1::<f64>()?;
            assert!(
                sums.iter().all(|s| (s - 1.0).abs() < 1e-12),
                "{n_in}->{n_out}"
            );
        }
        Ok(())
    }

    #[test]
    fn batch_norm_trains_on_batch_statistics_and_infers_on_running_ones() -> Result<()> {
        let cfg = TinyEncoderConfig {
            batch_norm: true,
            ..TinyEncoderConfig::tiny()
        };
        let vm = VarMap::new();
        let vb = crate::testing::var_builder(&vm, 3, DType::F32);
        let enc = TinyCnnEncoder::new(&cfg, 32, 16, vb.pp("image_encoder"), vb.clone())?;
        let plain = TinyCnnEncoder::new(
            &TinyEncoderConfig::tiny(),
            32,
            16,
            vb.pp("image_encoder"),
            vb.clone(),
        )?;
        assert!(enc.has_batch_norm() && !plain.has_batch_norm());
        // Affine weight and bias per channel of the two activated stages are trainable; the
        // running statistics are not counted.
        assert_eq!(
            enc.param_count(),
            plain.param_count() + 2 * cfg.cnn_channels.iter().sum::<usize>()
        );
        let data = vm.data().lock().expect("var map");
        for i in 0..cfg.cnn_channels.len() {
            for k in ["weight", "bias", "running_mean", "running_var"] {
                assert!(
                    data.contains_key(&format!("image_encoder.bn.{i}.{k}")),
                    "bn.{i}.{k}"
                );
            }
        }
        drop(data);
        let images = crate::testing::randn(115, 0.0, 1.0, (4, 3, 64, 64), DType::F32)?;
        let first = images.narrow(0, 0, 1)?;
        let mean0 = |e: &TinyCnnEncoder| -> Result<f32> {
            e.norms[0]
                .running_mean()
                .abs()?
                .sum_all()?
                .to_scalar::<f32>()
        };
        // Fresh running statistics (mean 0, variance 1): inference is the plain encoder's up to
        // the ε of the normalisation, and a sample's tokens do not depend on its batch.
        let alone = enc.forward(&first)?;
        let batched = enc.forward(&images)?.narrow(0, 0, 1)?;
        let d = (&alone - &batched)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(d < 1e-5, "inference depends on the batch: {d}");
        let d = (&alone - plain.forward(&first)?)?
            .abs()?
            .max_all()?
            .to_scalar::<f32>()?;
        assert!(d < 1e-3, "fresh BatchNorm is not the identity: {d}");
        assert_eq!(mean0(&enc)?, 0.0, "inference moved the running statistics");
        // Training: the batch's statistics, so the same sample's tokens change with its batch, and
        // the running mean moves towards the batch mean.
        enc.set_batch_stats(true);
        let batched = enc.forward(&images)?.narrow(0, 0, 1)?;
        let other = Tensor::cat(&[&first, &images.narrow(0, 1, 1)?.affine(3.0, 1.0)?], 0)?;
        let paired = enc.forward(&other)?.narrow(0, 0, 1)?;
        let d = (&batched - &paired)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(d > 1e-4, "training ignores the batch's statistics: {d}");
        let moved = mean0(&enc)?;
        assert!(moved > 0.0, "the running mean did not move");
        enc.set_batch_stats(false);
        enc.forward(&images)?;
        assert_eq!(
            mean0(&enc)?,
            moved,
            "inference moved the running statistics"
        );
        Ok(())
    }
}
