//! One question to the VLM with the appendix's retries: a reply that is not the JSON object of
//! the schema is asked again, up to two more times, with a JSON-only reminder saying what was
//! wrong; the counts a method reports in `cofl eval`'s JSON.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::Serialize;

use super::client::{ChatRequest, VlmClient};
use super::parse::{Malformed, message_content};
use super::prompts::json_only_reminder;

/// Retries after a malformed reply (the appendix: up to two).
pub const MALFORMED_RETRIES: usize = 2;

/// What asking gave.
#[derive(Debug, Clone)]
pub struct Asked<T> {
    /// The parsed answer; `None` when every attempt was malformed.
    pub value: Option<T>,
    /// Requests sent (1 to `1 + MALFORMED_RETRIES`).
    pub attempts: usize,
    /// Why the last malformed reply was refused.
    pub problem: Option<String>,
}

/// Ask `req` for `episode`; `parse` reads the message text. HTTP, authentication and timeout
/// failures are errors; malformed replies are retried, then reported in [`Asked`].
pub fn ask<T>(
    client: &mut VlmClient,
    episode: &str,
    req: &ChatRequest,
    parse: impl Fn(&str) -> Result<T, Malformed>,
) -> Result<Asked<T>> {
    let mut problem: Option<String> = None;
    for attempt in 1..=1 + MALFORMED_RETRIES {
        let this = match &problem {
            None => req.clone(),
            Some(p) => ChatRequest {
                user: format!("{}\n\n{}", req.user, json_only_reminder(p)),
                ..req.clone()
            },
        };
        let ex = client.send(episode, attempt, &this)?;
        match message_content(&ex.body).and_then(|text| parse(&text)) {
            Ok(v) => {
                return Ok(Asked {
                    value: Some(v),
                    attempts: attempt,
                    problem,
                });
            }
            Err(Malformed(why)) => problem = Some(why),
        }
    }
    Ok(Asked {
        value: None,
        attempts: 1 + MALFORMED_RETRIES,
        problem,
    })
}

/// An episode whose every reply was malformed.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FailedEpisode {
    /// Episode (sample) id.
    pub id: String,
    /// Why the last reply was refused.
    pub problem: String,
}

/// A VLM method's counts over its episodes (`"vlm"` in its `cofl eval --json` entry).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ReplyCounts {
    /// Episodes asked.
    pub episodes: usize,
    /// Requests sent (retries included).
    pub requests: usize,
    /// Episodes whose every reply was malformed: they count as failed (the robot stays at its
    /// start) in every metric.
    pub failed: usize,
    /// Episodes answered only by a retry.
    pub parsed_after_retry: usize,
    /// The failed episodes, in order.
    pub failed_episodes: Vec<FailedEpisode>,
    /// Method-specific counts (Pure VLM: `start_off`, `target_off`: first / last waypoint more
    /// than 0.02 from the start / the reply's target; VLM+Planner: `boxes_dropped`).
    #[serde(flatten)]
    pub extra: BTreeMap<String, usize>,
}

impl ReplyCounts {
    /// Count one episode.
    pub fn record<T>(&mut self, episode: &str, asked: &Asked<T>) {
        self.episodes += 1;
        self.requests += asked.attempts;
        match &asked.value {
            None => {
                self.failed += 1;
                self.failed_episodes.push(FailedEpisode {
                    id: episode.to_string(),
                    problem: asked.problem.clone().unwrap_or_default(),
                });
            }
            Some(_) if asked.attempts > 1 => self.parsed_after_retry += 1,
            Some(_) => {}
        }
    }

    /// Add `n` to the count `name`.
    pub fn add(&mut self, name: &str, n: usize) {
        *self.extra.entry(name.to_string()).or_default() += n;
    }

    /// One line for `cofl eval`'s printout.
    pub fn line(&self) -> String {
        let mut s = format!(
            "VLM replies: {} episodes, {} requests, {} failed after {} attempts, {} parsed after a retry",
            self.episodes,
            self.requests,
            self.failed,
            1 + MALFORMED_RETRIES,
            self.parsed_after_retry
        );
        for (k, v) in &self.extra {
            s.push_str(&format!(", {k} {v}"));
        }
        s
    }
}
