//! A simulated or logged RD-08 case: the 6-DOF truth, the IMU and GPS logs, and the true
//! 16-states on the truth grid.

use nalgebra::{SVector, Vector3};

use fusekit::FilterError;

use crate::ins::{NE, NX};
use crate::rd08::config::Scenario;
use crate::rd08::pad::pad_truth;
use crate::rocket::{Rocket, SimConfig, SimError, Trajectory, TruthSample};
use crate::sensors::{simulate_sensors, GpsFix, ImuSample, SensorError, SensorLog};

/// A simulated RD-08 case: the flight, its sensor log, and the true 16-states on the
/// truth grid.
#[derive(Debug, Clone)]
pub struct Rd08Case {
    /// The 6-DOF truth.
    pub flight: Trajectory,
    /// IMU and GPS data, with the sensors' true biases.
    pub log: SensorLog,
    /// The true 16-state at each truth sample (biases: the sensors' constants).
    pub truth: Vec<SVector<f64, NX>>,
}

impl Rd08Case {
    /// A case from logs: a truth trajectory, IMU and GPS data, and the sensors' true
    /// constant biases (`gyro`, `accel`). The case covers the IMU samples inside the truth's
    /// span; the truth is kept at those IMU times only, so each estimate has its true
    /// state ([`CaseError::TruthGrid`] if one is missing). IMU samples before the truth
    /// starts are kept for a pad alignment ([`Scenario::pad`]).
    pub fn from_logs(
        truth: &[TruthSample],
        imu: &[ImuSample],
        gps: Vec<GpsFix>,
        (gyro_bias, accel_bias): (Vector3<f64>, Vector3<f64>),
    ) -> Result<Self, CaseError> {
        const TOL: f64 = 1e-6;
        let (Some(first), Some(last)) = (truth.first(), truth.last()) else {
            return Err(CaseError::Sensors(SensorError::EmptyTruth));
        };
        let kept: Vec<ImuSample> = imu
            .iter()
            .filter(|s| s.t <= last.t + TOL)
            .copied()
            .collect();
        let mut samples = Vec::with_capacity(kept.len());
        let mut k = 0;
        for s in kept.iter().filter(|s| s.t >= first.t - TOL) {
            while k < truth.len() && truth[k].t < s.t - TOL {
                k += 1;
            }
            match truth.get(k) {
                // Snapped to the IMU time: estimates and truth then share one grid.
                Some(x) if (x.t - s.t).abs() <= TOL => samples.push(TruthSample { t: s.t, ..*x }),
                _ => return Err(CaseError::TruthGrid { t: s.t }),
            }
        }
        let states = truth_states(&samples, &gyro_bias, &accel_bias);
        Ok(Rd08Case {
            flight: Trajectory { samples },
            log: SensorLog {
                imu: kept,
                gps,
                true_gyro_bias: gyro_bias,
                true_accel_bias: accel_bias,
                // A log read back: its saturation is the reader's to report.
                saturated: 0,
            },
            truth: states,
        })
    }

    /// The true biases `[gx, gy, gz, ax, ay, az]`.
    pub fn bias_sizes(&self) -> [f64; 6] {
        let (g, a) = (self.log.true_gyro_bias, self.log.true_accel_bias);
        [g[0], g[1], g[2], a[0], a[1], a[2]]
    }
}

