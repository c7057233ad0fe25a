//! Reference models for fusekit: the WGS-84 earth, the paper's 16-state quaternion INS and
//! GPS models, the RD-08 6-DOF truth simulation, sensor simulation, and the RD-08 scenario.
#![deny(missing_docs)]

pub mod atmosphere;
pub mod campaign;
pub mod earth;
pub mod ins;
pub mod io;
pub mod metrics;
pub mod pad;
pub mod plots;
pub mod report;
pub mod rocket;
pub mod scenario;
pub mod sensors;
