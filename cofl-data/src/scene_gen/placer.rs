//! The per-room placer: candidate poses against walls or anywhere in a room, and the tests every
//! candidate must pass (inside the room, clear of the doorway zones, apart from the other pieces,
//! and a free path between all doors on a grid of the room).

use std::f64::consts::{FRAC_PI_2, PI};

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::rooms::DoorInfo;
use super::{P, SceneConfig, category_name, label};
use crate::scene::{Detail, Object, Room, RoomType, Shape, polygon};

/// Extra width of a doorway's keep-clear zone on each side of the opening.
const DOOR_ZONE_EXTRA: f64 = 0.1;

/// Gap between a piece and the wall it stands against.
pub(super) const WALL_GAP: f64 = 0.03;
/// Gap between pieces of one group (a table and its chairs, a bed and its nightstands).
pub(super) const GROUP_GAP: f64 = 0.03;
/// Cell size of the free-path grid.
const GRID_RES: f64 = 0.1;
/// Share of a room's grid that must stay reachable from its doors.
const MIN_REACH_FRAC: f64 = 0.15;

fn rect_poly(r: [f64; 4]) -> Vec<P> {
    vec![[r[0], r[1]], [r[2], r[1]], [r[2], r[3]], [r[0], r[3]]]
}

fn project(poly: &[P], axis: P) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for p in poly {
        let d = p[0] * axis[0] + p[1] * axis[1];
        lo = lo.min(d);
        hi = hi.max(d);
    }
    (lo, hi)
}

/// Whether two convex polygons are separated by at least `gap` along one of their edge normals
/// (which implies a Euclidean gap of at least `gap`).
fn separated(a: &[P], b: &[P], gap: f64) -> bool {
    for poly in [a, b] {
        for i in 0..poly.len() {
            let p = poly[i];
            let q = poly[(i + 1) % poly.len()];
            let (ex, ey) = (q[0] - p[0], q[1] - p[1]);
            let len = ex.hypot(ey);
            if len <= 0.0 {
                continue;
            }
            let axis = [-ey / len, ex / len];
            let (a0, a1) = project(a, axis);
            let (b0, b1) = project(b, axis);
            if a1 + gap <= b0 + 1e-9 || b1 + gap <= a0 + 1e-9 {
                return true;
            }
        }
    }
    false
}

fn in_convex(poly: &[P], p: P) -> bool {
    let mut sign = 0.0f64;
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        let cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
        if cross.abs() < 1e-12 {
            continue;
        }
        if sign == 0.0 {
            sign = cross.signum();
        } else if cross.signum() != sign {
            return false;
        }
    }
    true
}

/// A piece of furniture before it is placed.
#[derive(Debug, Clone)]
pub(super) struct Item {
    pub(super) label: u16,
    pub(super) half: [f64; 2],
    pub(super) height: f64,
    pub(super) shape: Shape,
    pub(super) color: [u8; 3],
    pub(super) details: Vec<Detail>,
}

impl Item {
    pub(super) fn new(
        label: u16,
        half: [f64; 2],
        height: f64,
        shape: Shape,
        color: [u8; 3],
    ) -> Self {
        Self {
            label,
            half,
            height,
            shape,
            color,
            details: Vec::new(),
        }
    }

    pub(super) fn detail(
        mut self,
        center: P,
        half: [f64; 2],
        shape: Shape,
        color: [u8; 3],
        height: f64,
    ) -> Self {
        self.details.push(Detail {
            center,
            half,
            shape,
            color,
            height,
        });
        self
    }

    fn small(&self) -> bool {
        matches!(self.label, label::PLANT | label::OBJECTS | label::CUSHION)
    }
}

struct Placed {
    poly: Vec<P>,
    group: usize,
    clearance: f64,
    cells: Vec<usize>,
}

/// The free-path grid of a room: a cell is blocked while some obstacle (inflated by half the
/// path width) or the wall band covers its centre.
struct Grid {
    x0: f64,
    y0: f64,
    nx: usize,
    ny: usize,
    blocked: Vec<u16>,
    seeds: Vec<usize>,
}

