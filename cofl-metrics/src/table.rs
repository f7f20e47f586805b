//! Aggregation of per-episode metrics into the layout of the paper's Table I, rendered as
//! Markdown and JSON.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::episode::EpisodeMetrics;
use crate::error::{MetricsError, Result};

/// The metrics of one evaluated episode with the labels it is aggregated under.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Dataset name (one table block per dataset), e.g. `"Matterport3D"`.
    pub dataset: String,
    /// Evaluation section within the dataset, e.g. `"A"`.
    pub section: String,
    /// Method name (one table row per method), e.g. `"CoFL (Ours)"`.
    pub method: String,
    /// The episode's metrics.
    pub metrics: EpisodeMetrics,
    /// Inference latency of the episode in milliseconds, when measured.
    #[serde(default)]
    pub latency_ms: Option<f64>,
}

/// Mean, sample standard deviation and count of one metric over a group of episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Arithmetic mean.
    pub mean: f64,
    /// Sample standard deviation (denominator `n − 1`); `None` when `n < 2`.
    pub std: Option<f64>,
    /// Number of values.
    pub n: usize,
}

impl Stats {
    /// Statistics of `values`, or `None` when there are none.
    pub fn from_values(values: &[f64]) -> Option<Self> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = (n >= 2).then(|| {
            let ss: f64 = values.iter().map(|v| (v - mean) * (v - mean)).sum();
            (ss / (n - 1) as f64).sqrt()
        });
        Some(Self { mean, std, n })
    }
}

/// A section of a dataset block and its episode count.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SectionInfo {
    /// Section name.
    pub name: String,
    /// Episodes in the section: the largest per-method count (equal to every method's count
    /// when all methods ran every episode).
    pub episodes: usize,
}

/// Trajectory metrics of one method on one section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SectionStats {
    /// Section name.
    pub section: String,
    /// Episodes of this method in this section.
    pub n: usize,
    /// Final goal error; `None` when `n = 0`.
    pub fge: Option<Stats>,
    /// Collision rate (mean of the 0/1 indicator); `None` when `n = 0`.
    pub cr: Option<Stats>,
    /// Curvature (radians); `None` when `n = 0`.
    pub curv: Option<Stats>,
    /// Path length ratio over the episodes where it is defined; `None` when there are none.
    pub plr: Option<Stats>,
}

/// One row of a dataset block: a method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodRow {
    /// Method name.
    pub method: String,
    /// Head parameters in millions, when given.
    pub head_params_m: Option<f64>,
    /// Trajectory metrics per section, in the block's section order.
    pub sections: Vec<SectionStats>,
    /// Angular error (degrees) over all the method's episodes of the dataset that carry it.
    pub ae: Option<Stats>,
    /// Magnitude error over all the method's episodes of the dataset that carry it.
    pub me: Option<Stats>,
    /// Latency (ms) over all the method's episodes of the dataset that carry it.
    pub latency_ms: Option<Stats>,
}

/// One dataset: its sections and one row per method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetBlock {
    /// Dataset name.
    pub dataset: String,
    /// Sections in first-seen order.
    pub sections: Vec<SectionInfo>,
    /// Methods in first-seen order.
    pub methods: Vec<MethodRow>,
}

/// A results table in the layout of the paper's Table I.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// Dataset blocks in first-seen order.
    pub datasets: Vec<DatasetBlock>,
}

/// Position of `name` in `names`, appending it when new (first-seen order).
fn intern(names: &mut Vec<String>, name: &str) -> usize {
    match names.iter().position(|n| n == name) {
        Some(i) => i,
        None => {
            names.push(name.to_owned());
            names.len() - 1
        }
    }
}

struct Grouping<'a> {
    name: String,
    sections: Vec<String>,
    methods: Vec<String>,
    /// `(method, section)` → the episodes.
    cells: BTreeMap<(usize, usize), Vec<&'a EpisodeRecord>>,
}

