//! Where the VLM is and how to talk to it: `--vlm-base-url`, `--vlm-model`, `--vlm-api-key`,
//! `--vlm-timeout`, `--vlm-log`, `--vlm-replay`, with `COFL_VLM_BASE_URL`, `COFL_VLM_MODEL` and
//! `COFL_VLM_API_KEY` for the flags not given. The key is held in an [`ApiKey`], whose `Debug`
//! and `Display` print `***`: it is sent as an `Authorization: Bearer` header and nowhere else.

use std::fmt;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};

use crate::limits::{MAX_VLM_MODEL_CHARS, MAX_VLM_TIMEOUT_S, MAX_VLM_URL_CHARS, check_range};

/// Environment variable of the base URL (`--vlm-base-url`).
pub const ENV_BASE_URL: &str = "COFL_VLM_BASE_URL";
/// Environment variable of the model name (`--vlm-model`).
pub const ENV_MODEL: &str = "COFL_VLM_MODEL";
/// Environment variable of the API key (`--vlm-api-key`).
pub const ENV_API_KEY: &str = "COFL_VLM_API_KEY";
/// Default request timeout in seconds (`--vlm-timeout`).
pub const DEFAULT_TIMEOUT_S: u64 = 300;

/// An API key. It is never printed: `Debug` and `Display` write `***`.
#[derive(Clone, PartialEq, Eq)]
pub struct ApiKey(String);

impl ApiKey {
    /// A key (surrounding whitespace trimmed); `None` when empty.
    pub fn new(key: &str) -> Option<Self> {
        let k = key.trim();
        (!k.is_empty()).then(|| Self(k.to_string()))
    }

    /// The key itself, for the `Authorization` header and for redaction only.
    pub(crate) fn expose(&self) -> &str {
        &self.0
    }

    /// `text` with every occurrence of the key replaced by `***`.
    pub fn redact(&self, text: &str) -> String {
        text.replace(&self.0, "***")
    }
}

impl fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ApiKey(***)")
    }
}

impl fmt::Display for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("***")
    }
}

/// The VLM flags as given (`None` where absent); [`VlmConfig::resolve`] fills them from the
/// environment and checks them when a VLM method is built.
#[derive(Debug, Clone, Default)]
pub struct VlmOptions {
    /// `--vlm-base-url`, e.g. `http://127.0.0.1:8080/v1`.
    pub base_url: Option<String>,
    /// `--vlm-model`.
    pub model: Option<String>,
    /// `--vlm-api-key`.
    pub api_key: Option<ApiKey>,
    /// `--vlm-timeout` in seconds (default [`DEFAULT_TIMEOUT_S`]).
    pub timeout_s: Option<u64>,
    /// `--vlm-log DIR`: save every request (without the key) and every raw reply.
    pub log: Option<PathBuf>,
    /// `--vlm-replay DIR`: answer from a `--vlm-log` directory, offline.
    pub replay: Option<PathBuf>,
}

/// A checked endpoint configuration.
#[derive(Debug, Clone)]
pub struct VlmConfig {
    /// Base URL without a trailing `/` (`POST {base_url}/chat/completions`); `None` when
    /// replaying without one.
    pub base_url: Option<String>,
    /// Model name sent in every request; `None` when replaying without one (the log's is
    /// used).
    pub model: Option<String>,
    /// The key, if any.
    pub api_key: Option<ApiKey>,
    /// Timeout of one HTTP request (connect, send, read).
    pub timeout: Duration,
    /// `--vlm-log`.
    pub log: Option<PathBuf>,
    /// `--vlm-replay`.
    pub replay: Option<PathBuf>,
    /// Wait before the first retry of an HTTP 429 or 5xx reply (doubled for each next one).
    pub backoff: Duration,
}

impl VlmConfig {
    /// The configuration of `opts`, each absent flag read from its environment variable through
    /// `env` (`std::env::var` in the command: [`VlmConfig::from_env`]). Errors name the flag.
    pub fn resolve(opts: &VlmOptions, env: impl Fn(&str) -> Option<String>) -> Result<Self> {
        let from_env = |name: &str| env(name).filter(|v| !v.trim().is_empty());
        let base_url = opts.base_url.clone().or_else(|| from_env(ENV_BASE_URL));
        let model = opts.model.clone().or_else(|| from_env(ENV_MODEL));
        let api_key = opts
            .api_key
            .clone()
            .or_else(|| from_env(ENV_API_KEY).and_then(|k| ApiKey::new(&k)));
        if opts.log.is_some() && opts.replay.is_some() {
            bail!("--vlm-log and --vlm-replay: give one (a replay reads the log it names)");
        }
        let base_url = base_url.map(|u| check_base_url(u.trim())).transpose()?;
        if base_url.is_none() && opts.replay.is_none() {
            bail!(
                "the vlm methods need an endpoint: --vlm-base-url URL (or {ENV_BASE_URL}) and \
                 --vlm-model NAME (or {ENV_MODEL}), or --vlm-replay DIR"
            );
        }
        let model = model.map(|m| m.trim().to_string());
        match &model {
            Some(m) if m.is_empty() || m.chars().count() > MAX_VLM_MODEL_CHARS => bail!(
                "--vlm-model: expected 1 to {MAX_VLM_MODEL_CHARS} characters, got {}",
                m.chars().count()
            ),
            None if opts.replay.is_none() => {
                bail!("--vlm-model NAME (or {ENV_MODEL}) is needed with --vlm-base-url")
            }
            _ => {}
        }
        let timeout_s = opts.timeout_s.unwrap_or(DEFAULT_TIMEOUT_S);
        check_range("--vlm-timeout", timeout_s as usize, 1, MAX_VLM_TIMEOUT_S)?;
        Ok(Self {
            base_url,
            model,
            api_key,
            timeout: Duration::from_secs(timeout_s),
            log: opts.log.clone(),
            replay: opts.replay.clone(),
            backoff: Duration::from_millis(500),
        })
    }

