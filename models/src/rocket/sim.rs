//! The 6-DOF truth simulation: state, equations of motion, RK4 integration, truth output.
//!
//! # Equations (the same conventions as the strapdown INS mechanization)
//! State: ECEF position `r`, ECEF-relative velocity `v = ṙ`, body → ECEF quaternion `q_eb`
//! (Hamilton, scalar first) and the inertial body rate `ω_ib^b`.
//!
//! - translation: `r̈ = C_eb f_b + g_e − 2 ω_ie × ṙ`, with `g_e = C_en [0, 0, γ(φ, h)]`
//!   (normal gravity already contains the centrifugal term) and the specific force
//!   `f_b = (thrust x̂ + aerodynamic force) / m`;
//! - attitude: `q̇_eb = ½ q_eb ⊗ [0, ω_eb^b]`, `ω_eb^b = ω_ib^b − C_be ω_ie^e`;
//! - rotation (variable-mass Euler equations about the instantaneous CG, body axes):
//!   `I ω̇ = M_aero − ω × (I ω) − İ ω − ṁ_out l_e² ω⊥`, where `İ` is the rate of the
//!   inertia of the remaining contents and the last term is the jet damping of the exhaust
//!   leaving the nozzle a distance `l_e` aft of the CG. Aerodynamic loads use the rate
//!   relative to the air, `ω_eb^b` (no wind: the air turns with the earth).
//!
//! # Launch rail
//! The rail is fixed to the earth along the initial body x axis. While the distance travelled
//! along it is below `rail_length_m` the motion is 1-DOF: the rail reaction cancels all
//! non-axial force and all moments (`q_eb` constant, `ω_ib^b = C_be ω_ie^e`), and the rocket
//! does not slide back while thrust is below the axial weight. The accelerometer then reads
//! the reaction: at rest, `f_b = −C_be g_e`. The switch to free flight happens at the first
//! integration step boundary past the rail end (an error of at most one step in that
//! instant, ≈ 3 cm of rail at 1 ms).
//!
//! # Output
//! Samples lie exactly on integration step boundaries (the step is the output interval
//! divided by an integer, no larger than `max_step`). Every quantity in a [`TruthSample`] —
//! including the specific force and `ω_ib^b`, the ideal IMU readings — is the
//! **instantaneous** value at the sample time `t`, not an average over the interval.
//! An INS that integrates them with a zero-order hold or a trapezoid over the 10 ms output
//! steps therefore sees a sampling error of its own choosing, not one baked into the truth.

use super::aero::AeroModel;
use super::vehicle::{MassModel, MassProperties, ThrustCurve, Vehicle, VehicleError};
use crate::atmosphere::{isa, AtmosphereError};
use crate::earth::{
    dcm_ecef_to_ned, earth_rate_ned, ecef_to_geodetic, euler_to_quat, geodetic_to_ecef,
    normal_gravity, transport_rate_ned, EARTH_RATE,
};
use fusekit::manifold::{quat_conj, quat_exp, quat_mul, quat_normalize, quat_to_dcm};
use nalgebra::{Matrix3, SVector, Vector3, Vector4};
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;
use thiserror::Error;

/// Integration and output settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct SimConfig {
    /// Largest RK4 step (s); the step used is the output interval over the smallest integer
    /// that makes it no larger than this.
    pub max_step: f64,
    /// Truth output rate (Hz).
    pub output_rate_hz: f64,
    /// Simulated time after ignition (s); `t = 0` is ignition.
    pub duration: f64,
    /// Stop at the first step that ends below the pad height after leaving the rail.
    pub stop_at_ground: bool,
}

fusekit::with_setters!(SimConfig {
    /// Sets [`SimConfig::max_step`].
    with_max_step => max_step: f64,
    /// Sets [`SimConfig::output_rate_hz`].
    with_output_rate_hz => output_rate_hz: f64,
    /// Sets [`SimConfig::duration`].
    with_duration => duration: f64,
    /// Sets [`SimConfig::stop_at_ground`].
    with_stop_at_ground => stop_at_ground: bool,
});

impl Default for SimConfig {
    /// 1 ms RK4, 100 Hz output, 52 s (the span the paper analyses), stop at ground impact.
    fn default() -> Self {
        SimConfig {
            max_step: 1e-3,
            output_rate_hz: 100.0,
            duration: 52.0,
            stop_at_ground: true,
        }
    }
}

