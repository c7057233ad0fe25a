//! Sensor simulation from any trajectory: a 100 Hz IMU (gyro + accelerometer with white
//! noise and constant biases) and a 10 Hz GPS position receiver, per Table 2 of the paper.
//!
//! Input is anything implementing [`ImuTruth`] (the rocket's [`TruthSample`] does), given as
//! a time-ordered slice. Readings are taken on the grids `t₀ + k/rate`; when a grid instant
//! coincides with a truth sample (within 1 ns) that sample is used as is — so a 100 Hz truth
//! gives one IMU sample per truth sample, untouched — and otherwise the truth is linearly
//! interpolated between the two neighbouring samples (a documented resampling; the truth
//! should then be sampled finely enough for linear interpolation to be accurate).
//!
//! Models: `gyro = ω_ib + b_g + σ_g n`, `accel = f_b + b_a + σ_a n`, `gps = [φ, λ, h] + σ_gps n`
//! with `n ~ N(0, I)` independent per sample and axis, and `b_g`, `b_a` constant. Each IMU
//! axis then saturates: a reading beyond [`SensorConfig::full_scale`] is clipped to ±full
//! scale, as a real IMU's is, and [`SensorLog::saturated`] counts the samples clipped.
//!
//! Randomness is a [`ChaCha8Rng`] seeded with [`SensorConfig::seed`]; biases, IMU noise and
//! GPS noise use separate ChaCha streams, so changing the GPS rate does not change the IMU
//! noise sequence. Same config → identical log.

use crate::rocket::TruthSample;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// What a sensor simulation needs from one truth instant.
pub trait ImuTruth {
    /// Time (s).
    fn time(&self) -> f64;
    /// Geodetic latitude (rad), longitude (rad), ellipsoidal height (m).
    fn geodetic(&self) -> (f64, f64, f64);
    /// Specific force in body axes (m/s²).
    fn specific_force(&self) -> Vector3<f64>;
    /// Inertial angular rate `ω_ib^b` in body axes (rad/s).
    fn angular_rate(&self) -> Vector3<f64>;
}

impl ImuTruth for TruthSample {
    fn time(&self) -> f64 {
        self.t
    }
    fn geodetic(&self) -> (f64, f64, f64) {
        (self.lat, self.lon, self.h)
    }
    fn specific_force(&self) -> Vector3<f64> {
        self.f_b
    }
    fn angular_rate(&self) -> Vector3<f64> {
        self.omega_ib
    }
}

/// How the constant biases are chosen.
///
/// In a config file: `bias = { kind = "plus_sigma_multiple" }`, `{ kind = "random" }` or
/// `{ kind = "fixed", gyro = [..], accel = [..] }`; any other key is an error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", from = "BiasModelFile")]
#[non_exhaustive]
pub enum BiasModel {
    /// The paper's choice: `+k σ` on every axis (`k` = [`SensorConfig::bias_sigma_multiple`]).
    PlusSigmaMultiple,
    /// Drawn once per run from `N(0, (k σ)²)` per axis, with the seed.
    Random,
    /// Given values (gyro rad/s, accel m/s²).
    Fixed {
        /// Gyro bias (rad/s).
        gyro: [f64; 3],
        /// Accelerometer bias (m/s²).
        accel: [f64; 3],
    },
}

/// [`BiasModel`] as read from a file. serde ignores extra keys beside the tag of a unit
/// variant even with `deny_unknown_fields`; as (empty) struct variants they are refused.
#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
enum BiasModelFile {
    PlusSigmaMultiple {},
    Random {},
    Fixed { gyro: [f64; 3], accel: [f64; 3] },
}

impl From<BiasModelFile> for BiasModel {
    fn from(file: BiasModelFile) -> Self {
        match file {
            BiasModelFile::PlusSigmaMultiple {} => BiasModel::PlusSigmaMultiple,
            BiasModelFile::Random {} => BiasModel::Random,
            BiasModelFile::Fixed { gyro, accel } => BiasModel::Fixed { gyro, accel },
        }
    }
}

/// The IMU's measurement range per axis: a reading beyond it is clipped to ±full scale.
///
/// The defaults, ±2000 °/s and ±50 g, leave a wide margin over a sounding rocket's motion:
/// the simulated RD-08 flight peaks at about 0.55 rad/s (32 °/s, pitch axis) and 119 m/s²
/// (12 g, thrust axis).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct ImuFullScale {
    /// Gyro full scale, every axis (rad/s).
    pub gyro_rad_s: f64,
    /// Accelerometer full scale, every axis (m/s²).
    pub accel_m_s2: f64,
}

