//! # AHRS: every engine, its smoother, and a Monte Carlo consistency check
//!
//! The framework's second reference model (`fusekit_models::ahrs`): a quaternion attitude
//! and gyro-bias filter driven by a 200 Hz gyro, aided by a 200 Hz accelerometer and a
//! 20 Hz magnetometer on its own clock. The user code — the process model, the two
//! measurement models, the sensors' noise, `P₀` and the filter's builder: the first section
//! of `models/src/ahrs.rs`, before the evaluation and the truth simulation — is about a
//! hundred lines of code.
//!
//! One case first: every engine by name — the EKF, the error-state EKF, the UKF, the two
//! iterated EKFs, the square-root UKF and the particle filter (1 000 particles,
//! regularised) — built by one `FilterBuilder` from one tangent `P₀` (5° attitude,
//! 0.57°/s bias; the start drawn from `N(x₀, P₀)` with the run's seed), each run through
//! `fusekit::run::run` and smoothed (RTS / URTS; the particle filter has no smoother). Then
//! a seeded Monte Carlo of `--runs` cases (run `i` on seed `--seed + i`) judges every
//! Gaussian engine and smoother (the particle filter too with `--campaign-pf`):
//! - RMS attitude and bias errors over runs and time ("all": the convergence from the
//!   start included) and over runs at the last step ("end");
//! - ANEES (6 dof): the time average of each step's mean over the runs, with the two-sided
//!   95 % χ² bounds of one step's mean and the share of steps inside them (the time average
//!   has no bounds of its own: NEES is correlated in time), and the same per block
//!   (attitude, gyro bias, 3 dof);
//! - the pooled ANIS of every accepted update per stream (3 dof), with its 95 % bounds
//!   (innovations of a consistent filter are white, so pooling is sound).
//!
//! (Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking and
//! Navigation*, §5.4.)
//!
//! ```text
//! cargo run --release --example ahrs -- --runs 100
//! ```

use clap::Parser;
use fusekit::eval::{evaluate, Evaluation};
use fusekit::montecarlo::{Anees, MonteCarlo, PooledAnis, Rms, DEFAULT_CONFIDENCE};
use fusekit::run::{self, Estimate, Recording, RunConfig};
use fusekit::EngineKind;
use fusekit_models::ahrs::{attitude_error_deg, blocks, Ahrs, AhrsSpace, Case, D, N};

/// Run the AHRS engines and smoothers on one case, then a Monte Carlo campaign.
#[derive(Parser, Debug)]
#[command(about)]
struct Args {
    /// Monte Carlo runs.
    #[arg(long, default_value_t = 100)]
    runs: usize,
    /// Duration of each case (s).
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Seed of the single case and of the campaign's run 0 (run i gets seed + i).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Record every k-th gyro step in the campaign (the statistics' grid).
    #[arg(long, default_value_t = 10)]
    every: usize,
    /// Also run the particle filter in the campaign (it is in the single case always; a
    /// run of it costs ≈ 15× the six Gaussian engines and their smoothers together).
    #[arg(long)]
    campaign_pf: bool,
}

/// One row's share of one run: an engine's filter or its smoother, scored on the record's
/// grid.
struct Scored {
    evaluation: Evaluation<D>,
    /// Accepted NIS per stream (accelerometer, magnetometer): filters only.
    nis: Option<[Vec<f64>; 2]>,
}

/// Runs `engines` and their smoothers on `case`: a row per engine and one per smoother,
/// engine by engine (the particle filter has no smoother).
fn fly_all(
    case: &mut Case,
    engines: &[EngineKind],
    recording: Recording,
) -> Result<Vec<Scored>, String> {
    let config = RunConfig::default().with_recording(recording);
    let score = |estimates: &[Estimate<N, D>], case: &Case| {
        evaluate(
            &AhrsSpace::default(),
            &case.truth_on(estimates),
            estimates,
            &blocks(),
        )
        .map_err(|e| e.to_string())
    };
    let mut rows = Vec::with_capacity(2 * engines.len());
    for &kind in engines {
        let mut filter = case
            .builder()
            .smoothing(true)
            .build(kind)
            .map_err(|e| e.to_string())?;
        let record = case.fly(&mut filter, &config).map_err(|e| e.to_string())?;
        let nis = [
            record.streams[0].accepted_nis(),
            record.streams[1].accepted_nis(),
        ];
        rows.push(Scored {
            evaluation: score(&record.estimates, case)?,
            nis: Some(nis),
        });
        if kind.has_smoother() {
            let smoothed = run::smooth(&filter, &record.estimates, config.time_tolerance)
                .map_err(|e| format!("{kind} smoother: {e}"))?;
            rows.push(Scored {
                evaluation: score(&smoothed, case)?,
                nis: None,
            });
        }
    }
    Ok(rows)
}

