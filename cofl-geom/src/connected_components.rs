//! Connected components of a mask, with per-instance pixel count, bounding box and centroid.
//!
//! Labels run `1..=n` in raster-scan order of each component's first pixel, as
//! `scipy.ndimage.label` numbers them; 0 is the background.

use ndarray::{Array2, ArrayView2};

use crate::error::{Result, check_nonempty};
use crate::math::{Cell, NEIGHBORS_4, NEIGHBORS_8, PixelPoint};

/// Which neighbours join two set pixels into one component.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Connectivity {
    /// Edge neighbours only.
    Four,
    /// Edge and corner neighbours.
    #[default]
    Eight,
}

/// An inclusive cell bounding box.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellBox {
    /// Smallest row.
    pub min_row: usize,
    /// Smallest column.
    pub min_col: usize,
    /// Largest row (inclusive).
    pub max_row: usize,
    /// Largest column (inclusive).
    pub max_col: usize,
}

/// One connected component.
#[derive(Debug, Clone, PartialEq)]
pub struct Component {
    /// Its label in [`Components::labels`] (≥ 1).
    pub label: u32,
    /// Number of pixels.
    pub pixel_count: usize,
    /// Inclusive bounding box in cells.
    pub bbox: CellBox,
    /// Mean of the cell centres, in pixel space (`x = mean col + ½`, `y = mean row + ½`).
    pub centroid: PixelPoint,
    /// The first pixel in raster-scan order.
    pub first_cell: Cell,
}

/// The labelling of a mask.
#[derive(Debug, Clone, PartialEq)]
pub struct Components {
    /// 0 on background, `k` on the pixels of `components[k-1]`.
    pub labels: Array2<u32>,
    /// The components, ordered by label.
    pub components: Vec<Component>,
}

impl Components {
    /// The mask of component `label` (all false for an unknown label).
    pub fn mask_of(&self, label: u32) -> Array2<bool> {
        self.labels.mapv(|l| l == label && label != 0)
    }
}

/// Label the connected components of the `true` pixels of `mask`.
pub fn connected_components(
    mask: &ArrayView2<bool>,
    connectivity: Connectivity,
) -> Result<Components> {
    let (rows, cols) = mask.dim();
    check_nonempty("mask", (rows, cols))?;
    let offsets: Vec<(isize, isize)> = match connectivity {
        Connectivity::Four => NEIGHBORS_4.to_vec(),
        Connectivity::Eight => NEIGHBORS_8.iter().map(|&(dr, dc, _)| (dr, dc)).collect(),
    };
    let mut labels = Array2::<u32>::zeros((rows, cols));
    let mut components = Vec::new();
    let mut stack: Vec<Cell> = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            if !mask[[r, c]] || labels[[r, c]] != 0 {
                continue;
            }
            let label = components.len() as u32 + 1;
            labels[[r, c]] = label;
            stack.push((r, c));
            let (mut n, mut sr, mut sc) = (0usize, 0f64, 0f64);
            let mut bbox = CellBox {
                min_row: r,
                min_col: c,
                max_row: r,
                max_col: c,
            };
            while let Some((pr, pc)) = stack.pop() {
                n += 1;
                sr += pr as f64;
                sc += pc as f64;
                bbox.min_row = bbox.min_row.min(pr);
                bbox.max_row = bbox.max_row.max(pr);
                bbox.min_col = bbox.min_col.min(pc);
                bbox.max_col = bbox.max_col.max(pc);
                for &(dr, dc) in &offsets {
                    let (qr, qc) = (pr as isize + dr, pc as isize + dc);
                    if qr < 0 || qc < 0 || qr >= rows as isize || qc >= cols as isize {
                        continue;
                    }
                    let q = (qr as usize, qc as usize);
                    if mask[q] && labels[q] == 0 {
                        labels[q] = label;
                        stack.push(q);
                    }
                }
            }
            components.push(Component {
                label,
                pixel_count: n,
                bbox,
                centroid: PixelPoint::new(sc / n as f64 + 0.5, sr / n as f64 + 0.5),
                first_cell: (r, c),
            });
        }
    }
    Ok(Components { labels, components })
}

/// Instances of one label value in a label map: the components of `labels == value`.
pub fn instances_of<T: PartialEq + Copy>(
    labels: &ArrayView2<T>,
    value: T,
    connectivity: Connectivity,
) -> Result<Components> {
    connected_components(&labels.mapv(|v| v == value).view(), connectivity)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn diagonal_pixels_join_only_with_eight_connectivity() {
        let m = array![
            [true, false, false],
            [false, true, false],
            [false, false, true]
        ];
        assert_eq!(
            connected_components(&m.view(), Connectivity::Eight)
                .unwrap()
                .components
                .len(),
            1
        );
        let four = connected_components(&m.view(), Connectivity::Four).unwrap();
        assert_eq!(four.components.len(), 3);
        assert_eq!(four.labels[[2, 2]], 3);
    }

    #[test]
    fn stats_of_a_rectangle() {
        let mut m = Array2::from_elem((6, 8), false);
        for r in 1..4 {
            for c in 2..7 {
                m[[r, c]] = true;
            }
        }
        m[[5, 0]] = true;
        let cc = connected_components(&m.view(), Connectivity::Four).unwrap();
        assert_eq!(cc.components.len(), 2);
        let a = &cc.components[0];
        assert_eq!(a.pixel_count, 15);
        assert_eq!(
            a.bbox,
            CellBox {
                min_row: 1,
                min_col: 2,
                max_row: 3,
                max_col: 6
            }
        );
        assert_eq!(a.centroid, PixelPoint::new(4.5, 2.5));
        assert_eq!(cc.components[1].first_cell, (5, 0));
        assert_eq!(cc.mask_of(2).iter().filter(|&&b| b).count(), 1);
    }

    #[test]
    fn instances_of_a_label_value() {
        let l = array![[0u8, 3, 3, 0], [0, 0, 0, 0], [3, 0, 5, 5]];
        let cc = instances_of(&l.view(), 3, Connectivity::Eight).unwrap();
        assert_eq!(cc.components.len(), 2);
    }
}
