//! The parser: free text to its [`Meaning`] by the grammar in the [module docs](super).

use super::words::{
    RegionWord, ordinal, reference_word, region_word, side_preposition, side_word, superlative,
    tokenize,
};
use super::{Descriptor, InstructionError, Meaning, Region, Vocabulary};
use crate::side::Side;

/// Finds the target phrase: `(start, end, category)` of the longest (then leftmost) match.
fn find_category<'v>(
    vocab: &'v Vocabulary,
    tokens: &[String],
    text: &str,
) -> Result<(usize, usize, &'v str), InstructionError> {
    let mut matches: Vec<(usize, usize, &str)> = Vec::new();
    for start in 0..tokens.len() {
        let longest = (1..=vocab.max_words().min(tokens.len() - start))
            .rev()
            .find_map(|len| {
                vocab
                    .category_of_normalized(&tokens[start..start + len].join(" "))
                    .map(|category| (start, start + len, category))
            });
        matches.extend(longest);
    }
    let best = matches
        .iter()
        .copied()
        .max_by(|a, b| (a.1 - a.0).cmp(&(b.1 - b.0)).then(b.0.cmp(&a.0)))
        .ok_or_else(|| InstructionError::NoCategory(text.to_string()))?;
    let (start, end, category) = best;
    for &(s, e, other) in &matches {
        let overlaps = s < end && start < e;
        if !overlaps && other != category {
            return Err(InstructionError::AmbiguousCategory {
                first: category.to_string(),
                second: other.to_string(),
            });
        }
    }
    Ok(best)
}

/// Adds a side, failing on a different one.
fn set_side(slot: &mut Option<Side>, side: Side) -> Result<(), InstructionError> {
    match *slot {
        Some(first) if first != side => Err(InstructionError::ConflictingSides {
            first,
            second: side,
        }),
        _ => {
            *slot = Some(side);
            Ok(())
        }
    }
}

/// Sets an ordinal rank, failing on a different one.
fn set_rank(slot: &mut Option<usize>, rank: usize) -> Result<(), InstructionError> {
    match *slot {
        Some(first) if first != rank => Err(InstructionError::ConflictingDescriptors(format!(
            "ranks {first} and {rank}"
        ))),
        _ => {
            *slot = Some(rank);
            Ok(())
        }
    }
}

/// The rank of an ordinal token, as a parse result.
fn rank_of(word: &str) -> Option<Result<usize, InstructionError>> {
    ordinal(word).map(|r| r.map_err(|()| InstructionError::InvalidOrdinal(word.to_string())))
}

/// Combines region words into a region.
fn region_from_words(words: &[RegionWord]) -> Result<Option<Region>, InstructionError> {
    if words.is_empty() {
        return Ok(None);
    }
    let pick =
        |a: RegionWord, b: RegionWord, what: &str| match (words.contains(&a), words.contains(&b)) {
            (true, true) => Err(InstructionError::ConflictingRegion(what.to_string())),
            (true, false) => Ok(0),
            (false, true) => Ok(2),
            (false, false) => Ok(1),
        };
    let row = pick(RegionWord::Upper, RegionWord::Lower, "upper and lower")?;
    let col = pick(RegionWord::Left, RegionWord::Right, "left and right")?;
    Ok(Region::from_cell(row, col))
}

/// Parses an instruction into its meaning (with `instance: None`) by the grammar in the
/// [module docs](super): case-insensitive, tolerant of punctuation and of words outside the
/// grammar.
///
/// # Errors
///
/// [`InstructionError::NoCategory`] when no phrase of the vocabulary occurs,
/// [`InstructionError::AmbiguousCategory`] when two categories do,
/// [`InstructionError::ConflictingSides`], [`InstructionError::ConflictingRegion`],
/// [`InstructionError::ConflictingDescriptors`], [`InstructionError::IncompleteOrdinal`] (an
/// ordinal adjective without *from the …*, or *from the …* without an ordinal) and
/// [`InstructionError::InvalidOrdinal`] (*0th*).
///
/// ```
/// use cofl_annotate::instruction::{parse, Descriptor, Meaning, Region, Vocabulary};
/// use cofl_annotate::Side;
///
/// let vocab = Vocabulary::mpcat40();
/// let meaning = parse(&vocab, "Can you proceed to back of the chair in the lower right?")?;
/// assert_eq!(meaning, Meaning {
///     category: "chair".into(),
///     side: Some(Side::Bottom),
///     descriptor: Some(Descriptor::Region(Region::LowerRight)),
///     instance: None,
/// });
/// let meaning = parse(&vocab, "go to the second TV from the left")?;
/// assert_eq!(meaning.descriptor, Some(Descriptor::Ordinal { rank: 2, from: Side::Left }));
/// # Ok::<(), cofl_annotate::instruction::InstructionError>(())
/// ```
pub fn parse(vocab: &Vocabulary, text: &str) -> Result<Meaning, InstructionError> {
    let tokens = tokenize(text);
    let (start, end, category) = find_category(vocab, &tokens, text)?;
    let prefix = &tokens[..start];
    let suffix = &tokens[end..];
    let adjectives = adjectives_start(prefix);
    let mut modifiers = Modifiers::default();
    modifiers.read_adjectives(&prefix[adjectives..])?;
    let side = read_side(&prefix[..adjectives])?;
    modifiers.read_suffix(suffix)?;
    Ok(Meaning {
        category: category.to_string(),
        side,
        descriptor: modifiers.descriptor()?,
        instance: None,
    })
}

