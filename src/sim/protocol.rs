//! The paper's real-robot protocols on a simulated room.
//!
//! - **E1** (no extra obstacles): four targets of the room, cases C1–C4, each with the five
//!   direction commands left / right / front / back / none (trial `k` takes command `k mod 5`).
//!   C1–C3 take three distinct categories with one instance in view (largest footprint first);
//!   C4 takes one of two or more instances of a category (language disambiguation, like the
//!   paper's chair pair) when the room has such a category.
//! - **E2** (with obstacles): one target (a chair when the room has one), no direction command,
//!   the most open drawn start at least 2 m from it; C5–C7 add static obstacle layouts on the straight line from the
//!   start to the target (A: one box at the midpoint; B: two boxes offset to either side, a
//!   slalom; C: a 1 m barrier across the line), C8 a reactive adversary waiting beside the
//!   line's midpoint ([`super::adversary`]). Trials of an E2 case differ by a seeded jitter of the
//!   start pose (±0.1 m, ±0.3 rad).
//!
//! Starts are drawn (seeded) in the room with the disc circumscribing the robot's footprint at least
//! 0.25 m from every obstacle, reachable in the annotation of the target, and at least 1.5 m from the target.

use anyhow::{Context, Result, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use cofl_annotate::goal::find_instances;
use cofl_annotate::{
    AnnotateParams, Annotation, LabelMap, Side, TargetSpec, annotate, vocabulary_for,
};
use cofl_data::scene::{Object, Scene, Shape};

use super::adversary::AdversarySettings;
use super::footprint::{self, Polygon, rectangle};
use super::robot::{Pose, ROBOT_LENGTH_M, ROBOT_WIDTH_M};
use super::world::{LABEL_MISC, World};

/// E1 or E2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Without obstacles: C1–C4.
    E1,
    /// With obstacles: C5–C8.
    E2,
}

impl std::str::FromStr for Protocol {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "e1" => Ok(Self::E1),
            "e2" => Ok(Self::E2),
            _ => bail!("--protocol {s:?}: expected e1 or e2"),
        }
    }
}

impl Protocol {
    /// The table's setting label.
    pub fn label(self) -> &'static str {
        match self {
            Self::E1 => "E1: W/O Obstacles",
            Self::E2 => "E2: With Obstacles",
        }
    }
}

/// The five direction commands of E1, in trial order.
pub const DIRECTIONS: [Option<Side>; 5] = [
    Some(Side::Left),
    Some(Side::Right),
    Some(Side::Top),
    Some(Side::Bottom),
    None,
];

/// Clearance of a start's circumscribed disc from every obstacle, metres.
const START_MARGIN_M: f64 = 0.25;

/// A target of the room.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    /// Index into the scene's objects.
    pub object: usize,
    /// Category.
    pub category: String,
    /// Instance index in the static view's semantic map.
    pub instance: usize,
    /// Centroids of every instance of the category in the view (for the instruction's descriptor).
    pub centroids: Vec<[f64; 2]>,
    /// Its footprint.
    pub polygon: Polygon,
    /// Its centre.
    pub center: [f64; 2],
}

/// One trial to run.
#[derive(Debug, Clone)]
pub struct TrialSpec {
    /// Trial index within the case.
    pub index: usize,
    /// The instruction.
    pub instruction: String,
    /// The annotation target (category, instance, side).
    pub target: TargetSpec,
    /// The commanded side.
    pub side: Option<Side>,
    /// Start pose.
    pub start: Pose,
}

/// One case: a world (layout), a target, an optional adversary and its trials.
pub struct Case {
    /// `C1` … `C8`.
    pub id: String,
    /// The table's case label.
    pub label: String,
    /// The world of its layout.
    pub world: World,
    /// The target.
    pub target: Target,
    /// The adversary's start and settings (C8).
    pub adversary: Option<([f64; 2], AdversarySettings)>,
    /// The trials.
    pub trials: Vec<TrialSpec>,
}

