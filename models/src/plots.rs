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

use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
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

/// The palette index of the neutral grey, for a reference run that is not one of the
/// compared ones (e.g. the unaided INS).
pub const NEUTRAL_COLOR: usize = 6;

/// The palette index of black, kept for the truth.
pub const TRUTH_COLOR: usize = 7;

/// The colours a [`Series::color`] indexes (modulo its length): six of Okabe & Ito's
/// colour-blind-safe set (its yellow is left out, too pale on white, and its black is kept
/// for the truth), then a neutral grey and black, so that seven runs get seven colours that
/// stay apart under the common colour-vision deficiencies.
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),   // blue
    RGBColor(213, 94, 0),    // vermillion
    RGBColor(0, 158, 115),   // bluish green
    RGBColor(230, 159, 0),   // orange
    RGBColor(204, 121, 167), // reddish purple
    RGBColor(86, 180, 233),  // sky blue
    RGBColor(110, 110, 110), // neutral grey
    RGBColor(0, 0, 0),       // black
];

/// The image width (px).
const WIDTH: u32 = 1000;
/// The height of the title strip (px).
const TITLE_HEIGHT: u32 = 44;
/// The height of one panel (px).
const PANEL_HEIGHT: u32 = 260;
/// The legend's font size (px), also used to measure its entries.
const LEGEND_FONT: f64 = 15.0;
/// The length of a legend entry's line sample (px).
const LEGEND_SAMPLE: u32 = 30;
/// The gap between a legend entry's sample and its text (px).
const LEGEND_SAMPLE_GAP: u32 = 8;
/// The space between legend columns (px).
const LEGEND_COLUMN_GAP: u32 = 24;
/// The height of a legend row (px).
const LEGEND_ROW: u32 = 24;
/// The padding inside the legend's frame (px).
const LEGEND_PADDING: u32 = 8;
/// The space between the legend's frame and the last panel, and the image's bottom (px).
const LEGEND_MARGIN: u32 = 10;
/// Dash and gap lengths of a dashed line (px).
const DASH: (u32, u32) = (7, 5);

/// A rectangle of pixels: its top-left corner and its size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// Left edge (px from the image's left).
    pub x: i32,
    /// Top edge (px from the image's top).
    pub y: i32,
    /// Width (px).
    pub w: u32,
    /// Height (px).
    pub h: u32,
}

impl Rect {
    /// Whether the two rectangles share at least one pixel.
    pub fn intersects(&self, other: &Rect) -> bool {
        let (r0, r1) = (self.x + self.w as i32, other.x + other.w as i32);
        let (b0, b1) = (self.y + self.h as i32, other.y + other.h as i32);
        self.x < r1 && other.x < r0 && self.y < b1 && other.y < b0
    }

    /// Whether `other` lies wholly inside this rectangle.
    pub fn contains(&self, other: &Rect) -> bool {
        other.x >= self.x
            && other.y >= self.y
            && other.x + other.w as i32 <= self.x + self.w as i32
            && other.y + other.h as i32 <= self.y + self.h as i32
    }
}

/// Where [`stacked_plot`] puts each part of a figure.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// The image size (px).
    pub size: (u32, u32),
    /// The title strip.
    pub title: Rect,
    /// Each panel (axes, tick labels and plotting area), top to bottom.
    pub panels: Vec<Rect>,
    /// The shared legend's frame, below the last panel; `None` without entries.
    pub legend: Option<Rect>,
    /// Each legend entry's cell inside the frame, row by row.
    pub entries: Vec<Rect>,
}

