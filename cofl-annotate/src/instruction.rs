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
//! Size: this file is over 1,000 lines because it is one job, the instruction grammar: the word
//! tables, the parser and the resolution of a parsed phrase to a target share one AST and one
//! set of error messages; split into parse / resolve modules when a second language lands.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::str::FromStr;

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::side::Side;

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

// ---------------------------------------------------------------------------------------------
// Vocabulary
// ---------------------------------------------------------------------------------------------

/// The targetable categories of mpcat40 (Matterport3D), the ones [`Vocabulary::mpcat40`] knows.
pub const MPCAT40_TARGETS: [&str; 30] = [
    "chair",
    "table",
    "sofa",
    "bed",
    "toilet",
    "bathtub",
    "sink",
    "cabinet",
    "chest_of_drawers",
    "shelving",
    "plant",
    "tv_monitor",
    "counter",
    "stool",
    "objects",
    "fireplace",
    "seating",
    "appliances",
    "gym_equipment",
    "cushion",
    "towel",
    "mirror",
    "picture",
    "clothes",
    "furniture",
    "column",
    "stairs",
    "shower",
    "lighting",
    "board_panel",
];

/// The English phrases of [`MPCAT40_TARGETS`], the first of each being the default.
const MPCAT40_PHRASES: [(&str, &[&str]); 30] = [
    ("chair", &["chair", "armchair"]),
    ("table", &["table", "desk", "dining table"]),
    ("sofa", &["sofa", "couch"]),
    ("bed", &["bed"]),
    ("toilet", &["toilet"]),
    ("bathtub", &["bathtub", "tub", "bath"]),
    ("sink", &["sink", "washbasin"]),
    ("cabinet", &["cabinet", "cupboard"]),
    (
        "chest_of_drawers",
        &["chest of drawers", "dresser", "drawers"],
    ),
    ("shelving", &["shelf", "bookshelf", "shelves", "bookcase"]),
    ("plant", &["plant", "potted plant"]),
    ("tv_monitor", &["tv", "monitor", "television", "tv monitor"]),
    ("counter", &["counter", "countertop", "kitchen counter"]),
    ("stool", &["stool"]),
    ("objects", &["box", "object"]),
    ("fireplace", &["fireplace"]),
    ("seating", &["bench", "seat", "seating"]),
    (
        "appliances",
        &[
            "appliance",
            "fridge",
            "refrigerator",
            "oven",
            "washing machine",
        ],
    ),
    (
        "gym_equipment",
        &["gym equipment", "exercise machine", "treadmill"],
    ),
    ("cushion", &["cushion", "pillow"]),
    ("towel", &["towel"]),
    ("mirror", &["mirror"]),
    ("picture", &["picture", "painting", "photo"]),
    ("clothes", &["clothes", "clothing"]),
    ("furniture", &["furniture", "piece of furniture"]),
    ("column", &["column", "pillar"]),
    ("stairs", &["stairs", "staircase", "stairway"]),
    ("shower", &["shower"]),
    ("lighting", &["lamp", "light", "lighting"]),
    ("board_panel", &["board", "panel", "whiteboard"]),
];

