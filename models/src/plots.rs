//! PNG line plots (plotters, bitmap backend) with stacked panels, for the paper's figures.
//!
//! The font (DejaVu Sans, `data/fonts`) is embedded, so plots render the same on any
//! machine without system fonts.
//!
//! A plot is rendered to a temporary file in the destination's folder and renamed onto the
//! destination once complete (as [`crate::io::write_atomic`] does for the logs): a failed
//! plot leaves no partial PNG, and an existing file stays as it was.

use std::path::Path;
use std::sync::Once;

use crate::io::Temporary;

use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

/// A plotting failure: what was being drawn and why.
#[derive(Debug, thiserror::Error)]
#[error("plot {path}: {message}")]
pub struct PlotError {
    /// The file being written.
    pub path: String,
    /// What went wrong.
    pub message: String,
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineKind {
    /// A solid line.
    Solid,
    /// A dashed line (e.g. ±3σ envelopes).
    Dashed,
}

/// One line: label, points `(x, y)`, colour index into the palette, kind.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// The points.
    pub points: Vec<(f64, f64)>,
    /// Palette index.
    pub color: usize,
    /// Solid or dashed.
    pub kind: LineKind,
}

impl Series {
    /// A solid series.
    pub fn solid(label: impl Into<String>, points: Vec<(f64, f64)>, color: usize) -> Self {
        Self {
            label: label.into(),
            points,
            color,
            kind: LineKind::Solid,
        }
    }

    /// A dashed series.
    pub fn dashed(label: impl Into<String>, points: Vec<(f64, f64)>, color: usize) -> Self {
        Self {
            label: label.into(),
            points,
            color,
            kind: LineKind::Dashed,
        }
    }
}

/// One panel of a figure: a y-axis label and its series.
#[derive(Debug, Clone)]
pub struct Panel {
    /// The y-axis label.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

static FONT: Once = Once::new();

fn ensure_font() {
    FONT.call_once(|| {
        // The embedded bytes are a valid TrueType font; a failure would only lose labels.
        let _ = register_font(
            "sans-serif",
            FontStyle::Normal,
            include_bytes!("../data/fonts/DejaVuSans.ttf"),
        );
    });
}

/// The range of `values` padded by 5 %, never empty. With many values the extreme 0.1 %
/// at either end are left out, so that a start-up transient (Table 3's 127 km σ before the
/// first GPS fix) does not flatten the rest of the plot; lines beyond are clipped.
fn padded_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let mut v: Vec<f64> = values.filter(|v| v.is_finite()).collect();
    if v.is_empty() {
        return (-1.0, 1.0);
    }
    v.sort_by(f64::total_cmp);
    let cut = if v.len() >= 1000 { v.len() / 1000 } else { 0 };
    let (lo, hi) = (v[cut], v[v.len() - 1 - cut]);
    let span = (hi - lo).max(1e-12 * hi.abs().max(1.0));
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// Draws `panels` stacked vertically, sharing the x axis, into a PNG at `path`, replacing
/// it atomically: the image is rendered to a temporary file in the same folder (whose name
/// still ends in `path`'s extension, which picks the image format) and renamed onto `path`
/// when complete. On error the temporary is removed and `path` is untouched.
pub fn stacked_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
) -> Result<(), PlotError> {
    let io_err = |e: std::io::Error| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    // Created here so that the name is this writer's; the backend then overwrites it.
    let (temporary, file) = Temporary::create(path, true).map_err(io_err)?;
    drop(file);
    render(temporary.path(), title, x_label, panels).map_err(|message| PlotError {
        path: path.display().to_string(),
        message,
    })?;
    temporary.commit().map_err(io_err)
}

/// Renders the plot into `file`; every drawing area is dropped (and so flushed) on return.
fn render(file: &Path, title: &str, x_label: &str, panels: &[Panel]) -> Result<(), String> {
    ensure_font();
    let err = |e: &dyn std::fmt::Display| e.to_string();
    let height = 120 + 260 * panels.len().max(1) as u32;
    let root = BitMapBackend::new(file, (1000, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 24))
        .map_err(|e| err(&e))?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    let (x_lo, x_hi) = padded_range(
        panels
            .iter()
            .flat_map(|p| p.series.iter().flat_map(|s| s.points.iter().map(|q| q.0))),
    );
    for (panel, area) in panels.iter().zip(areas) {
        let (y_lo, y_hi) = padded_range(
            panel
                .series
                .iter()
                .flat_map(|s| s.points.iter().map(|q| q.1)),
        );
        let mut chart = ChartBuilder::on(&area)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| err(&e))?;
        for s in &panel.series {
            let color = PALETTE[s.color % PALETTE.len()];
            let style = ShapeStyle::from(&color).stroke_width(2);
            let pts = s
                .points
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite());
            let drawn = match s.kind {
                LineKind::Solid => chart.draw_series(LineSeries::new(pts, style)),
                LineKind::Dashed => chart.draw_series(DashedLineSeries::new(pts, 6, 4, style)),
            }
            .map_err(|e| err(&e))?;
            if !s.label.is_empty() {
                drawn
                    .label(s.label.as_str())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_files::{empty_dir, listing};

    fn sine_panels() -> [Panel; 2] {
        let sine: Vec<_> = (0..100)
            .map(|i| (i as f64 * 0.1, (i as f64 * 0.1).sin()))
            .collect();
        [
            Panel {
                y_label: "a".into(),
                series: vec![Series::solid("sin", sine.clone(), 0)],
            },
            Panel {
                y_label: "b".into(),
                series: vec![Series::dashed("sin", sine, 1)],
            },
        ]
    }

    #[test]
    fn writes_a_png_with_two_panels_and_no_temporary() {
        let dir = empty_dir("plot");
        let path = dir.join("t.png");
        // An old file at the destination is replaced.
        std::fs::write(&path, b"old").unwrap();
        stacked_plot(&path, "test", "t (s)", &sine_panels()).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        assert_eq!(listing(&dir), ["t.png"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_failed_plot_leaves_the_destination_and_no_temporary() {
        let dir = empty_dir("plot-fail");
        // The image renders, but cannot replace a directory: the rename fails.
        let path = dir.join("busy.png");
        std::fs::create_dir_all(&path).unwrap();
        std::fs::write(path.join("inside"), b"kept").unwrap();
        let err = stacked_plot(&path, "test", "t (s)", &sine_panels()).unwrap_err();
        assert!(err.path.ends_with("busy.png"), "{err}");
        assert_eq!(listing(&dir), ["busy.png"]);
        assert_eq!(std::fs::read(path.join("inside")).unwrap(), b"kept");
        // A folder that does not exist: an error, nothing written.
        let missing = dir.join("no-such-folder").join("p.png");
        assert!(stacked_plot(&missing, "test", "t (s)", &sine_panels()).is_err());
        assert_eq!(listing(&dir), ["busy.png"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
