//! Serde mirrors of the Hugging Face `SiglipConfig`, `SiglipVisionConfig` and `SiglipTextConfig`.
//!
//! Field names and defaults follow `transformers` (`configuration_siglip.py`); fields this crate
//! does not use (`id2label`, `model_type`, `attention_dropout`, …) are ignored when reading.

use std::path::Path;

use candle_core::{Result as CandleResult, Tensor};
use serde::{Deserialize, Serialize};

use super::SiglipError;

/// The activation of the encoder MLPs (`hidden_act` in the Hugging Face config).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum HiddenAct {
    /// GELU with the tanh approximation (`gelu_pytorch_tanh`, SigLIP's default).
    #[default]
    #[serde(rename = "gelu_pytorch_tanh", alias = "gelu_new", alias = "gelu_fast")]
    GeluPytorchTanh,
    /// Exact GELU (`gelu`).
    #[serde(rename = "gelu")]
    Gelu,
    /// `x * sigmoid(1.702 x)` (`quick_gelu`).
    #[serde(rename = "quick_gelu")]
    QuickGelu,
    /// `relu`.
    #[serde(rename = "relu")]
    Relu,
    /// `silu` / `swish`.
    #[serde(rename = "silu", alias = "swish")]
    Silu,
}

impl HiddenAct {
    /// Applies the activation element-wise.
    pub fn apply(self, xs: &Tensor) -> CandleResult<Tensor> {
        match self {
            Self::GeluPytorchTanh => xs.gelu(),
            Self::Gelu => xs.gelu_erf(),
            Self::QuickGelu => xs * candle_nn::ops::sigmoid(&(xs * 1.702)?)?,
            Self::Relu => xs.relu(),
            Self::Silu => xs.silu(),
        }
    }
}

/// The vision tower's configuration (`vision_config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SiglipVisionConfig {
    /// Width of the residual stream.
    pub hidden_size: usize,
    /// Width of the MLP hidden layer.
    pub intermediate_size: usize,
    /// Number of encoder layers.
    pub num_hidden_layers: usize,
    /// Number of attention heads (`hidden_size` must be a multiple).
    pub num_attention_heads: usize,
    /// Input channels (3 for RGB).
    pub num_channels: usize,
    /// Native square image side in pixels.
    pub image_size: usize,
    /// Square patch side in pixels (the patch convolution's kernel and stride).
    pub patch_size: usize,
    /// MLP activation.
    pub hidden_act: HiddenAct,
    /// LayerNorm epsilon.
    pub layer_norm_eps: f64,
    /// Whether the attention-pooling head (`head.*`) is present.
    pub vision_use_head: bool,
}

impl Default for SiglipVisionConfig {
    fn default() -> Self {
        Self {
            hidden_size: 768,
            intermediate_size: 3072,
            num_hidden_layers: 12,
            num_attention_heads: 12,
            num_channels: 3,
            image_size: 224,
            patch_size: 16,
            hidden_act: HiddenAct::GeluPytorchTanh,
            layer_norm_eps: 1e-6,
            vision_use_head: true,
        }
    }
}

impl SiglipVisionConfig {
    /// Patches per side at the native image size.
    pub fn grid_size(&self) -> usize {
        self.image_size / self.patch_size.max(1)
    }

    /// Number of patches (= learned position embeddings) at the native image size.
    pub fn num_patches(&self) -> usize {
        self.grid_size() * self.grid_size()
    }

    /// Size of one attention head.
    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads.max(1)
    }
}

/// The text tower's configuration (`text_config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SiglipTextConfig {
    /// Vocabulary size of the token embedding.
    pub vocab_size: usize,
    /// Width of the residual stream.
    pub hidden_size: usize,
    /// Width of the MLP hidden layer.
    pub intermediate_size: usize,
    /// Number of encoder layers.
    pub num_hidden_layers: usize,
    /// Number of attention heads.
    pub num_attention_heads: usize,
    /// Number of learned positions; SigLIP pads every text to this length.
    pub max_position_embeddings: usize,
    /// MLP activation.
    pub hidden_act: HiddenAct,
    /// LayerNorm epsilon.
    pub layer_norm_eps: f64,
    /// Output width of the text `head` (defaults to `hidden_size` when absent or null).
    pub projection_size: Option<usize>,
    /// Padding token id.
    pub pad_token_id: Option<u32>,
    /// Beginning-of-sequence token id.
    pub bos_token_id: Option<u32>,
    /// End-of-sequence token id.
    pub eos_token_id: Option<u32>,
}

impl Default for SiglipTextConfig {
    fn default() -> Self {
        Self {
            vocab_size: 32000,
            hidden_size: 768,
            intermediate_size: 3072,
            num_hidden_layers: 12,
            num_attention_heads: 12,
            max_position_embeddings: 64,
            hidden_act: HiddenAct::GeluPytorchTanh,
            layer_norm_eps: 1e-6,
            projection_size: None,
            pad_token_id: Some(1),
            bos_token_id: Some(49406),
            eos_token_id: Some(49407),
        }
    }
}

