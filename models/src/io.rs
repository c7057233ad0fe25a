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
//! # Writing logs
//!
//! Numbers are written in Rust's shortest round-trip form (`{:e}`): a value read back is
//! bit for bit the value written — epoch-second times of a 2 kHz IMU included. (Latitude
//! and longitude are stored in radians but written in degrees; the degree value in the file
//! is exact, the conversion back to radians may differ from the original by 1 ulp.)
//!
//! Every file is written atomically ([`write_atomic`]): to a temporary file in the same
//! directory, synced to disk, then renamed onto the final name. A reader never sees a
//! half-written file, and a failed write leaves an existing file as it was.
//!
//! # Reading logs
//!
//! [`read_imu_log`], [`read_gps_log`] and [`read_truth_log`] (and their in-memory forms
//! `parse_*_log`) read the first three formats into a [`Log`], which keeps the line each
//! sample came from; [`read_imu`], [`read_gps`], [`read_truth`] and `parse_*` return the
//! samples alone. Columns are matched by header name (trimmed, case-insensitive), in any
//! order; extra columns are ignored; a line whose first non-blank character is `#` is a
//! comment, and blank lines are skipped (before the header too). Every row is checked, and
//! the first problem is an [`IoError`] naming the file, the line and the column — never a
//! panic, never a silently skipped row:
//! - a missing (or duplicated) required column, an unparsable number, NaN or ±∞;
//! - a time that repeats or goes backwards;
//! - a gap between consecutive times larger than [`ReadOptions::max_gap_s`] (with a
//!   relative tolerance of 1e-9, so that a nominal gap written in decimal passes; defaults:
//!   IMU 0.5 s, GPS 60 s — an outage the filter coasts through —, truth 1 s);
//! - a latitude outside ±90°, a longitude outside ±180°, a height outside
//!   [`HEIGHT_ENVELOPE_M`], a truth quaternion whose norm is not 1 within 1e-3 (it is then
//!   renormalised);
//! - an empty log, an IMU log of a single sample (no interval to integrate over); IMU and
//!   GPS logs whose time spans do not overlap ([`check_overlap`]).
//!
//! [`check_full_scale`] checks IMU readings against the sensor's range.
//!
//! A truth file read back is a trajectory usable for sensor simulation
//! ([`crate::sensors::simulate_sensors`]): the ideal gyro reading, which the file does not
//! hold, is reconstructed as `ω_ib = ω_nb + C_n2b (ω_ie^n + ω_en^n)` (earth rate and
//! transport rate at the sample's position and velocity, [`crate::earth`]), as the 6-DOF
//! simulator defines `ω_nb`. Mach, angle of attack, mass and thrust are unknown: NaN
//! (plots skip them), and `on_rail` is false.

use std::borrow::Cow;
use std::ffi::OsString;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use fusekit::manifold::quat_to_dcm;
use fusekit::Innovation;
use nalgebra::{Vector3, Vector4};

use crate::earth::{earth_rate_ned, transport_rate_ned};
use crate::ins::{NE, NX, NZ};
use crate::rd08::Estimate;
use crate::rocket::TruthSample;
use crate::sensors::{GpsFix, ImuFullScale, ImuSample};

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
    /// A CSV-level failure other than [`IoError::FieldCount`] and [`IoError::Utf8`].
    #[error("{path}: {source}")]
    Csv {
        /// The file.
        path: String,
        /// The cause.
        source: csv::Error,
    },
    /// A row whose number of fields differs from the header's.
    #[error("{path}:{line}: {found} fields, but the header has {expected}")]
    FieldCount {
        /// The file.
        path: String,
        /// 1-based line.
        line: u64,
        /// Fields on this line.
        found: u64,
        /// Fields in the header.
        expected: u64,
    },
    /// A field that is not valid UTF-8.
    #[error("{path}:{line}:{column}: not valid UTF-8")]
    Utf8 {
        /// The file.
        path: String,
        /// 1-based line.
        line: u64,
        /// 1-based column.
        column: usize,
    },
    /// The header lacks a required column.
    #[error("{path}:{line}: missing column `{column}` (the header has: {header})")]
    MissingColumn {
        /// The file.
        path: String,
        /// 1-based line of the header (after leading comments and blank lines).
        line: u64,
        /// The required column.
        column: &'static str,
        /// The header as found.
        header: String,
    },
    /// A required column appears twice in the header.
    #[error("{path}:{line}:{column}: column `{name}` appears twice (also column {first})")]
    DuplicateColumn {
        /// The file.
        path: String,
        /// 1-based line of the header (after leading comments and blank lines).
        line: u64,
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
    /// A value outside its physical range (or an IMU reading beyond the sensor's full
    /// scale).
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
        /// The allowed range, in words (with the configuration key that sets it, if any).
        range: String,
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
    /// A log with fewer data rows than its format needs (an IMU log needs two: one sample
    /// is no interval to integrate over).
    #[error(
        "{path}: {rows} data {}; an {kind} log needs at least {needed}",
        if *.rows == 1 { "row" } else { "rows" }
    )]
    TooFewRows {
        /// The file.
        path: String,
        /// The data rows found.
        rows: usize,
        /// The fewest the format accepts.
        needed: usize,
        /// The format (`"IMU"`).
        kind: &'static str,
    },
    /// A reader option or configuration value outside its domain.
    #[error("{option} = {value} {unit} must be {requirement}")]
    InvalidOption {
        /// The option (e.g. `max gap`, `sensors.full_scale.gyro_rad_s`).
        option: &'static str,
        /// The value given.
        value: f64,
        /// Its unit.
        unit: &'static str,
        /// What it must be.
        requirement: &'static str,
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
#[non_exhaustive]
pub struct ReadOptions {
    /// The largest gap allowed between consecutive times (s), with a relative tolerance of
    /// 1e-9; a larger one is an [`IoError::Gap`]. It must be positive (else an
    /// [`IoError::InvalidOption`]); `f64::INFINITY` disables the check.
    pub max_gap_s: f64,
}

impl ReadOptions {
    /// Options with the largest gap `max_gap_s` (s).
    pub const fn new(max_gap_s: f64) -> Self {
        Self { max_gap_s }
    }
    /// IMU logs: 0.5 s (50 samples at 100 Hz): the filter would hold one input over a
    /// longer gap.
    pub const IMU: ReadOptions = ReadOptions { max_gap_s: 0.5 };
    /// GPS logs: 60 s; shorter outages are data the filter coasts through.
    pub const GPS: ReadOptions = ReadOptions { max_gap_s: 60.0 };
    /// Truth logs: 1 s (the sensor simulation interpolates linearly between samples).
    pub const TRUTH: ReadOptions = ReadOptions { max_gap_s: 1.0 };
}

/// The ellipsoidal heights (m) a GPS or truth log may hold, `[low, high]`: from 2 km below
/// the ellipsoid (the lowest land, the Dead Sea shore, is about −430 m, and the geoid is
/// within ±110 m of the ellipsoid) to 1000 km (above any sounding-rocket apogee this crate
/// models). A value outside is a corrupt or mis-scaled field, not a flight.
pub const HEIGHT_ENVELOPE_M: [f64; 2] = [-2_000.0, 1_000_000.0];

/// Relative tolerance of the gap check: a gap written in decimal (0.5 s between
/// t = 0.6 and 1.1 is 0.5000000000000001 s) is the gap meant.
const GAP_TOLERANCE: f64 = 1e-9;

/// Relative tolerance of the full-scale check ([`check_full_scale`]).
const FULL_SCALE_TOLERANCE: f64 = 1e-9;

/// A log read from a file: the samples, and where each came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Log<T> {
    /// The file, as errors name it.
    pub path: String,
    /// The samples, in file order.
    pub samples: Vec<T>,
    /// The 1-based line of each sample: `lines[i]` holds `samples[i]`.
    pub lines: Vec<u64>,
    /// The 1-based file column of each of the format's required columns, in the format's
    /// order (IMU: `t, gx, gy, gz, ax, ay, az`), so errors about a sample can name its
    /// column; empty for a log not read from a file (the format's order is then assumed).
    pub columns: Vec<usize>,
}