/// Why a case could not be simulated or run.
#[derive(Debug, thiserror::Error)]
pub enum CaseError {
    /// The flight simulation failed.
    #[error("flight simulation: {0}")]
    Sim(#[from] SimError),
    /// The sensor simulation failed.
    #[error("sensor simulation: {0}")]
    Sensors(#[from] SensorError),
    /// A filter step failed.
    #[error("filter: {0}")]
    Filter(#[from] FilterError),
    /// A pad alignment was asked for, but the vehicle is not at rest at the first truth
    /// sample (ignition).
    #[error("pad alignment needs the vehicle at rest at ignition, but at t = {t} s it moves at {speed} m/s")]
    NotAtRest {
        /// The first truth time (s).
        t: f64,
        /// Its speed (m/s).
        speed: f64,
    },
    /// The runner refused the streams, or the pad alignment stopped on a filter error
    /// (with the time, the stream and the sample).
    #[error("{0}")]
    Run(Box<fusekit::run::RunError<NX, NE>>),
    /// The flight stopped on a filter error ([`fusekit::run::RunError::Filter`]: the time,
    /// the stream and the sample); `partial` holds what the run computed until then.
    #[error("{source}")]
    Stopped {
        /// The runner's error.
        source: Box<fusekit::run::RunError<NX, NE>>,
        /// The estimates and innovations up to the failed step.
        partial: Box<crate::rd08::FilterRun>,
    },
    /// A pad alignment was asked for, but the IMU does not show the vehicle at rest over
    /// the wait.
    #[error(transparent)]
    ImuNotAtRest(#[from] crate::rd08::pad::ImuNotAtRest),
    /// A pad alignment was asked for, but the IMU log does not reach back far enough.
    #[error("pad alignment of {wait} s needs IMU data from t = {needed} s, but the log starts at t = {first} s")]
    NoPadData {
        /// The configured wait (s).
        wait: f64,
        /// When the data would have to start (s).
        needed: f64,
        /// When the IMU log starts (s).
        first: f64,
    },
    /// An IMU time inside the truth's span with no truth sample at it (within 1 µs).
    #[error("the truth has no sample at IMU time t = {t} s: the truth must be sampled on the IMU grid (or a finer one containing it)")]
    TruthGrid {
        /// The IMU time.
        t: f64,
    },
    /// The estimates do not line up with the truth grid.
    #[error("{estimates} estimates for {truth} truth samples")]
    Misaligned {
        /// Estimates recorded.
        estimates: usize,
        /// Truth samples.
        truth: usize,
    },
}

impl From<fusekit::run::RunError<NX, NE>> for CaseError {
    fn from(e: fusekit::run::RunError<NX, NE>) -> Self {
        CaseError::Run(Box::new(e))
    }
}

/// True 16-states of truth samples, with constant biases `bg`, `ba`.
pub fn truth_states(
    truth: &[TruthSample],
    bg: &Vector3<f64>,
    ba: &Vector3<f64>,
) -> Vec<SVector<f64, NX>> {
    truth
        .iter()
        .map(|s| {
            let mut x = SVector::<f64, NX>::zeros();
            x.fixed_rows_mut::<3>(0).copy_from(&s.v_ned);
            x[3] = s.lat;
            x[4] = s.lon;
            x[5] = s.h;
            x.fixed_rows_mut::<4>(6).copy_from(&s.q_nb);
            x.fixed_rows_mut::<3>(10).copy_from(bg);
            x.fixed_rows_mut::<3>(13).copy_from(ba);
            x
        })
        .collect()
}

impl Scenario {
    /// Flies `rocket` for the scenario's duration (1 ms RK4, 100 Hz truth).
    pub fn fly(&self, rocket: &Rocket) -> Result<Trajectory, SimError> {
        rocket.simulate(&SimConfig {
            duration: self.duration_s,
            ..SimConfig::default()
        })
    }

    /// Simulates the sensors on `flight` with the scenario's seed — and, with a pad wait
    /// ([`Scenario::pad`]), on the static truth before ignition too (the case's truth and
    /// estimates still start at ignition).
    pub fn sense(&self, flight: Trajectory) -> Result<Rd08Case, CaseError> {
        let first = flight
            .samples
            .first()
            .ok_or(CaseError::Sensors(SensorError::EmptyTruth))?;
        let log = if self.pad.duration_s > 0.0 {
            let mut truth = pad_truth(first, self.pad.duration_s, self.sensors.imu_rate_hz);
            truth.extend_from_slice(&flight.samples);
            simulate_sensors(&truth, &self.sensor_config())?
        } else {
            simulate_sensors(&flight.samples, &self.sensor_config())?
        };
        let truth = truth_states(&flight.samples, &log.true_gyro_bias, &log.true_accel_bias);
        Ok(Rd08Case { flight, log, truth })
    }
}
