//! A loopback stand-in for an OpenAI-compatible chat-completions server (bound to 127.0.0.1 on a
//! free port, started by [`Stub::start`] and stopped when dropped) that answers every request
//! with what a handler returns, and [`Oracle`], answers read from a dataset's ground truth. It
//! lets the VLM methods, the `cofl` binary and a user's own client code be tested offline: the
//! crate's tests (`tests/vlm_baselines.rs`) and the CLI's (`cofl-cli/tests/vlm.rs`) use it. It
//! speaks just enough HTTP/1.1 for one request per connection; it is not a server to deploy.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::Result;
use serde_json::{Value, json};

use crate::data::loader::{Dataset, Split};
use crate::methods::{Episode, MethodSettings, OraclePlanner, PlannerSettings};
use crate::vlm::prompts::{planner_vlm_user, png_data_url, pure_vlm_user, with_start_dot};

/// One request the stub received.
#[derive(Debug, Clone)]
pub struct Received {
    /// Request line, e.g. `POST /v1/chat/completions HTTP/1.1`.
    pub line: String,
    /// Headers, names lower-cased.
    pub headers: Vec<(String, String)>,
    /// The JSON body.
    pub body: Value,
    /// The raw request (head and body) as text.
    pub raw: String,
}

impl Received {
    /// The value of header `name` (lower-case).
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }
    /// The system message's text.
    pub fn system(&self) -> &str {
        self.body["messages"][0]["content"].as_str().unwrap_or("")
    }
    /// The user message's text part.
    pub fn user_text(&self) -> &str {
        self.body["messages"][1]["content"][0]["text"]
            .as_str()
            .unwrap_or("")
    }
    /// The user message's image URL (a `data:image/png;base64,…` URL).
    pub fn image_url(&self) -> &str {
        self.body["messages"][1]["content"][1]["image_url"]["url"]
            .as_str()
            .unwrap_or("")
    }
    /// Whether this asks for waypoints (Pure VLM) rather than boxes.
    pub fn is_pure_vlm(&self) -> bool {
        self.system().contains("waypoints")
    }
}

/// What the stub answers.
pub enum Reply {
    /// HTTP 200 with a chat completion whose message is `content` (`finish_reason` stop).
    Content(String),
    /// HTTP 200 with a chat completion cut at the token limit (`finish_reason` length).
    Truncated(String),
    /// Any status with a raw body.
    Status(u16, String),
    /// `Content` after a wait.
    Slow(Duration, String),
}

/// A chat-completions response body.
pub fn completion(content: &str, finish: &str) -> String {
    json!({
        "id": "stub", "object": "chat.completion", "model": "stub",
        "choices": [{"index": 0, "message": {"role": "assistant", "content": content},
                     "finish_reason": finish}],
    })
    .to_string()
}

type Handler = dyn Fn(&Received, usize) -> Reply + Send + Sync;

/// The running stub.
pub struct Stub {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
    /// Every request, in order.
    pub received: Arc<Mutex<Vec<Received>>>,
}

fn read_request(stream: &mut TcpStream) -> Option<Received> {
    let mut reader = BufReader::new(stream.try_clone().ok()?);
    let mut line = String::new();
    reader.read_line(&mut line).ok()?;
    if line.trim().is_empty() {
        return None;
    }
    let mut headers = Vec::new();
    let mut raw = line.clone();
    loop {
        let mut h = String::new();
        reader.read_line(&mut h).ok()?;
        raw.push_str(&h);
        let h = h.trim_end();
        if h.is_empty() {
            break;
        }
        if let Some((k, v)) = h.split_once(':') {
            headers.push((k.trim().to_ascii_lowercase(), v.trim().to_string()));
        }
    }
    let len: usize = headers
        .iter()
        .find(|(k, _)| k == "content-length")
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or(0);
    let mut body = vec![0u8; len];
    reader.read_exact(&mut body).ok()?;
    let text = String::from_utf8_lossy(&body).into_owned();
    raw.push_str(&text);
    Some(Received {
        line: line.trim().to_string(),
        headers,
        body: serde_json::from_str(&text).unwrap_or(Value::Null),
        raw,
    })
}

