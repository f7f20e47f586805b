//! The `--vlm-*` flags of `cofl eval` (the `vlm` and `vlm-planner` methods).

use std::path::PathBuf;

use clap::Args;

use cofl::vlm::{ApiKey, VlmOptions};

/// An API key from the command line (its value is never echoed in an error).
fn parse_key(s: &str) -> Result<ApiKey, String> {
    ApiKey::new(s).ok_or_else(|| "empty key".to_string())
}

#[derive(Debug, Args)]
pub(crate) struct VlmArgs {
    /// OpenAI-compatible endpoint of the vlm methods, e.g. http://127.0.0.1:8080/v1 (POST
    /// URL/chat/completions) [env: COFL_VLM_BASE_URL].
    #[arg(long, value_name = "URL")]
    vlm_base_url: Option<String>,
    /// Model name sent to the endpoint [env: COFL_VLM_MODEL].
    #[arg(long, value_name = "NAME")]
    vlm_model: Option<String>,
    /// API key, sent as a bearer token and never printed or saved [env: COFL_VLM_API_KEY,
    /// preferred: a flag is visible to other users of the machine].
    #[arg(long, value_name = "KEY", value_parser = parse_key)]
    vlm_api_key: Option<ApiKey>,
    /// Timeout of one request in seconds (default 300).
    #[arg(long, value_name = "SECS")]
    vlm_timeout: Option<u64>,
    /// Save every request (without the key) and raw reply of the vlm methods into DIR.
    #[arg(long, value_name = "DIR")]
    vlm_log: Option<PathBuf>,
    /// Answer the vlm methods from a --vlm-log DIR, offline (reproduces the logged run).
    #[arg(long, value_name = "DIR")]
    vlm_replay: Option<PathBuf>,
}

impl VlmArgs {
    pub(crate) fn options(self) -> VlmOptions {
        VlmOptions {
            base_url: self.vlm_base_url,
            model: self.vlm_model,
            api_key: self.vlm_api_key,
            timeout_s: self.vlm_timeout,
            log: self.vlm_log,
            replay: self.vlm_replay,
        }
    }
}
