//! Label roles: which semantic labels are free space, which are obstacles, which can be targets.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ndarray::{Array2, ArrayView2, Zip};
use serde::{Deserialize, Serialize};

use crate::error::{AnnotateError, Result};

/// Whether a label is traversable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Traversable floor.
    Free,
    /// Anything the robot cannot drive through.
    Obstacle,
}

/// One row of a label table.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelEntry {
    /// The pixel value of the semantic map.
    pub index: u32,
    /// Category name (several indices may share one).
    pub name: String,
    /// Free or obstacle.
    pub role: Role,
    /// Whether instructions may name this category as a target.
    pub targetable: bool,
    /// Display colour `#rrggbb`, when the table gives one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub color: Option<String>,
}

/// The label table `R` of the paper: index → name, role, targetability.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelMap {
    entries: Vec<LabelEntry>,
}

/// Pixel values above this are rejected by [`LabelMap`] (semantic maps are 8- or 16-bit).
pub const MAX_LABEL_INDEX: u32 = u16::MAX as u32;

const MPCAT40_TSV: &str = include_str!("../data/mpcat40.tsv");

impl LabelMap {
    /// A table from its entries. Errors on a duplicate index, an empty name or an index above
    /// [`MAX_LABEL_INDEX`].
    pub fn new(entries: Vec<LabelEntry>) -> Result<Self> {
        let mut seen = BTreeMap::new();
        for e in &entries {
            let bad = |reason: String| AnnotateError::LabelTable {
                path: PathBuf::from("<entries>"),
                reason,
            };
            if e.index > MAX_LABEL_INDEX {
                return Err(bad(format!("index {} exceeds {MAX_LABEL_INDEX}", e.index)));
            }
            if e.name.trim().is_empty() {
                return Err(bad(format!("index {} has an empty name", e.index)));
            }
            if seen.insert(e.index, ()).is_some() {
                return Err(bad(format!("index {} appears twice", e.index)));
            }
        }
        Ok(Self { entries })
    }

    /// The built-in Matterport3D mpcat40 table (see the crate README for the roles chosen).
    pub fn mpcat40() -> Self {
        Self::from_tsv_str(MPCAT40_TSV, Path::new("<built-in mpcat40>"))
            .expect("the built-in table is valid")
    }

