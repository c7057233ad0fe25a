//! CSV logs with a header row: truth, IMU, GPS, estimates and innovations.
//!
//! | file | columns (units) |
//! |---|---|
//! | IMU | `t, gx, gy, gz, ax, ay, az` (s, rad/s, m/s²; body axes x fwd, y right, z down) |
//! | GPS | `t, lat_deg, lon_deg, h_m` |
//! | truth | `t, lat_deg, lon_deg, h_m, vn, ve, vd, q0, q1, q2, q3, p, q, r, fx, fy, fz` (body→NED quaternion scalar first; p, q, r = ω_nb in body axes, rad/s; f = ideal specific force, m/s²) |
//! | estimates | `t`, the 16 states, `sd_*`: 1σ of the 15 tangent states |
//! | innovations | `t, nu_lat, nu_lon, nu_h, nis, accepted` |

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use fusekit::Innovation;

use crate::ins::{NE, NX, NZ};
use crate::rocket::TruthSample;
use crate::scenario::Estimate;
use crate::sensors::{GpsFix, ImuSample};

/// A log that could not be written or read: which file and why.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The file could not be opened or written.
    #[error("{path}: {source}")]
    File {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A CSV-level failure.
    #[error("{path}: {source}")]
    Csv {
        /// The file.
        path: String,
        /// The cause.
        source: csv::Error,
    },
}

/// Names of the 16 states in estimate files.
pub const STATE_NAMES: [&str; NX] = [
    "vn", "ve", "vd", "lat_rad", "lon_rad", "h_m", "q0", "q1", "q2", "q3", "bgx", "bgy", "bgz",
    "bax", "bay", "baz",
];

/// Names of the 15 tangent states (their 1σ columns get an `sd_` prefix).
pub const TANGENT_NAMES: [&str; NE] = [
    "vn", "ve", "vd", "lat_rad", "lon_rad", "h_m", "dth_x", "dth_y", "dth_z", "bgx", "bgy", "bgz",
    "bax", "bay", "baz",
];

fn writer(path: &Path) -> Result<csv::Writer<BufWriter<File>>, IoError> {
    let file = File::create(path).map_err(|source| IoError::File {
        path: path.display().to_string(),
        source,
    })?;
    Ok(csv::Writer::from_writer(BufWriter::new(file)))
}

fn write_rows<I>(path: &Path, header: &[String], rows: I) -> Result<(), IoError>
where
    I: IntoIterator<Item = Vec<String>>,
{
    let csv_err = |source| IoError::Csv {
        path: path.display().to_string(),
        source,
    };
    let mut w = writer(path)?;
    w.write_record(header).map_err(csv_err)?;
    for row in rows {
        w.write_record(&row).map_err(csv_err)?;
    }
    w.flush().map_err(|source| IoError::File {
        path: path.display().to_string(),
        source,
    })
}

fn header(names: &[&str]) -> Vec<String> {
    names.iter().map(|s| s.to_string()).collect()
}

fn nums(values: impl IntoIterator<Item = f64>) -> Vec<String> {
    values.into_iter().map(|v| format!("{v:.12e}")).collect()
}

/// Writes a truth trajectory.
pub fn write_truth(path: &Path, truth: &[TruthSample]) -> Result<(), IoError> {
    let h = header(&[
        "t", "lat_deg", "lon_deg", "h_m", "vn", "ve", "vd", "q0", "q1", "q2", "q3", "p", "q", "r",
        "fx", "fy", "fz",
    ]);
    let rows = truth.iter().map(|s| {
        let mut v = vec![s.t, s.lat.to_degrees(), s.lon.to_degrees(), s.h];
        v.extend(s.v_ned.iter());
        v.extend(s.q_nb.iter());
        v.extend(s.omega_nb.iter());
        v.extend(s.f_b.iter());
        nums(v)
    });
    write_rows(path, &h, rows)
}

/// Writes IMU samples.
pub fn write_imu(path: &Path, imu: &[ImuSample]) -> Result<(), IoError> {
    let h = header(&["t", "gx", "gy", "gz", "ax", "ay", "az"]);
    let rows = imu.iter().map(|s| {
        let mut v = vec![s.t];
        v.extend(s.gyro.iter());
        v.extend(s.accel.iter());
        nums(v)
    });
    write_rows(path, &h, rows)
}

/// Writes GPS fixes.
pub fn write_gps(path: &Path, gps: &[GpsFix]) -> Result<(), IoError> {
    let h = header(&["t", "lat_deg", "lon_deg", "h_m"]);
    let rows = gps
        .iter()
        .map(|f| nums([f.t, f.lat.to_degrees(), f.lon.to_degrees(), f.h]));
    write_rows(path, &h, rows)
}

/// Writes estimates: time, the 16 states, and the 1σ of the 15 tangent states.
pub fn write_estimates(path: &Path, estimates: &[Estimate]) -> Result<(), IoError> {
    let mut h = vec!["t".to_string()];
    h.extend(STATE_NAMES.iter().map(|s| s.to_string()));
    h.extend(TANGENT_NAMES.iter().map(|s| format!("sd_{s}")));
    let rows = estimates.iter().map(|e| {
        let mut v = vec![e.t];
        v.extend(e.x.iter());
        v.extend(e.p.diagonal().iter().map(|d| d.max(0.0).sqrt()));
        nums(v)
    });
    write_rows(path, &h, rows)
}

/// Writes GPS innovations and their NIS.
pub fn write_innovations(path: &Path, innovations: &[Innovation<NZ>]) -> Result<(), IoError> {
    let h = header(&["t", "nu_lat", "nu_lon", "nu_h", "nis", "accepted"]);
    let rows = innovations.iter().map(|i| {
        let mut v = nums([i.t, i.residual[0], i.residual[1], i.residual[2], i.nis]);
        v.push(if i.accepted { "1" } else { "0" }.to_string());
        v
    });
    write_rows(path, &h, rows)
}

/// Writes a text file (e.g. the printed table) next to the logs.
pub fn write_text(path: &Path, text: &str) -> Result<(), IoError> {
    let err = |source| IoError::File {
        path: path.display().to_string(),
        source,
    };
    let mut f = File::create(path).map_err(err)?;
    f.write_all(text.as_bytes()).map_err(err)
}
