//! `fusekit run`: one engine on IMU + GPS logs.

use std::path::{Path, PathBuf};

use clap::Args;
use fusekit::engine::PredictRecord;
use fusekit::{EngineKind, Filter};
use fusekit_models::earth::radii;
use fusekit_models::ins::{NE, NX};
use fusekit_models::io::{self, ReadOptions};
use fusekit_models::rd08::pad::Survey;
use fusekit_models::rd08::{
    fly_filter, CaseError, Estimate, FilterRun, FlightData, FlightObserver,
};
use fusekit_models::report::{run_files, write_run};
use fusekit_models::rocket::Rocket;
use nalgebra::SVector;

use crate::console::Console;
use crate::logs::{located, LogArgs};
use crate::progress::Progress;
use crate::{positive, stage_scenario, Common, Result, SCENARIO_FILE};

/// `fusekit run`'s options.
#[derive(Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    logs: LogArgs,
    /// Engine (overrides the config's `engine`): ekf, eskf, ukf, iekf, ieskf, srukf or pf.
    #[arg(long)]
    engine: Option<EngineKind>,
    /// Also run the fixed-interval smoother (RTS; unscented RTS for the UKF).
    #[arg(long)]
    smooth: bool,
    /// The most memory the smoother may hold (GiB): it keeps every step of the run, and a
    /// run that would need more is refused before it starts.
    #[arg(long, default_value_t = 8.0, value_parser = positive)]
    smooth_memory_gib: f64,
    /// A truth file whose sample at the first IMU time gives the initial state (the
    /// config's `initial_error` then applies). Without it the filter starts at rest on
    /// the RD-08 launch rail (site and rail attitude of the vehicle data).
    #[arg(long)]
    initial: Option<PathBuf>,
    /// Largest gap allowed between the samples of the --initial truth file (s).
    #[arg(long, default_value_t = ReadOptions::TRUTH.max_gap_s, value_parser = positive)]
    max_truth_gap: f64,
    #[command(flatten)]
    common: Common,
}

/// The files a run named `name` writes (or wrote before): all of them are replaced or
/// removed by a new run of that name.
fn run_outputs(name: &str) -> Vec<String> {
    let stems = [
        name.to_string(),
        format!("{name}_smoothed"),
        format!("{name}_partial"),
    ];
    let mut names: Vec<String> = stems.iter().flat_map(|s| run_files(s)).collect();
    names.push(SCENARIO_FILE.to_string());
    names
}

/// Bytes the smoother holds per recorded step: its predict record, and the filtered, the
/// smoothed and the regridded estimate.
fn smoothing_bytes_per_step(engine: EngineKind) -> usize {
    let record = match engine {
        // The additive EKF records in its 16-dimensional ambient chart.
        EngineKind::Ekf | EngineKind::Iekf => std::mem::size_of::<PredictRecord<NX, NX>>(),
        _ => std::mem::size_of::<PredictRecord<NX, NE>>(),
    };
    record + 3 * std::mem::size_of::<Estimate>()
}

/// The true state at the first IMU time `t0`: from a truth file, or at rest on the RD-08
/// launch rail.
fn initial_state(initial: Option<(&Path, f64)>, t0: f64) -> Result<SVector<f64, NX>> {
    let mut x = SVector::<f64, NX>::zeros();
    match initial {
        Some((path, max_gap)) => {
            let truth = io::read_truth(path, ReadOptions::new(max_gap))?;
            let s = truth
                .iter()
                .find(|s| (s.t - t0).abs() <= 1e-3)
                .ok_or_else(|| {
                    format!(
                        "{}: no sample at the first IMU time t = {t0} s (within 1 ms)",
                        path.display()
                    )
                })?;
            x.fixed_rows_mut::<3>(0).copy_from(&s.v_ned);
            x.fixed_rows_mut::<3>(3)
                .copy_from(&SVector::<f64, 3>::new(s.lat, s.lon, s.h));
            x.fixed_rows_mut::<4>(6).copy_from(&s.q_nb);
        }
        None => {
            let rocket = Rocket::rd08()?;
            let site = &rocket.vehicle().site;
            x[3] = site.latitude_deg.to_radians();
            x[4] = site.longitude_deg.to_radians();
            x[5] = site.height_m;
            x.fixed_rows_mut::<4>(6)
                .copy_from(&rocket.initial_attitude());
        }
    }
    Ok(x)
}

/// The summary line of a finished run.
fn summary(name: &str, run: &FilterRun, span: f64, x: &SVector<f64, NX>, p: &[f64]) -> String {
    // σ of latitude and longitude (rad) in metres along north and east.
    let (rn, rm) = radii(x[3]);
    format!(
        "{}: {} IMU steps over {span:.2} s, {} GPS fixes fused, {} gated; final 1σ position N/E/D {:.2} / {:.2} / {:.2} m; filter time {:.2} s",
        name.to_uppercase(),
        run.steps,
        run.innovations.len() - run.rejected(),
        run.rejected(),
        p[0].sqrt() * (rm + x[5]),
        p[1].sqrt() * (rn + x[5]) * x[3].cos(),
        p[2].sqrt(),
        run.wall_time_s
    )
}

