//! The simulated world: one room of a `cofl-data` scene (metric, with object and wall
//! footprints), its calibrated top-down camera, and the view re-rendered at every control step
//! from the current poses of the robot and the adversary, with the robot's body drawn into the
//! image (or blur-masked, as the paper's deployment does).
//!
//! Two ways to render a step, chosen by [`ViewMode`]:
//! - `composite` (default): the static room (furniture and the layout's static obstacles) is
//!   raymarched once per layout; each step copies it and draws what moved — the robot's body and
//!   the adversary — as their top faces projected through the camera (`Camera::project` at their
//!   heights) over their floor footprints. The semantic map gets the adversary's label.
//! - `raymarch`: each step inserts the robot and the adversary into the scene as objects,
//!   rebuilds the height field and raymarches the whole view (shadows included). It is what
//!   `composite` approximates and is far slower (SIMULATION.md gives both times).
//!
//! The robot's body is never an obstacle in the semantic map the oracles read (it is where the
//! robot is, not something it must avoid).

use std::time::Instant;

use image::{Rgb, RgbImage};
use ndarray::Array2;
use serde::{Deserialize, Serialize};

use cofl_data::render::{
    Camera, HeightField, HeightFieldConfig, LABEL_FLOOR, RenderConfig, look_at_region, render_view,
};
use cofl_data::scene::{Object, Scene, Shape};

use super::adversary::Adversary;
use super::footprint::{self, Polygon};
use super::robot::{DiffDrive, ROBOT_LENGTH_M, ROBOT_WIDTH_M};

/// mpcat40 `misc`: the label of the added obstacles and of the adversary (an obstacle, never a
/// target).
pub const LABEL_MISC: u16 = 40;
/// mpcat40 `unlabeled`: the robot's label while raymarched (replaced by floor afterwards).
const LABEL_ROBOT: u16 = 41;
/// Height of the robot's top face, metres.
pub const ROBOT_HEIGHT_M: f64 = 0.3;
/// Height of the adversary, metres.
pub const ADVERSARY_HEIGHT_M: f64 = 0.35;
const ROBOT_RGB: [u8; 3] = [58, 60, 72];
const ROBOT_FRONT_RGB: [u8; 3] = [240, 200, 40];
const ADVERSARY_RGB: [u8; 3] = [230, 110, 30];

/// Whether the robot's body shows in the view.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BodyMode {
    /// The bounding box of the body is blurred (the paper's robot-body blur mask; default).
    #[default]
    Masked,
    /// The body is drawn as it is.
    Visible,
}

/// How a step's view is rendered (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViewMode {
    /// Static room raymarched once, moving bodies drawn over it (default).
    #[default]
    Composite,
    /// The whole view raymarched every step.
    Raymarch,
}

impl std::str::FromStr for BodyMode {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Self> {
        match s {
            "masked" => Ok(Self::Masked),
            "visible" => Ok(Self::Visible),
            _ => anyhow::bail!("--robot-body {s:?}: expected masked or visible"),
        }
    }
}

impl std::str::FromStr for ViewMode {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Self> {
        match s {
            "composite" => Ok(Self::Composite),
            "raymarch" => Ok(Self::Raymarch),
            _ => anyhow::bail!("--view {s:?}: expected composite or raymarch"),
        }
    }
}

/// A static collision footprint.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    /// What it is (`chair`, `wall`, `misc`, …).
    pub name: String,
    /// Its footprint, world metres.
    pub polygon: Polygon,
    /// Its index in the scene's objects (`None` for walls).
    pub object: Option<usize>,
}

/// One observation: the view and its semantic map.
pub struct Observation {
    /// The top-down view.
    pub rgb: RgbImage,
    /// The semantic map in the same frame.
    pub semantic: Array2<u16>,
    /// Milliseconds spent rendering it.
    pub render_ms: f64,
}