/// The layout of a figure of `panels` stacked panels and a legend whose entries (line
/// sample and text) are `entry_widths` px wide. The legend is a strip below the panels,
/// filled row by row in as many columns as fit the width, so that it never covers data
/// however many runs a figure holds; the image grows by the legend's rows.
pub fn layout(panels: usize, entry_widths: &[u32]) -> Layout {
    let panels = panels.max(1);
    let panel_rects: Vec<Rect> = (0..panels)
        .map(|i| Rect {
            x: 0,
            y: (TITLE_HEIGHT + i as u32 * PANEL_HEIGHT) as i32,
            w: WIDTH,
            h: PANEL_HEIGHT,
        })
        .collect();
    let below = TITLE_HEIGHT + panels as u32 * PANEL_HEIGHT;
    let title = Rect {
        x: 0,
        y: 0,
        w: WIDTH,
        h: TITLE_HEIGHT,
    };
    if entry_widths.is_empty() {
        return Layout {
            size: (WIDTH, below + LEGEND_MARGIN),
            title,
            panels: panel_rects,
            legend: None,
            entries: Vec::new(),
        };
    }
    let inner = WIDTH - 2 * (LEGEND_MARGIN + LEGEND_PADDING);
    // An entry wider than the image is clipped to it rather than widening the image.
    let widths: Vec<u32> = entry_widths.iter().map(|&w| w.min(inner)).collect();
    // Each column as wide as its widest entry; the fewest rows whose columns fit, and
    // then as few columns as those rows need, so that the rows come out balanced (4 + 3
    // rather than 5 + 2).
    let columns_of = |n: usize| -> Vec<u32> {
        (0..n)
            .map(|c| widths.iter().skip(c).step_by(n).copied().max().unwrap_or(0))
            .collect()
    };
    let span = |cols: &[u32]| {
        cols.iter().sum::<u32>() + (cols.len() as u32).saturating_sub(1) * LEGEND_COLUMN_GAP
    };
    let columns = (1..=widths.len())
        .map(|rows| columns_of(widths.len().div_ceil(rows)))
        .find(|cols| span(cols) <= inner)
        .unwrap_or_else(|| columns_of(1));
    let n = columns.len();
    let rows = widths.len().div_ceil(n) as u32;
    let frame_w = span(&columns) + 2 * LEGEND_PADDING;
    let frame = Rect {
        x: ((WIDTH - frame_w) / 2) as i32,
        y: (below + LEGEND_MARGIN) as i32,
        w: frame_w,
        h: rows * LEGEND_ROW + 2 * LEGEND_PADDING,
    };
    let left: Vec<u32> = columns
        .iter()
        .scan(LEGEND_PADDING, |x, w| {
            let at = *x;
            *x += w + LEGEND_COLUMN_GAP;
            Some(at)
        })
        .collect();
    let entries = (0..widths.len())
        .map(|i| Rect {
            x: frame.x + left[i % n] as i32,
            y: frame.y + (LEGEND_PADDING + (i / n) as u32 * LEGEND_ROW) as i32,
            w: columns[i % n],
            h: LEGEND_ROW,
        })
        .collect();
    Layout {
        size: (WIDTH, frame.y as u32 + frame.h + LEGEND_MARGIN),
        title,
        panels: panel_rects,
        legend: Some(frame),
        entries,
    }
}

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

/// One legend entry: its text, colour and line sample.
#[derive(Debug, Clone, PartialEq)]
struct Entry {
    label: String,
    color: usize,
    kind: LineKind,
}

/// The legend of `panels`: each labelled series once, in the order of first appearance,
/// however many panels repeat it (a run is one entry for the whole figure); then `note`,
/// shown with a dashed sample in the colour of the unlabelled dashed series if they share
/// one, else in grey.
fn legend_entries(panels: &[Panel], note: Option<&str>) -> Vec<Entry> {
    let mut entries: Vec<Entry> = Vec::new();
    for s in panels.iter().flat_map(|p| &p.series) {
        let entry = Entry {
            label: s.label.clone(),
            color: s.color % PALETTE.len(),
            kind: s.kind,
        };
        if !s.label.is_empty() && !entries.contains(&entry) {
            entries.push(entry);
        }
    }
    if let Some(note) = note.filter(|n| !n.is_empty()) {
        let mut dashed = panels
            .iter()
            .flat_map(|p| &p.series)
            .filter(|s| s.kind == LineKind::Dashed && s.label.is_empty())
            .map(|s| s.color % PALETTE.len());
        let first = dashed.next();
        let color = match first {
            Some(c) if dashed.all(|d| d == c) => c,
            _ => NEUTRAL_COLOR,
        };
        entries.push(Entry {
            label: note.to_string(),
            color,
            kind: LineKind::Dashed,
        });
    }
    entries
}

/// The width of `entry` in the legend: its line sample, the gap and its text.
fn entry_width(entry: &Entry) -> u32 {
    ensure_font();
    let font = ("sans-serif", LEGEND_FONT).into_font();
    // Without the font's metrics, a generous 0.65 em per character.
    let text = font.box_size(&entry.label).map_or_else(
        |_| (entry.label.chars().count() as f64 * 0.65 * LEGEND_FONT) as u32,
        |(w, _)| w,
    );
    LEGEND_SAMPLE + LEGEND_SAMPLE_GAP + text
}