impl<T> Log<T> {
    /// `"path:line"` of sample `index`; just the path for an index without a recorded
    /// line.
    pub fn at(&self, index: usize) -> String {
        match self.lines.get(index) {
            Some(line) => format!("{}:{line}", self.path),
            None => self.path.clone(),
        }
    }

    /// The 1-based file column of required column `k` of the format.
    fn column(&self, k: usize) -> usize {
        self.columns.get(k).copied().unwrap_or(k + 1)
    }
}

/// A log format: its name in errors, its required columns (the first is the time), and the
/// fewest data rows it accepts.
struct Format<const C: usize> {
    kind: &'static str,
    names: [&'static str; C],
    min_rows: usize,
}

/// IMU logs.
const IMU: Format<7> = Format {
    kind: "IMU",
    names: ["t", "gx", "gy", "gz", "ax", "ay", "az"],
    min_rows: 2,
};
/// GPS logs.
const GPS: Format<4> = Format {
    kind: "GPS",
    names: ["t", "lat_deg", "lon_deg", "h_m"],
    min_rows: 1,
};
/// Truth logs.
const TRUTH: Format<17> = Format {
    kind: "truth",
    names: [
        "t", "lat_deg", "lon_deg", "h_m", "vn", "ve", "vd", "q0", "q1", "q2", "q3", "p", "q", "r",
        "fx", "fy", "fz",
    ],
    min_rows: 1,
};

/// One validated data row: its line and the values in the required order.
struct Row<const C: usize> {
    line: u64,
    values: [f64; C],
}

/// A parsed table: rows plus where each required column sits in the file.
struct Table<const C: usize> {
    path: String,
    names: [&'static str; C],
    columns: [usize; C],
    rows: Vec<Row<C>>,
}

/// An allowed interval of one required column: its index, `[low, high]`, and in words.
struct Range {
    k: usize,
    low: f64,
    high: f64,
    words: String,
}

/// The latitude and longitude (degrees) and height ranges of GPS and truth logs, whose
/// columns 1, 2, 3 they are.
fn position_ranges() -> [Range; 3] {
    let [low, high] = HEIGHT_ENVELOPE_M;
    [
        Range {
            k: 1,
            low: -90.0,
            high: 90.0,
            words: "[-90, 90] deg".into(),
        },
        Range {
            k: 2,
            low: -180.0,
            high: 180.0,
            words: "[-180, 180] deg".into(),
        },
        Range {
            k: 3,
            low,
            high,
            words: format!("[{low}, {high}] m (HEIGHT_ENVELOPE_M)"),
        },
    ]
}

impl<const C: usize> Table<C> {
    /// An [`IoError::OutOfRange`] for the first row (in file order) with a value outside
    /// its range.
    fn check_ranges(&self, ranges: &[Range]) -> Result<(), IoError> {
        for r in &self.rows {
            for range in ranges {
                let value = r.values[range.k];
                if !(range.low..=range.high).contains(&value) {
                    return Err(IoError::OutOfRange {
                        path: self.path.clone(),
                        line: r.line,
                        column: self.columns[range.k] + 1,
                        name: self.names[range.k],
                        value,
                        range: range.words.clone(),
                    });
                }
            }
        }
        Ok(())
    }