/// The world of one layout: the scene (with the layout's static obstacles), the room, the camera,
/// the static render and the static footprints.
#[derive(Clone)]
pub struct World {
    /// The scene, static obstacles included.
    pub scene: Scene,
    /// The room the robot drives in.
    pub room: usize,
    /// The region the camera frames, `[x0, y0, x1, y1]` metres.
    pub region: [f64; 4],
    /// The top-down camera.
    pub camera: Camera,
    /// The static footprints (objects and walls near the region).
    pub obstacles: Vec<Obstacle>,
    render: RenderConfig,
    render_seed: u64,
    hf_cfg: HeightFieldConfig,
    base_rgb: RgbImage,
    base_semantic: Array2<u16>,
}

/// The margin around a room that its view frames, metres (the dataset's default).
pub const REGION_MARGIN_M: f64 = 0.3;

impl World {
    /// The world of `scene`'s room `room`, its view `size` pixels square, the static render
    /// deterministic in `render_seed`.
    pub fn new(scene: Scene, room: usize, size: u32, render_seed: u64) -> Self {
        let region = scene.region_bounds(room, REGION_MARGIN_M);
        let render = RenderConfig {
            size,
            ..RenderConfig::default()
        };
        let camera = look_at_region(region, 90.0, 0.0, size, render.topdown_fov_deg);
        let hf_cfg = HeightFieldConfig::default();
        let hf = HeightField::build(&scene, &hf_cfg);
        let base = render_view(&scene, &hf, &camera, &render, render_seed);
        let grow = 1.0;
        let near = |b: [f64; 4]| {
            b[2] >= region[0] - grow
                && b[0] <= region[2] + grow
                && b[3] >= region[1] - grow
                && b[1] <= region[3] + grow
        };
        let mut obstacles = Vec::new();
        for (i, o) in scene.objects.iter().enumerate() {
            let p = footprint::object_footprint(o);
            if near(footprint::bounds(&p)) {
                obstacles.push(Obstacle {
                    name: o.category.clone(),
                    polygon: p,
                    object: Some(i),
                });
            }
        }
        for w in &scene.walls {
            let p = footprint::wall_footprint(w);
            if near(footprint::bounds(&p)) {
                obstacles.push(Obstacle {
                    name: "wall".into(),
                    polygon: p,
                    object: None,
                });
            }
        }
        Self {
            scene,
            room,
            region,
            camera,
            obstacles,
            render,
            render_seed,
            hf_cfg,
            base_rgb: base.rgb,
            base_semantic: base.semantic,
        }
    }

    /// The view's side in pixels.
    pub fn size(&self) -> u32 {
        self.render.size
    }

    /// The static view (no robot, no adversary) and its semantic map.
    pub fn static_view(&self) -> (&RgbImage, &Array2<u16>) {
        (&self.base_rgb, &self.base_semantic)
    }

    /// The room's bounds inside its walls, `[x0, y0, x1, y1]` metres.
    pub fn room_bounds(&self) -> [f64; 4] {
        self.scene.rooms[self.room].bounds
    }

    /// The normalized image point `(u/W, v/H)` of the floor point `p` (metres).
    pub fn normalized_from_world(&self, p: [f64; 2]) -> [f64; 2] {
        let s = f64::from(self.size());
        let q = self
            .camera
            .project_floor(p[0], p[1])
            .unwrap_or([f64::NAN, f64::NAN]);
        [q[0] / s, q[1] / s]
    }

    /// The floor point (metres) seen at the normalized image point `n`.
    pub fn world_from_normalized(&self, n: [f64; 2]) -> Option<[f64; 2]> {
        let s = f64::from(self.size());
        self.camera.floor_point(n[0] * s, n[1] * s)
    }

    /// Smallest distance from `poly` to any static obstacle but the object `skip` (the target)
    /// and the largest penetration depth into one (0 when it touches none).
    pub fn contact(&self, poly: &[[f64; 2]], skip: Option<usize>) -> (f64, f64) {
        let (mut clear, mut depth) = (f64::INFINITY, 0.0f64);
        for o in self
            .obstacles
            .iter()
            .filter(|o| skip.is_none() || o.object != skip)
        {
            let d = footprint::penetration_depth(poly, &o.polygon);
            if d > 0.0 {
                depth = depth.max(d);
                clear = 0.0;
            } else {
                clear = clear.min(footprint::clearance(poly, &o.polygon));
            }
        }
        (clear, depth)
    }