/// Where the run of adjectives (region words, ordinals, superlatives) immediately before the
/// phrase starts in `prefix`.
fn adjectives_start(prefix: &[String]) -> usize {
    let mut adjective_start = prefix.len();
    while adjective_start > 0 {
        let word = prefix[adjective_start - 1].as_str();
        if region_word(word).is_some() || ordinal(word).is_some() || superlative(word).is_some() {
            adjective_start -= 1;
        } else {
            break;
        }
    }
    adjective_start
}

/// The side of the target named in the prefix before the adjectives: a side preposition, or a
/// side word followed by an optional *hand*, an optional *side* and *of*.
fn read_side(rest: &[String]) -> Result<Option<Side>, InstructionError> {
    let mut side = None;
    for (i, word) in rest.iter().enumerate() {
        if let Some(s) = side_preposition(word) {
            set_side(&mut side, s)?;
        } else if let Some(s) = side_word(word) {
            let mut j = i + 1;
            if rest.get(j).is_some_and(|w| w == "hand") {
                j += 1;
            }
            if rest.get(j).is_some_and(|w| w == "side") {
                j += 1;
            }
            if rest.get(j).is_some_and(|w| w == "of") {
                set_side(&mut side, s)?;
            }
        }
    }
    Ok(side)
}

/// The reference clause after a *from* whose next word is `suffix[at]`: \[*the*\] `D` \[*side*,
/// *end* or *edge*\]. Returns its reference side and the index of the first word after the
/// clause, or `None` when no reference word follows.
fn reference_clause(suffix: &[String], at: usize) -> Option<(Side, usize)> {
    let mut j = at;
    if suffix.get(j).is_some_and(|w| w == "the") {
        j += 1;
    }
    let side = suffix.get(j).and_then(|w| reference_word(w))?;
    j += 1;
    if suffix
        .get(j)
        .is_some_and(|w| matches!(w.as_str(), "side" | "end" | "edge"))
    {
        j += 1;
    }
    Some((side, j))
}

/// The descriptor words collected from the adjectives and the suffix.
#[derive(Debug, Default)]
struct Modifiers {
    /// Region words, adjectives first, then the suffix's.
    region_words: Vec<RegionWord>,
    /// The ordinal rank: an ordinal adjective, or a suffix ordinal with a reference clause after
    /// it.
    rank: Option<usize>,
    /// The side a superlative adjective counts from.
    superlative_side: Option<Side>,
    /// The reference side of a *from the …* clause.
    reference: Option<Side>,
}

impl Modifiers {
    /// Reads the adjectives (the words from [`adjectives_start`] to the phrase).
    fn read_adjectives(&mut self, adjectives: &[String]) -> Result<(), InstructionError> {
        for word in adjectives {
            if let Some(r) = region_word(word) {
                self.region_words.push(r);
            } else if let Some(r) = rank_of(word) {
                set_rank(&mut self.rank, r?)?;
            } else if let Some(s) = superlative(word) {
                if self.superlative_side.is_some_and(|first| first != s) {
                    return Err(InstructionError::ConflictingDescriptors(
                        "two superlatives".to_string(),
                    ));
                }
                self.superlative_side = Some(s);
            }
        }
        Ok(())
    }

    /// Reads the suffix: ordinal clauses and region words.
    fn read_suffix(&mut self, suffix: &[String]) -> Result<(), InstructionError> {
        let mut pending_ranks = Vec::new();
        let mut i = 0;
        while i < suffix.len() {
            let word = suffix[i].as_str();
            if word == "from" {
                if let Some((s, next)) = reference_clause(suffix, i + 1) {
                    if self.reference.is_some_and(|first| first != s) {
                        return Err(InstructionError::ConflictingDescriptors(
                            "two reference sides".to_string(),
                        ));
                    }
                    self.reference = Some(s);
                    for r in pending_ranks.drain(..) {
                        set_rank(&mut self.rank, r)?;
                    }
                    i = next;
                    continue;
                }
            } else if let Some(r) = rank_of(word) {
                pending_ranks.push(r?);
            } else if let Some(r) = region_word(word) {
                self.region_words.push(r);
            }
            i += 1;
        }
        // Ordinals left in `pending_ranks` have no reference clause after them and are ignored
        // (*"go to the chair first"*).
        Ok(())
    }

    /// The descriptor the modifiers give: an ordinal (from a superlative, or a rank with its
    /// reference side) or a region, not both.
    fn descriptor(&self) -> Result<Option<Descriptor>, InstructionError> {
        let ordinal_descriptor = match (self.superlative_side, self.rank, self.reference) {
            (Some(_), _, Some(_)) | (Some(_), Some(_), None) => {
                return Err(InstructionError::ConflictingDescriptors(
                    "a superlative together with an ordinal".to_string(),
                ));
            }
            (Some(from), None, None) => Some(Descriptor::Ordinal { rank: 1, from }),
            (None, Some(rank), Some(from)) => Some(Descriptor::Ordinal { rank, from }),
            (None, Some(_), None) => {
                return Err(InstructionError::IncompleteOrdinal(
                    "an ordinal without \"from the <side>\"".to_string(),
                ));
            }
            (None, None, Some(_)) => {
                return Err(InstructionError::IncompleteOrdinal(
                    "\"from the <side>\" without an ordinal".to_string(),
                ));
            }
            (None, None, None) => None,
        };
        let region = region_from_words(&self.region_words)?;
        Ok(match (ordinal_descriptor, region) {
            (Some(_), Some(_)) => {
                return Err(InstructionError::ConflictingDescriptors(
                    "a region together with an ordinal".to_string(),
                ));
            }
            (Some(d), None) => Some(d),
            (None, Some(r)) => Some(Descriptor::Region(r)),
            (None, None) => None,
        })
    }
}
