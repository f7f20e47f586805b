//! Mirroring an instruction left to right, for a view flipped horizontally (test-time
//! augmentation of a grounder: the flipped view with the mirrored instruction names the mirrored
//! goal).

use super::{Descriptor, Meaning, Region};
use crate::side::Side;

/// The horizontal words of the grammar and their mirror images.
const SWAPS: [(&str, &str); 4] = [
    ("left", "right"),
    ("right", "left"),
    ("leftmost", "rightmost"),
    ("rightmost", "leftmost"),
];

/// `text` with every horizontal word (*left*, *right*, *leftmost*, *rightmost*; words as
/// [`parse`](super::parse) splits them, at every non-alphanumeric character) swapped for its
/// mirror image, in the same case style (*Left* → *Right*, *LEFT* → *RIGHT*); everything else is
/// kept byte for byte. For every text the grammar understands, `parse(mirror_text(t))` is
/// `parse(t)` [mirrored](Meaning::mirrored) — a category phrase of a custom vocabulary that
/// itself contains one of these words is mirrored too.
pub fn mirror_text(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 8);
    let mut word = String::new();
    let flush = |word: &mut String, out: &mut String| {
        let lower = word.to_lowercase();
        match SWAPS.iter().find(|(w, _)| *w == lower) {
            Some((_, m)) => out.push_str(&same_case(word, m)),
            None => out.push_str(word),
        }
        word.clear();
    };
    for c in text.chars() {
        if c.is_alphanumeric() {
            word.push(c);
        } else {
            flush(&mut word, &mut out);
            out.push(c);
        }
    }
    flush(&mut word, &mut out);
    out
}

/// `to` (lowercase) in the case style of `like`: all capitals, a capital first letter, or
/// lowercase.
fn same_case(like: &str, to: &str) -> String {
    let letters = || like.chars().filter(|c| c.is_alphabetic());
    if letters().count() > 1 && letters().all(char::is_uppercase) {
        to.to_uppercase()
    } else if like.chars().next().is_some_and(char::is_uppercase) {
        let mut c = to.chars();
        c.next()
            .map(|f| f.to_uppercase().chain(c).collect())
            .unwrap_or_default()
    } else {
        to.to_string()
    }
}

impl Side {
    /// The side mirrored left to right (`Left` ↔ `Right`; `Top` and `Bottom` stay).
    pub fn mirrored(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
            s => s,
        }
    }
}

impl Region {
    /// The cell of the 3×3 grid mirrored left to right (column `c` → `2 − c`).
    pub fn mirrored(self) -> Region {
        match self {
            Region::UpperLeft => Region::UpperRight,
            Region::UpperRight => Region::UpperLeft,
            Region::Left => Region::Right,
            Region::Right => Region::Left,
            Region::LowerLeft => Region::LowerRight,
            Region::LowerRight => Region::LowerLeft,
            r => r,
        }
    }
}

impl Descriptor {
    /// The descriptor of the mirrored layout: the mirrored region, or the same rank counted from
    /// the mirrored side.
    pub fn mirrored(self) -> Descriptor {
        match self {
            Descriptor::Region(r) => Descriptor::Region(r.mirrored()),
            Descriptor::Ordinal { rank, from } => Descriptor::Ordinal {
                rank,
                from: from.mirrored(),
            },
        }
    }
}

impl Meaning {
    /// The meaning in the view flipped left to right: the same category and instance, the
    /// mirrored side and descriptor.
    pub fn mirrored(&self) -> Meaning {
        Meaning {
            category: self.category.clone(),
            side: self.side.map(Side::mirrored),
            descriptor: self.descriptor.map(Descriptor::mirrored),
            instance: self.instance,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn horizontal_words_swap_in_their_case_and_nothing_else_changes() {
        assert_eq!(
            mirror_text("Go to the LEFT side of the second chair from the right."),
            "Go to the RIGHT side of the second chair from the left."
        );
        assert_eq!(
            mirror_text("Left-hand side of the leftmost table, upper-right corner"),
            "Right-hand side of the rightmost table, upper-left corner"
        );
        // Words that only contain the letters are kept (bright, lefty), as is other text.
        assert_eq!(
            mirror_text("the bright lefty sofa  ahead\t"),
            "the bright lefty sofa  ahead\t"
        );
        assert_eq!(mirror_text(""), "");
        assert_eq!(mirror_text("right"), "left");
    }

    #[test]
    fn mirroring_twice_is_the_identity() {
        for r in Region::ALL {
            assert_eq!(r.mirrored().mirrored(), r);
        }
        for s in Side::ALL {
            assert_eq!(s.mirrored().mirrored(), s);
        }
        let t = "Navigate to the Rightmost bed, left of it";
        assert_eq!(mirror_text(&mirror_text(t)), t);
    }
}
