//! CSV logs with a header row: truth, IMU, GPS, estimates and innovations.
//!
//! | file | columns (units) |
//! |---|---|
//! | IMU | `t, gx, gy, gz, ax, ay, az` (s, rad/s, m/s²; body axes x fwd, y right, z down) |
//! | GPS | `t, lat_deg, lon_deg, h_m` |
//! | truth | `t, lat_deg, lon_deg, h_m, vn, ve, vd, q0, q1, q2, q3, p, q, r, fx, fy, fz` (body→NED quaternion scalar first; p, q, r = ω_nb in body axes, rad/s; f = ideal specific force, m/s²) |
//! | estimates | `t`, the 16 states, `sd_*`: 1σ of the 15 tangent states |
//! | innovations | `t, nu_lat, nu_lon, nu_h, nis, accepted` |
//!
//! # Reading logs
//!
//! [`read_imu`], [`read_gps`] and [`read_truth`] (and their in-memory forms `parse_*`) read
//! the first three formats. Columns are matched by header name (trimmed, case-insensitive),
//! in any order; extra columns are ignored; lines starting with `#` are comments. Every
//! row is checked, and the first problem is an [`IoError`] naming the file, the line and
//! the column — never a panic, never a silently skipped row:
//! - a missing (or duplicated) required column, an unparsable number, NaN or ±∞;
//! - a time that repeats or goes backwards;
//! - a gap between consecutive times larger than [`ReadOptions::max_gap_s`]
//!   (defaults: IMU 0.5 s, GPS 60 s — an outage the filter coasts through —, truth 1 s);
//! - a latitude outside ±90°, a truth quaternion whose norm is not 1 within 1e-3 (it is
//!   then renormalised);
//! - an empty log; IMU and GPS logs whose time spans do not overlap ([`check_overlap`]).
//!
//! A truth file read back is a trajectory usable for sensor simulation
//! ([`crate::sensors::simulate_sensors`]): the ideal gyro reading, which the file does not
//! hold, is reconstructed as `ω_ib = ω_nb + C_n2b (ω_ie^n + ω_en^n)` (earth rate and
//! transport rate at the sample's position and velocity, [`crate::earth`]), as the 6-DOF
//! simulator defines `ω_nb`. Mach, angle of attack, mass and thrust are unknown: NaN
//! (plots skip them), and `on_rail` is false.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use fusekit::manifold::quat_to_dcm;
use fusekit::Innovation;
use nalgebra::{Vector3, Vector4};

