//! Where an instance is: the 3×3 [`Region`] grid, the [`Descriptor`] that singles one instance
//! out, [`describe`] (instance → descriptor) and [`resolve`] (descriptor → instance), by the
//! rules in the [module docs](super).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::InstructionError;
use crate::side::Side;

/// A cell of the 3×3 grid over the image (x right, y down).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Region {
    /// Row 0, column 0 (*"upper left"*, *"top left"*).
    UpperLeft,
    /// Row 0, column 1 (*"upper"*, *"top"*).
    Top,
    /// Row 0, column 2 (*"upper right"*, *"top right"*).
    UpperRight,
    /// Row 1, column 0 (*"left"*).
    Left,
    /// Row 1, column 1 (*"middle"*, *"centre"*, *"center"*, *"central"*).
    Centre,
    /// Row 1, column 2 (*"right"*).
    Right,
    /// Row 2, column 0 (*"lower left"*, *"bottom left"*).
    LowerLeft,
    /// Row 2, column 1 (*"lower"*, *"bottom"*).
    Bottom,
    /// Row 2, column 2 (*"lower right"*, *"bottom right"*).
    LowerRight,
}

impl Region {
    /// All nine regions in row-major order.
    pub const ALL: [Region; 9] = [
        Region::UpperLeft,
        Region::Top,
        Region::UpperRight,
        Region::Left,
        Region::Centre,
        Region::Right,
        Region::LowerLeft,
        Region::Bottom,
        Region::LowerRight,
    ];

    /// The region of grid cell (`row`, `col`), each in `0..3`; `None` outside the grid.
    pub fn from_cell(row: usize, col: usize) -> Option<Region> {
        if row < 3 && col < 3 {
            Some(Self::ALL[row * 3 + col])
        } else {
            None
        }
    }

    /// The grid row: 0 (top), 1 or 2 (bottom).
    pub fn row(self) -> usize {
        (self as usize) / 3
    }

    /// The grid column: 0 (left), 1 or 2 (right).
    pub fn col(self) -> usize {
        (self as usize) % 3
    }

    /// The region of a normalized point `[x, y]`: a coordinate `v` is in cell 0 when `3v < 1`,
    /// in cell 1 when `3v < 2` and in cell 2 otherwise (values below 0 fall in cell 0, values
    /// above 1 and NaN in cell 2).
    pub fn of_point(point: [f64; 2]) -> Region {
        Self::ALL[cell(point[1]) * 3 + cell(point[0])]
    }

    /// The snake_case name used in JSON (`upper_left`, `centre`, …).
    pub fn as_str(self) -> &'static str {
        match self {
            Region::UpperLeft => "upper_left",
            Region::Top => "top",
            Region::UpperRight => "upper_right",
            Region::Left => "left",
            Region::Centre => "centre",
            Region::Right => "right",
            Region::LowerLeft => "lower_left",
            Region::Bottom => "bottom",
            Region::LowerRight => "lower_right",
        }
    }
}

impl fmt::Display for Region {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The error of parsing a [`Region`] from its name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown region {0:?} (expected upper_left, top, upper_right, left, centre, right, lower_left, bottom or lower_right)"
)]
pub struct ParseRegionError(pub String);

impl FromStr for Region {
    type Err = ParseRegionError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let wanted = s.trim().to_ascii_lowercase();
        Self::ALL
            .into_iter()
            .find(|r| r.as_str() == wanted)
            .ok_or_else(|| ParseRegionError(s.to_string()))
    }
}

/// The grid cell of one normalized coordinate.
fn cell(v: f64) -> usize {
    if 3.0 * v < 1.0 {
        0
    } else if 3.0 * v < 2.0 {
        1
    } else {
        2
    }
}

/// A relative descriptor that singles one instance of a category out.
///
/// Serialized externally tagged in snake_case: `{"region": "lower_left"}`,
/// `{"ordinal": {"rank": 2, "from": "left"}}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Descriptor {
    /// The only instance in a cell of the 3×3 grid (*"the chair in the lower left"*).
    Region(Region),
    /// The `rank`-th instance counted from one side of the image (*"the second table from the
    /// left"*, *"the first chair from the top"*).
    Ordinal {
        /// The 1-based rank.
        rank: usize,
        /// The side of the image the counting starts from.
        from: Side,
    },
}