/// Row labels, in `fly_all`'s order.
fn labels(engines: &[EngineKind]) -> Vec<String> {
    engines
        .iter()
        .flat_map(|k| {
            let name = k.name().to_uppercase();
            std::iter::once(name.clone()).chain(k.smoother_name().map(|s| format!("{name} + {s}")))
        })
        .collect()
}

/// An aligned plain-text table.
fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let widths: Vec<usize> = (0..header.len())
        .map(|c| {
            rows.iter()
                .map(|r| r[c].chars().count())
                .chain([header[c].chars().count()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |cells: &[String]| {
        let padded: Vec<String> = cells
            .iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c}{}", " ".repeat(w - c.chars().count())))
            .collect();
        format!("| {} |\n", padded.join(" | "))
    };
    let header: Vec<String> = header.iter().map(|h| h.to_string()).collect();
    let rule: Vec<String> = widths.iter().map(|w| "-".repeat(*w)).collect();
    let mut out = line(&header) + &line(&rule);
    for r in rows {
        out += &line(r);
    }
    out
}

fn rad_s_to_deg_h(v: f64) -> f64 {
    v.to_degrees() * 3600.0
}

fn single_case(ahrs: &Ahrs, seed: u64) -> Result<(), String> {
    let mut case = ahrs.case(seed).map_err(|e| e.to_string())?;
    let start = attitude_error_deg(&case.truth[0], &case.x0_hat);
    println!(
        "one case (seed {seed}, {:.0} s, {} gyro steps, {} accelerometer and {} magnetometer samples), start {start:.2}° off:",
        ahrs.duration_s,
        case.inputs.inputs().len(),
        case.accelerometer.len(),
        case.magnetometer.len()
    );
    let rows = fly_all(&mut case, &EngineKind::ALL, Recording::Every(1))?;
    let cells: Vec<Vec<String>> = labels(&EngineKind::ALL)
        .into_iter()
        .zip(&rows)
        .map(|(label, r)| {
            let e = &r.evaluation;
            let last = e
                .errors
                .last()
                .map_or(f64::NAN, |x| x.fixed_rows::<3>(0).norm());
            let rms = |b: usize| e.rms[b].iter().map(|v| v * v).sum::<f64>().sqrt();
            vec![
                label,
                format!("{:.3}", rms(0).to_degrees()),
                format!("{:.3}", last.to_degrees()),
                format!("{:.1}", rad_s_to_deg_h(rms(1))),
                format!("{:.2}", e.nees_mean()),
                r.nis.as_ref().map_or("—".into(), |n| {
                    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
                    format!("{:.2} / {:.2}", mean(&n[0]), mean(&n[1]))
                }),
            ]
        })
        .collect();
    let header = [
        "engine",
        "att RMS (°)",
        "att final (°)",
        "bias RMS (°/h)",
        "NEES time avg",
        "NIS accel / mag",
    ];
    println!("{}", table(&header, &cells));
    Ok(())
}

fn campaign(ahrs: &Ahrs, args: &Args) -> Result<(), String> {
    let mc = MonteCarlo::new(args.runs)
        .with_seed(args.seed)
        .with_progress(true);
    let recording = Recording::Every(args.every.max(1));
    let engines: &[EngineKind] = if args.campaign_pf {
        &EngineKind::ALL
    } else {
        &EngineKind::GAUSSIAN
    };
    let campaign = mc.run(|run| {
        let mut case = ahrs.case(run.seed).map_err(|e| e.to_string())?;
        fly_all(&mut case, engines, recording)
    });
    for (run, why) in campaign.failures() {
        println!("run {} (seed {}) failed: {why}", run.index, run.seed);
    }
    let runs: Vec<&Vec<Scored>> = campaign.successes().map(|(_, r)| r).collect();
    if runs.is_empty() {
        return Err("every run failed".into());
    }
    println!(
        "\nMonte Carlo: {} runs of {:.0} s ({} failed), {:.1} s wall on {} threads; statistics every {} ms",
        runs.len(),
        ahrs.duration_s,
        campaign.failed(),
        campaign.wall_time.as_secs_f64(),
        campaign.threads,
        1000.0 * recording_period(ahrs, args)
    );
    if !args.campaign_pf {
        println!("(the particle filter is left out of the campaign; --campaign-pf adds it)");
    }
    let reduce = |e: fusekit::montecarlo::ReduceError| e.to_string();
    let mut cells = Vec::new();
    for (row, label) in labels(engines).into_iter().enumerate() {
        let evals: Vec<&Evaluation<D>> = runs.iter().map(|r| &r[row].evaluation).collect();
        let nees: Vec<&[f64]> = evals.iter().map(|e| e.nees.as_slice()).collect();
        let anees = Anees::new(&nees, D, DEFAULT_CONFIDENCE).map_err(reduce)?;
        let mut block = Vec::new();
        for b in 0..2 {
            let series: Vec<&[f64]> = evals.iter().map(|e| e.block_nees[b].as_slice()).collect();
            block.push(Anees::new(&series, 3, DEFAULT_CONFIDENCE).map_err(reduce)?);
        }
        // Over runs and time, and over runs at the last step.
        let rms = |b: usize| -> Result<(f64, f64), String> {
            let series: Vec<Vec<Vec<f64>>> = evals.iter().map(|e| e.block_errors(b)).collect();
            let rms = Rms::new(&series).map_err(reduce)?;
            Ok((
                rms.overall_norm,
                rms.per_step_norm.last().copied().unwrap_or(f64::NAN),
            ))
        };
        let (attitude, bias) = (rms(0)?, rms(1)?);
        let anis = |s: usize| -> Result<String, String> {
            let series: Vec<&[f64]> = runs
                .iter()
                .filter_map(|r| r[row].nis.as_ref().map(|n| n[s].as_slice()))
                .collect();
            if series.is_empty() {
                return Ok("—".into());
            }
            let a = PooledAnis::new(&series, 3, DEFAULT_CONFIDENCE).map_err(reduce)?;
            Ok(format!(
                "{:.3} [{:.3}, {:.3}]",
                a.mean, a.bounds.0, a.bounds.1
            ))
        };
        cells.push(vec![
            label,
            format!(
                "{:.3} / {:.3}",
                attitude.0.to_degrees(),
                attitude.1.to_degrees()
            ),
            format!(
                "{:.1} / {:.1}",
                rad_s_to_deg_h(bias.0),
                rad_s_to_deg_h(bias.1)
            ),
            format!(
                "{:.2} [{:.2}, {:.2}] ({:.0}%)",
                anees.time_average,
                anees.nominal_bounds.0,
                anees.nominal_bounds.1,
                100.0 * anees.fraction_inside
            ),
            // Both blocks have 3 dof: one pair of bounds.
            format!(
                "{:.2} / {:.2} [{:.2}, {:.2}]",
                block[0].time_average,
                block[1].time_average,
                block[0].nominal_bounds.0,
                block[0].nominal_bounds.1
            ),
            anis(0)?,
            anis(1)?,
        ]);
    }
    let header = [
        "run",
        "att RMS (°): all / end",
        "bias RMS (°/h): all / end",
        "ANEES 6 dof: time avg [per-step 95% bounds] (% steps in)",
        "block ANEES attitude / gyro bias (3 dof) [95% bounds]",
        "ANIS accel [95% bounds]",
        "ANIS mag [95% bounds]",
    ];
    println!("{}", table(&header, &cells));
    Ok(())
}

fn recording_period(ahrs: &Ahrs, args: &Args) -> f64 {
    args.every.max(1) as f64 / ahrs.clocks.gyro_hz
}

fn main() {
    let args = Args::parse();
    let ahrs = Ahrs {
        duration_s: args.duration,
        ..Ahrs::default()
    };
    if let Err(e) = single_case(&ahrs, args.seed).and_then(|()| campaign(&ahrs, &args)) {
        eprintln!("ahrs: {e}");
        std::process::exit(1);
    }
}
