//! Beyond the paper: pre-launch alignment on the pad.
//!
//! A real rocket waits on the rail before ignition. During that wait the truth is static,
//! the same IMU runs, and the filter can fuse what a static vehicle on a surveyed rail
//! knows — each pseudo-measurement with the error it really has:
//! - **zero velocity** ([`ZeroVelocity`]), every epoch: the vehicle does not move (its σ
//!   stands for rail vibration and wind);
//! - **zero angular rate** ([`ZeroRate`]), every epoch: the gyros read only their bias
//!   and the Earth's rotation, `ω_ib = b_g + C_bn ω_ie`, with their own white noise — so
//!   every gyro bias, the roll axis's included, becomes observable;
//! - **the surveyed pad position** ([`known_position`]) and **the rail attitude**
//!   ([`RailAttitude`]: the rail's azimuth and elevation fix the body x axis, the launch
//!   lugs the roll about it), fused *once* at the start: a survey's error is a constant, so
//!   fusing it again every epoch would pretend it averages out. Each run draws its own
//!   survey error ([`Survey::draw`]).
//!
//! What stays unobservable on a static pad without the rail attitude: the heading. These
//! gyros cannot sense the Earth's rotation (their bias, 0.78 °/s, is 190 times larger),
//! and with zero velocity alone the roll-axis gyro bias turns the heading freely — the
//! rocket points 85° up, so body x is nearly the local vertical.

use fusekit::manifold::{quat_conj, quat_exp, quat_log, quat_mul};
use fusekit::run::{run, MeasurementSource, Recording, RunConfig, RunError, Stream};
use fusekit::{Filter, MeasurementModel, Scalar};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector4};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::earth::{dcm_body_to_ned, earth_rate_ned, normal_gravity, radii};
use crate::ins::{quaternion, Gps, GYRO_BIAS, NE, NU, NX, POS};
use crate::rd08::imu::{imu_inputs, last_imu_time};
use crate::rocket::TruthSample;
use crate::sensors::ImuSample;

/// The longest pad wait accepted (s): one hour, so that the simulated IMU log stays in
/// memory.
pub const MAX_PAD_S: f64 = 3600.0;

/// The pre-launch phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct PadAlignment {
    /// How long the rocket waits on the pad before ignition (s); 0 is the paper's cold
    /// start. At most [`MAX_PAD_S`].
    pub duration_s: f64,
    /// Rate of the zero-velocity and zero-rate pseudo-measurements (Hz).
    pub rate_hz: f64,
    /// 1σ of the zero-velocity pseudo-measurement (m/s): what rail vibration and wind
    /// leave of "static".
    pub zero_velocity_sigma: f64,
    /// Fuse the zero-rate pseudo-measurement (σ: the gyros' own white noise).
    pub zero_rate: bool,
    /// 1σ of the surveyed pad position, per axis (m); 0 fuses no position.
    pub position_sigma_m: f64,
    /// 1σ of the surveyed rail attitude, per axis (deg); 0 fuses no attitude.
    pub attitude_sigma_deg: f64,
}

fusekit::with_setters!(PadAlignment {
    /// Sets [`PadAlignment::duration_s`].
    with_duration_s => duration_s: f64,
    /// Sets [`PadAlignment::rate_hz`].
    with_rate_hz => rate_hz: f64,
    /// Sets [`PadAlignment::zero_velocity_sigma`].
    with_zero_velocity_sigma => zero_velocity_sigma: f64,
    /// Sets [`PadAlignment::zero_rate`].
    with_zero_rate => zero_rate: bool,
    /// Sets [`PadAlignment::position_sigma_m`].
    with_position_sigma_m => position_sigma_m: f64,
    /// Sets [`PadAlignment::attitude_sigma_deg`].
    with_attitude_sigma_deg => attitude_sigma_deg: f64,
});

impl Default for PadAlignment {
    /// Off (the paper's cold start); with a `duration_s`: 10 Hz, 0.01 m/s, zero rate on,
    /// a 1 m position and a 1° attitude survey.
    fn default() -> Self {
        Self {
            duration_s: 0.0,
            rate_hz: 10.0,
            zero_velocity_sigma: 0.01,
            zero_rate: true,
            position_sigma_m: 1.0,
            attitude_sigma_deg: 1.0,
        }
    }
}

