//! The RD-08 engine glue: one path from logs to a [`FilterRun`] — the pad alignment (if
//! any), then the flight through the framework's runner with the GPS stream, the
//! smoother on the run's grid — used alike by [`Scenario::run`] (a simulated case scored
//! against its truth) and the `fusekit run` command (logs alone).

use std::time::Instant;

use fusekit::engine::{FixedLag, FixedLagRecorder, NominalPass};
use fusekit::run::{
    iterated_smooth, on_grid, run, smooth, IteratedSmoothing, MeasurementSource, Recording,
    RunConfig, RunError, RunObserver, Stream, Timing,
};
use fusekit::{Continuous, EngineKind, Filter, Smoother};
use nalgebra::SVector;

use crate::ins::{Gps, Ins, InsSpace, NE, NU, NX, NZ};
use crate::rd08::case::{CaseError, Rd08Case};
use crate::rd08::config::{InsEngine, Scenario};
use crate::rd08::imm::{imm_flight, imm_label, imm_note};
use crate::rd08::imu::{imu_inputs, last_imu_time};
use crate::rd08::metrics::{run_metrics, RunMetrics};
use crate::rd08::pad::{align, check_at_rest, PadReport, Survey};
use crate::rd08::record::{Estimate, FilterRun, IteratedReport, UNAIDED_LABEL};
use crate::rocket::TruthSample;
use crate::sensors::{GpsFix, ImuSample, SensorError};

/// The name of the GPS stream in the runner's errors.
pub const GPS_STREAM: &str = "gps";

/// Stamps within 1 ns of an IMU time are that time (logs written in decimal).
const TIME_TOLERANCE: f64 = 1e-9;

/// Watches the runs of a comparison: which run starts, then the runner's hooks
/// ([`RunObserver`]: each IMU step, for progress bars). Every method defaults to nothing.
pub trait FlightObserver: RunObserver {
    /// A run labelled `label` starts; it will cover `t_start..t_end` (s).
    fn started(&mut self, _label: &str, _t_start: f64, _t_end: f64) {}
}

/// The observer that watches nothing.
impl FlightObserver for () {}

/// What a filter flies through: the logs, and where its phases begin and end.
#[derive(Debug, Clone, Copy)]
pub struct FlightData<'a> {
    /// The IMU log (the held input).
    pub imu: &'a [ImuSample],
    /// The GPS fixes to fuse, or `None` for the unaided INS.
    pub gps: Option<&'a [GpsFix]>,
    /// The filter's start: the first IMU time, or the start of the pad wait (s).
    pub start: f64,
    /// Ignition: the end of the pad alignment (equal to `start` without one) (s).
    pub ignition: f64,
    /// The end of the flight analysed (s).
    pub end: f64,
    /// The pad's survey (used with a pad alignment only).
    pub survey: Survey,
}

/// The GPS fix as the measurement `[φ, λ, h]`.
pub fn gps_vector(f: &GpsFix) -> SVector<f64, NZ> {
    SVector::<f64, NZ>::new(f.lat, f.lon, f.h)
}