/// Maps category names, as used in label tables (`chest_of_drawers`, `tv_monitor`), to the
/// English phrases that name them in instructions (*"chest of drawers"*, *"dresser"*).
///
/// Phrases are stored normalized: lowercase words separated by single spaces, punctuation and
/// underscores removed (`"TV-Monitor"` is stored as `"tv monitor"`). Every phrase names exactly
/// one category and contains at least one word that is not a grammar word (see
/// [`is_reserved_word`]), which together keep [`parse`] unambiguous: the longest phrase in a text
/// decides the category (*"tv monitor"* beats *"tv"*, *"chest of drawers"* beats *"drawers"*).
///
/// A vocabulary serializes as a map from category to its list of phrases and is validated when
/// deserialized.
///
/// ```
/// use cofl_annotate::instruction::Vocabulary;
///
/// let mut vocab = Vocabulary::from_names(["chair", "chest_of_drawers"])?;
/// vocab.add_phrase("chest_of_drawers", "dresser")?;
/// assert_eq!(vocab.phrases("chest_of_drawers"), Some(&["chest of drawers".to_string(), "dresser".to_string()][..]));
/// assert_eq!(vocab.category_of("Dresser"), Some("chest_of_drawers"));
/// # Ok::<(), cofl_annotate::instruction::InstructionError>(())
/// ```
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(
    try_from = "BTreeMap<String, Vec<String>>",
    into = "BTreeMap<String, Vec<String>>"
)]
pub struct Vocabulary {
    /// Category → its phrases, in insertion order.
    categories: BTreeMap<String, Vec<String>>,
    /// Normalized phrase → category.
    index: HashMap<String, String>,
    /// The number of words of the longest phrase.
    max_words: usize,
}

impl Vocabulary {
    /// An empty vocabulary.
    pub fn new() -> Self {
        Self::default()
    }

    /// The built-in vocabulary of the 30 targetable mpcat40 categories ([`MPCAT40_TARGETS`]),
    /// each with one or more phrases, e.g. `tv_monitor` → *tv, monitor, television, tv monitor*,
    /// `objects` → *box, object*, `shelving` → *shelf, bookshelf, shelves, bookcase*, `seating` →
    /// *bench, seat, seating*.
    pub fn mpcat40() -> Self {
        let mut vocab = Self::new();
        for (category, phrases) in MPCAT40_PHRASES {
            for phrase in phrases {
                // The table is fixed and checked by the unit tests, so no validation here.
                vocab.insert(category, normalize(phrase));
            }
        }
        vocab
    }

    /// A vocabulary for any label table: every name becomes a category whose single phrase is
    /// the name with `_` replaced by a space (`chest_of_drawers` → *"chest of drawers"*).
    /// Repeated names are merged.
    ///
    /// # Errors
    ///
    /// The errors of [`Vocabulary::add_phrase`], e.g. when two names give the same phrase
    /// (`tv_monitor` and `tv monitor`) or a name consists only of grammar words (`left`).
    pub fn from_names<I, S>(names: I) -> Result<Self, InstructionError>
    where
        I: IntoIterator<Item = S>,
        S: AsRef<str>,
    {
        let mut vocab = Self::new();
        for name in names {
            let name = name.as_ref();
            vocab.add_phrase(name, &name.replace('_', " "))?;
        }
        Ok(vocab)
    }

    /// Adds `phrase` as a name of `category`, creating the category when it is new. Adding a
    /// phrase the category already has does nothing.
    ///
    /// # Errors
    ///
    /// [`InstructionError::EmptyCategory`] for an empty category name,
    /// [`InstructionError::EmptyPhrase`] when the phrase has no words,
    /// [`InstructionError::ReservedPhrase`] when all its words are grammar words and
    /// [`InstructionError::DuplicatePhrase`] when it already names another category.
    pub fn add_phrase(&mut self, category: &str, phrase: &str) -> Result<(), InstructionError> {
        if category.trim().is_empty() {
            return Err(InstructionError::EmptyCategory);
        }
        let normalized = normalize(phrase);
        if normalized.is_empty() {
            return Err(InstructionError::EmptyPhrase {
                category: category.to_string(),
                phrase: phrase.to_string(),
            });
        }
        if normalized.split(' ').all(is_reserved_word) {
            return Err(InstructionError::ReservedPhrase {
                category: category.to_string(),
                phrase: normalized,
            });
        }
        match self.index.get(&normalized) {
            Some(existing) if existing == category => Ok(()),
            Some(existing) => Err(InstructionError::DuplicatePhrase {
                phrase: normalized,
                existing: existing.clone(),
                category: category.to_string(),
            }),
            None => {
                self.insert(category, normalized);
                Ok(())
            }
        }
    }