fusekit::with_setters!(ImuFullScale {
    /// Sets [`ImuFullScale::gyro_rad_s`].
    with_gyro_rad_s => gyro_rad_s: f64,
    /// Sets [`ImuFullScale::accel_m_s2`].
    with_accel_m_s2 => accel_m_s2: f64,
});

impl Default for ImuFullScale {
    /// ±2000 °/s (34.9 rad/s) and ±50 g (490.3325 m/s², standard gravity).
    fn default() -> Self {
        ImuFullScale {
            gyro_rad_s: 2000f64.to_radians(),
            accel_m_s2: 50.0 * 9.80665,
        }
    }
}

impl ImuFullScale {
    /// An error unless both full scales are positive and finite.
    pub fn validate(&self) -> Result<(), SensorError> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !ok(self.gyro_rad_s) {
            return Err(SensorError::Config {
                field: "full_scale.gyro_rad_s",
                reason: "must be finite and > 0",
            });
        }
        if !ok(self.accel_m_s2) {
            return Err(SensorError::Config {
                field: "full_scale.accel_m_s2",
                reason: "must be finite and > 0",
            });
        }
        Ok(())
    }
}

/// The highest IMU rate a config may ask for: beyond the output rate of any strapdown IMU,
/// and a bound on what a simulation allocates (10⁵ samples a second of flight).
pub const MAX_IMU_RATE_HZ: f64 = 1e5;

/// The highest GPS rate a config may ask for: beyond any receiver's fix rate.
pub const MAX_GPS_RATE_HZ: f64 = 1e3;

/// Sensor parameters. `Default` is the paper's Table 2.
///
/// The seed is not part of the serialised form: a scenario's top-level seed drives the
/// sensors (one seed per run), so a `seed` key here is an unknown-field error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct SensorConfig {
    /// IMU rate (Hz).
    pub imu_rate_hz: f64,
    /// GPS rate (Hz).
    pub gps_rate_hz: f64,
    /// Accelerometer white noise, 1σ per sample and axis (m/s²).
    pub accel_noise_std: [f64; 3],
    /// Gyro white noise, 1σ per sample and axis (rad/s).
    pub gyro_noise_std: [f64; 3],
    /// GPS white noise, 1σ: latitude (rad), longitude (rad), height (m).
    pub gps_noise_std: [f64; 3],
    /// Bias size in units of the per-sample noise σ (the paper: 5).
    pub bias_sigma_multiple: f64,
    /// How the biases are chosen.
    pub bias: BiasModel,
    /// The IMU's measurement range (readings beyond it are clipped).
    pub full_scale: ImuFullScale,
    /// RNG seed; not read from or written to a config file (see the type's docs).
    #[serde(skip)]
    pub seed: u64,
}

fusekit::with_setters!(SensorConfig {
    /// Sets [`SensorConfig::imu_rate_hz`].
    with_imu_rate_hz => imu_rate_hz: f64,
    /// Sets [`SensorConfig::gps_rate_hz`].
    with_gps_rate_hz => gps_rate_hz: f64,
    /// Sets [`SensorConfig::accel_noise_std`].
    with_accel_noise_std => accel_noise_std: [f64; 3],
    /// Sets [`SensorConfig::gyro_noise_std`].
    with_gyro_noise_std => gyro_noise_std: [f64; 3],
    /// Sets [`SensorConfig::gps_noise_std`].
    with_gps_noise_std => gps_noise_std: [f64; 3],
    /// Sets [`SensorConfig::bias_sigma_multiple`].
    with_bias_sigma_multiple => bias_sigma_multiple: f64,
    /// Sets [`SensorConfig::bias`].
    with_bias => bias: BiasModel,
    /// Sets [`SensorConfig::full_scale`].
    with_full_scale => full_scale: ImuFullScale,
    /// Sets [`SensorConfig::seed`].
    with_seed => seed: u64,
});