/// Why a simulation could not run or stopped.
#[derive(Debug, Error)]
pub enum SimError {
    /// The vehicle description is invalid.
    #[error(transparent)]
    Vehicle(#[from] VehicleError),
    /// A configuration value is out of range.
    #[error("simulation config `{field}` is invalid: {reason}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The vehicle left the atmosphere model's range.
    #[error("at t = {t} s: {source}")]
    Atmosphere {
        /// Simulation time (s).
        t: f64,
        /// The atmosphere error.
        source: AtmosphereError,
    },
    /// The state became NaN or infinite.
    #[error("the state became non-finite at t = {t} s")]
    NonFinite {
        /// Simulation time (s).
        t: f64,
    },
}

/// The true state and ideal sensor readings at one instant (all instantaneous values).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthSample {
    /// Time after ignition (s).
    pub t: f64,
    /// Geodetic latitude (rad).
    pub lat: f64,
    /// Longitude (rad).
    pub lon: f64,
    /// Height above the WGS-84 ellipsoid (m).
    pub h: f64,
    /// Earth-relative velocity in NED (m/s).
    pub v_ned: Vector3<f64>,
    /// Body → NED quaternion (Hamilton, scalar first, unit).
    pub q_nb: Vector4<f64>,
    /// Body rate relative to NED, body axes (rad/s): `ω_ib − C_bn (ω_ie^n + ω_en^n)`.
    pub omega_nb: Vector3<f64>,
    /// Specific force, body axes (m/s²): the ideal accelerometer reading.
    pub f_b: Vector3<f64>,
    /// Inertial body rate, body axes (rad/s): the ideal gyro reading.
    pub omega_ib: Vector3<f64>,
    /// Mach number.
    pub mach: f64,
    /// Total angle of attack (rad).
    pub alpha: f64,
    /// Mass (kg).
    pub mass: f64,
    /// Thrust (N).
    pub thrust: f64,
    /// Still constrained by the launch rail.
    pub on_rail: bool,
}

/// Apogee of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Apogee {
    /// Time after ignition (s).
    pub t: f64,
    /// Height above the pad (m).
    pub height_above_pad: f64,
    /// Ellipsoidal height (m).
    pub h: f64,
}

/// A simulated flight: samples at the output rate from `t = 0` (ignition).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// Truth samples, time increasing.
    pub samples: Vec<TruthSample>,
}

impl Trajectory {
    /// Pad height (m): the height of the first sample.
    pub fn pad_height(&self) -> Option<f64> {
        self.samples.first().map(|s| s.h)
    }

    /// The highest sample (within half an output interval of the true apogee; the vertical
    /// velocity vanishes there, so the height is exact to millimetres).
    pub fn apogee(&self) -> Option<Apogee> {
        let pad = self.pad_height()?;
        let s = self.samples.iter().max_by(|a, b| a.h.total_cmp(&b.h))?;
        Some(Apogee {
            t: s.t,
            height_above_pad: s.h - pad,
            h: s.h,
        })
    }

    /// Largest |ω_nb^b| component on `axis` (0 = roll p, 1 = pitch q, 2 = yaw r), rad/s.
    pub fn max_abs_rate(&self, axis: usize) -> f64 {
        self.samples
            .iter()
            .map(|s| s.omega_nb.get(axis).copied().unwrap_or(0.0).abs())
            .fold(0.0, f64::max)
    }

    /// Largest |p| (roll rate relative to NED), rad/s.
    pub fn max_abs_roll_rate(&self) -> f64 {
        self.max_abs_rate(0)
    }

    /// Largest |q| (pitch rate relative to NED), rad/s.
    pub fn max_abs_pitch_rate(&self) -> f64 {
        self.max_abs_rate(1)
    }

    /// The sample with the most negative pitch rate q (the pitch-over near apogee).
    pub fn min_pitch_rate(&self) -> Option<&TruthSample> {
        self.samples
            .iter()
            .min_by(|a, b| a.omega_nb[1].total_cmp(&b.omega_nb[1]))
    }

    /// The first sample off the launch rail.
    pub fn rail_exit(&self) -> Option<&TruthSample> {
        self.samples.iter().find(|s| !s.on_rail)
    }

    /// The first sample with zero thrust after the motor has fired (burnout).
    pub fn burnout(&self) -> Option<&TruthSample> {
        let lit = self.samples.iter().position(|s| s.thrust > 0.0)?;
        self.samples[lit..].iter().find(|s| s.thrust == 0.0)
    }

