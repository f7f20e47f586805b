//! The pinhole camera model (intrinsics, extrinsics, floor-plane homography) and the framing of
//! a region at a pitch and yaw, top-down (pitch 90°) or oblique.

use serde::{Deserialize, Serialize};

/// A pinhole camera: intrinsics, extrinsics and the floor-plane homography.
///
/// `λ (u, v, 1)ᵀ = K (R X + t)` with `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`, `R` the
/// world→camera rotation (determinant −1, see the module docs), `t = −R C` and `C` the camera
/// position. The floor homography is `H = K [r₁ r₂ t]` (`rᵢ` the columns of `R`): it maps a floor
/// point `(x, y, 1)` to `λ (u, v, 1)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along `u`, pixels.
    pub fx: f64,
    /// Focal length along `v`, pixels.
    pub fy: f64,
    /// Principal point `u`, pixels.
    pub cx: f64,
    /// Principal point `v`, pixels.
    pub cy: f64,
    /// World→camera rotation `R` (row-major; rows are the camera axes in world coordinates).
    pub rotation: [[f64; 3]; 3],
    /// Translation `t = −R C`.
    pub translation: [f64; 3],
    /// Camera centre `C` in the world, metres.
    pub position: [f64; 3],
    /// Pitch below the horizon, degrees (90 = straight down).
    pub pitch_deg: f64,
    /// Yaw, degrees clockwise from north seen from above.
    pub yaw_deg: f64,
    /// Floor-plane homography `H` (row-major), world `(x, y, 1)` → pixel `λ (u, v, 1)`.
    pub homography: [[f64; 3]; 3],
    /// The region `[x0, y0, x1, y1]` (metres) the camera was framed on.
    pub region: [f64; 4],
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Camera {
    /// A camera at `position` whose axes (in world coordinates) are `right`, `down` and
    /// `forward`.
    #[allow(clippy::too_many_arguments)]
    fn from_axes(
        size: u32,
        focal: f64,
        position: [f64; 3],
        right: [f64; 3],
        down: [f64; 3],
        forward: [f64; 3],
        pitch_deg: f64,
        yaw_deg: f64,
        region: [f64; 4],
    ) -> Self {
        let rotation = [right, down, forward];
        let rc = mat_vec(&rotation, position);
        let translation = [-rc[0], -rc[1], -rc[2]];
        let c = 0.5 * size as f64;
        let mut cam = Self {
            width: size,
            height: size,
            fx: focal,
            fy: focal,
            cx: c,
            cy: c,
            rotation,
            translation,
            position,
            pitch_deg,
            yaw_deg,
            homography: [[0.0; 3]; 3],
            region,
        };
        let k = cam.intrinsics();
        let r = &cam.rotation;
        let m = [
            [r[0][0], r[0][1], translation[0]],
            [r[1][0], r[1][1], translation[1]],
            [r[2][0], r[2][1], translation[2]],
        ];
        let mut h = [[0.0; 3]; 3];
        for (i, row) in h.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|l| k[i][l] * m[l][j]).sum();
            }
        }
        cam.homography = h;
        cam
    }

    /// The intrinsic matrix `K`.
    pub fn intrinsics(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }

    /// The projection matrix `P = K [R | t]` (3×4, row-major).
    pub fn projection_matrix(&self) -> [[f64; 4]; 3] {
        let k = self.intrinsics();
        let mut p = [[0.0; 4]; 3];
        for (i, row) in p.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3)
                    .map(|l| {
                        let m = if j < 3 {
                            self.rotation[l][j]
                        } else {
                            self.translation[l]
                        };
                        k[i][l] * m
                    })
                    .sum();
            }
        }
        p
    }

    /// Whether this is a top-down view (pitch 90°).
    pub fn is_top_down(&self) -> bool {
        self.pitch_deg >= 90.0 - 1e-6
    }

    /// The point `p` in camera coordinates, `R p + t`.
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let q = mat_vec(&self.rotation, p);
        [
            q[0] + self.translation[0],
            q[1] + self.translation[1],
            q[2] + self.translation[2],
        ]
    }

    /// Pixel `(u, v)` of the world point `p` (`None` when it is not in front of the camera).
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let q = self.to_camera(p);
        (q[2] > 1e-9).then(|| {
            [
                self.fx * q[0] / q[2] + self.cx,
                self.fy * q[1] / q[2] + self.cy,
            ]
        })
    }

    /// Pixel of the floor point `(x, y)` through the homography (`None` behind the camera).
    pub fn project_floor(&self, x: f64, y: f64) -> Option<[f64; 2]> {
        let h = mat_vec(&self.homography, [x, y, 1.0]);
        (h[2] > 1e-9).then(|| [h[0] / h[2], h[1] / h[2]])
    }

    /// The world direction (unit) of the ray through pixel `(u, v)`.
    pub fn ray_direction(&self, u: f64, v: f64) -> [f64; 3] {
        let a = (u - self.cx) / self.fx;
        let b = (v - self.cy) / self.fy;
        let r = &self.rotation;
        let d = [
            r[0][0] * a + r[1][0] * b + r[2][0],
            r[0][1] * a + r[1][1] * b + r[2][1],
            r[0][2] * a + r[1][2] * b + r[2][2],
        ];
        let n = dot(d, d).sqrt();
        [d[0] / n, d[1] / n, d[2] / n]
    }

    /// The floor point `(x, y)` seen at pixel `(u, v)` (the inverse homography), if the ray
    /// goes down.
    pub fn floor_point(&self, u: f64, v: f64) -> Option<[f64; 2]> {
        let d = self.ray_direction(u, v);
        if d[2] >= -1e-12 {
            return None;
        }
        let t = -self.position[2] / d[2];
        Some([self.position[0] + t * d[0], self.position[1] + t * d[1]])
    }
}

