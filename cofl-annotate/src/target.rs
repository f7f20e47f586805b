//! From an instruction to a [`TargetSpec`]: parse the text with the label table's vocabulary and
//! resolve its relative descriptor against the instances in the map.

use ndarray::ArrayView2;

use crate::error::{AnnotateError, Result};
use crate::goal::{TargetSpec, find_instances};
use crate::instruction::{Meaning, Vocabulary, parse};
use crate::labels::LabelMap;

/// The vocabulary of a label table: every targetable category, with the built-in English phrases
/// of its mpcat40 namesake when it has one, else its name with `_` read as a space.
pub fn vocabulary_for(labels: &LabelMap) -> Result<Vocabulary> {
    let builtin = Vocabulary::mpcat40();
    let mut vocab = Vocabulary::new();
    for name in labels.names() {
        if !labels
            .entries()
            .iter()
            .any(|e| e.name == name && e.targetable)
            || vocab.contains(name)
        {
            continue;
        }
        match builtin.phrases(name) {
            Some(phrases) => {
                for p in phrases {
                    vocab.add_phrase(name, p)?;
                }
            }
            None => vocab.add_phrase(name, &name.replace('_', " "))?,
        }
    }
    Ok(vocab)
}

/// Parse `text` and resolve it in `semantic`: the category and side come from the text; the
/// instance from its relative descriptor ("the second chair from the left", "the table in the
/// upper right") against the instances' centroids, or — without a descriptor — the only instance,
/// or every instance when there are several. Returns the target and the parsed meaning (with
/// `instance` filled in when one was singled out).
pub fn target_from_instruction(
    semantic: &ArrayView2<u16>,
    labels: &LabelMap,
    text: &str,
) -> Result<(TargetSpec, Meaning)> {
    let vocab = vocabulary_for(labels)?;
    let mut meaning = parse(&vocab, text)?;
    let (_, instances, _) = find_instances(semantic, labels, &meaning.category)?;
    let centroids: Vec<[f64; 2]> = instances.iter().map(|i| i.centroid).collect();
    let instance = match &meaning.descriptor {
        Some(d) => Some(d.resolve(&centroids).ok_or_else(|| AnnotateError::BadTarget {
            name: meaning.category.clone(),
            reason: format!(
                "the instruction's descriptor {d:?} does not single out one of the {} instance(s) in the map",
                centroids.len()
            ),
        })?),
        None if centroids.len() == 1 => Some(0),
        None => None,
    };
    meaning.instance = instance;
    Ok((
        TargetSpec {
            category: meaning.category.clone(),
            instance,
            side: meaning.side,
        },
        meaning,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Side;
    use crate::instruction::synthesize;
    use ndarray::{Array2, s};
    use rand::SeedableRng;

    fn map() -> Array2<u16> {
        let mut m = Array2::from_elem((60, 90), 2u16);
        for c0 in [5, 40, 75] {
            m.slice_mut(s![30..36, c0..c0 + 6]).fill(3); // three chairs in a row
        }
        m.slice_mut(s![5..12, 60..80]).fill(10); // a sofa, upper right
        m
    }

    #[test]
    fn resolves_descriptors_and_sides() {
        let labels = LabelMap::mpcat40();
        let m = map();
        let (t, _) =
            target_from_instruction(&m.view(), &labels, "go to the second chair from the left")
                .unwrap();
        assert_eq!(
            (t.category.as_str(), t.instance, t.side),
            ("chair", Some(1), None)
        );
        let (t, _) = target_from_instruction(
            &m.view(),
            &labels,
            "Please navigate to the left side of the sofa",
        )
        .unwrap();
        assert_eq!(
            (t.category.as_str(), t.instance, t.side),
            ("sofa", Some(0), Some(Side::Left))
        );
        let (t, _) = target_from_instruction(&m.view(), &labels, "go to a chair").unwrap();
        assert_eq!(t.instance, None);
        assert!(target_from_instruction(&m.view(), &labels, "go to the bed").is_err());
        assert!(target_from_instruction(&m.view(), &labels, "dance").is_err());
    }

    #[test]
    fn synthesized_instructions_resolve_to_their_instance() {
        let labels = LabelMap::mpcat40();
        let m = map();
        let vocab = vocabulary_for(&labels).unwrap();
        let (_, inst, _) = find_instances(&m.view(), &labels, "chair").unwrap();
        let centroids: Vec<[f64; 2]> = inst.iter().map(|i| i.centroid).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for k in 0..3 {
            for _ in 0..20 {
                let ins =
                    synthesize(&vocab, "chair", &centroids, k, Some(Side::Top), &mut rng).unwrap();
                let (t, _) = target_from_instruction(&m.view(), &labels, &ins.text).unwrap();
                assert_eq!(t.instance, Some(k), "{}", ins.text);
                assert_eq!(t.side, Some(Side::Top), "{}", ins.text);
            }
        }
    }
}