    /// Simulated time span (s).
    pub fn duration(&self) -> f64 {
        match (self.samples.first(), self.samples.last()) {
            (Some(a), Some(b)) => b.t - a.t,
            _ => 0.0,
        }
    }
}

/// State vector layout: r (0..3), v (3..6), q_eb (6..10), ω_ib (10..13).
type State = SVector<f64, 13>;

/// NED → ECEF quaternion at (lat, lon): rotate about z by λ, then about the new y by −(φ + π/2).
pub fn quat_ned_to_ecef(lat: f64, lon: f64) -> Vector4<f64> {
    let qz = quat_exp(&Vector3::new(0.0, 0.0, lon));
    let qy = quat_exp(&Vector3::new(0.0, -(lat + FRAC_PI_2), 0.0));
    quat_mul(&qz, &qy)
}

/// Everything the dynamics compute at one (t, x) besides the derivative.
#[derive(Debug, Clone, Copy)]
struct Aux {
    f_b: Vector3<f64>,
    mach: f64,
    alpha: f64,
    mass: f64,
    thrust: f64,
}

/// The flying vehicle: validated vehicle data turned into models (read-only, so that the
/// models cannot drift from the data they were built from).
#[derive(Debug, Clone)]
pub struct Rocket {
    vehicle: Vehicle,
    thrust: ThrustCurve,
    mass: MassModel,
    aero: AeroModel,
}

impl Rocket {
    /// Validate a vehicle and build its models.
    pub fn new(vehicle: Vehicle) -> Result<Rocket, VehicleError> {
        vehicle.validate()?;
        let thrust = ThrustCurve::new(&vehicle.motor.thrust_curve)?;
        let mass = MassModel::new(&vehicle);
        let aero = AeroModel::new(&vehicle.airframe, &vehicle.aero.drag_vs_mach)?;
        Ok(Rocket {
            vehicle,
            thrust,
            mass,
            aero,
        })
    }

    /// The RD-08-like vehicle.
    pub fn rd08() -> Result<Rocket, VehicleError> {
        Rocket::new(Vehicle::rd08()?)
    }

    /// The vehicle description.
    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    /// The thrust curve.
    pub fn thrust_curve(&self) -> &ThrustCurve {
        &self.thrust
    }

    /// The aerodynamic model.
    pub fn aero(&self) -> &AeroModel {
        &self.aero
    }

    /// Mass properties at time `t` after ignition.
    pub fn mass_properties(&self, t: f64) -> MassProperties {
        let mp0 = self.mass.initial_propellant();
        let itot = self.thrust.total_impulse();
        let mp = mp0 * (1.0 - self.thrust.impulse(t) / itot);
        let rate = -mp0 * self.thrust.thrust(t) / itot;
        self.mass.at(mp.max(0.0), rate)
    }

    /// Initial body → NED quaternion on the rail: 3-2-1 yaw = azimuth, pitch = elevation.
    pub fn initial_attitude(&self) -> Vector4<f64> {
        let s = &self.vehicle.site;
        euler_to_quat(
            0.0,
            s.rail_elevation_deg.to_radians(),
            s.rail_azimuth_deg.to_radians(),
        )
    }

    /// Fly the vehicle from ignition on the rail.
    pub fn simulate(&self, cfg: &SimConfig) -> Result<Trajectory, SimError> {
        Simulation::new(self, cfg)?.run()
    }
}

/// Fly the RD-08-like vehicle with the default settings (1 ms RK4, 100 Hz, 52 s).
pub fn simulate_rd08() -> Result<Trajectory, SimError> {
    Rocket::rd08()?.simulate(&SimConfig::default())
}

struct Simulation<'a> {
    rocket: &'a Rocket,
    cfg: SimConfig,
    r0: Vector3<f64>,
    rail_axis: Vector3<f64>,
    pad_h: f64,
    on_rail: bool,
}