impl Descriptor {
    /// The instance this descriptor denotes, by the rules in the [module docs](super); `None`
    /// when no instance or several match, the rank is 0, or a centroid is invalid.
    pub fn resolve(&self, instances: &[[f64; 2]]) -> Option<usize> {
        if validate(instances).is_err() {
            return None;
        }
        match *self {
            Descriptor::Region(region) => {
                let mut inside =
                    (0..instances.len()).filter(|&i| Region::of_point(instances[i]) == region);
                let first = inside.next()?;
                inside.next().is_none().then_some(first)
            }
            Descriptor::Ordinal { rank, from } => {
                if rank == 0 {
                    return None;
                }
                let key = |p: [f64; 2]| match from {
                    Side::Left => p[0],
                    Side::Right => -p[0],
                    Side::Top => p[1],
                    Side::Bottom => -p[1],
                };
                (0..instances.len()).find(|&i| {
                    let k = key(instances[i]);
                    let mut before = 0;
                    for (j, &p) in instances.iter().enumerate() {
                        if j != i {
                            let kj = key(p);
                            if kj == k {
                                return false;
                            }
                            if kj < k {
                                before += 1;
                            }
                        }
                    }
                    before + 1 == rank
                })
            }
        }
    }
}

/// The instance a descriptor denotes; see [`Descriptor::resolve`].
pub fn resolve(descriptor: &Descriptor, instances: &[[f64; 2]]) -> Option<usize> {
    descriptor.resolve(instances)
}

/// Checks that every centroid is a finite point of `[0, 1]²`.
pub(super) fn validate(instances: &[[f64; 2]]) -> Result<(), InstructionError> {
    for (index, &centroid) in instances.iter().enumerate() {
        if !centroid.iter().all(|v| (0.0..=1.0).contains(v)) {
            return Err(InstructionError::InvalidCentroid { index, centroid });
        }
    }
    Ok(())
}

/// The descriptor that singles out `instance` among `instances`, by the rules in the
/// [module docs](super): `None` for a lone instance, a region when the instance is alone in its
/// grid cell, otherwise an ordinal along its best separated axis counted from the nearer end.
///
/// # Errors
///
/// [`InstructionError::InvalidCentroid`], [`InstructionError::InstanceOutOfRange`] and
/// [`InstructionError::Indistinguishable`].
pub fn describe(
    instances: &[[f64; 2]],
    instance: usize,
) -> Result<Option<Descriptor>, InstructionError> {
    validate(instances)?;
    let Some(&target) = instances.get(instance) else {
        return Err(InstructionError::InstanceOutOfRange {
            instance,
            count: instances.len(),
        });
    };
    if instances.len() == 1 {
        return Ok(None);
    }
    let others = || {
        instances
            .iter()
            .enumerate()
            .filter(move |&(j, _)| j != instance)
            .map(|(_, &p)| p)
    };
    let region = Region::of_point(target);
    if others().all(|p| Region::of_point(p) != region) {
        return Ok(Some(Descriptor::Region(region)));
    }
    let gap = |axis: usize| {
        others()
            .map(|p| (p[axis] - target[axis]).abs())
            .fold(f64::INFINITY, f64::min)
    };
    let (gx, gy) = (gap(0), gap(1));
    if gx == 0.0 && gy == 0.0 {
        return Err(InstructionError::Indistinguishable { instance });
    }
    let axis = if gx >= gy { 0 } else { 1 };
    let smaller = others().filter(|p| p[axis] < target[axis]).count();
    let larger = others().filter(|p| p[axis] > target[axis]).count();
    let (near, far) = if axis == 0 {
        (Side::Left, Side::Right)
    } else {
        (Side::Top, Side::Bottom)
    };
    Ok(Some(if smaller <= larger {
        Descriptor::Ordinal {
            rank: smaller + 1,
            from: near,
        }
    } else {
        Descriptor::Ordinal {
            rank: larger + 1,
            from: far,
        }
    }))
}
