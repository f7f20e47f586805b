//! TEMPORARY identity check for the instruction.rs split; to be removed.
#![allow(clippy::unwrap_used, missing_docs)]

use std::fmt::Write as _;
use std::hash::{DefaultHasher, Hash, Hasher};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::instruction::{
    Descriptor, Instruction, InstructionError, MPCAT40_TARGETS, Meaning, ParseRegionError, Region,
    Vocabulary, describe, is_reserved_word, parse, resolve, synthesize,
};
use crate::{LabelMap, Side, vocabulary_for};

const TRICKY: &[&str] = &[
    "",
    "   ",
    "chair",
    "CHAIR!!!",
    "go to the chair",
    "go back to the chair",
    "go to the chair first",
    "go to the chair next to the table",
    "go to the left side of behind the sofa",
    "go to the chair in the upper lower part",
    "go to the left right chair",
    "go to the second chair from the left in the lower left",
    "go to the leftmost chair from the top",
    "go to the leftmost rightmost chair",
    "go to the leftmost leftmost chair",
    "go to the second third chair from the left",
    "go to the second second chair from the left",
    "go to the second chair from the left from the right",
    "go to the second chair from the left from the left",
    "go to the chair second from the left third from the left",
    "go to the chair second third from the left",
    "go to the second chair",
    "go to the chair from the left",
    "go to the chair from left side",
    "go to the chair from the edge",
    "go to the 0th chair from the left",
    "go to the 00th chair from the left",
    "go to the 99999999999999999999999th chair from the left",
    "go to the 21st chair from the bottom end",
    "go to the 2nd chair from the lower edge",
    "go to the 3 chair from the left",
    "go to the th chair from the left",
    "Hey robot, could you PLEASE head over to the Chest-of-Drawers... in the UPPER-LEFT corner?!",
    "  go back to the couch, now  ",
    "Take me to the left-hand side of the 3rd desk from the right.",
    "walk to the dresser second from the left",
    "get to the uppermost lamp",
    "head to in front of the telly... I mean the television in the middle",
    "go to the plant at the top middle",
    "go behind the piece of furniture",
    "go on top of the stool",
    "go to the tv monitor",
    "left of the chest of drawers",
    "left of the drawers of the chest of drawers",
    "go to the tv and the monitor",
    "go to the tv near the table",
    "go to the chair on the left side",
    "go to the chair behind",
    "behind above the chair",
    "above the chair",
    "below the chair",
    "left hand side of the chair",
    "left hand of the chair",
    "the left side the chair",
    "front of the back of the chair",
    "rear of the rear of the chair",
    "go to the middle chair",
    "go to the centre center central chair",
    "go to the top middle chair",
    "go to the middle left chair",
    "go to the chair in the middle of the right",
    "go to the upper chair in the lower part",
    "go to the chair, the second from the upper side",
    "go to the table, the second from the upper side",
    "go to the first chair from the right on the left",
    "go to the topmost chair at the top",
    "the left of the leftmost chair",
    "please, can you please approach the right-hand side of the uppermost bookcase?",
    "the chair the chair the chair",
    "armchair chair",
    "the washing machine washing",
    "go to the kitchen counter countertop",
    "go to the gym equipment exercise machine",
    "go to the exercise machine in the lower right corner",
    "go to the right of the 11th piece of furniture from the top",
    "go to the right of the eleventh piece of furniture from the top",
    "go to the twentieth stairs from the bottom",
    "go to the stairs twentieth from the bottom side",
    "ｇｏ ｔｏ ｔｈｅ ｃｈａｉｒ",
    "GO TO THE ÇHAIR",
    "go_to_the_chair",
    "go-to-the-chest_of_drawers",
    "upper cabinet",
    "the upper cabinet in the upper left",
    "the cabinet upper",
    "left", "from", "second", "of",
];

fn layout(rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
    let n = rng.random_range(1..=6);
    let lattice = rng.random_range(0..3);
    (0..n)
        .map(|_| match lattice {
            0 => [
                f64::from(rng.random_range(0..=12u32)) / 12.0,
                f64::from(rng.random_range(0..=12u32)) / 12.0,
            ],
            1 => [
                f64::from(rng.random_range(0..=3u32)) / 3.0,
                f64::from(rng.random_range(0..=3u32)) / 3.0,
            ],
            _ => [rng.random::<f64>(), rng.random::<f64>()],
        })
        .collect()
}

