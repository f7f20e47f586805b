//! The VLM baselines' client: a blocking client of any OpenAI-compatible chat-completions
//! endpoint with image input (a hosted API, or a local vLLM, llama.cpp or Ollama server), and
//! the prompts, decoding settings and reply parsing of the paper's appendix "Details of Baseline
//! Implementations" (Pure VLM and VLM+Planner).
//!
//! One file per job: [`config`] (endpoint, model and key from flags or the environment; the key
//! is never printed), [`client`] (the HTTP exchange: retries of HTTP 429/5xx, one-line errors),
//! [`prompts`] (the two system prompts, the user text, the start dot, the JSON-only reminder),
//! [`parse`] (the JSON object inside a reply, the two schemas, the waypoint normalization),
//! [`replay`] (`--vlm-log DIR` writes every request and raw reply; `--vlm-replay DIR` answers
//! from them offline), [`ask`] (one question with up to two retries on malformed output) and
//! [`stub`] (a loopback chat-completions server answering from the ground truth, for offline tests).

pub mod ask;
pub mod client;
pub mod config;
pub mod parse;
pub mod prompts;
pub mod replay;
pub mod stub;

pub use ask::{Asked, FailedEpisode, ReplyCounts, ask};
pub use client::{ChatRequest, Exchange, VlmClient};
pub use config::{ApiKey, ENV_API_KEY, ENV_BASE_URL, ENV_MODEL, VlmConfig, VlmOptions};
