//! Rasterising shapes into masks and label maps.
//!
//! Shapes are given in pixel space (see [`crate::math`]): the cell `(row, col)` is written when its
//! centre `(col + ½, row + ½)` lies inside the shape (boundary included for discs and thick lines,
//! the half-open rule `[min, max)` for rectangles and polygon spans). Parts outside the raster are
//! clipped. Every function writes `value` into a mutable view of any element type, so the same
//! code fills `bool` masks and integer label maps.

use ndarray::ArrayViewMut2;

use crate::error::{GeomError, Result};
use crate::math::PixelPoint;

fn check_point(p: PixelPoint, what: &str) -> Result<()> {
    if !p.is_finite() {
        return Err(GeomError::InvalidShape(format!(
            "{what} has a non-finite coordinate ({}, {})",
            p.x, p.y
        )));
    }
    Ok(())
}

fn check_length(name: &'static str, v: f64) -> Result<()> {
    if !(v.is_finite() && v >= 0.0) {
        return Err(GeomError::InvalidParameter {
            name,
            value: v,
            reason: "must be finite and non-negative",
        });
    }
    Ok(())
}

/// Cells whose centre lies in `[lo, hi)` along an axis of length `n`, as a range.
fn center_span(lo: f64, hi: f64, n: usize) -> std::ops::Range<usize> {
    let a = (lo - 0.5).ceil().max(0.0);
    let b = (hi - 0.5).ceil().max(0.0);
    let a = (a as usize).min(n);
    let b = (b as usize).min(n);
    a..b.max(a)
}

/// Fill the axis-aligned rectangle `[min.x, max.x) × [min.y, max.y)`.
pub fn fill_rect<T: Copy>(
    target: &mut ArrayViewMut2<T>,
    min: PixelPoint,
    max: PixelPoint,
    value: T,
) -> Result<()> {
    check_point(min, "rectangle corner")?;
    check_point(max, "rectangle corner")?;
    let (rows, cols) = target.dim();
    for r in center_span(min.y, max.y, rows) {
        for c in center_span(min.x, max.x, cols) {
            target[[r, c]] = value;
        }
    }
    Ok(())
}

/// The four corners of a rectangle of size `2·half_x × 2·half_y` centred at `center` and rotated by
/// `angle` radians (counter-clockwise on screen is negative: y points down), in order.
pub fn rotated_rect_corners(
    center: PixelPoint,
    half_x: f64,
    half_y: f64,
    angle: f64,
) -> [PixelPoint; 4] {
    let (s, c) = angle.sin_cos();
    [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)].map(|(sx, sy)| {
        let (dx, dy) = (sx * half_x, sy * half_y);
        PixelPoint::new(center.x + c * dx - s * dy, center.y + s * dx + c * dy)
    })
}

/// Fill a rectangle of size `2·half_x × 2·half_y` centred at `center`, rotated by `angle` radians
/// (a positive angle turns the x axis toward the y axis, i.e. clockwise on screen).
pub fn fill_rotated_rect<T: Copy>(
    target: &mut ArrayViewMut2<T>,
    center: PixelPoint,
    half_x: f64,
    half_y: f64,
    angle: f64,
    value: T,
) -> Result<()> {
    check_length("half_x", half_x)?;
    check_length("half_y", half_y)?;
    if !angle.is_finite() {
        return Err(GeomError::InvalidParameter {
            name: "angle",
            value: angle,
            reason: "must be finite",
        });
    }
    fill_polygon(
        target,
        &rotated_rect_corners(center, half_x, half_y, angle),
        value,
    )
}

/// Fill a polygon (even-odd rule, so self-intersections alternate) given by its vertices in order;
/// the closing edge is implied.
pub fn fill_polygon<T: Copy>(
    target: &mut ArrayViewMut2<T>,
    vertices: &[PixelPoint],
    value: T,
) -> Result<()> {
    if vertices.len() < 3 {
        return Err(GeomError::InvalidShape(format!(
            "a polygon needs at least 3 vertices, got {}",
            vertices.len()
        )));
    }
    for &v in vertices {
        check_point(v, "polygon vertex")?;
    }
    let (rows, cols) = target.dim();
    let (ymin, ymax) = vertices
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v.y), b.max(v.y))
        });
    let mut xs: Vec<f64> = Vec::new();
    for r in center_span(ymin, ymax + 1.0, rows) {
        let y = r as f64 + 0.5;
        xs.clear();
        for i in 0..vertices.len() {
            let a = vertices[i];
            let b = vertices[(i + 1) % vertices.len()];
            // Half-open crossing rule: each edge counts its lower endpoint only.
            if (a.y <= y) != (b.y <= y) {
                xs.push(a.x + (y - a.y) * (b.x - a.x) / (b.y - a.y));
            }
        }
        xs.sort_by(|p, q| p.total_cmp(q));
        for pair in xs.chunks_exact(2) {
            for c in center_span(pair[0], pair[1], cols) {
                target[[r, c]] = value;
            }
        }
    }
    Ok(())
}

