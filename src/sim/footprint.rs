//! 2D collision footprints as convex polygons in world metres: the robot's rectangle, object and
//! wall footprints, their intersection test (separating axes), penetration depth (the smallest
//! translation that separates two intersecting polygons) and clearance (the distance between two
//! disjoint polygons).

use cofl_data::scene::{Object, Wall, object_polygon};

/// A convex polygon, vertices in order (either orientation), world metres.
pub type Polygon = Vec<[f64; 2]>;

/// The rectangle of `length` (along the heading) × `width` centred at `center`, heading `theta`
/// (radians from world `+x` toward `+y`).
pub fn rectangle(center: [f64; 2], theta: f64, length: f64, width: f64) -> Polygon {
    let (s, c) = theta.sin_cos();
    let (hl, hw) = (0.5 * length, 0.5 * width);
    [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]]
        .iter()
        .map(|l| {
            [
                center[0] + c * l[0] - s * l[1],
                center[1] + s * l[0] + c * l[1],
            ]
        })
        .collect()
}

/// The footprint of a scene object (its box, or the circumscribed 24-gon of its ellipse).
pub fn object_footprint(obj: &Object) -> Polygon {
    object_polygon(obj)
}

/// The footprint of a wall: the rectangle of points within `thickness / 2` of its segment.
pub fn wall_footprint(wall: &Wall) -> Polygon {
    let dx = wall.b[0] - wall.a[0];
    let dy = wall.b[1] - wall.a[1];
    let len = dx.hypot(dy).max(1e-9);
    let center = [0.5 * (wall.a[0] + wall.b[0]), 0.5 * (wall.a[1] + wall.b[1])];
    rectangle(center, dy.atan2(dx), len, wall.thickness)
}

/// Axis-aligned bounding box `[x0, y0, x1, y1]` of a polygon.
pub fn bounds(p: &[[f64; 2]]) -> [f64; 4] {
    p.iter().fold(
        [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ],
        |b, q| {
            [
                b[0].min(q[0]),
                b[1].min(q[1]),
                b[2].max(q[0]),
                b[3].max(q[1]),
            ]
        },
    )
}

fn edge_normals(p: &[[f64; 2]]) -> impl Iterator<Item = [f64; 2]> + '_ {
    (0..p.len()).filter_map(move |i| {
        let a = p[i];
        let b = p[(i + 1) % p.len()];
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        let n = ex.hypot(ey);
        (n > 1e-12).then(|| [-ey / n, ex / n])
    })
}

fn project(p: &[[f64; 2]], axis: [f64; 2]) -> (f64, f64) {
    p.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), q| {
            let d = q[0] * axis[0] + q[1] * axis[1];
            (lo.min(d), hi.max(d))
        })
}

/// Penetration depth of two convex polygons: the smallest overlap of their projections over the
/// edge normals of both (the length of the minimum translation that separates them, by the
/// separating axis theorem); 0 when they are disjoint or only touch.
pub fn penetration_depth(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    if a.len() < 2 || b.len() < 2 {
        return 0.0;
    }
    let mut depth = f64::INFINITY;
    for axis in edge_normals(a).chain(edge_normals(b)) {
        let (a0, a1) = project(a, axis);
        let (b0, b1) = project(b, axis);
        let overlap = a1.min(b1) - a0.max(b0);
        if overlap <= 0.0 {
            return 0.0;
        }
        depth = depth.min(overlap);
    }
    if depth.is_finite() { depth } else { 0.0 }
}

/// Whether two convex polygons intersect (overlap with positive area).
pub fn intersects(a: &[[f64; 2]], b: &[[f64; 2]]) -> bool {
    penetration_depth(a, b) > 0.0
}

fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

/// Clearance between two convex polygons: the distance between them (0 when they intersect or
/// touch). For disjoint convex polygons the closest pair involves a vertex of one, so this is the
/// smallest vertex–edge distance both ways.
pub fn clearance(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    if intersects(a, b) {
        return 0.0;
    }
    let one_way = |p: &[[f64; 2]], q: &[[f64; 2]]| {
        let mut d = f64::INFINITY;
        for &v in p {
            for i in 0..q.len() {
                d = d.min(point_segment_distance(v, q[i], q[(i + 1) % q.len()]));
            }
        }
        d
    };
    one_way(a, b).min(one_way(b, a))
}