/// Flies `filter` through `imu` from its time to the last IMU time at or before `t_end`,
/// fusing the GPS `fixes` with `model` through the framework's runner. Fixes must lie in
/// that span (else [`fusekit::run::RunError::OutOfSpan`]); a fix at the filter's time is
/// fused before the first step.
///
/// With [`Recording::Every`] the run records the estimates and times the filter calls
/// ([`Timing`]); with [`Recording::Final`] it keeps the final estimate and the
/// innovations only and reads no clock (the filtering's own cost, for benchmarks; the same
/// bits otherwise).
pub fn run_flight<F, O>(
    filter: &mut F,
    imu: &[ImuSample],
    fixes: &[GpsFix],
    model: &Gps,
    t_end: f64,
    recording: Recording,
    observer: &mut O,
) -> Result<FilterRun, CaseError>
where
    F: Filter<NX, NE, NU>,
    O: RunObserver + ?Sized,
{
    let inputs = imu_inputs(imu).map_err(RunError::<NX, NE>::from)?;
    let from = filter.time();
    let mut gps = Stream::new(
        GPS_STREAM,
        *model,
        fixes.iter().map(|f| f.t).collect(),
        fixes.iter().map(gps_vector).collect(),
    )
    .map_err(RunError::<NX, NE>::from)?;
    let config = RunConfig::default()
        .with_recording(recording)
        .with_until(Some(
            last_imu_time(imu, t_end, TIME_TOLERANCE).unwrap_or(from),
        ))
        .with_time_tolerance(TIME_TOLERANCE);
    let mut streams: Vec<&mut dyn MeasurementSource<F, NX, NE, NU>> = vec![&mut gps];
    let mut timing = Timing::default();
    // Per-step timing only where steps are recorded: with the final estimate alone the
    // run is the filters' own cost.
    let result = match recording {
        Recording::Final => run(filter, &inputs, &mut streams, &config, observer),
        _ => {
            let mut timed = (&mut timing, observer);
            run(filter, &inputs, &mut streams, &config, &mut timed)
        }
    };
    let record = match result {
        Ok(record) => record,
        Err(RunError::Filter {
            t,
            stream,
            index,
            source,
            mut partial,
        }) => {
            let estimates = std::mem::take(&mut partial.estimates);
            let steps = partial.steps;
            return Err(CaseError::Stopped {
                source: Box::new(RunError::Filter {
                    t,
                    stream,
                    index,
                    source,
                    partial,
                }),
                partial: Box::new(FilterRun {
                    estimates,
                    innovations: gps.take_innovations(),
                    steps,
                    ..FilterRun::default()
                }),
            });
        }
        Err(e) => return Err(e.into()),
    };
    Ok(FilterRun {
        estimates: record.estimates,
        innovations: gps.take_innovations(),
        wall_time_s: timing.total_s(),
        predict_time_s: timing.predict.as_secs_f64(),
        update_time_s: timing.update.as_secs_f64(),
        steps: record.steps,
        ..FilterRun::default()
    })
}

/// Smooths the run `filter` recorded (built with [`Scenario::smoother`] on, or told
/// [`fusekit::Smoother::record_history`]) and stores the smoothed estimates, on the run's
/// estimate grid, in [`FilterRun::smoothed`].
pub fn smooth_flight<F: Smoother<NX, NE>>(
    filter: &F,
    run: &mut FilterRun,
) -> Result<(), CaseError> {
    let started = Instant::now();
    run.smoothed = Some(smooth(filter, &run.estimates, TIME_TOLERANCE)?);
    run.smooth_time_s = started.elapsed().as_secs_f64();
    Ok(())
}

/// Flies `scenario`'s engine from `x̂₀` through `data`: the pad alignment when the
/// scenario has one, then the flight with GPS (fixes from the flight phase's start on;
/// with a pad, the fixes of the wait are left to the survey and counted in
/// [`FilterRun::gps_unused`]), recording every IMU step; then the smoother if the scenario
/// asks for it. Returns the filter at the end and the run. A GPS log whose times do not
/// increase throughout is refused before anything runs, naming the fix.
pub fn fly_filter(
    scenario: &Scenario,
    x0_hat: SVector<f64, NX>,
    data: &FlightData,
    observer: &mut dyn FlightObserver,
) -> Result<(InsEngine, FilterRun), CaseError> {
    let (mut filter, pad) = aligned_filter(scenario, x0_hat, data)?;
    let mut run = fly_flight_phase(scenario, &mut filter, data, pad, observer)?;
    if scenario.smoother && scenario.engine.has_smoother() {
        smooth_flight(&filter, &mut run)?;
    }
    Ok((filter, run))
}

/// `scenario`'s engine at `x̂₀` and `data`'s start, through the pad alignment if the
/// scenario has one: the filter at the flight phase's start, with [`on_the_pad`]'s report
/// and first fix.
fn aligned_filter(
    scenario: &Scenario,
    x0_hat: SVector<f64, NX>,
    data: &FlightData,
) -> Result<(InsEngine, (PadReport, usize)), CaseError> {
    let mut filter = scenario.build_filter_at(x0_hat, data.start)?;
    let pad = on_the_pad(scenario, &mut filter, data)?;
    Ok((filter, pad))
}