/// Fill the disc of `radius` pixels around `center` (cells whose centre is within `radius`).
pub fn fill_disc<T: Copy>(
    target: &mut ArrayViewMut2<T>,
    center: PixelPoint,
    radius: f64,
    value: T,
) -> Result<()> {
    fill_thick_line(target, center, center, 2.0 * radius, value)
}

/// Fill the thick segment from `a` to `b` with round caps (a capsule): cells whose centre lies
/// within `width / 2` of the segment.
pub fn fill_thick_line<T: Copy>(
    target: &mut ArrayViewMut2<T>,
    a: PixelPoint,
    b: PixelPoint,
    width: f64,
    value: T,
) -> Result<()> {
    check_point(a, "segment end")?;
    check_point(b, "segment end")?;
    check_length("width", width)?;
    let half = 0.5 * width;
    let (rows, cols) = target.dim();
    let rr = center_span(a.y.min(b.y) - half, a.y.max(b.y) + half + 1e-9, rows);
    let cr = center_span(a.x.min(b.x) - half, a.x.max(b.x) + half + 1e-9, cols);
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let len2 = dx * dx + dy * dy;
    for r in rr {
        let py = r as f64 + 0.5;
        for c in cr.clone() {
            let px = c as f64 + 0.5;
            let t = if len2 > 0.0 {
                (((px - a.x) * dx + (py - a.y) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (ex, ey) = (a.x + t * dx - px, a.y + t * dy - py);
            if ex * ex + ey * ey <= half * half {
                target[[r, c]] = value;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    fn count(m: &Array2<bool>) -> usize {
        m.iter().filter(|&&b| b).count()
    }

    #[test]
    fn rect_uses_cell_centres() {
        let mut m = Array2::from_elem((10, 10), false);
        fill_rect(
            &mut m.view_mut(),
            PixelPoint::new(2.0, 3.0),
            PixelPoint::new(5.0, 4.0),
            true,
        )
        .unwrap();
        assert_eq!(count(&m), 3);
        assert!(m[[3, 2]] && m[[3, 4]] && !m[[3, 5]] && !m[[4, 2]]);
        // Clipped at the border.
        fill_rect(
            &mut m.view_mut(),
            PixelPoint::new(-5.0, -5.0),
            PixelPoint::new(1.0, 1.0),
            true,
        )
        .unwrap();
        assert!(m[[0, 0]]);
    }

    #[test]
    fn rotated_rect_by_zero_equals_rect_and_quarter_turn_swaps_extents() {
        let mut a = Array2::from_elem((20, 20), 0u8);
        let mut b = a.clone();
        fill_rect(
            &mut a.view_mut(),
            PixelPoint::new(4.0, 6.0),
            PixelPoint::new(12.0, 10.0),
            7,
        )
        .unwrap();
        fill_rotated_rect(
            &mut b.view_mut(),
            PixelPoint::new(8.0, 8.0),
            4.0,
            2.0,
            0.0,
            7,
        )
        .unwrap();
        assert_eq!(a, b);
        let mut c = Array2::from_elem((20, 20), 0u8);
        fill_rotated_rect(
            &mut c.view_mut(),
            PixelPoint::new(10.0, 10.0),
            4.0,
            2.0,
            std::f64::consts::FRAC_PI_2,
            1,
        )
        .unwrap();
        let rows: Vec<usize> = (0..20)
            .filter(|&r| c.row(r).iter().any(|&v| v == 1))
            .collect();
        assert_eq!(rows.len(), 8);
    }

    #[test]
    fn disc_area_is_close_to_pi_r_squared() {
        let mut m = Array2::from_elem((100, 100), false);
        fill_disc(&mut m.view_mut(), PixelPoint::new(50.0, 50.0), 20.0, true).unwrap();
        let area = count(&m) as f64;
        assert!((area - std::f64::consts::PI * 400.0).abs() < 40.0, "{area}");
    }

    #[test]
    fn triangle_polygon_and_thick_line() {
        let mut m = Array2::from_elem((10, 10), false);
        let tri = [
            PixelPoint::new(0.0, 0.0),
            PixelPoint::new(10.0, 0.0),
            PixelPoint::new(0.0, 10.0),
        ];
        fill_polygon(&mut m.view_mut(), &tri, true).unwrap();
        // Cells with centre x + y < 10: 1 + 2 + ... + 9 + (diagonal cells have x+y = r+c+1 < 10).
        assert_eq!(count(&m), 45);
        let mut l = Array2::from_elem((10, 10), false);
        fill_thick_line(
            &mut l.view_mut(),
            PixelPoint::new(1.5, 5.5),
            PixelPoint::new(8.5, 5.5),
            1.0,
            true,
        )
        .unwrap();
        assert_eq!(count(&l), 8);
        assert!(fill_polygon(&mut m.view_mut(), &tri[..2], true).is_err());
        assert!(fill_disc(&mut m.view_mut(), PixelPoint::new(f64::NAN, 0.0), 1.0, true).is_err());
        assert!(fill_disc(&mut m.view_mut(), PixelPoint::new(1.0, 0.0), -1.0, true).is_err());
    }
}
