//! The tiny preset's tokenizer: a word-level `tokenizer.json` built with the `tokenizers` crate
//! from the instruction vocabulary of cofl-annotate, padded to a fixed length like SigLIP 2's.

use std::collections::BTreeSet;

use rand::SeedableRng;
use tokenizers::models::wordlevel::WordLevel;
use tokenizers::normalizers::{Lowercase, NFKC, Sequence};
use tokenizers::pre_tokenizers::whitespace::Whitespace;
use tokenizers::{PaddingDirection, PaddingParams, PaddingStrategy, Tokenizer, TruncationParams};

use cofl_annotate::Side;
use cofl_annotate::instruction::{Vocabulary, synthesize};

/// Padding token (id 0).
pub const PAD: &str = "[PAD]";
/// Unknown-word token (id 1).
pub const UNK: &str = "[UNK]";

/// No side, then every side an instruction can name.
const SIDES: [Option<Side>; 5] = [
    None,
    Some(Side::Left),
    Some(Side::Right),
    Some(Side::Top),
    Some(Side::Bottom),
];

/// Every word (and punctuation token) the instruction synthesiser produces with `vocab`:
/// its phrases, plus the words of `samples` random instructions per category, instance layout
/// (rows, columns and grids of one to six), instance and side (deterministic).
pub fn instruction_words(vocab: &Vocabulary, samples: usize) -> BTreeSet<String> {
    let mut words = BTreeSet::new();
    let split = |text: &str, words: &mut BTreeSet<String>| {
        let lower = text.to_lowercase();
        let mut cur = String::new();
        for ch in lower.chars() {
            if ch.is_alphanumeric() || ch == '_' {
                cur.push(ch);
            } else {
                if !cur.is_empty() {
                    words.insert(std::mem::take(&mut cur));
                }
                if !ch.is_whitespace() {
                    words.insert(ch.to_string());
                }
            }
        }
        if !cur.is_empty() {
            words.insert(cur);
        }
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x70_6b_e7);
    // Instance layouts covering every descriptor the synthesiser uses: single instances, rows and
    // columns of two to six (ordinals from either end, "leftmost", "upper", …) and grids.
    let layouts: [&[[f64; 2]]; 9] = [
        &[[0.5, 0.5]],
        &[[0.2, 0.3], [0.8, 0.7]],
        &[[0.5, 0.2], [0.5, 0.8]],
        &[[0.1, 0.5], [0.5, 0.5], [0.9, 0.5]],
        &[[0.5, 0.1], [0.5, 0.5], [0.5, 0.9]],
        &[[0.2, 0.2], [0.8, 0.2], [0.2, 0.8], [0.8, 0.8]],
        &[[0.1, 0.5], [0.3, 0.5], [0.5, 0.5], [0.7, 0.5], [0.9, 0.5]],
        &[
            [0.5, 0.1],
            [0.5, 0.25],
            [0.5, 0.4],
            [0.5, 0.55],
            [0.5, 0.7],
            [0.5, 0.85],
        ],
        &[
            [0.1, 0.2],
            [0.5, 0.2],
            [0.9, 0.2],
            [0.1, 0.8],
            [0.5, 0.8],
            [0.9, 0.8],
        ],
    ];
    for category in vocab.categories() {
        for phrase in vocab.phrases(category).unwrap_or_default() {
            split(phrase, &mut words);
        }
        for layout in layouts {
            for instance in 0..layout.len() {
                for side in SIDES {
                    for _ in 0..samples {
                        if let Ok(ins) =
                            synthesize(vocab, category, layout, instance, side, &mut rng)
                        {
                            split(&ins.text, &mut words);
                        }
                    }
                }
            }
        }
    }
    words
}

