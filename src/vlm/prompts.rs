//! The prompts of the two VLM baselines, written after the paper's appendix "Details of
//! Baseline Implementations" (system prompts of Pure VLM and of the VLM in VLM+Planner, their
//! query format, and the JSON-only reminder of a retry): the same inputs, coordinate system,
//! requirements and JSON schemas, in our own words. Also the query image: the view with the
//! start drawn as a green dot, PNG-encoded as a base64 data URL.

use anyhow::{Context, Result};
use base64::Engine;
use image::{Rgb, RgbImage};

/// Colour of the start dot (the appendix's "green dot").
pub const START_DOT: Rgb<u8> = Rgb([0, 255, 0]);

/// The Pure VLM system prompt asking for `n` waypoints (the appendix's `{N}`).
pub fn pure_vlm_system(n: usize) -> String {
    format!(
        r#"You act as the navigation policy of a robot. You see a TOP-DOWN (bird's-eye) VIEW of an indoor scene and read a natural-language instruction.

INPUTS
- Image: the TOP-DOWN VIEW, as RGB only; no obstacle mask is given.
- Text: (1) the instruction and (2) the robot's START in normalized image coordinates.

START (THE TEXT IS AUTHORITATIVE)
- The START is given in the text.
- A green dot may mark it in the image as well; if the two seem to disagree, use the START from the text.

NORMALIZED COORDINATES
- (0.00, 0.00) is the image's TOP-LEFT corner and (1.00, 1.00) its BOTTOM-RIGHT corner.
- x grows from left to right; y grows from top to bottom.
- Write every output coordinate with exactly 2 digits after the decimal point (for example 0.37).

TASK
Produce a smooth 2D trajectory that leads from START to a TARGET matching the instruction and keeps clear of the obstacles you can see in the RGB image.

READING THE MAP (RGB ONLY)
- Nothing in the image is colour-coded for traversability: decide yourself what is walkable and what is an obstacle from what you see (walls, furniture and other occupied structures, clutter, the edges of open floor).
- When unsure, stay on the safe side: go through open, connected floor and keep some distance from occupied structures.

GROUNDING THE INSTRUCTION
- Pick the target location on the map from the instruction.
- When the instruction names an object category (a chair, a table, ...), find a plausible instance of it in the image from its shape, position and context.
- When several instances could fit, choose the one most consistent with the instruction and the layout of the scene.

THE TARGET (ALWAYS ANSWER; NO FALLBACK)
- Always give a target whose (x, y) lies in [0.00, 1.00] x [0.00, 1.00].
- If you are not sure of the exact target, give your BEST GUESS anyway.
- Say how unsure you are in "notes" with a few plain ASCII words (for example "best guess").

THE TRAJECTORY (STRICT)
- Give exactly {n} waypoints.
- Waypoint 1 is the START (ideally identical; at most 0.02 away in L2 distance).
- Waypoint {n} is the TARGET (ideally identical; at most 0.02 away in L2 distance).
- Every waypoint satisfies 0.00 <= x <= 1.00 and 0.00 <= y <= 1.00.
- Do not put waypoints on obstacles you infer from the image.
- Keep the path smooth with gentle curvature; no zig-zags.

SPACING OF WAYPOINTS (A PREFERENCE)
- Space the waypoints roughly evenly where you can; avoiding collisions matters more.

OUTPUT (STRICT JSON, NOTHING ELSE)
Reply with ONE valid JSON object only: double quotes, no trailing commas, no text before or after it.

Schema:
{{
  "target": {{"name": "<string>", "x": <float>, "y": <float>}},
  "trajectory": [
    {{"x": <float>, "y": <float>}},
    ...
  ],
  "notes": "<at most 25 words; ASCII only; one line>"
}}

NOTES (STRICT)
- Use only letters, digits and spaces in "notes" (no punctuation).
- Include "best guess" when the target is uncertain.
- Include "conservative" when you are unsure where the obstacles are.
- Read "front" as the top of the image and "back" as the bottom."#
    )
}

/// The system prompt of the VLM in VLM+Planner: the target object and the obstacle boxes.
pub const PLANNER_VLM_SYSTEM: &str = r#"You look at a TOP-DOWN (bird's-eye) VIEW of an indoor scene to help a robot navigate.

INPUTS
- Image: the TOP-DOWN VIEW, as RGB only; no obstacle mask is given.
- Text: (1) the instruction.

NORMALIZED COORDINATES
- (0.00, 0.00) is the image's TOP-LEFT corner and (1.00, 1.00) its BOTTOM-RIGHT corner.
- x grows from left to right; y grows from top to bottom.
- Write every output coordinate with exactly 2 digits after the decimal point (for example 0.37).

TASK
For the navigation instruction, find:
1. The TARGET OBJECT the instruction refers to: its center, its bounding box, and the side of it the instruction asks for (left, right, top, bottom, or none).
2. The other objects that could block a path (obstacles), each with its center and bounding box.
3. When several objects could be the target, choose the one most consistent with the instruction and the layout of the scene.

