//! Left-right mirroring of a training example (data augmentation): the view flipped, every
//! normalized point `(u, v)` mapped to `(1 − u, v)`, every field vector `(x, y)` to `(−x, y)`, the
//! grids' columns reversed and the instruction mirrored
//! ([`cofl_annotate::instruction::mirror_text`]: *left* ↔ *right*, whose parse is the mirrored
//! meaning). With pixel column `c` covering `u ∈ [c/W, (c+1)/W)` (DESIGN.md), `u ↦ 1 − u` is
//! exactly the flip of the view, so the mirrored example is the example of the mirrored scene; the
//! synthetic scenes' distribution (random layouts, sun azimuth and camera yaw) is symmetric under
//! it.

use crate::loader::Example;

/// Whether the example drawn with `seed` is mirrored when [`crate::loader::LoaderConfig::mirror`]
/// is on: half of them, fixed by the seed (so a resumed epoch mirrors the same ones).
pub fn mirror_pick(seed: u64) -> bool {
    // One SplitMix64 round: the example seeds differ in many bits, so any bit of a good mix works.
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)) >> 63 == 1
}

/// A row-major `g × g` grid with its columns reversed (unchanged when it is not square).
fn flip_grid<T: Copy>(grid: &[T]) -> Vec<T> {
    let g = grid.len().isqrt();
    if g * g != grid.len() {
        return grid.to_vec();
    }
    (0..grid.len())
        .map(|k| grid[(k / g) * g + (g - 1 - k % g)])
        .collect()
}

impl Example {
    /// The example mirrored left to right (see the module docs). Mirroring twice gives the
    /// example back.
    pub fn mirrored(&self) -> Example {
        let point = |p: &[f32; 2]| [1.0 - p[0], p[1]];
        Example {
            id: self.id.clone(),
            image: image::imageops::flip_horizontal(&self.image),
            instruction: cofl_annotate::instruction::mirror_text(&self.instruction),
            start: [1.0 - self.start[0], self.start[1]],
            trajectory: self.trajectory.iter().map(point).collect(),
            queries: self.queries.iter().map(point).collect(),
            targets: self.targets.iter().map(|t| [-t[0], t[1]]).collect(),
            goal_grid: flip_grid(&self.goal_grid),
            semantic: flip_grid(&self.semantic),
            target_labels: self.target_labels.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, RgbImage};

    fn example() -> Example {
        Example {
            id: "s/0".into(),
            image: RgbImage::from_fn(3, 2, |x, y| Rgb([x as u8, y as u8, 7])),
            instruction: "go to the left side of the rightmost chair".into(),
            start: [0.25, 0.5],
            trajectory: vec![[0.25, 0.5], [0.75, 0.125]],
            queries: vec![[0.0, 0.0], [0.5, 0.75]],
            targets: vec![[0.5, -0.25], [-1.0, 0.0]],
            goal_grid: vec![0.5, 0.0, 0.25, 0.25],
            semantic: vec![1, 2, 3, 4, 5, 6, 7, 8, 9],
            target_labels: vec![3],
        }
    }

    #[test]
    fn every_part_is_mirrored_and_twice_is_the_identity() {
        let e = example();
        let m = e.mirrored();
        assert_eq!(m.image.get_pixel(0, 1), &Rgb([2, 1, 7]));
        assert_eq!(m.image.get_pixel(2, 0), &Rgb([0, 0, 7]));
        assert_eq!(m.instruction, "go to the right side of the leftmost chair");
        assert_eq!(m.start, [0.75, 0.5]);
        assert_eq!(m.trajectory, vec![[0.75, 0.5], [0.25, 0.125]]);
        assert_eq!(m.queries, vec![[1.0, 0.0], [0.5, 0.75]]);
        assert_eq!(m.targets, vec![[-0.5, -0.25], [1.0, 0.0]]);
        assert_eq!(m.goal_grid, vec![0.0, 0.5, 0.25, 0.25]);
        assert_eq!(m.semantic, vec![3, 2, 1, 6, 5, 4, 9, 8, 7]);
        assert_eq!(m.target_labels, vec![3]);
        let back = m.mirrored();
        assert_eq!(back.image, e.image);
        assert_eq!(
            (
                &back.instruction,
                back.start,
                &back.trajectory,
                &back.queries
            ),
            (&e.instruction, e.start, &e.trajectory, &e.queries)
        );
        assert_eq!((&back.targets, &back.goal_grid), (&e.targets, &e.goal_grid));
        assert_eq!(back.semantic, e.semantic);
    }

    #[test]
    fn half_of_the_seeds_are_picked() {
        let n = (0..10_000u64)
            .filter(|&i| mirror_pick(i.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 77))
            .count();
        assert!((4_800..5_200).contains(&n), "{n}");
    }
}