use crate::earth::{earth_rate_ned, transport_rate_ned};
use crate::ins::{NE, NX, NZ};
use crate::rd08::Estimate;
use crate::rocket::TruthSample;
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
    /// A CSV-level failure (e.g. a row with the wrong number of fields, invalid UTF-8);
    /// the cause names the record and line.
    #[error("{path}: {source}")]
    Csv {
        /// The file.
        path: String,
        /// The cause.
        source: csv::Error,
    },
    /// The header lacks a required column.
    #[error("{path}:1: missing column `{column}` (the header has: {header})")]
    MissingColumn {
        /// The file.
        path: String,
        /// The required column.
        column: &'static str,
        /// The header as found.
        header: String,
    },
    /// A required column appears twice in the header.
    #[error("{path}:1:{column}: column `{name}` appears twice (also column {first})")]
    DuplicateColumn {
        /// The file.
        path: String,
        /// The column name.
        name: &'static str,
        /// 1-based position of its first occurrence.
        first: usize,
        /// 1-based position of the second.
        column: usize,
    },
    /// A field that is not a number.
    #[error("{path}:{line}:{column}: `{name}` = {value:?} is not a number")]
    Number {
        /// The file.
        path: String,
        /// 1-based line.
        line: u64,
        /// 1-based column.
        column: usize,
        /// The column's name.
        name: &'static str,
        /// The field as found.
        value: String,
    },
    /// A field that is NaN or infinite.
    #[error("{path}:{line}:{column}: `{name}` = {value} is not finite")]
    NonFinite {
        /// The file.
        path: String,
        /// 1-based line.
        line: u64,
        /// 1-based column.
        column: usize,
        /// The column's name.
        name: &'static str,
        /// The value.
        value: f64,
    },
    /// A value outside its physical range.
    #[error("{path}:{line}:{column}: `{name}` = {value} is outside {range}")]
    OutOfRange {
        /// The file.
        path: String,
        /// 1-based line.
        line: u64,
        /// 1-based column.
        column: usize,
        /// The column's name.
        name: &'static str,
        /// The value.
        value: f64,
        /// The allowed range, in words.
        range: &'static str,
    },
    /// A time that repeats or goes backwards.
    #[error(
        "{path}:{line}:{column}: time t = {t} s does not increase (previous row: {previous} s)"
    )]
    TimeNotIncreasing {
        /// The file.
        path: String,
        /// 1-based line.
        line: u64,
        /// 1-based column of `t`.
        column: usize,
        /// The time on this line.
        t: f64,
        /// The time on the previous row.
        previous: f64,
    },
    /// A gap between consecutive times larger than the configured maximum.
    #[error(
        "{path}:{line}:{column}: gap of {gap} s before t = {t} s exceeds the maximum {max_gap} s"
    )]
    Gap {
        /// The file.
        path: String,
        /// 1-based line.
        line: u64,
        /// 1-based column of `t`.
        column: usize,
        /// The time on this line.
        t: f64,
        /// The gap (s).
        gap: f64,
        /// The maximum allowed ([`ReadOptions::max_gap_s`]).
        max_gap: f64,
    },
    /// A truth quaternion that is not unit-norm.
    #[error("{path}:{line}:{column}: quaternion norm {norm} is not 1 (tolerance 1e-3)")]
    Quaternion {
        /// The file.
        path: String,
        /// 1-based line.
        line: u64,
        /// 1-based column of `q0`.
        column: usize,
        /// The norm found.
        norm: f64,
    },
    /// A log with a header but no data rows.
    #[error("{path}: no data rows")]
    Empty {
        /// The file.
        path: String,
    },
    /// IMU and GPS logs whose time spans do not overlap.
    #[error("{imu} spans t = {imu_start}..{imu_end} s but {gps} spans t = {gps_start}..{gps_end} s: they do not overlap")]
    NoOverlap {
        /// The IMU file.
        imu: String,
        /// First IMU time.
        imu_start: f64,
        /// Last IMU time.
        imu_end: f64,
        /// The GPS file.
        gps: String,
        /// First GPS time.
        gps_start: f64,
        /// Last GPS time.
        gps_end: f64,
    },
}

/// Limits a log reader enforces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReadOptions {
    /// The largest gap allowed between consecutive times (s); a larger one is an
    /// [`IoError::Gap`]. `f64::INFINITY` disables the check.
    pub max_gap_s: f64,
}

impl ReadOptions {
    /// IMU logs: 0.5 s (50 samples at 100 Hz): the filter would hold one input over a
    /// longer gap.
    pub const IMU: ReadOptions = ReadOptions { max_gap_s: 0.5 };
    /// GPS logs: 60 s; shorter outages are data the filter coasts through.
    pub const GPS: ReadOptions = ReadOptions { max_gap_s: 60.0 };
    /// Truth logs: 1 s (the sensor simulation interpolates linearly between samples).
    pub const TRUTH: ReadOptions = ReadOptions { max_gap_s: 1.0 };
}

/// IMU columns.
const IMU_COLUMNS: [&str; 7] = ["t", "gx", "gy", "gz", "ax", "ay", "az"];
/// GPS columns.
const GPS_COLUMNS: [&str; 4] = ["t", "lat_deg", "lon_deg", "h_m"];
/// Truth columns.
const TRUTH_COLUMNS: [&str; 17] = [
    "t", "lat_deg", "lon_deg", "h_m", "vn", "ve", "vd", "q0", "q1", "q2", "q3", "p", "q", "r",
    "fx", "fy", "fz",
];

/// One validated data row: its line, the 1-based file column of each required column, and
/// the values in the required order.
struct Row<const C: usize> {
    line: u64,
    values: [f64; C],
}

/// A parsed table: rows plus where each required column sits in the file.
struct Table<const C: usize> {
    path: String,
    columns: [usize; C],
    rows: Vec<Row<C>>,
}