    /// The text of the built-in mpcat40 table, in the TSV format [`LabelMap::from_tsv_str`] reads.
    pub fn mpcat40_tsv() -> &'static str {
        MPCAT40_TSV
    }

    /// Read a TSV label table from a file.
    pub fn from_tsv_path(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| AnnotateError::LabelTable {
            path: path.to_path_buf(),
            reason: format!("cannot read: {e}"),
        })?;
        Self::from_tsv_str(&text, path)
    }

    /// Parse a TSV label table: a header with at least `index`, `name`, `role` and optionally
    /// `targetable` and `color`, then one row per label. `path` only names the source in errors.
    pub fn from_tsv_str(text: &str, path: &Path) -> Result<Self> {
        let err = |line: usize, reason: String| AnnotateError::LabelTable {
            path: path.to_path_buf(),
            reason: if line > 0 {
                format!("line {line}: {reason}")
            } else {
                reason
            },
        };
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
            .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
        let (hline, header) = lines.next().ok_or_else(|| {
            err(
                0,
                "empty label table (expected a header with index, name, role)".into(),
            )
        })?;
        let cols: Vec<String> = header
            .split('\t')
            .map(|c| c.trim().to_ascii_lowercase())
            .collect();
        let find = |name: &str| cols.iter().position(|c| c == name);
        let (Some(ci), Some(cn), Some(cr)) = (find("index"), find("name"), find("role")) else {
            return Err(err(
                hline,
                format!(
                    "header must hold tab-separated columns index, name, role (found {:?})",
                    cols.join(" | ")
                ),
            ));
        };
        let ct = find("targetable");
        let cc = find("color");
        let mut entries: Vec<LabelEntry> = Vec::new();
        let mut where_index: BTreeMap<u32, usize> = BTreeMap::new();
        for (ln, line) in lines {
            let fields: Vec<&str> = line.split('\t').map(str::trim).collect();
            let get = |c: usize, what: &str| {
                fields
                    .get(c)
                    .copied()
                    .filter(|s| !s.is_empty())
                    .ok_or_else(|| err(ln, format!("missing {what}")))
            };
            let index_text = get(ci, "index")?;
            let index: u32 = index_text.parse().map_err(|_| {
                err(
                    ln,
                    format!("index {index_text:?} is not a non-negative integer"),
                )
            })?;
            if index > MAX_LABEL_INDEX {
                return Err(err(ln, format!("index {index} exceeds {MAX_LABEL_INDEX}")));
            }
            if let Some(first) = where_index.insert(index, ln) {
                return Err(err(
                    ln,
                    format!("index {index} already defined on line {first}"),
                ));
            }
            let name = get(cn, "name")?.to_string();
            let role = match get(cr, "role")?.to_ascii_lowercase().as_str() {
                "free" => Role::Free,
                "obstacle" => Role::Obstacle,
                other => {
                    return Err(err(
                        ln,
                        format!("role {other:?} is neither `free` nor `obstacle`"),
                    ));
                }
            };
            let targetable = match ct
                .and_then(|c| fields.get(c).copied())
                .filter(|s| !s.is_empty())
            {
                None => role == Role::Obstacle,
                Some(t) => match t.to_ascii_lowercase().as_str() {
                    "yes" | "true" | "1" => true,
                    "no" | "false" | "0" => false,
                    other => {
                        return Err(err(
                            ln,
                            format!("targetable {other:?} is neither yes nor no"),
                        ));
                    }
                },
            };
            let color = cc
                .and_then(|c| fields.get(c).copied())
                .filter(|s| !s.is_empty())
                .map(str::to_string);
            entries.push(LabelEntry {
                index,
                name,
                role,
                targetable,
                color,
            });
        }
        if entries.is_empty() {
            return Err(err(0, "the table has a header but no label rows".into()));
        }
        Ok(Self { entries })
    }

    /// Every entry, in table order.
    pub fn entries(&self) -> &[LabelEntry] {
        &self.entries
    }

    /// The entry of a pixel value.
    pub fn get(&self, index: u32) -> Option<&LabelEntry> {
        self.entries.iter().find(|e| e.index == index)
    }

    /// The indices whose name is `name` (case-insensitive, `_` and spaces equivalent).
    pub fn indices_named(&self, name: &str) -> Vec<u32> {
        let want = normalize_name(name);
        self.entries
            .iter()
            .filter(|e| normalize_name(&e.name) == want)
            .map(|e| e.index)
            .collect()
    }

    /// The distinct category names, in table order.
    pub fn names(&self) -> Vec<&str> {
        let mut out: Vec<&str> = Vec::new();
        for e in &self.entries {
            if !out.contains(&e.name.as_str()) {
                out.push(&e.name);
            }
        }
        out
    }

    /// A lookup table over pixel values `0..=max` (max = the largest index): `None` where the
    /// table has no entry, else the entry's position.
    pub(crate) fn lut(&self) -> Vec<Option<u16>> {
        let max = self.entries.iter().map(|e| e.index).max().unwrap_or(0) as usize;
        let mut lut = vec![None; max + 1];
        for (i, e) in self.entries.iter().enumerate() {
            lut[e.index as usize] = Some(i as u16);
        }
        lut
    }

    /// Check that every pixel value of `semantic` is in the table.
    pub fn check_map(&self, semantic: &ArrayView2<u16>) -> Result<()> {
        let lut = self.lut();
        let mut missing: BTreeMap<u16, usize> = BTreeMap::new();
        for &v in semantic {
            if lut.get(v as usize).copied().flatten().is_none() {
                *missing.entry(v).or_default() += 1;
            }
        }
        let Some((&value, &count)) = missing.iter().next() else {
            return Ok(());
        };
        let more = if missing.len() > 1 {
            format!(
                " (and {} more missing value(s): {})",
                missing.len() - 1,
                missing
                    .keys()
                    .skip(1)
                    .take(8)
                    .map(u16::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        } else {
            String::new()
        };
        Err(AnnotateError::UnknownLabel {
            value: u32::from(value),
            count,
            more,
        })
    }

    /// `M_free`: `true` where the pixel's label has role `free`. Checks the map first.
    pub fn free_mask(&self, semantic: &ArrayView2<u16>) -> Result<Array2<bool>> {
        self.check_map(semantic)?;
        let lut: Vec<bool> = self
            .lut()
            .iter()
            .map(|e| e.is_some_and(|i| self.entries[i as usize].role == Role::Free))
            .collect();
        let mut free = Array2::from_elem(semantic.dim(), false);
        Zip::from(&mut free)
            .and(semantic)
            .for_each(|f, &v| *f = lut[v as usize]);
        Ok(free)
    }
}

/// Lowercase, `_`/`-` → space, runs of spaces collapsed.
pub(crate) fn normalize_name(name: &str) -> String {
    name.to_ascii_lowercase()
        .replace(['_', '-'], " ")
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn mpcat40_roles() {
        let m = LabelMap::mpcat40();
        assert_eq!(m.entries().len(), 42);
        assert_eq!(m.get(2).unwrap().role, Role::Free);
        assert_eq!(m.get(1).unwrap().role, Role::Obstacle);
        assert!(!m.get(1).unwrap().targetable);
        assert!(m.get(10).unwrap().targetable);
        assert_eq!(m.indices_named("chest of drawers"), vec![13]);
        assert_eq!(m.get(22).unwrap().color.as_deref(), Some("#d6616b"));
    }

    #[test]
    fn parses_minimal_table_and_defaults_targetable() {
        let t = "index\tname\trole\n0\tfloor\tfree\n5\tbox\tobstacle\n7\tbox\tobstacle\n";
        let m = LabelMap::from_tsv_str(t, Path::new("x.tsv")).unwrap();
        assert!(!m.get(0).unwrap().targetable);
        assert!(m.get(5).unwrap().targetable);
        assert_eq!(m.indices_named("BOX"), vec![5, 7]);
        assert_eq!(m.names(), vec!["floor", "box"]);
    }

    #[test]
    fn table_errors_name_file_and_line() {
        let cases = [
            ("", "empty"),
            ("idx\tname\trole\n", "header"),
            ("index\tname\trole\n", "no label rows"),
            ("index\tname\trole\nx\ta\tfree\n", "line 2"),
            (
                "index\tname\trole\n1\ta\tfree\n1\tb\tfree\n",
                "already defined on line 2",
            ),
            ("index\tname\trole\n1\ta\twalkable\n", "neither"),
            (
                "index\tname\trole\ttargetable\n1\ta\tfree\tmaybe\n",
                "targetable",
            ),
            ("index\tname\trole\n70000\ta\tfree\n", "exceeds"),
        ];
        for (text, want) in cases {
            let e = LabelMap::from_tsv_str(text, Path::new("labels.tsv"))
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("labels.tsv"), "{e}");
            assert!(e.contains(want), "{e:?} should mention {want:?}");
        }
    }

    #[test]
    fn unknown_labels_are_reported_with_counts() {
        let m = LabelMap::mpcat40();
        let map = array![[2u16, 50, 50], [60, 2, 2]];
        let e = m.free_mask(&map.view()).unwrap_err().to_string();
        assert!(e.contains("label value 50 (2 pixels)"), "{e}");
        assert!(e.contains("60"), "{e}");
        let ok = array![[2u16, 1], [10, 4]];
        assert_eq!(
            m.free_mask(&ok.view()).unwrap(),
            array![[true, false], [false, true]]
        );
    }
}