fn write_reply(stream: &mut TcpStream, status: u16, body: &str) {
    let reason = match status {
        200 => "OK",
        400 => "Bad Request",
        401 => "Unauthorized",
        429 => "Too Many Requests",
        500 => "Internal Server Error",
        _ => "Status",
    };
    let msg = format!(
        "HTTP/1.1 {status} {reason}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = stream.write_all(msg.as_bytes());
    let _ = stream.flush();
}

impl Stub {
    /// Start answering with `handler(request, index of the request)`.
    pub fn start(
        handler: impl Fn(&Received, usize) -> Reply + Send + Sync + 'static,
    ) -> std::io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        let addr = listener.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let received = Arc::new(Mutex::new(Vec::new()));
        let handler: Arc<Handler> = Arc::new(handler);
        let (s, r) = (stop.clone(), received.clone());
        let handle = std::thread::spawn(move || {
            for stream in listener.incoming() {
                if s.load(Ordering::SeqCst) {
                    break;
                }
                let Ok(mut stream) = stream else { continue };
                let Some(req) = read_request(&mut stream) else {
                    continue;
                };
                let index = {
                    let mut all = r.lock().unwrap_or_else(|e| e.into_inner());
                    all.push(req.clone());
                    all.len() - 1
                };
                match handler(&req, index) {
                    Reply::Content(c) => write_reply(&mut stream, 200, &completion(&c, "stop")),
                    Reply::Truncated(c) => write_reply(&mut stream, 200, &completion(&c, "length")),
                    Reply::Status(code, body) => write_reply(&mut stream, code, &body),
                    Reply::Slow(wait, c) => {
                        std::thread::sleep(wait);
                        write_reply(&mut stream, 200, &completion(&c, "stop"));
                    }
                }
            }
        });
        Ok(Self {
            addr,
            stop,
            handle: Some(handle),
            received,
        })
    }

    /// `http://127.0.0.1:PORT/v1`.
    pub fn base_url(&self) -> String {
        format!("http://{}/v1", self.addr)
    }

    /// The requests so far.
    pub fn requests(&self) -> Vec<Received> {
        self.received
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

impl Drop for Stub {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        let _ = TcpStream::connect(self.addr);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The ground truth of every episode of a split, keyed by what the requests carry.
pub struct Oracle {
    entries: Vec<OracleEntry>,
}

struct OracleEntry {
    /// The Pure VLM query's user text and image.
    pure_user: String,
    pure_image: String,
    /// The VLM+Planner query's image and instruction.
    plain_image: String,
    planner_user: String,
    /// Answers.
    waypoints: String,
    boxes: String,
}

impl Oracle {
    /// Oracle answers for the episodes of `split` of the dataset `data`: the reference
    /// trajectory as waypoints (Pure VLM), and the ground-truth object boxes with the true goal
    /// as the target's centre and no side (VLM+Planner: the planner then plans what the
    /// oracle-perception planner plans, on maps without walls).
    pub fn new(data: &Path, split: Split) -> Result<Self> {
        let ds = Dataset::open(data)?;
        let oracle = OraclePlanner::new(
            MethodSettings::default(),
            PlannerSettings::default(),
            ds.labels(),
        );
        let entries = ds
            .split(split)
            .into_iter()
            .map(|rec| {
                let ep = Episode::from_record(&ds, rec)?;
                let goal = ep.goal();
                let traj: Vec<Value> = ep
                    .reference
                    .iter()
                    .map(|p| json!({"x": p[0], "y": p[1]}))
                    .collect();
                let waypoints = json!({
                    "target": {"name": "goal", "x": goal[0], "y": goal[1]},
                    "trajectory": traj,
                    "notes": "oracle",
                })
                .to_string();
                let obstacles: Vec<Value> = oracle
                    .object_boxes(&ep.semantic)?
                    .iter()
                    .map(|b| {
                        json!({"name": "object", "center": [(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0],
                               "bbox": b})
                    })
                    .collect();
                let boxes = json!({
                    "target": {"name": "goal", "center": goal,
                               "bbox": [goal[0] - 0.001, goal[1] - 0.001, goal[0] + 0.001, goal[1] + 0.001],
                               "direction": "none", "confidence": "high"},
                    "obstacles": obstacles,
                    "notes": "oracle",
                })
                .to_string();
                Ok(OracleEntry {
                    pure_user: pure_vlm_user(&ep.instruction, ep.start),
                    pure_image: png_data_url(&with_start_dot(&ep.image, ep.start))?,
                    plain_image: png_data_url(&ep.image)?,
                    planner_user: planner_vlm_user(&ep.instruction),
                    waypoints,
                    boxes,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self { entries })
    }

    /// The oracle's JSON answer to `req` (`None`: no episode matches).
    pub fn answer(&self, req: &Received) -> Option<String> {
        let user = req.user_text();
        let image = req.image_url();
        self.entries.iter().find_map(|e| {
            if req.is_pure_vlm() {
                (e.pure_image == image && user.starts_with(&e.pure_user))
                    .then(|| e.waypoints.clone())
            } else {
                (e.plain_image == image && user.starts_with(&e.planner_user))
                    .then(|| e.boxes.clone())
            }
        })
    }
}
