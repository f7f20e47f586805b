//! The picture of a trial (`cofl sim --render`): a strip of views at evenly spaced instants, each
//! with the robot's path so far (white), the method's newest trajectory (orange), the target's
//! footprint (green) and the robot's outline (cyan), and a last panel with the whole path
//! coloured by elapsed time (viridis) and, in a collided trial, the deepest-penetration pose
//! outlined in red.

use image::{Rgb, RgbImage};

use super::footprint::rectangle;
use super::robot::{ROBOT_LENGTH_M, ROBOT_WIDTH_M};
use super::trial::TrialOutput;
use super::world::World;

/// Panels of a strip besides the last one.
pub const STRIP_FRAMES: usize = 5;

const WHITE: [u8; 3] = [255, 255, 255];
const ORANGE: [u8; 3] = [255, 140, 0];
const GREEN: [u8; 3] = [40, 220, 80];
const CYAN: [u8; 3] = [0, 220, 255];
const RED: [u8; 3] = [255, 30, 30];

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

/// A line between pixel points `a` and `b`.
pub fn draw_line(img: &mut RgbImage, a: [f64; 2], b: [f64; 2], c: [u8; 3]) {
    if !(a[0].is_finite() && a[1].is_finite() && b[0].is_finite() && b[1].is_finite()) {
        return;
    }
    let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).clamp(1, 4096);
    for i in 0..=n {
        let f = i as f64 / n as f64;
        let x = a[0] + f * (b[0] - a[0]);
        let y = a[1] + f * (b[1] - a[1]);
        put(img, x.floor() as i64, y.floor() as i64, c);
    }
}

fn px(world: &World, p: [f64; 2]) -> [f64; 2] {
    let n = world.normalized_from_world(p);
    let s = f64::from(world.size());
    [n[0] * s, n[1] * s]
}

fn polyline(img: &mut RgbImage, world: &World, pts: &[[f64; 2]], c: [u8; 3]) {
    for w in pts.windows(2) {
        draw_line(img, px(world, w[0]), px(world, w[1]), c);
    }
}

fn outline(img: &mut RgbImage, world: &World, poly: &[[f64; 2]], c: [u8; 3]) {
    let mut closed = poly.to_vec();
    if let Some(&f) = poly.first() {
        closed.push(f);
    }
    polyline(img, world, &closed, c);
}

/// The strip of `trial` in `world` (needs its frames); `None` when it has none.
pub fn trial_strip(
    world: &World,
    target: &[[f64; 2]],
    trial: &TrialOutput,
    dt: f64,
) -> Option<RgbImage> {
    let frames = &trial.frames;
    let first = frames.first()?;
    let (w, h) = (first.rgb.width(), first.rgb.height());
    let picks: Vec<usize> = if frames.len() <= STRIP_FRAMES {
        (0..frames.len()).collect()
    } else {
        (0..STRIP_FRAMES)
            .map(|i| i * (frames.len() - 1) / (STRIP_FRAMES - 1))
            .collect()
    };
    let panels = picks.len() as u32 + 1;
    let mut strip = RgbImage::new(w * panels + 2 * (panels - 1), h);
    for (slot, &i) in picks.iter().enumerate() {
        let f = &frames[i];
        let mut img = f.rgb.clone();
        let upto = ((f.t / dt).round() as usize + 1).min(trial.path.len());
        outline(&mut img, world, target, GREEN);
        polyline(&mut img, world, &trial.path[..upto], WHITE);
        polyline(&mut img, world, &f.plan, ORANGE);
        outline(&mut img, world, &f.robot.footprint(), CYAN);
        if let Some(a) = f.adversary {
            outline(&mut img, world, &rectangle(a, 0.0, 0.4, 0.4), ORANGE);
        }
        image::imageops::replace(&mut strip, &img, i64::from(slot as u32 * (w + 2)), 0);
    }
    // The last panel: the static view, the whole path by time, the deepest contact in red.
    let (base, _) = world.static_view();
    let mut img = base.clone();
    outline(&mut img, world, target, GREEN);
    let n = trial.path.len().max(2) - 1;
    for (k, seg) in trial.path.windows(2).enumerate() {
        let c = crate::render::viridis(k as f32 / n as f32);
        draw_line(&mut img, px(world, seg[0]), px(world, seg[1]), c);
    }
    if let Some((robot, adv)) = &trial.deepest {
        outline(&mut img, world, &robot.footprint(), RED);
        if let Some(a) = adv {
            outline(&mut img, world, &rectangle(*a, 0.0, 0.4, 0.4), ORANGE);
        }
    } else if let Some(&end) = trial.path.last() {
        let theta = frames.last().map_or(0.0, |f| f.robot.pose.theta);
        outline(
            &mut img,
            world,
            &rectangle(end, theta, ROBOT_LENGTH_M, ROBOT_WIDTH_M),
            CYAN,
        );
    }
    image::imageops::replace(&mut strip, &img, i64::from((panels - 1) * (w + 2)), 0);
    Some(strip)
}
