//! Instruction synthesis and parsing.
//!
//! The CoFL dataset pairs every BEV image with a natural-language instruction built from
//! multi-template patterns: an action verb (*"please navigate to"*, *"can you approach"*,
//! *"go to"*, …), a target name drawn from the label table, an optional spatial modifier that
//! names a side of the target (*"the left side of"*, *"ahead of"*, *"behind"*) and, when the image
//! holds several instances of the category, a relative descriptor that singles one out (*"the
//! chair in the lower left"*, *"the second table from the left"*). This module
//! [`synthesize`]s such instructions from the instance layout, [`parse`]s free text back into
//! its structured [`Meaning`], and [`resolve`]s a [`Descriptor`] to the instance it denotes.
//!
//! # Round trip
//!
//! For every instruction returned by [`synthesize`] with a vocabulary `vocab`:
//!
//! * `parse(vocab, &instruction.text)` equals `instruction.meaning.without_instance()`, and
//! * `instruction.meaning.resolve(instances)` is `instruction.meaning.instance`.
//!
//! [`synthesize`] checks the first property on every text it emits and redraws the surface form
//! when a custom vocabulary makes a form ambiguous (for example a category `upper_cabinet` next
//! to `cabinet` makes *"the upper cabinet"* ambiguous), so the guarantee holds whatever the vocabulary; when
//! no wording at all parses back it fails with [`InstructionError::Unrepresentable`] instead.
//!
//! # Coordinates
//!
//! Instance centroids are normalized image coordinates `[x, y]` in `[0, 1]`, `x` to the right and
//! `y` down, as in the paper. [`Region`]s are the cells of the 3×3 grid over the image; a
//! coordinate `v` falls in column/row `0` when `3v < 1`, in `1` when `1 ≤ 3v < 2` and in `2`
//! otherwise, so the boundaries `1/3` and `2/3` belong to the cell after them.
//!
//! # Descriptor rules
//!
//! [`describe`] (used by [`synthesize`]) picks the descriptor of instance `i` among `n`:
//!
//! 1. `n == 1`: no descriptor.
//! 2. No other instance lies in the region cell of `i`: [`Descriptor::Region`].
//! 3. Otherwise an ordinal along one axis. The gap of `i` along an axis is the smallest absolute
//!    coordinate difference to any other instance along that axis. The axis with the larger gap
//!    is used; equal gaps choose the horizontal axis (`x`). If both gaps are zero (another
//!    instance has exactly the same `x` and another exactly the same `y`) the instance cannot be
//!    singled out and [`InstructionError::Indistinguishable`] is returned. Along the chosen axis
//!    the rank is counted from the nearer end: from [`Side::Left`] (or [`Side::Top`]) when
//!    `#smaller ≤ #larger` (rank `1 + #smaller`), so the middle of an odd row counts from the left (top), and
//!    from [`Side::Right`] (or [`Side::Bottom`], rank `1 + #larger`) otherwise.
//!
//! [`resolve`] inverts the rules exactly: a region denotes the only instance in that cell, and
//! `Ordinal { rank, from: Left }` denotes the instance with exactly `rank − 1` instances of
//! strictly smaller `x` and no other instance of equal `x` (mirrored for the other sides). All
//! comparisons are exact; there is no tolerance.
//!
//! # Grammar understood by [`parse`]
//!
//! The text is lowercased and split into words at every non-alphanumeric character, so case,
//! punctuation and hyphens (*"upper-left"*) do not matter, and words outside the grammar
//! (*"hey robot"*, *"now"*), like the verbs and politeness words, are ignored. Then:
//!
//! * **Category**: the longest phrase of the [`Vocabulary`] occurring in the text (leftmost on
//!   equal length) is the target. Phrases overlapping it (*"drawers"* inside *"chest of
//!   drawers"*) and other mentions of the same category are ignored; a phrase of another category
//!   elsewhere in the text is an [`InstructionError::AmbiguousCategory`]. The words before the phrase are the *prefix*, those
//!   after it the *suffix*.
//! * **Adjectives**: the run of region words (*upper, top, lower, bottom, left, right, middle,
//!   centre, center, central*), ordinals (*first … twentieth, 1st, 2nd, …*) and superlatives
//!   (*leftmost, rightmost, topmost, uppermost, bottommost, lowermost*) immediately before the
//!   phrase, as in *"the front side of the **right** chair"* or *"the **second** table"*.
//! * **Side** (rest of the prefix): a side word followed by an optional *hand*, an optional *side*
//!   and *of* (*"the left side of"*, *"left of"*, *"the left-hand side of"*, *"in front of"*,
//!   *"ahead of"*, *"the back of"*, *"on top of"*), or one of *behind*, *above*, *below*. Side
//!   words: *left* → [`Side::Left`]; *right* → [`Side::Right`]; *front, ahead, top, upper* →
//!   [`Side::Top`]; *back, rear, bottom, lower* → [`Side::Bottom`]; *above* → `Top`; *behind,
//!   below* → `Bottom`. A side word not followed by *of* is not a side (*"go back to the chair"*).
//! * **Descriptor** (adjectives and suffix): a clause *from* \[*the*\] `D` \[*side*, *end* or
//!   *edge*\], with `D` one of *left, right, top, upper, bottom, lower*, gives the reference side
//!   of an ordinal, whose rank is the ordinal adjective or an ordinal word of the suffix before
//!   the clause (*"the second table from the left"*, *"the table second from the left"*, *"the
//!   table, the second from the upper side"*); ordinal words of the suffix with no clause after
//!   them are ignored (*"go to the chair first"*). A superlative is rank 1 from its side.
//!   Otherwise the region words of the adjectives and of the suffix (*"the lower left chair"*,
//!   *"in the lower left"*, *"at the top"*, *"on the right side"*) name a [`Region`]: a vertical
//!   word picks the row, a horizontal one the column, the middle row/column otherwise, so
//!   *"in the middle"* is [`Region::Centre`] and *"top middle"* is [`Region::Top`]. Words after
//!   the phrase never give a side: *"the chair on the left side"* is the chair in the left
//!   region and *"the chair behind"* has no side. An ordinal without a reference clause, a clause without an ordinal, a
//!   region together with an ordinal, or contradicting region words are errors.
//!
//! [`parse`]: fn@parse