impl Default for SensorConfig {
    /// Table 2: σ_a = [0.03, 0.03, 0.044] m/s², σ_g = 0.1564 °/s, GPS [1e-4°, 1e-4°, 20 m],
    /// 100 Hz IMU, 10 Hz GPS, biases +5σ on every axis, the [`ImuFullScale`] default, seed 0.
    fn default() -> Self {
        let sg = 0.1564f64.to_radians();
        let sp = 0.0001f64.to_radians();
        SensorConfig {
            imu_rate_hz: 100.0,
            gps_rate_hz: 10.0,
            accel_noise_std: [0.03, 0.03, 0.044],
            gyro_noise_std: [sg, sg, sg],
            gps_noise_std: [sp, sp, 20.0],
            bias_sigma_multiple: 5.0,
            bias: BiasModel::PlusSigmaMultiple,
            full_scale: ImuFullScale::default(),
            seed: 0,
        }
    }
}

/// One IMU reading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuSample {
    /// Time (s).
    pub t: f64,
    /// Gyro: measured `ω_ib^b` (rad/s).
    pub gyro: Vector3<f64>,
    /// Accelerometer: measured specific force (m/s²).
    pub accel: Vector3<f64>,
}

/// One GPS position fix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GpsFix {
    /// Time (s).
    pub t: f64,
    /// Latitude (rad).
    pub lat: f64,
    /// Longitude (rad).
    pub lon: f64,
    /// Ellipsoidal height (m).
    pub h: f64,
}

/// Simulated sensor data and the true biases used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorLog {
    /// IMU readings at the IMU rate.
    pub imu: Vec<ImuSample>,
    /// GPS fixes at the GPS rate.
    pub gps: Vec<GpsFix>,
    /// The constant gyro bias (rad/s).
    pub true_gyro_bias: Vector3<f64>,
    /// The constant accelerometer bias (m/s²).
    pub true_accel_bias: Vector3<f64>,
    /// IMU samples with at least one axis clipped to its full scale.
    #[serde(default)]
    pub saturated: usize,
}

/// Why sensors could not be simulated.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SensorError {
    /// No truth samples.
    #[error("the truth trajectory is empty")]
    EmptyTruth,
    /// Truth times must strictly increase.
    #[error("truth time does not increase at sample {index} (t = {t} s)")]
    TimeNotIncreasing {
        /// Index of the offending sample.
        index: usize,
        /// Its time.
        t: f64,
    },
    /// A truth value is NaN or infinite.
    #[error("truth sample {index} has a non-finite value")]
    NonFinite {
        /// Index of the offending sample.
        index: usize,
    },
    /// A configuration value is out of range.
    #[error("sensor config `{field}` is invalid: {reason}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
}

/// Truth resampled at one instant.
struct Point {
    lla: Vector3<f64>,
    f: Vector3<f64>,
    w: Vector3<f64>,
}

fn point<T: ImuTruth>(s: &T) -> Point {
    let (lat, lon, h) = s.geodetic();
    Point {
        lla: Vector3::new(lat, lon, h),
        f: s.specific_force(),
        w: s.angular_rate(),
    }
}

/// Truth at time `t` (within the span); `hint` is a cursor that only moves forward.
fn resample<T: ImuTruth>(truth: &[T], t: f64, hint: &mut usize) -> Point {
    const TOL: f64 = 1e-9;
    while *hint + 1 < truth.len() && truth[*hint + 1].time() <= t + TOL {
        *hint += 1;
    }
    let a = &truth[*hint];
    if (a.time() - t).abs() <= TOL || *hint + 1 == truth.len() {
        return point(a);
    }
    let b = &truth[*hint + 1];
    let u = (t - a.time()) / (b.time() - a.time());
    let (pa, pb) = (point(a), point(b));
    Point {
        lla: pa.lla + (pb.lla - pa.lla) * u,
        f: pa.f + (pb.f - pa.f) * u,
        w: pa.w + (pb.w - pa.w) * u,
    }
}

fn normal3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    )
}

/// Times `t0 + k / rate` up to `t1` (inclusive within 1 ns).
fn grid(t0: f64, t1: f64, rate: f64) -> impl Iterator<Item = f64> {
    let n = ((t1 - t0) * rate + 1e-6).floor() as usize;
    (0..=n).map(move |k| t0 + k as f64 / rate)
}

