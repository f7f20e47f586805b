//! Recorded goal hints: the cells a goal grounder painted for each sample of a dataset, so that a
//! field (the hinted stage of a grounded pipeline) can be trained on the hints it will be given.
//!
//! [`crate::hint_jitter`] imitates a grounder's errors; a hint table holds the grounder's own
//! painted cells, recorded once (`cofl data hints`) and read by the loader
//! ([`crate::loader::LoaderConfig::hint_table`]), which paints them instead of the true goal's cells
//! for a seeded share of the examples.
//!
//! The file is JSON lines: a header `{"format": "cofl-hints", "version": 1, "side": g, "source":
//! "…"}`, then one line per sample `{"id": "…", "top": k, "cells": [k, …]}` with the row-major
//! indices of the painted cells of a `g × g` grid and of the grounder's most probable cell. Every
//! size is bounded where it is read ([`MAX_SIDE`], [`MAX_ENTRIES`], [`MAX_FILE_BYTES`]); unknown
//! keys, duplicate ids and out-of-range cells are refused naming the file and line.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Result, format_err, io_err};

/// The header's format tag.
pub const FORMAT: &str = "cofl-hints";
/// The format version this crate reads and writes.
pub const VERSION: u32 = 1;
/// Largest grid side.
pub const MAX_SIDE: usize = 256;
/// Most samples in one table.
pub const MAX_ENTRIES: usize = 10_000_000;
/// Largest table file.
pub const MAX_FILE_BYTES: u64 = 4 << 30;
/// Longest line (a sample id and at most every cell of the largest grid).
const MAX_LINE_BYTES: usize = 1 << 20;

/// The first line of a hint table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HintHeader {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Cells per side of the grid the indices refer to.
    pub side: usize,
    /// What made the hints (for the record: the grounder and its painting rule).
    #[serde(default)]
    pub source: String,
}

/// One sample's recorded hint.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HintEntry {
    /// The sample id.
    pub id: String,
    /// The grounder's most probable cell.
    pub top: u32,
    /// The painted cells, row-major indices.
    pub cells: Vec<u32>,
}

/// A hint table in memory: for each sample id, its painted cells and top cell.
#[derive(Debug, Clone, PartialEq)]
pub struct HintTable {
    header: HintHeader,
    entries: HashMap<String, (u32, Vec<u32>)>,
}

impl HintTable {
    /// An empty table of a `side × side` grid.
    pub fn new(side: usize, source: impl Into<String>) -> Result<Self> {
        if side == 0 || side > MAX_SIDE {
            return Err(crate::error::DataError::Config(format!(
                "a hint table's side must be 1 to {MAX_SIDE}, not {side}"
            )));
        }
        Ok(Self {
            header: HintHeader {
                format: FORMAT.into(),
                version: VERSION,
                side,
                source: source.into(),
            },
            entries: HashMap::new(),
        })
    }

    /// The header.
    pub fn header(&self) -> &HintHeader {
        &self.header
    }

    /// Cells per side.
    pub fn side(&self) -> usize {
        self.header.side
    }

    /// Samples recorded.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether no sample is recorded.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Record `id`'s hint: its top cell and the painted cells as `side²` flags. Refuses a second
    /// entry for the same id, flags of the wrong length and a top cell outside the grid.
    pub fn insert(&mut self, id: &str, top: usize, painted: &[bool]) -> Result<()> {
        let n = self.side() * self.side();
        if painted.len() != n || top >= n {
            return Err(crate::error::DataError::Config(format!(
                "{id}: a hint of a {0}×{0} grid needs {n} flags and a top cell below {n}, not {1} and {top}",
                self.side(),
                painted.len()
            )));
        }
        if self.entries.len() >= MAX_ENTRIES {
            return Err(crate::error::DataError::Config(format!(
                "a hint table holds at most {MAX_ENTRIES} samples"
            )));
        }
        if self.entries.contains_key(id) {
            return Err(crate::error::DataError::Config(format!(
                "{id}: recorded twice in one hint table"
            )));
        }
        let cells = (0..n).filter(|&k| painted[k]).map(|k| k as u32).collect();
        self.entries.insert(id.to_string(), (top as u32, cells));
        Ok(())
    }

    /// `id`'s top cell and painted cells as `side²` flags, if recorded.
    pub fn get(&self, id: &str) -> Option<(usize, Vec<bool>)> {
        let (top, cells) = self.entries.get(id)?;
        let mut flags = vec![false; self.side() * self.side()];
        for &k in cells {
            flags[k as usize] = true;
        }
        Some((*top as usize, flags))
    }

    /// The table as its file's text, entries sorted by id (so that equal tables write equal
    /// files).
    pub fn to_jsonl(&self) -> String {
        let mut ids: Vec<&String> = self.entries.keys().collect();
        ids.sort();
        let mut out = serde_json::to_string(&self.header).expect("a header serialises");
        out.push('\n');
        for id in ids {
            let (top, cells) = &self.entries[id];
            let e = HintEntry {
                id: id.clone(),
                top: *top,
                cells: cells.clone(),
            };
            out.push_str(&serde_json::to_string(&e).expect("an entry serialises"));
            out.push('\n');
        }
        out
    }

    /// Write the table to `path` atomically (a temporary name, then a rename).
    pub fn write(&self, path: &Path) -> Result<()> {
        crate::dataset::atomic_write(path, self.to_jsonl().as_bytes())
    }