// The module by job: `vocabulary` (categories and their phrases), `words` (tokenizing and the
// grammar's word classes, shared by the other three), `descriptors` (regions, descriptors and
// their resolution), `synthesis` (surface forms and `synthesize`) and `parse` (the parser).
mod descriptors;
mod mirror;
mod parse;
mod synthesis;
mod vocabulary;
mod words;

use serde::{Deserialize, Serialize};

use crate::side::Side;
use descriptors::validate;

pub use descriptors::{Descriptor, ParseRegionError, Region, describe, resolve};
pub use mirror::mirror_text;
pub use parse::parse;
pub use synthesis::synthesize;
pub use vocabulary::{MPCAT40_TARGETS, Vocabulary};
pub use words::is_reserved_word;

/// The errors of building a [`Vocabulary`], synthesizing and parsing instructions.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum InstructionError {
    /// The category is not in the vocabulary.
    #[error("unknown category {0:?}")]
    UnknownCategory(String),
    /// A category name is empty or only whitespace.
    #[error("empty category name")]
    EmptyCategory,
    /// A phrase has no words once punctuation is removed (or a deserialized category lists no
    /// phrase at all, then `phrase` is empty).
    #[error("phrase {phrase:?} of category {category:?} has no words")]
    EmptyPhrase {
        /// The category the phrase was added to.
        category: String,
        /// The phrase as given.
        phrase: String,
    },
    /// Every word of a phrase belongs to the instruction grammar (see [`is_reserved_word`]), so
    /// it could not be told apart from the modifiers around it.
    #[error("phrase {phrase:?} of category {category:?} consists only of reserved words")]
    ReservedPhrase {
        /// The category the phrase was added to.
        category: String,
        /// The normalized phrase.
        phrase: String,
    },
    /// A phrase already names another category.
    #[error("phrase {phrase:?} already names category {existing:?}, cannot add it to {category:?}")]
    DuplicatePhrase {
        /// The normalized phrase.
        phrase: String,
        /// The category that already owns the phrase.
        existing: String,
        /// The category the phrase was being added to.
        category: String,
    },
    /// The instance index is not smaller than the number of instances.
    #[error("instance {instance} out of range for {count} instances")]
    InstanceOutOfRange {
        /// The requested index.
        instance: usize,
        /// The number of instances.
        count: usize,
    },
    /// A centroid is not finite or lies outside `[0, 1]²`.
    #[error("centroid {index} = {centroid:?} is not a finite point of [0, 1]²")]
    InvalidCentroid {
        /// The index of the centroid.
        index: usize,
        /// Its value.
        centroid: [f64; 2],
    },
    /// No descriptor singles the instance out: another instance shares its region cell, another
    /// has exactly its `x` and another exactly its `y`.
    #[error("instance {instance} cannot be singled out by a region or an ordinal")]
    Indistinguishable {
        /// The instance index.
        instance: usize,
    },
    /// No surface form of the meaning parses back unambiguously with this vocabulary.
    #[error("no phrase of category {category:?} gives an unambiguous instruction")]
    Unrepresentable {
        /// The category.
        category: String,
    },
    /// The text contains no phrase of the vocabulary.
    #[error("no category phrase found in {0:?}")]
    NoCategory(String),
    /// The text names two different categories.
    #[error("the text names two categories, {first:?} and {second:?}")]
    AmbiguousCategory {
        /// The category of the longest phrase.
        first: String,
        /// Another category named elsewhere.
        second: String,
    },
    /// The text names two different sides of the target.
    #[error("the text names two sides, {first} and {second}")]
    ConflictingSides {
        /// The first side named.
        first: Side,
        /// A different side named later.
        second: Side,
    },
    /// The region words contradict each other (*"upper lower"*, *"left right"*).
    #[error("contradictory region words: {0}")]
    ConflictingRegion(String),
    /// The text gives more than one descriptor (a region and an ordinal, two ordinals, …).
    #[error("contradictory descriptors: {0}")]
    ConflictingDescriptors(String),
    /// An ordinal lacks its reference side or a reference side lacks its ordinal.
    #[error("incomplete ordinal: {0}")]
    IncompleteOrdinal(String),
    /// An ordinal numeral is zero.
    #[error("invalid ordinal {0:?}")]
    InvalidOrdinal(String),
}