impl SensorConfig {
    /// An error naming the first invalid value: a rate that is not positive and finite, a
    /// noise σ that is negative or not finite, a negative or non-finite
    /// `bias_sigma_multiple`, a non-finite fixed bias, or an invalid full scale.
    pub fn validate(&self) -> Result<(), SensorError> {
        let bad = |field, reason| Err(SensorError::Config { field, reason });
        if !(self.imu_rate_hz > 0.0 && self.imu_rate_hz <= MAX_IMU_RATE_HZ) {
            return bad("imu_rate_hz", "must be > 0 and <= 100000 (100 kHz)");
        }
        if !(self.gps_rate_hz > 0.0 && self.gps_rate_hz <= MAX_GPS_RATE_HZ) {
            return bad("gps_rate_hz", "must be > 0 and <= 1000 (1 kHz)");
        }
        let ok = |v: &[f64; 3]| v.iter().all(|x| x.is_finite() && *x >= 0.0);
        if !ok(&self.accel_noise_std) || !ok(&self.gyro_noise_std) || !ok(&self.gps_noise_std) {
            return bad("*_noise_std", "must be finite and >= 0");
        }
        if !(self.bias_sigma_multiple.is_finite() && self.bias_sigma_multiple >= 0.0) {
            return bad("bias_sigma_multiple", "must be finite and >= 0");
        }
        if let BiasModel::Fixed { gyro, accel } = &self.bias {
            if !gyro.iter().chain(accel).all(|x| x.is_finite()) {
                return bad("bias", "fixed biases must be finite");
            }
        }
        self.full_scale.validate()
    }

    /// The constant biases `(gyro rad/s, accel m/s²)` this configuration gives.
    pub fn biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        let k = self.bias_sigma_multiple;
        let sg = Vector3::from(self.gyro_noise_std) * k;
        let sa = Vector3::from(self.accel_noise_std) * k;
        match self.bias {
            BiasModel::PlusSigmaMultiple => (sg, sa),
            BiasModel::Random => {
                let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
                rng.set_stream(0);
                let g = normal3(&mut rng).component_mul(&sg);
                let a = normal3(&mut rng).component_mul(&sa);
                (g, a)
            }
            BiasModel::Fixed { gyro, accel } => (Vector3::from(gyro), Vector3::from(accel)),
        }
    }
}