    /// The view with the robot and the adversary where they are now.
    pub fn observe(
        &self,
        robot: &DiffDrive,
        adversary: Option<&Adversary>,
        body: BodyMode,
        mode: ViewMode,
    ) -> Observation {
        let t0 = Instant::now();
        let (mut rgb, mut semantic) = match mode {
            ViewMode::Composite => {
                let mut rgb = self.base_rgb.clone();
                let mut semantic = self.base_semantic.clone();
                if let Some(a) = adversary {
                    let poly = a.footprint();
                    self.fill(
                        &mut rgb,
                        Some(&mut semantic),
                        &poly,
                        0.0,
                        shade(ADVERSARY_RGB, 0.7),
                        LABEL_MISC,
                    );
                    self.fill(
                        &mut rgb,
                        Some(&mut semantic),
                        &poly,
                        ADVERSARY_HEIGHT_M,
                        ADVERSARY_RGB,
                        LABEL_MISC,
                    );
                }
                self.draw_robot(&mut rgb, robot);
                (rgb, semantic)
            }
            ViewMode::Raymarch => self.raymarch(robot, adversary),
        };
        if body == BodyMode::Masked {
            self.mask_robot(&mut rgb, robot);
        }
        for v in semantic.iter_mut() {
            if *v == LABEL_ROBOT {
                *v = LABEL_FLOOR;
            }
        }
        Observation {
            rgb,
            semantic,
            render_ms: t0.elapsed().as_secs_f64() * 1e3,
        }
    }

    fn raymarch(
        &self,
        robot: &DiffDrive,
        adversary: Option<&Adversary>,
    ) -> (RgbImage, Array2<u16>) {
        let mut scene = self.scene.clone();
        let p = robot.pose;
        scene.objects.push(Object {
            label: LABEL_ROBOT,
            category: "robot".into(),
            center: p.position(),
            half: [0.5 * ROBOT_LENGTH_M, 0.5 * ROBOT_WIDTH_M],
            yaw: p.theta,
            height: ROBOT_HEIGHT_M,
            shape: Shape::Box,
            color: ROBOT_RGB,
            room: self.room,
            details: vec![cofl_data::scene::Detail {
                center: [0.4 * ROBOT_LENGTH_M, 0.0],
                half: [0.08 * ROBOT_LENGTH_M, 0.45 * ROBOT_WIDTH_M],
                shape: Shape::Box,
                color: ROBOT_FRONT_RGB,
                height: 0.01,
            }],
        });
        if let Some(a) = adversary {
            let h = 0.5 * a.settings.side_m;
            scene.objects.push(Object {
                label: LABEL_MISC,
                category: "misc".into(),
                center: a.position,
                half: [h, h],
                yaw: 0.0,
                height: ADVERSARY_HEIGHT_M,
                shape: Shape::Box,
                color: ADVERSARY_RGB,
                room: self.room,
                details: Vec::new(),
            });
        }
        let hf = HeightField::build(&scene, &self.hf_cfg);
        let v = render_view(&scene, &hf, &self.camera, &self.render, self.render_seed);
        (v.rgb, v.semantic)
    }

    /// The pixel polygon of the world polygon `poly` lifted to height `z`.
    fn pixel_polygon(&self, poly: &[[f64; 2]], z: f64) -> Option<Polygon> {
        poly.iter()
            .map(|p| self.camera.project([p[0], p[1], z]))
            .collect()
    }

    fn fill(
        &self,
        rgb: &mut RgbImage,
        semantic: Option<&mut Array2<u16>>,
        poly: &[[f64; 2]],
        z: f64,
        color: [u8; 3],
        label: u16,
    ) {
        let Some(px) = self.pixel_polygon(poly, z) else {
            return;
        };
        let mut semantic = semantic;
        for_each_pixel(&px, rgb.width(), rgb.height(), |x, y| {
            rgb.put_pixel(x, y, Rgb(color));
            if let Some(s) = semantic.as_deref_mut() {
                s[[y as usize, x as usize]] = label;
            }
        });
    }