    /// [`VlmConfig::resolve`] with the process environment.
    pub fn from_env(opts: &VlmOptions) -> Result<Self> {
        Self::resolve(opts, |name| std::env::var(name).ok())
    }

    /// `POST` target: `{base_url}/chat/completions`.
    pub fn endpoint(&self) -> Option<String> {
        self.base_url
            .as_ref()
            .map(|b| format!("{b}/chat/completions"))
    }
}

/// An `http://` or `https://` URL of at most [`MAX_VLM_URL_CHARS`] characters, trailing `/`
/// removed.
fn check_base_url(url: &str) -> Result<String> {
    let n = url.chars().count();
    if n == 0 || n > MAX_VLM_URL_CHARS {
        bail!("--vlm-base-url: expected 1 to {MAX_VLM_URL_CHARS} characters, got {n}");
    }
    let rest = url
        .strip_prefix("http://")
        .or_else(|| url.strip_prefix("https://"));
    match rest {
        Some(host) if !host.is_empty() && !url.chars().any(char::is_whitespace) => {}
        _ => bail!(
            "--vlm-base-url {url:?}: expected http://HOST[:PORT]/PATH or https://… (e.g. \
             http://127.0.0.1:8080/v1)"
        ),
    }
    Ok(url.trim_end_matches('/').to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env_of(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let pairs: Vec<(String, String)> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |name| {
            pairs
                .iter()
                .find(|(k, _)| k == name)
                .map(|(_, v)| v.clone())
        }
    }

    #[test]
    fn flags_win_over_the_environment_and_the_key_is_never_printed() {
        let env = env_of(&[
            (ENV_BASE_URL, "http://env.invalid/v1"),
            (ENV_MODEL, "env-model"),
            (ENV_API_KEY, "sk-secret-from-env"),
        ]);
        let c = VlmConfig::resolve(&VlmOptions::default(), &env).unwrap();
        assert_eq!(c.base_url.as_deref(), Some("http://env.invalid/v1"));
        assert_eq!(c.model.as_deref(), Some("env-model"));
        assert_eq!(c.api_key.as_ref().unwrap().expose(), "sk-secret-from-env");
        let shown = format!("{c:?} {}", c.api_key.as_ref().unwrap());
        assert!(!shown.contains("sk-secret"), "{shown}");
        let flags = VlmOptions {
            base_url: Some("http://127.0.0.1:8080/v1/".into()),
            model: Some("m".into()),
            ..VlmOptions::default()
        };
        let c = VlmConfig::resolve(&flags, &env).unwrap();
        assert_eq!(
            c.endpoint().as_deref(),
            Some("http://127.0.0.1:8080/v1/chat/completions")
        );
        assert_eq!(c.model.as_deref(), Some("m"));
        assert_eq!(
            ApiKey::new("abc").unwrap().redact("key abc here"),
            "key *** here"
        );
        assert!(ApiKey::new("  ").is_none());
    }

    #[test]
    fn bad_settings_are_one_line_naming_the_flag() {
        let none = env_of(&[]);
        let err = |o: VlmOptions| {
            VlmConfig::resolve(&o, &none)
                .map(|_| ())
                .unwrap_err()
                .to_string()
        };
        assert!(err(VlmOptions::default()).contains("--vlm-base-url"));
        let url = |u: &str| VlmOptions {
            base_url: Some(u.into()),
            model: Some("m".into()),
            ..VlmOptions::default()
        };
        assert!(err(url("ftp://x")).contains("--vlm-base-url"));
        assert!(err(url("http://")).contains("--vlm-base-url"));
        assert!(
            err(VlmOptions {
                model: None,
                ..url("http://x/v1")
            })
            .contains("--vlm-model")
        );
        assert!(
            err(VlmOptions {
                timeout_s: Some(0),
                ..url("http://x/v1")
            })
            .contains("--vlm-timeout")
        );
        assert!(
            err(VlmOptions {
                log: Some("a".into()),
                replay: Some("b".into()),
                ..url("http://x/v1")
            })
            .contains("--vlm-replay")
        );
        // A replay needs neither an endpoint nor a model.
        let r = VlmOptions {
            replay: Some("logdir".into()),
            ..VlmOptions::default()
        };
        assert!(VlmConfig::resolve(&r, &none).is_ok());
    }
}