fn fixed_layouts() -> Vec<Vec<[f64; 2]>> {
    let mut out = vec![
        vec![],
        vec![[0.5, 0.5]],
        vec![[0.1, 0.9], [0.5, 0.5], [0.55, 0.45]],
        vec![[0.5, 0.5], [0.5, 0.5]],
        vec![[1.0 / 3.0, 2.0 / 3.0], [0.0, 1.0]],
        vec![[0.2, 0.2], [0.2, 0.25], [0.25, 0.2]],
        vec![[f64::NAN, 0.5], [0.5, 0.5]],
        vec![[1.5, 0.5], [0.5, 0.5]],
        vec![[-0.0, 0.5], [0.5, 0.5]],
        vec![[f64::INFINITY, 0.5]],
    ];
    // Many in a row: high ranks (numerals).
    out.push((0..25).map(|i| [f64::from(i) / 25.0 + 0.01, 0.5]).collect());
    out.push((0..25).map(|i| [0.5, f64::from(i) / 25.0 + 0.01]).collect());
    out
}

fn record(out: &mut String, vocab: &Vocabulary, text: &str) {
    let _ = writeln!(out, "P {text:?} => {:?}", parse(vocab, text));
}

fn run_vocab(out: &mut String, name: &str, vocab: &Vocabulary, seed: u64, per_cat: usize) {
    let _ = writeln!(out, "== vocab {name} len {} ==", vocab.len());
    for c in vocab.categories() {
        let _ = writeln!(out, "C {c} {:?}", vocab.phrases(c));
    }
    for t in TRICKY {
        record(out, vocab, t);
    }
    let mut layouts_rng = ChaCha8Rng::seed_from_u64(seed);
    let mut layouts = fixed_layouts();
    for _ in 0..per_cat {
        layouts.push(layout(&mut layouts_rng));
    }
    let sides = [None, Some(Side::Left), Some(Side::Right), Some(Side::Top), Some(Side::Bottom)];
    let mut counter = 0u64;
    let mut categories: Vec<String> = vocab.categories().map(str::to_string).collect();
    categories.push("no_such_category".into());
    for category in &categories {
        for instances in &layouts {
            let _ = writeln!(out, "L {instances:?}");
            for instance in 0..=instances.len() {
                let d = describe(instances, instance);
                let _ = writeln!(out, "D {instance} {d:?}");
                if let Ok(Some(d)) = d {
                    let _ = writeln!(out, "R {:?} {:?}", resolve(&d, instances), d.resolve(instances));
                }
                for side in sides {
                    counter += 1;
                    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ counter.wrapping_mul(0x9E37_79B9));
                    let s = synthesize(vocab, category, instances, instance, side, &mut rng);
                    let _ = writeln!(out, "S {category} {instance} {side:?} => {s:?}");
                    // The RNG state after synthesis (how many draws it used).
                    let _ = writeln!(out, "N {}", rng.random::<u64>());
                    if let Ok(Instruction { text, meaning }) = &s {
                        record(out, vocab, text);
                        let _ = writeln!(out, "M {:?} {:?}", meaning.resolve(instances), meaning.without_instance());
                        if counter % 5 == 0 {
                            let words: Vec<&str> = text.split(' ').collect();
                            for drop in 0..words.len() {
                                let t: Vec<&str> = words.iter().enumerate().filter(|&(i, _)| i != drop).map(|(_, w)| *w).collect();
                                record(out, vocab, &t.join(" "));
                            }
                            record(out, vocab, &format!("{text} from the left"));
                            record(out, vocab, &format!("{text} second"));
                            record(out, vocab, &format!("second {text}"));
                            record(out, vocab, &format!("{text} in the upper part"));
                            record(out, vocab, &format!("behind {text}"));
                            record(out, vocab, &text.to_uppercase());
                        }
                    }
                }
            }
        }
    }
    let _ = writeln!(out, "count {counter}");
}