    /// [`Vocabulary::add_phrase`] in builder style.
    ///
    /// # Errors
    ///
    /// Those of [`Vocabulary::add_phrase`].
    pub fn with_phrase(mut self, category: &str, phrase: &str) -> Result<Self, InstructionError> {
        self.add_phrase(category, phrase)?;
        Ok(self)
    }

    /// Inserts an already normalized, validated, new phrase.
    fn insert(&mut self, category: &str, phrase: String) {
        self.max_words = self.max_words.max(phrase.split(' ').count());
        self.index.insert(phrase.clone(), category.to_string());
        self.categories
            .entry(category.to_string())
            .or_default()
            .push(phrase);
    }

    /// The phrases of `category` in the order they were added (the first is the default), or
    /// `None` for an unknown category.
    pub fn phrases(&self, category: &str) -> Option<&[String]> {
        self.categories.get(category).map(Vec::as_slice)
    }

    /// The category a phrase names, after normalizing it (case, punctuation, `_`), or `None`.
    pub fn category_of(&self, phrase: &str) -> Option<&str> {
        self.index.get(&normalize(phrase)).map(String::as_str)
    }

    /// Whether the vocabulary knows `category`.
    pub fn contains(&self, category: &str) -> bool {
        self.categories.contains_key(category)
    }

    /// The category names in lexicographic order.
    pub fn categories(&self) -> impl Iterator<Item = &str> + '_ {
        self.categories.keys().map(String::as_str)
    }

    /// The number of categories.
    pub fn len(&self) -> usize {
        self.categories.len()
    }

    /// Whether there are no categories.
    pub fn is_empty(&self) -> bool {
        self.categories.is_empty()
    }
}

impl TryFrom<BTreeMap<String, Vec<String>>> for Vocabulary {
    type Error = InstructionError;

    fn try_from(map: BTreeMap<String, Vec<String>>) -> Result<Self, Self::Error> {
        let mut vocab = Self::new();
        for (category, phrases) in map {
            if phrases.is_empty() {
                return Err(InstructionError::EmptyPhrase {
                    category,
                    phrase: String::new(),
                });
            }
            for phrase in &phrases {
                vocab.add_phrase(&category, phrase)?;
            }
        }
        Ok(vocab)
    }
}

impl From<Vocabulary> for BTreeMap<String, Vec<String>> {
    fn from(vocab: Vocabulary) -> Self {
        vocab.categories
    }
}

/// Splits text into lowercase words at every character that is not alphanumeric.
fn tokenize(text: &str) -> Vec<String> {
    text.split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_lowercase)
        .collect()
}