    /// The rows turned into samples by `sample`, as a [`Log`].
    fn into_log<T>(
        self,
        sample: impl FnMut(&Row<C>) -> Result<T, IoError>,
    ) -> Result<Log<T>, IoError> {
        Ok(Log {
            samples: self.rows.iter().map(sample).collect::<Result<_, _>>()?,
            lines: self.rows.iter().map(|r| r.line).collect(),
            columns: self.columns.iter().map(|c| c + 1).collect(),
            path: self.path,
        })
    }
}

/// `data` with every comment line (first non-blank character `#`) and every line of only
/// spaces and tabs emptied but for its line terminator: the CSV reader skips empty lines,
/// so they are ignored while every later line keeps its number. A line that starts inside
/// a quoted field is left as it is.
fn blank_comment_lines(data: &[u8]) -> Cow<'_, [u8]> {
    let mut out: Option<Vec<u8>> = None;
    let mut quoted = false;
    let mut start = 0;
    while start < data.len() {
        let end = data[start..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(data.len(), |i| start + i + 1);
        let line = &data[start..end];
        let body = line
            .strip_suffix(b"\r\n")
            .or_else(|| line.strip_suffix(b"\n"))
            .unwrap_or(line);
        let first = body.iter().find(|&&b| b != b' ' && b != b'\t');
        let ignored = !quoted && !body.is_empty() && first.is_none_or(|&b| b == b'#');
        if ignored {
            out.get_or_insert_with(|| data[..start].to_vec())
                .extend_from_slice(&line[body.len()..]);
        } else {
            if let Some(out) = &mut out {
                out.extend_from_slice(line);
            }
            // `""` (an escaped quote) toggles twice: only an odd count changes the state.
            quoted ^= line.iter().filter(|&&b| b == b'"').count() % 2 == 1;
        }
        start = end;
    }
    out.map_or(Cow::Borrowed(data), Cow::Owned)
}

/// The line a record of `data` starts on, given where the CSV reader began reading it
/// (`byte`, `line`): the reader reports that position, before the empty lines it skips.
fn record_line(data: &[u8], byte: u64, line: u64) -> u64 {
    let rest = usize::try_from(byte).ok().and_then(|b| data.get(b..));
    let skipped = rest
        .unwrap_or_default()
        .iter()
        .take_while(|&&b| b == b'\n' || b == b'\r')
        .filter(|&&b| b == b'\n')
        .count();
    line + skipped as u64
}

/// Parses a CSV table of `format`, checking every rule of the module docs but the
/// format-specific ranges.
fn parse_table<const C: usize>(
    path: &str,
    data: &[u8],
    format: &Format<C>,
    opts: ReadOptions,
) -> Result<Table<C>, IoError> {
    if opts.max_gap_s.is_nan() || opts.max_gap_s <= 0.0 {
        return Err(IoError::InvalidOption {
            option: "max gap",
            value: opts.max_gap_s,
            unit: "s",
            requirement: "positive",
        });
    }
    let names = &format.names;
    let data = blank_comment_lines(data);
    // The CSV reader's own positions ignore the empty lines it skips: errors are located
    // here instead.
    let csv_err = |source: csv::Error| {
        let line = |pos: &Option<csv::Position>| {
            pos.as_ref()
                .map_or(0, |p| record_line(&data, p.byte(), p.line()))
        };
        match source.kind() {
            csv::ErrorKind::UnequalLengths {
                pos,
                expected_len,
                len,
            } => IoError::FieldCount {
                path: path.to_string(),
                line: line(pos),
                found: *len,
                expected: *expected_len,
            },
            csv::ErrorKind::Utf8 { pos, err } => IoError::Utf8 {
                path: path.to_string(),
                line: line(pos),
                column: err.field() + 1,
            },
            _ => IoError::Csv {
                path: path.to_string(),
                source,
            },
        }
    };
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(data.as_ref());
    let header = reader.headers().map_err(csv_err)?.clone();
    let header_line = record_line(&data, 0, 1);
    let mut columns = [0usize; C];
    for (k, name) in names.iter().enumerate() {
        let mut found = header
            .iter()
            .enumerate()
            .filter(|(_, h)| h.eq_ignore_ascii_case(name))
            .map(|(i, _)| i);
        columns[k] = found.next().ok_or_else(|| IoError::MissingColumn {
            path: path.to_string(),
            line: header_line,
            column: name,
            header: header.iter().collect::<Vec<_>>().join(", "),
        })?;
        if let Some(second) = found.next() {
            return Err(IoError::DuplicateColumn {
                path: path.to_string(),
                line: header_line,
                name,
                first: columns[k] + 1,
                column: second + 1,
            });
        }
    }
    let max_gap = opts.max_gap_s * (1.0 + GAP_TOLERANCE);
    let mut rows: Vec<Row<C>> = Vec::new();
    let mut record = csv::StringRecord::new();
    while reader.read_record(&mut record).map_err(csv_err)? {
        let line = record
            .position()
            .map_or(0, |p| record_line(&data, p.byte(), p.line()));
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
            if t - previous > max_gap {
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
    if rows.len() < format.min_rows {
        return Err(IoError::TooFewRows {
            path: path.to_string(),
            rows: rows.len(),
            needed: format.min_rows,
            kind: format.kind,
        });
    }
    Ok(Table {
        path: path.to_string(),
        names: format.names,
        columns,
        rows,
    })
}

/// Parses an IMU log (`t, gx, gy, gz, ax, ay, az`) held in memory; `path` names it in
/// errors. It needs at least two samples.
pub fn parse_imu_log(
    path: &str,
    data: &[u8],
    opts: ReadOptions,
) -> Result<Log<ImuSample>, IoError> {
    parse_table(path, data, &IMU, opts)?.into_log(|r| {
        let v = &r.values;
        Ok(ImuSample {
            t: v[0],
            gyro: Vector3::new(v[1], v[2], v[3]),
            accel: Vector3::new(v[4], v[5], v[6]),
        })
    })
}

/// Parses a GPS log (`t, lat_deg, lon_deg, h_m`) held in memory; `path` names it in errors.
pub fn parse_gps_log(path: &str, data: &[u8], opts: ReadOptions) -> Result<Log<GpsFix>, IoError> {
    let table = parse_table(path, data, &GPS, opts)?;
    table.check_ranges(&position_ranges())?;
    table.into_log(|r| {
        let v = &r.values;
        Ok(GpsFix {
            t: v[0],
            lat: v[1].to_radians(),
            lon: v[2].to_radians(),
            h: v[3],
        })
    })
}

/// Parses a truth trajectory held in memory; `path` names it in errors. `ω_ib` is
/// reconstructed and the quaternion renormalised (see the module docs).
pub fn parse_truth_log(
    path: &str,
    data: &[u8],
    opts: ReadOptions,
) -> Result<Log<TruthSample>, IoError> {
    let table = parse_table(path, data, &TRUTH, opts)?;
    table.check_ranges(&position_ranges())?;
    let (file, q_column) = (table.path.clone(), table.columns[7] + 1);
    table.into_log(|r| {
        let v = &r.values;
        let q = Vector4::new(v[7], v[8], v[9], v[10]);
        let norm = q.norm();
        // Written so that a NaN norm (overflowed squares) is rejected too.
        let unit = (norm - 1.0).abs() <= 1e-3;
        if !unit {
            return Err(IoError::Quaternion {
                path: file.clone(),
                line: r.line,
                column: q_column,
                norm,
            });
        }
        let q_nb = q / norm;
        let (lat, lon, h) = (v[1].to_radians(), v[2].to_radians(), v[3]);
        let v_ned = Vector3::new(v[4], v[5], v[6]);
        let omega_nb = Vector3::new(v[11], v[12], v[13]);
        let c_nb = quat_to_dcm(&q_nb).transpose();
        let omega_ib = omega_nb + c_nb * (earth_rate_ned(lat) + transport_rate_ned(lat, h, &v_ned));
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
}

/// Parses an IMU log held in memory (see [`parse_imu_log`]): the samples alone.
pub fn parse_imu(path: &str, data: &[u8], opts: ReadOptions) -> Result<Vec<ImuSample>, IoError> {
    parse_imu_log(path, data, opts).map(|log| log.samples)
}

/// Parses a GPS log held in memory (see [`parse_gps_log`]): the fixes alone.
pub fn parse_gps(path: &str, data: &[u8], opts: ReadOptions) -> Result<Vec<GpsFix>, IoError> {
    parse_gps_log(path, data, opts).map(|log| log.samples)
}

/// Parses a truth trajectory held in memory (see [`parse_truth_log`]): the samples alone.
pub fn parse_truth(
    path: &str,
    data: &[u8],
    opts: ReadOptions,
) -> Result<Vec<TruthSample>, IoError> {
    parse_truth_log(path, data, opts).map(|log| log.samples)
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, IoError> {
    std::fs::read(path).map_err(|source| IoError::File {
        path: path.display().to_string(),
        source,
    })
}

/// Reads an IMU log file, keeping each sample's line (see [`parse_imu_log`]).
pub fn read_imu_log(path: &Path, opts: ReadOptions) -> Result<Log<ImuSample>, IoError> {
    parse_imu_log(&path.display().to_string(), &read_bytes(path)?, opts)
}

/// Reads a GPS log file, keeping each fix's line (see [`parse_gps_log`]).
pub fn read_gps_log(path: &Path, opts: ReadOptions) -> Result<Log<GpsFix>, IoError> {
    parse_gps_log(&path.display().to_string(), &read_bytes(path)?, opts)
}

/// Reads a truth trajectory file, keeping each sample's line (see [`parse_truth_log`]).
pub fn read_truth_log(path: &Path, opts: ReadOptions) -> Result<Log<TruthSample>, IoError> {
    parse_truth_log(&path.display().to_string(), &read_bytes(path)?, opts)
}

/// Reads an IMU log file (see [`parse_imu_log`]): the samples alone.
pub fn read_imu(path: &Path, opts: ReadOptions) -> Result<Vec<ImuSample>, IoError> {
    read_imu_log(path, opts).map(|log| log.samples)
}

/// Reads a GPS log file (see [`parse_gps_log`]): the fixes alone.
pub fn read_gps(path: &Path, opts: ReadOptions) -> Result<Vec<GpsFix>, IoError> {
    read_gps_log(path, opts).map(|log| log.samples)
}

/// Reads a truth trajectory file (see [`parse_truth_log`]): the samples alone.
pub fn read_truth(path: &Path, opts: ReadOptions) -> Result<Vec<TruthSample>, IoError> {
    read_truth_log(path, opts).map(|log| log.samples)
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

/// Reads an IMU and a GPS log, each with its options, and checks they overlap; each
/// sample keeps its line.
pub fn read_sensor_log_pair(
    imu: (&Path, ReadOptions),
    gps: (&Path, ReadOptions),
) -> Result<(Log<ImuSample>, Log<GpsFix>), IoError> {
    let imu_log = read_imu_log(imu.0, imu.1)?;
    let gps_log = read_gps_log(gps.0, gps.1)?;
    check_overlap(
        (&imu_log.path, &imu_log.samples),
        (&gps_log.path, &gps_log.samples),
    )?;
    Ok((imu_log, gps_log))
}

/// Reads an IMU and a GPS log, each with its options, and checks they overlap (see
/// [`read_sensor_log_pair`]): the samples alone.
pub fn read_sensor_logs(
    imu: (&Path, ReadOptions),
    gps: (&Path, ReadOptions),
) -> Result<(Vec<ImuSample>, Vec<GpsFix>), IoError> {
    let (imu, gps) = read_sensor_log_pair(imu, gps)?;
    Ok((imu.samples, gps.samples))
}

/// Checks IMU readings against the sensor's full scale `fs`: a reading beyond it (relative
/// tolerance 1e-9) is an [`IoError::OutOfRange`] naming the file, line, column and the
/// configuration key, since a real IMU cannot report it; a NaN reading is refused too.
/// Returns the number of saturated samples: those with at least one axis at full scale
/// (within the tolerance), whose true value may have been larger.
///
/// Both full scales must be positive and finite ([`IoError::InvalidOption`]).
pub fn check_full_scale(log: &Log<ImuSample>, fs: &ImuFullScale) -> Result<usize, IoError> {
    const GYRO: (&str, &str) = ("sensors.full_scale.gyro_rad_s", "rad/s");
    const ACCEL: (&str, &str) = ("sensors.full_scale.accel_m_s2", "m/s²");
    for ((option, unit), value) in [(GYRO, fs.gyro_rad_s), (ACCEL, fs.accel_m_s2)] {
        if !(value.is_finite() && value > 0.0) {
            return Err(IoError::InvalidOption {
                option,
                value,
                unit,
                requirement: "positive and finite",
            });
        }
    }
    let mut saturated = 0;
    for (i, s) in log.samples.iter().enumerate() {
        let mut at_full_scale = false;
        for k in 1..7 {
            let (value, limit, (key, unit)) = if k < 4 {
                (s.gyro[k - 1], fs.gyro_rad_s, GYRO)
            } else {
                (s.accel[k - 4], fs.accel_m_s2, ACCEL)
            };
            // Written so that a NaN reading is refused too.
            let within = value.abs() <= limit * (1.0 + FULL_SCALE_TOLERANCE);
            if !within {
                return Err(IoError::OutOfRange {
                    path: log.path.clone(),
                    line: log.lines.get(i).copied().unwrap_or(0),
                    column: log.column(k),
                    name: IMU.names[k],
                    value,
                    range: format!("±{limit} {unit} ({key})"),
                });
            }
            at_full_scale |= value.abs() >= limit * (1.0 - FULL_SCALE_TOLERANCE);
        }
        saturated += usize::from(at_full_scale);
    }
    Ok(saturated)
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

/// Counter making the temporary names of one process unique (threads may write files of
/// the same name in one directory at once).
static TEMPORARIES: AtomicU64 = AtomicU64::new(0);

/// A temporary file next to its destination: removed when dropped, unless
/// [committed](Temporary::commit) onto the destination.
pub(crate) struct Temporary {
    path: PathBuf,
    destination: PathBuf,
    /// False once committed, or if the file at `path` is not this writer's.
    remove_on_drop: bool,
}

impl Temporary {
    /// Creates a new, empty temporary file in `destination`'s directory,
    /// `.{file name}.tmp-{pid}-{n}`, ending in `destination`'s extension again if
    /// `keep_extension` (for writers that choose the format by extension). An existing file
    /// of that name (left by another process) is never reused: the next name is tried.
    pub(crate) fn create(
        destination: &Path,
        keep_extension: bool,
    ) -> std::io::Result<(Self, File)> {
        let mut attempt = 0;
        loop {
            let mut temporary = Self::name(destination, keep_extension)?;
            match OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&temporary.path)
            {
                Ok(file) => return Ok((temporary, file)),
                Err(e) => {
                    temporary.remove_on_drop = false;
                    if e.kind() != std::io::ErrorKind::AlreadyExists || attempt == 16 {
                        return Err(e);
                    }
                    attempt += 1;
                }
            }
        }
    }

    /// A fresh temporary name for `destination` (see [`Temporary::create`]).
    fn name(destination: &Path, keep_extension: bool) -> std::io::Result<Self> {
        let Some(file_name) = destination.file_name() else {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "not a file name",
            ));
        };
        let n = TEMPORARIES.fetch_add(1, Ordering::Relaxed);
        let mut name = OsString::from(".");
        name.push(file_name);
        name.push(format!(".tmp-{}-{n}", std::process::id()));
        if let (true, Some(extension)) = (keep_extension, destination.extension()) {
            name.push(".");
            name.push(extension);
        }
        Ok(Temporary {
            path: destination.with_file_name(name),
            destination: destination.to_path_buf(),
            remove_on_drop: true,
        })
    }

    /// The temporary's path.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Syncs the complete temporary to disk and renames it onto the destination. On error
    /// the temporary is removed and the destination is as it was.
    pub(crate) fn commit(mut self) -> std::io::Result<()> {
        // Opened for writing: Windows cannot flush a file opened read-only.
        OpenOptions::new()
            .write(true)
            .open(&self.path)?
            .sync_all()?;
        std::fs::rename(&self.path, &self.destination)?;
        self.remove_on_drop = false;
        sync_directory(&self.destination);
        Ok(())
    }
}

impl Drop for Temporary {
    fn drop(&mut self) {
        if self.remove_on_drop {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Makes a rename into `path`'s directory durable where the system allows it (Unix); a
/// failure only loses durability, the rename itself has happened.
fn sync_directory(path: &Path) {
    #[cfg(unix)]
    if let Some(dir) = path.parent() {
        let dir = if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        };
        if let Ok(dir) = File::open(dir) {
            let _ = dir.sync_all();
        }
    }
    #[cfg(not(unix))]
    let _ = path;
}

/// Writes the file `path` atomically: `write` writes the whole content to a temporary file
/// in the same directory (`.{file name}.tmp-{pid}-{n}`, buffered), which is then synced to
/// disk and renamed onto `path`. On any error — `write`'s included — the temporary is
/// removed and `path` is untouched: an old file there stays as it was, and a reader sees
/// either the old file or the complete new one.
///
/// ```
/// # let dir = std::env::temp_dir().join(format!("fusekit-doc-atomic-{}", std::process::id()));
/// # std::fs::create_dir_all(&dir).unwrap();
/// # struct Removed(std::path::PathBuf);
/// # impl Drop for Removed { fn drop(&mut self) { let _ = std::fs::remove_dir_all(&self.0); } }
/// # let _removed = Removed(dir.clone());
/// use std::io::Write;
/// let path = dir.join("notes.txt");
/// fusekit_models::io::write_atomic(&path, |w| w.write_all(b"first")).unwrap();
/// let failed = fusekit_models::io::write_atomic(&path, |w| {
///     w.write_all(b"half of the second")?;
///     Err(std::io::Error::other("disk full"))
/// });
/// assert!(failed.is_err());
/// assert_eq!(std::fs::read(&path).unwrap(), b"first");
/// ```
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), IoError> {
    let written = (|| {
        let (temporary, file) = Temporary::create(path, false)?;
        let mut out = BufWriter::new(file);
        write(&mut out)?;
        // Flushed and closed before the rename (Windows cannot rename an open file).
        drop(out.into_inner().map_err(|e| e.into_error())?);
        temporary.commit()
    })();
    written.map_err(|source| IoError::File {
        path: path.display().to_string(),
        source,
    })
}

fn write_rows<I>(path: &Path, header: &[String], rows: I) -> Result<(), IoError>
where
    I: IntoIterator<Item = Vec<String>>,
{
    write_atomic(path, |out| {
        let mut w = csv::Writer::from_writer(out);
        w.write_record(header)?;
        for row in rows {
            w.write_record(&row)?;
        }
        w.flush()
    })
}

fn header(names: &[&str]) -> Vec<String> {
    names.iter().map(|s| s.to_string()).collect()
}

/// The shortest decimal form that parses back to the same `f64`, bit for bit.
fn nums(values: impl IntoIterator<Item = f64>) -> Vec<String> {
    values.into_iter().map(|v| format!("{v:e}")).collect()
}

/// Writes a truth trajectory.
pub fn write_truth(path: &Path, truth: &[TruthSample]) -> Result<(), IoError> {
    let h = header(&TRUTH.names);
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
    let h = header(&IMU.names);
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
    let h = header(&GPS.names);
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

/// Writes a text file (e.g. the printed table) next to the logs, atomically
/// ([`write_atomic`]).
pub fn write_text(path: &Path, text: &str) -> Result<(), IoError> {
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rocket::{Rocket, SimConfig};
    use crate::sensors::{simulate_sensors, SensorConfig};
    use crate::test_files::{empty_dir, listing};

    fn bits(v: &Vector3<f64>) -> [u64; 3] {
        [v[0].to_bits(), v[1].to_bits(), v[2].to_bits()]
    }

    #[test]
    fn imu_and_gps_round_trip_bit_for_bit() {
        // A 2 kHz IMU stamped in epoch seconds: 13 significant digits would merge
        // neighbouring stamps.
        let t0 = 1.7e9;
        assert_eq!(
            format!("{t0:.12e}"),
            format!("{:.12e}", t0 + 1.0 / 2000.0),
            "the old format collapses these times"
        );
        let awkward = [
            0.1,
            1.0 / 3.0,
            -0.0,
            5e-324,
            -1e-300,
            123.456_789_012_345_68,
        ];
        let imu: Vec<ImuSample> = (0..2000)
            .map(|k| {
                let x = k as f64;
                let a = awkward[k % awkward.len()];
                ImuSample {
                    t: t0 + x / 2000.0,
                    gyro: Vector3::new(a, x.sqrt() * 1e-3, -(x * 0.7).sin()),
                    accel: Vector3::new(x / 7.0, a * 1e3, -9.806_65 + x.cos() * 1e-6),
                }
            })
            .collect();
        let gps: Vec<GpsFix> = (0..200)
            .map(|k| {
                let x = k as f64;
                GpsFix {
                    t: t0 + x / 10.0,
                    lat: -0.405_054 + x * 1.234_567e-7,
                    lon: -0.801_2 - x / 3.0 * 1e-7,
                    h: 641.0 + x * 0.1 + 1.0 / 3.0,
                }
            })
            .collect();
        let dir = empty_dir("io-exact");
        let (i, g) = (dir.join("exact-imu.csv"), dir.join("exact-gps.csv"));
        write_imu(&i, &imu).unwrap();
        write_gps(&g, &gps).unwrap();
        let (imu_back, gps_back) =
            read_sensor_log_pair((&i, ReadOptions::IMU), (&g, ReadOptions::GPS)).unwrap();
        assert_eq!(imu_back.samples.len(), imu.len());
        for (a, b) in imu_back.samples.iter().zip(&imu) {
            assert_eq!(a.t.to_bits(), b.t.to_bits());
            assert_eq!(bits(&a.gyro), bits(&b.gyro), "t = {}", b.t);
            assert_eq!(bits(&a.accel), bits(&b.accel), "t = {}", b.t);
        }
        // Lines: the header is line 1, sample k is on line k + 2.
        assert_eq!(imu_back.lines[0], 2);
        assert_eq!(imu_back.lines[1999], 2001);
        assert_eq!(gps_back.samples.len(), gps.len());
        for (a, b) in gps_back.samples.iter().zip(&gps) {
            assert_eq!(
                (a.t.to_bits(), a.h.to_bits()),
                (b.t.to_bits(), b.h.to_bits())
            );
            // The file holds the exact degrees: the only change is the unit conversion.
            assert_eq!(a.lat.to_bits(), b.lat.to_degrees().to_radians().to_bits());
            assert_eq!(a.lon.to_bits(), b.lon.to_degrees().to_radians().to_bits());
            assert!((a.lat - b.lat).abs() <= f64::EPSILON * b.lat.abs());
        }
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
        let dir = empty_dir("io-logs");
        let (t, i, g) = (
            dir.join("truth.csv"),
            dir.join("imu.csv"),
            dir.join("gps.csv"),
        );
        let files = write_logs(&dir, Some(flight.samples.as_slice()), &log.imu, &log.gps);
        assert_eq!(files.unwrap(), [t.clone(), i.clone(), g.clone()]);
        let (imu, gps) = read_sensor_logs((&i, ReadOptions::IMU), (&g, ReadOptions::GPS)).unwrap();
        assert_eq!(imu, log.imu, "IMU bit for bit");
        assert_eq!(gps.len(), log.gps.len());
        for (a, b) in gps.iter().zip(&log.gps) {
            assert_eq!((a.t, a.h), (b.t, b.h));
            assert_eq!(a.lat, b.lat.to_degrees().to_radians());
        }
        // The truth comes back exactly but for the degree conversion of latitude and
        // longitude and the quaternion's renormalisation.
        let truth = read_truth(&t, ReadOptions::TRUTH).unwrap();
        assert_eq!(truth.len(), flight.samples.len());
        for (a, b) in truth.iter().zip(&flight.samples) {
            assert_eq!(
                (a.t, a.h, a.v_ned, a.omega_nb, a.f_b),
                (b.t, b.h, b.v_ned, b.omega_nb, b.f_b)
            );
            assert_eq!(a.lat, b.lat.to_degrees().to_radians());
            assert_eq!(a.lon, b.lon.to_degrees().to_radians());
            assert_eq!(a.q_nb, b.q_nb / b.q_nb.norm());
        }
        // ω_ib is reconstructed from ω_nb, position and velocity, so the sensors simulated
        // from the file equal those simulated from the flight.
        let worst = truth
            .iter()
            .zip(&flight.samples)
            .map(|(a, b)| (a.omega_ib - b.omega_ib).amax())
            .fold(0.0, f64::max);
        assert!(worst < 1e-13, "ω_ib reconstruction error {worst} rad/s");
        let again = simulate_sensors(&truth, &SensorConfig::default()).unwrap();
        for (a, b) in again.imu.iter().zip(&log.imu) {
            assert!((a.gyro - b.gyro).amax() < 1e-12);
            assert_eq!(a.accel, b.accel);
        }
        assert!(truth[10].mach.is_nan() && !truth[10].on_rail);
    }

    #[test]
    fn writes_are_atomic() {
        let dir = empty_dir("atomic");
        let path = dir.join("notes.txt");
        write_text(&path, "old").unwrap();
        assert_eq!(listing(&dir), ["notes.txt"]);
        // While being written, the content sits in a temporary next to the final name,
        // which still holds the old file.
        write_atomic(&path, |w| {
            w.write_all(b"new")?;
            let names = listing(&dir);
            assert_eq!(names.len(), 2, "{names:?}");
            let prefix = format!(".notes.txt.tmp-{}-", std::process::id());
            assert!(names[0].starts_with(&prefix), "{names:?}");
            assert_eq!(std::fs::read(&path)?, b"old");
            Ok(())
        })
        .unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "new");
        assert_eq!(listing(&dir), ["notes.txt"]);

        // A failed write: the old file stays as it was, and no temporary is left.
        let err = write_atomic(&path, |w| {
            w.write_all(&[b'x'; 100_000])?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert_eq!(err.to_string(), format!("{}: disk full", path.display()));
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "new");
        assert_eq!(listing(&dir), ["notes.txt"]);

        // A CSV writer whose rename fails (the final name is a directory): the directory
        // is untouched and the temporary removed.
        let busy = dir.join("imu.csv");
        std::fs::create_dir(&busy).unwrap();
        std::fs::write(busy.join("inside"), "kept").unwrap();
        let imu = [ImuSample {
            t: 0.0,
            gyro: Vector3::zeros(),
            accel: Vector3::zeros(),
        }];
        assert!(matches!(write_imu(&busy, &imu), Err(IoError::File { .. })));
        assert_eq!(listing(&dir), ["imu.csv", "notes.txt"]);
        assert_eq!(
            std::fs::read_to_string(busy.join("inside")).unwrap(),
            "kept"
        );
        // A folder that does not exist, and a path that names no file.
        assert!(write_gps(&dir.join("missing").join("gps.csv"), &[]).is_err());
        assert!(write_text(Path::new(""), "x").is_err());
        assert_eq!(listing(&dir), ["imu.csv", "notes.txt"]);
        // Every writer goes through the same path: an estimates file replaces the old one.
        let est = dir.join("est.csv");
        std::fs::write(&est, "old").unwrap();
        write_estimates(&est, &[]).unwrap();
        assert!(std::fs::read_to_string(&est).unwrap().starts_with("t,vn,"));
        assert_eq!(listing(&dir), ["est.csv", "imu.csv", "notes.txt"]);
        std::fs::remove_dir_all(&dir).unwrap();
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

    fn gps_err(text: &str) -> String {
        parse_gps("g.csv", text.as_bytes(), ReadOptions::GPS)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn comments_and_blank_lines_keep_line_numbers_exact() {
        // Header errors name the header's own line.
        let lead = "# exported\n\n   # indented comment\n \t\n";
        assert_eq!(
            gps_err(&format!("{lead}t,lat_deg,lon_deg\n0,1,2\n")),
            "g.csv:5: missing column `h_m` (the header has: t, lat_deg, lon_deg)"
        );
        assert_eq!(
            gps_err(&format!("{lead}t,lat_deg,lon_deg,h_m,T\n")),
            "g.csv:5:5: column `t` appears twice (also column 1)"
        );
        // Indented comments and blank lines between rows: later lines keep their numbers.
        let text = "t,lat_deg,lon_deg,h_m\n0,1,2,3\n  # a note\n\t#\n\n   \n0.1,1,2,3\n0.2,1,x,3\n";
        assert_eq!(
            gps_err(text),
            "g.csv:8:3: `lon_deg` = \"x\" is not a number"
        );
        let log = parse_gps_log(
            "g.csv",
            text.replace(",x,", ",2,").as_bytes(),
            ReadOptions::GPS,
        )
        .unwrap();
        assert_eq!(log.lines, [2, 7, 8]);
        assert_eq!(log.columns, [1, 2, 3, 4]);
        assert_eq!(log.at(1), "g.csv:7");
        assert_eq!(log.at(3), "g.csv");
        // The same with CRLF line ends.
        let crlf = text.replace('\n', "\r\n");
        assert_eq!(
            gps_err(&crlf),
            "g.csv:8:3: `lon_deg` = \"x\" is not a number"
        );
        // `#` inside a row is data, not a comment; a quoted field may span lines, and a
        // line inside it that starts with `#` is part of the field.
        assert_eq!(
            gps_err("t,lat_deg,lon_deg,h_m\n0,1,2,3 # m\n"),
            "g.csv:2:4: `h_m` = \"3 # m\" is not a number"
        );
        // Rows with the wrong number of fields and invalid UTF-8, after skipped lines.
        assert_eq!(
            gps_err("# c\nt,lat_deg,lon_deg,h_m\n0,1,2,3\n\n# c\n0.1,1,2\n"),
            "g.csv:6: 3 fields, but the header has 4"
        );
        let mut bytes = b"t,lat_deg,lon_deg,h_m\n  # c\n0,1,2,3\n0.1,1,".to_vec();
        bytes.extend_from_slice(b"\xff,3\n");
        let e = parse_gps("g.csv", &bytes, ReadOptions::GPS).unwrap_err();
        assert_eq!(e.to_string(), "g.csv:4:3: not valid UTF-8");
        let quoted = "t,lat_deg,lon_deg,h_m,note\n0,1,2,3,\"two\n# lines\"\n0.1,1,2,3,x\n";
        let log = parse_gps_log("g.csv", quoted.as_bytes(), ReadOptions::GPS).unwrap();
        assert_eq!(log.lines, [2, 4]);
    }

    #[test]
    fn the_gap_check_has_a_tolerance_and_its_option_is_validated() {
        let (a, b) = (0.6, 1.1);
        assert!(
            b - a > 0.5,
            "the test needs a gap a little over 0.5: {}",
            b - a
        );
        let opts = ReadOptions { max_gap_s: 0.5 };
        let text = format!("t,lat_deg,lon_deg,h_m\n{a},1,2,3\n{b},1,2,3\n");
        assert_eq!(parse_gps("g.csv", text.as_bytes(), opts).unwrap().len(), 2);
        let text = "t,lat_deg,lon_deg,h_m\n0.6,1,2,3\n1.1000001,1,2,3\n";
        let e = parse_gps("g.csv", text.as_bytes(), opts).unwrap_err();
        assert!(matches!(e, IoError::Gap { line: 3, .. }), "{e}");
        // An invalid maximum is refused before anything is read (even a malformed file).
        for (bad, words) in [(f64::NAN, "NaN"), (0.0, "0"), (-1.0, "-1")] {
            let e = parse_imu("i.csv", b"not a log", ReadOptions { max_gap_s: bad }).unwrap_err();
            assert_eq!(
                e.to_string(),
                format!("max gap = {words} s must be positive")
            );
        }
        let open = ReadOptions {
            max_gap_s: f64::INFINITY,
        };
        let text = "t,lat_deg,lon_deg,h_m\n0,1,2,3\n1e9,1,2,3\n";
        assert_eq!(parse_gps("g.csv", text.as_bytes(), open).unwrap().len(), 2);
    }

    #[test]
    fn an_imu_log_needs_two_samples() {
        let one = "t,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,-9.8\n";
        let e = parse_imu("imu.csv", one.as_bytes(), ReadOptions::IMU).unwrap_err();
        assert_eq!(
            e.to_string(),
            "imu.csv: 1 data row; an IMU log needs at least 2"
        );
        let two = format!("{one}0.01,0,0,0,0,0,-9.8\n");
        assert_eq!(
            parse_imu("imu.csv", two.as_bytes(), ReadOptions::IMU)
                .unwrap()
                .len(),
            2
        );
        // GPS and truth accept a single row.
        assert_eq!(
            parse_gps(
                "g.csv",
                b"t,lat_deg,lon_deg,h_m\n0,1,2,3\n",
                ReadOptions::GPS
            )
            .unwrap()
            .len(),
            1
        );
        let truth = "t,lat_deg,lon_deg,h_m,vn,ve,vd,q0,q1,q2,q3,p,q,r,fx,fy,fz\n0,-23,-45,641,0,0,0,1,0,0,0,0,0,0,0,0,-9.8\n";
        assert_eq!(
            parse_truth("x.csv", truth.as_bytes(), ReadOptions::TRUTH)
                .unwrap()
                .len(),
            1
        );
    }

    #[test]
    fn positions_outside_their_physical_range_are_refused() {
        let gps = |lat: &str, lon: &str, h: &str| {
            format!("t,lat_deg,lon_deg,h_m\n0,-23,-45,641\n1,{lat},{lon},{h}\n")
        };
        let envelope = "[-2000, 1000000] m (HEIGHT_ENVELOPE_M)";
        let cases = [
            (
                gps("90.5", "0", "0"),
                "g.csv:3:2: `lat_deg` = 90.5 is outside [-90, 90] deg".to_string(),
            ),
            (
                gps("0", "180.5", "0"),
                "g.csv:3:3: `lon_deg` = 180.5 is outside [-180, 180] deg".into(),
            ),
            (
                gps("0", "-181", "0"),
                "g.csv:3:3: `lon_deg` = -181 is outside [-180, 180] deg".into(),
            ),
            (
                gps("0", "0", "-1e6"),
                format!("g.csv:3:4: `h_m` = -1000000 is outside {envelope}"),
            ),
            (
                gps("0", "0", "-2000.5"),
                format!("g.csv:3:4: `h_m` = -2000.5 is outside {envelope}"),
            ),
            (
                gps("0", "0", "1000000.5"),
                format!("g.csv:3:4: `h_m` = 1000000.5 is outside {envelope}"),
            ),
        ];
        for (text, expected) in &cases {
            assert_eq!(&gps_err(text), expected);
        }
        // The bounds themselves are inside.
        let edge = gps("-90", "180", "1e6") + "2,90,-180,-2000\n";
        assert_eq!(
            parse_gps("g.csv", edge.as_bytes(), ReadOptions::GPS)
                .unwrap()
                .len(),
            3
        );
        // The first bad row in file order is reported, whichever column it is in.
        let text = "t,lat_deg,lon_deg,h_m\n0,-23,-45,-5000\n1,-100,-45,641\n";
        assert!(
            gps_err(text).starts_with("g.csv:2:4: `h_m`"),
            "{}",
            gps_err(text)
        );
        // Truth logs are held to the same ranges.
        let truth = |lon: &str, h: &str| {
            format!("t,lat_deg,lon_deg,h_m,vn,ve,vd,q0,q1,q2,q3,p,q,r,fx,fy,fz\n0,-23,{lon},{h},0,0,0,1,0,0,0,0,0,0,0,0,-9.8\n")
        };
        let err = |text: String| {
            parse_truth("x.csv", text.as_bytes(), ReadOptions::TRUTH)
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            err(truth("200", "641")),
            "x.csv:2:3: `lon_deg` = 200 is outside [-180, 180] deg"
        );
        assert_eq!(
            err(truth("-45", "-1e6")),
            format!("x.csv:2:4: `h_m` = -1000000 is outside {envelope}")
        );
    }

    #[test]
    fn readings_beyond_full_scale_are_refused_and_saturation_counted() {
        let fs = ImuFullScale::default();
        let g = fs.gyro_rad_s;
        // Columns reordered: errors name the file's column.
        let text = format!(
            "t,ax,ay,az,gx,gy,gz\n0,0,0,-9.8,0,0,0\n0.01,0,0,-9.8,{g},0,0\n0.02,-490.3325,0,-9.8,0,-{g},0\n0.03,0,0,-9.8,0,0,0\n"
        );
        let log = parse_imu_log("imu.csv", text.as_bytes(), ReadOptions::IMU).unwrap();
        assert_eq!(check_full_scale(&log, &fs).unwrap(), 2);
        let over = text.replace("0.03,0,0,-9.8,0,0,0", "0.03,0,0,-9.8,0,40,0");
        let log = parse_imu_log("imu.csv", over.as_bytes(), ReadOptions::IMU).unwrap();
        assert_eq!(
            check_full_scale(&log, &fs).unwrap_err().to_string(),
            format!("imu.csv:5:6: `gy` = 40 is outside ±{g} rad/s (sensors.full_scale.gyro_rad_s)")
        );
        let over = text.replace("-490.3325", "-491");
        let log = parse_imu_log("imu.csv", over.as_bytes(), ReadOptions::IMU).unwrap();
        assert_eq!(
            check_full_scale(&log, &fs).unwrap_err().to_string(),
            "imu.csv:4:2: `ax` = -491 is outside ±490.3325 m/s² (sensors.full_scale.accel_m_s2)"
        );
        // The full scale must be positive and finite.
        let log = parse_imu_log("imu.csv", text.as_bytes(), ReadOptions::IMU).unwrap();
        for (bad, expected) in [
            (
                ImuFullScale {
                    gyro_rad_s: 0.0,
                    ..fs
                },
                "sensors.full_scale.gyro_rad_s = 0 rad/s must be positive and finite",
            ),
            (
                ImuFullScale {
                    accel_m_s2: f64::NAN,
                    ..fs
                },
                "sensors.full_scale.accel_m_s2 = NaN m/s² must be positive and finite",
            ),
            (
                ImuFullScale {
                    accel_m_s2: f64::INFINITY,
                    ..fs
                },
                "sensors.full_scale.accel_m_s2 = inf m/s² must be positive and finite",
            ),
        ] {
            assert_eq!(
                check_full_scale(&log, &bad).unwrap_err().to_string(),
                expected
            );
        }
        // A simulated IMU that saturates: the file shows as many saturated samples as the
        // simulation clipped.
        let truth: Vec<TruthSample> = (0..=200)
            .map(|k| TruthSample {
                t: k as f64 * 0.01,
                lat: -0.4,
                lon: -0.8,
                h: 641.0,
                v_ned: Vector3::zeros(),
                q_nb: Vector4::new(1.0, 0.0, 0.0, 0.0),
                omega_nb: Vector3::zeros(),
                f_b: Vector3::new(0.0, 0.0, -9.79),
                omega_ib: Vector3::new(0.0, 0.0, k as f64 * 0.01),
                mach: 0.0,
                alpha: 0.0,
                mass: 1.0,
                thrust: 0.0,
                on_rail: true,
            })
            .collect();
        let cfg = SensorConfig {
            full_scale: ImuFullScale {
                gyro_rad_s: 1.5,
                ..fs
            },
            ..SensorConfig::default()
        };
        let sim = simulate_sensors(&truth, &cfg).unwrap();
        assert!(
            sim.saturated > 40 && sim.saturated < 60,
            "{}",
            sim.saturated
        );
        let dir = empty_dir("io-saturated");
        let path = dir.join("saturated-imu.csv");
        write_imu(&path, &sim.imu).unwrap();
        let log = read_imu_log(&path, ReadOptions::IMU).unwrap();
        assert_eq!(
            check_full_scale(&log, &cfg.full_scale).unwrap(),
            sim.saturated
        );
    }
}
