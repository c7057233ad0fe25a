//! The RD-08 report: the comparison table and the paper's figures 3–10 as PNG files.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::SVector;

use crate::earth::radii;
use crate::ins::{quaternion, NX};
use crate::io::{write_estimates, write_innovations, write_text, IoError};
use crate::plots::{stacked_plot_with_note, Panel, PlotError, Series, NEUTRAL_COLOR, TRUTH_COLOR};
use crate::rd08::metrics::{state_error, RunMetrics, StateError};
use crate::rd08::{Estimate, FilterRun, NamedRun, Rd08Case, UNAIDED_LABEL};
use crate::rocket::TruthSample;

/// A report that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A CSV or text file.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A figure.
    #[error(transparent)]
    Plot(#[from] PlotError),
}

/// [`format_table`] of a comparison's runs, then each run's note and how each iterated
/// smoother converged.
pub fn comparison_table(runs: &[NamedRun]) -> String {
    let mut table = format_table(
        &runs
            .iter()
            .map(|r| (r.label.clone(), r.metrics.clone()))
            .collect::<Vec<_>>(),
    );
    for r in runs {
        if let Some(note) = &r.note {
            table.push_str(&format!("\n{}: {note}", r.label));
        }
        if let Some(it) = &r.run.iterated {
            table.push_str(&format!(
                "\n{}: {} Gauss–Newton steps ({} passes), MAP cost {:.4e} → {:.4e}: {}",
                r.label, it.iterations, it.passes, it.cost.0, it.cost.1, it.stop
            ));
        }
    }
    table
}

/// The files of the run `stem`: `estimates_{stem}.csv` and `innovations_{stem}.csv`.
pub fn run_files(stem: &str) -> [String; 2] {
    [
        format!("estimates_{stem}.csv"),
        format!("innovations_{stem}.csv"),
    ]
}

/// The figures [`write_figures`] may write (the engines' side-by-side ones only for more
/// than one aided run).
pub const FIGURE_FILES: [&str; 12] = [
    "fig03_trajectory.png",
    "fig04_body_rates.png",
    "fig05_angle_of_attack.png",
    "fig06_gyro_bias.png",
    "fig07_accel_bias.png",
    "fig08_velocity_error.png",
    "fig09_position_error.png",
    "fig10_attitude_error.png",
    "fig10_quaternion_error.png",
    "fig11_engines_velocity.png",
    "fig12_engines_position.png",
    "fig13_engines_attitude.png",
];

/// The comparison's table file.
pub const TABLE_FILE: &str = "table.md";

/// Writes the run's estimates and, if it fused any GPS fix, its innovations into `dir`
/// under the names of [`run_files`]; returns the files written.
pub fn write_run(dir: &Path, stem: &str, run: &FilterRun) -> Result<Vec<PathBuf>, IoError> {
    let [estimates, innovations] = run_files(stem);
    let mut files = vec![dir.join(estimates)];
    write_estimates(&files[0], &run.estimates)?;
    if !run.innovations.is_empty() {
        files.push(dir.join(innovations));
        write_innovations(&files[1], &run.innovations)?;
    }
    Ok(files)
}

/// Writes a comparison into `dir`: every run's estimates and innovations
/// ([`write_run`]), the table as `table.md`, and, if `plots`, the figures
/// ([`write_figures`], the first run's ±3σ). Returns the files written.
pub fn write_comparison(
    dir: &Path,
    case: &Rd08Case,
    runs: &[NamedRun],
    plots: bool,
) -> Result<Vec<PathBuf>, ReportError> {
    let mut files = Vec::new();
    for r in runs {
        files.extend(write_run(dir, &r.stem(), &r.run)?);
    }
    let table = dir.join(TABLE_FILE);
    write_text(&table, &comparison_table(runs))?;
    files.push(table);
    if plots {
        let plot_runs: Vec<PlotRun> = runs
            .iter()
            .map(|r| PlotRun {
                label: &r.label,
                estimates: &r.run.estimates,
                truth: &case.truth,
            })
            .collect();
        files.extend(write_figures(dir, &case.flight.samples, &plot_runs)?);
    }
    Ok(files)
}

