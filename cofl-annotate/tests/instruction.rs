#![allow(clippy::unwrap_used)]
//! Integration tests of instruction synthesis, parsing and descriptor resolution.

use cofl_annotate::Side;
use cofl_annotate::instruction::{
    Descriptor, Instruction, InstructionError, MPCAT40_TARGETS, Meaning, Region, Vocabulary,
    describe, mirror_text, parse, resolve, synthesize,
};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn meaning(
    category: &str,
    side: Option<Side>,
    descriptor: Option<Descriptor>,
) -> Result<Meaning, InstructionError> {
    Ok(Meaning {
        category: category.to_string(),
        side,
        descriptor,
        instance: None,
    })
}

fn region(r: Region) -> Option<Descriptor> {
    Some(Descriptor::Region(r))
}

fn ordinal(rank: usize, from: Side) -> Option<Descriptor> {
    Some(Descriptor::Ordinal { rank, from })
}

/// The grid cell of a coordinate, computed independently of the crate.
fn cell(v: f64) -> usize {
    ((3.0 * v).floor() as usize).min(2)
}

// ---------------------------------------------------------------------------------------------
// Parsing hand-written sentences
// ---------------------------------------------------------------------------------------------

#[test]
fn parses_the_papers_examples() {
    let v = Vocabulary::mpcat40();
    let cases: &[(&str, Result<Meaning, InstructionError>)] = &[
        (
            "Please navigate to the sofa in the upper right",
            meaning("sofa", None, region(Region::UpperRight)),
        ),
        ("Please go to the toilet", meaning("toilet", None, None)),
        ("navigate to the sofa", meaning("sofa", None, None)),
        (
            "can you approach right side of the table",
            meaning("table", Some(Side::Right), None),
        ),
        (
            "go to ahead of the table",
            meaning("table", Some(Side::Top), None),
        ),
        (
            "can you approach the bathtub",
            meaning("bathtub", None, None),
        ),
        (
            "can you proceed to back of the chair in the lower right",
            meaning("chair", Some(Side::Bottom), region(Region::LowerRight)),
        ),
        (
            "please travel to the chair in the lower left",
            meaning("chair", None, region(Region::LowerLeft)),
        ),
        (
            "move to the right side of the chair",
            meaning("chair", Some(Side::Right), None),
        ),
        (
            "move to the left side of the table",
            meaning("table", Some(Side::Left), None),
        ),
        (
            "move to the back side of the box",
            meaning("objects", Some(Side::Bottom), None),
        ),
        (
            "move to the front side of the right chair",
            meaning("chair", Some(Side::Top), region(Region::Right)),
        ),
        ("move to the chair", meaning("chair", None, None)),
        (
            "go to the table, the second from the upper side",
            meaning("table", None, ordinal(2, Side::Top)),
        ),
    ];
    for (text, expected) in cases {
        assert_eq!(&parse(&v, text), expected, "{text:?}");
    }
}

#[test]
fn parse_is_case_punctuation_and_filler_tolerant() {
    let v = Vocabulary::mpcat40();
    let cases: &[(&str, Result<Meaning, InstructionError>)] = &[
        (
            "Hey robot, could you PLEASE head over to the Chest-of-Drawers... in the UPPER-LEFT corner?!",
            meaning("chest_of_drawers", None, region(Region::UpperLeft)),
        ),
        ("  go back to the couch, now  ", meaning("sofa", None, None)),
        (
            "Take me to the left-hand side of the 3rd desk from the right.",
            meaning("table", Some(Side::Left), ordinal(3, Side::Right)),
        ),
        (
            "walk to the dresser second from the left",
            meaning("chest_of_drawers", None, ordinal(2, Side::Left)),
        ),
        (
            "get to the uppermost lamp",
            meaning("lighting", None, ordinal(1, Side::Top)),
        ),
        (
            "head to in front of the telly... I mean the television in the middle",
            meaning("tv_monitor", Some(Side::Top), region(Region::Centre)),
        ),
        (
            "go to the plant at the top middle",
            meaning("plant", None, region(Region::Top)),
        ),
        (
            "go behind the piece of furniture",
            meaning("furniture", Some(Side::Bottom), None),
        ),
        (
            "go on top of the stool",
            meaning("stool", Some(Side::Top), None),
        ),
        ("go to the chair first", meaning("chair", None, None)),
    ];
    for (text, expected) in cases {
        assert_eq!(&parse(&v, text), expected, "{text:?}");
    }
}

