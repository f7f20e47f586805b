//! The [`Vocabulary`]: the targetable categories and the English phrases that name them, with
//! the built-in mpcat40 table.

use std::collections::{BTreeMap, HashMap};

use serde::{Deserialize, Serialize};

use super::InstructionError;
use super::words::{is_reserved_word, normalize};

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
/// [`is_reserved_word`]), which together keep [`parse`](super::parse()) unambiguous: the longest phrase in a text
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

    /// The number of words of the longest phrase.
    pub(super) fn max_words(&self) -> usize {
        self.max_words
    }

    /// The category an already normalized phrase names, or `None`.
    pub(super) fn category_of_normalized(&self, phrase: &str) -> Option<&str> {
        self.index.get(phrase).map(String::as_str)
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