impl<const C: usize> Table<C> {
    /// An [`IoError::OutOfRange`] unless `|row[k]| <= limit`.
    fn check_range(
        &self,
        names: &[&'static str; C],
        k: usize,
        limit: f64,
        range: &'static str,
    ) -> Result<(), IoError> {
        match self.rows.iter().find(|r| r.values[k].abs() > limit) {
            Some(r) => Err(IoError::OutOfRange {
                path: self.path.clone(),
                line: r.line,
                column: self.columns[k] + 1,
                name: names[k],
                value: r.values[k],
                range,
            }),
            None => Ok(()),
        }
    }
}

/// Parses a CSV table with the required `names` (the first is the time), checking every
/// rule of the module docs but the format-specific ranges.
fn parse_table<const C: usize>(
    path: &str,
    data: &[u8],
    names: &[&'static str; C],
    opts: ReadOptions,
) -> Result<Table<C>, IoError> {
    let csv_err = |source| IoError::Csv {
        path: path.to_string(),
        source,
    };
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .from_reader(data);
    let header = reader.headers().map_err(csv_err)?.clone();
    let mut columns = [0usize; C];
    for (k, name) in names.iter().enumerate() {
        let mut found = header
            .iter()
            .enumerate()
            .filter(|(_, h)| h.eq_ignore_ascii_case(name))
            .map(|(i, _)| i);
        columns[k] = found.next().ok_or_else(|| IoError::MissingColumn {
            path: path.to_string(),
            column: name,
            header: header.iter().collect::<Vec<_>>().join(", "),
        })?;
        if let Some(second) = found.next() {
            return Err(IoError::DuplicateColumn {
                path: path.to_string(),
                name,
                first: columns[k] + 1,
                column: second + 1,
            });
        }
    }
    let mut rows: Vec<Row<C>> = Vec::new();
    let mut record = csv::StringRecord::new();
    while reader.read_record(&mut record).map_err(csv_err)? {
        let line = record.position().map_or(0, |p| p.line());
        let mut values = [0.0; C];
        for k in 0..C {
            let (column, name) = (columns[k] + 1, names[k]);
            let field = record.get(columns[k]).unwrap_or("");
            let value: f64 = field.parse().map_err(|_| IoError::Number {
                path: path.to_string(),
                line,
                column,
                name,
                value: field.to_string(),
            })?;
            if !value.is_finite() {
                return Err(IoError::NonFinite {
                    path: path.to_string(),
                    line,
                    column,
                    name,
                    value,
                });
            }
            values[k] = value;
        }
        if let Some(prev) = rows.last() {
            let (t, previous) = (values[0], prev.values[0]);
            let column = columns[0] + 1;
            if t <= previous {
                return Err(IoError::TimeNotIncreasing {
                    path: path.to_string(),
                    line,
                    column,
                    t,
                    previous,
                });
            }
            // Written so that a NaN limit also rejects (no gap can be checked against it).
            let within = t - previous <= opts.max_gap_s;
            if !within {
                return Err(IoError::Gap {
                    path: path.to_string(),
                    line,
                    column,
                    t,
                    gap: t - previous,
                    max_gap: opts.max_gap_s,
                });
            }
        }
        rows.push(Row { line, values });
    }
    if rows.is_empty() {
        return Err(IoError::Empty {
            path: path.to_string(),
        });
    }
    Ok(Table {
        path: path.to_string(),
        columns,
        rows,
    })
}

/// Parses an IMU log (`t, gx, gy, gz, ax, ay, az`) held in memory; `path` names it in
/// errors.
pub fn parse_imu(path: &str, data: &[u8], opts: ReadOptions) -> Result<Vec<ImuSample>, IoError> {
    let table = parse_table(path, data, &IMU_COLUMNS, opts)?;
    Ok(table
        .rows
        .iter()
        .map(|r| {
            let v = &r.values;
            ImuSample {
                t: v[0],
                gyro: Vector3::new(v[1], v[2], v[3]),
                accel: Vector3::new(v[4], v[5], v[6]),
            }
        })
        .collect())
}

/// Parses a GPS log (`t, lat_deg, lon_deg, h_m`) held in memory; `path` names it in errors.
pub fn parse_gps(path: &str, data: &[u8], opts: ReadOptions) -> Result<Vec<GpsFix>, IoError> {
    let table = parse_table(path, data, &GPS_COLUMNS, opts)?;
    table.check_range(&GPS_COLUMNS, 1, 90.0, "[-90, 90] deg")?;
    Ok(table
        .rows
        .iter()
        .map(|r| {
            let v = &r.values;
            GpsFix {
                t: v[0],
                lat: v[1].to_radians(),
                lon: v[2].to_radians(),
                h: v[3],
            }
        })
        .collect())
}

/// Parses a truth trajectory held in memory; `path` names it in errors. `ω_ib` is
/// reconstructed and the quaternion renormalised (see the module docs).
pub fn parse_truth(
    path: &str,
    data: &[u8],
    opts: ReadOptions,
) -> Result<Vec<TruthSample>, IoError> {
    let table = parse_table(path, data, &TRUTH_COLUMNS, opts)?;
    table.check_range(&TRUTH_COLUMNS, 1, 90.0, "[-90, 90] deg")?;
    table
        .rows
        .iter()
        .map(|r| {
            let v = &r.values;
            let q = Vector4::new(v[7], v[8], v[9], v[10]);
            let norm = q.norm();
            // Written so that a NaN norm (overflowed squares) is rejected too.
            let unit = (norm - 1.0).abs() <= 1e-3;
            if !unit {
                return Err(IoError::Quaternion {
                    path: table.path.clone(),
                    line: r.line,
                    column: table.columns[7] + 1,
                    norm,
                });
            }
            let q_nb = q / norm;
            let (lat, lon, h) = (v[1].to_radians(), v[2].to_radians(), v[3]);
            let v_ned = Vector3::new(v[4], v[5], v[6]);
            let omega_nb = Vector3::new(v[11], v[12], v[13]);
            let c_nb = quat_to_dcm(&q_nb).transpose();
            let omega_ib =
                omega_nb + c_nb * (earth_rate_ned(lat) + transport_rate_ned(lat, h, &v_ned));
            Ok(TruthSample {
                t: v[0],
                lat,
                lon,
                h,
                v_ned,
                q_nb,
                omega_nb,
                f_b: Vector3::new(v[14], v[15], v[16]),
                omega_ib,
                mach: f64::NAN,
                alpha: f64::NAN,
                mass: f64::NAN,
                thrust: f64::NAN,
                on_rail: false,
            })
        })
        .collect()
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, IoError> {
    std::fs::read(path).map_err(|source| IoError::File {
        path: path.display().to_string(),
        source,
    })
}

/// Reads an IMU log file (see [`parse_imu`]).
pub fn read_imu(path: &Path, opts: ReadOptions) -> Result<Vec<ImuSample>, IoError> {
    parse_imu(&path.display().to_string(), &read_bytes(path)?, opts)
}

/// Reads a GPS log file (see [`parse_gps`]).
pub fn read_gps(path: &Path, opts: ReadOptions) -> Result<Vec<GpsFix>, IoError> {
    parse_gps(&path.display().to_string(), &read_bytes(path)?, opts)
}

/// Reads a truth trajectory file (see [`parse_truth`]).
pub fn read_truth(path: &Path, opts: ReadOptions) -> Result<Vec<TruthSample>, IoError> {
    parse_truth(&path.display().to_string(), &read_bytes(path)?, opts)
}

/// Checks that the IMU and GPS time spans overlap (`imu`, `gps` name the logs in the
/// error). An empty log overlaps nothing.
pub fn check_overlap(imu: (&str, &[ImuSample]), gps: (&str, &[GpsFix])) -> Result<(), IoError> {
    let span = |first: Option<f64>, last: Option<f64>| {
        (first.unwrap_or(f64::NAN), last.unwrap_or(f64::NAN))
    };
    let (imu_start, imu_end) = span(imu.1.first().map(|s| s.t), imu.1.last().map(|s| s.t));
    let (gps_start, gps_end) = span(gps.1.first().map(|f| f.t), gps.1.last().map(|f| f.t));
    if gps_start <= imu_end && gps_end >= imu_start {
        return Ok(());
    }
    Err(IoError::NoOverlap {
        imu: imu.0.to_string(),
        imu_start,
        imu_end,
        gps: gps.0.to_string(),
        gps_start,
        gps_end,
    })
}

/// Reads an IMU and a GPS log, each with its options, and checks they overlap.
pub fn read_sensor_logs(
    imu: (&Path, ReadOptions),
    gps: (&Path, ReadOptions),
) -> Result<(Vec<ImuSample>, Vec<GpsFix>), IoError> {
    let imu_log = read_imu(imu.0, imu.1)?;
    let gps_log = read_gps(gps.0, gps.1)?;
    check_overlap(
        (&imu.0.display().to_string(), &imu_log),
        (&gps.0.display().to_string(), &gps_log),
    )?;
    Ok((imu_log, gps_log))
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
    let h = header(&TRUTH_COLUMNS);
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
    let h = header(&IMU_COLUMNS);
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
    let h = header(&GPS_COLUMNS);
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

/// Writes the logs of a (simulated) flight into `dir`: `truth.csv` if `truth` is given,
/// `imu.csv` and `gps.csv`; returns the files written.
pub fn write_logs(
    dir: &Path,
    truth: Option<&[TruthSample]>,
    imu: &[ImuSample],
    gps: &[GpsFix],
) -> Result<Vec<std::path::PathBuf>, IoError> {
    let mut files = Vec::new();
    if let Some(truth) = truth {
        files.push(dir.join("truth.csv"));
        write_truth(&files[0], truth)?;
    }
    let (i, g) = (dir.join("imu.csv"), dir.join("gps.csv"));
    write_imu(&i, imu)?;
    write_gps(&g, gps)?;
    files.extend([i, g]);
    Ok(files)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rocket::{Rocket, SimConfig};
    use crate::sensors::{simulate_sensors, SensorConfig};

    fn temp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("fusekit-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn logs_round_trip_and_truth_drives_the_sensor_simulation() {
        let flight = Rocket::rd08()
            .unwrap()
            .simulate(&SimConfig {
                duration: 4.0,
                ..SimConfig::default()
            })
            .unwrap();
        let log = simulate_sensors(&flight.samples, &SensorConfig::default()).unwrap();
        let (t, i, g) = (temp("truth.csv"), temp("imu.csv"), temp("gps.csv"));
        write_truth(&t, &flight.samples).unwrap();
        write_imu(&i, &log.imu).unwrap();
        write_gps(&g, &log.gps).unwrap();
        let (imu, gps) = read_sensor_logs((&i, ReadOptions::IMU), (&g, ReadOptions::GPS)).unwrap();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-11 * a.abs().max(1e-3);
        assert_eq!(imu.len(), log.imu.len());
        for (a, b) in imu.iter().zip(&log.imu) {
            assert!(close(a.t, b.t) && (a.gyro - b.gyro).amax() < 1e-14);
            assert!((a.accel - b.accel).amax() < 1e-11 * b.accel.amax().max(1.0));
        }
        for (a, b) in gps.iter().zip(&log.gps) {
            assert!(close(a.lat, b.lat) && close(a.lon, b.lon) && close(a.h, b.h));
        }
        // ω_ib is reconstructed from ω_nb, position and velocity to the file's precision,
        // so the sensors simulated from the file equal those simulated from the flight.
        let truth = read_truth(&t, ReadOptions::TRUTH).unwrap();
        let worst = truth
            .iter()
            .zip(&flight.samples)
            .map(|(a, b)| (a.omega_ib - b.omega_ib).amax())
            .fold(0.0, f64::max);
        assert!(worst < 1e-13, "ω_ib reconstruction error {worst} rad/s");
        let again = simulate_sensors(&truth, &SensorConfig::default()).unwrap();
        for (a, b) in again.imu.iter().zip(&log.imu) {
            assert!((a.gyro - b.gyro).amax() < 1e-12);
            assert!((a.accel - b.accel).amax() < 1e-11 * b.accel.amax().max(1.0));
        }
        assert!(truth[10].mach.is_nan() && !truth[10].on_rail);
    }

    #[test]
    fn columns_in_any_order_extra_ignored_comments_skipped() {
        let text = "# exported by another tool\nh_m, extra ,T,lon_deg,lat_deg\n641,x,0.0,-45.8,-23.2\n642,y,0.1,-45.8,-23.2\n";
        let gps = parse_gps("g.csv", text.as_bytes(), ReadOptions::GPS).unwrap();
        assert_eq!(gps.len(), 2);
        assert_eq!((gps[1].t, gps[1].h), (0.1, 642.0));
        assert_eq!(gps[0].lat, (-23.2f64).to_radians());
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let text = "t,lat_deg,lon_deg,h_m\n0,1,2,3\n0.1,1,oops,3\n";
        let e = parse_gps("g.csv", text.as_bytes(), ReadOptions::GPS).unwrap_err();
        assert_eq!(
            e.to_string(),
            "g.csv:3:3: `lon_deg` = \"oops\" is not a number"
        );
        let e = read_imu(Path::new("/nonexistent/imu.csv"), ReadOptions::IMU).unwrap_err();
        assert!(e.to_string().starts_with("/nonexistent/imu.csv: "), "{e}");
    }
}