#[test]
fn longest_phrase_wins() {
    let v = Vocabulary::mpcat40();
    // "tv monitor" (2 words) beats "tv" and "monitor"; same category either way.
    assert_eq!(
        parse(&v, "go to the tv monitor").unwrap().category,
        "tv_monitor"
    );
    // "chest of drawers" contains "drawers": one mention, not two.
    assert_eq!(
        parse(&v, "left of the chest of drawers"),
        meaning("chest_of_drawers", Some(Side::Left), None)
    );
    // Different categories where one phrase contains the other's.
    let v = Vocabulary::from_names(["table", "side_table", "cabinet", "upper_cabinet"]).unwrap();
    assert_eq!(
        parse(&v, "go to the left side of the side table"),
        meaning("side_table", Some(Side::Left), None)
    );
    assert_eq!(
        parse(&v, "go to the left side of the table"),
        meaning("table", Some(Side::Left), None)
    );
    assert_eq!(
        parse(&v, "go to the upper cabinet in the lower left"),
        meaning("upper_cabinet", None, region(Region::LowerLeft))
    );
    assert_eq!(
        parse(&v, "go to the cabinet in the upper part"),
        meaning("cabinet", None, region(Region::Top))
    );
}

#[test]
fn parse_errors() {
    let v = Vocabulary::mpcat40();
    assert_eq!(
        parse(&v, "please walk to the door"),
        Err(InstructionError::NoCategory(
            "please walk to the door".into()
        ))
    );
    assert!(matches!(
        parse(&v, ""),
        Err(InstructionError::NoCategory(_))
    ));
    assert_eq!(
        parse(&v, "go to the chair next to the table"),
        Err(InstructionError::AmbiguousCategory {
            first: "chair".into(),
            second: "table".into()
        })
    );
    assert_eq!(
        parse(&v, "go to the left side of behind the sofa"),
        Err(InstructionError::ConflictingSides {
            first: Side::Left,
            second: Side::Bottom
        })
    );
    assert!(matches!(
        parse(&v, "go to the chair in the upper lower part"),
        Err(InstructionError::ConflictingRegion(_))
    ));
    assert!(matches!(
        parse(&v, "go to the left right chair"),
        Err(InstructionError::ConflictingRegion(_))
    ));
    assert!(matches!(
        parse(&v, "go to the second chair from the left in the lower left"),
        Err(InstructionError::ConflictingDescriptors(_))
    ));
    assert!(matches!(
        parse(&v, "go to the leftmost chair from the top"),
        Err(InstructionError::ConflictingDescriptors(_))
    ));
    assert!(matches!(
        parse(&v, "go to the second chair"),
        Err(InstructionError::IncompleteOrdinal(_))
    ));
    assert!(matches!(
        parse(&v, "go to the chair from the left"),
        Err(InstructionError::IncompleteOrdinal(_))
    ));
    assert_eq!(
        parse(&v, "go to the 0th chair from the left"),
        Err(InstructionError::InvalidOrdinal("0th".into()))
    );
}

// ---------------------------------------------------------------------------------------------
// Vocabulary
// ---------------------------------------------------------------------------------------------

#[test]
fn vocabulary_construction() {
    let v = Vocabulary::mpcat40();
    assert_eq!(v.len(), 30);
    for category in MPCAT40_TARGETS {
        assert!(v.contains(category), "{category}");
        assert!(!v.phrases(category).unwrap().is_empty());
    }
    assert_eq!(v.category_of("box"), Some("objects"));
    assert_eq!(v.category_of("Bookshelf"), Some("shelving"));
    assert_eq!(v.category_of("bench"), Some("seating"));
    assert_eq!(v.category_of("television"), Some("tv_monitor"));
    assert_eq!(v.category_of("tv_monitor"), Some("tv_monitor"));
    assert_eq!(v.category_of("door"), None);
    assert_eq!(
        v.phrases("chest_of_drawers").unwrap()[0],
        "chest of drawers"
    );

    let v = Vocabulary::from_names(["chair", "Kitchen_Island", "chair"]).unwrap();
    assert_eq!(
        v.categories().collect::<Vec<_>>(),
        ["Kitchen_Island", "chair"]
    );
    assert_eq!(v.phrases("Kitchen_Island").unwrap(), ["kitchen island"]);
    let v = v.with_phrase("chair", "stool").unwrap();
    assert_eq!(v.phrases("chair").unwrap(), ["chair", "stool"]);

    assert_eq!(
        Vocabulary::from_names(["tv_monitor", "tv monitor"]),
        Err(InstructionError::DuplicatePhrase {
            phrase: "tv monitor".into(),
            existing: "tv_monitor".into(),
            category: "tv monitor".into()
        })
    );
    assert!(matches!(
        Vocabulary::from_names(["upper_left"]),
        Err(InstructionError::ReservedPhrase { .. })
    ));
    assert!(matches!(
        Vocabulary::from_names(["__"]),
        Err(InstructionError::EmptyPhrase { .. })
    ));
    assert_eq!(
        Vocabulary::new().add_phrase(" ", "chair"),
        Err(InstructionError::EmptyCategory)
    );
    assert!(Vocabulary::new().is_empty());
}