impl PadAlignment {
    /// Checks the values: a wait in `[0, MAX_PAD_S]`, a positive rate and zero-velocity σ,
    /// survey σs ≥ 0.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        if !(non_negative(self.duration_s) && self.duration_s <= MAX_PAD_S) {
            return Err(format!(
                "pad.duration_s = {} must be in [0, {MAX_PAD_S}] s",
                self.duration_s
            ));
        }
        if !(non_negative(self.position_sigma_m) && non_negative(self.attitude_sigma_deg)) {
            return Err(format!(
                "pad: position_sigma_m = {}, attitude_sigma_deg = {} must be ≥ 0",
                self.position_sigma_m, self.attitude_sigma_deg
            ));
        }
        if self.duration_s > 0.0 && !(positive(self.rate_hz) && positive(self.zero_velocity_sigma))
        {
            return Err(format!(
                "pad: rate_hz = {}, zero_velocity_sigma = {} must be positive",
                self.rate_hz, self.zero_velocity_sigma
            ));
        }
        Ok(())
    }
}

/// The zero-velocity pseudo-measurement `z = v_NED = 0`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ZeroVelocity {
    /// 1σ per axis (m/s).
    pub sigma: f64,
}

impl MeasurementModel<NX, 3> for ZeroVelocity {
    fn measure<S: Scalar>(&self, x: &SVector<S, NX>) -> SVector<S, 3> {
        Vector3::new(x[0], x[1], x[2])
    }

    fn noise(&self) -> SMatrix<f64, 3, 3> {
        Matrix3::identity() * self.sigma.powi(2)
    }
}

/// The zero-angular-rate pseudo-measurement of a static vehicle: the gyro sample `z`
/// against `h(x) = b_g + C_bn(q) ω_ie^n` (no rotation relative to the Earth, no transport
/// rate at rest).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ZeroRate {
    /// The Earth's rotation in NED at the pad (rad/s).
    pub earth_rate_ned: Vector3<f64>,
    /// The gyros' white noise, 1σ per axis (rad/s).
    pub sigma: [f64; 3],
}

impl MeasurementModel<NX, 3> for ZeroRate {
    fn measure<S: Scalar>(&self, x: &SVector<S, NX>) -> SVector<S, 3> {
        let c_bn = dcm_body_to_ned(&quaternion(x)).transpose();
        let bias = Vector3::new(x[GYRO_BIAS], x[GYRO_BIAS + 1], x[GYRO_BIAS + 2]);
        bias + c_bn * self.earth_rate_ned.map(S::from_f64)
    }

    fn noise(&self) -> SMatrix<f64, 3, 3> {
        Matrix3::from_diagonal(&Vector3::from(self.sigma).map(|s| s * s))
    }
}

/// The rail attitude pseudo-measurement: `h(x) = log(q_rail* ⊗ q(x))`, the rotation (body
/// axes) from the surveyed rail attitude to the estimate, measured as `z = 0`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RailAttitude {
    /// The surveyed body→NED quaternion of the vehicle on the rail.
    pub q_rail: Vector4<f64>,
    /// 1σ per axis (rad).
    pub sigma: f64,
}

impl MeasurementModel<NX, 3> for RailAttitude {
    fn measure<S: Scalar>(&self, x: &SVector<S, NX>) -> SVector<S, 3> {
        let rail = quat_conj(&self.q_rail.map(S::from_f64));
        quat_log(&quat_mul(&rail, &quaternion(x)))
    }

    fn noise(&self) -> SMatrix<f64, 3, 3> {
        Matrix3::identity() * self.sigma.powi(2)
    }
}

/// The surveyed position as a GPS-like fix with metre-level σ converted to radians at `lat`.
pub fn known_position(lat: f64, h: f64, sigma_m: f64) -> Gps {
    let (rn, rm) = radii(lat);
    Gps {
        sigma: [
            sigma_m / (rm + h),
            sigma_m / ((rn + h) * lat.cos()),
            sigma_m,
        ],
    }
}

/// What the pad's survey says: the pad position and the rail attitude, each with its
/// (constant) survey error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Survey {
    /// Surveyed latitude, longitude (rad) and height (m).
    pub site: Vector3<f64>,
    /// Surveyed body→NED quaternion on the rail.
    pub q_rail: Vector4<f64>,
}

impl Survey {
    /// The survey that says exactly `x`'s position and attitude (real data: what the
    /// surveyor measured; its error is unknown).
    pub fn of(x: &SVector<f64, NX>) -> Self {
        Survey {
            site: x.fixed_rows::<3>(POS).into_owned(),
            q_rail: quaternion(x),
        }
    }

