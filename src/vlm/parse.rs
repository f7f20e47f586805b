//! Reading a VLM's reply: the message content of a chat-completions body, the JSON object inside
//! it (bare, in a code fence or wrapped in prose), the two schemas of the paper's appendix, and
//! the appendix's normalization (coordinates clamped to `[0, 1]`; Pure VLM waypoints rounded to
//! the 2 decimals the prompt asks for, then brought to exactly `N` by arc-length interpolation
//! when there are fewer and uniform subsampling by index when there are more; VLM+Planner's goal
//! offset `δ` from the requested side of the target box). A reply that does not fit is a
//! [`Malformed`] with a short reason (the reason goes into the retry's reminder).

use serde_json::Value;

use cofl_geom::polyline::resample_by_arc_length;

use crate::limits::{MAX_VLM_BOXES, MAX_VLM_WAYPOINTS};

/// Why a reply could not be used (one short line, sent back to the model in the retry).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Malformed(pub String);

impl std::fmt::Display for Malformed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

fn bad<T>(why: impl Into<String>) -> Result<T, Malformed> {
    Err(Malformed(why.into()))
}

/// The assistant message's text of a chat-completions response body. A reply cut at the
/// token limit (`finish_reason` `length`) or without text is malformed.
pub fn message_content(body: &str) -> Result<String, Malformed> {
    let v: Value = match serde_json::from_str(body) {
        Ok(v) => v,
        Err(_) => return bad("the response body is not chat-completions JSON"),
    };
    let choice = match v.get("choices").and_then(|c| c.get(0)) {
        Some(c) => c,
        None => return bad("the response has no choices"),
    };
    let content = &choice["message"]["content"];
    let text = match content {
        Value::String(s) => s.clone(),
        // Some servers return content parts.
        Value::Array(parts) => parts
            .iter()
            .filter_map(|p| p.get("text").and_then(Value::as_str))
            .collect::<Vec<_>>()
            .join(""),
        _ => String::new(),
    };
    if choice.get("finish_reason").and_then(Value::as_str) == Some("length") {
        return bad("the reply was cut off at the output token limit");
    }
    if text.trim().is_empty() {
        return bad("the reply has no text");
    }
    Ok(text)
}

/// The first JSON object in `text`: the whole text, else the inside of a code fence, else the
/// first balanced `{…}` that parses.
pub fn json_object(text: &str) -> Result<serde_json::Map<String, Value>, Malformed> {
    let t = text.trim();
    if let Ok(Value::Object(m)) = serde_json::from_str(t) {
        return Ok(m);
    }
    if let Some(fenced) = fence_body(t)
        && let Ok(Value::Object(m)) = serde_json::from_str(fenced.trim())
    {
        return Ok(m);
    }
    let bytes = t.as_bytes();
    for (start, _) in t.match_indices('{').take(64) {
        if let Some(end) = balanced_end(&bytes[start..])
            && let Ok(Value::Object(m)) = serde_json::from_str(&t[start..start + end])
        {
            return Ok(m);
        }
    }
    bad("no complete JSON object in the reply")
}

/// The text between the first pair of ``` fences (a language tag after the first one is
/// skipped).
fn fence_body(t: &str) -> Option<&str> {
    let open = t.find("```")?;
    let after = &t[open + 3..];
    let body_start = after.find('\n').map_or(0, |i| i + 1);
    let body = &after[body_start..];
    let close = body.find("```")?;
    Some(&body[..close])
}

/// Length of the balanced `{…}` at the start of `b` (strings and escapes respected).
fn balanced_end(b: &[u8]) -> Option<usize> {
    let (mut depth, mut in_str, mut esc) = (0usize, false, false);
    for (i, &c) in b.iter().enumerate() {
        if in_str {
            match (esc, c) {
                (true, _) => esc = false,
                (false, b'\\') => esc = true,
                (false, b'"') => in_str = false,
                _ => {}
            }
            continue;
        }
        match c {
            b'"' => in_str = true,
            b'{' => depth += 1,
            b'}' => {
                depth = depth.checked_sub(1)?;
                if depth == 0 {
                    return Some(i + 1);
                }
            }
            _ => {}
        }
    }
    None
}

fn number(v: &Value, what: &str) -> Result<f64, Malformed> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Ok(x),
        _ => bad(format!("{what} is not a number")),
    }
}

fn clamp01(x: f64) -> f64 {
    x.clamp(0.0, 1.0)
}

