//! The true-goal hint of the goal-input diagnostic (issue 15): the goal band of a sample's
//! annotation painted into its view, so that a model trained and evaluated on hinted views is
//! given where the goal is instead of having to ground the instruction.
//!
//! This is a diagnostic, not a method: a hinted model's rollouts say how well the field can be
//! learned once the goal is known, which splits "the model cannot ground the instruction" from
//! "the model cannot produce a field that avoids obstacles and converges". The hint only covers
//! free pixels (the goal band, dilated by [`HINT_RADIUS_PX`] within free space), so every
//! obstacle stays visible.

use image::RgbImage;
use ndarray::Array2;

/// Colour of the hint (pure magenta: no label of the default label map and no texture of the
/// renderer uses it).
pub const HINT_COLOR: [u8; 3] = [255, 0, 255];

/// Chebyshev radius, in pixels of the semantic map, by which the goal band is widened before it is
/// painted (the band is 2 px wide by default, about one pixel once a 224² view is resized to 128²).
pub const HINT_RADIUS_PX: usize = 3;

/// Free pixels within Chebyshev distance `radius` of a `sources` pixel.
pub fn hint_mask(sources: &Array2<bool>, free: &Array2<bool>, radius: usize) -> Array2<bool> {
    let (h, w) = sources.dim();
    // Separable dilation by a (2r+1)² square: rows, then columns.
    let mut rows = Array2::from_elem((h, w), false);
    for r in 0..h {
        for c in 0..w {
            let (lo, hi) = (
                c.saturating_sub(radius),
                (c + radius).min(w.saturating_sub(1)),
            );
            rows[[r, c]] = (lo..=hi).any(|k| sources[[r, k]]);
        }
    }
    let mut out = Array2::from_elem((h, w), false);
    for r in 0..h {
        let (lo, hi) = (
            r.saturating_sub(radius),
            (r + radius).min(h.saturating_sub(1)),
        );
        for c in 0..w {
            out[[r, c]] = free[[r, c]] && (lo..=hi).any(|k| rows[[k, c]]);
        }
    }
    out
}

/// Paint the hint of `sources` (the goal band of an annotation, with its `free` mask, both of the
/// semantic map's size) into `image`, which may have another size (nearest pixel of the mask).
/// A mask without a `true` pixel leaves the image unchanged.
pub fn paint_goal_hint(image: &mut RgbImage, sources: &Array2<bool>, free: &Array2<bool>) {
    let mask = hint_mask(sources, free, HINT_RADIUS_PX);
    let (h, w) = mask.dim();
    if h == 0 || w == 0 {
        return;
    }
    let (iw, ih) = (image.width() as usize, image.height() as usize);
    for y in 0..ih {
        let r = ((y * h) / ih).min(h - 1);
        for x in 0..iw {
            let c = ((x * w) / iw).min(w - 1);
            if mask[[r, c]] {
                image.put_pixel(x as u32, y as u32, image::Rgb(HINT_COLOR));
            }
        }
    }
}

/// The cells of a `g × g` grid over a map of `sources`' size that hold at least one source pixel,
/// row-major (cell `(i, j)` covers rows `⌊i·H/g⌋..⌊(i+1)·H/g⌋` and the same for columns).
pub fn goal_cells(sources: &Array2<bool>, g: usize) -> Vec<bool> {
    let (h, w) = sources.dim();
    let mut cells = vec![false; g * g];
    if g == 0 || h == 0 || w == 0 {
        return cells;
    }
    for ((r, c), &s) in sources.indexed_iter() {
        if s {
            cells[((r * g) / h) * g + (c * g) / w] = true;
        }
    }
    cells
}