/// Draws `panels` stacked vertically, sharing the x axis, into a PNG at `path`, replacing
/// it atomically: the image is rendered to a temporary file in the same folder (whose name
/// still ends in `path`'s extension, which picks the image format) and renamed onto `path`
/// when complete. On error the temporary is removed and `path` is untouched.
///
/// The labelled series form one legend below the panels ([`layout`]); a series with an
/// empty label (e.g. a ±3σ bound drawn in its run's colour) has no entry.
pub fn stacked_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
) -> Result<(), PlotError> {
    stacked_plot_with_note(path, title, x_label, panels, None)
}

/// [`stacked_plot`] with `note` as a last legend entry, next to a dashed grey sample: one
/// line that says what the unlabelled dashed series are (e.g. "dashed: ±3σ, in the run's
/// colour"), instead of an entry for each.
pub fn stacked_plot_with_note(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    note: Option<&str>,
) -> Result<(), PlotError> {
    let io_err = |e: std::io::Error| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    // Created here so that the name is this writer's; the backend then overwrites it.
    let (temporary, file) = Temporary::create(path, true).map_err(io_err)?;
    drop(file);
    render(temporary.path(), title, x_label, panels, note).map_err(|message| PlotError {
        path: path.display().to_string(),
        message,
    })?;
    temporary.commit().map_err(io_err)
}

/// Renders the plot into `file`; every drawing area is dropped (and so flushed) on return.
fn render(
    file: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    note: Option<&str>,
) -> Result<(), String> {
    ensure_font();
    let err = |e: &dyn std::fmt::Display| e.to_string();
    let entries = legend_entries(panels, note);
    let widths: Vec<u32> = entries.iter().map(entry_width).collect();
    let lay = layout(panels.len(), &widths);
    let root = BitMapBackend::new(file, lay.size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let area = |r: &Rect| root.clone().shrink((r.x, r.y), (r.w, r.h));
    let centred = Pos::new(HPos::Center, VPos::Center);
    area(&lay.title)
        .draw_text(
            title,
            &TextStyle::from(("sans-serif", 24)).pos(centred),
            ((lay.title.w / 2) as i32, (lay.title.h / 2) as i32),
        )
        .map_err(|e| err(&e))?;
    let (x_lo, x_hi) = padded_range(
        panels
            .iter()
            .flat_map(|p| p.series.iter().flat_map(|s| s.points.iter().map(|q| q.0))),
    );
    let last = panels.len().saturating_sub(1);
    for (i, (panel, rect)) in panels.iter().zip(&lay.panels).enumerate() {
        let (y_lo, y_hi) = padded_range(
            panel
                .series
                .iter()
                .flat_map(|s| s.points.iter().map(|q| q.1)),
        );
        let mut chart = ChartBuilder::on(&area(rect))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
            .map_err(|e| err(&e))?;
        let (x_digits, y_digits) = (tick_decimals(x_hi - x_lo), tick_decimals(y_hi - y_lo));
        let x_tick = move |v: &f64| tick_label(*v, x_digits);
        let y_tick = move |v: &f64| tick_label(*v, y_digits);
        // The panels share the x axis: its name once, under the last.
        chart
            .configure_mesh()
            .x_label_formatter(&x_tick)
            .y_label_formatter(&y_tick)
            .x_desc(if i == last { x_label } else { "" })
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 14))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(200, 200, 200))
            .draw()
            .map_err(|e| err(&e))?;
        // Dashed bounds first, so that the runs' lines stay on top of every envelope.
        let dashed_first = panel
            .series
            .iter()
            .filter(|s| s.kind == LineKind::Dashed)
            .chain(panel.series.iter().filter(|s| s.kind == LineKind::Solid));
        for s in dashed_first {
            let pts = s
                .points
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite());
            let drawn = match s.kind {
                LineKind::Solid => chart.draw_series(LineSeries::new(pts, solid_style(s.color))),
                LineKind::Dashed => chart.draw_series(DashedLineSeries::new(
                    pts,
                    DASH.0,
                    DASH.1,
                    dashed_style(s.color),
                )),
            };
            drawn.map_err(|e| err(&e))?;
        }
    }
    if let Some(frame) = lay.legend {
        draw_legend(&area(&frame), frame, &entries, &lay.entries).map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// The decimals a tick label needs on an axis spanning `span`: enough for a tenth of it,
/// the finest step the mesh's ten-odd ticks take, so that neighbouring ticks never print
/// alike (as 1e-5 and 2e-5 would at one decimal).
fn tick_decimals(span: f64) -> usize {
    let digits = -(span.abs() / 10.0).log10().floor();
    if digits.is_finite() {
        digits.clamp(0.0, 12.0) as usize
    } else {
        1
    }
}

/// `v` with `decimals` decimals, without the sign of a value that rounds to zero.
fn tick_label(v: f64, decimals: usize) -> String {
    let text = format!("{v:.decimals$}");
    match text.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => text,
    }
}