/// A point given as `{"x": …, "y": …}` or `[x, y]`.
fn point(v: &Value, what: &str) -> Result<[f64; 2], Malformed> {
    match v {
        Value::Object(o) => Ok([
            number(o.get("x").unwrap_or(&Value::Null), &format!("{what}.x"))?,
            number(o.get("y").unwrap_or(&Value::Null), &format!("{what}.y"))?,
        ]),
        Value::Array(a) if a.len() == 2 => Ok([
            number(&a[0], &format!("{what}[0]"))?,
            number(&a[1], &format!("{what}[1]"))?,
        ]),
        _ => bad(format!("{what} is not an {{\"x\", \"y\"}} point")),
    }
}

/// A Pure VLM answer as parsed (coordinates as the model wrote them).
#[derive(Debug, Clone, PartialEq)]
pub struct WaypointReply {
    /// The target's name.
    pub target_name: String,
    /// The target point.
    pub target: [f64; 2],
    /// The trajectory, at least one point.
    pub trajectory: Vec<[f64; 2]>,
}

/// The Pure VLM schema: `target {name, x, y}` and a non-empty `trajectory` of at most
/// [`MAX_VLM_WAYPOINTS`] points.
pub fn waypoint_reply(text: &str) -> Result<WaypointReply, Malformed> {
    let o = json_object(text)?;
    let target = match o.get("target") {
        Some(t @ Value::Object(_)) => t,
        _ => return bad("\"target\" is missing or not an object"),
    };
    let traj = match o.get("trajectory") {
        Some(Value::Array(a)) => a,
        _ => return bad("\"trajectory\" is missing or not an array"),
    };
    if traj.is_empty() {
        return bad("\"trajectory\" is empty");
    }
    if traj.len() > MAX_VLM_WAYPOINTS {
        return bad(format!(
            "\"trajectory\" has {} waypoints (at most {MAX_VLM_WAYPOINTS})",
            traj.len()
        ));
    }
    let trajectory = traj
        .iter()
        .enumerate()
        .map(|(i, p)| point(p, &format!("trajectory[{i}]")))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(WaypointReply {
        target_name: target["name"].as_str().unwrap_or("").to_string(),
        target: point(target, "target")?,
        trajectory,
    })
}

/// Round to the 2 decimals the prompt asks for.
fn two_decimals(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

/// The appendix's waypoint normalization: every coordinate clamped to `[0, 1]` (and rounded to
/// 2 decimals), then exactly `n ≥ 2` points: interpolated along the arc length when there are
/// fewer, subsampled uniformly by index when there are more. No collision repair.
pub fn normalize_waypoints(points: &[[f64; 2]], n: usize) -> Vec<[f64; 2]> {
    let p: Vec<[f64; 2]> = points
        .iter()
        .map(|q| [two_decimals(clamp01(q[0])), two_decimals(clamp01(q[1]))])
        .collect();
    match p.len() {
        0 => Vec::new(),
        m if m == n => p,
        m if m < n => resample_by_arc_length(&p, n.max(2)).unwrap_or_else(|_| vec![p[0]; n]),
        m => (0..n)
            .map(|i| p[((i * (m - 1)) as f64 / (n - 1).max(1) as f64).round() as usize])
            .collect(),
    }
}

/// The side of the target box the instruction asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// `x_min − δ`.
    Left,
    /// `x_max + δ`.
    Right,
    /// `y_min − δ` (the image's top; "front").
    Top,
    /// `y_max + δ` (the image's bottom; "back").
    Bottom,
    /// The box centre.
    None,
}

impl Direction {
    /// A reply's direction word (case-insensitive; `front`/`above` read as top,
    /// `back`/`below` as bottom, a missing one as none).
    fn parse(v: Option<&Value>) -> Result<Self, Malformed> {
        let s = match v {
            None | Some(Value::Null) => return Ok(Self::None),
            Some(Value::String(s)) => s.trim().to_ascii_lowercase(),
            Some(_) => return bad("\"target.direction\" is not a string"),
        };
        Ok(match s.as_str() {
            "" | "none" | "center" | "centre" => Self::None,
            w if w.starts_with("left") => Self::Left,
            w if w.starts_with("right") => Self::Right,
            w if w.starts_with("top") || w.starts_with("front") || w.starts_with("above") => {
                Self::Top
            }
            w if w.starts_with("bottom") || w.starts_with("back") || w.starts_with("below") => {
                Self::Bottom
            }
            _ => {
                return bad(format!(
                    "\"target.direction\" {s:?} is not left, right, top, bottom or none"
                ));
            }
        })
    }
}