/// A square camera of `size_px` pixels and field of view `fov_deg` (both axes), looking at the
/// region `bounds = [x0, y0, x1, y1]` (metres, on the floor) with the given pitch (degrees below
/// the horizon, 90 = top-down) and yaw (degrees clockwise from north, seen from above).
///
/// The camera is placed so that the region's floor rectangle fills the image: the projected
/// region is centred and its larger extent spans the image up to a 2 % margin.
pub fn look_at_region(
    bounds: [f64; 4],
    pitch_deg: f64,
    yaw_deg: f64,
    size_px: u32,
    fov_deg: f64,
) -> Camera {
    look_at_region_with_margin(bounds, pitch_deg, yaw_deg, size_px, fov_deg, 0.02)
}

/// [`look_at_region`] with an explicit margin, a fraction of the half image size left around
/// the region.
pub fn look_at_region_with_margin(
    bounds: [f64; 4],
    pitch_deg: f64,
    yaw_deg: f64,
    size_px: u32,
    fov_deg: f64,
    margin: f64,
) -> Camera {
    let size = size_px.max(1);
    let pitch = pitch_deg.clamp(1.0, 90.0);
    let fov = fov_deg.clamp(1.0, 170.0);
    let (th, ps) = (pitch.to_radians(), yaw_deg.to_radians());
    let heading = [ps.sin(), -ps.cos(), 0.0];
    let (st, ct) = th.sin_cos();
    let forward = [ct * heading[0], ct * heading[1], -st];
    let right = [-heading[1], heading[0], 0.0];
    let down = [-st * heading[0], -st * heading[1], -ct];
    let half_tan = (0.5 * fov).to_radians().tan() * (1.0 - margin.clamp(0.0, 0.9));
    let focal = 0.5 * size as f64 / (0.5 * fov).to_radians().tan();
    let [x0, y0, x1, y1] = bounds;
    let corners = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]];
    let extent = ((x1 - x0).abs().max((y1 - y0).abs())).max(1e-3);

    let place = |target: [f64; 2]| -> Camera {
        let mut dist: f64 = 0.0;
        for c in &corners {
            let p = [c[0] - target[0], c[1] - target[1], 0.0];
            let xc = dot(right, p);
            let yc = dot(down, p);
            let zc = dot(forward, p);
            dist = dist.max(xc.abs().max(yc.abs()) / half_tan - zc);
        }
        let dist = dist.max(0.1 * extent);
        let pos = [
            target[0] - dist * forward[0],
            target[1] - dist * forward[1],
            -dist * forward[2],
        ];
        Camera::from_axes(
            size, focal, pos, right, down, forward, pitch, yaw_deg, bounds,
        )
    };

    let mut target = [0.5 * (x0 + x1), 0.5 * (y0 + y1)];
    let mut cam = place(target);
    for _ in 0..8 {
        let mut bb = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for c in &corners {
            if let Some([u, v]) = cam.project_floor(c[0], c[1]) {
                bb = [bb[0].min(u), bb[1].min(v), bb[2].max(u), bb[3].max(v)];
            }
        }
        let Some(t) = cam.floor_point(0.5 * (bb[0] + bb[2]), 0.5 * (bb[1] + bb[3])) else {
            break;
        };
        if !(t[0].is_finite() && t[1].is_finite()) {
            break;
        }
        let moved = ((t[0] - target[0]).powi(2) + (t[1] - target[1]).powi(2)).sqrt();
        target = t;
        cam = place(target);
        if moved < 1e-6 * extent {
            break;
        }
    }
    cam
}