impl Grid {
    pub(super) fn new(b: [f64; 4], radius: f64) -> Self {
        let nx = (((b[2] - b[0]) / GRID_RES).ceil() as usize).max(1);
        let ny = (((b[3] - b[1]) / GRID_RES).ceil() as usize).max(1);
        let mut blocked = vec![0u16; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let x = b[0] + (i as f64 + 0.5) * GRID_RES;
                let y = b[1] + (j as f64 + 0.5) * GRID_RES;
                let d = (x - b[0]).min(b[2] - x).min(y - b[1]).min(b[3] - y);
                if d < radius {
                    blocked[j * nx + i] = 1;
                }
            }
        }
        Self {
            x0: b[0],
            y0: b[1],
            nx,
            ny,
            blocked,
            seeds: Vec::new(),
        }
    }

    fn cell_of(&self, p: P) -> usize {
        let i = (((p[0] - self.x0) / GRID_RES).floor().max(0.0) as usize).min(self.nx - 1);
        let j = (((p[1] - self.y0) / GRID_RES).floor().max(0.0) as usize).min(self.ny - 1);
        j * self.nx + i
    }

    fn cells_in(&self, poly: &[P]) -> Vec<usize> {
        let (mut lx, mut ly, mut hx, mut hy) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        for p in poly {
            lx = lx.min(p[0]);
            ly = ly.min(p[1]);
            hx = hx.max(p[0]);
            hy = hy.max(p[1]);
        }
        let i0 = ((lx - self.x0) / GRID_RES - 0.5).floor().max(0.0) as usize;
        let j0 = ((ly - self.y0) / GRID_RES - 0.5).floor().max(0.0) as usize;
        let i1 = (((hx - self.x0) / GRID_RES).ceil().max(0.0) as usize).min(self.nx);
        let j1 = (((hy - self.y0) / GRID_RES).ceil().max(0.0) as usize).min(self.ny);
        let mut out = Vec::new();
        for j in j0..j1 {
            for i in i0..i1 {
                let p = [
                    self.x0 + (i as f64 + 0.5) * GRID_RES,
                    self.y0 + (j as f64 + 0.5) * GRID_RES,
                ];
                if in_convex(poly, p) {
                    out.push(j * self.nx + i);
                }
            }
        }
        out
    }

    /// Whether all seeds are free, mutually reachable and reach enough of the room.
    fn connected(&self) -> bool {
        let Some(&start) = self.seeds.first() else {
            return true;
        };
        if self.seeds.iter().any(|&s| self.blocked[s] > 0) {
            return false;
        }
        let mut seen = vec![false; self.blocked.len()];
        let mut stack = vec![start];
        seen[start] = true;
        let mut count = 0usize;
        while let Some(c) = stack.pop() {
            count += 1;
            let (i, j) = (c % self.nx, c / self.nx);
            let mut visit = |n: usize| {
                if !seen[n] && self.blocked[n] == 0 {
                    seen[n] = true;
                    stack.push(n);
                }
            };
            if i > 0 {
                visit(c - 1);
            }
            if i + 1 < self.nx {
                visit(c + 1);
            }
            if j > 0 {
                visit(c - self.nx);
            }
            if j + 1 < self.ny {
                visit(c + self.nx);
            }
        }
        self.seeds.iter().all(|&s| seen[s])
            && count as f64 >= MIN_REACH_FRAC * self.blocked.len() as f64
    }
}

/// Places the furniture of one room.
pub(super) struct Placer<'a> {
    cfg: &'a SceneConfig,
    index: usize,
    pub(super) kind: RoomType,
    pub(super) b: [f64; 4],
    keepout: Vec<Vec<P>>,
    placed: Vec<Placed>,
    pub(super) objects: Vec<Object>,
    grid: Grid,
    next_group: usize,
}

