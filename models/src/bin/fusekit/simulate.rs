//! `simulate` and `sense`: the commands that write logs.

use std::path::{Path, PathBuf};

use fusekit_models::io::{self, ReadOptions};
use fusekit_models::rd08::pad::pad_truth;
use fusekit_models::rocket::Rocket;
use fusekit_models::sensors::simulate_sensors;

use crate::console::{warn, Console};
use crate::progress::Progress;
use crate::{stage_scenario, Biases, Common, Result, SCENARIO_FILE};

/// The files a log-writing command writes.
fn log_names(with_truth: bool) -> Vec<String> {
    let logs: &[&str] = if with_truth {
        &["truth.csv", "imu.csv", "gps.csv"]
    } else {
        &["imu.csv", "gps.csv"]
    };
    logs.iter()
        .chain(&[SCENARIO_FILE])
        .map(|s| s.to_string())
        .collect()
}

/// A line on the IMU samples the full scale clipped, if any.
fn saturation_note(saturated: usize, total: usize) -> Option<String> {
    (saturated > 0).then(|| {
        format!(
            "fusekit: warning: {saturated} of {total} IMU samples saturated (clipped at the full scale of [sensors.full_scale])"
        )
    })
}

/// `fusekit simulate`.
pub fn simulate(
    duration: Option<f64>,
    biases: &Biases,
    common: &Common,
    console: &mut Console,
) -> Result<Vec<PathBuf>> {
    let scenario = common.scenario(|s| {
        biases.apply(s);
        if let Some(d) = duration {
            s.duration_s = d;
        }
    })?;
    let out = common.out_dir(&[], &log_names(true))?;
    let spinner = Progress::spinner("simulating the RD-08 flight (6-DOF, 1 ms RK4)");
    let flight = scenario.fly(&Rocket::rd08()?)?;
    spinner.finish_and_clear();
    let case = scenario.sense(flight)?;
    // With a pad wait the IMU starts before ignition: so does the truth written.
    let first = &case.flight.samples[0];
    let mut truth = pad_truth(first, scenario.pad.duration_s, scenario.sensors.imu_rate_hz);
    truth.extend_from_slice(&case.flight.samples);
    console.line(format_args!(
        "RD-08 flight: {:.2} s, {} truth samples, {} IMU samples, {} GPS fixes",
        case.flight.duration(),
        truth.len(),
        case.log.imu.len(),
        case.log.gps.len()
    ));
    if let Some(note) = saturation_note(case.log.saturated, case.log.imu.len()) {
        warn(note);
    }
    let staging = out.stage()?;
    let (imu, gps) = (&case.log.imu, &case.log.gps);
    let mut files = io::write_logs(staging.dir(), Some(&truth), imu, gps)?;
    files.push(stage_scenario(&staging, &scenario)?);
    staging.commit(&files, &[])
}

/// `fusekit sense`.
pub fn sense(
    truth: &Path,
    max_gap: f64,
    biases: &Biases,
    common: &Common,
    console: &mut Console,
) -> Result<Vec<PathBuf>> {
    let scenario = common.scenario(|s| biases.apply(s))?;
    let out = common.out_dir(&[truth], &log_names(false))?;
    let samples = io::read_truth(truth, ReadOptions::new(max_gap))?;
    let log = simulate_sensors(&samples, &scenario.sensor_config())?;
    let v3 = |v: &nalgebra::Vector3<f64>| format!("[{:.3e}, {:.3e}, {:.3e}]", v[0], v[1], v[2]);
    console.line(format_args!(
        "{}: {} truth samples → {} IMU samples, {} GPS fixes (seed {}, gyro bias {} rad/s, accel bias {} m/s²)",
        truth.display(),
        samples.len(),
        log.imu.len(),
        log.gps.len(),
        scenario.seed,
        v3(&log.true_gyro_bias),
        v3(&log.true_accel_bias)
    ));
    if let Some(note) = saturation_note(log.saturated, log.imu.len()) {
        warn(note);
    }
    let staging = out.stage()?;
    let mut files = io::write_logs(staging.dir(), None, &log.imu, &log.gps)?;
    files.push(stage_scenario(&staging, &scenario)?);
    staging.commit(&files, &[])
}