Reply with valid JSON only, with exactly these keys:
{
    "target": {
        "name": "object_name",
        "center": [0.50, 0.70],
        "bbox": [0.40, 0.60, 0.60, 0.85],
        "direction": "left/right/top/bottom/none",
        "confidence": "high/medium/low"
    },
    "obstacles": [
        {"name": "obstacle1", "center": [0.30, 0.40], "bbox": [0.25, 0.32, 0.38, 0.48]},
        ...
    ],
    "notes": "<at most 25 words; ASCII only; one line>"
}

NOTES (STRICT)
- Every coordinate lies between 0.0 and 1.0.
- A bbox is [xmin, ymin, xmax, ymax] in normalized coordinates.
- Make sure xmin < xmax and ymin < ymax.
- When unsure, still give your best guess and set "confidence" to "low".
- Read "front" as the top of the image and "back" as the bottom."#;

/// The Pure VLM query: the instruction and the authoritative start (2 decimals, as the
/// coordinate system asks).
pub fn pure_vlm_user(instruction: &str, start: [f64; 2]) -> String {
    format!(
        "Instruction: {instruction}\nSTART: ({:.2}, {:.2})\nReturn the JSON object.",
        start[0], start[1]
    )
}

/// The VLM+Planner query: the instruction, asking for (i) the target and (ii) the obstacles.
pub fn planner_vlm_user(instruction: &str) -> String {
    format!(
        "Instruction: {instruction}\nReturn (i) the target object and (ii) the obstacle objects \
         as the JSON object."
    )
}

/// The reminder appended to the query of a retry after a malformed reply (`problem` says what
/// was wrong with it).
pub fn json_only_reminder(problem: &str) -> String {
    format!(
        "Your previous reply could not be used ({problem}). Reply again with ONLY the JSON \
         object of the required schema: no text before or after it, no code fences."
    )
}

/// `image` with a green dot of radius `max(2, 1.5 % of the longer side)` pixels at the
/// normalized point `start` (the appendix's query format).
pub fn with_start_dot(image: &RgbImage, start: [f64; 2]) -> RgbImage {
    let mut out = image.clone();
    let (w, h) = (out.width() as f64, out.height() as f64);
    let radius = (0.015 * w.max(h)).max(2.0);
    let (cx, cy) = (start[0] * w, start[1] * h);
    let (r0, r1) = (
        (cy - radius).floor().max(0.0) as u32,
        ((cy + radius).ceil().max(0.0) as u32).min(out.height()),
    );
    let (c0, c1) = (
        (cx - radius).floor().max(0.0) as u32,
        ((cx + radius).ceil().max(0.0) as u32).min(out.width()),
    );
    for y in r0..r1 {
        for x in c0..c1 {
            let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
            if dx * dx + dy * dy <= radius * radius {
                out.put_pixel(x, y, START_DOT);
            }
        }
    }
    out
}

/// `image` as a `data:image/png;base64,…` URL.
pub fn png_data_url(image: &RgbImage) -> Result<String> {
    let mut png = Vec::new();
    image
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .context("VLM query image: cannot encode PNG")?;
    Ok(format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(&png)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prompts_carry_the_appendix_requirements() {
        let p = pure_vlm_system(100);
        for want in [
            "exactly 100 waypoints",
            "Waypoint 100 is the TARGET",
            "green dot",
            "TOP-LEFT",
            "\"trajectory\"",
            "best guess",
            "conservative",
            "\"front\" as the top",
        ] {
            assert!(p.contains(want), "{want}");
        }
        for want in ["\"bbox\"", "\"direction\"", "\"obstacles\"", "xmin < xmax"] {
            assert!(PLANNER_VLM_SYSTEM.contains(want), "{want}");
        }
        assert_eq!(
            pure_vlm_user("go to the sofa", [0.123, 0.9]),
            "Instruction: go to the sofa\nSTART: (0.12, 0.90)\nReturn the JSON object."
        );
        assert!(json_only_reminder("not JSON").contains("ONLY the JSON"));
    }

    #[test]
    fn the_start_dot_is_green_at_the_start_and_the_url_decodes_to_the_png() {
        let img = RgbImage::from_pixel(100, 50, Rgb([10, 10, 10]));
        let dotted = with_start_dot(&img, [0.25, 0.5]);
        assert_eq!(*dotted.get_pixel(25, 25), START_DOT);
        assert_eq!(*dotted.get_pixel(10, 10), Rgb([10, 10, 10]));
        // A start on the border draws what fits.
        let edge = with_start_dot(&img, [1.0, 1.0]);
        assert_eq!(*edge.get_pixel(99, 49), START_DOT);
        let url = png_data_url(&dotted).unwrap();
        let b64 = url.strip_prefix("data:image/png;base64,").unwrap();
        let png = base64::engine::general_purpose::STANDARD
            .decode(b64)
            .unwrap();
        let back = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(back, dotted);
    }
}
