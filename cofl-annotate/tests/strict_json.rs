//! The records a dataset stores (a sample's meaning and target, instructions, label tables) are
//! read strictly: a key the type does not have is an error naming it, not silently dropped.
#![allow(clippy::unwrap_used)]

use cofl_annotate::{Descriptor, Instruction, LabelEntry, LabelMap, Meaning, Side, TargetSpec};
use serde::de::DeserializeOwned;

/// `good` parses; `good` with one more key `extra` does not, and the error names the key.
fn strict<T: DeserializeOwned + std::fmt::Debug>(good: &str, bad: &str, extra: &str) -> T {
    let v: T = serde_json::from_str(good).unwrap();
    let err = serde_json::from_str::<T>(bad).unwrap_err().to_string();
    assert!(err.contains(extra), "{bad}: {err}");
    v
}

#[test]
fn unknown_keys_are_refused_at_every_level() {
    let m: Meaning = strict(
        r#"{"category": "chair", "side": "left", "descriptor": {"ordinal": {"rank": 2, "from": "top"}}}"#,
        r#"{"category": "chair", "sied": "left"}"#,
        "sied",
    );
    assert_eq!(m.side, Some(Side::Left));
    assert_eq!(
        m.descriptor,
        Some(Descriptor::Ordinal {
            rank: 2,
            from: Side::Top
        })
    );
    strict::<Meaning>(
        r#"{"category": "chair", "descriptor": {"ordinal": {"rank": 2, "from": "top"}}}"#,
        r#"{"category": "chair", "descriptor": {"ordinal": {"rank": 2, "from": "top", "count": 3}}}"#,
        "count",
    );
    strict::<Instruction>(
        r#"{"text": "go to the chair", "meaning": {"category": "chair"}}"#,
        r#"{"text": "go to the chair", "meaning": {"category": "chair"}, "lang": "en"}"#,
        "lang",
    );
    let t: TargetSpec = strict(
        r#"{"category": "sofa", "instance": 1, "side": "bottom"}"#,
        r#"{"category": "sofa", "instnace": 1}"#,
        "instnace",
    );
    assert_eq!(
        t,
        TargetSpec::category("sofa")
            .with_instance(1)
            .with_side(Side::Bottom)
    );
    strict::<LabelEntry>(
        r#"{"index": 3, "name": "chair", "role": "obstacle", "targetable": true}"#,
        r#"{"index": 3, "name": "chair", "role": "obstacle", "targetable": true, "colour": "red"}"#,
        "colour",
    );
    strict::<LabelMap>(
        r#"{"entries": []}"#,
        r#"{"entries": [], "version": 2}"#,
        "version",
    );
}