impl<'a> Simulation<'a> {
    fn new(rocket: &'a Rocket, cfg: &SimConfig) -> Result<Self, SimError> {
        let bad = |field, reason: &str| SimError::Config {
            field,
            reason: reason.to_string(),
        };
        if !(cfg.max_step > 0.0 && cfg.max_step.is_finite()) {
            return Err(bad("max_step", "must be finite and > 0"));
        }
        if !(cfg.output_rate_hz > 0.0 && cfg.output_rate_hz.is_finite()) {
            return Err(bad("output_rate_hz", "must be finite and > 0"));
        }
        if !(cfg.duration >= 0.0 && cfg.duration.is_finite()) {
            return Err(bad("duration", "must be finite and >= 0"));
        }
        let s = &rocket.vehicle.site;
        let (lat, lon) = (s.latitude_deg.to_radians(), s.longitude_deg.to_radians());
        let r0 = geodetic_to_ecef(lat, lon, s.height_m);
        let q_eb = quat_mul(&quat_ned_to_ecef(lat, lon), &rocket.initial_attitude());
        let rail_axis = quat_to_dcm(&q_eb) * Vector3::x();
        Ok(Simulation {
            rocket,
            cfg: *cfg,
            r0,
            rail_axis,
            pad_h: s.height_m,
            on_rail: true,
        })
    }