    /// The survey of a vehicle whose true state is `x` (on the rail), with errors drawn
    /// from the configured σs: north, east, down in metres and a body-axes rotation, from
    /// a stream of their own seeded by `seed`.
    pub fn draw(x: &SVector<f64, NX>, pad: &PadAlignment, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5A4D_E7ED_0000_0000);
        let mut normal3 = || {
            let mut v = Vector3::zeros();
            for c in v.iter_mut() {
                *c = StandardNormal.sample(&mut rng);
            }
            v
        };
        let (dp, dtheta) = (
            normal3() * pad.position_sigma_m,
            normal3() * pad.attitude_sigma_deg.to_radians(),
        );
        let (lat, h) = (x[POS], x[POS + 2]);
        let (rn, rm) = radii(lat);
        Survey {
            site: Vector3::new(
                lat + dp[0] / (rm + h),
                x[POS + 1] + dp[1] / ((rn + h) * lat.cos()),
                h - dp[2],
            ),
            q_rail: quat_mul(&quaternion(x), &quat_exp(&dtheta)),
        }
    }
}

/// The truth of a static wait of `duration_s` before `first` (the flight's ignition
/// sample), at `rate_hz`, ending one sample before `first.t`: the vehicle at rest at
/// `first`'s position and attitude, its ideal IMU reading Earth rate and the reaction to
/// gravity.
pub fn pad_truth(first: &TruthSample, duration_s: f64, rate_hz: f64) -> Vec<TruthSample> {
    let c_bn = dcm_body_to_ned(&first.q_nb).transpose();
    let still = TruthSample {
        v_ned: Vector3::zeros(),
        omega_nb: Vector3::zeros(),
        f_b: c_bn * Vector3::new(0.0, 0.0, -normal_gravity(first.lat, first.h)),
        omega_ib: c_bn * earth_rate_ned(first.lat),
        thrust: 0.0,
        on_rail: true,
        ..*first
    };
    let n = (duration_s.clamp(0.0, MAX_PAD_S) * rate_hz).round() as usize;
    (0..n)
        .map(|k| TruthSample {
            t: first.t - (n - k) as f64 / rate_hz,
            ..still
        })
        .collect()
}

/// What the alignment did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PadReport {
    /// Pseudo-measurement epochs (each one zero-velocity and, if configured, one zero-rate
    /// update).
    pub updates: usize,
    /// Pseudo-measurements rejected by the gate (survey fixes included).
    pub rejected: usize,
}

/// How long each window of the at-rest check is (s).
const REST_WINDOW_S: f64 = 0.5;
/// Largest departure of a window's mean |f| from normal gravity on a vehicle at rest
/// (m/s²): far above the sensor noise and biases of Table 2 (‖b_a‖ ≈ 0.3 m/s²), far below
/// the thrust of a motor (RD-08: ≈ 10 g).
pub const REST_FORCE_TOLERANCE: f64 = 1.0;
/// Largest mean |ω| of a window on a vehicle at rest (rad/s, ≈ 11 °/s): above the gyro
/// biases and noise of Table 2 (‖b_g‖ ≈ 0.024 rad/s) with a wide margin for pad vibration.
pub const REST_RATE_LIMIT: f64 = 0.2;

/// The IMU does not show the vehicle at rest over a pad wait (a log without a pad wait,
/// e.g. one that starts at ignition).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("pad alignment of {wait} s assumes the vehicle at rest, but over the IMU samples from t = {t} s (sample {index}) the mean specific force is {specific_force:.3} m/s² (gravity: {gravity:.3}) and the mean rate {rate:.4} rad/s: the log has no pad wait there (set pad.duration_s = 0)")]
pub struct ImuNotAtRest {
    /// The configured wait (s).
    pub wait: f64,
    /// The first time of the window that moves (s).
    pub t: f64,
    /// The index of its first IMU sample.
    pub index: usize,
    /// The window's mean |f| (m/s²).
    pub specific_force: f64,
    /// The window's mean |ω| (rad/s).
    pub rate: f64,
    /// Normal gravity at the pad (m/s²).
    pub gravity: f64,
}