/// What an instruction means: the target category, the side of it to reach, and which instance.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub struct Meaning {
    /// The category name as in the label table (`chest_of_drawers`).
    pub category: String,
    /// The side of the target to reach, if any.
    #[serde(default)]
    pub side: Option<Side>,
    /// The descriptor singling the target instance out, if any.
    #[serde(default)]
    pub descriptor: Option<Descriptor>,
    /// The index of the target instance in the instance list it was synthesized from; `None` in
    /// parsed meanings.
    #[serde(default)]
    pub instance: Option<usize>,
}

impl Meaning {
    /// A meaning naming only a category.
    pub fn new(category: impl Into<String>) -> Self {
        Meaning {
            category: category.into(),
            side: None,
            descriptor: None,
            instance: None,
        }
    }

    /// The same meaning with `instance` cleared, which is what [`parse`](fn@parse) returns.
    pub fn without_instance(&self) -> Meaning {
        Meaning {
            instance: None,
            ..self.clone()
        }
    }

    /// The instance the meaning denotes among `instances`: the descriptor's
    /// ([`Descriptor::resolve`]) when there is one, otherwise the only instance (`None` when
    /// there are several or none).
    pub fn resolve(&self, instances: &[[f64; 2]]) -> Option<usize> {
        match &self.descriptor {
            Some(descriptor) => descriptor.resolve(instances),
            None => (instances.len() == 1 && validate(instances).is_ok()).then_some(0),
        }
    }
}

/// An instruction text together with its meaning, as stored in the dataset.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub struct Instruction {
    /// The natural-language instruction.
    pub text: String,
    /// What it means.
    pub meaning: Meaning,
}