/// Distance from a point to a convex polygon (0 inside).
pub fn point_distance(p: [f64; 2], poly: &[[f64; 2]]) -> f64 {
    if poly.is_empty() {
        return f64::INFINITY;
    }
    if contains(poly, p) {
        return 0.0;
    }
    (0..poly.len())
        .map(|i| point_segment_distance(p, poly[i], poly[(i + 1) % poly.len()]))
        .fold(f64::INFINITY, f64::min)
}

/// Whether the convex polygon contains the point (boundary included).
pub fn contains(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    let n = poly.len();
    if n < 3 {
        return false;
    }
    let (mut pos, mut neg) = (false, false);
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        let cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
        pos |= cross > 1e-12;
        neg |= cross < -1e-12;
    }
    !(pos && neg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_4;

    fn square(cx: f64, cy: f64, side: f64) -> Polygon {
        rectangle([cx, cy], 0.0, side, side)
    }

    #[test]
    fn overlapping_squares_penetrate_by_their_overlap() {
        // Unit squares at x = 0 and x = 0.8: they overlap by 0.2 along x, 1.0 along y.
        let (a, b) = (square(0.0, 0.0, 1.0), square(0.8, 0.0, 1.0));
        assert!(intersects(&a, &b));
        assert!((penetration_depth(&a, &b) - 0.2).abs() < 1e-12);
        assert_eq!(clearance(&a, &b), 0.0);
        // Offset diagonally by (0.9, 0.7): the smaller overlap (0.1 along x) is the depth.
        let c = square(0.9, 0.7, 1.0);
        assert!((penetration_depth(&a, &c) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn disjoint_squares_have_their_gap_as_clearance() {
        let (a, b) = (square(0.0, 0.0, 1.0), square(1.5, 0.0, 1.0));
        assert!(!intersects(&a, &b));
        assert_eq!(penetration_depth(&a, &b), 0.0);
        assert!((clearance(&a, &b) - 0.5).abs() < 1e-12);
        // Corner to corner: gap (0.3, 0.4) → 0.5.
        let c = square(1.3, 1.4, 1.0);
        assert!((clearance(&a, &c) - 0.5).abs() < 1e-12);
        // Touching edges: neither intersecting nor apart.
        let d = square(1.0, 0.0, 1.0);
        assert!(!intersects(&a, &d));
        assert!(clearance(&a, &d).abs() < 1e-12);
    }

    #[test]
    fn a_diamond_against_a_square_is_hand_computed() {
        // A unit square rotated 45° has its corner at x = 0.5·√2 from its centre. Centred at
        // x = 1.2, its left corner is at 1.2 − 0.7071 = 0.4929, inside the square [−0.5, 0.5]²
        // by 0.0071: the separating translation is along the square's x axis.
        let diamond = rectangle([1.2, 0.0], FRAC_PI_4, 1.0, 1.0);
        let sq = square(0.0, 0.0, 1.0);
        let expect = 0.5 - (1.2 - 0.5 * 2f64.sqrt());
        assert!((penetration_depth(&sq, &diamond) - expect).abs() < 1e-9);
        assert!((penetration_depth(&diamond, &sq) - expect).abs() < 1e-9);
        // Moved to x = 1.5, the corner is 0.2929 beyond the square's edge.
        let far = rectangle([1.5, 0.0], FRAC_PI_4, 1.0, 1.0);
        assert!((clearance(&sq, &far) - (1.0 - 0.5 * 2f64.sqrt())).abs() < 1e-9);
    }

    #[test]
    fn the_robot_rectangle_has_its_length_along_the_heading() {
        let r = rectangle([0.0, 0.0], std::f64::consts::FRAC_PI_2, 0.37, 0.54);
        let b = bounds(&r);
        assert!((b[2] - b[0] - 0.54).abs() < 1e-12 && (b[3] - b[1] - 0.37).abs() < 1e-12);
        assert!(contains(&r, [0.2, 0.1]) && !contains(&r, [0.1, 0.2]));
        assert!((point_distance([0.37, 0.0], &r) - 0.1).abs() < 1e-12);
    }
}
