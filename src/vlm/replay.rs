//! `--vlm-log DIR` and `--vlm-replay DIR`: every exchange with the VLM saved so that a run can
//! be audited and reproduced offline, bit for bit.
//!
//! ```text
//! DIR/run.json                              the model and the endpoint (never the key)
//! DIR/METHOD/EPISODE/request-K.json         the request body of attempt K, as sent
//! DIR/METHOD/EPISODE/reply-K.json           the raw response body, as received
//! DIR/METHOD/EPISODE/exchange-K.json        HTTP statuses on the way (429, 5xx), latency
//! DIR/METHOD/EPISODE/episode.json           the episode's attempts, outcome and latency
//! ```
//!
//! A replay builds each request as the live run did, checks it against the logged one (the same
//! model, prompt, image and decoding settings; `response_format` aside, which a live run may
//! have dropped for a server without it) and answers with the logged reply; an episode's
//! latency is the logged one, so the replayed evaluation is the logged evaluation.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::io::write_atomic;
use crate::limits::{MAX_VLM_REPLY_BYTES, MAX_VLM_REQUEST_BYTES};

/// Which exchange: the method, the episode and the attempt (1 = first).
#[derive(Debug, Clone, Copy)]
pub struct ExchangeKey<'a> {
    /// Method name (`vlm`, `vlm-planner`).
    pub method: &'a str,
    /// Episode (sample) id.
    pub episode: &'a str,
    /// Attempt, from 1.
    pub attempt: usize,
}

/// What `exchange-K.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ExchangeMeta {
    /// The endpoint (credentials in the URL removed).
    pub url: String,
    /// The statuses of the tries before the answer (HTTP 429, 5xx), in order.
    pub retried_statuses: Vec<u16>,
    /// Whether the answered request asked for `response_format` JSON.
    pub response_format: bool,
    /// Wall-clock of the exchange, tries and waits included, in ms.
    pub latency_ms: f64,
}

/// What `episode.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EpisodeLog {
    /// Requests sent (1 to 3).
    pub attempts: usize,
    /// Whether a reply parsed.
    pub parsed: bool,
    /// The episode's latency in whole nanoseconds (requests, parsing and planning): an integer,
    /// so that the replay reports exactly the logged milliseconds.
    pub latency_ns: u64,
}

/// What `run.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunLog {
    /// The model.
    pub model: Option<String>,
    /// The base URL (credentials in the URL removed).
    pub base_url: Option<String>,
}

/// `url` without a `user:password@` part.
pub fn without_credentials(url: &str) -> String {
    match url.split_once("://") {
        Some((scheme, rest)) => {
            let (host, path) = rest.split_at(rest.find('/').unwrap_or(rest.len()));
            let host = host.rsplit_once('@').map_or(host, |(_, h)| h);
            format!("{scheme}://{host}{path}")
        }
        None => url.to_string(),
    }
}

/// An episode id as a file name: characters other than ASCII letters, digits, `-`, `_` and `.`
/// become `_`, a leading `.` too.
fn file_name_of(id: &str) -> String {
    let mut s: String = id
        .chars()
        .take(200)
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() || s.starts_with('.') {
        s.insert(0, '_');
    }
    s
}

fn episode_dir(root: &Path, method: &str, episode: &str) -> PathBuf {
    root.join(file_name_of(method)).join(file_name_of(episode))
}

/// The writer of `--vlm-log DIR`.
#[derive(Debug, Clone)]
pub struct VlmLog {
    dir: PathBuf,
}

impl VlmLog {
    /// Start a log in `dir` (created; files of an earlier run are overwritten) with its
    /// `run.json`.
    pub fn create(dir: &Path, run: &RunLog) -> Result<Self> {
        if dir.exists() && !dir.is_dir() {
            bail!(
                "{}: exists and is not a directory (--vlm-log)",
                dir.display()
            );
        }
        fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create (--vlm-log)", dir.display()))?;
        write_atomic(&dir.join("run.json"), &serde_json::to_vec_pretty(run)?)?;
        Ok(Self {
            dir: dir.to_path_buf(),
        })
    }

    /// Save one exchange: the request body as sent, the reply body as received, its meta.
    pub fn exchange(
        &self,
        key: &ExchangeKey,
        request: &str,
        reply: &[u8],
        meta: &ExchangeMeta,
    ) -> Result<()> {
        let d = episode_dir(&self.dir, key.method, key.episode);
        let k = key.attempt;
        write_atomic(&d.join(format!("request-{k}.json")), request.as_bytes())?;
        write_atomic(&d.join(format!("reply-{k}.json")), reply)?;
        write_atomic(
            &d.join(format!("exchange-{k}.json")),
            &serde_json::to_vec_pretty(meta)?,
        )
    }