/// What the protocol builder needs.
pub struct ProtocolSetup<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// The room.
    pub room: usize,
    /// View side, pixels.
    pub size: u32,
    /// Seed of renders, starts and instructions.
    pub seed: u64,
    /// Trials per case.
    pub trials: usize,
    /// The label map (mpcat40).
    pub labels: &'a LabelMap,
    /// Annotation parameters.
    pub annotate: &'a AnnotateParams,
    /// The adversary's settings.
    pub adversary: AdversarySettings,
}

fn rng(seed: u64, a: u64, b: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(
        seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xC2B2_AE3D_27D4_EB4F),
    )
}

/// The room's target candidates in the static view, largest footprint first.
pub fn targets_in_view(world: &World, labels: &LabelMap) -> Result<Vec<Target>> {
    let vocab = vocabulary_for(labels)?;
    let (_, semantic) = world.static_view();
    let sem = semantic.view();
    let mut out = Vec::new();
    for (i, o) in world.scene.objects.iter().enumerate() {
        if o.room != world.room || !vocab.contains(&o.category) {
            continue;
        }
        if !labels.get(u32::from(o.label)).is_some_and(|e| e.targetable) {
            continue;
        }
        let Ok((_, instances, _)) = find_instances(&sem, labels, &o.category) else {
            continue;
        };
        // The instance under the object's centre (the nearest centroid among those whose box
        // holds the centre's pixel).
        let c = world.normalized_from_world(o.center);
        let (h, w) = sem.dim();
        let (col, row) = ((c[0] * w as f64) as usize, (c[1] * h as f64) as usize);
        let hit = instances.iter().find(|inst| {
            let b = inst.bbox;
            (b[0]..=b[2]).contains(&row) && (b[1]..=b[3]).contains(&col) && inst.pixel_count >= 40
        });
        let Some(inst) = hit else {
            continue;
        };
        out.push(Target {
            object: i,
            category: o.category.clone(),
            instance: inst.index,
            centroids: instances.iter().map(|i| i.centroid).collect(),
            polygon: footprint::object_footprint(o),
            center: o.center,
        });
    }
    let area = |t: &Target| {
        let b = footprint::bounds(&t.polygon);
        (b[2] - b[0]) * (b[3] - b[1])
    };
    out.sort_by(|a, b| area(b).total_cmp(&area(a)));
    // One target per instance.
    let mut seen = Vec::new();
    out.retain(|t| {
        let k = (t.category.clone(), t.instance);
        let fresh = !seen.contains(&k);
        seen.push(k);
        fresh
    });
    Ok(out)
}

fn instruction(
    labels: &LabelMap,
    t: &Target,
    side: Option<Side>,
    rng: &mut ChaCha8Rng,
) -> Result<String> {
    let vocab = vocabulary_for(labels)?;
    Ok(cofl_annotate::instruction::synthesize(
        &vocab,
        &t.category,
        &t.centroids,
        t.instance,
        side,
        rng,
    )?
    .text)
}

fn spec(t: &Target, side: Option<Side>) -> TargetSpec {
    TargetSpec {
        category: t.category.clone(),
        instance: Some(t.instance),
        side,
    }
}

/// The annotation of `target` on the world's static view.
pub fn annotate_static(
    world: &World,
    setup: &ProtocolSetup,
    target: &TargetSpec,
) -> Result<Annotation> {
    let (_, sem) = world.static_view();
    Ok(annotate(&sem.view(), setup.labels, target, setup.annotate)?)
}

/// Whether the robot, at any heading, stands at `p` clear of every obstacle by `margin` and
/// inside the room.
fn free_pose(world: &World, p: [f64; 2], margin: f64) -> bool {
    let r = 0.5 * ROBOT_LENGTH_M.hypot(ROBOT_WIDTH_M);
    let b = world.room_bounds();
    if p[0] - r < b[0] || p[0] + r > b[2] || p[1] - r < b[1] || p[1] + r > b[3] {
        return false;
    }
    let disc = rectangle(p, 0.0, 2.0 * r, 2.0 * r);
    world
        .obstacles
        .iter()
        .all(|o| footprint::clearance(&disc, &o.polygon) >= margin)
}

