//! The four sides of a target, in image coordinates (x right, y down).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// A side of a target instance in the BEV image frame: `Left` = smaller column, `Right` = larger
/// column, `Top` = smaller row, `Bottom` = larger row. Instructions that say *front*/*ahead* mean
/// `Top` and *back*/*behind* mean `Bottom`, as the paper's prompts do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// Toward column 0.
    Left,
    /// Toward column W−1.
    Right,
    /// Toward row 0 (the image's top; "front" / "ahead" in instructions).
    Top,
    /// Toward row H−1 (the image's bottom; "back" / "behind" in instructions).
    Bottom,
}

impl Side {
    /// All four sides, in the order left, right, top, bottom.
    pub const ALL: [Side; 4] = [Side::Left, Side::Right, Side::Top, Side::Bottom];

    /// The lowercase name used on the command line and in JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
            Side::Top => "top",
            Side::Bottom => "bottom",
        }
    }
}

impl fmt::Display for Side {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The error of parsing a [`Side`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown side {0:?} (expected left, right, top or bottom)")]
pub struct ParseSideError(pub String);

impl FromStr for Side {
    type Err = ParseSideError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "left" => Ok(Side::Left),
            "right" => Ok(Side::Right),
            "top" => Ok(Side::Top),
            "bottom" => Ok(Side::Bottom),
            _ => Err(ParseSideError(s.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_through_text() {
        for side in Side::ALL {
            assert_eq!(side.as_str().parse::<Side>(), Ok(side));
            assert_eq!(side.to_string(), side.as_str());
        }
        assert!("up".parse::<Side>().is_err());
    }
}
