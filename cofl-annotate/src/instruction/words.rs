//! The words of the instruction grammar: tokenizing, the reserved words, and the word classes
//! (side, region, ordinal, superlative and reference words) that synthesis emits and the parser
//! recognizes.

use crate::side::Side;

/// Splits text into lowercase words at every character that is not alphanumeric.
pub(super) fn tokenize(text: &str) -> Vec<String> {
    text.split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_lowercase)
        .collect()
}

/// The normalized form of a phrase: its words joined by single spaces.
pub(super) fn normalize(text: &str) -> String {
    tokenize(text).join(" ")
}

/// Grammar words of the instruction templates besides region, side, ordinal and superlative
/// words.
const GRAMMAR_WORDS: [&str; 38] = [
    "a", "an", "the", "please", "can", "could", "would", "you", "me", "go", "navigate", "move",
    "head", "take", "walk", "get", "travel", "proceed", "approach", "over", "to", "toward",
    "towards", "of", "side", "hand", "in", "on", "at", "from", "behind", "above", "below",
    "corner", "part", "end", "edge", "middle",
];

/// Whether `word` (lowercase) belongs to the instruction grammar: articles, verbs, prepositions,
/// side and region words, ordinals (*second*, *2nd*) and superlatives (*leftmost*). A
/// [`Vocabulary`](super::Vocabulary) phrase must contain at least one word that is not reserved.
pub fn is_reserved_word(word: &str) -> bool {
    GRAMMAR_WORDS.contains(&word)
        || side_word(word).is_some()
        || region_word(word).is_some()
        || superlative(word).is_some()
        || ordinal(word).is_some()
}

/// Ordinal words, index 0 = rank 1.
pub(super) const ORDINAL_WORDS: [&str; 20] = [
    "first",
    "second",
    "third",
    "fourth",
    "fifth",
    "sixth",
    "seventh",
    "eighth",
    "ninth",
    "tenth",
    "eleventh",
    "twelfth",
    "thirteenth",
    "fourteenth",
    "fifteenth",
    "sixteenth",
    "seventeenth",
    "eighteenth",
    "nineteenth",
    "twentieth",
];

/// The numeral form of an ordinal (`2nd`, `11th`, `23rd`).
pub(super) fn ordinal_numeral(rank: usize) -> String {
    let suffix = match (rank % 10, rank % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{rank}{suffix}")
}

/// The side a side word names when followed by *of*.
pub(super) fn side_word(word: &str) -> Option<Side> {
    match word {
        "left" => Some(Side::Left),
        "right" => Some(Side::Right),
        "front" | "ahead" | "top" | "upper" => Some(Side::Top),
        "back" | "rear" | "bottom" | "lower" => Some(Side::Bottom),
        _ => None,
    }
}

/// The side a stand-alone side preposition names.
pub(super) fn side_preposition(word: &str) -> Option<Side> {
    match word {
        "behind" | "below" => Some(Side::Bottom),
        "above" => Some(Side::Top),
        _ => None,
    }
}

/// One word of a region description.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum RegionWord {
    /// Row 0.
    Upper,
    /// Row 2.
    Lower,
    /// Column 0.
    Left,
    /// Column 2.
    Right,
    /// The middle row and/or column.
    Middle,
}

/// The region meaning of a word.
pub(super) fn region_word(word: &str) -> Option<RegionWord> {
    match word {
        "upper" | "top" => Some(RegionWord::Upper),
        "lower" | "bottom" => Some(RegionWord::Lower),
        "left" => Some(RegionWord::Left),
        "right" => Some(RegionWord::Right),
        "middle" | "centre" | "center" | "central" => Some(RegionWord::Middle),
        _ => None,
    }
}

/// The side a superlative counts from (rank 1).
pub(super) fn superlative(word: &str) -> Option<Side> {
    match word {
        "leftmost" => Some(Side::Left),
        "rightmost" => Some(Side::Right),
        "topmost" | "uppermost" => Some(Side::Top),
        "bottommost" | "lowermost" => Some(Side::Bottom),
        _ => None,
    }
}

/// The rank of an ordinal word (`second`) or numeral (`2nd`): `None` when the word is no
/// ordinal, `Some(Err(()))` for a zero numeral.
pub(super) fn ordinal(word: &str) -> Option<Result<usize, ()>> {
    if let Some(i) = ORDINAL_WORDS.iter().position(|&w| w == word) {
        return Some(Ok(i + 1));
    }
    let digits = word.len() - word.trim_start_matches(|c: char| c.is_ascii_digit()).len();
    let (number, suffix) = word.split_at(digits);
    if digits == 0 || !matches!(suffix, "st" | "nd" | "rd" | "th") {
        return None;
    }
    match number.parse::<usize>() {
        Ok(0) => Some(Err(())),
        Ok(rank) => Some(Ok(rank)),
        // Too many digits for usize: still an ordinal, but not a usable one.
        Err(_) => Some(Err(())),
    }
}

/// The reference side of an ordinal clause direction (*from the **upper** side*).
pub(super) fn reference_word(word: &str) -> Option<Side> {
    match word {
        "left" => Some(Side::Left),
        "right" => Some(Side::Right),
        "top" | "upper" => Some(Side::Top),
        "bottom" | "lower" => Some(Side::Bottom),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ordinal_numerals() {
        assert_eq!(ordinal_numeral(1), "1st");
        assert_eq!(ordinal_numeral(2), "2nd");
        assert_eq!(ordinal_numeral(3), "3rd");
        assert_eq!(ordinal_numeral(4), "4th");
        assert_eq!(ordinal_numeral(11), "11th");
        assert_eq!(ordinal_numeral(12), "12th");
        assert_eq!(ordinal_numeral(13), "13th");
        assert_eq!(ordinal_numeral(21), "21st");
        assert_eq!(ordinal_numeral(112), "112th");
        for rank in 1..200 {
            assert_eq!(ordinal(&ordinal_numeral(rank)), Some(Ok(rank)));
        }
        assert_eq!(ordinal("second"), Some(Ok(2)));
        assert_eq!(ordinal("0th"), Some(Err(())));
        assert_eq!(ordinal("3"), None);
        assert_eq!(ordinal("th"), None);
    }

    #[test]
    fn reserved_words() {
        for word in [
            "the", "left", "upper", "second", "2nd", "leftmost", "behind", "of", "side",
        ] {
            assert!(is_reserved_word(word), "{word}");
        }
        for word in ["chair", "table", "drawers", "tv", "piece", "light"] {
            assert!(!is_reserved_word(word), "{word}");
        }
    }
}