/// Checks that the IMU shows the vehicle at rest over `[from, to]`, the pad wait: the
/// mean |f| of every half-second window within [`REST_FORCE_TOLERANCE`] of normal gravity
/// at the `survey`'s site, and its mean |ω| below [`REST_RATE_LIMIT`]. The pad alignment's
/// zero-velocity pseudo-measurements assume it; a log that starts at ignition would
/// otherwise be aligned through powered flight.
pub fn check_at_rest(
    imu: &[ImuSample],
    from: f64,
    to: f64,
    survey: &Survey,
) -> Result<(), ImuNotAtRest> {
    const TOL: f64 = 1e-9;
    let gravity = normal_gravity(survey.site[0], survey.site[2]);
    let first = imu.partition_point(|s| s.t < from - TOL);
    let mut k = first;
    while k < imu.len() && imu[k].t <= to + TOL {
        let t = imu[k].t;
        let window: Vec<&ImuSample> = imu[k..]
            .iter()
            .take_while(|s| s.t < t + REST_WINDOW_S - TOL && s.t <= to + TOL)
            .collect();
        let n = window.len() as f64;
        let force = window.iter().map(|s| s.accel.norm()).sum::<f64>() / n;
        let rate = window.iter().map(|s| s.gyro.norm()).sum::<f64>() / n;
        let still = (force - gravity).abs() <= REST_FORCE_TOLERANCE && rate <= REST_RATE_LIMIT;
        if !still {
            return Err(ImuNotAtRest {
                wait: to - from,
                t,
                index: k,
                specific_force: force,
                rate,
                gravity,
            });
        }
        k += window.len();
    }
    Ok(())
}

/// Runs `filter` through the IMU samples up to `t_ignition` — through the framework's
/// runner, with the pad's pseudo-measurements as its streams: the `survey` fused once at
/// the start (position, then rail attitude, if their σ is set), then zero velocity and (if
/// configured) zero rate, with the gyro σs `gyro_sigma`, at the first IMU time of each
/// epoch of the configured rate. Leaves the filter at the last IMU time up to
/// `t_ignition` (within 1 ns).
pub fn align<F: Filter<NX, NE, NU>>(
    filter: &mut F,
    imu: &[ImuSample],
    pad: &PadAlignment,
    survey: &Survey,
    gyro_sigma: [f64; 3],
    t_ignition: f64,
) -> Result<PadReport, RunError<NX, NE>> {
    const TOL: f64 = 1e-9;
    let inputs = imu_inputs(imu)?;
    let start = filter.time();
    // The epochs: the first IMU time at or after each multiple of the epoch interval.
    let every = 1.0 / pad.rate_hz;
    let mut next = start + every;
    let (mut stamps, mut gyro) = (Vec::new(), Vec::new());
    for s in imu
        .iter()
        .filter(|s| s.t > start + TOL && s.t <= t_ignition + TOL)
    {
        if s.t + TOL >= next {
            // Past every epoch this sample reaches: a gap in the log does not leave a
            // backlog of epochs for the samples after it.
            while s.t + TOL >= next {
                next += every;
            }
            stamps.push(s.t);
            gyro.push(s.gyro);
        }
    }
    let until = last_imu_time(imu, t_ignition, TOL).unwrap_or(start);
    let position = known_position(survey.site[0], survey.site[2], pad.position_sigma_m);
    let mut position = Stream::new("pad position", position, vec![start], vec![survey.site])?;
    let rail = RailAttitude {
        q_rail: survey.q_rail,
        sigma: pad.attitude_sigma_deg.to_radians(),
    };
    let mut rail = Stream::new("rail attitude", rail, vec![start], vec![Vector3::zeros()])?;
    let zupt = ZeroVelocity {
        sigma: pad.zero_velocity_sigma,
    };
    let zeros = vec![Vector3::zeros(); stamps.len()];
    let mut zupt = Stream::new("zero velocity", zupt, stamps.clone(), zeros)?;
    let zaru = ZeroRate {
        earth_rate_ned: earth_rate_ned(survey.site[0]),
        sigma: gyro_sigma,
    };
    let mut zaru = Stream::new("zero rate", zaru, stamps, gyro)?;
    let mut streams: Vec<&mut dyn MeasurementSource<F, NX, NE, NU>> = Vec::new();
    if pad.position_sigma_m > 0.0 {
        streams.push(&mut position);
    }
    if pad.attitude_sigma_deg > 0.0 {
        streams.push(&mut rail);
    }
    streams.push(&mut zupt);
    if pad.zero_rate {
        streams.push(&mut zaru);
    }
    let config = RunConfig::default()
        .with_recording(Recording::Final)
        .with_until(Some(until))
        .with_time_tolerance(TOL);
    let record = run(filter, &inputs, &mut streams, &config, &mut ())?;
    let zupt_epochs = zupt.innovations().len();
    Ok(PadReport {
        updates: zupt_epochs,
        rejected: record.streams.iter().map(|s| s.rejected()).sum(),
    })
}
