//! One closed-loop trial: at every replanning tick the world is rendered from the current poses,
//! the method turns (view, instruction, robot position) into a trajectory, the pure-pursuit
//! follower tracks the newest trajectory at the control rate, the base integrates its command,
//! the adversary reacts, and footprints, clearances, the dwell and the path length are recorded.

use std::time::Instant;

use anyhow::{Context, Result};
use image::RgbImage;
use ndarray::Array2;

use cofl_annotate::{AnnotateParams, Annotation, LabelMap, annotate};

use super::SimSettings;
use super::adversary::Adversary;
use super::follower::Follower;
use super::footprint;
use super::metrics::{DwellTracker, TrialRecord, on_target};
use super::protocol::{Case, TrialSpec};
use super::robot::DiffDrive;
use crate::methods::{Episode, Method};

/// Points of the reference trajectory handed to the oracles.
const REFERENCE_POINTS: usize = 101;
/// Frames kept for the picture of a trial: one per this many simulated seconds.
const FRAME_PERIOD_S: f64 = 1.0;

/// One recorded frame of a trial (with `--render`).
pub struct Frame {
    /// Simulated time, seconds.
    pub t: f64,
    /// The view the method saw.
    pub rgb: RgbImage,
    /// The plan it returned, world metres.
    pub plan: Vec<[f64; 2]>,
    /// The robot's pose then.
    pub robot: DiffDrive,
    /// The adversary's position then.
    pub adversary: Option<[f64; 2]>,
}

/// What a trial produced.
pub struct TrialOutput {
    /// Its record.
    pub record: TrialRecord,
    /// The robot's path, world metres, one point per control step.
    pub path: Vec<[f64; 2]>,
    /// The frames (empty unless frames were asked for).
    pub frames: Vec<Frame>,
    /// The step of deepest penetration, when it collided: (robot, adversary position).
    pub deepest: Option<(DiffDrive, Option<[f64; 2]>)>,
}

struct AnnotationCache {
    semantic: Option<Array2<u16>>,
    annotation: Option<Annotation>,
}