    /// Save how an episode went.
    pub fn episode(&self, method: &str, episode: &str, log: &EpisodeLog) -> Result<()> {
        let p = episode_dir(&self.dir, method, episode).join("episode.json");
        write_atomic(&p, &serde_json::to_vec_pretty(log)?)
    }
}

/// The reader of `--vlm-replay DIR`.
#[derive(Debug, Clone)]
pub struct Replay {
    dir: PathBuf,
    run: RunLog,
}

fn read_limited(path: &Path, limit: usize, dir: &Path, what: &str) -> Result<Vec<u8>> {
    let f = fs::File::open(path).map_err(|e| {
        anyhow::anyhow!(
            "--vlm-replay {}: no {what} {} ({e}): the log is of another run",
            dir.display(),
            path.display()
        )
    })?;
    let mut buf = Vec::new();
    f.take(limit as u64 + 1)
        .read_to_end(&mut buf)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    if buf.len() > limit {
        bail!(
            "{}: larger than {limit} bytes (--vlm-replay)",
            path.display()
        );
    }
    Ok(buf)
}

fn json_of(bytes: &[u8], path: &Path) -> Result<Value> {
    serde_json::from_slice(bytes)
        .with_context(|| format!("{}: not JSON (--vlm-replay)", path.display()))
}

impl Replay {
    /// Open a `--vlm-log` directory.
    pub fn open(dir: &Path) -> Result<Self> {
        let p = dir.join("run.json");
        if !dir.is_dir() {
            bail!("--vlm-replay {}: not a directory", dir.display());
        }
        let bytes = read_limited(&p, 1 << 20, dir, "run record")?;
        let run: RunLog = serde_json::from_slice(&bytes)
            .with_context(|| format!("{}: not a --vlm-log run record", p.display()))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            run,
        })
    }

    /// The logged run's record.
    pub fn run(&self) -> &RunLog {
        &self.run
    }

    /// The logged reply to `request` and the exchange's meta; an error when the request was not
    /// logged or differs from the logged one.
    pub fn exchange(&self, key: &ExchangeKey, request: &Value) -> Result<(Vec<u8>, ExchangeMeta)> {
        let d = episode_dir(&self.dir, key.method, key.episode);
        let k = key.attempt;
        let rp = d.join(format!("request-{k}.json"));
        let logged = json_of(
            &read_limited(&rp, MAX_VLM_REQUEST_BYTES, &self.dir, "logged request")?,
            &rp,
        )?;
        let strip = |v: &Value| {
            let mut v = v.clone();
            if let Some(o) = v.as_object_mut() {
                o.remove("response_format");
            }
            v
        };
        if strip(&logged) != strip(request) {
            bail!(
                "--vlm-replay {}: the request of episode {} (method {}, attempt {k}) differs from \
                 the logged one (model, prompt, image or settings changed)",
                self.dir.display(),
                key.episode,
                key.method
            );
        }
        let reply = read_limited(
            &d.join(format!("reply-{k}.json")),
            MAX_VLM_REPLY_BYTES,
            &self.dir,
            "logged reply",
        )?;
        let mp = d.join(format!("exchange-{k}.json"));
        let meta: ExchangeMeta =
            serde_json::from_slice(&read_limited(&mp, 1 << 20, &self.dir, "exchange record")?)
                .with_context(|| {
                    format!("{}: not an exchange record (--vlm-replay)", mp.display())
                })?;
        Ok((reply, meta))
    }

    /// The logged record of an episode.
    pub fn episode(&self, method: &str, episode: &str) -> Result<EpisodeLog> {
        let p = episode_dir(&self.dir, method, episode).join("episode.json");
        serde_json::from_slice(&read_limited(&p, 1 << 20, &self.dir, "episode record")?)
            .with_context(|| format!("{}: not an episode record (--vlm-replay)", p.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_safe_and_credentials_are_dropped() {
        assert_eq!(file_name_of("s0001/v2 i3"), "s0001_v2_i3");
        assert_eq!(file_name_of(".."), "_..");
        assert_eq!(file_name_of(""), "_");
        assert_eq!(
            without_credentials("https://u:p@host:1/v1"),
            "https://host:1/v1"
        );
        assert_eq!(without_credentials("http://host/v1"), "http://host/v1");
    }
}