/// Flies `filter`, at the flight phase's start after [`on_the_pad`] (its report and the
/// index of the flight phase's first fix: `pad`), through `data`'s flight with GPS,
/// recording every IMU step; the run carries the pad's report and the fixes of the wait
/// left unused. A fix's place in an error is its index in the whole log.
pub(crate) fn fly_flight_phase<F: Filter<NX, NE, NU>>(
    scenario: &Scenario,
    filter: &mut F,
    data: &FlightData,
    (pad, first): (PadReport, usize),
    observer: &mut dyn FlightObserver,
) -> Result<FilterRun, CaseError> {
    let mut run = run_flight(
        filter,
        data.imu,
        &data.gps.unwrap_or(&[])[first..],
        &scenario.gps_model(),
        data.end,
        Recording::Every(1),
        observer,
    )
    .map_err(|e| index_in_log(e, first))?;
    run.pad = pad;
    run.gps_unused = first;
    Ok(run)
}

/// Takes `filter` (at `data`'s start) through the pad alignment if `scenario` has one;
/// returns the pad's report and the index of the first GPS fix of the flight phase. A GPS
/// log whose times do not increase is refused first.
pub(crate) fn on_the_pad<F: Filter<NX, NE, NU>>(
    scenario: &Scenario,
    filter: &mut F,
    data: &FlightData,
) -> Result<(PadReport, usize), CaseError> {
    let fixes = data.gps.unwrap_or(&[]);
    check_fix_times(fixes)?;
    let pad = if scenario.pad.duration_s > 0.0 {
        check_at_rest(data.imu, data.start, data.ignition, &data.survey)?;
        align(
            filter,
            data.imu,
            &scenario.pad,
            &data.survey,
            scenario.sensors.gyro_noise_std,
            data.ignition,
        )?
    } else {
        PadReport::default()
    };
    Ok((pad, first_flight_fix(scenario, fixes, filter.time())))
}

/// The label of `engine`'s fixed-lag run in a comparison: "EKF + GPS + FL 2 s".
pub fn fixed_lag_label(engine: EngineKind, lag_s: f64) -> String {
    format!("{} + FL {lag_s} s", aided_label(engine))
}

/// Flies `scenario`'s engine from `x̂₀` through `data` as [`fly_filter`] does, smoothed
/// with a fixed lag of `lag_s` over the flight phase ([`FixedLagRecorder`]): at every IMU
/// step the estimate given every fix up to `lag_s` later — what a real-time user has one
/// lag late — and over the last lag the fixed-interval smoother's. Memory holds one to two
/// lags of record. Its wall time is the flight's, the lagged smoothing included.
pub fn fixed_lag_flight(
    scenario: &Scenario,
    lag_s: f64,
    x0_hat: SVector<f64, NX>,
    data: &FlightData,
    observer: &mut dyn FlightObserver,
) -> Result<FilterRun, CaseError> {
    let (filter, pad) = aligned_filter(scenario, x0_hat, data)?;
    let started = Instant::now();
    let mut recorder = FixedLagRecorder::new(FixedLag::new(filter, lag_s)?);
    let mut run = fly_flight_phase(scenario, &mut recorder, data, pad, observer)?;
    run.estimates = on_grid(&recorder.finish()?, &run.estimates, TIME_TOLERANCE)?;
    run.wall_time_s = started.elapsed().as_secs_f64();
    Ok(run)
}

/// The index of the first fix of the flight phase, which starts at `from`: with a pad,
/// the fixes of the wait are left out (its position comes from the survey); without one,
/// any fix before `from` is out of the run's span and refused by the runner.
fn first_flight_fix(scenario: &Scenario, fixes: &[GpsFix], from: f64) -> usize {
    if scenario.pad.duration_s > 0.0 {
        fixes.partition_point(|f| f.t < from - TIME_TOLERANCE)
    } else {
        0
    }
}

/// The label of the iterated smoother's run in a comparison.
pub const ITERATED_LABEL: &str = "GPS + IEKS";

/// Smooths the flight phase of `data` by Gauss–Newton ([`iterated_smooth`]) with
/// `scenario`'s model, noise and gate, from `prior`: the estimate at the flight phase's
/// start (the initial estimate from a cold start; a filter's after its pad alignment),
/// and returns it as a run on the estimates of `grid` (a filter's run of the same data).
/// Its wall time is the whole iteration's; [`FilterRun::iterated`] says how it went.
pub fn iterated_flight(
    scenario: &Scenario,
    settings: &IteratedSmoothing,
    prior: &Estimate,
    data: &FlightData,
    grid: &[Estimate],
) -> Result<FilterRun, CaseError> {
    let pass = scenario
        .builder(prior.x, prior.t)
        .initial(prior.x, prior.p)
        .nominal_pass()?;
    iterated_flight_from(scenario, settings, pass, data, grid)
}

