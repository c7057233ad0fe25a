//! Beyond the paper: pre-launch alignment on the pad.
//!
//! A real rocket waits on the rail before ignition. During that wait the truth is static,
//! the same IMU runs, and the filter can fuse two pseudo-measurements for free: zero
//! velocity, and the surveyed pad position. This levels the attitude (the accelerometers
//! see gravity) and calibrates the gyro and accelerometer biases that are observable while
//! static, before the flight starts — against the paper's cold start at ignition.
//!
//! What stays unobservable on a static pad with only those two: the heading (these gyros
//! cannot sense Earth rate: their bias, 0.78 °/s, is 190 times larger), the gyro bias about
//! the local vertical (it only turns the heading), and the accelerometer bias along the
//! gravity direction against a tilt — the rocket points 85° up, so the vertical is nearly
//! the body x (roll) axis. Over a 60 s wait that roll-axis gyro bias turns the heading by
//! tens of degrees, and the EKF's linearisation, far outside its small-angle regime, then
//! believes in a heading it has not observed.
//!
//! A rocket on a rail knows one more thing: the rail's surveyed azimuth and elevation,
//! i.e. its attitude up to the roll about the rail. [`PadAlignment::attitude_sigma_deg`]
//! fuses that as a third pseudo-measurement ([`RailAttitude`]), which makes the heading
//! and the roll-axis gyro bias observable on the pad (0 turns it off).

use fusekit::manifold::{quat_conj, quat_log, quat_mul};
use fusekit::{Filter, FilterError, MeasurementModel, Scalar};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector4};
use serde::{Deserialize, Serialize};

use crate::earth::{dcm_body_to_ned, earth_rate_ned, normal_gravity, radii};
use crate::ins::{quaternion, Gps, NE, NU, NX};
use crate::rocket::TruthSample;
use crate::scenario::{imu_input, imu_intervals};
use crate::sensors::ImuSample;

/// The pre-launch phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PadAlignment {
    /// How long the rocket waits on the pad before ignition (s); 0 is the paper's cold start.
    pub duration_s: f64,
    /// Rate of the pseudo-measurements (Hz).
    pub rate_hz: f64,
    /// 1σ of the zero-velocity pseudo-measurement (m/s): what rail vibration and wind
    /// leave of "static".
    pub zero_velocity_sigma: f64,
    /// 1σ of the surveyed pad position, per axis (m).
    pub position_sigma_m: f64,
    /// 1σ of the surveyed rail attitude, per axis (deg); 0 fuses no attitude.
    pub attitude_sigma_deg: f64,
}

impl Default for PadAlignment {
    /// Off (the paper's cold start); with a `duration_s`: 10 Hz, 0.01 m/s, 1 m, 1°.
    fn default() -> Self {
        Self {
            duration_s: 0.0,
            rate_hz: 10.0,
            zero_velocity_sigma: 0.01,
            position_sigma_m: 1.0,
            attitude_sigma_deg: 1.0,
        }
    }
}

impl PadAlignment {
    /// Checks the values: a finite wait ≥ 0, and (for a wait) a positive rate and σs.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !(self.duration_s.is_finite() && self.duration_s >= 0.0) {
            return Err(format!("pad.duration_s = {} must be ≥ 0", self.duration_s));
        }
        if !(self.attitude_sigma_deg.is_finite() && self.attitude_sigma_deg >= 0.0) {
            return Err(format!(
                "pad.attitude_sigma_deg = {} must be ≥ 0",
                self.attitude_sigma_deg
            ));
        }
        if self.duration_s > 0.0
            && !(positive(self.rate_hz)
                && positive(self.zero_velocity_sigma)
                && positive(self.position_sigma_m))
        {
            return Err(format!(
                "pad: rate_hz = {}, zero_velocity_sigma = {}, position_sigma_m = {} must be positive",
                self.rate_hz, self.zero_velocity_sigma, self.position_sigma_m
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
    let n = (duration_s * rate_hz).round() as usize;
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
    /// Pseudo-measurement epochs fused (each one zero-velocity, one position and, if
    /// configured, one rail-attitude update).
    pub updates: usize,
    /// Of them, rejected by the gate.
    pub rejected: usize,
}

/// Runs `filter` through the IMU samples before `t_ignition`, fusing zero velocity, the
/// pad position `site = (lat, lon, h)` and (if configured) the rail attitude `q_rail` at
/// the configured rate. Leaves the filter at `t_ignition`.
pub fn align<F: Filter<NX, NE, NU>>(
    filter: &mut F,
    imu: &[ImuSample],
    pad: &PadAlignment,
    (site, q_rail): (&Vector3<f64>, &Vector4<f64>),
    t_ignition: f64,
) -> Result<PadReport, FilterError> {
    let zupt = ZeroVelocity {
        sigma: pad.zero_velocity_sigma,
    };
    let rail = (pad.attitude_sigma_deg > 0.0).then(|| RailAttitude {
        q_rail: *q_rail,
        sigma: pad.attitude_sigma_deg.to_radians(),
    });
    let fix = known_position(site[0], site[2], pad.position_sigma_m);
    let every = (1.0 / pad.rate_hz).max(0.0);
    let mut next = filter.time() + every;
    let mut report = PadReport::default();
    for (a, b) in imu_intervals(imu, filter.time(), t_ignition) {
        filter.predict_to(&imu_input(a, b), b.t)?;
        if b.t + 1e-9 >= next {
            next += every;
            let v = filter.update(&zupt, &Vector3::zeros())?;
            let p = filter.update(&fix, site)?;
            report.updates += 1;
            report.rejected += usize::from(!v.accepted) + usize::from(!p.accepted);
            if let Some(rail) = &rail {
                let a = filter.update(rail, &Vector3::zeros())?;
                report.rejected += usize::from(!a.accepted);
            }
        }
    }
    Ok(report)
}