/// Simulate the IMU and GPS over the span of `truth`.
///
/// ```
/// use fusekit_models::rocket::TruthSample;
/// use fusekit_models::sensors::{simulate_sensors, SensorConfig};
/// use nalgebra::{Vector3, Vector4};
/// let truth: Vec<TruthSample> = (0..=100)
///     .map(|k| TruthSample {
///         t: k as f64 * 0.01, lat: -0.4, lon: -0.8, h: 641.0,
///         v_ned: Vector3::zeros(), q_nb: Vector4::new(1.0, 0.0, 0.0, 0.0),
///         omega_nb: Vector3::zeros(), f_b: Vector3::new(0.0, 0.0, -9.79),
///         omega_ib: Vector3::zeros(), mach: 0.0, alpha: 0.0, mass: 1.0, thrust: 0.0,
///         on_rail: true,
///     })
///     .collect();
/// let log = simulate_sensors(&truth, &SensorConfig::default()).unwrap();
/// assert_eq!((log.imu.len(), log.gps.len()), (101, 11));
/// ```
pub fn simulate_sensors<T: ImuTruth>(
    truth: &[T],
    cfg: &SensorConfig,
) -> Result<SensorLog, SensorError> {
    cfg.validate()?;
    let first = truth.first().ok_or(SensorError::EmptyTruth)?;
    for (i, s) in truth.iter().enumerate() {
        let p = point(s);
        let finite = s.time().is_finite()
            && p.lla
                .iter()
                .chain(p.f.iter())
                .chain(p.w.iter())
                .all(|x| x.is_finite());
        if !finite {
            return Err(SensorError::NonFinite { index: i });
        }
        if i > 0 && s.time() <= truth[i - 1].time() {
            return Err(SensorError::TimeNotIncreasing {
                index: i,
                t: s.time(),
            });
        }
    }
    let (t0, t1) = (first.time(), truth[truth.len() - 1].time());
    let (bg, ba) = cfg.biases();
    let sg = Vector3::from(cfg.gyro_noise_std);
    let sa = Vector3::from(cfg.accel_noise_std);
    let sp = Vector3::from(cfg.gps_noise_std);

    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(1);
    let mut hint = 0;
    let mut saturated = 0;
    let (fs_g, fs_a) = (cfg.full_scale.gyro_rad_s, cfg.full_scale.accel_m_s2);
    let imu = grid(t0, t1, cfg.imu_rate_hz)
        .map(|t| {
            let p = resample(truth, t, &mut hint);
            let gyro = p.w + bg + normal3(&mut rng).component_mul(&sg);
            let accel = p.f + ba + normal3(&mut rng).component_mul(&sa);
            let clipped = gyro.amax() > fs_g || accel.amax() > fs_a;
            saturated += usize::from(clipped);
            ImuSample {
                t,
                gyro: gyro.map(|x| x.clamp(-fs_g, fs_g)),
                accel: accel.map(|x| x.clamp(-fs_a, fs_a)),
            }
        })
        .collect();

    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(2);
    let mut hint = 0;
    let gps = grid(t0, t1, cfg.gps_rate_hz)
        .map(|t| {
            let p = resample(truth, t, &mut hint);
            let m = p.lla + normal3(&mut rng).component_mul(&sp);
            GpsFix {
                t,
                lat: m[0],
                lon: m[1],
                h: m[2],
            }
        })
        .collect();

    Ok(SensorLog {
        imu,
        gps,
        true_gyro_bias: bg,
        true_accel_bias: ba,
        saturated,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A minimal truth type: the trait is all the simulator needs.
    #[derive(Clone, Copy)]
    struct Still {
        t: f64,
        lat: f64,
        h: f64,
    }

    impl ImuTruth for Still {
        fn time(&self) -> f64 {
            self.t
        }
        fn geodetic(&self) -> (f64, f64, f64) {
            (self.lat, -0.8, self.h)
        }
        fn specific_force(&self) -> Vector3<f64> {
            Vector3::new(0.1 * self.t, 0.0, -9.79)
        }
        fn angular_rate(&self) -> Vector3<f64> {
            Vector3::new(0.0, 0.01 * self.t, 0.0)
        }
    }

    fn still(n: usize, rate: f64) -> Vec<Still> {
        (0..n)
            .map(|k| {
                let t = k as f64 / rate;
                Still {
                    t,
                    lat: -0.405 + 1e-6 * t,
                    h: 641.0 + t,
                }
            })
            .collect()
    }

    fn stats(x: impl Iterator<Item = f64>) -> (f64, f64) {
        let v: Vec<f64> = x.collect();
        let n = v.len() as f64;
        let m = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|a| (a - m).powi(2)).sum::<f64>() / (n - 1.0);
        (m, var.sqrt())
    }

    #[test]
    fn noise_statistics_and_biases() {
        let truth = still(20_001, 100.0); // 200 s at 100 Hz
        let cfg = SensorConfig::default();
        let log = simulate_sensors(&truth, &cfg).unwrap();
        let n = log.imu.len() as f64;
        // Std of a sample std ≈ σ/√(2n) = 0.5 %; mean ± 4σ/√n. Bias = +5σ per axis.
        for i in 0..3 {
            let (m, s) = stats(
                log.imu
                    .iter()
                    .zip(&truth)
                    .map(|(m, t)| m.gyro[i] - t.angular_rate()[i]),
            );
            let sg = cfg.gyro_noise_std[i];
            assert!((s / sg - 1.0).abs() < 0.03, "gyro σ axis {i}: {s} vs {sg}");
            assert!(
                (m - 5.0 * sg).abs() < 4.0 * sg / n.sqrt(),
                "gyro bias axis {i}: {m}"
            );
            let (m, s) = stats(
                log.imu
                    .iter()
                    .zip(&truth)
                    .map(|(m, t)| m.accel[i] - t.specific_force()[i]),
            );
            let sa = cfg.accel_noise_std[i];
            assert!((s / sa - 1.0).abs() < 0.03, "accel σ axis {i}: {s} vs {sa}");
            assert!(
                (m - 5.0 * sa).abs() < 4.0 * sa / n.sqrt(),
                "accel bias axis {i}: {m}"
            );
        }
        assert_eq!(log.true_gyro_bias, Vector3::from(cfg.gyro_noise_std) * 5.0);
        assert!((log.true_accel_bias - Vector3::new(0.15, 0.15, 0.22)).norm() < 1e-15);
        // 0.1564 °/s in rad/s.
        assert!((cfg.gyro_noise_std[0] - 2.729_7e-3).abs() < 1e-7);
        // GPS: zero mean, σ as configured (2001 fixes: ± 3 % on σ is about 2σ of the estimate).
        let ng = log.gps.len() as f64;
        let (m, s) = stats(log.gps.iter().map(|g| g.h - (641.0 + g.t)));
        assert!((s / 20.0 - 1.0).abs() < 0.05, "gps h σ {s}");
        assert!(m.abs() < 4.0 * 20.0 / ng.sqrt());
        let (_, s) = stats(log.gps.iter().map(|g| g.lat - (-0.405 + 1e-6 * g.t)));
        assert!(
            (s / 0.0001f64.to_radians() - 1.0).abs() < 0.05,
            "gps lat σ {s}"
        );
        let (_, s) = stats(log.gps.iter().map(|g| g.lon + 0.8));
        assert!(
            (s / 0.0001f64.to_radians() - 1.0).abs() < 0.05,
            "gps lon σ {s}"
        );
        // Noise is white: lag-1 autocorrelation near zero (|ρ| < 4/√n).
        let e: Vec<f64> = log
            .imu
            .iter()
            .zip(&truth)
            .map(|(m, t)| m.accel[2] - t.specific_force()[2] - 0.22)
            .collect();
        let r1 =
            e.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / e.iter().map(|x| x * x).sum::<f64>();
        assert!(r1.abs() < 4.0 / n.sqrt(), "lag-1 autocorrelation {r1}");
    }

    #[test]
    fn rates_and_times() {
        let truth = still(1_001, 100.0); // 10 s
        let log = simulate_sensors(&truth, &SensorConfig::default()).unwrap();
        assert_eq!(log.imu.len(), 1_001);
        assert_eq!(log.gps.len(), 101);
        for (k, s) in log.imu.iter().enumerate() {
            assert!((s.t - k as f64 * 0.01).abs() < 1e-12);
        }
        for (k, g) in log.gps.iter().enumerate() {
            assert!((g.t - k as f64 * 0.1).abs() < 1e-12);
        }
        // A 200 Hz truth is resampled to 100 Hz: exactly every other sample (noise-free).
        let fine = still(2_001, 200.0);
        let cfg = SensorConfig {
            accel_noise_std: [0.0; 3],
            gyro_noise_std: [0.0; 3],
            gps_noise_std: [0.0; 3],
            ..SensorConfig::default()
        };
        let log = simulate_sensors(&fine, &cfg).unwrap();
        assert_eq!(log.imu.len(), 1_001);
        assert_eq!(log.imu[7].accel, fine[14].specific_force());
        // A 30 Hz truth is interpolated linearly (the test signals are linear: exact).
        let coarse = still(301, 30.0);
        let log = simulate_sensors(&coarse, &cfg).unwrap();
        assert_eq!(log.imu.len(), 1_001);
        let s = &log.imu[333];
        assert!((s.accel[0] - 0.1 * s.t).abs() < 1e-12 && (s.gyro[1] - 0.01 * s.t).abs() < 1e-12);
        assert!((log.gps[55].h - (641.0 + 5.5)).abs() < 1e-9);
    }

    #[test]
    fn seeds_and_bias_models() {
        let truth = still(501, 100.0);
        let a = simulate_sensors(&truth, &SensorConfig::default()).unwrap();
        let b = simulate_sensors(&truth, &SensorConfig::default()).unwrap();
        assert_eq!(a, b, "same seed, same log");
        let other = SensorConfig {
            seed: 1,
            ..SensorConfig::default()
        };
        let c = simulate_sensors(&truth, &other).unwrap();
        assert_ne!(a.imu, c.imu);
        assert_ne!(a.gps, c.gps);
        assert_eq!(
            a.true_gyro_bias, c.true_gyro_bias,
            "paper biases do not depend on the seed"
        );

        // Random biases: deterministic per seed, different across seeds, scale 5σ.
        let rnd = |seed| SensorConfig {
            bias: BiasModel::Random,
            seed,
            ..SensorConfig::default()
        };
        assert_eq!(rnd(3).biases(), rnd(3).biases());
        assert_ne!(rnd(3).biases(), rnd(4).biases());
        let cfg = SensorConfig::default();
        let mut z2 = Vec::new();
        for seed in 0..400 {
            let (g, acc) = rnd(seed).biases();
            for i in 0..3 {
                z2.push((g[i] / (5.0 * cfg.gyro_noise_std[i])).powi(2));
                z2.push((acc[i] / (5.0 * cfg.accel_noise_std[i])).powi(2));
            }
        }
        // Mean of 2400 χ²(1) values: 1 ± 4·√(2/2400).
        let mean = z2.iter().sum::<f64>() / z2.len() as f64;
        assert!(
            (mean - 1.0).abs() < 4.0 * (2.0 / 2400.0f64).sqrt(),
            "{mean}"
        );

        let fixed = SensorConfig {
            bias: BiasModel::Fixed {
                gyro: [0.01, -0.02, 0.0],
                accel: [0.0, 0.1, -0.3],
            },
            ..SensorConfig::default()
        };
        let log = simulate_sensors(&truth, &fixed).unwrap();
        assert_eq!(log.true_gyro_bias, Vector3::new(0.01, -0.02, 0.0));
        assert_eq!(log.true_accel_bias, Vector3::new(0.0, 0.1, -0.3));
        // Serde round trip of the config (TOML, the project's config format).
        let s = toml::to_string(&fixed).unwrap();
        let back: SensorConfig = toml::from_str(&s).unwrap();
        assert_eq!(back, fixed);
    }

    #[test]
    fn the_seed_is_not_part_of_the_config_file_and_unknown_keys_are_refused() {
        let cfg = SensorConfig {
            seed: 7,
            ..SensorConfig::default()
        };
        let text = toml::to_string(&cfg).unwrap();
        assert!(!text.contains("seed"), "{text}");
        assert!(text.contains("[full_scale]"), "{text}");
        let back: SensorConfig = toml::from_str(&text).unwrap();
        assert_eq!(back.seed, 0);
        assert_eq!(back, SensorConfig::default());
        for bad in [
            "seed = 5\n",
            "imu_rate = 100.0\n",
            "[full_scale]\ngyro = 1.0\n",
            "[bias]\nkind = \"random\"\nsize = 2.0\n",
            "[bias]\nkind = \"fixed\"\ngyro = [0.0, 0.0, 0.0]\naccel = [0.0, 0.0, 0.0]\nextra = 1\n",
        ] {
            let err = toml::from_str::<SensorConfig>(bad).unwrap_err().to_string();
            assert!(err.contains("unknown field"), "{bad:?} gave {err}");
        }
        let partial: SensorConfig = toml::from_str("[full_scale]\naccel_m_s2 = 160.0\n").unwrap();
        assert_eq!(partial.full_scale.accel_m_s2, 160.0);
        assert_eq!(partial.full_scale.gyro_rad_s, 2000f64.to_radians());
        // In a scenario, the sensors' seed is the scenario's: `[sensors] seed` is refused.
        let err = crate::rd08::Scenario::from_toml_str("seed = 3\n[sensors]\nseed = 5\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown field `seed`"), "{err}");
    }

    #[test]
    fn readings_beyond_full_scale_are_clipped_and_counted() {
        // gx ramps 0.01 t rad/s (y axis of `Still`), ax ramps 0.1 t m/s².
        let truth = still(1_001, 100.0);
        let quiet = SensorConfig {
            accel_noise_std: [0.0; 3],
            gyro_noise_std: [0.0; 3],
            ..SensorConfig::default()
        };
        let log = simulate_sensors(&truth, &quiet).unwrap();
        assert_eq!(log.saturated, 0, "the default full scale holds this truth");
        let cfg = SensorConfig {
            full_scale: ImuFullScale {
                gyro_rad_s: 0.05,
                accel_m_s2: 9.8,
            },
            ..quiet
        };
        let log = simulate_sensors(&truth, &cfg).unwrap();
        // |az| = 9.79 < 9.8 holds; ax = 0.1 t exceeds 9.8 only near t = 98 s (never here);
        // gy = 0.01 t exceeds 0.05 rad/s after t = 5 s.
        let expected = truth.iter().filter(|s| 0.01 * s.t > 0.05).count();
        assert!(expected > 400, "{expected}");
        assert_eq!(log.saturated, expected);
        for (m, s) in log.imu.iter().zip(&truth) {
            let want = (0.01 * s.t).min(0.05);
            assert_eq!(m.gyro[1], want, "t = {}", s.t);
            assert!(m.accel.amax() <= 9.8 && m.gyro.amax() <= 0.05);
        }
        // Negative readings clip at −full scale (the accelerometer's z reads −9.79).
        let tight = SensorConfig {
            full_scale: ImuFullScale {
                gyro_rad_s: 1.0,
                accel_m_s2: 5.0,
            },
            ..quiet
        };
        let log = simulate_sensors(&truth, &tight).unwrap();
        assert_eq!(log.saturated, log.imu.len());
        assert!(log.imu.iter().all(|m| m.accel[2] == -5.0));
    }

    #[test]
    fn validate_names_the_bad_value() {
        assert_eq!(SensorConfig::default().validate(), Ok(()));
        let field = |cfg: SensorConfig| match cfg.validate() {
            Err(SensorError::Config { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        let d = SensorConfig::default;
        let fs = |gyro_rad_s, accel_m_s2| ImuFullScale {
            gyro_rad_s,
            accel_m_s2,
        };
        let cases = [
            (
                SensorConfig {
                    imu_rate_hz: 0.0,
                    ..d()
                },
                "imu_rate_hz",
            ),
            (
                SensorConfig {
                    imu_rate_hz: f64::NAN,
                    ..d()
                },
                "imu_rate_hz",
            ),
            (
                SensorConfig {
                    gps_rate_hz: -10.0,
                    ..d()
                },
                "gps_rate_hz",
            ),
            (
                SensorConfig {
                    gyro_noise_std: [0.1, -0.1, 0.1],
                    ..d()
                },
                "*_noise_std",
            ),
            (
                SensorConfig {
                    accel_noise_std: [0.1, 0.1, f64::NAN],
                    ..d()
                },
                "*_noise_std",
            ),
            (
                SensorConfig {
                    gps_noise_std: [f64::INFINITY, 0.0, 0.0],
                    ..d()
                },
                "*_noise_std",
            ),
            (
                SensorConfig {
                    bias_sigma_multiple: -1.0,
                    ..d()
                },
                "bias_sigma_multiple",
            ),
            (
                SensorConfig {
                    full_scale: fs(0.0, 100.0),
                    ..d()
                },
                "full_scale.gyro_rad_s",
            ),
            (
                SensorConfig {
                    full_scale: fs(f64::NAN, 100.0),
                    ..d()
                },
                "full_scale.gyro_rad_s",
            ),
            (
                SensorConfig {
                    full_scale: fs(1.0, -1.0),
                    ..d()
                },
                "full_scale.accel_m_s2",
            ),
            (
                SensorConfig {
                    full_scale: fs(1.0, f64::INFINITY),
                    ..d()
                },
                "full_scale.accel_m_s2",
            ),
        ];
        for (cfg, expected) in cases {
            assert_eq!(field(cfg.clone()), expected, "{cfg:?}");
            // simulate_sensors refuses the same configuration.
            assert!(matches!(
                simulate_sensors(&still(10, 100.0), &cfg),
                Err(SensorError::Config { .. })
            ));
        }
        // Zero noise and zero bias multiple are valid (an ideal IMU).
        let ideal = SensorConfig {
            gyro_noise_std: [0.0; 3],
            bias_sigma_multiple: 0.0,
            ..d()
        };
        assert_eq!(ideal.validate(), Ok(()));
    }

    #[test]
    fn bad_input_is_an_error() {
        let cfg = SensorConfig::default();
        assert_eq!(
            simulate_sensors::<Still>(&[], &cfg).unwrap_err(),
            SensorError::EmptyTruth
        );
        let mut t = still(10, 100.0);
        t[5].t = t[4].t;
        assert!(matches!(
            simulate_sensors(&t, &cfg),
            Err(SensorError::TimeNotIncreasing { index: 5, .. })
        ));
        let mut t = still(10, 100.0);
        t[3].h = f64::NAN;
        assert_eq!(
            simulate_sensors(&t, &cfg).unwrap_err(),
            SensorError::NonFinite { index: 3 }
        );
        let bad = SensorConfig {
            imu_rate_hz: 0.0,
            ..SensorConfig::default()
        };
        assert!(simulate_sensors(&still(10, 100.0), &bad).is_err());
    }
}