/// Formats runs side by side: one column per run, one row per metric.
pub fn format_table(runs: &[(String, RunMetrics)]) -> String {
    let v3 = |v: nalgebra::Vector3<f64>, scale: f64, prec: usize| {
        format!(
            "{:.p$} / {:.p$} / {:.p$}",
            v[0] * scale,
            v[1] * scale,
            v[2] * scale,
            p = prec
        )
    };
    let conv = |c: &[Option<f64>]| {
        c.iter()
            .map(|t| t.map_or("—".to_string(), |t| format!("{t:.0}")))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    let deg = 180.0 / std::f64::consts::PI;
    type Row<'a> = (&'a str, Box<dyn Fn(&RunMetrics) -> String>);
    let rows: Vec<Row> = vec![
        (
            "velocity RMS N/E/D (m/s)",
            Box::new(move |m| v3(m.velocity.rms, 1.0, 3)),
        ),
        (
            "velocity final N/E/D (m/s)",
            Box::new(move |m| v3(m.velocity.last, 1.0, 3)),
        ),
        (
            "position RMS N/E/D (m)",
            Box::new(move |m| v3(m.position.rms, 1.0, 2)),
        ),
        (
            "position final N/E/D (m)",
            Box::new(move |m| v3(m.position.last, 1.0, 2)),
        ),
        (
            "attitude RMS x/y/z (deg)",
            Box::new(move |m| v3(m.attitude_deg.rms, 1.0, 3)),
        ),
        (
            "attitude final x/y/z (deg)",
            Box::new(move |m| v3(m.attitude_deg.last, 1.0, 3)),
        ),
        (
            "gyro bias RMS x/y/z (deg/s)",
            Box::new(move |m| v3(m.gyro_bias.rms, deg, 4)),
        ),
        (
            "gyro bias final x/y/z (deg/s)",
            Box::new(move |m| v3(m.gyro_bias.last, deg, 4)),
        ),
        (
            "accel bias RMS x/y/z (m/s²)",
            Box::new(move |m| v3(m.accel_bias.rms, 1.0, 4)),
        ),
        (
            "accel bias final x/y/z (m/s²)",
            Box::new(move |m| v3(m.accel_bias.last, 1.0, 4)),
        ),
        (
            "bias settled gx/gy/gz (s)",
            Box::new(move |m| conv(&m.bias_convergence_s[..3])),
        ),
        (
            "bias settled ax/ay/az (s)",
            Box::new(move |m| conv(&m.bias_convergence_s[3..])),
        ),
        (
            "mean NEES (15 dof) / in 95% band",
            Box::new(|m| {
                let mut cell = format!("{:.2} / {:.0}%", m.mean_nees, 100.0 * m.nees_in_bounds);
                if m.nees_singular > 0 {
                    cell += &format!(" ({} steps: P singular)", m.nees_singular);
                }
                cell
            }),
        ),
        (
            "mean NIS (3 dof) [95% bounds]",
            Box::new(|m| match (m.mean_nis, m.nis_bounds) {
                (Some(n), Some((lo, hi))) => format!("{n:.2} [{lo:.2}, {hi:.2}]"),
                _ => "—".into(),
            }),
        ),
        ("GPS fixes gated", Box::new(|m| m.rejected.to_string())),
        (
            "wall time (ms) / per IMU step / per GPS update (µs)",
            Box::new(|m| {
                format!(
                    "{:.1} / {:.2} / {:.2}",
                    m.wall_time_s * 1e3,
                    m.time_per_step_s * 1e6,
                    m.time_per_update_s * 1e6
                )
            }),
        ),
    ];
    let header: Vec<&str> = std::iter::once("")
        .chain(runs.iter().map(|(name, _)| name.as_str()))
        .collect();
    let cells: Vec<Vec<String>> = rows
        .iter()
        .map(|(label, f)| {
            std::iter::once(label.to_string())
                .chain(runs.iter().map(|(_, m)| f(m)))
                .collect()
        })
        .collect();
    markdown_table(&header, &cells)
}