/// The normalized form of a phrase: its words joined by single spaces.
fn normalize(text: &str) -> String {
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
/// [`Vocabulary`] phrase must contain at least one word that is not reserved.
pub fn is_reserved_word(word: &str) -> bool {
    GRAMMAR_WORDS.contains(&word)
        || side_word(word).is_some()
        || region_word(word).is_some()
        || superlative(word).is_some()
        || ordinal(word).is_some()
}

// ---------------------------------------------------------------------------------------------
// Structured meaning
// ---------------------------------------------------------------------------------------------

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
#[serde(rename_all = "snake_case")]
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
    /// The instance this descriptor denotes, by the rules in the [module docs](self); `None`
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

/// What an instruction means: the target category, the side of it to reach, and which instance.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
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

    /// The same meaning with `instance` cleared, which is what [`parse`] returns.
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
#[serde(rename_all = "snake_case")]
pub struct Instruction {
    /// The natural-language instruction.
    pub text: String,
    /// What it means.
    pub meaning: Meaning,
}

/// The instance a descriptor denotes; see [`Descriptor::resolve`].
pub fn resolve(descriptor: &Descriptor, instances: &[[f64; 2]]) -> Option<usize> {
    descriptor.resolve(instances)
}

/// Checks that every centroid is a finite point of `[0, 1]²`.
fn validate(instances: &[[f64; 2]]) -> Result<(), InstructionError> {
    for (index, &centroid) in instances.iter().enumerate() {
        if !centroid.iter().all(|v| (0.0..=1.0).contains(v)) {
            return Err(InstructionError::InvalidCentroid { index, centroid });
        }
    }
    Ok(())
}

/// The descriptor that singles out `instance` among `instances`, by the rules in the
/// [module docs](self): `None` for a lone instance, a region when the instance is alone in its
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

// ---------------------------------------------------------------------------------------------
// Synthesis
// ---------------------------------------------------------------------------------------------

/// Politeness prefixes of the action verb.
const POLITENESS: [&str; 6] = [
    "please ",
    "",
    "can you ",
    "could you ",
    "can you please ",
    "please, ",
];

/// Action verbs (each followed by the target phrase).
const VERBS: [&str; 12] = [
    "navigate to",
    "go to",
    "move to",
    "head to",
    "take me to",
    "walk to",
    "get to",
    "travel to",
    "proceed to",
    "approach",
    "move toward",
    "head over to",
];

/// Surface forms of the side modifier, each followed by the target noun phrase.
fn side_forms(side: Side) -> &'static [&'static str] {
    match side {
        Side::Left => &[
            "the left side of",
            "left side of",
            "the left of",
            "left of",
            "the left-hand side of",
        ],
        Side::Right => &[
            "the right side of",
            "right side of",
            "the right of",
            "right of",
            "the right-hand side of",
        ],
        Side::Top => &[
            "the front of",
            "the front side of",
            "front of",
            "in front of",
            "ahead of",
            "the top side of",
        ],
        Side::Bottom => &[
            "behind",
            "the back of",
            "the back side of",
            "back of",
            "the rear of",
            "the bottom side of",
        ],
    }
}

/// Region adjectives placed before the phrase (*"the upper left chair"*).
fn region_adjectives(region: Region) -> &'static [&'static str] {
    match region {
        Region::UpperLeft => &["upper left", "top left", "upper-left"],
        Region::Top => &["upper", "top"],
        Region::UpperRight => &["upper right", "top right", "upper-right"],
        Region::Left => &["left"],
        Region::Centre => &["central", "middle"],
        Region::Right => &["right"],
        Region::LowerLeft => &["lower left", "bottom left", "lower-left"],
        Region::Bottom => &["lower", "bottom"],
        Region::LowerRight => &["lower right", "bottom right", "lower-right"],
    }
}

/// Region locatives placed after the phrase (*"the chair in the lower left"*).
fn region_locatives(region: Region) -> &'static [&'static str] {
    match region {
        Region::UpperLeft => &[
            "in the upper left",
            "in the top left",
            "in the upper left corner",
            "at the top left",
        ],
        Region::Top => &["at the top", "in the upper part", "in the top middle"],
        Region::UpperRight => &[
            "in the upper right",
            "in the top right",
            "in the upper right corner",
            "at the top right",
        ],
        Region::Left => &["on the left", "in the left part", "on the left side"],
        Region::Centre => &["in the middle", "in the centre", "in the center"],
        Region::Right => &["on the right", "in the right part", "on the right side"],
        Region::LowerLeft => &[
            "in the lower left",
            "in the bottom left",
            "in the lower left corner",
            "at the bottom left",
        ],
        Region::Bottom => &["at the bottom", "in the lower part", "in the bottom middle"],
        Region::LowerRight => &[
            "in the lower right",
            "in the bottom right",
            "in the lower right corner",
            "at the bottom right",
        ],
    }
}

/// The reference sides of ordinals (*"from the left"*, *"from the upper side"*).
fn ordinal_references(from: Side) -> &'static [&'static str] {
    match from {
        Side::Left => &["left", "left side"],
        Side::Right => &["right", "right side"],
        Side::Top => &["top", "upper side"],
        Side::Bottom => &["bottom", "lower side"],
    }
}

