//! The HTTP exchange with an OpenAI-compatible chat-completions endpoint (`POST
//! {base}/chat/completions`): the request body of the paper's decoding settings (temperature 0,
//! top-p 1, at most 8192 output tokens, JSON-only `response_format`, dropped once for a server
//! that rejects it), the image as a base64 PNG data URL, the key as a bearer token. HTTP 429 and
//! 5xx replies are retried after a growing wait; any other failure (authentication, another
//! HTTP status, a timeout, no connection) is one error line naming the endpoint, with the key
//! redacted from everything it quotes.

use std::io::Read;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use serde_json::{Value, json};

use super::config::VlmConfig;
use super::replay::{
    EpisodeLog, ExchangeKey, ExchangeMeta, Replay, RunLog, VlmLog, without_credentials,
};
use crate::limits::MAX_VLM_REPLY_BYTES;

/// Most output tokens asked for (the appendix: 8192, to reduce truncation).
pub const MAX_OUTPUT_TOKENS: usize = 8192;
/// Retries of an HTTP 429 or 5xx reply.
pub const HTTP_RETRIES: usize = 3;
/// Longest wait a `Retry-After` header may ask for, in seconds.
const MAX_RETRY_AFTER_S: u64 = 30;

/// One question: system prompt, user text and image.
#[derive(Debug, Clone, PartialEq)]
pub struct ChatRequest {
    /// System prompt.
    pub system: String,
    /// User text.
    pub user: String,
    /// The image as a `data:image/png;base64,…` URL.
    pub image_url: String,
}

/// A reply: the response body as received and the exchange's wall-clock.
#[derive(Debug, Clone)]
pub struct Exchange {
    /// The raw response body (UTF-8, invalid bytes replaced).
    pub body: String,
    /// Milliseconds from the first try to the last byte (waits between tries included); the
    /// logged value in a replay.
    pub latency_ms: f64,
}

/// A client of one endpoint and model for one method, live or replaying a log.
pub struct VlmClient {
    cfg: VlmConfig,
    method: String,
    model: String,
    agent: ureq::Agent,
    log: Option<VlmLog>,
    replay: Option<Replay>,
    json_mode: bool,
}

impl std::fmt::Debug for VlmClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VlmClient")
            .field("cfg", &self.cfg)
            .field("method", &self.method)
            .finish_non_exhaustive()
    }
}

impl VlmClient {
    /// The client of `method` (`vlm`, `vlm-planner`: the log's folder). A replay takes the
    /// model from the log when none is given.
    pub fn new(cfg: VlmConfig, method: &str) -> Result<Self> {
        let replay = cfg.replay.as_deref().map(Replay::open).transpose()?;
        let model = match (&cfg.model, &replay) {
            (Some(m), _) => m.clone(),
            (None, Some(r)) => match &r.run().model {
                Some(m) => m.clone(),
                None => bail!("--vlm-replay: the log names no model; give --vlm-model"),
            },
            (None, None) => bail!("--vlm-model NAME is needed"),
        };
        let log = cfg
            .log
            .as_deref()
            .map(|d| {
                VlmLog::create(
                    d,
                    &RunLog {
                        model: Some(model.clone()),
                        base_url: cfg.base_url.as_deref().map(without_credentials),
                    },
                )
            })
            .transpose()?;
        let agent = ureq::AgentBuilder::new()
            .timeout(cfg.timeout)
            .redirects(0)
            .build();
        Ok(Self {
            cfg,
            method: method.to_string(),
            model,
            agent,
            log,
            replay,
            json_mode: true,
        })
    }

    /// Whether answers come from a `--vlm-replay` log.
    pub fn is_replay(&self) -> bool {
        self.replay.is_some()
    }

    /// The model asked.
    pub fn model(&self) -> &str {
        &self.model
    }