/// A box as `[x_min, y_min, x_max, y_max]` clamped to `[0, 1]`, corners put in order.
fn bbox(v: Option<&Value>, what: &str) -> Result<[f64; 4], Malformed> {
    let a = match v {
        Some(Value::Array(a)) if a.len() == 4 => a,
        _ => return bad(format!("{what} is not [xmin, ymin, xmax, ymax]")),
    };
    let mut b = [0.0; 4];
    for (k, x) in a.iter().enumerate() {
        b[k] = clamp01(number(x, &format!("{what}[{k}]"))?);
    }
    Ok([
        b[0].min(b[2]),
        b[1].min(b[3]),
        b[0].max(b[2]),
        b[1].max(b[3]),
    ])
}

/// A VLM+Planner answer, coordinates clamped to `[0, 1]`.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxReply {
    /// The target's name.
    pub target_name: String,
    /// The target's centre.
    pub center: [f64; 2],
    /// The target's box.
    pub bbox: [f64; 4],
    /// The side asked for.
    pub direction: Direction,
    /// The obstacle boxes that parsed.
    pub obstacles: Vec<[f64; 4]>,
    /// Obstacle entries without a usable box (skipped).
    pub dropped: usize,
}

/// The VLM+Planner schema: a `target` with `center` and `bbox` (required: a reply without them
/// is malformed), an optional `direction`, and `obstacles` (absent = none; an entry without a
/// usable `bbox` is skipped and counted), at most [`MAX_VLM_BOXES`].
pub fn box_reply(text: &str) -> Result<BoxReply, Malformed> {
    let o = json_object(text)?;
    let t = match o.get("target") {
        Some(Value::Object(t)) => t,
        _ => return bad("\"target\" is missing or not an object"),
    };
    let c = match t.get("center") {
        Some(c) => point(c, "target.center")?,
        None => return bad("\"target.center\" is missing"),
    };
    let bb = bbox(t.get("bbox"), "target.bbox")?;
    let direction = Direction::parse(t.get("direction"))?;
    let list: &[Value] = match o.get("obstacles") {
        None | Some(Value::Null) => &[],
        Some(Value::Array(a)) => a,
        Some(_) => return bad("\"obstacles\" is not an array"),
    };
    if list.len() > MAX_VLM_BOXES {
        return bad(format!(
            "\"obstacles\" has {} entries (at most {MAX_VLM_BOXES})",
            list.len()
        ));
    }
    let mut obstacles = Vec::with_capacity(list.len());
    let mut dropped = 0;
    for (i, ob) in list.iter().enumerate() {
        match bbox(ob.get("bbox"), &format!("obstacles[{i}].bbox")) {
            Ok(b) => obstacles.push(b),
            Err(_) => dropped += 1,
        }
    }
    Ok(BoxReply {
        target_name: t.get("name").and_then(Value::as_str).unwrap_or("").into(),
        center: [clamp01(c[0]), clamp01(c[1])],
        bbox: bb,
        direction,
        obstacles,
        dropped,
    })
}