/// Superlatives meaning rank 1 from a side (*"the leftmost chair"*).
fn superlatives(from: Side) -> &'static [&'static str] {
    match from {
        Side::Left => &["leftmost"],
        Side::Right => &["rightmost"],
        Side::Top => &["topmost", "uppermost"],
        Side::Bottom => &["bottommost", "lowermost"],
    }
}

/// Ordinal words, index 0 = rank 1.
const ORDINAL_WORDS: [&str; 20] = [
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
fn ordinal_numeral(rank: usize) -> String {
    let suffix = match (rank % 10, rank % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{rank}{suffix}")
}

/// Where surface-form choices come from: the caller's RNG or always the first option.
enum Chooser<'a, R: ?Sized> {
    /// Uniform random choices.
    Random(&'a mut R),
    /// Always option 0: the canonical, least ambiguous form.
    Canonical,
}

impl<R: Rng + ?Sized> Chooser<'_, R> {
    /// An index in `0..n` (`n > 0`).
    fn index(&mut self, n: usize) -> usize {
        match self {
            Chooser::Random(rng) => rng.random_range(0..n),
            Chooser::Canonical => 0,
        }
    }

    /// One of `options` (non-empty).
    fn pick<'o, T: ?Sized>(&mut self, options: &'o [&'o T]) -> &'o T {
        options[self.index(options.len())]
    }
}

/// Renders one surface form of a meaning with the given target phrase.
fn render<R: Rng + ?Sized>(
    phrase: &str,
    side: Option<Side>,
    descriptor: Option<Descriptor>,
    choose: &mut Chooser<'_, R>,
) -> String {
    let politeness = choose.pick(&POLITENESS);
    let verb = choose.pick(&VERBS);
    let mut text = format!("{politeness}{verb} ");
    if let Some(side) = side {
        text.push_str(choose.pick(side_forms(side)));
        text.push(' ');
    }
    // The article is optional, as in "can you approach right side of the table".
    if choose.index(5) < 4 {
        text.push_str("the ");
    }
    match descriptor {
        None => text.push_str(phrase),
        Some(Descriptor::Region(region)) => {
            if choose.index(2) == 0 {
                text.push_str(phrase);
                text.push(' ');
                text.push_str(choose.pick(region_locatives(region)));
            } else {
                text.push_str(choose.pick(region_adjectives(region)));
                text.push(' ');
                text.push_str(phrase);
            }
        }
        Some(Descriptor::Ordinal { rank, from }) => {
            let form = choose.index(if rank == 1 { 3 } else { 2 });
            if form == 2 {
                text.push_str(choose.pick(superlatives(from)));
                text.push(' ');
                text.push_str(phrase);
            } else {
                let numeral;
                let ordinal = match ORDINAL_WORDS.get(rank.wrapping_sub(1)) {
                    Some(word) if rank <= 10 && choose.index(5) < 4 => *word,
                    _ => {
                        numeral = ordinal_numeral(rank);
                        numeral.as_str()
                    }
                };
                let reference = choose.pick(ordinal_references(from));
                if form == 0 {
                    text.push_str(&format!("{ordinal} {phrase} from the {reference}"));
                } else {
                    text.push_str(&format!("{phrase} {ordinal} from the {reference}"));
                }
            }
        }
    }
    if choose.index(2) == 1 {
        let mut chars = text.chars();
        if let Some(first) = chars.next() {
            text = first.to_uppercase().chain(chars).collect();
        }
    }
    let question = politeness.starts_with("can") || politeness.starts_with("could");
    if choose.index(2) == 1 {
        text.push(if question { '?' } else { '.' });
    }
    text
}

/// How many random surface forms [`synthesize`] tries before the canonical forms.
const RANDOM_ATTEMPTS: usize = 16;

/// Synthesizes an instruction that sends the robot to instance `instance` of `category`
/// (optionally to its `side`), given the normalized `[x, y]` centroids of **every** instance of
/// the category in the image.
///
/// The action verb, politeness, article, target phrase (random among the category's phrases),
/// side form (*"the left side of the sofa"*, *"left of the sofa"*, *"ahead of the table"*, *"in
/// front of the table"*, *"behind the bed"*, …) and descriptor wording (*"the chair in the lower
/// left"*, *"the lower left chair"*, *"the second table from the left"*, *"the table second from
/// the left"*, *"the leftmost table"*) are drawn from `rng`; the descriptor itself is
/// [`describe`]d deterministically from the layout and is present only when there are several
/// instances. The returned meaning has `instance: Some(instance)`, and its text parses back to
/// it (see the [module docs](self)).
///
/// # Errors
///
/// [`InstructionError::UnknownCategory`], those of [`describe`], and
/// [`InstructionError::Unrepresentable`] when no wording parses back unambiguously (only
/// possible with a custom vocabulary whose phrases contain the modifiers around them).
///
/// ```
/// use cofl_annotate::instruction::{parse, synthesize, Descriptor, Region, Vocabulary};
/// use cofl_annotate::Side;
/// use rand::SeedableRng;
///
/// let vocab = Vocabulary::mpcat40();
/// let chairs = [[0.1, 0.9], [0.5, 0.5], [0.55, 0.45]];
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
/// let instruction = synthesize(&vocab, "chair", &chairs, 0, Some(Side::Left), &mut rng)?;
/// assert_eq!(instruction.meaning.descriptor, Some(Descriptor::Region(Region::LowerLeft)));
/// assert_eq!(parse(&vocab, &instruction.text)?, instruction.meaning.without_instance());
/// assert_eq!(instruction.meaning.resolve(&chairs), Some(0));
/// # Ok::<(), cofl_annotate::instruction::InstructionError>(())
/// ```
pub fn synthesize<R: Rng + ?Sized>(
    vocab: &Vocabulary,
    category: &str,
    instances: &[[f64; 2]],
    instance: usize,
    side: Option<Side>,
    rng: &mut R,
) -> Result<Instruction, InstructionError> {
    let phrases = vocab
        .phrases(category)
        .ok_or_else(|| InstructionError::UnknownCategory(category.to_string()))?;
    let descriptor = describe(instances, instance)?;
    let meaning = Meaning {
        category: category.to_string(),
        side,
        descriptor,
        instance: Some(instance),
    };
    let expected = meaning.without_instance();
    let parses_back = |text: &str| parse(vocab, text).is_ok_and(|m| m == expected);
    let mut random = Chooser::Random(rng);
    for _ in 0..RANDOM_ATTEMPTS {
        let phrase = &phrases[random.index(phrases.len())];
        let text = render(phrase, side, descriptor, &mut random);
        if parses_back(&text) {
            return Ok(Instruction { text, meaning });
        }
    }
    for phrase in phrases {
        let text = render(phrase, side, descriptor, &mut Chooser::<R>::Canonical);
        if parses_back(&text) {
            return Ok(Instruction { text, meaning });
        }
    }
    Err(InstructionError::Unrepresentable {
        category: category.to_string(),
    })
}

// ---------------------------------------------------------------------------------------------
// Parsing
// ---------------------------------------------------------------------------------------------

/// The side a side word names when followed by *of*.
fn side_word(word: &str) -> Option<Side> {
    match word {
        "left" => Some(Side::Left),
        "right" => Some(Side::Right),
        "front" | "ahead" | "top" | "upper" => Some(Side::Top),
        "back" | "rear" | "bottom" | "lower" => Some(Side::Bottom),
        _ => None,
    }
}

/// The side a stand-alone side preposition names.
fn side_preposition(word: &str) -> Option<Side> {
    match word {
        "behind" | "below" => Some(Side::Bottom),
        "above" => Some(Side::Top),
        _ => None,
    }
}

/// One word of a region description.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RegionWord {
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
fn region_word(word: &str) -> Option<RegionWord> {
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
fn superlative(word: &str) -> Option<Side> {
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
fn ordinal(word: &str) -> Option<Result<usize, ()>> {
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
fn reference_word(word: &str) -> Option<Side> {
    match word {
        "left" => Some(Side::Left),
        "right" => Some(Side::Right),
        "top" | "upper" => Some(Side::Top),
        "bottom" | "lower" => Some(Side::Bottom),
        _ => None,
    }
}

/// Finds the target phrase: `(start, end, category)` of the longest (then leftmost) match.
fn find_category<'v>(
    vocab: &'v Vocabulary,
    tokens: &[String],
    text: &str,
) -> Result<(usize, usize, &'v str), InstructionError> {
    let mut matches: Vec<(usize, usize, &str)> = Vec::new();
    for start in 0..tokens.len() {
        let longest = (1..=vocab.max_words.min(tokens.len() - start))
            .rev()
            .find_map(|len| {
                vocab
                    .index
                    .get(&tokens[start..start + len].join(" "))
                    .map(|category| (start, start + len, category.as_str()))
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
/// [module docs](self): case-insensitive, tolerant of punctuation and of words outside the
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

    // Adjectives immediately before the phrase.
    let mut adjective_start = prefix.len();
    while adjective_start > 0 {
        let word = prefix[adjective_start - 1].as_str();
        if region_word(word).is_some() || ordinal(word).is_some() || superlative(word).is_some() {
            adjective_start -= 1;
        } else {
            break;
        }
    }
    let mut region_words = Vec::new();
    let mut rank = None;
    let mut superlative_side = None;
    for word in &prefix[adjective_start..] {
        if let Some(r) = region_word(word) {
            region_words.push(r);
        } else if let Some(r) = rank_of(word) {
            set_rank(&mut rank, r?)?;
        } else if let Some(s) = superlative(word) {
            if superlative_side.is_some_and(|first| first != s) {
                return Err(InstructionError::ConflictingDescriptors(
                    "two superlatives".to_string(),
                ));
            }
            superlative_side = Some(s);
        }
    }

    // The side, in the rest of the prefix.
    let rest = &prefix[..adjective_start];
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

    // Suffix: ordinal clauses and region words.
    let mut reference = None;
    let mut pending_ranks = Vec::new();
    let mut i = 0;
    while i < suffix.len() {
        let word = suffix[i].as_str();
        if word == "from" {
            let mut j = i + 1;
            if suffix.get(j).is_some_and(|w| w == "the") {
                j += 1;
            }
            if let Some(s) = suffix.get(j).and_then(|w| reference_word(w)) {
                if reference.is_some_and(|first| first != s) {
                    return Err(InstructionError::ConflictingDescriptors(
                        "two reference sides".to_string(),
                    ));
                }
                reference = Some(s);
                for r in pending_ranks.drain(..) {
                    set_rank(&mut rank, r)?;
                }
                j += 1;
                if suffix
                    .get(j)
                    .is_some_and(|w| matches!(w.as_str(), "side" | "end" | "edge"))
                {
                    j += 1;
                }
                i = j;
                continue;
            }
        } else if let Some(r) = rank_of(word) {
            pending_ranks.push(r?);
        } else if let Some(r) = region_word(word) {
            region_words.push(r);
        }
        i += 1;
    }
    // Ordinals left in `pending_ranks` have no reference clause after them and are ignored
    // (*"go to the chair first"*).

    let ordinal_descriptor = match (superlative_side, rank, reference) {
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
    let region = region_from_words(&region_words)?;
    let descriptor = match (ordinal_descriptor, region) {
        (Some(_), Some(_)) => {
            return Err(InstructionError::ConflictingDescriptors(
                "a region together with an ordinal".to_string(),
            ));
        }
        (Some(d), None) => Some(d),
        (None, Some(r)) => Some(Descriptor::Region(r)),
        (None, None) => None,
    };
    Ok(Meaning {
        category: category.to_string(),
        side,
        descriptor,
        instance: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn mpcat40_table_is_valid() {
        let mut checked = Vocabulary::new();
        for (category, phrases) in MPCAT40_PHRASES {
            for phrase in phrases {
                checked.add_phrase(category, phrase).unwrap();
                assert_eq!(
                    normalize(phrase),
                    *phrase,
                    "phrase {phrase:?} is not normalized"
                );
            }
        }
        assert_eq!(checked, Vocabulary::mpcat40());
        let names: Vec<&str> = MPCAT40_PHRASES.iter().map(|(c, _)| *c).collect();
        assert_eq!(names, MPCAT40_TARGETS);
        assert_eq!(Vocabulary::mpcat40().len(), 30);
    }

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

    /// Random layouts of 1..=6 instances, some on a coarse lattice to produce exact ties.
    fn layout(rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
        let n = rng.random_range(1..=6);
        let lattice = rng.random_bool(0.5);
        (0..n)
            .map(|_| {
                if lattice {
                    [
                        f64::from(rng.random_range(0..=12u32)) / 12.0,
                        f64::from(rng.random_range(0..=12u32)) / 12.0,
                    ]
                } else {
                    [rng.random::<f64>(), rng.random::<f64>()]
                }
            })
            .collect()
    }

    /// Every single random surface form round-trips with the built-in vocabulary, without the
    /// retries `synthesize` would do.
    #[test]
    fn every_rendered_form_parses_back_with_mpcat40() {
        let vocab = Vocabulary::mpcat40();
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        let mut described = 0;
        for _ in 0..20_000 {
            let instances = layout(&mut rng);
            let instance = rng.random_range(0..instances.len());
            let Ok(descriptor) = describe(&instances, instance) else {
                continue;
            };
            described += usize::from(descriptor.is_some());
            let category = MPCAT40_TARGETS[rng.random_range(0..MPCAT40_TARGETS.len())];
            let phrases = vocab.phrases(category).unwrap();
            let phrase = &phrases[rng.random_range(0..phrases.len())];
            let side = [
                None,
                Some(Side::Left),
                Some(Side::Right),
                Some(Side::Top),
                Some(Side::Bottom),
            ][rng.random_range(0..5)];
            let text = render(phrase, side, descriptor, &mut Chooser::Random(&mut rng));
            let expected = Meaning {
                category: category.to_string(),
                side,
                descriptor,
                instance: None,
            };
            assert_eq!(parse(&vocab, &text), Ok(expected), "text {text:?}");
            if let Some(d) = descriptor {
                assert_eq!(d.resolve(&instances), Some(instance), "{instances:?}");
            }
        }
        assert!(described > 5_000, "only {described} descriptors exercised");
    }

    #[test]
    fn canonical_forms_parse_back() {
        let vocab = Vocabulary::mpcat40();
        let descriptors =
            Region::ALL
                .into_iter()
                .map(Descriptor::Region)
                .chain(Side::ALL.into_iter().flat_map(|from| {
                    [1, 2, 10, 11, 23].map(|rank| Descriptor::Ordinal { rank, from })
                }))
                .map(Some)
                .chain([None]);
        for descriptor in descriptors {
            for side in Side::ALL.map(Some).into_iter().chain([None]) {
                for category in MPCAT40_TARGETS {
                    for phrase in vocab.phrases(category).unwrap() {
                        let text = render(
                            phrase,
                            side,
                            descriptor,
                            &mut Chooser::<ChaCha8Rng>::Canonical,
                        );
                        let meaning = parse(&vocab, &text).unwrap();
                        assert_eq!(meaning.category, category, "{text:?}");
                        assert_eq!(meaning.side, side, "{text:?}");
                        assert_eq!(meaning.descriptor, descriptor, "{text:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn high_ranks_use_numerals() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let d = Some(Descriptor::Ordinal {
            rank: 11,
            from: Side::Right,
        });
        for _ in 0..50 {
            let text = render("chair", None, d, &mut Chooser::Random(&mut rng));
            assert!(text.contains("11th"), "{text:?}");
        }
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
