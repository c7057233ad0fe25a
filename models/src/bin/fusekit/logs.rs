//! The IMU and GPS logs a filter reads, checked the same way by every command: the
//! parser's rules, the IMU's full scale, and GPS fixes that cover the IMU log — and the
//! file and line of a sample an error names.

use std::path::PathBuf;

use clap::Args;
use fusekit::run::RunError;
use fusekit_models::io::{self, Log, ReadOptions};
use fusekit_models::rd08::flight::GPS_STREAM;
use fusekit_models::rd08::{CaseError, Scenario};
use fusekit_models::sensors::{GpsFix, ImuSample};

use crate::console::warn;
use crate::{positive, Result};

/// Times within 1 ns are equal (logs written in decimal).
const TOL: f64 = 1e-9;

/// The IMU and GPS logs a filter reads.
#[derive(Args, Debug)]
pub struct LogArgs {
    /// IMU log (CSV).
    #[arg(long)]
    pub imu: PathBuf,
    /// GPS log (CSV); not needed with --no-gps.
    #[arg(long, required_unless_present = "no_gps")]
    pub gps: Option<PathBuf>,
    /// Ignore the GPS log (unaided INS); --gps is then not read.
    #[arg(long)]
    pub no_gps: bool,
    /// Largest gap allowed between IMU samples (s).
    #[arg(long, default_value_t = ReadOptions::IMU.max_gap_s, value_parser = positive)]
    pub max_imu_gap: f64,
    /// Largest GPS outage allowed (s): between fixes, and between the IMU log's ends and
    /// the first and last fix; shorter outages are coasted through.
    #[arg(long, default_value_t = ReadOptions::GPS.max_gap_s, value_parser = positive)]
    pub max_gps_gap: f64,
}

/// The logs as read and checked.
#[derive(Debug)]
pub struct FlightLogs {
    /// The IMU log.
    pub imu: Log<ImuSample>,
    /// The GPS log, unless `--no-gps`.
    pub gps: Option<Log<GpsFix>>,
}

impl LogArgs {
    /// The input files this command reads.
    pub fn inputs(&self) -> Vec<&std::path::Path> {
        let mut v = vec![self.imu.as_path()];
        if !self.no_gps {
            v.extend(self.gps.as_deref());
        }
        v
    }

    /// Reads and checks the logs against `scenario` (its IMU full scale), warning of
    /// samples at the full scale: a saturated IMU under-reports, which no filter can see.
    pub fn read(&self, scenario: &Scenario) -> Result<FlightLogs> {
        let imu = io::read_imu_log(&self.imu, ReadOptions::new(self.max_imu_gap))?;
        let saturated = io::check_full_scale(&imu, &scenario.sensors.full_scale)?;
        if saturated > 0 {
            warn(format_args!(
                "fusekit: warning: {}: {saturated} of {} IMU samples at the full scale (saturated) of [sensors.full_scale]",
                imu.path,
                imu.samples.len()
            ));
        }
        let gps = match (&self.gps, self.no_gps) {
            (Some(path), false) => {
                let gps = io::read_gps_log(path, ReadOptions::new(self.max_gps_gap))?;
                check_coverage(&imu, &gps, self.max_gps_gap)?;
                Some(gps)
            }
            _ => None,
        };
        Ok(FlightLogs { imu, gps })
    }
}

/// The GPS fixes lie within the IMU log's span and leave no outage longer than `max_gap`
/// at either end of it (the parser checks the gaps between fixes).
fn check_coverage(imu: &Log<ImuSample>, gps: &Log<GpsFix>, max_gap: f64) -> Result<()> {
    let (Some(first), Some(last)) = (imu.samples.first(), imu.samples.last()) else {
        return Ok(());
    };
    let (t0, t1) = (first.t, last.t);
    let outside: Vec<usize> = (0..gps.samples.len())
        .filter(|&k| gps.samples[k].t < t0 - TOL || gps.samples[k].t > t1 + TOL)
        .collect();
    if let Some(&k) = outside.first() {
        return Err(format!(
            "{}: fix at t = {} s lies outside the IMU log's span [{t0}, {t1}] s ({} of {} fixes do): trim the GPS log or shift its times",
            gps.at(k),
            gps.samples[k].t,
            outside.len(),
            gps.samples.len()
        )
        .into());
    }
    let (Some(g0), Some(g1)) = (gps.samples.first(), gps.samples.last()) else {
        return Ok(());
    };
    // Written so that the comparison is as tolerant as the parser's gap check.
    let slack = max_gap * (1.0 + 1e-9);
    if g0.t - t0 > slack {
        return Err(format!(
            "{}: the first fix at t = {} s leaves {} s of the IMU log (from t = {t0} s) without GPS, more than --max-gps-gap {max_gap} s",
            gps.at(0),
            g0.t,
            g0.t - t0
        )
        .into());
    }
    if t1 - g1.t > slack {
        return Err(format!(
            "{}: the last fix at t = {} s leaves {} s of the IMU log (to t = {t1} s) without GPS, more than --max-gps-gap {max_gap} s",
            gps.at(gps.samples.len() - 1),
            g1.t,
            t1 - g1.t
        )
        .into());
    }
    Ok(())
}

/// `error`'s message, followed by where in `logs` the sample it names sits, if any.
pub fn located(error: &CaseError, logs: &FlightLogs) -> String {
    match locate(error, &logs.imu, logs.gps.as_ref()) {
        Some(at) => format!("{error} ({at})"),
        None => error.to_string(),
    }
}

/// Where in the logs the sample an error names sits ("imu.csv:1234"), if it names one.
fn locate(error: &CaseError, imu: &Log<ImuSample>, gps: Option<&Log<GpsFix>>) -> Option<String> {
    let run_error = match error {
        CaseError::Run(e) | CaseError::Stopped { source: e, .. } => e,
        CaseError::ImuNotAtRest(e) => return Some(imu.at(e.index)),
        _ => return None,
    };
    let (stream, index) = match &**run_error {
        RunError::Filter { stream, index, .. } => (stream.as_deref(), *index),
        RunError::OutOfSpan { stream, index, .. }
        | RunError::InvalidSample { stream, index, .. } => (Some(stream.as_str()), *index),
        _ => return None,
    };
    match stream {
        // A predict over input step k holds the mean of IMU samples k and k + 1.
        None | Some("input") if index + 1 < imu.samples.len() => Some(format!(
            "the IMU samples held over that step: {} and line {}",
            imu.at(index),
            imu.lines[index + 1]
        )),
        None | Some("input") if index < imu.samples.len() => Some(imu.at(index)),
        Some(GPS_STREAM) => gps.filter(|g| index < g.samples.len()).map(|g| g.at(index)),
        _ => None,
    }
}