/// [`iterated_flight`] from a pass built elsewhere (its prior at its time; another
/// transition's Jacobians, say), with `scenario`'s GPS model and gate.
pub fn iterated_flight_from(
    scenario: &Scenario,
    settings: &IteratedSmoothing,
    mut pass: NominalPass<Continuous<Ins>, InsSpace, NX, NE, NU>,
    data: &FlightData,
    grid: &[Estimate],
) -> Result<FilterRun, CaseError> {
    let from = pass.time();
    let fixes = data.gps.unwrap_or(&[]);
    check_fix_times(fixes)?;
    let first = first_flight_fix(scenario, fixes, from);
    let fixes = &fixes[first..];
    let started = Instant::now();
    let inputs = imu_inputs(data.imu).map_err(RunError::<NX, NE>::from)?;
    let mut gps = Stream::new(
        GPS_STREAM,
        scenario.gps_model(),
        fixes.iter().map(|f| f.t).collect(),
        fixes.iter().map(gps_vector).collect(),
    )
    .map_err(RunError::<NX, NE>::from)?;
    let config = RunConfig::default()
        .with_until(Some(
            last_imu_time(data.imu, data.end, TIME_TOLERANCE).unwrap_or(from),
        ))
        .with_time_tolerance(TIME_TOLERANCE);
    let out = iterated_smooth(&mut pass, &inputs, &mut [&mut gps], &config, settings)
        .map_err(|e| index_in_log(CaseError::from(e), first))?;
    let estimates = on_grid(&out.estimates, grid, TIME_TOLERANCE)?;
    Ok(FilterRun {
        estimates,
        wall_time_s: started.elapsed().as_secs_f64(),
        steps: grid.len().saturating_sub(1),
        gps_unused: first,
        iterated: Some(IteratedReport {
            iterations: out.costs.len() - 1,
            passes: out.passes,
            cost: (
                out.costs[0],
                *out.costs.last().expect("the first pass's cost"),
            ),
            stop: out.stop,
        }),
        ..FilterRun::default()
    })
}

/// Refuses a GPS log whose times are not finite and strictly increasing, naming the first
/// offending fix by its index in the log and both times ([`RunError::InvalidSample`] of
/// the stream [`GPS_STREAM`]), before the filter does anything.
///
/// The runner checks the fixes it fuses, but not the pad wait's, which are only counted
/// (and split off by a search that assumes sorted times): a stale fix there would pass
/// unseen, and a flight fix stamped back into the wait would be lost without a word.
/// A fix stamped before its predecessor is an error rather than a counted rejection: in a
/// log it means a corrupt or mis-merged file, which the user must hear of; fusing it late
/// would need out-of-sequence retrodiction, and dropping it would hide the corruption
/// along with every later symptom of it.
fn check_fix_times(fixes: &[GpsFix]) -> Result<(), CaseError> {
    let mut previous = f64::NEG_INFINITY;
    for (index, fix) in fixes.iter().enumerate() {
        let what = if !fix.t.is_finite() {
            format!("time {} is not finite", fix.t)
        } else if fix.t <= previous {
            format!(
                "time {} s is not after the previous one, {previous} s",
                fix.t
            )
        } else {
            previous = fix.t;
            continue;
        };
        return Err(RunError::<NX, NE>::InvalidSample {
            stream: GPS_STREAM.to_string(),
            index,
            what,
        }
        .into());
    }
    Ok(())
}

/// `e` with a GPS sample index of the fixes from `first` on made an index into the whole
/// log, so that an error names the fix the user can find.
fn index_in_log(mut e: CaseError, first: usize) -> CaseError {
    let error = match &mut e {
        CaseError::Run(error) | CaseError::Stopped { source: error, .. } => error,
        _ => return e,
    };
    match &mut **error {
        RunError::Filter {
            stream: Some(stream),
            index,
            ..
        }
        | RunError::OutOfSpan { stream, index, .. }
        | RunError::InvalidSample { stream, index, .. }
            if stream == GPS_STREAM =>
        {
            *index += first
        }
        _ => {}
    }
    e
}