/// The appendix's navigation goal: `δ` beyond the requested side of the target box (at the
/// centre's other coordinate), the centre when no side is asked for; clamped to `[0, 1]²`.
pub fn side_goal(center: [f64; 2], b: [f64; 4], direction: Direction, delta: f64) -> [f64; 2] {
    let g = match direction {
        Direction::Left => [b[0] - delta, center[1]],
        Direction::Right => [b[2] + delta, center[1]],
        Direction::Top => [center[0], b[1] - delta],
        Direction::Bottom => [center[0], b[3] + delta],
        Direction::None => center,
    };
    [clamp01(g[0]), clamp01(g[1])]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn body(content: &str, finish: &str) -> String {
        serde_json::json!({"choices": [{"message": {"role": "assistant", "content": content},
            "finish_reason": finish}]})
        .to_string()
    }

    #[test]
    fn the_object_is_found_bare_fenced_or_in_prose() {
        let good = r#"{"a": {"b": "}"}, "c": [1, 2]}"#;
        for text in [
            good.to_string(),
            format!("```json\n{good}\n```"),
            format!("Sure! Here is the answer: {good} Hope this helps {{x}}."),
            format!("{{not json}} then {good}"),
        ] {
            let o = json_object(&text).unwrap();
            assert_eq!(o["c"], serde_json::json!([1, 2]), "{text}");
        }
        assert!(json_object(r#"{"a": [1, 2"#).is_err());
        assert!(json_object("no braces").is_err());
        assert_eq!(message_content(&body("hi", "stop")).unwrap(), "hi");
        assert!(message_content(&body("{\"a\":", "length")).is_err());
        assert!(message_content(&body("  ", "stop")).is_err());
        assert!(message_content("<html>").is_err());
        let parts = r#"{"choices":[{"message":{"content":[{"type":"text","text":"{}"}]}}]}"#;
        assert_eq!(message_content(parts).unwrap(), "{}");
    }

    #[test]
    fn waypoints_are_clamped_rounded_and_brought_to_n() {
        let r = waypoint_reply(
            r#"{"target": {"name": "sofa", "x": 0.9, "y": 0.5},
                "trajectory": [{"x": -0.2, "y": 0.5}, [0.456, 0.5], {"x": 1.7, "y": 0.5}],
                "notes": "best guess"}"#,
        )
        .unwrap();
        assert_eq!(r.target, [0.9, 0.5]);
        assert_eq!(r.trajectory.len(), 3);
        let n = normalize_waypoints(&r.trajectory, 5);
        assert_eq!(n.len(), 5);
        assert_eq!(n[0], [0.0, 0.5]);
        assert_eq!(n[4], [1.0, 0.5]);
        assert!((n[2][0] - 0.5).abs() < 1e-12, "{n:?}");
        // More than n: every k-th by index, ends kept.
        let many: Vec<[f64; 2]> = (0..201).map(|i| [i as f64 / 200.0, 0.25]).collect();
        let sub = normalize_waypoints(&many, 101);
        assert_eq!(sub.len(), 101);
        assert_eq!(
            (sub[0], sub[100], sub[50]),
            ([0.0, 0.25], [1.0, 0.25], [0.5, 0.25])
        );
        assert_eq!(
            normalize_waypoints(&[[0.333, 0.1]], 3),
            vec![[0.33, 0.1]; 3]
        );
        for wrong in [
            r#"{"trajectory": [[0.1, 0.1]]}"#,
            r#"{"target": {"x": 0.1, "y": 0.1}, "trajectory": []}"#,
            r#"{"target": {"x": 0.1, "y": 0.1}, "trajectory": [{"x": "a", "y": 1}]}"#,
            r#"{"target": {"x": 0.1}, "trajectory": [[0.1, 0.1]]}"#,
            r#"{"waypoints": [[0.1, 0.1]]}"#,
        ] {
            assert!(waypoint_reply(wrong).is_err(), "{wrong}");
        }
    }

    #[test]
    fn boxes_and_the_side_goal() {
        let r = box_reply(
            r#"{"target": {"name": "sofa", "center": [0.5, 0.7], "bbox": [0.6, 0.6, 0.4, 0.85],
                "direction": "Left", "confidence": "high"},
                "obstacles": [{"name": "t", "center": [0.3, 0.4], "bbox": [0.25, 0.32, 0.38, 1.2]},
                              {"name": "no box"}]}"#,
        )
        .unwrap();
        assert_eq!(r.bbox, [0.4, 0.6, 0.6, 0.85]);
        assert_eq!(r.direction, Direction::Left);
        assert_eq!(r.obstacles, vec![[0.25, 0.32, 0.38, 1.0]]);
        assert_eq!(r.dropped, 1);
        let g = |d| side_goal(r.center, r.bbox, d, 0.02);
        let close = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).abs() + (a[1] - b[1]).abs() < 1e-12;
        assert!(close(g(Direction::Left), [0.38, 0.7]));
        assert!(close(g(Direction::Right), [0.62, 0.7]));
        assert!(close(g(Direction::Top), [0.5, 0.58]));
        assert!(close(g(Direction::Bottom), [0.5, 0.87]));
        assert!(close(g(Direction::None), [0.5, 0.7]));
        assert_eq!(
            side_goal([0.01, 0.5], [0.0, 0.4, 0.1, 0.6], Direction::Left, 0.02)[0],
            0.0
        );
        for (word, d) in [("front", Direction::Top), ("back side", Direction::Bottom)] {
            let text = format!(
                r#"{{"target": {{"center": [0.5, 0.5], "bbox": [0.4, 0.4, 0.6, 0.6], "direction": "{word}"}}}}"#
            );
            assert_eq!(box_reply(&text).unwrap().direction, d);
        }
        for wrong in [
            r#"{"target": {"bbox": [0.1, 0.1, 0.2, 0.2]}}"#,
            r#"{"target": {"center": [0.1, 0.1]}}"#,
            r#"{"target": {"center": [0.1, 0.1], "bbox": [0.1, 0.2]}}"#,
            r#"{"target": {"center": [0.1, 0.1], "bbox": [0.1, 0.1, 0.2, 0.2], "direction": "up-ish"}}"#,
            r#"{"obstacles": []}"#,
        ] {
            assert!(box_reply(wrong).is_err(), "{wrong}");
        }
    }
}
