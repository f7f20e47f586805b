//! Input preparation as Hugging Face's `SiglipImageProcessor` and SigLIP tokenisation.

use std::path::{Path, PathBuf};

use candle_core::{Device, Result as CandleResult, Tensor};
use tokenizers::{Tokenizer, TruncationParams};

use super::error::{SiglipError, one_line};

/// `SiglipImageProcessor` defaults: `image_mean` and `image_std` per channel.
pub const IMAGE_MEAN: [f32; 3] = [0.5, 0.5, 0.5];
/// See [`IMAGE_MEAN`].
pub const IMAGE_STD: [f32; 3] = [0.5, 0.5, 0.5];

/// Fixed-point precision of Pillow's 8-bit resampling (`PRECISION_BITS`).
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Pillow's bicubic kernel (`a = -0.5`, support 2).
fn pil_bicubic(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// One axis of Pillow's `precompute_coeffs` + `normalize_coeffs_8bpc`: for each output index the
/// first input index and the fixed-point weights of the inputs it reads.
fn pil_coeffs(in_size: usize, out_size: usize) -> Vec<(usize, Vec<i64>)> {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    let ss = 1.0 / filterscale;
    (0..out_size)
        .map(|o| {
            let center = (o as f64 + 0.5) * scale;
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
            let weights: Vec<f64> = (xmin..xmax.max(xmin))
                .map(|x| pil_bicubic((x as f64 - center + 0.5) * ss))
                .collect();
            let total: f64 = weights.iter().sum();
            let one = f64::from(1u32 << PRECISION_BITS);
            let fixed = weights
                .iter()
                .map(|w| {
                    let w = if total != 0.0 { w / total } else { *w };
                    if w < 0.0 {
                        (-0.5 + w * one) as i64
                    } else {
                        (0.5 + w * one) as i64
                    }
                })
                .collect();
            (xmin, fixed)
        })
        .collect()
}

fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resamples interleaved 8-bit `channels`-channel rows along one axis: `get(i, c)` reads input
/// sample `i` of channel `c` on the current line.
fn pil_pass(
    line_count: usize,
    coeffs: &[(usize, Vec<i64>)],
    channels: usize,
    read: impl Fn(usize, usize, usize) -> u8,
    mut write: impl FnMut(usize, usize, usize, u8),
) {
    let half = 1i64 << (PRECISION_BITS - 1);
    for line in 0..line_count {
        for (o, (start, weights)) in coeffs.iter().enumerate() {
            for c in 0..channels {
                let mut acc = half;
                for (k, w) in weights.iter().enumerate() {
                    acc += i64::from(read(line, start + k, c)) * w;
                }
                write(line, o, c, clip8(acc));
            }
        }
    }
}

/// Resizes an RGB image to `width × height` exactly as Pillow's `Image.resize(…, BICUBIC)` does
/// (what `SiglipImageProcessor` uses): a horizontal then a vertical pass of the `a = -0.5`
/// cubic kernel, widened by the scale when shrinking, in 8-bit fixed point with an 8-bit
/// intermediate image.
pub fn resize_rgb(img: &image::RgbImage, width: u32, height: u32) -> image::RgbImage {
    let (w_in, h_in) = (img.width() as usize, img.height() as usize);
    let (w_out, h_out) = (width as usize, height as usize);
    if (w_in, h_in) == (w_out, h_out) || w_in == 0 || h_in == 0 {
        return if (w_in, h_in) == (w_out, h_out) {
            img.clone()
        } else {
            image::RgbImage::new(width, height)
        };
    }
    let src = img.as_raw();
    // Horizontal pass: [h_in, w_out, 3].
    let mut mid = vec![0u8; h_in * w_out * 3];
    if w_in == w_out {
        mid.copy_from_slice(src);
    } else {
        let coeffs = pil_coeffs(w_in, w_out);
        pil_pass(
            h_in,
            &coeffs,
            3,
            |y, x, c| src[(y * w_in + x) * 3 + c],
            |y, x, c, v| mid[(y * w_out + x) * 3 + c] = v,
        );
    }
    // Vertical pass: [h_out, w_out, 3]; lines are columns.
    let mut out = vec![0u8; h_out * w_out * 3];
    if h_in == h_out {
        out.copy_from_slice(&mid);
    } else {
        let coeffs = pil_coeffs(h_in, h_out);
        pil_pass(
            w_out,
            &coeffs,
            3,
            |x, y, c| mid[(y * w_out + x) * 3 + c],
            |x, y, c, v| out[(y * w_out + x) * 3 + c] = v,
        );
    }
    image::RgbImage::from_raw(width, height, out)
        .unwrap_or_else(|| image::RgbImage::new(width, height))
}

/// `SiglipImageProcessor`: resize to `size × size` (bicubic), rescale by 1/255, normalise with
/// mean 0.5 and std 0.5; returns `[1, 3, size, size]` f32 in `[-1, 1]`.
pub fn preprocess_image(
    img: &image::DynamicImage,
    size: usize,
    device: &Device,
) -> CandleResult<Tensor> {
    let side = u32::try_from(size).map_err(candle_core::Error::wrap)?;
    let rgb = resize_rgb(&img.to_rgb8(), side, side);
    let plane = size * size;
    let mut data = vec![0f32; 3 * plane];
    for (i, px) in rgb.pixels().enumerate() {
        for c in 0..3 {
            let v = f32::from(px.0[c]) / 255.0;
            data[c * plane + i] = (v - IMAGE_MEAN[c]) / IMAGE_STD[c];
        }
    }
    Tensor::from_vec(data, (1, 3, size, size), device)
}

/// Reads an image file and applies [`preprocess_image`].
pub fn load_image(path: &Path, size: usize, device: &Device) -> Result<Tensor, SiglipError> {
    let img = image::open(path).map_err(|e| SiglipError::Image {
        path: path.to_path_buf(),
        message: one_line(e),
    })?;
    preprocess_image(&img, size, device).map_err(|e| SiglipError::compute(path, e))
}

/// A `tokenizer.json` tokenizer that pads or truncates every text to the model's
/// `max_position_embeddings`, as the SigLIP 2 processor (`padding="max_length"`) does.
#[derive(Debug, Clone)]
pub struct SiglipTokenizer {
    tokenizer: Tokenizer,
    max_len: usize,
    pad_id: u32,
    path: PathBuf,
}

impl SiglipTokenizer {
    /// Loads `tokenizer.json`; texts become exactly `max_len` ids, padded on the right with
    /// `pad_id`.
    pub fn from_file(path: &Path, max_len: usize, pad_id: u32) -> Result<Self, SiglipError> {
        let err = |message: String| SiglipError::Tokenizer {
            path: path.to_path_buf(),
            message,
        };
        let mut tokenizer = Tokenizer::from_file(path).map_err(|e| err(one_line(e)))?;
        tokenizer.with_padding(None);
        tokenizer
            .with_truncation(Some(TruncationParams {
                max_length: max_len,
                ..Default::default()
            }))
            .map_err(|e| err(one_line(e)))?;
        Ok(Self {
            tokenizer,
            max_len,
            pad_id,
            path: path.to_path_buf(),
        })
    }

    /// The fixed sequence length.
    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// The padding id.
    pub fn pad_id(&self) -> u32 {
        self.pad_id
    }

    /// The underlying `tokenizers` tokenizer.
    pub fn inner(&self) -> &Tokenizer {
        &self.tokenizer
    }

    /// Token ids of `text` (with the tokenizer's special tokens), exactly `max_len` long.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>, SiglipError> {
        let encoding = self
            .tokenizer
            .encode(text, true)
            .map_err(|e| SiglipError::Tokenizer {
                path: self.path.clone(),
                message: one_line(e),
            })?;
        let mut ids = encoding.get_ids().to_vec();
        ids.truncate(self.max_len);
        ids.resize(self.max_len, self.pad_id);
        Ok(ids)
    }

    /// Token ids of several texts as a `[n, max_len]` u32 tensor.
    pub fn encode_batch(&self, texts: &[&str], device: &Device) -> Result<Tensor, SiglipError> {
        let mut all = Vec::with_capacity(texts.len() * self.max_len);
        for text in texts {
            all.extend(self.encode(text)?);
        }
        Tensor::from_vec(all, (texts.len(), self.max_len), device)
            .map_err(|e| SiglipError::compute(&self.path, e))
    }
}
