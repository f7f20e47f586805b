//! The non-linearity of the feed-forward blocks and MLPs, as configured (serde names `relu`,
//! `gelu`, `gelu_erf`), and its application after a linear layer.

use candle_core::{Module, Result, Tensor};
use serde::{Deserialize, Serialize};

use super::fused::{Act, Epilogue};
use super::layers::Dense;

/// Non-linearity of the feed-forward blocks and the head MLPs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `max(x, 0)` (the PyTorch transformer default).
    Relu,
    /// GELU, tanh approximation.
    Gelu,
    /// GELU, exact (erf).
    GeluErf,
}

impl Activation {
    /// `act(x)`, element-wise.
    pub(crate) fn apply(self, x: &Tensor) -> Result<Tensor> {
        match self {
            Activation::Relu => x.relu(),
            Activation::Gelu => x.gelu(),
            Activation::GeluErf => x.gelu_erf(),
        }
    }

    /// `act(layer(x))`, with ReLU fused into the layer.
    pub(crate) fn linear(self, layer: &Dense, x: &Tensor) -> Result<Tensor> {
        match self {
            Activation::Relu => layer.forward_with(
                x,
                Epilogue {
                    act: Act::Relu,
                    ..Epilogue::NONE
                },
            ),
            _ => self.apply(&layer.forward(x)?),
        }
    }
}