    /// The chat-completions request body of `req`.
    pub fn body(&self, req: &ChatRequest) -> Value {
        let mut body = json!({
            "model": self.model,
            "messages": [
                {"role": "system", "content": req.system},
                {"role": "user", "content": [
                    {"type": "text", "text": req.user},
                    {"type": "image_url", "image_url": {"url": req.image_url}},
                ]},
            ],
            "temperature": 0.0,
            "top_p": 1.0,
            "max_tokens": MAX_OUTPUT_TOKENS,
            "stream": false,
        });
        if self.json_mode
            && let Some(o) = body.as_object_mut()
        {
            o.insert("response_format".into(), json!({"type": "json_object"}));
        }
        body
    }

    /// `text` with the key (if any) replaced by `***`.
    fn redact(&self, text: &str) -> String {
        match &self.cfg.api_key {
            Some(k) => k.redact(text),
            None => text.to_string(),
        }
    }

    /// An error of `msg`, the key redacted (a key pasted into the URL would otherwise show).
    fn fail(&self, msg: String) -> anyhow::Error {
        anyhow::anyhow!(self.redact(&msg))
    }

    /// `text` with the key (if any) replaced by `***`, on one line of at most 300 characters.
    fn quote(&self, text: &str) -> String {
        let t = self.redact(text);
        let one: String = t.split_whitespace().collect::<Vec<_>>().join(" ");
        if one.chars().count() > 300 {
            format!("{}…", one.chars().take(300).collect::<String>())
        } else {
            one
        }
    }

    /// Ask `req` as exchange `key.attempt` of episode `key.episode`: over HTTP (logged with
    /// `--vlm-log`), or from the `--vlm-replay` log.
    pub fn send(&mut self, episode: &str, attempt: usize, req: &ChatRequest) -> Result<Exchange> {
        let method = self.method.clone();
        let key = ExchangeKey {
            method: &method,
            episode,
            attempt,
        };
        if let Some(r) = &self.replay {
            let (reply, meta) = r.exchange(&key, &self.body(req))?;
            return Ok(Exchange {
                body: String::from_utf8_lossy(&reply).into_owned(),
                latency_ms: meta.latency_ms,
            });
        }
        let Some(url) = self.cfg.endpoint() else {
            bail!("--vlm-base-url URL is needed (or COFL_VLM_BASE_URL)");
        };
        self.exchange(&key, &url, req)
    }

    /// [`VlmClient::send`] over HTTP to `url`.
    fn exchange(&mut self, key: &ExchangeKey, url: &str, req: &ChatRequest) -> Result<Exchange> {
        let shown_url = without_credentials(url);
        let t = Instant::now();
        let mut retried = Vec::new();
        let mut dropped_format = false;
        loop {
            let body = serde_json::to_string(&self.body(req))?;
            let mut r = self.agent.post(url).set("Content-Type", "application/json");
            if let Some(k) = &self.cfg.api_key {
                r = r.set("Authorization", &format!("Bearer {}", k.expose()));
            }
            match r.send_string(&body) {
                Ok(resp) if !(200..300).contains(&resp.status()) => {
                    return Err(self.fail(format!(
                        "VLM endpoint {shown_url}: HTTP {} (expected 200; redirects are not \
                         followed: give the final URL)",
                        resp.status()
                    )));
                }
                Ok(resp) => {
                    let bytes = self.read_body(resp, &shown_url)?;
                    let latency_ms = t.elapsed().as_secs_f64() * 1e3;
                    if let Some(log) = &self.log {
                        log.exchange(
                            key,
                            &body,
                            &bytes,
                            &ExchangeMeta {
                                url: shown_url.clone(),
                                retried_statuses: retried.clone(),
                                response_format: self.json_mode,
                                latency_ms,
                            },
                        )?;
                    }
                    return Ok(Exchange {
                        body: String::from_utf8_lossy(&bytes).into_owned(),
                        latency_ms,
                    });
                }
                Err(ureq::Error::Status(code, resp)) => {
                    let retry_after = resp
                        .header("Retry-After")
                        .and_then(|v| v.trim().parse::<u64>().ok());
                    let text = resp.into_string().unwrap_or_default();
                    if code == 400
                        && self.json_mode
                        && !dropped_format
                        && text.contains("response_format")
                    {
                        // The server does not take a JSON response format: ask without it.
                        self.json_mode = false;
                        dropped_format = true;
                        continue;
                    }
                    if (code == 429 || code >= 500) && retried.len() < HTTP_RETRIES {
                        let wait = retry_after
                            .map(|s| Duration::from_secs(s.min(MAX_RETRY_AFTER_S)))
                            .unwrap_or(self.cfg.backoff * (1 << retried.len()));
                        retried.push(code);
                        std::thread::sleep(wait);
                        continue;
                    }
                    let hint = match code {
                        401 | 403 => {
                            " (authentication failed: check --vlm-api-key or COFL_VLM_API_KEY)"
                        }
                        404 => " (no such endpoint or model: check --vlm-base-url and --vlm-model)",
                        429 => " (rate limited)",
                        _ => "",
                    };
                    let tries = if retried.is_empty() {
                        String::new()
                    } else {
                        format!(" after {} tries", retried.len() + 1)
                    };
                    return Err(self.fail(format!(
                        "VLM endpoint {shown_url}: HTTP {code}{hint}{tries}: {}",
                        self.quote(&text)
                    )));
                }
                Err(ureq::Error::Transport(e)) => {
                    let timed_out = std::error::Error::source(&e)
                        .and_then(|s| s.downcast_ref::<std::io::Error>())
                        .is_some_and(|io| {
                            matches!(
                                io.kind(),
                                std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock
                            )
                        })
                        || e.to_string().contains("timed out");
                    if timed_out {
                        return Err(self.fail(format!(
                            "VLM endpoint {shown_url}: no reply within {} s (--vlm-timeout)",
                            self.cfg.timeout.as_secs()
                        )));
                    }
                    return Err(self.fail(format!(
                        "VLM endpoint {shown_url}: request failed: {}",
                        self.quote(&e.to_string())
                    )));
                }
            }
        }
    }

