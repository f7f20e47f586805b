//! `plot.png` of a study: one line chart per [`Panel`] (a metric against the rows' x, one line
//! per series), two charts a row.

use anyhow::Result;
use image::RgbImage;

use super::{Panel, StudyTable};
use crate::plot::{Chart, Series, draw};

/// Line colours, cycled through the series.
const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

/// The series names of `t`'s rows, in first-appearance order.
fn series_names(t: &StudyTable) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for r in &t.rows {
        if !names.contains(&r.series) {
            names.push(r.series.clone());
        }
    }
    names
}

/// A row without a position on the x axis (a reference such as another rule) is drawn as a flat
/// line across the range of the others.
fn panel_chart(name: &str, t: &StudyTable, p: &Panel) -> Chart {
    let xs = t.rows.iter().map(|r| r.x).filter(|x| x.is_finite());
    let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    let points_of = |s: &str| -> Vec<(f64, f64)> {
        t.rows
            .iter()
            .filter(|r| r.series == s)
            .filter_map(|r| Some((r.x, r.values.get(p.key).copied().flatten()?)))
            .flat_map(|(x, v)| match x.is_finite() {
                true => vec![(x, v)],
                false if lo.is_finite() => vec![(lo, v), (hi, v)],
                false => vec![(0.0, v)],
            })
            .collect()
    };
    let series = series_names(t)
        .into_iter()
        .enumerate()
        .map(|(i, s)| Series {
            points: points_of(&s),
            name: s,
            color: PALETTE[i % PALETTE.len()],
            width: 2,
            markers: true,
        })
        .filter(|s| !s.points.is_empty())
        .collect();
    Chart {
        title: format!("{name}: {}", p.title),
        x_label: t.x_label.clone(),
        y_label: p.title.into(),
        log_y: false,
        size: (480, 360),
        series,
    }
}

/// The panels of `t`, two a row, on a white background.
pub(super) fn draw_study(name: &str, t: &StudyTable) -> Result<RgbImage> {
    let charts: Vec<RgbImage> = t
        .panels
        .iter()
        .map(|p| draw(&panel_chart(name, t, p)))
        .collect::<Result<_>>()?;
    let rows: Vec<Vec<RgbImage>> = charts.chunks(2).map(<[RgbImage]>::to_vec).collect();
    Ok(crate::eval_job::compose(&rows, 4))
}
