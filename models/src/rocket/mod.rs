//! The RD-08-like 6-DOF truth simulation.
//!
//! - [`vehicle`]: the vehicle as data (`models/data/rd08.toml`, embedded), thrust curve,
//!   mass properties;
//! - [`aero`]: drag table, Barrowman normal force / CP, pitch and yaw damping;
//! - [`sim`]: equations of motion in ECEF (the INS conventions), launch rail, RK4, truth
//!   samples.
//!
//! ```no_run
//! use fusekit_models::rocket::{simulate_rd08};
//! let traj = simulate_rd08().unwrap();
//! let apo = traj.apogee().unwrap();
//! println!("apogee {:.0} m above the pad at {:.1} s", apo.height_above_pad, apo.t);
//! ```

pub mod aero;
pub mod sim;
pub mod vehicle;

pub use aero::{AeroLoads, AeroModel, Barrowman};
pub use sim::{
    quat_ned_to_ecef, simulate_rd08, Apogee, Rocket, SimConfig, SimError, Trajectory, TruthSample,
};
pub use vehicle::{MassModel, MassProperties, ThrustCurve, Vehicle, VehicleError};

#[cfg(test)]
mod tests;