impl Table {
    /// Aggregate `records`: per (dataset, method, section) the mean, sample std and count of FGE,
    /// CR, Curv and PLR (PLR over the episodes where it is defined); per (dataset, method) the same
    /// of AE, ME and latency over all its episodes that carry them. `head_params` maps method
    /// names to head parameter counts in millions (methods not in it get `--`).
    ///
    /// Datasets, sections within a dataset and methods within a dataset keep the order in which
    /// they first appear in `records`, so the output is a pure function of the input order.
    pub fn from_records(records: &[EpisodeRecord], head_params: &BTreeMap<String, f64>) -> Self {
        let mut names: Vec<String> = Vec::new();
        let mut groups: Vec<Grouping<'_>> = Vec::new();
        for r in records {
            let d = intern(&mut names, &r.dataset);
            if d == groups.len() {
                groups.push(Grouping {
                    name: r.dataset.clone(),
                    sections: Vec::new(),
                    methods: Vec::new(),
                    cells: BTreeMap::new(),
                });
            }
            let g = &mut groups[d];
            let s = intern(&mut g.sections, &r.section);
            let m = intern(&mut g.methods, &r.method);
            g.cells.entry((m, s)).or_default().push(r);
        }
        let datasets = groups
            .into_iter()
            .map(|g| {
                let empty: Vec<&EpisodeRecord> = Vec::new();
                let methods: Vec<MethodRow> = g
                    .methods
                    .iter()
                    .enumerate()
                    .map(|(mi, method)| {
                        let sections = g
                            .sections
                            .iter()
                            .enumerate()
                            .map(|(si, section)| {
                                let eps = g.cells.get(&(mi, si)).unwrap_or(&empty);
                                let col = |f: &dyn Fn(&EpisodeMetrics) -> Option<f64>| {
                                    let v: Vec<f64> =
                                        eps.iter().filter_map(|r| f(&r.metrics)).collect();
                                    Stats::from_values(&v)
                                };
                                SectionStats {
                                    section: section.clone(),
                                    n: eps.len(),
                                    fge: col(&|m| Some(m.fge)),
                                    cr: col(&|m| Some(f64::from(m.cr))),
                                    curv: col(&|m| Some(m.curv)),
                                    plr: col(&|m| m.plr),
                                }
                            })
                            .collect();
                        let all: Vec<&EpisodeRecord> = (0..g.sections.len())
                            .filter_map(|si| g.cells.get(&(mi, si)))
                            .flatten()
                            .copied()
                            .collect();
                        let col = |f: &dyn Fn(&EpisodeRecord) -> Option<f64>| {
                            let v: Vec<f64> = all.iter().filter_map(|r| f(r)).collect();
                            Stats::from_values(&v)
                        };
                        MethodRow {
                            method: method.clone(),
                            head_params_m: head_params.get(method).copied(),
                            sections,
                            ae: col(&|r| r.metrics.ae),
                            me: col(&|r| r.metrics.me),
                            latency_ms: col(&|r| r.latency_ms),
                        }
                    })
                    .collect();
                let sections = g
                    .sections
                    .iter()
                    .enumerate()
                    .map(|(si, name)| SectionInfo {
                        name: name.clone(),
                        episodes: methods.iter().map(|m| m.sections[si].n).max().unwrap_or(0),
                    })
                    .collect();
                DatasetBlock {
                    dataset: g.name,
                    sections,
                    methods,
                }
            })
            .collect();
        Self { datasets }
    }

    /// Render as Markdown in the layout of Table I: one block per dataset, each a bold header line
    /// naming the dataset and its sections with episode counts, then a table with one row per
    /// method and the columns `Method`, `Head params (M)`, `FGE↓ CR↓ Curv PLR` per section,
    /// `AE↓`, `ME↓`, `Lat. (ms)`. Cells hold means with two decimals (AE with `°`), `--` where a
    /// value does not apply. Blocks are separated by a blank line.
    pub fn to_markdown(&self) -> String {
        let mut out = String::new();
        for (bi, b) in self.datasets.iter().enumerate() {
            if bi > 0 {
                out.push('\n');
            }
            let counts: Vec<String> = b
                .sections
                .iter()
                .map(|s| {
                    let noun = if s.episodes == 1 {
                        "episode"
                    } else {
                        "episodes"
                    };
                    format!("{}: {} {noun}", escape(&s.name), s.episodes)
                })
                .collect();
            let _ = writeln!(out, "**{}** ({})", escape(&b.dataset), counts.join("; "));
            out.push('\n');
            let mut header = vec!["Method".to_owned(), "Head params (M)".to_owned()];
            for s in &b.sections {
                let n = escape(&s.name);
                for m in ["FGE↓", "CR↓", "Curv", "PLR"] {
                    header.push(format!("{n} {m}"));
                }
            }
            header.extend(["AE↓", "ME↓", "Lat. (ms)"].map(str::to_owned));
            let mut align = vec!["---"];
            align.extend(std::iter::repeat_n("---:", header.len() - 1));
            push_row(&mut out, &header);
            push_row(&mut out, &align);
            for m in &b.methods {
                let mut row = vec![escape(&m.method), num(m.head_params_m)];
                for s in &m.sections {
                    for st in [s.fge, s.cr, s.curv, s.plr] {
                        row.push(num(st.map(|s| s.mean)));
                    }
                }
                row.push(match m.ae {
                    Some(s) => format!("{:.2}°", s.mean),
                    None => "--".to_owned(),
                });
                row.push(num(m.me.map(|s| s.mean)));
                row.push(num(m.latency_ms.map(|s| s.mean)));
                push_row(&mut out, &row);
            }
        }
        out
    }

    /// Render as pretty-printed JSON (the serde form of [`Table`]: the same content as the
    /// Markdown, with standard deviations and counts).
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self).map_err(|e| MetricsError::Json(e.to_string()))
    }
}

fn num(v: Option<f64>) -> String {
    v.map_or_else(|| "--".to_owned(), |v| format!("{v:.2}"))
}

fn escape(s: &str) -> String {
    s.replace('|', "\\|")
}

fn push_row<S: AsRef<str>>(out: &mut String, cells: &[S]) {
    out.push('|');
    for c in cells {
        out.push(' ');
        out.push_str(c.as_ref());
        out.push_str(" |");
    }
    out.push('\n');
}
