//! The CoFL network in Candle: SigLIP 2 towers loading Hugging Face weights, the fusion stack, the
//! query decoder with magnitude and direction heads, the loss, training and checkpoints.

pub mod cofl;
pub mod device;
pub mod dp;
pub mod nn;
pub mod optim;
pub mod paper_trainer;
pub mod predictor;
pub mod siglip;
pub mod tiny_trainer;
pub mod tokenizer;

#[cfg(test)]
mod testing;