/// A word-level tokenizer over `words` (ids: `[PAD]` 0, `[UNK]` 1, then the words in order),
/// NFKC + lowercase normalisation, whitespace/punctuation pre-tokenisation, and padding and
/// truncation to `max_len` tokens on the right.
pub fn build_word_tokenizer(
    words: &BTreeSet<String>,
    max_len: usize,
) -> tokenizers::Result<Tokenizer> {
    let mut vocab = std::collections::HashMap::new();
    vocab.insert(PAD.to_string(), 0u32);
    vocab.insert(UNK.to_string(), 1u32);
    for (i, w) in words.iter().enumerate() {
        vocab.insert(w.clone(), i as u32 + 2);
    }
    let model = WordLevel::builder()
        .vocab(vocab.into_iter().collect())
        .unk_token(UNK.to_string())
        .build()?;
    let mut tok = Tokenizer::new(model);
    tok.with_normalizer(Some(Sequence::new(vec![NFKC.into(), Lowercase.into()])))?;
    tok.with_pre_tokenizer(Some(Whitespace {}));
    tok.with_padding(Some(PaddingParams {
        strategy: PaddingStrategy::Fixed(max_len),
        direction: PaddingDirection::Right,
        pad_id: 0,
        pad_token: PAD.to_string(),
        ..PaddingParams::default()
    }));
    tok.with_truncation(Some(TruncationParams {
        max_length: max_len,
        ..TruncationParams::default()
    }))?;
    Ok(tok)
}

/// Token ids and attention mask (1 = token, 0 = padding) of `text`, `max_len` long.
pub fn encode(tok: &Tokenizer, text: &str) -> tokenizers::Result<(Vec<u32>, Vec<u32>)> {
    let e = tok.encode(text, false)?;
    Ok((e.get_ids().to_vec(), e.get_attention_mask().to_vec()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Random layouts of one to six instances anywhere, any instance and side: every word the
    /// synthesiser writes is in the tokenizer (ordinals and "upper"/"leftmost" descriptors
    /// included).
    #[test]
    fn random_instructions_have_no_unknown_words() {
        use rand::RngExt;
        let vocab = Vocabulary::mpcat40();
        let tok = build_word_tokenizer(&instruction_words(&vocab, 6), 40).unwrap();
        let cats: Vec<&str> = vocab.categories().collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
        let mut checked = 0;
        for _ in 0..3000 {
            let n = rng.random_range(1..=6);
            let layout: Vec<[f64; 2]> = (0..n)
                .map(|_| [rng.random_range(0.0..1.0), rng.random_range(0.0..1.0)])
                .collect();
            let cat = cats[rng.random_range(0..cats.len())];
            let side = SIDES[rng.random_range(0..SIDES.len())];
            let Ok(ins) = synthesize(&vocab, cat, &layout, rng.random_range(0..n), side, &mut rng)
            else {
                continue;
            };
            let (ids, mask) = encode(&tok, &ins.text).unwrap();
            let k = mask.iter().filter(|&&m| m == 1).count();
            assert!(
                ids[..k].iter().all(|&i| i != 1),
                "unknown word in {:?}",
                ins.text
            );
            checked += 1;
        }
        assert!(checked > 2000, "{checked}");
    }

    #[test]
    fn every_synthesised_instruction_is_in_vocabulary() {
        let vocab = Vocabulary::mpcat40();
        let words = instruction_words(&vocab, 40);
        assert!(words.contains("sofa") && words.contains("navigate") && words.contains("left"));
        let tok = build_word_tokenizer(&words, 24).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
        for cat in ["chair", "chest_of_drawers", "tv_monitor", "table"] {
            let ins = synthesize(
                &vocab,
                cat,
                &[[0.2, 0.5], [0.7, 0.5]],
                1,
                Some(Side::Top),
                &mut rng,
            )
            .unwrap();
            let (ids, mask) = encode(&tok, &ins.text).unwrap();
            assert_eq!(ids.len(), 24);
            let n = mask.iter().filter(|&&m| m == 1).count();
            assert!(
                ids[..n].iter().all(|&i| i != 1),
                "unknown word in {:?}",
                ins.text
            );
            assert!(ids[n..].iter().all(|&i| i == 0));
        }
        // Case and punctuation normalise; unknown words map to [UNK].
        let (a, _) = encode(&tok, "Go to the SOFA.").unwrap();
        let (b, _) = encode(&tok, "go to the sofa .").unwrap();
        assert_eq!(a, b);
        let (c, _) = encode(&tok, "go to the zeppelin").unwrap();
        assert_eq!(c[3], 1);
        // Round trip through tokenizer.json.
        let dir = std::env::temp_dir().join(format!("cofl-tok-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("tokenizer.json");
        tok.save(&p, false).unwrap();
        let back = Tokenizer::from_file(&p).unwrap();
        assert_eq!(
            encode(&back, "go to the sofa").unwrap(),
            encode(&tok, "go to the sofa").unwrap()
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