/// Paint whole cells of a `g × g` grid over `image` (row-major `cells`, `g·g` entries) in
/// [`HINT_COLOR`]: the hint of a model that is told, or predicts, the goal at the resolution of a
/// grid — the format a goal predictor's output can be painted in without knowing free space. A
/// `cells` of the wrong length or without a `true` leaves the image unchanged.
pub fn paint_cell_hint(image: &mut RgbImage, cells: &[bool], g: usize) {
    if g == 0 || cells.len() != g * g {
        return;
    }
    let (iw, ih) = (image.width() as usize, image.height() as usize);
    for y in 0..ih {
        let i = (y * g) / ih;
        for x in 0..iw {
            if cells[i * g + (x * g) / iw] {
                image.put_pixel(x as u32, y as u32, image::Rgb(HINT_COLOR));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_hints_paint_the_cells_that_hold_a_source() {
        let mut sources = Array2::from_elem((8, 12), false);
        sources[[1, 2]] = true; // cell (0, 0) of a 4 × 4 grid (2 × 3 pixels per cell)
        sources[[7, 11]] = true; // cell (3, 3)
        let cells = goal_cells(&sources, 4);
        let set: Vec<usize> = (0..16).filter(|&k| cells[k]).collect();
        assert_eq!(set, vec![0, 15]);
        // Brute force against the cell bounds on an image of another size.
        let mut img = RgbImage::from_pixel(10, 6, image::Rgb([9, 9, 9]));
        paint_cell_hint(&mut img, &cells, 4);
        for y in 0..6u32 {
            for x in 0..10u32 {
                let (i, j) = ((y as usize * 4) / 6, (x as usize * 4) / 10);
                let want = if cells[i * 4 + j] {
                    HINT_COLOR
                } else {
                    [9, 9, 9]
                };
                assert_eq!(img.get_pixel(x, y).0, want, "({x}, {y})");
            }
        }
        let mut same = RgbImage::from_pixel(10, 6, image::Rgb([9, 9, 9]));
        paint_cell_hint(&mut same, &cells[..15], 4);
        paint_cell_hint(&mut same, &[false; 16], 4);
        assert!(same.pixels().all(|p| p.0 == [9, 9, 9]));
    }

    #[test]
    fn the_mask_is_the_brute_force_dilation_restricted_to_free_space() {
        let (h, w) = (9, 11);
        let mut sources = Array2::from_elem((h, w), false);
        sources[[2, 3]] = true;
        sources[[7, 9]] = true;
        let free = Array2::from_shape_fn((h, w), |(r, c)| (r + 2 * c) % 5 != 0);
        for radius in 0..4 {
            let m = hint_mask(&sources, &free, radius);
            for ((r, c), &v) in m.indexed_iter() {
                let near = sources.indexed_iter().any(|((sr, sc), &s)| {
                    s && sr.abs_diff(r) <= radius && sc.abs_diff(c) <= radius
                });
                assert_eq!(v, near && free[[r, c]], "radius {radius} at ({r}, {c})");
            }
        }
    }

    #[test]
    fn painting_maps_the_mask_to_the_image_size_and_leaves_the_rest() {
        let mut sources = Array2::from_elem((8, 8), false);
        sources[[0, 0]] = true;
        let free = Array2::from_elem((8, 8), true);
        let mut img = RgbImage::from_pixel(4, 4, image::Rgb([1, 2, 3]));
        paint_goal_hint(&mut img, &sources, &free);
        // The dilated mask covers rows and columns 0..=3 of the 8² map: the top-left 2² pixels.
        for y in 0..4 {
            for x in 0..4 {
                let want = if x < 2 && y < 2 {
                    HINT_COLOR
                } else {
                    [1, 2, 3]
                };
                assert_eq!(img.get_pixel(x, y).0, want, "({x}, {y})");
            }
        }
        let none = Array2::from_elem((8, 8), false);
        let mut img2 = RgbImage::from_pixel(4, 4, image::Rgb([1, 2, 3]));
        paint_goal_hint(&mut img2, &none, &free);
        assert!(img2.pixels().all(|p| p.0 == [1, 2, 3]));
    }
}
