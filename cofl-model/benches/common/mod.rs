//! What more than one bench builds: the shipped stage-2 field's sizes (`tools/study/hinted-more.toml`,
//! the recipe the shipped field descends from), spelt once.

use cofl_model::cofl::{Activation, CoflConfig, TinyEncoderConfig};

/// `[model]` of hinted-more.toml: the tiny preset at d = 128, FFN 512, ReLU, heads of 64, the
/// log-ratio speed term at 0.3.
pub fn field_config() -> CoflConfig {
    CoflConfig {
        hidden_size: 128,
        intermediate_size: 512,
        vision_hidden_size: 128,
        text_hidden_size: 128,
        magnitude_hidden_sizes: vec![64],
        direction_hidden_sizes: vec![64],
        hidden_act: Activation::Relu,
        head_act: Activation::Relu,
        magnitude_log_weight: 0.3,
        ..CoflConfig::tiny()
    }
}

/// `[encoders]` of hinted-more.toml (every other key at the tiny default: no residual blocks,
/// FiLM, pixel path, target mask, grounder or segmenter), with a vocabulary of `vocab` tokens
/// (`cofl train` sets it from the dataset: 123 for the shipped data).
pub fn field_encoders(vocab: usize) -> TinyEncoderConfig {
    TinyEncoderConfig {
        vocab_size: vocab,
        text_intermediate_size: 512,
        hidden_act: Activation::Relu,
        goal_head: true,
        ..TinyEncoderConfig::tiny()
    }
}