/// `fusekit run`.
pub fn run(args: &RunArgs, console: &mut Console) -> Result<Vec<PathBuf>> {
    let common = &args.common;
    let scenario = common.scenario(|s| {
        if let Some(e) = args.engine {
            s.engine = e;
        }
        s.smoother |= args.smooth;
    })?;
    let name = scenario.engine.name();
    if scenario.smoother && !scenario.engine.has_smoother() {
        return Err(format!(
            "--smooth (or `smoother = true` in the scenario): the {name} engine has no smoother"
        )
        .into());
    }
    // The comparison's extra rows: said, not dropped silently.
    for (set, key) in [
        (scenario.iterated_smoother.is_some(), "[iterated_smoother]"),
        (scenario.fixed_lag_s.is_some(), "fixed_lag_s"),
        (scenario.imm.is_some(), "[imm]"),
    ] {
        if set {
            console.line(format_args!(
                "note: the scenario's {key} adds a row to `fusekit compare`; `fusekit run` does not run it"
            ));
        }
    }
    let mut inputs = args.logs.inputs();
    inputs.extend(args.initial.as_deref());
    let names = run_outputs(name);
    let out = common.out_dir(&inputs, &names)?;
    let logs = args.logs.read(&scenario)?;
    let imu = &logs.imu.samples;
    let (t0, t1) = (imu[0].t, imu[imu.len() - 1].t);
    if scenario.smoother {
        let fixes = logs.gps.as_ref().map_or(0, |g| g.samples.len());
        let bytes = (imu.len() + fixes) as f64 * smoothing_bytes_per_step(scenario.engine) as f64;
        let limit = args.smooth_memory_gib * (1u64 << 30) as f64;
        if bytes > limit {
            return Err(format!(
                "smoothing {} steps would hold ≈ {:.1} GiB ({:.1} kB a step), more than --smooth-memory-gib {}: raise it, run without --smooth, or split the log",
                imu.len() + fixes,
                bytes / (1u64 << 30) as f64,
                smoothing_bytes_per_step(scenario.engine) as f64 / 1e3,
                args.smooth_memory_gib
            )
            .into());
        }
    }
    let x0 = initial_state(args.initial.as_deref().map(|p| (p, args.max_truth_gap)), t0)?;
    let pad = &scenario.pad;
    // The log's first `duration_s` are the wait on the pad, at the initial state.
    let data = FlightData {
        imu,
        gps: logs.gps.as_ref().map(|g| &g.samples[..]),
        start: t0,
        ignition: t0 + pad.duration_s,
        end: t1,
        survey: Survey::of(&x0),
    };
    let mut progress = Progress::new();
    progress.started(name, t0 + pad.duration_s, t1);
    let flown = fly_filter(
        &scenario,
        scenario.initial_estimate(&x0),
        &data,
        &mut progress,
    );
    drop(progress);
    let (filter, run) = match flown {
        Ok(flown) => flown,
        Err(e) => return Err(failed(e, &out, name, &scenario, &logs).into()),
    };
    if pad.duration_s > 0.0 {
        console.line(format_args!(
            "pad alignment: {:.1} s, {} epochs, {} pseudo-measurements gated, {} GPS fixes of the wait not fused",
            pad.duration_s, run.pad.updates, run.pad.rejected, run.gps_unused
        ));
    }
    let p = filter.covariance();
    let sigma = [p[(3, 3)], p[(4, 4)], p[(5, 5)]];
    console.line(summary(name, &run, t1 - t0, &filter.estimate(), &sigma));
    let staging = out.stage()?;
    let mut files = write_run(staging.dir(), name, &run)?;
    if let Some(smoothed) = run.smoothed_run() {
        console.line(format_args!("smoothed in {:.2} s", run.smooth_time_s));
        files.extend(write_run(
            staging.dir(),
            &format!("{name}_smoothed"),
            &smoothed,
        )?);
    }
    files.push(stage_scenario(&staging, &scenario)?);
    staging.commit(&files, &names)
}

/// The error of a run that failed, located in the logs; when the filter stopped mid-run,
/// what it computed until then is written as `*_partial.csv` first.
fn failed(
    error: CaseError,
    out: &crate::OutDir,
    name: &str,
    scenario: &fusekit_models::rd08::Scenario,
    logs: &crate::logs::FlightLogs,
) -> String {
    let mut message = located(&error, logs);
    if let CaseError::Stopped { partial, .. } = &error {
        let written = out.stage().and_then(|staging| {
            let mut files = write_run(staging.dir(), &format!("{name}_partial"), partial)?;
            files.push(stage_scenario(&staging, scenario)?);
            staging.commit(&files, &run_outputs(name))
        });
        let until = partial.estimates.last().map_or(f64::NAN, |e| e.t);
        message = match written {
            Ok(files) => format!(
                "{message}\nthe estimates up to t = {until} s are in {}",
                files
                    .iter()
                    .map(|f| f.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            Err(e) => format!("{message}\nthe partial estimates could not be written: {e}"),
        };
    }
    message
}