impl<'a> Placer<'a> {
    pub(super) fn new(cfg: &'a SceneConfig, room: &Room, doors: &[&DoorInfo]) -> Self {
        let b = room.bounds;
        let radius = cfg.path_width_m / 2.0;
        let mut grid = Grid::new(b, radius);
        let mut keepout = Vec::new();
        let depth = cfg.door_clear_m;
        let seed_depth = (radius + 0.1).min(depth * 0.5).max(GRID_RES);
        for d in doors {
            let half = d.door.width / 2.0 + DOOR_ZONE_EXTRA;
            let [cx, cy] = d.door.center;
            let (zone, seed) = if d.door.vertical {
                if cx < b[0] {
                    // Door in the west wall.
                    (
                        [b[0], cy - half, b[0] + depth, cy + half],
                        [b[0] + seed_depth, cy],
                    )
                } else {
                    (
                        [b[2] - depth, cy - half, b[2], cy + half],
                        [b[2] - seed_depth, cy],
                    )
                }
            } else if cy < b[1] {
                (
                    [cx - half, b[1], cx + half, b[1] + depth],
                    [cx, b[1] + seed_depth],
                )
            } else {
                (
                    [cx - half, b[3] - depth, cx + half, b[3]],
                    [cx, b[3] - seed_depth],
                )
            };
            keepout.push(rect_poly(zone));
            let cell = grid.cell_of(seed);
            grid.seeds.push(cell);
        }
        if doors.is_empty() {
            // A door-less room keeps its centre clear and reachable instead.
            let c = [(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0];
            keepout.push(rect_poly([c[0] - 0.4, c[1] - 0.4, c[0] + 0.4, c[1] + 0.4]));
            let cell = grid.cell_of(c);
            grid.seeds.push(cell);
        }
        Self {
            cfg,
            index: room.index,
            kind: room.kind,
            b,
            keepout,
            placed: Vec::new(),
            objects: Vec::new(),
            grid,
            next_group: 0,
        }
    }

    pub(super) fn width(&self) -> f64 {
        self.b[2] - self.b[0]
    }

    pub(super) fn depth(&self) -> f64 {
        self.b[3] - self.b[1]
    }

    pub(super) fn area(&self) -> f64 {
        self.width() * self.depth()
    }

    fn new_group(&mut self) -> usize {
        self.next_group += 1;
        self.next_group
    }

    /// Places `item` at `center` / `yaw` if it fits; returns its object index.
    pub(super) fn try_place(
        &mut self,
        item: &Item,
        center: P,
        yaw: f64,
        group: Option<usize>,
    ) -> Option<usize> {
        let poly = polygon(center, item.half, yaw, item.shape, 0.0);
        let b = self.b;
        let m = WALL_GAP * 0.5;
        if poly
            .iter()
            .any(|p| p[0] < b[0] + m || p[0] > b[2] - m || p[1] < b[1] + m || p[1] > b[3] - m)
        {
            return None;
        }
        if self.keepout.iter().any(|k| !separated(&poly, k, 0.0)) {
            return None;
        }
        let clearance = if item.small() {
            self.cfg.clearance_m * 0.5
        } else {
            self.cfg.clearance_m
        };
        let group = group.unwrap_or_else(|| self.new_group());
        for p in &self.placed {
            let gap = if p.group == group {
                GROUP_GAP
            } else {
                clearance.min(p.clearance)
            };
            if !separated(&poly, &p.poly, gap) {
                return None;
            }
        }
        let grown = polygon(
            center,
            item.half,
            yaw,
            item.shape,
            self.cfg.path_width_m / 2.0,
        );
        let cells = self.grid.cells_in(&grown);
        for &c in &cells {
            self.grid.blocked[c] += 1;
        }
        if !self.grid.connected() {
            for &c in &cells {
                self.grid.blocked[c] -= 1;
            }
            return None;
        }
        self.placed.push(Placed {
            poly,
            group,
            clearance,
            cells,
        });
        self.objects.push(Object {
            label: item.label,
            category: category_name(item.label).to_string(),
            center,
            half: item.half,
            yaw: wrap_angle(yaw),
            height: item.height,
            shape: item.shape,
            color: item.color,
            room: self.index,
            details: item.details.clone(),
        });
        Some(self.objects.len() - 1)
    }

    /// Removes the objects placed after the first `n`.
    pub(super) fn truncate(&mut self, n: usize) {
        while self.objects.len() > n {
            self.objects.pop();
            if let Some(p) = self.placed.pop() {
                for c in p.cells {
                    self.grid.blocked[c] -= 1;
                }
            }
        }
    }

    pub(super) fn group_of(&self, obj: usize) -> Option<usize> {
        self.placed.get(obj).map(|p| p.group)
    }

    /// Along-wall extent of side `side` (0 north `y0`, 1 east `x1`, 2 south `y1`, 3 west `x0`).
    pub(super) fn span(&self, side: usize) -> (f64, f64) {
        if side % 2 == 0 {
            (self.b[0], self.b[2])
        } else {
            (self.b[1], self.b[3])
        }
    }

    /// Centre and yaw of a piece of half depth `hd` with its back to wall `side`, at `s` along it.
    pub(super) fn wall_pose(&self, side: usize, s: f64, hd: f64) -> (P, f64) {
        let b = self.b;
        let d = WALL_GAP + hd;
        match side {
            0 => ([s, b[1] + d], 0.0),
            1 => ([b[2] - d, s], FRAC_PI_2),
            2 => ([s, b[3] - d], PI),
            _ => ([b[0] + d, s], -FRAC_PI_2),
        }
    }

    /// Sides ordered longest first (ties broken at random).
    pub(super) fn sides_by_length(&self, rng: &mut ChaCha8Rng) -> Vec<usize> {
        let mut sides: Vec<(f64, usize)> = (0..4)
            .map(|s| {
                let (a, b) = self.span(s);
                (b - a + rng.random_range(0.0..0.5), s)
            })
            .collect();
        sides.sort_by(|a, b| b.0.total_cmp(&a.0));
        sides.into_iter().map(|s| s.1).collect()
    }

    /// Tries `attempts` random spots along the walls `sides` (at a corner when `corner`).
    pub(super) fn try_wall(
        &mut self,
        rng: &mut ChaCha8Rng,
        item: &Item,
        sides: &[usize],
        corner: bool,
        group: Option<usize>,
        attempts: usize,
    ) -> Option<usize> {
        if sides.is_empty() {
            return None;
        }
        for _ in 0..attempts {
            let side = sides[rng.random_range(0..sides.len())];
            let (a, b) = self.span(side);
            let lo = a + WALL_GAP + item.half[0];
            let hi = b - WALL_GAP - item.half[0];
            if hi < lo {
                continue;
            }
            let s = if corner {
                if rng.random_bool(0.5) { lo } else { hi }
            } else {
                rng.random_range(lo..=hi)
            };
            let (c, yaw) = self.wall_pose(side, s, item.half[1]);
            if let Some(i) = self.try_place(item, c, yaw, group) {
                return Some(i);
            }
        }
        None
    }

    /// Tries random spots anywhere in the room, with a random yaw when `rotate`, else an axis yaw.
    pub(super) fn try_free(
        &mut self,
        rng: &mut ChaCha8Rng,
        item: &Item,
        rotate: bool,
        attempts: usize,
    ) -> Option<usize> {
        let r = item.half[0].max(item.half[1]);
        for _ in 0..attempts {
            let (x0, x1) = (self.b[0] + r, self.b[2] - r);
            let (y0, y1) = (self.b[1] + r, self.b[3] - r);
            if x1 <= x0 || y1 <= y0 {
                return None;
            }
            let c = [rng.random_range(x0..x1), rng.random_range(y0..y1)];
            let yaw = if rotate {
                rng.random_range(-PI..PI)
            } else {
                f64::from(rng.random_range(0u8..4)) * FRAC_PI_2
            };
            if let Some(i) = self.try_place(item, c, yaw, None) {
                return Some(i);
            }
        }
        None
    }

    /// Number of optional pieces: `lo..=hi` scaled by the furniture density.
    pub(super) fn count(&self, rng: &mut ChaCha8Rng, lo: usize, hi: usize) -> usize {
        let n = rng.random_range(lo..=hi) as f64 * self.cfg.furniture_density;
        let whole = n.floor();
        whole as usize + usize::from(rng.random_bool((n - whole).clamp(0.0, 1.0)))
    }

    /// Whether an optional piece of probability `p` (scaled by the density) is wanted.
    pub(super) fn chance(&self, rng: &mut ChaCha8Rng, p: f64) -> bool {
        rng.random_bool((p * self.cfg.furniture_density).clamp(0.0, 1.0))
    }
}

pub(super) fn wrap_angle(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    } else if a <= -PI {
        a += 2.0 * PI;
    }
    a
}