/// Run `spec` of `case` with `method`.
pub fn run_trial(
    method: &mut dyn Method,
    case: &Case,
    spec: &TrialSpec,
    labels: &LabelMap,
    params: &AnnotateParams,
    s: &SimSettings,
    keep_frames: bool,
) -> Result<TrialOutput> {
    let world = &case.world;
    let dt = 1.0 / s.control_hz;
    let replan_every = ((s.control_hz / s.replan_hz).round() as usize).max(1);
    let max_steps = (s.time_limit_s * s.control_hz).round() as usize;
    let mut robot = DiffDrive::new(spec.start, s.limits);
    let mut adversary = case.adversary.map(|(p, a)| Adversary::new(p, a));
    let mut cache = AnnotationCache {
        semantic: None,
        annotation: None,
    };
    let mut episode: Option<Episode> = None;
    let mut plan: Vec<[f64; 2]> = Vec::new();
    let mut pending: Vec<(usize, Vec<[f64; 2]>)> = Vec::new();
    let mut dwell = DwellTracker::default();
    let mut follower = Follower::new(s.follower);
    let (mut path, mut frames) = (vec![robot.pose.position()], Vec::new());
    let (mut latency_sum, mut render_sum, mut replans) = (0.0, 0.0, 0usize);
    let (mut pl, mut min_clear, mut max_depth) = (0.0, f64::INFINITY, 0.0f64);
    let mut deepest = None;
    let mut final_dwell = None;
    let mut next_frame_t = 0.0;
    let mut steps = 0;
    for k in 0..max_steps {
        let t = k as f64 * dt;
        if k % replan_every == 0 {
            let obs = world.observe(&robot, adversary.as_ref(), s.body, s.view);
            render_sum += obs.render_ms;
            let t0 = Instant::now();
            let start = world.normalized_from_world(robot.pose.position());
            let start = [start[0].clamp(0.0, 1.0), start[1].clamp(0.0, 1.0)];
            if cache.semantic.as_ref() != Some(&obs.semantic) {
                // The oracles read the annotation of what the camera sees now; when the adversary
                // covers the target the last annotation stands.
                match annotate(&obs.semantic.view(), labels, &spec.target, params) {
                    Ok(a) => cache.annotation = Some(a),
                    Err(e) if cache.annotation.is_none() => {
                        return Err(e).with_context(|| format!("{}: annotating the view", case.id));
                    }
                    Err(_) => {}
                }
                cache.semantic = Some(obs.semantic.clone());
                episode = None;
            }
            let ann = cache.annotation.as_ref().context("no annotation")?;
            let reference: Vec<[f64; 2]> = ann
                .trajectory_from(start, REFERENCE_POINTS)?
                .points
                .iter()
                .map(|p| [f64::from(p[0]), f64::from(p[1])])
                .collect();
            let ep = match episode.as_mut() {
                Some(ep) => {
                    ep.image = obs.rgb;
                    ep.start = start;
                    ep.reference = reference;
                    ep
                }
                None => episode.insert(Episode {
                    id: format!("{}/{}", case.id, spec.index),
                    section: "top_down".into(),
                    image: obs.rgb,
                    instruction: spec.instruction.clone(),
                    start,
                    reference,
                    semantic: obs.semantic,
                    annotation: ann.clone(),
                    obstacles: ann.free.mapv(|f| !f),
                }),
            };
            let out = method
                .run(ep)
                .with_context(|| format!("method {} in {}", method.name(), case.id))?;
            let new_plan: Vec<[f64; 2]> = out
                .trajectory
                .iter()
                .filter_map(|&n| world.world_from_normalized(n))
                .collect();
            let latency_ms = t0.elapsed().as_secs_f64() * 1e3;
            latency_sum += latency_ms;
            replans += 1;
            let delay = if s.charge_latency {
                (latency_ms * 1e-3 * s.control_hz).ceil() as usize
            } else {
                0
            };
            if keep_frames && t + 1e-9 >= next_frame_t {
                frames.push(Frame {
                    t,
                    rgb: ep.image.clone(),
                    plan: new_plan.clone(),
                    robot,
                    adversary: adversary.as_ref().map(|a| a.position),
                });
                next_frame_t += FRAME_PERIOD_S;
            }
            pending.push((k + delay, new_plan));
        }
        if let Some(i) = pending.iter().rposition(|(at, _)| *at <= k) {
            plan = pending[i].1.clone();
            pending.drain(..=i);
        }
        let (v, w) = follower.command(&robot, &plan);
        let before = robot.pose.position();
        robot.step(v, w, dt);
        let moved = adversary
            .as_mut()
            .is_some_and(|a| a.step(robot.pose.position(), &plan, dt));
        let now = robot.pose.position();
        pl += (now[0] - before[0]).hypot(now[1] - before[1]);
        path.push(now);
        steps = k + 1;
        // Contacts with the static footprints (the target aside: the goal band lies against it,
        // so every approach ends touching it) and the adversary.
        let body = robot.footprint();
        let (mut clear, mut depth) = world.contact(&body, Some(case.target.object));
        if let Some(a) = &adversary {
            let ap = a.footprint();
            let d = footprint::penetration_depth(&body, &ap);
            if d > 0.0 {
                depth = depth.max(d);
                clear = 0.0;
            } else {
                clear = clear.min(footprint::clearance(&body, &ap));
            }
        }
        min_clear = f64::min(min_clear, clear);
        if depth > max_depth {
            max_depth = depth;
            deepest = Some((robot, adversary.as_ref().map(|a| a.position)));
        }
        let t_now = (k + 1) as f64 * dt;
        if moved {
            dwell.reset();
        }
        if let Some(d) = dwell.update(t_now, now, robot.v) {
            if !adversary.as_ref().is_some_and(Adversary::is_moving) {
                final_dwell = Some(d);
                break;
            }
        }
    }
    let tgt = &case.target;
    let final_position = final_dwell.map_or(robot.pose.position(), |d| d.position);
    let ok =
        final_dwell.is_some_and(|d| on_target(d.position, &tgt.polygon, tgt.center, spec.side));
    let collided = max_depth > 0.0;
    Ok(TrialOutput {
        record: TrialRecord {
            method: method.name().to_string(),
            case: case.id.clone(),
            trial: spec.index,
            instruction: spec.instruction.clone(),
            on_target: ok,
            collided,
            penetration_m: max_depth,
            min_clearance_m: if collided { 0.0 } else { min_clear },
            tts_s: ok.then(|| final_dwell.map(|d| d.since)).flatten(),
            path_length_m: pl,
            duration_s: steps as f64 * dt,
            final_position,
            final_distance_m: footprint::point_distance(final_position, &tgt.polygon),
            latency_ms: latency_sum / replans.max(1) as f64,
            replans,
            render_ms: render_sum / replans.max(1) as f64,
        },
        path,
        frames,
        deepest,
    })
}