/// The stroke of a solid series.
fn solid_style(color: usize) -> ShapeStyle {
    ShapeStyle::from(&PALETTE[color % PALETTE.len()]).stroke_width(2)
}

/// The stroke of a dashed series: thinner than a run's line, so that many envelopes do
/// not hide the lines they bound.
fn dashed_style(color: usize) -> ShapeStyle {
    ShapeStyle::from(&PALETTE[color % PALETTE.len()]).stroke_width(1)
}

/// Draws the legend's frame and `entries` into `legend` (the area of `frame`), each in its
/// cell of `cells` (image coordinates).
fn draw_legend<DB: DrawingBackend>(
    legend: &DrawingArea<DB, plotters::coord::Shift>,
    frame: Rect,
    entries: &[Entry],
    cells: &[Rect],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    legend.draw(&Rectangle::new(
        [(0, 0), (frame.w as i32 - 1, frame.h as i32 - 1)],
        ShapeStyle::from(&RGBColor(160, 160, 160)).stroke_width(1),
    ))?;
    let text = TextStyle::from(("sans-serif", LEGEND_FONT)).pos(Pos::new(HPos::Left, VPos::Center));
    for (entry, cell) in entries.iter().zip(cells) {
        let (x, y) = (cell.x - frame.x, cell.y - frame.y + cell.h as i32 / 2);
        let sample = [(x, y), (x + LEGEND_SAMPLE as i32, y)];
        match entry.kind {
            LineKind::Solid => legend.draw(&PathElement::new(sample, solid_style(entry.color)))?,
            // Thicker than in the plot, so that the dashes read as such at legend size.
            LineKind::Dashed => legend.draw(&DashedPathElement::new(
                sample,
                DASH.0,
                DASH.1,
                dashed_style(entry.color).stroke_width(2),
            ))?,
        }
        legend.draw_text(
            &entry.label,
            &text,
            (x + (LEGEND_SAMPLE + LEGEND_SAMPLE_GAP) as i32, y),
        )?;
    }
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

    /// The width and height in a PNG's header.
    fn png_size(bytes: &[u8]) -> (u32, u32) {
        let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
        (be(16), be(20))
    }

    /// Three panels of `runs` labelled runs, each with an unlabelled dashed envelope in
    /// its colour, as the engines' figures draw them.
    fn runs_panels(runs: usize) -> Vec<Panel> {
        (0..3)
            .map(|k| Panel {
                y_label: format!("axis {k}"),
                series: (0..runs)
                    .flat_map(|j| {
                        let f = |i: usize| (j + 1) as f64 * (i as f64 * 0.05 + k as f64).sin();
                        let line: Vec<_> = (0..200).map(|i| (i as f64 * 0.1, f(i))).collect();
                        let bound: Vec<_> = (0..200)
                            .map(|i| (i as f64 * 0.1, 1.5 * (j + 1) as f64))
                            .collect();
                        [
                            Series::solid(format!("ENGINE {j} + GPS + RTS"), line, j),
                            Series::dashed("", bound, j),
                        ]
                    })
                    .collect(),
            })
            .collect()
    }

    #[test]
    fn a_figure_of_seven_runs_renders_with_one_entry_per_run_below_the_panels() {
        let dir = empty_dir("plot-seven");
        let path = dir.join("seven.png");
        let panels = runs_panels(7);
        let note = "dashed: ±3σ, in the run's colour";
        stacked_plot_with_note(&path, "seven runs", "t (s)", &panels, Some(note)).unwrap();
        let entries = legend_entries(&panels, Some(note));
        // One entry per run, however many panels and envelopes repeat it, then the note,
        // grey as the envelopes have several colours.
        assert_eq!(entries.len(), 8);
        assert_eq!(entries[7].label, note);
        assert_eq!(entries[7].color, NEUTRAL_COLOR);
        let colors: Vec<usize> = entries[..7].iter().map(|e| e.color).collect();
        assert_eq!(colors, [0, 1, 2, 3, 4, 5, 6]);
        // Seven runs, seven different colours, none of them the truth's black.
        let mut rgb: Vec<_> = colors.iter().map(|&c| PALETTE[c]).collect();
        rgb.dedup();
        assert_eq!(rgb.len(), 7);
        assert!(!rgb.contains(&PALETTE[TRUTH_COLOR]));
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let widths: Vec<u32> = entries.iter().map(entry_width).collect();
        assert_eq!(png_size(&bytes), layout(3, &widths).size);
        assert_eq!(listing(&dir), ["seven.png"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_legend_never_intersects_a_panel_and_fits_the_image() {
        for panels in 1..=4 {
            for n in 0..=20 {
                for widest in [60, 180, 400, 5000] {
                    let widths: Vec<u32> = (0..n as u32).map(|i| 60 + (i * 37) % widest).collect();
                    let lay = layout(panels, &widths);
                    assert_eq!(lay.panels.len(), panels);
                    let image = Rect {
                        x: 0,
                        y: 0,
                        w: lay.size.0,
                        h: lay.size.1,
                    };
                    for p in &lay.panels {
                        assert!(image.contains(p));
                        assert!(!p.intersects(&lay.title));
                    }
                    let Some(frame) = lay.legend else {
                        assert_eq!(n, 0);
                        continue;
                    };
                    assert!(image.contains(&frame), "{frame:?} outside {image:?}");
                    for p in lay.panels.iter().chain([&lay.title]) {
                        assert!(!frame.intersects(p), "legend {frame:?} over {p:?}");
                    }
                    assert_eq!(lay.entries.len(), n);
                    for (i, a) in lay.entries.iter().enumerate() {
                        assert!(frame.contains(a), "entry {a:?} outside {frame:?}");
                        assert!(lay.entries[i + 1..].iter().all(|b| !a.intersects(b)));
                    }
                }
            }
        }
    }

    #[test]
    fn seven_run_labels_and_a_note_fit_in_two_rows() {
        let entry = |label: &str| Entry {
            label: label.into(),
            color: 0,
            kind: LineKind::Solid,
        };
        let widths: Vec<u32> = ["EKF + GPS + RTS", "UKF + GPS + URTS", "INS only"]
            .into_iter()
            .cycle()
            .take(7)
            .chain(["dashed: ±3σ, in the run's colour"])
            .map(|l| entry_width(&entry(l)))
            .collect();
        let lay = layout(3, &widths);
        let rows: std::collections::BTreeSet<i32> = lay.entries.iter().map(|e| e.y).collect();
        assert_eq!(rows.len(), 2, "{rows:?}");
        // Balanced: four entries a row, not five and three.
        let first_row = lay.entries.iter().filter(|e| e.y == lay.entries[0].y);
        assert_eq!(first_row.count(), 4);
    }

    #[test]
    fn the_note_takes_the_colour_of_envelopes_that_share_one() {
        let panels = runs_panels(1);
        let entries = legend_entries(&panels, Some("dashed: ±3σ"));
        assert_eq!(entries.len(), 2);
        assert_eq!((entries[1].color, entries[1].kind), (0, LineKind::Dashed));
        assert_eq!(legend_entries(&panels, None).len(), 1);
    }

    #[test]
    fn tick_labels_tell_neighbouring_ticks_apart_and_drop_the_sign_of_zero() {
        // p of the RD-08 flight: ticks every 1e-5 rad/s.
        let d = tick_decimals(1.1e-4);
        assert_eq!(tick_label(-1e-5, d), "-0.00001");
        assert_eq!(tick_label(-2e-5, d), "-0.00002");
        assert_eq!(tick_label(-1e-17, d), "0.00000");
        assert_eq!(tick_label(-0.0, tick_decimals(50.0)), "0");
        assert_eq!(tick_label(0.5, tick_decimals(5.0)), "0.5");
        // A degenerate span (never one of padded_range's) still gets a label.
        assert_eq!(tick_decimals(0.0), 1);
        assert_eq!(tick_decimals(f64::NAN), 1);
    }

    #[test]
    fn rectangles_touching_at_an_edge_do_not_intersect() {
        let a = Rect {
            x: 0,
            y: 0,
            w: 10,
            h: 10,
        };
        let b = Rect { x: 10, ..a };
        let c = Rect { x: 9, y: 9, ..a };
        assert!(!a.intersects(&b) && !b.intersects(&a));
        assert!(a.intersects(&c) && c.intersects(&a));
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
