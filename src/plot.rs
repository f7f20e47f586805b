//! Line charts for the reports (`curves.png` of a training run, `bench.png` of `cofl bench`),
//! drawn with plotters: axes with ticks and labels, a title, a legend, optionally a logarithmic
//! y axis. Text is set in DejaVu Sans, embedded in the binary, so a chart looks the same on every
//! machine and needs no system fonts.

use std::sync::OnceLock;

use anyhow::{Result, anyhow};
use plotters::prelude::*;

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text (empty: not in the legend).
    pub name: String,
    /// Line colour.
    pub color: [u8; 3],
    /// Line width in pixels.
    pub width: u32,
    /// Draw a dot at every point.
    pub markers: bool,
    /// The points, in data coordinates (non-finite points, and with a log axis non-positive
    /// values, are skipped).
    pub points: Vec<(f64, f64)>,
}

/// A chart: its text, axes and lines.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Title above the plot.
    pub title: String,
    /// Label of the x axis.
    pub x_label: String,
    /// Label of the y axis.
    pub y_label: String,
    /// Logarithmic y axis (when the data span at least a decade; linear otherwise, as a log axis
    /// over less would have no tick). The y label then says "(log scale)".
    pub log_y: bool,
    /// Image size in pixels (width, height).
    pub size: (u32, u32),
    /// The lines, drawn in order.
    pub series: Vec<Series>,
}

const FONT: &str = "sans-serif";

fn register_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(anyhow!("the embedded DejaVu Sans font did not load"))
    }
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// The data range of `values`, widened so that a constant series still spans an interval;
/// `(0, 1)` when there is nothing.
fn span(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && (!log || *v > 0.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return if log { (0.1, 1.0) } else { (0.0, 1.0) };
    }
    if log {
        let (lo, hi) = (lo.ln(), hi.ln().max(lo.ln() + 1e-3));
        let pad = 0.05 * (hi - lo);
        ((lo - pad).exp(), (hi + pad).exp())
    } else {
        let pad = if hi > lo { 0.05 * (hi - lo) } else { 0.5 };
        (lo - pad, hi + pad)
    }
}

