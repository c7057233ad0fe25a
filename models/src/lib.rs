//! Reference models for fusekit: the WGS-84 earth, the paper's 16-state quaternion INS and
//! GPS models, the RD-08 6-DOF truth simulation, sensor simulation, and the RD-08 case
//! ([`rd08`]) on the framework's pipeline.
#![deny(missing_docs)]

pub mod ahrs;
pub mod atmosphere;
pub mod campaign;
pub mod earth;
pub mod ins;
pub mod io;
pub mod plots;
pub mod rd08;
pub mod report;
pub mod rocket;
pub mod sensors;
pub mod toml_config;

#[cfg(test)]
mod test_files;