fn reachable(world: &World, ann: &Annotation, p: [f64; 2]) -> bool {
    let n = world.normalized_from_world(p);
    if !(n[0] > 0.0 && n[0] < 1.0 && n[1] > 0.0 && n[1] < 1.0) {
        return false;
    }
    let (h, w) = ann.shape();
    let cell = ((n[1] * h as f64) as usize, (n[0] * w as f64) as usize);
    ann.is_reachable(cell)
}

/// Up to `n` start positions for `target`, drawn in the room (see the module docs).
fn draw_starts(
    world: &World,
    ann: &Annotation,
    target: &Target,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<[f64; 2]> {
    let b = world.room_bounds();
    let mut out = Vec::new();
    for min_d in [1.5, 1.0] {
        for _ in 0..4000 {
            if out.len() >= n {
                return out;
            }
            let p = [rng.random_range(b[0]..b[2]), rng.random_range(b[1]..b[3])];
            if footprint::point_distance(p, &target.polygon) >= min_d
                && free_pose(world, p, START_MARGIN_M)
                && reachable(world, ann, p)
            {
                out.push(p);
            }
        }
    }
    out
}

/// The cases of `protocol` on the setup's room.
pub fn build_cases(protocol: Protocol, setup: &ProtocolSetup) -> Result<Vec<Case>> {
    let world = World::new(setup.scene.clone(), setup.room, setup.size, setup.seed);
    let targets = targets_in_view(&world, setup.labels)?;
    if targets.is_empty() {
        bail!(
            "{}: room {} has no targetable object in view (--room)",
            setup.scene.id,
            setup.room
        );
    }
    match protocol {
        Protocol::E1 => e1_cases(world, targets, setup),
        Protocol::E2 => e2_cases(world, targets, setup),
    }
}

fn e1_targets(targets: Vec<Target>) -> Vec<Target> {
    let count = |c: &str| targets.iter().filter(|t| t.category == c).count();
    let mut chosen: Vec<Target> = Vec::new();
    for t in &targets {
        if chosen.len() < 3
            && count(&t.category) == 1
            && !chosen.iter().any(|c| c.category == t.category)
        {
            chosen.push(t.clone());
        }
    }
    // C4: disambiguation among instances of one category, else any other target.
    let pair = targets
        .iter()
        .find(|t| count(&t.category) >= 2 && !chosen.iter().any(|c| c.category == t.category));
    let rest = targets
        .iter()
        .find(|t| !chosen.iter().any(|c| c.object == t.object));
    if let Some(t) = pair.or(rest) {
        chosen.push(t.clone());
    }
    for t in &targets {
        if chosen.len() >= 4 {
            break;
        }
        if !chosen.iter().any(|c| c.object == t.object) {
            chosen.push(t.clone());
        }
    }
    chosen
}

/// The annotations of `t` for the five direction commands, when every side has its own goal
/// band (no fallback to the single pixel nearest the centroid, which can lie in a pocket).
fn e1_annotations(world: &World, setup: &ProtocolSetup, t: &Target) -> Option<Vec<Annotation>> {
    DIRECTIONS
        .iter()
        .map(|&side| {
            let ann = annotate_static(world, setup, &spec(t, side)).ok()?;
            (side.is_none() || ann.goal.fallback_count() == 0).then_some(ann)
        })
        .collect()
}

fn e1_cases(world: World, targets: Vec<Target>, setup: &ProtocolSetup) -> Result<Vec<Case>> {
    let feasible: Vec<Target> = targets
        .into_iter()
        .filter(|t| e1_annotations(&world, setup, t).is_some())
        .collect();
    if feasible.is_empty() {
        bail!(
            "{} room {}: no target with a goal band on all four sides (--room)",
            setup.scene.id,
            setup.room
        );
    }
    let chosen = e1_targets(feasible);
    let mut cases = Vec::new();
    for (ci, t) in chosen.iter().enumerate() {
        let id = format!("C{}", ci + 1);
        let anns = e1_annotations(&world, setup, t).context("annotations")?;
        let mut r = rng(setup.seed, 1, ci as u64);
        let mut trials = Vec::new();
        for k in 0..setup.trials {
            let side = DIRECTIONS[k % DIRECTIONS.len()];
            let ann = &anns[k % DIRECTIONS.len()];
            let p = *draw_starts(&world, ann, t, 1, &mut r)
                .first()
                .with_context(|| {
                    format!(
                        "{} room {}: no free start for the {} (--room)",
                        setup.scene.id, setup.room, t.category
                    )
                })?;
            trials.push(TrialSpec {
                index: k,
                instruction: instruction(setup.labels, t, side, &mut r)?,
                target: spec(t, side),
                side,
                start: Pose {
                    x: p[0],
                    y: p[1],
                    theta: r.random_range(-std::f64::consts::PI..std::f64::consts::PI),
                },
            });
        }
        let label = if ci == 3 && t.centroids.len() >= 2 {
            format!("Target = {} (language disambiguation)", t.category)
        } else {
            format!("Target = {}", t.category)
        };
        cases.push(Case {
            id,
            label,
            world: world.clone(),
            target: t.clone(),
            adversary: None,
            trials,
        });
    }
    Ok(cases)
}

fn misc_box(center: [f64; 2], half: [f64; 2], yaw: f64, room: usize) -> Object {
    Object {
        label: LABEL_MISC,
        category: "misc".into(),
        center,
        half,
        yaw,
        height: 0.45,
        shape: Shape::Box,
        color: [176, 132, 84],
        room,
        details: Vec::new(),
    }
}

fn e2_cases(world: World, targets: Vec<Target>, setup: &ProtocolSetup) -> Result<Vec<Case>> {
    let t = targets
        .iter()
        .find(|t| t.category == "chair")
        .unwrap_or(&targets[0])
        .clone();
    let ann = annotate_static(&world, setup, &spec(&t, None))?;
    let mut r = rng(setup.seed, 2, 0);
    let starts = draw_starts(&world, &ann, &t, 64, &mut r);
    // The start: the most open of the drawn starts at least 2 m from the target (else the
    // farthest), so that the layouts have room between it and the target.
    let dist = |p: &[f64; 2]| footprint::point_distance(*p, &t.polygon);
    let openness = |p: &[f64; 2]| {
        let disc = rectangle(*p, 0.0, 0.65, 0.65);
        world
            .obstacles
            .iter()
            .map(|o| footprint::clearance(&disc, &o.polygon))
            .fold(f64::INFINITY, f64::min)
    };
    let far: Vec<[f64; 2]> = starts.iter().copied().filter(|p| dist(p) >= 2.0).collect();
    let start = if far.is_empty() {
        starts
            .iter()
            .copied()
            .max_by(|a, b| dist(a).total_cmp(&dist(b)))
    } else {
        far.into_iter()
            .max_by(|a, b| openness(a).total_cmp(&openness(b)))
    }
    .with_context(|| {
        format!(
            "{} room {}: no free start for the {} (--room)",
            setup.scene.id, setup.room, t.category
        )
    })?;
    let (dx, dy) = (t.center[0] - start[0], t.center[1] - start[1]);
    let len = dx.hypot(dy).max(1e-6);
    let (ux, uy) = (dx / len, dy / len);
    let (nx, ny) = (-uy, ux);
    let yaw = uy.atan2(ux);
    let reach = (len - footprint::point_distance(start, &t.polygon)).max(0.0);
    let along = |f: f64, off: f64| {
        let s = f * (len - reach);
        [start[0] + ux * s + nx * off, start[1] + uy * s + ny * off]
    };
    let room = world.room;
    let layouts: [(&str, Vec<Object>); 3] = [
        (
            "Static layout A",
            vec![misc_box(along(0.5, 0.0), [0.22, 0.22], yaw, room)],
        ),
        (
            "Static layout B",
            vec![
                misc_box(along(0.35, 0.3), [0.2, 0.2], yaw, room),
                misc_box(along(0.7, -0.3), [0.2, 0.2], yaw, room),
            ],
        ),
        (
            "Static layout C",
            vec![misc_box(along(0.5, 0.25), [0.12, 0.5], yaw, room)],
        ),
    ];
    let category = t.category.clone();
    let mut cases = Vec::new();
    for (li, (name, boxes)) in layouts.into_iter().enumerate() {
        let mut scene = world.scene.clone();
        for b in boxes {
            // Keep an obstacle only where it leaves the start and the target clear.
            let p = footprint::object_footprint(&b);
            let robot_at_start = rectangle(start, 0.0, 1.0, 1.0);
            let clear_of_start = footprint::clearance(&p, &robot_at_start) > 0.1;
            let clear_of_target = footprint::clearance(&p, &t.polygon) > 0.4;
            let clear_of_objects = world
                .obstacles
                .iter()
                .all(|o| !footprint::intersects(&p, &o.polygon));
            if clear_of_start && clear_of_target && clear_of_objects {
                scene.objects.push(b);
            }
        }
        let w = World::new(scene, room, setup.size, setup.seed);
        let ann = annotate_static(&w, setup, &spec(&t, None))?;
        if !reachable(&w, &ann, start) {
            bail!(
                "{} room {}: layout {} blocks the way to the {} (--room)",
                setup.scene.id,
                setup.room,
                name,
                t.category
            );
        }
        cases.push(e2_case(
            format!("C{}", 5 + li),
            format!("Target = {category}, {name}"),
            w,
            &t,
            None,
            start,
            setup,
            li,
        )?);
    }
    // C8: the adversary waits beside the midpoint, on the side with room for it.
    let adv = [1.1, -1.1, 0.8, -0.8, 0.5, -0.5]
        .iter()
        .map(|&off| along(0.5, off))
        .find(|&p| {
            let a = rectangle(p, 0.0, setup.adversary.side_m, setup.adversary.side_m);
            world
                .obstacles
                .iter()
                .all(|o| footprint::clearance(&a, &o.polygon) > 0.05)
                && footprint::clearance(&a, &rectangle(start, 0.0, 1.0, 1.0)) > 0.1
        })
        .unwrap_or(along(0.5, 1.1));
    cases.push(e2_case(
        "C8".into(),
        format!("Target = {category}, Reactive adversary"),
        world,
        &t,
        Some((adv, setup.adversary)),
        start,
        setup,
        3,
    )?);
    Ok(cases)
}

#[allow(clippy::too_many_arguments)]
fn e2_case(
    id: String,
    label: String,
    world: World,
    t: &Target,
    adversary: Option<([f64; 2], AdversarySettings)>,
    start: [f64; 2],
    setup: &ProtocolSetup,
    li: usize,
) -> Result<Case> {
    let mut r = rng(setup.seed, 3, li as u64);
    let facing = (t.center[1] - start[1]).atan2(t.center[0] - start[0]);
    let mut trials = Vec::new();
    for k in 0..setup.trials {
        let mut p = start;
        if k > 0 {
            for _ in 0..50 {
                let q = [
                    start[0] + r.random_range(-0.1..0.1),
                    start[1] + r.random_range(-0.1..0.1),
                ];
                if free_pose(&world, q, 0.05) {
                    p = q;
                    break;
                }
            }
        }
        let theta = if k > 0 {
            facing + r.random_range(-0.3..0.3)
        } else {
            facing
        };
        trials.push(TrialSpec {
            index: k,
            instruction: instruction(setup.labels, t, None, &mut r)?,
            target: spec(t, None),
            side: None,
            start: Pose {
                x: p[0],
                y: p[1],
                theta,
            },
        });
    }
    Ok(Case {
        id,
        label,
        world,
        target: t.clone(),
        adversary,
        trials,
    })
}