impl Scenario {
    /// Runs the configured engine on `case`, with GPS or unaided, from the scenario's
    /// initial estimate (at the first truth time, or `pad.duration_s` earlier for a pad
    /// alignment), and scores it against the truth. With [`Scenario::smoother`] the run
    /// also carries the smoothed estimates ([`FilterRun::smoothed`]).
    pub fn run(
        &self,
        case: &Rd08Case,
        with_gps: bool,
    ) -> Result<(FilterRun, RunMetrics), CaseError> {
        self.run_observed(case, with_gps, &mut ())
    }

    /// What a run of `case` flies through: its logs (GPS or not) and phases — from the
    /// first truth time, or a pad wait's start, to the last.
    ///
    /// Errors: no truth; with a pad alignment, a case not at rest at ignition or whose IMU
    /// log does not cover the wait.
    pub fn flight_data<'a>(
        &self,
        case: &'a Rd08Case,
        with_gps: bool,
    ) -> Result<FlightData<'a>, CaseError> {
        let (Some(first), Some(last), Some(x0)) = (
            case.flight.samples.first(),
            case.flight.samples.last(),
            case.truth.first(),
        ) else {
            return Err(CaseError::Sensors(SensorError::EmptyTruth));
        };
        let mut start = first.t;
        if self.pad.duration_s > 0.0 {
            if first.v_ned.norm() > 0.01 {
                return Err(CaseError::NotAtRest {
                    t: first.t,
                    speed: first.v_ned.norm(),
                });
            }
            // The wait must be in the log, to within one IMU interval.
            let needed = first.t - self.pad.duration_s;
            let interval = 1.0 / self.sensors.imu_rate_hz;
            let found = case.log.imu.iter().find(|s| s.t >= needed - 1e-9);
            let Some(found) = found.filter(|s| s.t <= needed + interval + 1e-9) else {
                return Err(CaseError::NoPadData {
                    wait: self.pad.duration_s,
                    needed,
                    first: case.log.imu.first().map_or(f64::NAN, |s| s.t),
                });
            };
            start = found.t;
        }
        let data = FlightData {
            imu: &case.log.imu,
            gps: with_gps.then_some(&case.log.gps[..]),
            start,
            ignition: first.t,
            end: last.t,
            survey: Survey::draw(x0, &self.pad, self.seed),
        };
        Ok(data)
    }

    /// [`Scenario::run`], reporting progress to `observer`.
    pub fn run_observed(
        &self,
        case: &Rd08Case,
        with_gps: bool,
        observer: &mut dyn FlightObserver,
    ) -> Result<(FilterRun, RunMetrics), CaseError> {
        let data = self.flight_data(case, with_gps)?;
        let x0 = case
            .truth
            .first()
            .ok_or(CaseError::Sensors(SensorError::EmptyTruth))?;
        let (_, run) = fly_filter(self, self.initial_estimate(x0), &data, observer)?;
        let off_grid = run
            .estimates
            .iter()
            .zip(&case.flight.samples)
            .find(|(e, s)| (e.t - s.t).abs() > 1e-6);
        if run.estimates.len() != case.truth.len() || off_grid.is_some() {
            return Err(CaseError::Misaligned {
                estimates: run.estimates.len(),
                truth: case.truth.len(),
            });
        }
        let metrics = run_metrics(&run, &case.truth, case.bias_sizes());
        Ok((run, metrics))
    }

    /// The comparison the RD-08 example and the `fusekit compare` command print: each of
    /// `engines` with GPS (labelled e.g. "EKF + GPS"), followed by its smoothed pass
    /// ("EKF + GPS + RTS", "UKF + GPS + URTS") when [`Scenario::smoother`] is on and its
    /// fixed-lag pass ("EKF + GPS + FL 2 s") when [`Scenario::fixed_lag_s`] is set, its
    /// boost/coast IMM ("EKF + GPS + IMM") when [`Scenario::imm`] is set — and,
    /// after the first engine's, the iterated smoother's ("GPS + IEKS", from that engine's
    /// estimate at the flight's start) when [`Scenario::iterated_smoother`] is set — then
    /// the first engine unaided ("INS only"), all from the same initial estimate on the
    /// same data.
    pub fn compare(
        &self,
        case: &Rd08Case,
        engines: &[EngineKind],
        observer: &mut dyn FlightObserver,
    ) -> Result<Vec<NamedRun>, CaseError> {
        let span = |s: Option<&TruthSample>| s.map_or(f64::NAN, |s| s.t);
        let (t0, t1) = (
            span(case.flight.samples.first()),
            span(case.flight.samples.last()),
        );
        let mut out = Vec::with_capacity(2 * engines.len() + 2);
        let named = |label: String, run: FilterRun| {
            let metrics = run_metrics(&run, &case.truth, case.bias_sizes());
            NamedRun {
                label,
                run,
                metrics,
                note: None,
            }
        };
        for (i, &engine) in engines.iter().enumerate() {
            let label = aided_label(engine);
            observer.started(&label, t0, t1);
            let scenario = Scenario {
                engine,
                ..self.clone()
            };
            let (run, metrics) = scenario.run_observed(case, true, observer)?;
            let smoothed = run.smoothed_run();
            let iterated = match (i, &self.iterated_smoother) {
                (0, Some(settings)) => {
                    // From the first engine's estimate at the flight phase's start.
                    observer.started(ITERATED_LABEL, t0, t1);
                    let data = self.flight_data(case, true)?;
                    let prior = run.estimates.first().ok_or(CaseError::Misaligned {
                        estimates: 0,
                        truth: case.truth.len(),
                    })?;
                    Some(iterated_flight(
                        self,
                        settings,
                        prior,
                        &data,
                        &run.estimates,
                    )?)
                }
                _ => None,
            };
            let smoothing = self.smoother || self.fixed_lag_s.is_some();
            let note = (smoothing && !engine.has_smoother())
                .then(|| "no smoother: the particle filter has none".to_string());
            out.push(NamedRun {
                label,
                run,
                metrics,
                note,
            });
            let smoothed = smoothed.zip(smoothed_label(engine));
            out.extend(smoothed.map(|(s, label)| named(label, s)));
            // The extra rows fly the same data from the same initial estimate.
            let data = scenario.flight_data(case, true)?;
            let x0_hat = scenario.initial_estimate(
                case.truth
                    .first()
                    .ok_or(CaseError::Sensors(SensorError::EmptyTruth))?,
            );
            if let (Some(lag), true) = (self.fixed_lag_s, engine.has_smoother()) {
                let label = fixed_lag_label(engine, lag);
                observer.started(&label, t0, t1);
                let lagged = fixed_lag_flight(&scenario, lag, x0_hat, &data, observer)?;
                out.push(named(label, lagged));
            }
            if let Some(modes) = &self.imm {
                let label = imm_label(engine);
                observer.started(&label, t0, t1);
                let (run, probabilities) = imm_flight(&scenario, modes, x0_hat, &data, observer)?;
                let mut row = named(label, run);
                row.note = Some(imm_note(&probabilities, data.ignition));
                out.push(row);
            }
            out.extend(iterated.map(|r| named(ITERATED_LABEL.to_string(), r)));
        }
        if let Some(&first) = engines.first() {
            observer.started(UNAIDED_LABEL, t0, t1);
            let scenario = Scenario {
                engine: first,
                smoother: false,
                ..self.clone()
            };
            let (run, metrics) = scenario.run_observed(case, false, observer)?;
            out.push(NamedRun {
                label: UNAIDED_LABEL.to_string(),
                run,
                metrics,
                note: None,
            });
        }
        Ok(out)
    }
}

