//! The SigLIP text tower (`text_model.*`): token and position embeddings, encoder,
//! `final_layer_norm`, and the `head` projection of the last token.

use candle_core::{DType, Device, Module, Result, Tensor};
use candle_nn::{Embedding, LayerNorm, Linear, VarBuilder};

use super::config::SiglipTextConfig;
use super::encoder::{EncoderShape, SiglipEncoder};

/// What the text tower returns.
#[derive(Debug, Clone)]
pub struct SiglipTextOutput {
    /// `[b, seq, hidden]` after `final_layer_norm`.
    pub last_hidden_state: Tensor,
    /// `[b, projection]`: the last token's hidden state through `head`.
    pub pooler_output: Tensor,
}

/// `text_model`: the SigLIP text transformer.
#[derive(Debug, Clone)]
pub struct SiglipTextModel {
    token_embedding: Embedding,
    position_embedding: Tensor,
    encoder: SiglipEncoder,
    final_layer_norm: LayerNorm,
    head: Linear,
    config: SiglipTextConfig,
}

impl SiglipTextModel {
    /// Loads the tower under `vb` (pass `vb.pp("text_model")` for a full `SiglipModel`).
    pub fn new(cfg: &SiglipTextConfig, vb: VarBuilder) -> Result<Self> {
        let shape = EncoderShape {
            hidden_size: cfg.hidden_size,
            intermediate_size: cfg.intermediate_size,
            num_layers: cfg.num_hidden_layers,
            num_heads: cfg.num_attention_heads,
            act: cfg.hidden_act,
            eps: cfg.layer_norm_eps,
        };
        let emb = vb.pp("embeddings");
        Ok(Self {
            token_embedding: candle_nn::embedding(
                cfg.vocab_size,
                cfg.hidden_size,
                emb.pp("token_embedding"),
            )?,
            position_embedding: emb
                .pp("position_embedding")
                .get((cfg.max_position_embeddings, cfg.hidden_size), "weight")?,
            encoder: SiglipEncoder::new(&shape, vb.pp("encoder"))?,
            final_layer_norm: candle_nn::layer_norm(
                cfg.hidden_size,
                cfg.layer_norm_eps,
                vb.pp("final_layer_norm"),
            )?,
            head: candle_nn::linear(cfg.hidden_size, cfg.projection_dim(), vb.pp("head"))?,
            config: cfg.clone(),
        })
    }

    /// The configuration the tower was built from.
    pub fn config(&self) -> &SiglipTextConfig {
        &self.config
    }

    /// The device holding the weights.
    pub fn device(&self) -> &Device {
        self.position_embedding.device()
    }

    /// Runs the tower on token ids `[b, seq]` (any integer dtype; `seq` at most
    /// `max_position_embeddings`). No attention mask: SigLIP pads to the full length and
    /// attends to padding, pooling the last position.
    pub fn forward(&self, input_ids: &Tensor) -> Result<SiglipTextOutput> {
        let (_, seq) = input_ids.dims2()?;
        let max = self.config.max_position_embeddings;
        if seq == 0 || seq > max {
            candle_core::bail!("text of {seq} tokens; the model takes 1 to {max}");
        }
        let ids = input_ids.to_dtype(DType::U32)?;
        let tokens = self.token_embedding.forward(&ids)?;
        let pos = self.position_embedding.narrow(0, 0, seq)?;
        let xs = tokens.broadcast_add(&pos.unsqueeze(0)?)?;
        let xs = self.encoder.forward(&xs)?;
        let last_hidden_state = self.final_layer_norm.forward(&xs)?;
        let last = last_hidden_state.narrow(1, seq - 1, 1)?.squeeze(1)?;
        let pooler_output = self.head.forward(&last)?;
        Ok(SiglipTextOutput {
            last_hidden_state,
            pooler_output,
        })
    }
}