    /// Read a table written by [`Self::write`]; every error names `path` (and the line).
    pub fn read(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
        let len = file.metadata().map_err(|e| io_err(path, e))?.len();
        if len > MAX_FILE_BYTES {
            return Err(format_err(
                path,
                format!("{len} bytes: a hint table is at most {MAX_FILE_BYTES} bytes"),
            ));
        }
        let mut reader = BufReader::new(file.take(MAX_FILE_BYTES));
        let mut line = String::new();
        let mut next = |line: &mut String| -> Result<bool> {
            line.clear();
            let n = (&mut reader)
                .take(MAX_LINE_BYTES as u64 + 1)
                .read_line(line)
                .map_err(|e| io_err(path, e))?;
            if n > MAX_LINE_BYTES {
                return Err(format_err(
                    path,
                    format!("a line longer than {MAX_LINE_BYTES} bytes"),
                ));
            }
            Ok(n > 0)
        };
        if !next(&mut line)? {
            return Err(format_err(path, "empty: no hint table header"));
        }
        let header: HintHeader = serde_json::from_str(line.trim())
            .map_err(|e| format_err(path, format!("line 1 (the header): {e}")))?;
        if header.format != FORMAT || header.version != VERSION {
            return Err(format_err(
                path,
                format!(
                    "line 1: format {:?} version {}, expected {FORMAT:?} version {VERSION}",
                    header.format, header.version
                ),
            ));
        }
        let mut table = Self::new(header.side, header.source.clone())
            .map_err(|e| format_err(path, format!("line 1: {e}")))?;
        let n = (header.side * header.side) as u32;
        let mut number = 1usize;
        while next(&mut line)? {
            number += 1;
            if line.trim().is_empty() {
                continue;
            }
            let e: HintEntry = serde_json::from_str(line.trim())
                .map_err(|err| format_err(path, format!("line {number}: {err}")))?;
            if e.top >= n || e.cells.iter().any(|&k| k >= n) {
                return Err(format_err(
                    path,
                    format!(
                        "line {number}: {}: a cell outside the {side}×{side} grid",
                        e.id,
                        side = header.side
                    ),
                ));
            }
            let mut flags = vec![false; n as usize];
            for &k in &e.cells {
                flags[k as usize] = true;
            }
            table
                .insert(&e.id, e.top as usize, &flags)
                .map_err(|err| format_err(path, format!("line {number}: {err}")))?;
        }
        Ok(table)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flags(n: usize, on: &[usize]) -> Vec<bool> {
        (0..n).map(|k| on.contains(&k)).collect()
    }

    fn temp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("cofl-hint-table-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn a_table_survives_its_file_and_returns_what_was_recorded() {
        let mut t = HintTable::new(4, "test grounder").unwrap();
        t.insert("b/1", 5, &flags(16, &[5, 6, 9])).unwrap();
        t.insert("a/0", 0, &flags(16, &[])).unwrap();
        let p = temp("roundtrip.jsonl");
        t.write(&p).unwrap();
        let back = HintTable::read(&p).unwrap();
        assert_eq!(back, t);
        assert_eq!(back.get("b/1"), Some((5, flags(16, &[5, 6, 9]))));
        assert_eq!(back.get("a/0"), Some((0, vec![false; 16])));
        assert_eq!(back.get("c/2"), None);
        // Entries are sorted by id: the same table always writes the same file.
        let text = std::fs::read_to_string(&p).unwrap();
        let ids: Vec<&str> = text.lines().skip(1).map(|l| &l[7..10]).collect();
        assert_eq!(ids, ["a/0", "b/1"]);
    }

    #[test]
    fn bad_tables_are_refused_naming_the_file_and_line() {
        let header = r#"{"format":"cofl-hints","version":1,"side":4,"source":""}"#;
        let cases = [
            ("", "no hint table header"),
            (
                r#"{"format":"other","version":1,"side":4}"#,
                "line 1: format",
            ),
            (r#"{"format":"cofl-hints","version":1,"side":0}"#, "line 1"),
            (
                r#"{"format":"cofl-hints","version":1,"side":999}"#,
                "line 1",
            ),
            (
                r#"{"format":"cofl-hints","version":1,"side":4,"extra":1}"#,
                "unknown field",
            ),
            (
                &format!("{header}\n{{\"id\":\"a\",\"top\":1,\"cells\":[16]}}"),
                "line 2: a: a cell outside",
            ),
            (
                &format!("{header}\n{{\"id\":\"a\",\"top\":16,\"cells\":[]}}"),
                "line 2: a: a cell outside",
            ),
            (
                &format!(
                    "{header}\n{{\"id\":\"a\",\"top\":1,\"cells\":[1]}}\n{{\"id\":\"a\",\"top\":2,\"cells\":[2]}}"
                ),
                "line 3: a: recorded twice",
            ),
            (
                &format!("{header}\n{{\"id\":\"a\",\"top\":1,\"cells\":[1],\"p\":0.5}}"),
                "line 2: unknown field",
            ),
        ];
        for (i, (text, want)) in cases.iter().enumerate() {
            let p = temp(&format!("bad{i}.jsonl"));
            std::fs::write(&p, text).unwrap();
            let err = HintTable::read(&p).unwrap_err().to_string();
            assert!(err.starts_with(&p.display().to_string()), "{err}");
            assert!(err.contains(want), "case {i}: {err}");
            assert!(!err.contains('\n'), "{err}");
        }
        let missing = temp("missing.jsonl");
        assert!(HintTable::read(&missing).is_err());
    }

    #[test]
    fn inserting_checks_the_grid() {
        let mut t = HintTable::new(3, "").unwrap();
        assert!(t.insert("a", 9, &flags(9, &[1])).is_err());
        assert!(t.insert("a", 0, &flags(8, &[1])).is_err());
        t.insert("a", 1, &flags(9, &[1])).unwrap();
        assert!(t.insert("a", 1, &flags(9, &[1])).is_err());
        assert_eq!(t.len(), 1);
        assert!(HintTable::new(0, "").is_err());
        assert!(HintTable::new(MAX_SIDE + 1, "").is_err());
    }
}