    /// The body of a 200 reply, at most [`MAX_VLM_REPLY_BYTES`].
    fn read_body(&self, resp: ureq::Response, url: &str) -> Result<Vec<u8>> {
        let mut bytes = Vec::new();
        let read = resp
            .into_reader()
            .take(MAX_VLM_REPLY_BYTES as u64 + 1)
            .read_to_end(&mut bytes);
        if let Err(e) = read {
            let timed_out = matches!(
                e.kind(),
                std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock
            );
            if timed_out {
                return Err(self.fail(format!(
                    "VLM endpoint {url}: no reply within {} s (--vlm-timeout)",
                    self.cfg.timeout.as_secs()
                )));
            }
            return Err(self.fail(format!(
                "VLM endpoint {url}: reading the reply failed: {}",
                self.quote(&e.to_string())
            )));
        }
        if bytes.len() > MAX_VLM_REPLY_BYTES {
            return Err(self.fail(format!(
                "VLM endpoint {url}: reply larger than {MAX_VLM_REPLY_BYTES} bytes"
            )));
        }
        Ok(bytes)
    }

    /// Close an episode that took `elapsed` here: saved with `--vlm-log`; its latency in ms
    /// (the logged one in a replay).
    pub fn finish_episode(
        &self,
        episode: &str,
        elapsed: Duration,
        attempts: usize,
        parsed: bool,
    ) -> Result<f64> {
        if let Some(r) = &self.replay {
            let logged = r.episode(&self.method, episode)?;
            if (logged.attempts, logged.parsed) != (attempts, parsed) {
                bail!(
                    "--vlm-replay: episode {episode} (method {}) went otherwise than logged \
                     ({attempts} attempts, parsed {parsed}; logged {}, {})",
                    self.method,
                    logged.attempts,
                    logged.parsed
                );
            }
            return Ok(logged.latency_ns as f64 / 1e6);
        }
        let latency_ns = u64::try_from(elapsed.as_nanos()).unwrap_or(u64::MAX);
        if let Some(log) = &self.log {
            log.episode(
                &self.method,
                episode,
                &EpisodeLog {
                    attempts,
                    parsed,
                    latency_ns,
                },
            )?;
        }
        Ok(latency_ns as f64 / 1e6)
    }
}
