//! Instruction synthesis: the surface forms of verbs, sides and descriptors, and [`synthesize`],
//! which renders a meaning and checks that the text parses back.

use rand::{Rng, RngExt};

use super::words::{ORDINAL_WORDS, ordinal_numeral};
use super::{
    Descriptor, Instruction, InstructionError, Meaning, Region, Vocabulary, describe, parse,
};
use crate::side::Side;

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
/// it (see the [module docs](super)).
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::instruction::MPCAT40_TARGETS;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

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
}