#[test]
fn identity_hash() {
    let mut out = String::new();
    let labels = LabelMap::mpcat40();
    let lv = vocabulary_for(&labels).unwrap();
    run_vocab(&mut out, "vocabulary_for(mpcat40)", &lv, 11, 40);
    run_vocab(&mut out, "Vocabulary::mpcat40", &Vocabulary::mpcat40(), 12, 15);
    let _ = writeln!(out, "T {:?}", MPCAT40_TARGETS);
    // Custom vocabularies.
    let custom: Vec<Result<Vocabulary, InstructionError>> = vec![
        Vocabulary::from_names(["table", "side_table", "cabinet", "upper_cabinet"]),
        Vocabulary::from_names(["chair", "left"]),
        Vocabulary::from_names(["tv_monitor", "tv monitor"]),
        Vocabulary::from_names(["", "x"]),
        Vocabulary::from_names(["___"]),
        Vocabulary::from_names(["the_second", "from_the_left", "chair"]),
        Vocabulary::new().with_phrase("a", "left chair"),
        Vocabulary::new().with_phrase("a", "chair").and_then(|v| v.with_phrase("a", "CHAIR")),
        Vocabulary::new().with_phrase("a", "chair").and_then(|v| v.with_phrase("b", "Chair!")),
        Vocabulary::from_names(["chair", "left_chair", "chair_from", "second_chair"]),
        Vocabulary::from_names(["lamp", "upper_lamp", "lower_lamp", "left_lamp", "right_lamp", "middle_lamp", "lamp_in"]),
    ];
    for (i, v) in custom.iter().enumerate() {
        let _ = writeln!(out, "V{i} {v:?}");
        if let Ok(v) = v {
            let _ = writeln!(out, "J {}", serde_json::to_string(v).unwrap());
            run_vocab(&mut out, &format!("custom{i}"), v, 100 + i as u64, 6);
        }
    }
    // Serde of vocabularies.
    for json in [r#"{"a": []}"#, r#"{"a": ["left"]}"#, r#"{"a": ["x"], "b": ["X"]}"#, r#"{"": ["x"]}"#, r#"{"a": ["x y", "z"]}"#] {
        let v: Result<Vocabulary, _> = serde_json::from_str(json);
        let _ = writeln!(out, "SJ {json} {:?}", v.map_err(|e| e.to_string()));
    }
    // Words.
    let words = ["the", "left", "upper", "second", "2nd", "0th", "leftmost", "behind", "of", "side", "chair", "table",
        "drawers", "tv", "piece", "light", "front", "ahead", "rear", "back", "hand", "middle", "centre", "center",
        "central", "twentieth", "twentyfirst", "21st", "corner", "from", "towards", "me", "above", "below", "edge", "end",
        "part", "please", "over", "uppermost", "lowermost", "topmost", "bottommost", "rightmost", "11th", "1", "st"];
    for w in words {
        let _ = writeln!(out, "W {w} {}", is_reserved_word(w));
    }
    // Regions.
    for r in Region::ALL {
        let _ = writeln!(out, "G {r:?} {r} {} {} {:?} {:?}", r.row(), r.col(), r.as_str().parse::<Region>(), Region::from_cell(r.row(), r.col()));
    }
    for s in ["Upper_Left", " centre ", "center", "", "x"] {
        let r: Result<Region, ParseRegionError> = s.parse();
        let _ = writeln!(out, "GP {s:?} {r:?} {:?}", r.as_ref().map_err(ToString::to_string));
    }
    let _ = writeln!(out, "GC {:?}", Region::from_cell(3, 0));
    for v in [-1.0, 0.0, 1.0 / 3.0, 0.333_333, 2.0 / 3.0, 0.999, 1.0, 2.0, f64::NAN] {
        let _ = writeln!(out, "GO {v} {:?} {:?}", Region::of_point([v, 0.5]), Region::of_point([0.5, v]));
    }
    // Meaning / descriptor serde and helpers.
    let m = Meaning { category: "chair".into(), side: Some(Side::Left), descriptor: Some(Descriptor::Ordinal { rank: 2, from: Side::Top }), instance: Some(3) };
    let _ = writeln!(out, "MJ {} {}", serde_json::to_string(&m).unwrap(), serde_json::to_string(&Descriptor::Region(Region::LowerLeft)).unwrap());
    let _ = writeln!(out, "MN {:?} {:?}", Meaning::new("x"), serde_json::from_str::<Meaning>(r#"{"category":"x"}"#).map_err(|e| e.to_string()));
    let _ = writeln!(out, "MR {:?} {:?} {:?}", Meaning::new("x").resolve(&[[0.2, 0.2]]), Meaning::new("x").resolve(&[]), Meaning::new("x").resolve(&[[2.0, 0.2]]));
    let _ = writeln!(out, "DR {:?}", Descriptor::Ordinal { rank: 0, from: Side::Left }.resolve(&[[0.2, 0.2]]));
    // Error displays.
    for e in [
        parse(&lv, "nothing here").unwrap_err(),
        parse(&lv, "go to the chair next to the table").unwrap_err(),
        parse(&lv, "left of behind the chair").unwrap_err(),
        parse(&lv, "the upper lower chair").unwrap_err(),
        parse(&lv, "the second chair").unwrap_err(),
        parse(&lv, "the 0th chair from the left").unwrap_err(),
        parse(&lv, "the leftmost chair from the left").unwrap_err(),
        describe(&[[0.5, 0.5], [0.5, 0.5]], 0).unwrap_err(),
        describe(&[[0.5, 0.5]], 3).unwrap_err(),
        describe(&[[5.0, 0.5]], 0).unwrap_err(),
    ] {
        let _ = writeln!(out, "E {e}");
    }

    let mut h = DefaultHasher::new();
    out.hash(&mut h);
    let path = std::env::var("IDENTITY_OUT").unwrap_or_else(|_| "/tmp/identity.txt".into());
    std::fs::write(&path, &out).unwrap();
    println!("IDENTITY lines={} bytes={} hash={:016x} -> {path}", out.lines().count(), out.len(), h.finish());
}
