//! Neural-network building blocks shared by the SigLIP towers ([`crate::siglip`]) and the CoFL
//! network ([`crate::cofl`]): the configured [`Activation`], seeded and frozen variable builders
//! (deterministic initialization, inference over detached weights), the layers (linear with a
//! fused epilogue, LayerNorm, multi-head attention, FFN, MLP) and the fused CPU inference kernels
//! they run on when nothing tracks gradients.

mod activation;
pub mod conv;
pub(crate) mod fused;
mod init;
pub(crate) mod layers;
pub mod rows;

pub use activation::Activation;
pub use init::{frozen_var_builder, seeded_var_builder};