#[test]
fn vocabulary_serde_validates() {
    let v = Vocabulary::mpcat40();
    let json = serde_json::to_string(&v).unwrap();
    let back: Vocabulary = serde_json::from_str(&json).unwrap();
    assert_eq!(back, v);
    let parsed: Vocabulary = serde_json::from_str(r#"{"chair": ["Chair", "arm-chair"]}"#).unwrap();
    assert_eq!(parsed.phrases("chair").unwrap(), ["chair", "arm chair"]);
    assert!(serde_json::from_str::<Vocabulary>(r#"{"a": ["box"], "b": ["box"]}"#).is_err());
    assert!(serde_json::from_str::<Vocabulary>(r#"{"a": []}"#).is_err());
}

// ---------------------------------------------------------------------------------------------
// Descriptor rules on hand-made layouts
// ---------------------------------------------------------------------------------------------

#[test]
fn regions_of_points_and_boundaries() {
    assert_eq!(Region::of_point([0.0, 0.0]), Region::UpperLeft);
    assert_eq!(Region::of_point([0.5, 0.1]), Region::Top);
    assert_eq!(Region::of_point([1.0, 0.0]), Region::UpperRight);
    assert_eq!(Region::of_point([0.1, 0.5]), Region::Left);
    assert_eq!(Region::of_point([0.5, 0.5]), Region::Centre);
    assert_eq!(Region::of_point([0.9, 0.5]), Region::Right);
    assert_eq!(Region::of_point([0.0, 1.0]), Region::LowerLeft);
    assert_eq!(Region::of_point([0.5, 0.9]), Region::Bottom);
    assert_eq!(Region::of_point([1.0, 1.0]), Region::LowerRight);
    // Boundaries belong to the next cell.
    assert_eq!(Region::of_point([1.0 / 3.0, 2.0 / 3.0]), Region::Bottom);
    for r in Region::ALL {
        assert_eq!(Region::from_cell(r.row(), r.col()), Some(r));
        assert_eq!(r.as_str().parse::<Region>(), Ok(r));
        assert_eq!(
            serde_json::to_string(&r).unwrap(),
            format!("\"{}\"", r.as_str())
        );
    }
    assert_eq!(Region::from_cell(3, 0), None);
    assert!("middle".parse::<Region>().is_err());
}

#[test]
fn single_instance_has_no_descriptor() {
    assert_eq!(describe(&[[0.5, 0.5]], 0), Ok(None));
}

#[test]
fn region_is_preferred_when_the_cell_is_unique() {
    // 0 and 1 share the Left cell, 2 is alone on the Right.
    let row = [[0.1, 0.5], [0.2, 0.5], [0.9, 0.5]];
    assert_eq!(describe(&row, 2), Ok(region(Region::Right)));
    assert_eq!(resolve(&Descriptor::Region(Region::Right), &row), Some(2));
    // Along x: 0 is first from the left; 1 is second from either end: ties count from the left.
    assert_eq!(describe(&row, 0), Ok(ordinal(1, Side::Left)));
    assert_eq!(describe(&row, 1), Ok(ordinal(2, Side::Left)));
    assert_eq!(resolve(&Descriptor::Region(Region::Left), &row), None);
    assert_eq!(resolve(&Descriptor::Region(Region::Top), &row), None);
}

#[test]
fn ordinal_counts_from_the_nearer_end() {
    // A vertical stack in the Top cell: y = 0.05, 0.10, 0.15, 0.20 (instance order shuffled).
    let stack = [[0.5, 0.15], [0.5, 0.05], [0.5, 0.20], [0.5, 0.10]];
    assert_eq!(describe(&stack, 1), Ok(ordinal(1, Side::Top)));
    assert_eq!(describe(&stack, 3), Ok(ordinal(2, Side::Top)));
    assert_eq!(describe(&stack, 0), Ok(ordinal(2, Side::Bottom)));
    assert_eq!(describe(&stack, 2), Ok(ordinal(1, Side::Bottom)));
    for (i, expected) in [(0, 1), (1, 3), (2, 0), (3, 2)] {
        let from_top = Descriptor::Ordinal {
            rank: i + 1,
            from: Side::Top,
        };
        assert_eq!(resolve(&from_top, &stack), Some(expected));
    }
    // x is tied for every instance: no horizontal ordinal resolves.
    assert_eq!(resolve(&ordinal(1, Side::Left).unwrap(), &stack), None);
    assert_eq!(resolve(&ordinal(5, Side::Top).unwrap(), &stack), None);
    assert_eq!(resolve(&ordinal(0, Side::Top).unwrap(), &stack), None);
}

#[test]
fn ordinal_uses_the_best_separated_axis() {
    // Both in the Centre cell; 0 is 0.05 away in x but 0.2 away in y: vertical ordinal.
    let pair = [[0.40, 0.40], [0.45, 0.60]];
    assert_eq!(describe(&pair, 0), Ok(ordinal(1, Side::Top)));
    assert_eq!(describe(&pair, 1), Ok(ordinal(1, Side::Bottom)));
    // The nearest neighbour decides the gap, not the farthest.
    let three = [[0.40, 0.40], [0.41, 0.60], [0.60, 0.41]];
    // 0: x gap 0.01 (to 1), y gap 0.01 (to 2): equal gaps prefer x.
    let (gx, gy) = (0.41_f64 - 0.40, 0.41_f64 - 0.40);
    assert_eq!(gx, gy);
    assert_eq!(describe(&three, 0), Ok(ordinal(1, Side::Left)));
    // 1: x gap 0.01, y gap 0.19 → y; 1 has the largest y → first from the bottom.
    assert_eq!(describe(&three, 1), Ok(ordinal(1, Side::Bottom)));
    // 2: x gap 0.19, y gap 0.01 → x; largest x → first from the right.
    assert_eq!(describe(&three, 2), Ok(ordinal(1, Side::Right)));
}

#[test]
fn ties_on_one_axis_force_the_other() {
    // 0 and 1 share x exactly; 0 and 2 share the Centre cell.
    let layout = [[0.5, 0.40], [0.5, 0.9], [0.6, 0.45]];
    assert_eq!(describe(&layout, 0), Ok(ordinal(1, Side::Top)));
    assert_eq!(resolve(&ordinal(1, Side::Top).unwrap(), &layout), Some(0));
    // 1 is alone in the Bottom cell.
    assert_eq!(describe(&layout, 1), Ok(region(Region::Bottom)));
}

#[test]
fn describe_errors() {
    // 0 shares its cell with 1 and 2, its x with 1 and its y with 2.
    let layout = [[0.5, 0.5], [0.5, 0.6], [0.4, 0.5]];
    assert_eq!(
        describe(&layout, 0),
        Err(InstructionError::Indistinguishable { instance: 0 })
    );
    // Identical centroids.
    assert_eq!(
        describe(&[[0.2, 0.2], [0.2, 0.2]], 1),
        Err(InstructionError::Indistinguishable { instance: 1 })
    );
    assert_eq!(
        describe(&[[0.2, 0.2]], 1),
        Err(InstructionError::InstanceOutOfRange {
            instance: 1,
            count: 1
        })
    );
    assert_eq!(
        describe(&[], 0),
        Err(InstructionError::InstanceOutOfRange {
            instance: 0,
            count: 0
        })
    );
    assert!(matches!(
        describe(&[[0.2, 0.2], [f64::NAN, 0.5]], 0),
        Err(InstructionError::InvalidCentroid { index: 1, .. })
    ));
    assert!(matches!(
        describe(&[[1.5, 0.2]], 0),
        Err(InstructionError::InvalidCentroid { index: 0, .. })
    ));
    assert_eq!(
        resolve(&Descriptor::Region(Region::Centre), &[[0.5, f64::NAN]]),
        None
    );
}

// ---------------------------------------------------------------------------------------------
// Synthesis
// ---------------------------------------------------------------------------------------------

#[test]
fn synthesis_is_deterministic_for_a_seed() {
    let v = Vocabulary::mpcat40();
    let layout = [[0.1, 0.1], [0.15, 0.2], [0.8, 0.8]];
    let run = |seed: u64| -> Vec<Instruction> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..20)
            .map(|k| {
                let side = [None, Some(Side::Left), Some(Side::Bottom)][k % 3];
                synthesize(&v, "table", &layout, k % 3, side, &mut rng).unwrap()
            })
            .collect()
    };
    let a = run(42);
    assert_eq!(a, run(42));
    assert_ne!(a, run(43));
    // Same meanings whatever the seed; only the wording varies.
    let meanings = |xs: &[Instruction]| xs.iter().map(|i| i.meaning.clone()).collect::<Vec<_>>();
    assert_eq!(meanings(&a), meanings(&run(43)));
    let distinct: std::collections::HashSet<_> = a.iter().map(|i| i.text.as_str()).collect();
    assert!(distinct.len() > 10, "{distinct:?}");
}

#[test]
fn synthesized_meanings_follow_the_layout() {
    let v = Vocabulary::mpcat40();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let row = [[0.1, 0.5], [0.2, 0.5], [0.9, 0.5]];
    let i = synthesize(&v, "chair", &row, 1, Some(Side::Top), &mut rng).unwrap();
    assert_eq!(
        i.meaning,
        Meaning {
            category: "chair".into(),
            side: Some(Side::Top),
            descriptor: ordinal(2, Side::Left),
            instance: Some(1),
        }
    );
    let i = synthesize(&v, "sofa", &[[0.7, 0.2]], 0, None, &mut rng).unwrap();
    assert_eq!(i.meaning.descriptor, None);
    assert_eq!(i.meaning.instance, Some(0));
    assert_eq!(i.meaning.resolve(&[[0.7, 0.2]]), Some(0));
    assert!(
        ["sofa", "couch"]
            .iter()
            .any(|p| i.text.to_lowercase().contains(p)),
        "{}",
        i.text
    );
}

#[test]
fn synthesis_errors() {
    let v = Vocabulary::mpcat40();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    assert_eq!(
        synthesize(&v, "door", &[[0.5, 0.5]], 0, None, &mut rng),
        Err(InstructionError::UnknownCategory("door".into()))
    );
    assert_eq!(
        synthesize(&v, "chair", &[[0.5, 0.5]], 3, None, &mut rng),
        Err(InstructionError::InstanceOutOfRange {
            instance: 3,
            count: 1
        })
    );
    assert!(matches!(
        synthesize(&v, "chair", &[[0.5, -0.1]], 0, None, &mut rng),
        Err(InstructionError::InvalidCentroid { .. })
    ));
    assert_eq!(
        synthesize(&v, "chair", &[[0.3, 0.3], [0.3, 0.3]], 0, None, &mut rng),
        Err(InstructionError::Indistinguishable { instance: 0 })
    );
}

#[test]
fn surface_forms_vary() {
    let v = Vocabulary::mpcat40();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut texts = Vec::new();
    let layouts: [&[[f64; 2]]; 3] = [
        &[[0.5, 0.5]],
        &[[0.1, 0.9], [0.5, 0.5]],
        &[[0.1, 0.5], [0.2, 0.5], [0.25, 0.55]],
    ];
    for k in 0..3000 {
        let layout = layouts[k % 3];
        let side = [
            None,
            Some(Side::Left),
            Some(Side::Right),
            Some(Side::Top),
            Some(Side::Bottom),
        ][k % 5];
        let category = MPCAT40_TARGETS[k % MPCAT40_TARGETS.len()];
        let i = synthesize(&v, category, layout, (k / 3) % layout.len(), side, &mut rng).unwrap();
        texts.push(i.text.to_lowercase());
    }
    for needle in [
        "please navigate to",
        "go to ",
        "can you approach",
        "move to",
        "head to",
        "take me to",
        "walk to",
        "get to",
        "the left side of",
        "left of the",
        "right side of",
        "ahead of",
        "in front of",
        "behind",
        "back of",
        " in the lower left",
        "lower left ",
        " from the left",
        "second ",
        "leftmost",
        "chest of drawers",
        "dresser",
        "television",
        "box",
        "bench",
        "bookshelf",
    ] {
        assert!(
            texts.iter().any(|t| t.contains(needle)),
            "no instruction contains {needle:?}"
        );
    }
    // The article is optional and the first letter sometimes capitalized.
    assert!(texts.iter().any(|t| !t.contains("the ")));
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let capitals = (0..200)
        .map(|_| {
            synthesize(&v, "bed", &[[0.5, 0.5]], 0, None, &mut rng)
                .unwrap()
                .text
        })
        .filter(|t| t.starts_with(|c: char| c.is_uppercase()))
        .count();
    assert!((20..180).contains(&capitals), "{capitals}");
}

#[test]
fn custom_vocabularies_with_overlapping_phrases_still_round_trip() {
    // "upper cabinet" makes "the upper cabinet" (Top region on cabinet) ambiguous and
    // "side table" contains the grammar word "side": synthesize must avoid such wordings.
    let v = Vocabulary::from_names([
        "table",
        "side_table",
        "cabinet",
        "upper_cabinet",
        "left_bin",
    ])
    .unwrap();
    let layout = [[0.5, 0.1], [0.5, 0.9]];
    for seed in 0..300 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for category in [
            "table",
            "side_table",
            "cabinet",
            "upper_cabinet",
            "left_bin",
        ] {
            for instance in 0..2 {
                for side in Side::ALL.map(Some).into_iter().chain([None]) {
                    let i = synthesize(&v, category, &layout, instance, side, &mut rng).unwrap();
                    assert_eq!(
                        parse(&v, &i.text),
                        Ok(i.meaning.without_instance()),
                        "{}",
                        i.text
                    );
                    assert_eq!(i.meaning.resolve(&layout), Some(instance));
                }
            }
        }
    }
}

#[test]
fn json_format_is_stable() {
    let instruction = Instruction {
        text: "Please navigate to the left side of the sofa in the upper right".into(),
        meaning: Meaning {
            category: "sofa".into(),
            side: Some(Side::Left),
            descriptor: region(Region::UpperRight),
            instance: Some(2),
        },
    };
    let json = serde_json::to_value(&instruction).unwrap();
    assert_eq!(
        json,
        serde_json::json!({
            "text": "Please navigate to the left side of the sofa in the upper right",
            "meaning": {
                "category": "sofa",
                "side": "left",
                "descriptor": {"region": "upper_right"},
                "instance": 2
            }
        })
    );
    let back: Instruction = serde_json::from_value(json).unwrap();
    assert_eq!(back, instruction);
    let ordinal_json = serde_json::to_value(ordinal(2, Side::Bottom).unwrap()).unwrap();
    assert_eq!(
        ordinal_json,
        serde_json::json!({"ordinal": {"rank": 2, "from": "bottom"}})
    );
    // Missing optional fields default to None.
    let m: Meaning = serde_json::from_str(r#"{"category": "bed"}"#).unwrap();
    assert_eq!(m, Meaning::new("bed"));
}

// ---------------------------------------------------------------------------------------------
// Property: synthesize → parse / resolve round trip
// ---------------------------------------------------------------------------------------------

fn coordinate() -> impl Strategy<Value = f64> {
    prop_oneof![
        0.0..=1.0f64,
        // A coarse lattice hits cell boundaries (4/12, 8/12) and produces exact ties.
        (0u32..=12).prop_map(|k| f64::from(k) / 12.0),
    ]
}

fn side() -> impl Strategy<Value = Option<Side>> {
    prop_oneof![
        Just(None),
        Just(Some(Side::Left)),
        Just(Some(Side::Right)),
        Just(Some(Side::Top)),
        Just(Some(Side::Bottom)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn synthesized_instructions_round_trip(
        category in prop::sample::select(MPCAT40_TARGETS.to_vec()),
        instances in prop::collection::vec([coordinate(), coordinate()], 1..=6),
        pick in any::<prop::sample::Index>(),
        side in side(),
        seed in any::<u64>(),
    ) {
        let vocab = Vocabulary::mpcat40();
        let instance = pick.index(instances.len());
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let target = instances[instance];
        let others: Vec<[f64; 2]> = instances
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != instance)
            .map(|(_, &p)| p)
            .collect();
        let same_cell = |p: &[f64; 2]| cell(p[0]) == cell(target[0]) && cell(p[1]) == cell(target[1]);
        match synthesize(&vocab, category, &instances, instance, side, &mut rng) {
            Err(InstructionError::Indistinguishable { instance: i }) => {
                // Legitimate only when neither a region nor either axis can single it out.
                prop_assert_eq!(i, instance);
                prop_assert!(others.iter().any(same_cell));
                prop_assert!(others.iter().any(|p| p[0] == target[0]));
                prop_assert!(others.iter().any(|p| p[1] == target[1]));
            }
            Err(e) => prop_assert!(false, "unexpected error {e}"),
            Ok(instruction) => {
                let m = &instruction.meaning;
                prop_assert_eq!(&m.category, category);
                prop_assert_eq!(m.side, side);
                prop_assert_eq!(m.instance, Some(instance));
                prop_assert_eq!(
                    parse(&vocab, &instruction.text),
                    Ok(m.without_instance()),
                    "text {:?}", instruction.text
                );
                // The mirrored text means the mirrored meaning (a view flipped left to right).
                prop_assert_eq!(
                    parse(&vocab, &mirror_text(&instruction.text)),
                    Ok(m.mirrored().without_instance()),
                    "mirrored text {:?}", mirror_text(&instruction.text)
                );
                prop_assert_eq!(m.resolve(&instances), Some(instance));
                match m.descriptor {
                    None => prop_assert_eq!(instances.len(), 1),
                    Some(d) => {
                        prop_assert!(instances.len() > 1);
                        prop_assert_eq!(resolve(&d, &instances), Some(instance));
                        match d {
                            Descriptor::Region(r) => {
                                prop_assert_eq!((r.row(), r.col()), (cell(target[1]), cell(target[0])));
                                prop_assert!(!others.iter().any(same_cell));
                            }
                            Descriptor::Ordinal { rank, from } => {
                                // Regions are preferred, so the cell must be shared.
                                prop_assert!(others.iter().any(same_cell));
                                let axis = usize::from(matches!(from, Side::Top | Side::Bottom));
                                let gap = |a: usize| others.iter().map(|p| (p[a] - target[a]).abs()).fold(f64::INFINITY, f64::min);
                                // The chosen axis is the better separated one (x on ties).
                                if axis == 0 {
                                    prop_assert!(gap(0) >= gap(1) && gap(0) > 0.0);
                                } else {
                                    prop_assert!(gap(1) > gap(0));
                                }
                                // Counted from the nearer end (the left/top one on ties).
                                let n = instances.len();
                                prop_assert!(rank >= 1 && 2 * rank <= n + 1, "rank {} of {}", rank, n);
                                let before = others.iter().filter(|p| match from {
                                    Side::Left => p[0] < target[0],
                                    Side::Right => p[0] > target[0],
                                    Side::Top => p[1] < target[1],
                                    Side::Bottom => p[1] > target[1],
                                }).count();
                                prop_assert_eq!(before + 1, rank);
                                if matches!(from, Side::Right | Side::Bottom) {
                                    prop_assert!(2 * rank < n + 1);
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn parse_never_panics(text in "\\PC{0,80}") {
        let _ = parse(&Vocabulary::mpcat40(), &text);
    }

    #[test]
    fn parse_finds_any_phrase_among_noise(
        category in prop::sample::select(MPCAT40_TARGETS.to_vec()),
        pick in any::<prop::sample::Index>(),
        before in "[a-z ,.!?]{0,20}",
        after in "[a-z ,.!?]{0,20}",
    ) {
        let vocab = Vocabulary::mpcat40();
        let phrases = vocab.phrases(category).unwrap();
        let phrase = pick.get(phrases);
        let text = format!("{before} {} {after}", phrase.to_uppercase());
        match parse(&vocab, &text) {
            Ok(m) => prop_assert_eq!(m.category, category),
            // Random letters may spell another phrase ("bed", "tv") or a grammar clause.
            Err(InstructionError::AmbiguousCategory { .. })
            | Err(InstructionError::IncompleteOrdinal(_))
            | Err(InstructionError::ConflictingRegion(_))
            | Err(InstructionError::ConflictingSides { .. })
            | Err(InstructionError::ConflictingDescriptors(_)) => {}
            Err(e) => prop_assert!(false, "unexpected error {e} for {text:?}"),
        }
    }
}