/// Draws `chart` into an RGB image.
pub fn draw(chart: &Chart) -> Result<image::RgbImage> {
    register_font()?;
    let (w, h) = chart.size;
    if !(200..=4096).contains(&w) || !(150..=4096).contains(&h) {
        return Err(anyhow!("chart size {w}×{h} outside 200×150 … 4096×4096"));
    }
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    let keep = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite() && (!chart.log_y || p.1 > 0.0);
    let pts = || {
        chart
            .series
            .iter()
            .flat_map(|s| s.points.iter().filter(keep))
    };
    let (x0, x1) = span(pts().map(|p| p.0), false);
    // A logarithmic axis over less than a decade would have no tick at all: linear then.
    let (mut y0, mut y1) = span(pts().map(|p| p.1), chart.log_y);
    let log_y = chart.log_y && y1 / y0 >= 10.0;
    if chart.log_y && !log_y {
        (y0, y1) = span(pts().map(|p| p.1).filter(|v| *v > 0.0), false);
    }
    let y_label = if log_y {
        format!("{} (log scale)", chart.y_label)
    } else {
        chart.y_label.clone()
    };
    // Whole numbers on a wide axis (steps, grid sizes), two decimals on a narrow one.
    let x_tick = |v: &f64| {
        if x1 - x0 >= 20.0 {
            format!("{v:.0}")
        } else {
            format!("{v:.2}")
        }
    };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let err = |e: &dyn std::fmt::Display| anyhow!("drawing the chart: {e}");
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut builder = ChartBuilder::on(&root);
        builder
            .caption(&chart.title, (FONT, 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(64);
        // The two axis kinds have different coordinate types; one macro keeps the drawing shared.
        macro_rules! finish {
            ($ctx:expr) => {{
                let mut ctx = $ctx;
                ctx.configure_mesh()
                    .x_label_formatter(&x_tick)
                    .x_desc(chart.x_label.as_str())
                    .y_desc(y_label.as_str())
                    .label_style((FONT, 13))
                    .axis_desc_style((FONT, 14))
                    .light_line_style(RGBColor(236, 236, 236))
                    .draw()
                    .map_err(|e| err(&e))?;
                for s in &chart.series {
                    let color = rgb(s.color);
                    let line: Vec<(f64, f64)> = s.points.iter().filter(keep).copied().collect();
                    let drawn = ctx
                        .draw_series(LineSeries::new(
                            line.iter().copied(),
                            color.stroke_width(s.width),
                        ))
                        .map_err(|e| err(&e))?;
                    if !s.name.is_empty() {
                        drawn.label(s.name.as_str()).legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(3))
                        });
                    }
                    if s.markers {
                        ctx.draw_series(
                            line.iter()
                                .map(|&p| Circle::new(p, s.width + 2, color.filled())),
                        )
                        .map_err(|e| err(&e))?;
                    }
                }
                if chart.series.iter().any(|s| !s.name.is_empty()) {
                    ctx.configure_series_labels()
                        .background_style(WHITE.mix(0.85))
                        .border_style(RGBColor(180, 180, 180))
                        .label_font((FONT, 13))
                        .position(SeriesLabelPosition::UpperRight)
                        .draw()
                        .map_err(|e| err(&e))?;
                }
            }};
        }
        if log_y {
            finish!(
                builder
                    .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                    .map_err(|e| err(&e))?
            );
        } else {
            finish!(
                builder
                    .build_cartesian_2d(x0..x1, y0..y1)
                    .map_err(|e| err(&e))?
            );
        }
        root.present().map_err(|e| err(&e))?;
    }
    image::RgbImage::from_raw(w, h, buf).ok_or_else(|| anyhow!("chart buffer of the wrong size"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chart(log_y: bool) -> Chart {
        Chart {
            title: "loss".into(),
            x_label: "step".into(),
            y_label: "loss".into(),
            log_y,
            size: (480, 320),
            series: vec![Series {
                name: "train".into(),
                color: [31, 119, 180],
                width: 2,
                markers: true,
                points: (1..50).map(|i| (i as f64, 1.0 / i as f64)).collect(),
            }],
        }
    }

    fn count(img: &image::RgbImage, c: [u8; 3]) -> usize {
        img.pixels().filter(|p| p.0 == c).count()
    }

    /// The line is drawn in its colour and the axes' text in dark pixels; an empty chart still
    /// has its axes.
    #[test]
    fn charts_have_lines_and_axis_text() {
        for log_y in [false, true] {
            let img = draw(&chart(log_y)).unwrap();
            assert_eq!(img.dimensions(), (480, 320));
            assert!(count(&img, [31, 119, 180]) > 200, "the line");
            let dark = img.pixels().filter(|p| p.0.iter().all(|&v| v < 90)).count();
            assert!(dark > 300, "axes, ticks and labels: {dark}");
        }
        let mut empty = chart(true);
        empty.series.clear();
        let img = draw(&empty).unwrap();
        assert!(img.pixels().any(|p| p.0.iter().all(|&v| v < 90)));
        assert!(
            draw(&Chart {
                size: (10, 10),
                ..chart(false)
            })
            .is_err()
        );
    }

    #[test]
    fn spans_cover_the_data_and_survive_constants() {
        let (a, b) = span([2.0, 3.0, f64::NAN].into_iter(), false);
        assert!(a < 2.0 && b > 3.0);
        let (a, b) = span([5.0, 5.0].into_iter(), false);
        assert!(a < 5.0 && b > 5.0);
        let (a, b) = span([0.0, -1.0, 0.5, 2.0].into_iter(), true);
        assert!(a > 0.0 && a < 0.5 && b > 2.0);
        assert_eq!(span(std::iter::empty(), true), (0.1, 1.0));
    }
}