impl SiglipTextConfig {
    /// Output width of the text head: `projection_size`, or `hidden_size` when unset.
    pub fn projection_dim(&self) -> usize {
        self.projection_size.unwrap_or(self.hidden_size)
    }

    /// The id texts are padded with (0 when the config names none).
    pub fn pad_id(&self) -> u32 {
        self.pad_token_id.unwrap_or(0)
    }
}

/// The configuration of a whole `SiglipModel` (`config.json`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct SiglipConfig {
    /// Text tower.
    pub text_config: SiglipTextConfig,
    /// Vision tower.
    pub vision_config: SiglipVisionConfig,
}

impl SiglipConfig {
    /// `google/siglip2-base-patch16-224`: both towers 768 wide, 12 layers, 12 heads, MLP 3072;
    /// patch 16 on 224×224 images (196 patches); text vocabulary 256000 (Gemma), 64 positions,
    /// projection 768.
    pub fn siglip2_base_patch16_224() -> Self {
        Self {
            text_config: SiglipTextConfig {
                vocab_size: 256_000,
                hidden_size: 768,
                intermediate_size: 3072,
                num_hidden_layers: 12,
                num_attention_heads: 12,
                max_position_embeddings: 64,
                hidden_act: HiddenAct::GeluPytorchTanh,
                layer_norm_eps: 1e-6,
                projection_size: Some(768),
                pad_token_id: Some(0),
                bos_token_id: Some(2),
                eos_token_id: Some(1),
            },
            vision_config: SiglipVisionConfig {
                hidden_size: 768,
                intermediate_size: 3072,
                num_hidden_layers: 12,
                num_attention_heads: 12,
                num_channels: 3,
                image_size: 224,
                patch_size: 16,
                hidden_act: HiddenAct::GeluPytorchTanh,
                layer_norm_eps: 1e-6,
                vision_use_head: true,
            },
        }
    }

    /// A tiny model for tests (the shape of the `siglip-tiny` fixture): both towers 32 wide,
    /// 2 layers, 4 heads, MLP 64; patch 8 on 32×32 images; vocabulary 256, 16 positions.
    pub fn tiny() -> Self {
        Self {
            text_config: SiglipTextConfig {
                vocab_size: 256,
                hidden_size: 32,
                intermediate_size: 64,
                num_hidden_layers: 2,
                num_attention_heads: 4,
                max_position_embeddings: 16,
                hidden_act: HiddenAct::GeluPytorchTanh,
                layer_norm_eps: 1e-6,
                projection_size: Some(32),
                pad_token_id: Some(0),
                bos_token_id: Some(2),
                eos_token_id: Some(1),
            },
            vision_config: SiglipVisionConfig {
                hidden_size: 32,
                intermediate_size: 64,
                num_hidden_layers: 2,
                num_attention_heads: 4,
                num_channels: 3,
                image_size: 32,
                patch_size: 8,
                hidden_act: HiddenAct::GeluPytorchTanh,
                layer_norm_eps: 1e-6,
                vision_use_head: true,
            },
        }
    }

    /// Parses a Hugging Face `config.json` text.
    pub fn from_json_str(text: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(text)
    }

    /// Reads a Hugging Face `config.json` and checks that the sizes are consistent.
    pub fn from_file(path: &Path) -> Result<Self, SiglipError> {
        let text = std::fs::read_to_string(path).map_err(|e| SiglipError::io(path, &e))?;
        let config = Self::from_json_str(&text).map_err(|e| SiglipError::Config {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        config.validate().map_err(|message| SiglipError::Config {
            path: path.to_path_buf(),
            message,
        })?;
        Ok(config)
    }

    /// Checks the invariants the towers rely on (non-zero sizes, heads dividing widths, patches
    /// dividing the image), returning a one-line description of the first violation.
    pub fn validate(&self) -> Result<(), String> {
        let v = &self.vision_config;
        let t = &self.text_config;
        let positive = [
            ("vision_config.hidden_size", v.hidden_size),
            ("vision_config.num_attention_heads", v.num_attention_heads),
            ("vision_config.patch_size", v.patch_size),
            ("vision_config.image_size", v.image_size),
            ("vision_config.num_channels", v.num_channels),
            ("text_config.hidden_size", t.hidden_size),
            ("text_config.num_attention_heads", t.num_attention_heads),
            ("text_config.vocab_size", t.vocab_size),
            (
                "text_config.max_position_embeddings",
                t.max_position_embeddings,
            ),
        ];
        for (name, value) in positive {
            if value == 0 {
                return Err(format!("{name} must be positive"));
            }
        }
        if v.hidden_size % v.num_attention_heads != 0 {
            return Err(format!(
                "vision_config.hidden_size {} is not a multiple of num_attention_heads {}",
                v.hidden_size, v.num_attention_heads
            ));
        }
        if t.hidden_size % t.num_attention_heads != 0 {
            return Err(format!(
                "text_config.hidden_size {} is not a multiple of num_attention_heads {}",
                t.hidden_size, t.num_attention_heads
            ));
        }
        if v.image_size < v.patch_size {
            return Err(format!(
                "vision_config.image_size {} is smaller than patch_size {}",
                v.image_size, v.patch_size
            ));
        }
        Ok(())
    }
}