    fn draw_robot(&self, rgb: &mut RgbImage, robot: &DiffDrive) {
        let p = robot.pose;
        let body = robot.footprint();
        self.fill(rgb, None, &body, 0.0, shade(ROBOT_RGB, 0.6), 0);
        self.fill(rgb, None, &body, ROBOT_HEIGHT_M, ROBOT_RGB, 0);
        let (s, c) = p.theta.sin_cos();
        let off = 0.4 * ROBOT_LENGTH_M;
        let front = footprint::rectangle(
            [p.x + c * off, p.y + s * off],
            p.theta,
            0.16 * ROBOT_LENGTH_M,
            0.9 * ROBOT_WIDTH_M,
        );
        self.fill(rgb, None, &front, ROBOT_HEIGHT_M + 0.01, ROBOT_FRONT_RGB, 0);
    }

    /// The robot body's bounding box in pixels (floor and top face), grown by 3 pixels.
    pub fn robot_pixel_box(&self, robot: &DiffDrive) -> Option<[u32; 4]> {
        let body = robot.footprint();
        let mut pts = self.pixel_polygon(&body, 0.0)?;
        pts.extend(self.pixel_polygon(&body, ROBOT_HEIGHT_M + 0.02)?);
        let b = footprint::bounds(&pts);
        let (w, h) = (f64::from(self.size()), f64::from(self.size()));
        let x0 = (b[0] - 3.0).floor().clamp(0.0, w - 1.0) as u32;
        let y0 = (b[1] - 3.0).floor().clamp(0.0, h - 1.0) as u32;
        let x1 = (b[2] + 3.0).ceil().clamp(0.0, w - 1.0) as u32;
        let y1 = (b[3] + 3.0).ceil().clamp(0.0, h - 1.0) as u32;
        (x1 >= x0 && y1 >= y0).then_some([x0, y0, x1, y1])
    }

    /// Blur the robot body's bounding box (three passes of a 9 × 9 box filter within it).
    fn mask_robot(&self, rgb: &mut RgbImage, robot: &DiffDrive) {
        let Some([x0, y0, x1, y1]) = self.robot_pixel_box(robot) else {
            return;
        };
        const R: i64 = 4;
        for _ in 0..3 {
            let src = rgb.clone();
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let mut acc = [0u32; 3];
                    let mut n = 0u32;
                    for dy in -R..=R {
                        for dx in -R..=R {
                            let xx = (i64::from(x) + dx).clamp(i64::from(x0), i64::from(x1)) as u32;
                            let yy = (i64::from(y) + dy).clamp(i64::from(y0), i64::from(y1)) as u32;
                            let p = src.get_pixel(xx, yy).0;
                            for k in 0..3 {
                                acc[k] += u32::from(p[k]);
                            }
                            n += 1;
                        }
                    }
                    rgb.put_pixel(
                        x,
                        y,
                        Rgb([(acc[0] / n) as u8, (acc[1] / n) as u8, (acc[2] / n) as u8]),
                    );
                }
            }
        }
    }
}

fn shade(c: [u8; 3], f: f64) -> [u8; 3] {
    c.map(|v| (f64::from(v) * f).round().clamp(0.0, 255.0) as u8)
}

/// Call `f(x, y)` for every pixel of a `w × h` image whose centre lies in the convex pixel
/// polygon `px`.
pub fn for_each_pixel(px: &[[f64; 2]], w: u32, h: u32, mut f: impl FnMut(u32, u32)) {
    let b = footprint::bounds(px);
    if !(b[0].is_finite() && b[1].is_finite() && b[2].is_finite() && b[3].is_finite()) {
        return;
    }
    let x0 = b[0].floor().max(0.0) as u32;
    let y0 = b[1].floor().max(0.0) as u32;
    let x1 = (b[2].ceil().max(0.0) as u32).min(w);
    let y1 = (b[3].ceil().max(0.0) as u32).min(h);
    for y in y0..y1 {
        for x in x0..x1 {
            if footprint::contains(px, [f64::from(x) + 0.5, f64::from(y) + 0.5]) {
                f(x, y);
            }
        }
    }
}