    fn initial_state(&self) -> State {
        let s = &self.rocket.vehicle.site;
        let (lat, lon) = (s.latitude_deg.to_radians(), s.longitude_deg.to_radians());
        let q_eb = quat_mul(&quat_ned_to_ecef(lat, lon), &self.rocket.initial_attitude());
        // At rest relative to the earth: the body turns with it.
        let w_ib = quat_to_dcm(&q_eb).transpose() * Vector3::new(0.0, 0.0, EARTH_RATE);
        let mut x = State::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&self.r0);
        x.fixed_rows_mut::<4>(6).copy_from(&q_eb);
        x.fixed_rows_mut::<3>(10).copy_from(&w_ib);
        x
    }

    /// State derivative and auxiliary outputs at (t, x).
    fn dynamics(&self, t: f64, x: &State) -> Result<(State, Aux), SimError> {
        let rk = self.rocket;
        let r: Vector3<f64> = x.fixed_rows::<3>(0).into();
        let v: Vector3<f64> = x.fixed_rows::<3>(3).into();
        let q: Vector4<f64> = x.fixed_rows::<4>(6).into();
        let w: Vector3<f64> = x.fixed_rows::<3>(10).into();

        let (lat, lon, h) = ecef_to_geodetic(&r);
        let c_ne: Matrix3<f64> = dcm_ecef_to_ned(lat, lon).transpose();
        let g_e = c_ne * Vector3::new(0.0, 0.0, normal_gravity(lat, h));
        let c_eb = quat_to_dcm(&q);
        let c_be = c_eb.transpose();
        let w_ie = Vector3::new(0.0, 0.0, EARTH_RATE);
        let coriolis = -2.0 * w_ie.cross(&v);
        let w_eb = w - c_be * w_ie;

        let atm = isa(h).map_err(|source| SimError::Atmosphere { t, source })?;
        let mp = rk.mass_properties(t);
        let thrust = rk.thrust.thrust(t);
        let v_b = c_be * v;
        let w_air = if self.on_rail { Vector3::zeros() } else { w_eb };
        let loads = rk
            .aero
            .loads(&v_b, &w_air, atm.density, atm.speed_of_sound, mp.cg);
        let applied_b = Vector3::new(thrust, 0.0, 0.0) + loads.force;

        let mut dx = State::zeros();
        dx.fixed_rows_mut::<3>(0).copy_from(&v);
        let f_b;
        if self.on_rail {
            // 1-DOF along the earth-fixed rail: the reaction takes everything else.
            let a_free = c_eb * applied_b / mp.mass + g_e + coriolis;
            let speed = self.rail_axis.dot(&v);
            let mut acc = self.rail_axis.dot(&a_free);
            if speed <= 0.0 && acc < 0.0 {
                acc = 0.0; // held by the rail: no sliding back
            }
            let a = self.rail_axis * acc;
            dx.fixed_rows_mut::<3>(3).copy_from(&a);
            f_b = c_be * (a - g_e - coriolis);
            // q_eb and ω_ib stay constant (derivatives zero).
        } else {
            f_b = applied_b / mp.mass;
            let a = c_eb * f_b + g_e + coriolis;
            dx.fixed_rows_mut::<3>(3).copy_from(&a);
            let qd = quat_mul(&q, &Vector4::new(0.0, w_eb[0], w_eb[1], w_eb[2])) * 0.5;
            dx.fixed_rows_mut::<4>(6).copy_from(&qd);
            let inertia = Vector3::new(mp.inertia_axial, mp.inertia_lateral, mp.inertia_lateral);
            let inertia_rate = Vector3::new(
                mp.inertia_axial_rate,
                mp.inertia_lateral_rate,
                mp.inertia_lateral_rate,
            );
            let hmom = inertia.component_mul(&w);
            let nozzle = rk.vehicle.motor.nozzle_at_m;
            let jet =
                -mp.mass_rate.abs() * (mp.cg - nozzle).powi(2) * Vector3::new(0.0, w[1], w[2]);
            let torque = loads.moment + jet - w.cross(&hmom) - inertia_rate.component_mul(&w);
            dx.fixed_rows_mut::<3>(10)
                .copy_from(&torque.component_div(&inertia));
        }
        Ok((
            dx,
            Aux {
                f_b,
                mach: loads.mach,
                alpha: loads.alpha,
                mass: mp.mass,
                thrust,
            },
        ))
    }

    fn rk4(&self, t: f64, x: &State, dt: f64) -> Result<State, SimError> {
        let (k1, _) = self.dynamics(t, x)?;
        let (k2, _) = self.dynamics(t + 0.5 * dt, &(x + k1 * (0.5 * dt)))?;
        let (k3, _) = self.dynamics(t + 0.5 * dt, &(x + k2 * (0.5 * dt)))?;
        let (k4, _) = self.dynamics(t + dt, &(x + k3 * dt))?;
        let mut y = x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
        let q = quat_normalize(&Vector4::new(y[6], y[7], y[8], y[9]));
        y.fixed_rows_mut::<4>(6).copy_from(&q);
        Ok(y)
    }

    fn sample(&self, t: f64, x: &State) -> Result<TruthSample, SimError> {
        let (_, aux) = self.dynamics(t, x)?;
        let r: Vector3<f64> = x.fixed_rows::<3>(0).into();
        let v: Vector3<f64> = x.fixed_rows::<3>(3).into();
        let q_eb: Vector4<f64> = x.fixed_rows::<4>(6).into();
        let omega_ib: Vector3<f64> = x.fixed_rows::<3>(10).into();
        let (lat, lon, h) = ecef_to_geodetic(&r);
        let v_ned = dcm_ecef_to_ned(lat, lon) * v;
        let q_nb = quat_normalize(&quat_mul(&quat_conj(&quat_ned_to_ecef(lat, lon)), &q_eb));
        let c_bn = quat_to_dcm(&q_nb).transpose();
        let omega_nb = omega_ib - c_bn * (earth_rate_ned(lat) + transport_rate_ned(lat, h, &v_ned));
        Ok(TruthSample {
            t,
            lat,
            lon,
            h,
            v_ned,
            q_nb,
            omega_nb,
            f_b: aux.f_b,
            omega_ib,
            mach: aux.mach,
            alpha: aux.alpha,
            mass: aux.mass,
            thrust: aux.thrust,
            on_rail: self.on_rail,
        })
    }

    fn run(mut self) -> Result<Trajectory, SimError> {
        let t_out = 1.0 / self.cfg.output_rate_hz;
        let n_sub = (t_out / self.cfg.max_step - 1e-9).ceil().max(1.0) as usize;
        let dt = t_out / n_sub as f64;
        let n_out = (self.cfg.duration * self.cfg.output_rate_hz + 1e-9).floor() as usize;
        let mut x = self.initial_state();
        // The flight usually ends at impact long before `duration`: reserve no more than
        // ten minutes of samples up front and let a longer flight grow the vector.
        let reserve = (600.0 * self.cfg.output_rate_hz) as usize;
        let mut samples = Vec::with_capacity((n_out + 1).min(reserve));
        samples.push(self.sample(0.0, &x)?);
        'outer: for k in 1..=n_out {
            let t0 = (k - 1) as f64 * t_out;
            for j in 0..n_sub {
                let t = t0 + j as f64 * dt;
                x = self.rk4(t, &x, dt)?;
                if !x.iter().all(|c| c.is_finite()) {
                    return Err(SimError::NonFinite { t: t + dt });
                }
                let r: Vector3<f64> = x.fixed_rows::<3>(0).into();
                if self.on_rail && self.rail_axis.dot(&(r - self.r0)) >= self.vehicle_rail_length()
                {
                    self.on_rail = false;
                }
                if self.cfg.stop_at_ground && !self.on_rail && ecef_to_geodetic(&r).2 < self.pad_h {
                    break 'outer;
                }
            }
            samples.push(self.sample(k as f64 * t_out, &x)?);
        }
        Ok(Trajectory { samples })
    }

    fn vehicle_rail_length(&self) -> f64 {
        self.rocket.vehicle.site.rail_length_m
    }
}