/// A Markdown table: the header, a rule, the rows; every column padded to its widest cell.
pub fn markdown_table(header: &[&str], rows: &[Vec<String>]) -> String {
    let widths: Vec<usize> = (0..header.len())
        .map(|c| {
            rows.iter()
                .filter_map(|r| r.get(c))
                .map(|s| s.chars().count())
                .chain([header[c].chars().count()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let push_row = |out: &mut String, cells: &mut dyn Iterator<Item = &str>| {
        out.push('|');
        for (cell, w) in cells.zip(&widths) {
            let pad = w.saturating_sub(cell.chars().count());
            let _ = write!(out, " {cell}{} |", " ".repeat(pad));
        }
        out.push('\n');
    };
    let mut out = String::new();
    push_row(&mut out, &mut header.iter().copied());
    out.push('|');
    for w in &widths {
        let _ = write!(out, "{}|", "-".repeat(w + 2));
    }
    out.push('\n');
    for row in rows {
        push_row(&mut out, &mut row.iter().map(String::as_str));
    }
    out
}

/// One filter run prepared for plotting.
pub struct PlotRun<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Its estimates (on the truth grid).
    pub estimates: &'a [Estimate],
    /// True states on the same grid.
    pub truth: &'a [SVector<f64, NX>],
}

impl PlotRun<'_> {
    fn errors(&self) -> Vec<StateError> {
        self.estimates
            .iter()
            .zip(self.truth)
            .map(|(e, x)| state_error(e, x))
            .collect()
    }
}

fn line(points: impl Iterator<Item = (f64, f64)>) -> Vec<(f64, f64)> {
    points.collect()
}

/// `±3σ` dashed envelopes of tangent state `k` of `run`, scaled by `scale(estimate)`,
/// in `color`; unlabelled, as the figure's legend note names every envelope at once.
fn envelope(
    run: &PlotRun,
    k: usize,
    scale: impl Fn(&Estimate) -> f64,
    color: usize,
) -> [Series; 2] {
    let sd = |e: &Estimate| 3.0 * e.p[(k, k)].max(0.0).sqrt() * scale(e);
    [
        Series::dashed("", line(run.estimates.iter().map(|e| (e.t, sd(e)))), color),
        Series::dashed("", line(run.estimates.iter().map(|e| (e.t, -sd(e)))), color),
    ]
}

/// The palette index of `runs[j]`: the aided runs take the palette's colours in order and
/// the unaided INS the neutral grey, so that a run keeps its colour in every figure,
/// whichever runs a figure leaves out.
fn run_color(runs: &[PlotRun], j: usize) -> usize {
    if runs[j].label == UNAIDED_LABEL {
        NEUTRAL_COLOR
    } else {
        runs[..j]
            .iter()
            .filter(|r| r.label != UNAIDED_LABEL)
            .count()
    }
}

/// The legend note of a figure whose dashed lines are each run's ±3σ.
const ENVELOPE_NOTE: &str = "dashed: ±3σ, in the run's colour";

/// Writes figures 3–10 of the paper (and an attitude-error figure) into `dir`, returning
/// the files written. `runs[0]` should be the GPS-aided run: its biases and ±3σ are drawn,
/// and the error figures 8–10 compare it with the unaided run (labelled
/// [`UNAIDED_LABEL`]) as the paper does. With more than one aided run, figures 11–13 show
/// every aided run's errors, each with its own ±3σ.
pub fn write_figures(
    dir: &Path,
    truth: &[TruthSample],
    runs: &[PlotRun],
) -> Result<Vec<PathBuf>, PlotError> {
    let mut files = Vec::new();
    let mut save = |name: &str,
                    title: &str,
                    note: Option<&str>,
                    panels: Vec<Panel>|
     -> Result<(), PlotError> {
        debug_assert!(
            FIGURE_FILES.contains(&name),
            "{name} is not in FIGURE_FILES"
        );
        let path = dir.join(name);
        stacked_plot_with_note(&path, title, "t (s)", &panels, note)?;
        files.push(path);
        Ok(())
    };
    let pad = truth.first().map_or(0.0, |s| s.h);
    let (lat0, lon0) = truth.first().map_or((0.0, 0.0), |s| (s.lat, s.lon));
    let (rn, rm) = radii(lat0);
    let panel = |y: &str, series: Vec<Series>| Panel {
        y_label: y.to_string(),
        series,
    };
    let truth_line = |f: &dyn Fn(&TruthSample) -> f64| line(truth.iter().map(|s| (s.t, f(s))));

    save(
        "fig03_trajectory.png",
        "Fig. 3 — trajectory (truth)",
        None,
        vec![
            panel(
                "height above pad (m)",
                vec![Series::solid("", truth_line(&|s| s.h - pad), TRUTH_COLOR)],
            ),
            panel(
                "north (m)",
                vec![Series::solid(
                    "",
                    truth_line(&|s| (s.lat - lat0) * (rm + s.h)),
                    TRUTH_COLOR,
                )],
            ),
            panel(
                "east (m)",
                vec![Series::solid(
                    "",
                    truth_line(&|s| (s.lon - lon0) * (rn + s.h) * lat0.cos()),
                    TRUTH_COLOR,
                )],
            ),
        ],
    )?;
    save(
        "fig04_body_rates.png",
        "Fig. 4 — body rates ω_nb (truth)",
        None,
        ["p (rad/s)", "q (rad/s)", "r (rad/s)"]
            .iter()
            .enumerate()
            .map(|(k, y)| {
                panel(
                    y,
                    vec![Series::solid(
                        "",
                        truth_line(&|s| s.omega_nb[k]),
                        TRUTH_COLOR,
                    )],
                )
            })
            .collect(),
    )?;
    save(
        "fig05_angle_of_attack.png",
        "Fig. 5 — angle of attack and Mach (truth)",
        None,
        vec![
            panel(
                "α (deg)",
                vec![Series::solid(
                    "",
                    truth_line(&|s| s.alpha.to_degrees()),
                    TRUTH_COLOR,
                )],
            ),
            panel(
                "Mach",
                vec![Series::solid("", truth_line(&|s| s.mach), TRUTH_COLOR)],
            ),
        ],
    )?;
    if let Some(main) = runs.first() {
        let color = run_color(runs, 0);
        for (name, title, at, tangent_at, unit, scale) in [
            (
                "fig06_gyro_bias.png",
                "Fig. 6 — gyro bias estimate ±3σ",
                10,
                9,
                "deg/s",
                180.0 / std::f64::consts::PI,
            ),
            (
                "fig07_accel_bias.png",
                "Fig. 7 — accelerometer bias estimate ±3σ",
                13,
                12,
                "m/s²",
                1.0,
            ),
        ] {
            let panels = (0..3)
                .map(|k| {
                    let est = line(main.estimates.iter().map(|e| (e.t, e.x[at + k] * scale)));
                    let tru = line(
                        main.estimates
                            .iter()
                            .zip(main.truth)
                            .map(|(e, x)| (e.t, x[at + k] * scale)),
                    );
                    let sd = |e: &Estimate| {
                        3.0 * e.p[(tangent_at + k, tangent_at + k)].max(0.0).sqrt() * scale
                    };
                    let up = line(
                        main.estimates
                            .iter()
                            .map(|e| (e.t, e.x[at + k] * scale + sd(e))),
                    );
                    let dn = line(
                        main.estimates
                            .iter()
                            .map(|e| (e.t, e.x[at + k] * scale - sd(e))),
                    );
                    panel(
                        &format!("{} ({unit})", ["x", "y", "z"][k]),
                        vec![
                            Series::solid(main.label, est, color),
                            Series::solid("truth", tru, TRUTH_COLOR),
                            Series::dashed("", up, color),
                            Series::dashed("", dn, color),
                        ],
                    )
                })
                .collect();
            save(name, title, Some("dashed: estimate ±3σ"), panels)?;
        }
    }
    let errors: Vec<Vec<StateError>> = runs.iter().map(|r| r.errors()).collect();
    // How a tangent σ converts to the plot's unit.
    type Scale<'a> = &'a dyn Fn(&Estimate, usize) -> f64;
    // An error figure of the runs `which`, with the ±3σ envelope of the first of them
    // (`every_envelope = false`) or of each, in the colour of its run.
    let error_figure = |which: &[usize],
                        every_envelope: bool,
                        names: [&str; 3],
                        pick: &dyn Fn(&StateError) -> [f64; 3],
                        (at, scale): (usize, Scale)| {
        (0..3)
            .map(|k| {
                let mut series = Vec::new();
                for (n, &j) in which.iter().enumerate() {
                    let err = line(errors[j].iter().map(|e| (e.t, pick(e)[k])));
                    let color = run_color(runs, j);
                    series.push(Series::solid(runs[j].label, err, color));
                    if every_envelope || n == 0 {
                        series.extend(envelope(&runs[j], at + k, |e| scale(e, k), color));
                    }
                }
                panel(names[k], series)
            })
            .collect::<Vec<_>>()
    };
    let metres = |e: &Estimate, k: usize| {
        let (rn, rm) = radii(e.x[3]);
        [rm + e.x[5], (rn + e.x[5]) * e.x[3].cos(), 1.0][k]
    };
    let deg = |_: &Estimate, _: usize| 180.0 / std::f64::consts::PI;
    let one = |_: &Estimate, _: usize| 1.0;
    let velocity: ([&str; 3], usize, Scale) = (["v_N (m/s)", "v_E (m/s)", "v_D (m/s)"], 0, &one);
    let position: ([&str; 3], usize, Scale) = (["north (m)", "east (m)", "down (m)"], 3, &metres);
    let attitude: ([&str; 3], usize, Scale) = (["x (deg)", "y (deg)", "z (deg)"], 6, &deg);
    let pick_velocity = |e: &StateError| -> [f64; 3] { e.velocity.into() };
    let pick_position = |e: &StateError| -> [f64; 3] { e.position.into() };
    let pick_attitude = |e: &StateError| -> [f64; 3] { e.attitude_deg.into() };
    // The paper's figures compare the filter with and without GPS: the first run and the
    // unaided INS. Its drift sets their scale; the engines' figures below zoom on the
    // aided runs.
    let paper_runs: Vec<usize> = (0..runs.len())
        .filter(|&j| j == 0 || runs[j].label == UNAIDED_LABEL)
        .collect();
    // The engines side by side too: every aided run (filters and smoothers), each with
    // its own ±3σ.
    let aided: Vec<usize> = (0..runs.len())
        .filter(|&j| runs[j].label != UNAIDED_LABEL)
        .collect();
    for ((paper, title), (engines, what), (names, at, scale), pick) in [
        (
            (
                "fig08_velocity_error.png",
                "Fig. 8 — velocity error (estimate − truth)",
            ),
            ("fig11_engines_velocity.png", "velocity"),
            velocity,
            &pick_velocity as &dyn Fn(&StateError) -> [f64; 3],
        ),
        (
            (
                "fig09_position_error.png",
                "Fig. 9 — position error (estimate − truth)",
            ),
            ("fig12_engines_position.png", "position"),
            position,
            &pick_position,
        ),
        (
            (
                "fig10_attitude_error.png",
                "Attitude error (rotation truth → estimate, body axes)",
            ),
            ("fig13_engines_attitude.png", "attitude"),
            attitude,
            &pick_attitude,
        ),
    ] {
        let first_envelope = runs.first().map(|r| format!("dashed: ±3σ of {}", r.label));
        save(
            paper,
            title,
            first_envelope.as_deref(),
            error_figure(&paper_runs, false, names, pick, (at, scale)),
        )?;
        if aided.len() > 1 {
            save(
                engines,
                &format!("Engines — {what} error and ±3σ"),
                Some(ENVELOPE_NOTE),
                error_figure(&aided, true, names, pick, (at, scale)),
            )?;
        }
    }
    let q_err = |r: &PlotRun| -> Vec<[f64; 5]> {
        r.estimates
            .iter()
            .zip(r.truth)
            .map(|(e, x)| {
                let (qe, qt) = (quaternion(&e.x), quaternion(x));
                let s = if qe.dot(&qt) < 0.0 { -1.0 } else { 1.0 };
                let d = qe * s - qt;
                [e.t, d[0], d[1], d[2], d[3]]
            })
            .collect()
    };
    save(
        "fig10_quaternion_error.png",
        "Fig. 10 — quaternion error (estimate − truth)",
        None,
        (0..4)
            .map(|k| {
                panel(
                    &format!("q{k}"),
                    paper_runs
                        .iter()
                        .map(|&j| {
                            let q = line(q_err(&runs[j]).iter().map(|q| (q[0], q[k + 1])));
                            Series::solid(runs[j].label, q, run_color(runs, j))
                        })
                        .collect(),
                )
            })
            .collect(),
    )?;
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::markdown_table;

    #[test]
    fn markdown_table_pads_columns_to_their_widest_cell() {
        let rows = vec![
            vec!["xyz".to_string(), "1".to_string()],
            vec!["µ".to_string(), "22".to_string()],
        ];
        let want = "| a   | long |\n|-----|------|\n| xyz | 1    |\n| µ   | 22   |\n";
        assert_eq!(markdown_table(&["a", "long"], &rows), want);
    }
}