/// One labelled run of a comparison.
#[derive(Debug, Clone)]
pub struct NamedRun {
    /// Its label (a table column, a legend entry, a file-name stem).
    pub label: String,
    /// What the filter produced.
    pub run: FilterRun,
    /// Its scores against the truth.
    pub metrics: RunMetrics,
    /// What the table says of it beneath (e.g. that a smoother asked for does not exist).
    pub note: Option<String>,
}

impl NamedRun {
    /// The label as a file-name stem ([`label_stem`]).
    pub fn stem(&self) -> String {
        label_stem(&self.label)
    }
}

/// The label of `engine`'s GPS-aided run in a comparison: "EKF + GPS".
pub fn aided_label(engine: EngineKind) -> String {
    format!("{} + GPS", engine.name().to_uppercase())
}

/// The label of `engine`'s smoothed run in a comparison: "EKF + GPS + RTS" (none for an
/// engine without a smoother).
pub fn smoothed_label(engine: EngineKind) -> Option<String> {
    let smoother = engine.smoother_name()?;
    Some(format!("{} + {smoother}", aided_label(engine)))
}

/// A run label as a file-name stem: "EKF + GPS" → "ekf_gps".
pub fn label_stem(label: &str) -> String {
    label.to_lowercase().replace(" + ", "_").replace(' ', "_")
}
