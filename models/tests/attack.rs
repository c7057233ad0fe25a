//! Hostile input for the `fusekit` binary, each case run as a process in a folder of its
//! own.
//!
//! The matrix:
//! - **logs** (IMU and GPS read by `run`, truth read by `sense`): missing, duplicated,
//!   extra and reordered columns; unparsable, NaN and infinite fields; ragged rows; garbage
//!   and invalid UTF-8; empty and header-only files; times that repeat, go backwards or
//!   leave a gap; comments, a BOM and CRLF; positions and quaternions outside their range;
//!   IMU readings beyond the full scale; a missing file and a folder given as a file;
//! - **scenario files**: misspelt keys and tables, unknown fields, values outside their
//!   domain, bad syntax, a missing file, a pad wait on a log that has none;
//! - **command lines and output folders**: invalid numbers, unknown options and engines,
//!   an output that is a file, logs that would be replaced, outputs that are inputs, stale
//!   outputs, the written `scenario.toml` read back;
//! - **coverage**: GPS logs that do not cover the IMU log;
//! - **a filter that fails mid-run**, on every engine: its partial estimates;
//! - **a closed stdout**, **epoch-second times at 2 kHz**, **the summary line**;
//! - **runs killed at random moments**: no final name ever holds a truncated file.
//!
//! A refused input exits 1 with `fusekit: ` and a message naming the file and line (or the
//! key), never panics, and writes nothing; a usage error exits 2.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use Kind::{Gps, Imu, Truth};

// ---------------------------------------------------------------------------------------
// Fixture and process helpers
// ---------------------------------------------------------------------------------------

/// The binary (a private copy, so that a concurrent build cannot replace it under a
/// running case) and the 6 s RD-08 flight every case starts from.
struct Fixture {
    bin: PathBuf,
    root: PathBuf,
    imu: String,
    gps: String,
    truth: String,
    scenario: String,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let top = Path::new(env!("CARGO_TARGET_TMPDIR")).join("attack");
        remove_stale(&top);
        let root = top.join(std::process::id().to_string());
        let _ = fs::remove_dir_all(&root);
        fs::create_dir_all(root.join("bin")).unwrap();
        let built = Path::new(env!("CARGO_BIN_EXE_fusekit"));
        let bin = root.join("bin").join(built.file_name().unwrap());
        fs::copy(built, &bin).unwrap();
        let made = execute(
            &bin,
            &["simulate", "--duration", "6", "--out", "base"],
            &root,
        );
        assert_ok(&made);
        let read = |name: &str| fs::read_to_string(root.join("base").join(name)).unwrap();
        let fixture = Fixture {
            imu: read("imu.csv"),
            gps: read("gps.csv"),
            truth: read("truth.csv"),
            scenario: read("scenario.toml"),
            bin,
            root,
        };
        assert_eq!(Table::parse(&fixture.imu).rows.len(), 601);
        assert_eq!(Table::parse(&fixture.gps).rows.len(), 61);
        fixture
    })
}

/// Removes the folders of earlier test processes that are gone (Linux: by `/proc`).
fn remove_stale(top: &Path) {
    let (Ok(entries), true) = (fs::read_dir(top), Path::new("/proc/self").exists()) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.parse::<u32>().is_ok() && !Path::new("/proc").join(&name).exists() {
            let _ = fs::remove_dir_all(entry.path());
        }
    }
}

/// One finished process.
struct Outcome {
    args: Vec<String>,
    status: ExitStatus,
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

impl Outcome {
    fn new(args: &[&str], output: Output) -> Self {
        Outcome {
            args: args.iter().map(|s| s.to_string()).collect(),
            status: output.status,
            code: output.status.code(),
            stdout: String::from_utf8_lossy(&output.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
        }
    }

    fn context(&self) -> String {
        format!(
            "fusekit {}\nstatus: {:?}\n--- stdout ---\n{}\n--- stderr ---\n{}",
            self.args.join(" "),
            self.status,
            self.stdout,
            self.stderr
        )
    }
}

/// Retries a process start that failed with ETXTBSY (an executable just copied while
/// another thread forked).
fn retry<T>(mut start: impl FnMut() -> std::io::Result<T>) -> T {
    let mut tries = 0;
    loop {
        match start() {
            Ok(v) => return v,
            Err(e) if e.raw_os_error() == Some(26) && tries < 20 => {
                tries += 1;
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => panic!("cannot start fusekit: {e}"),
        }
    }
}

fn command(bin: &Path, args: &[&str], cwd: &Path) -> Command {
    let mut cmd = Command::new(bin);
    cmd.args(args)
        .current_dir(cwd)
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .stdin(Stdio::null());
    cmd
}

fn execute(bin: &Path, args: &[&str], cwd: &Path) -> Outcome {
    let output = retry(|| command(bin, args, cwd).output());
    Outcome::new(args, output)
}

/// `fusekit args` in `cwd`: exit status, stdout, stderr.
fn run(args: &[&str], cwd: &Path) -> Outcome {
    execute(&fixture().bin, args, cwd)
}

/// Starts `fusekit args` in `cwd`, its stdout and stderr piped (or discarded).
fn spawn(args: &[&str], cwd: &Path, piped: bool) -> Child {
    let pipe = || if piped { Stdio::piped() } else { Stdio::null() };
    retry(|| {
        command(&fixture().bin, args, cwd)
            .stdout(pipe())
            .stderr(pipe())
            .spawn()
    })
}

// ---------------------------------------------------------------------------------------
// Assertions
// ---------------------------------------------------------------------------------------

/// Exit 0, 1 or 2 — never a signal, never a panic.
fn assert_no_panic(out: &Outcome) {
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(
            out.status.signal(),
            None,
            "killed by a signal\n{}",
            out.context()
        );
    }
    assert!(
        matches!(out.code, Some(0..=2)),
        "unexpected exit code\n{}",
        out.context()
    );
    assert!(
        !out.stderr.contains("panicked") && !out.stderr.contains("RUST_BACKTRACE"),
        "the binary panicked\n{}",
        out.context()
    );
}

fn assert_ok(out: &Outcome) {
    assert_no_panic(out);
    assert_eq!(out.code, Some(0), "expected success\n{}", out.context());
}

/// `needle` occurs in `text`; a needle ending in a digit ("imu.csv:30") must not continue
/// with another digit ("imu.csv:301").
fn contains_needle(text: &str, needle: &str) -> bool {
    let digit = needle.ends_with(|c: char| c.is_ascii_digit());
    text.match_indices(needle)
        .any(|(i, _)| !digit || !text[i + needle.len()..].starts_with(|c: char| c.is_ascii_digit()))
}

/// Exit `code` (1: stderr starts with `fusekit: `; 2: a usage error), stderr naming every
/// needle.
fn assert_error(out: &Outcome, code: i32, needles: &[&str]) {
    assert_no_panic(out);
    assert_eq!(out.code, Some(code), "wrong exit code\n{}", out.context());
    match code {
        1 => assert!(
            out.stderr.starts_with("fusekit: "),
            "stderr does not start with `fusekit: `\n{}",
            out.context()
        ),
        2 => assert!(
            out.stderr.starts_with("error: "),
            "not a usage error\n{}",
            out.context()
        ),
        _ => {}
    }
    for needle in needles {
        assert!(
            contains_needle(&out.stderr, needle),
            "stderr does not name {needle:?}\n{}",
            out.context()
        );
    }
}

/// The sorted names in `dir` (empty if it does not exist).
fn listing(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    names
}

/// A CSV output, checked complete: a header, then rows of its field count, and a final
/// newline.
fn parse_output(path: &Path) -> Table {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        text.ends_with('\n'),
        "{}: does not end with a newline (truncated)",
        path.display()
    );
    let table = Table::parse(&text);
    assert!(
        !table.header.is_empty() && !table.header[0].is_empty(),
        "{}: no header",
        path.display()
    );
    for (i, row) in table.rows.iter().enumerate() {
        assert_eq!(
            row.len(),
            table.header.len(),
            "{}:{}: {} fields, header {}",
            path.display(),
            i + 2,
            row.len(),
            table.header.len()
        );
    }
    table
}

/// No staging folder or temporary left in `out`, and every CSV in it complete.
fn assert_clean(out: &Path) {
    for name in listing(out) {
        assert!(
            !name.starts_with(".fusekit-staging-"),
            "{}: staging folder left: {name}",
            out.display()
        );
        assert!(
            !name.contains(".tmp"),
            "{}: temporary left: {name}",
            out.display()
        );
        if name.ends_with(".csv") {
            parse_output(&out.join(&name));
        }
    }
}

/// A refused command wrote nothing: `out` is absent or empty.
fn assert_nothing_written(out: &Path) {
    let names = listing(out);
    assert!(
        names.is_empty(),
        "{}: written after an error: {names:?}",
        out.display()
    );
}

// ---------------------------------------------------------------------------------------
// Logs as tables, and the folder of one case
// ---------------------------------------------------------------------------------------

/// A CSV text split into fields (the logs written by the binary hold no quotes).
#[derive(Clone, Debug)]
struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    fn parse(text: &str) -> Table {
        let mut lines = text.lines();
        let split = |l: &str| l.split(',').map(str::to_string).collect::<Vec<_>>();
        let header = lines.next().map(split).unwrap_or_default();
        Table {
            header,
            rows: lines.map(split).collect(),
        }
    }

    fn text(&self) -> String {
        let mut s = self.header.join(",");
        s.push('\n');
        for row in &self.rows {
            s.push_str(&row.join(","));
            s.push('\n');
        }
        s
    }

    fn t(&self, i: usize) -> f64 {
        self.rows[i][0].parse().unwrap()
    }

    fn times(&self) -> Vec<f64> {
        (0..self.rows.len()).map(|i| self.t(i)).collect()
    }

    /// Adds `by` seconds to the times of rows `from..`.
    fn shift(&mut self, from: usize, by: f64) {
        for row in &mut self.rows[from..] {
            let t: f64 = row[0].parse().unwrap();
            row[0] = format!("{}", t + by);
        }
    }

    /// Keeps the rows whose time passes `keep`.
    fn retain(&mut self, keep: impl Fn(f64) -> bool) {
        self.rows.retain(|r| keep(r[0].parse().unwrap()));
    }

    fn remove_column(&mut self, k: usize) -> String {
        for row in &mut self.rows {
            row.remove(k);
        }
        self.header.remove(k)
    }
}

/// `text` with the first `@BAD@` replaced by `bytes`.
fn splice(text: &str, bytes: &[u8]) -> Vec<u8> {
    let (a, b) = text.split_once("@BAD@").expect("no @BAD@ marker");
    [a.as_bytes(), bytes, b.as_bytes()].concat()
}

/// A small LCG (Knuth's MMIX constants): deterministic garbage and kill delays.
struct Lcg(u64);

impl Lcg {
    fn step(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        self.0 >> 33
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        self.step() as f64 / (1u64 << 31) as f64
    }

    fn byte(&mut self) -> u8 {
        (self.step() & 0xff) as u8
    }
}

/// The three log formats and where the matrix corrupts each.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Imu,
    Gps,
    Truth,
}

impl Kind {
    fn file(self) -> &'static str {
        match self {
            Imu => "imu.csv",
            Gps => "gps.csv",
            Truth => "truth.csv",
        }
    }

    fn table(self) -> Table {
        let f = fixture();
        Table::parse(match self {
            Imu => &f.imu,
            Gps => &f.gps,
            Truth => &f.truth,
        })
    }

    /// The data row corrupted (0-based): mid-file.
    fn row(self) -> usize {
        match self {
            Imu | Truth => 300,
            Gps => 30,
        }
    }

    /// The numeric column corrupted (0-based): gx, lat_deg, vn.
    fn col(self) -> usize {
        match self {
            Imu | Gps => 1,
            Truth => 4,
        }
    }

    /// The required column dropped (0-based): gz, h_m, q2.
    fn dropped(self) -> usize {
        match self {
            Imu | Gps => 3,
            Truth => 9,
        }
    }

    /// The files a command that reads this log writes when it succeeds.
    fn outputs(self) -> &'static [&'static str] {
        match self {
            Imu | Gps => &["estimates_ekf.csv", "innovations_ekf.csv", "scenario.toml"],
            Truth => &["imu.csv", "gps.csv", "scenario.toml"],
        }
    }
}

/// The 1-based file line of data row `index` under a header on line 1.
fn line(index: usize) -> usize {
    index + 2
}

/// One case's folder: the fixture's logs, and `out` for the outputs.
struct Case {
    dir: PathBuf,
}

impl Case {
    fn new(name: &str) -> Case {
        let f = fixture();
        let dir = f.root.join("cases").join(name);
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        for (file, text) in [
            ("imu.csv", &f.imu),
            ("gps.csv", &f.gps),
            ("truth.csv", &f.truth),
        ] {
            fs::write(dir.join(file), text).unwrap();
        }
        Case { dir }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    fn write(&self, name: &str, data: impl AsRef<[u8]>) {
        let path = self.path(name);
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent).unwrap();
        }
        fs::write(path, data).unwrap();
    }

    fn read(&self, name: &str) -> Vec<u8> {
        fs::read(self.path(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
    }

    fn out(&self) -> PathBuf {
        self.path("out")
    }

    fn run(&self, args: &[&str]) -> Outcome {
        run(args, &self.dir)
    }

    /// The command that reads a log of `kind` from `file` (`run` for IMU and GPS, `sense`
    /// for truth), into `out`.
    fn read_log(&self, kind: Kind, file: &str, extra: &[&str]) -> Outcome {
        let mut args = match kind {
            Imu => vec!["run", "--imu", file, "--gps", "gps.csv"],
            Gps => vec!["run", "--imu", "imu.csv", "--gps", file],
            Truth => vec!["sense", "--truth", file],
        };
        args.extend(["--out", "out"]);
        args.extend_from_slice(extra);
        self.run(&args)
    }

    /// `cmd` with `--config config` on the fixture's logs, into `out`.
    fn with_config(&self, cmd: Cmd, config: &str) -> Outcome {
        match cmd {
            Cmd::Run => self.run(&[
                "run", "--config", config, "--imu", "imu.csv", "--gps", "gps.csv", "--out", "out",
            ]),
            Cmd::Simulate => self.run(&["simulate", "--config", config, "--out", "out"]),
            Cmd::Sense => self.run(&[
                "sense",
                "--config",
                config,
                "--truth",
                "truth.csv",
                "--out",
                "out",
            ]),
        }
    }
}

/// A log of `kind` holding `data` is refused: exit 1, stderr naming `needles`, nothing
/// written.
fn refused(name: &str, kind: Kind, data: impl AsRef<[u8]>, extra: &[&str], needles: &[&str]) {
    let case = Case::new(name);
    case.write(kind.file(), data);
    let out = case.read_log(kind, kind.file(), extra);
    assert_error(&out, 1, needles);
    assert_nothing_written(&case.out());
}

/// A log of `kind` holding `data` is accepted: exit 0, complete outputs.
fn accepted(name: &str, kind: Kind, data: impl AsRef<[u8]>, extra: &[&str]) {
    let case = Case::new(name);
    case.write(kind.file(), data);
    let out = case.read_log(kind, kind.file(), extra);
    assert_ok(&out);
    assert_clean(&case.out());
    for file in kind.outputs() {
        assert!(
            case.out().join(file).is_file(),
            "{file} not written\n{}",
            out.context()
        );
    }
    let first = case.out().join(kind.outputs()[0]);
    assert!(parse_output(&first).rows.len() > 100, "{}", first.display());
}

/// Generates one `#[test]` per line: `name: function(arguments);` calls
/// `function("name", arguments)`.
macro_rules! cases {
    ($($name:ident: $case:ident($($arg:expr),* $(,)?);)*) => {
        $(
            #[test]
            fn $name() {
                $case(stringify!($name) $(, $arg)*)
            }
        )*
    };
}

// ---------------------------------------------------------------------------------------
// A. The parser matrix
// ---------------------------------------------------------------------------------------

fn missing_column(name: &str, kind: Kind) {
    let mut t = kind.table();
    let column = t.remove_column(kind.dropped());
    let needle = format!("{}:1: missing column `{column}`", kind.file());
    refused(name, kind, t.text(), &[], &[&needle]);
}

fn duplicated_column(name: &str, kind: Kind) {
    let mut t = kind.table();
    let n = t.header.len();
    let twice = t.header[1].clone();
    // Header names match case-insensitively: an upper-case copy is the same column.
    t.header.push(twice.to_uppercase());
    for row in &mut t.rows {
        let v = row[1].clone();
        row.push(v);
    }
    let needle = format!(
        "{}:1:{}: column `{twice}` appears twice (also column 2)",
        kind.file(),
        n + 1
    );
    refused(name, kind, t.text(), &[], &[&needle]);
}

fn not_a_number(name: &str, kind: Kind) {
    let mut t = kind.table();
    let (r, c) = (kind.row(), kind.col());
    t.rows[r][c] = "1.2.3".into();
    let needle = format!(
        "{}:{}:{}: `{}` = \"1.2.3\" is not a number",
        kind.file(),
        line(r),
        c + 1,
        t.header[c]
    );
    refused(name, kind, t.text(), &[], &[&needle]);
}

fn non_finite(name: &str, kind: Kind, value: &str) {
    let mut t = kind.table();
    let (r, c) = (kind.row(), kind.col());
    t.rows[r][c] = value.into();
    let shown = value.parse::<f64>().unwrap();
    let needle = format!(
        "{}:{}:{}: `{}` = {shown} is not finite",
        kind.file(),
        line(r),
        c + 1,
        t.header[c]
    );
    refused(name, kind, t.text(), &[], &[&needle]);
}

fn ragged(name: &str, kind: Kind, more: bool) {
    let mut t = kind.table();
    let r = kind.row();
    let n = t.header.len();
    if more {
        t.rows[r].push("0".into());
    } else {
        t.rows[r].pop();
    }
    let found = if more { n + 1 } else { n - 1 };
    let needle = format!(
        "{}:{}: {found} fields, but the header has {n}",
        kind.file(),
        line(r)
    );
    refused(name, kind, t.text(), &[], &[&needle]);
}

fn garbage_row(name: &str, kind: Kind) {
    let mut t = kind.table();
    let r = kind.row();
    t.rows[r] = vec!["@BAD@".into()];
    let mut lcg = Lcg(0x6a72_6261_6765);
    let bytes: Vec<u8> = std::iter::repeat_with(|| lcg.byte())
        .filter(|b| *b != 0 && !b"\n\r\",# \t".contains(b))
        .take(48)
        .collect();
    let needle = format!("{}:{}:", kind.file(), line(r));
    refused(name, kind, splice(&t.text(), &bytes), &[], &[&needle]);
}

fn garbage_file(name: &str, kind: Kind) {
    let mut lcg = Lcg(0xdead_beef ^ kind.file().len() as u64);
    let mut bytes: Vec<u8> = std::iter::repeat_with(|| lcg.byte()).take(4096).collect();
    bytes[0] = b'x';
    let needle = format!("{}:1:", kind.file());
    refused(name, kind, bytes, &[], &[&needle]);
}

fn invalid_utf8(name: &str, kind: Kind) {
    let mut t = kind.table();
    let (r, c) = (kind.row(), kind.col());
    t.rows[r][c] = "@BAD@".into();
    let needle = format!("{}:{}:{}: not valid UTF-8", kind.file(), line(r), c + 1);
    refused(name, kind, splice(&t.text(), b"1\xff\xfe"), &[], &[&needle]);
}

fn empty_file(name: &str, kind: Kind) {
    let needle = format!("{}:1", kind.file());
    refused(name, kind, "", &[], &[&needle]);
}

fn header_only(name: &str, kind: Kind) {
    let t = kind.table();
    let text = format!("{}\n", t.header.join(","));
    let needle = format!("{}: no data rows", kind.file());
    refused(name, kind, text, &[], &[&needle]);
}

fn time_not_increasing(name: &str, kind: Kind, back: usize) {
    let mut t = kind.table();
    let r = kind.row();
    t.rows[r][0] = t.rows[r - back][0].clone();
    let needle = format!("{}:{}:1: time t = ", kind.file(), line(r));
    refused(name, kind, t.text(), &[], &[&needle, "does not increase"]);
}

/// A log with a gap: the table, the line after the gap, the options that refuse it and
/// the options that let it pass.
fn with_gap(
    kind: Kind,
) -> (
    Table,
    usize,
    &'static [&'static str],
    &'static [&'static str],
) {
    let mut t = kind.table();
    let r = kind.row();
    match kind {
        Imu => {
            t.shift(r, 1.0);
            (t, line(r), &[], &["--max-imu-gap", "2"])
        }
        Gps => {
            // 3.0 s, then 5.1 s: 2.1 s without a fix.
            t.rows.drain(r + 1..r + 21);
            (
                t,
                line(r + 1),
                &["--max-gps-gap", "1"],
                &["--max-gps-gap", "3"],
            )
        }
        Truth => {
            t.shift(r, 2.0);
            (t, line(r), &[], &["--max-truth-gap", "3"])
        }
    }
}

fn gap_refused(name: &str, kind: Kind) {
    let (t, at, refuse, _) = with_gap(kind);
    let needle = format!("{}:{at}:1: gap of", kind.file());
    refused(
        name,
        kind,
        t.text(),
        refuse,
        &[&needle, "exceeds the maximum"],
    );
}

fn gap_allowed_when_raised(name: &str, kind: Kind) {
    let (t, _, _, pass) = with_gap(kind);
    accepted(name, kind, t.text(), pass);
}

fn nominal_gap(name: &str, kind: Kind) {
    let (a, b) = (0.6f64, 1.1f64);
    assert!(
        b - a > 0.5,
        "the case needs a decimal gap a little over 0.5 s"
    );
    let mut t = kind.table();
    t.retain(|x| !(x > a && x < b));
    let times = t.times();
    assert!(times.windows(2).any(|w| w[0] == a && w[1] == b));
    let extra: &[&str] = match kind {
        Imu => &[],
        Gps => &["--max-gps-gap", "0.5"],
        Truth => &["--max-truth-gap", "0.5"],
    };
    accepted(name, kind, t.text(), extra);
}

fn comments(name: &str, kind: Kind) {
    let text = kind.table().text();
    let lines: Vec<&str> = text.lines().collect();
    let mut commented: Vec<&str> = vec![
        "# exported by a test rig",
        "   # indented, before the header",
    ];
    commented.extend(&lines[..11]);
    commented.extend([
        "# a note between rows",
        "    # indented",
        "\t# after a tab",
        "",
    ]);
    commented.extend(&lines[11..]);
    accepted(name, kind, commented.join("\n") + "\n", &[]);
}

fn comments_then_header_missing_column(name: &str, kind: Kind) {
    let mut t = kind.table();
    let column = t.remove_column(kind.dropped());
    let text = format!("# exported\n\n   # indented comment\n{}", t.text());
    let needle = format!("{}:4: missing column `{column}`", kind.file());
    refused(name, kind, text, &[], &[&needle]);
}

fn bom(name: &str, kind: Kind) {
    accepted(name, kind, format!("\u{feff}{}", kind.table().text()), &[]);
}

fn crlf(name: &str, kind: Kind) {
    accepted(name, kind, kind.table().text().replace('\n', "\r\n"), &[]);
}

fn extra_and_reordered_columns(name: &str, kind: Kind) {
    let t = kind.table();
    let reorder = |row: &Vec<String>, note: &str| {
        let mut r: Vec<String> = row.iter().rev().cloned().collect();
        r.insert(2, note.to_string());
        r
    };
    let moved = Table {
        header: reorder(&t.header, "note"),
        rows: t.rows.iter().map(|r| reorder(r, "x")).collect(),
    };
    accepted(name, kind, moved.text(), &[]);
}

fn header_case_and_spaces(name: &str, kind: Kind) {
    let mut t = kind.table();
    t.header = t
        .header
        .iter()
        .map(|h| format!("  {}  ", h.to_uppercase()))
        .collect();
    accepted(name, kind, t.text(), &[]);
}

fn position_out_of_range(name: &str, kind: Kind, c: usize, value: &str, shown: &str) {
    let mut t = kind.table();
    let r = kind.row();
    t.rows[r][c] = value.into();
    let needle = format!(
        "{}:{}:{}: `{}` = {shown} is outside",
        kind.file(),
        line(r),
        c + 1,
        t.header[c]
    );
    refused(name, kind, t.text(), &[], &[&needle]);
}

fn quaternion_norm_2(name: &str) {
    let mut t = Truth.table();
    let r = Truth.row();
    for c in 7..11 {
        let v: f64 = t.rows[r][c].parse().unwrap();
        t.rows[r][c] = format!("{:e}", 2.0 * v);
    }
    let needle = format!("truth.csv:{}:8: quaternion norm", line(r));
    refused(name, Truth, t.text(), &[], &[&needle, "is not 1"]);
}

fn imu_one_row(name: &str) {
    let mut t = Imu.table();
    t.rows.truncate(1);
    refused(
        name,
        Imu,
        t.text(),
        &[],
        &["imu.csv: 1 data row; an IMU log needs at least 2"],
    );
}

fn imu_reading_beyond_full_scale(name: &str, c: usize, value: &str, key: &str) {
    let mut t = Imu.table();
    let r = Imu.row();
    t.rows[r][c] = value.into();
    let needle = format!("imu.csv:{}:{}: `{}` = ", line(r), c + 1, t.header[c]);
    refused(name, Imu, t.text(), &[], &[&needle, "is outside", key]);
}

fn imu_gyro_100_every_row(name: &str) {
    let mut t = Imu.table();
    for row in &mut t.rows {
        row[2] = "100".into();
    }
    let needles = [
        "imu.csv:2:3: `gy` = 100 is outside",
        "sensors.full_scale.gyro_rad_s",
    ];
    refused(name, Imu, t.text(), &[], &needles);
}

fn missing_file(name: &str, kind: Kind) {
    let case = Case::new(name);
    let out = case.read_log(kind, "missing.csv", &[]);
    assert_error(&out, 1, &["missing.csv:"]);
    assert_nothing_written(&case.out());
}

fn folder_as_file(name: &str, kind: Kind) {
    let case = Case::new(name);
    fs::remove_file(case.path(kind.file())).unwrap();
    fs::create_dir(case.path(kind.file())).unwrap();
    let out = case.read_log(kind, kind.file(), &[]);
    let needle = format!("{}:", kind.file());
    assert_error(&out, 1, &[&needle]);
    assert_nothing_written(&case.out());
}

cases! {
    imu_missing_column: missing_column(Imu);
    gps_missing_column: missing_column(Gps);
    truth_missing_column: missing_column(Truth);
    imu_duplicated_column: duplicated_column(Imu);
    gps_duplicated_column: duplicated_column(Gps);
    truth_duplicated_column: duplicated_column(Truth);
    imu_not_a_number: not_a_number(Imu);
    gps_not_a_number: not_a_number(Gps);
    truth_not_a_number: not_a_number(Truth);
    imu_nan: non_finite(Imu, "NaN");
    gps_nan: non_finite(Gps, "NaN");
    truth_nan: non_finite(Truth, "NaN");
    imu_inf: non_finite(Imu, "inf");
    gps_inf: non_finite(Gps, "inf");
    truth_inf: non_finite(Truth, "inf");
    imu_minus_inf: non_finite(Imu, "-inf");
    gps_minus_inf: non_finite(Gps, "-inf");
    truth_minus_inf: non_finite(Truth, "-inf");
    imu_row_too_few_fields: ragged(Imu, false);
    gps_row_too_few_fields: ragged(Gps, false);
    truth_row_too_few_fields: ragged(Truth, false);
    imu_row_too_many_fields: ragged(Imu, true);
    gps_row_too_many_fields: ragged(Gps, true);
    truth_row_too_many_fields: ragged(Truth, true);
    imu_garbage_row: garbage_row(Imu);
    gps_garbage_row: garbage_row(Gps);
    truth_garbage_row: garbage_row(Truth);
    imu_garbage_file: garbage_file(Imu);
    gps_garbage_file: garbage_file(Gps);
    truth_garbage_file: garbage_file(Truth);
    imu_invalid_utf8: invalid_utf8(Imu);
    gps_invalid_utf8: invalid_utf8(Gps);
    truth_invalid_utf8: invalid_utf8(Truth);
    imu_empty_file: empty_file(Imu);
    gps_empty_file: empty_file(Gps);
    truth_empty_file: empty_file(Truth);
    imu_header_only: header_only(Imu);
    gps_header_only: header_only(Gps);
    truth_header_only: header_only(Truth);
    imu_time_repeats: time_not_increasing(Imu, 1);
    gps_time_repeats: time_not_increasing(Gps, 1);
    truth_time_repeats: time_not_increasing(Truth, 1);
    imu_time_goes_backwards: time_not_increasing(Imu, 2);
    gps_time_goes_backwards: time_not_increasing(Gps, 2);
    truth_time_goes_backwards: time_not_increasing(Truth, 2);
    imu_gap_above_max: gap_refused(Imu);
    gps_gap_above_max: gap_refused(Gps);
    truth_gap_above_max: gap_refused(Truth);
    imu_gap_with_max_raised: gap_allowed_when_raised(Imu);
    gps_gap_with_max_raised: gap_allowed_when_raised(Gps);
    truth_gap_with_max_raised: gap_allowed_when_raised(Truth);
    imu_nominal_half_second_gap: nominal_gap(Imu);
    gps_nominal_half_second_gap: nominal_gap(Gps);
    truth_nominal_half_second_gap: nominal_gap(Truth);
    imu_comment_lines: comments(Imu);
    gps_comment_lines: comments(Gps);
    truth_comment_lines: comments(Truth);
    imu_header_after_comments_missing_column: comments_then_header_missing_column(Imu);
    gps_header_after_comments_missing_column: comments_then_header_missing_column(Gps);
    truth_header_after_comments_missing_column: comments_then_header_missing_column(Truth);
    imu_bom: bom(Imu);
    gps_bom: bom(Gps);
    truth_bom: bom(Truth);
    imu_crlf: crlf(Imu);
    gps_crlf: crlf(Gps);
    truth_crlf: crlf(Truth);
    imu_extra_and_reordered_columns: extra_and_reordered_columns(Imu);
    gps_extra_and_reordered_columns: extra_and_reordered_columns(Gps);
    truth_extra_and_reordered_columns: extra_and_reordered_columns(Truth);
    imu_header_case_and_spaces: header_case_and_spaces(Imu);
    gps_header_case_and_spaces: header_case_and_spaces(Gps);
    truth_header_case_and_spaces: header_case_and_spaces(Truth);
    gps_latitude_91: position_out_of_range(Gps, 1, "91", "91");
    truth_latitude_91: position_out_of_range(Truth, 1, "91", "91");
    gps_longitude_540: position_out_of_range(Gps, 2, "540", "540");
    truth_longitude_540: position_out_of_range(Truth, 2, "540", "540");
    gps_longitude_minus_181: position_out_of_range(Gps, 2, "-181", "-181");
    truth_longitude_minus_181: position_out_of_range(Truth, 2, "-181", "-181");
    gps_height_minus_1e6: position_out_of_range(Gps, 3, "-1e6", "-1000000");
    truth_height_minus_1e6: position_out_of_range(Truth, 3, "-1e6", "-1000000");
    gps_height_2e6: position_out_of_range(Gps, 3, "2e6", "2000000");
    truth_height_2e6: position_out_of_range(Truth, 3, "2e6", "2000000");
    truth_quaternion_norm_2: quaternion_norm_2();
    imu_log_of_one_row: imu_one_row();
    imu_gyro_1e30_on_one_row: imu_reading_beyond_full_scale(1, "1e30", "sensors.full_scale.gyro_rad_s");
    imu_accel_1e10_on_one_row: imu_reading_beyond_full_scale(4, "1e10", "sensors.full_scale.accel_m_s2");
    imu_gyro_100_rad_s_on_every_row: imu_gyro_100_every_row();
    imu_missing_file: missing_file(Imu);
    gps_missing_file: missing_file(Gps);
    truth_missing_file: missing_file(Truth);
    imu_folder_as_file: folder_as_file(Imu);
    gps_folder_as_file: folder_as_file(Gps);
    truth_folder_as_file: folder_as_file(Truth);
}

// ---------------------------------------------------------------------------------------
// B. The config matrix
// ---------------------------------------------------------------------------------------

/// The commands that take `--config`.
#[derive(Clone, Copy, Debug)]
enum Cmd {
    Run,
    Simulate,
    Sense,
}

/// `cmd --config config.toml` holding `toml` is refused naming the file and `needles`;
/// nothing is written.
fn config_refused(name: &str, cmd: Cmd, toml: &str, needles: &[&str]) {
    let case = Case::new(name);
    case.write("config.toml", toml);
    let out = case.with_config(cmd, "config.toml");
    let mut all = vec!["config.toml: "];
    all.extend_from_slice(needles);
    assert_error(&out, 1, &all);
    assert_nothing_written(&case.out());
}

fn missing_config(name: &str) {
    let case = Case::new(name);
    let out = case.with_config(Cmd::Run, "missing.toml");
    assert_error(&out, 1, &["missing.toml: "]);
    assert_nothing_written(&case.out());
}

fn config_folder(name: &str) {
    let case = Case::new(name);
    fs::create_dir(case.path("config.toml")).unwrap();
    let out = case.with_config(Cmd::Run, "config.toml");
    assert_error(&out, 1, &["config.toml: "]);
    assert_nothing_written(&case.out());
}

fn pad_wait_on_a_log_without_one(name: &str) {
    let case = Case::new(name);
    case.write("config.toml", "[pad]\nduration_s = 5\n");
    let out = case.with_config(Cmd::Run, "config.toml");
    assert_error(&out, 1, &["imu.csv:2", "at rest", "pad.duration_s"]);
    assert_nothing_written(&case.out());
}

const NEGATIVE_NOISE: &str = "[sensors]\ngyro_noise_std = [-0.001, 0.0027, 0.0027]\n";
const NEGATIVE_BIAS_MULTIPLE: &str = "[sensors]\nbias_sigma_multiple = -1.0\n";

cases! {
    config_typo_engine: config_refused(Cmd::Run, "enigne = \"ukf\"\n",
        &["line 1", "unknown field `enigne`", "did you mean `engine`?"]);
    config_typo_gate_probability: config_refused(Cmd::Run, "[filter]\ngate_probabilty = 0.99\n",
        &["line 2", "`gate_probabilty`", "did you mean `gate_probability`?"]);
    config_misspelt_table_sensor: config_refused(Cmd::Run, "[sensor]\nimu_rate_hz = 100.0\n",
        &["line 1", "`sensor`", "did you mean `sensors`?"]);
    config_unknown_field_sensors_seed: config_refused(Cmd::Run, "[sensors]\nseed = 5\n",
        &["line 2", "unknown field `seed`"]);
    config_unknown_field_in_full_scale: config_refused(Cmd::Run, "[sensors.full_scale]\ngyro = 1.0\n",
        &["line 2", "unknown field `gyro`"]);
    config_negative_duration: config_refused(Cmd::Simulate, "duration_s = -5\n",
        &["duration_s = -5", "positive"]);
    config_nan_duration: config_refused(Cmd::Simulate, "duration_s = nan\n",
        &["duration_s = NaN", "positive"]);
    config_negative_noise_run: config_refused(Cmd::Run, NEGATIVE_NOISE, &["sensors", "noise_std"]);
    config_negative_noise_simulate: config_refused(Cmd::Simulate, NEGATIVE_NOISE, &["sensors", "noise_std"]);
    config_negative_noise_sense: config_refused(Cmd::Sense, NEGATIVE_NOISE, &["sensors", "noise_std"]);
    config_negative_bias_multiple_run: config_refused(Cmd::Run, NEGATIVE_BIAS_MULTIPLE, &["bias_sigma_multiple"]);
    config_negative_bias_multiple_simulate: config_refused(Cmd::Simulate, NEGATIVE_BIAS_MULTIPLE, &["bias_sigma_multiple"]);
    config_negative_bias_multiple_sense: config_refused(Cmd::Sense, NEGATIVE_BIAS_MULTIPLE, &["bias_sigma_multiple"]);
    config_gate_probability_1_5: config_refused(Cmd::Run, "[filter]\ngate_probability = 1.5\n",
        &["filter.gate_probability = 1.5"]);
    config_unknown_engine: config_refused(Cmd::Run, "engine = \"kalman9000\"\n",
        &["line 1", "`kalman9000`", "ekf"]);
    config_engine_of_wrong_type: config_refused(Cmd::Run, "engine = 5\n", &["line 1"]);
    config_unparsable: config_refused(Cmd::Run, "seed = 1\n[[sensors\n", &["TOML parse error", "line 2"]);
    config_negative_seed: config_refused(Cmd::Run, "seed = -1\n", &["line 1", "u64"]);
    config_array_of_wrong_length: config_refused(Cmd::Run, "[initial_sigma]\nvelocity = [1.0, 2.0]\n",
        &["line 2", "length"]);
    config_zero_imu_rate: config_refused(Cmd::Sense, "[sensors]\nimu_rate_hz = 0.0\n", &["imu_rate_hz"]);
    config_imu_rate_1e12: config_refused(Cmd::Simulate, "[sensors]\nimu_rate_hz = 1e12\n",
        &["imu_rate_hz", "100 kHz"]);
    config_gps_rate_1e12: config_refused(Cmd::Simulate, "[sensors]\ngps_rate_hz = 1e12\n",
        &["gps_rate_hz", "1 kHz"]);
    config_extra_key_beside_cubature: config_refused(Cmd::Run,
        "[sigma_points]\nkind = \"cubature\"\nalpha = 0.5\n", &["unknown field `alpha`"]);
    config_extra_key_beside_repair_error: config_refused(Cmd::Run,
        "[cholesky_repair]\nkind = \"error\"\nmax_tries = 3\n", &["unknown field `max_tries`"]);
    config_extra_key_beside_random_bias: config_refused(Cmd::Sense,
        "[sensors.bias]\nkind = \"random\"\ngyro = [0.0, 0.0, 0.0]\n", &["unknown field `gyro`"]);
    config_zero_full_scale: config_refused(Cmd::Run, "[sensors.full_scale]\ngyro_rad_s = 0.0\n",
        &["full_scale.gyro_rad_s"]);
    config_non_finite_fixed_bias: config_refused(Cmd::Sense,
        "[sensors.bias]\nkind = \"fixed\"\ngyro = [nan, 0.0, 0.0]\naccel = [0.0, 0.0, 0.0]\n", &["bias"]);
    config_pad_wait_too_long: config_refused(Cmd::Run, "[pad]\nduration_s = 7200\n", &["pad.duration_s = 7200"]);
    config_iterated_smoother_no_iteration: config_refused(Cmd::Run,
        "[iterated_smoother]\nmax_iterations = 0\n", &["iterated_smoother", "max_iterations ≥ 1"]);
    config_iterated_smoother_typo: config_refused(Cmd::Run, "[iterated_smoother]\ntolerence = 0.1\n",
        &["line 2", "`tolerence`", "did you mean `tolerance`?"]);
    config_no_particles: config_refused(Cmd::Run, "engine = \"pf\"\n[particle]\nparticles = 0\n",
        &["particle:", "at least one particle"]);
    config_particle_typo: config_refused(Cmd::Run, "[particle]\nparticle = 10\n",
        &["line 2", "`particle`", "did you mean `particles`?"]);
    config_fixed_lag_not_positive: config_refused(Cmd::Run, "fixed_lag_s = -2.0\n",
        &["fixed_lag_s = -2", "positive and finite"]);
    config_imm_scale_below_one: config_refused(Cmd::Run, "[imm]\nboost_scale = 0.5\n",
        &["imm.boost_scale = 0.5", "≥ 1"]);
    config_missing_file: missing_config();
    config_is_a_folder: config_folder();
    config_pad_wait_on_a_log_without_one: pad_wait_on_a_log_without_one();
}

/// A config file that is not UTF-8.
#[test]
fn config_raw_invalid_utf8() {
    let case = Case::new("config_raw_invalid_utf8");
    case.write("config.toml", b"seed = 1\n\xff\xfe = 2\n");
    let out = case.with_config(Cmd::Run, "config.toml");
    assert_error(&out, 1, &["config.toml: "]);
    assert_nothing_written(&case.out());
}

// ---------------------------------------------------------------------------------------
// C. Command-line flags and output folders
// ---------------------------------------------------------------------------------------

/// A usage error: exit 2 and nothing created.
fn usage_error(name: &str, args: &[&str], needles: &[&str]) {
    let case = Case::new(name);
    let before = listing(&case.dir);
    let out = case.run(args);
    assert_error(&out, 2, needles);
    assert_eq!(listing(&case.dir), before, "files created by a usage error");
}

const RUN: [&str; 7] = [
    "run", "--imu", "imu.csv", "--gps", "gps.csv", "--out", "out",
];

/// `compare` on the fixture's logs and truth, without figures.
const COMPARE: [&str; 10] = [
    "compare",
    "--no-plots",
    "--imu",
    "imu.csv",
    "--gps",
    "gps.csv",
    "--truth",
    "truth.csv",
    "--out",
    "out",
];

fn with(base: &[&'static str], extra: &[&'static str]) -> Vec<&'static str> {
    base.iter().chain(extra).copied().collect()
}

#[test]
fn simulate_duration_nan() {
    usage_error(
        "simulate_duration_nan",
        &["simulate", "--duration", "nan", "--out", "out"],
        &["--duration"],
    );
}

#[test]
fn simulate_duration_zero() {
    usage_error(
        "simulate_duration_zero",
        &["simulate", "--duration", "0", "--out", "out"],
        &["--duration"],
    );
}

#[test]
fn simulate_duration_negative() {
    usage_error(
        "simulate_duration_negative",
        &["simulate", "--duration=-5", "--out", "out"],
        &["--duration"],
    );
}

#[test]
fn simulate_duration_negative_as_separate_word() {
    usage_error(
        "simulate_duration_negative_as_separate_word",
        &["simulate", "--duration", "-5", "--out", "out"],
        &[],
    );
}

#[test]
fn run_has_no_duration_option() {
    usage_error(
        "run_has_no_duration_option",
        &with(&RUN, &["--duration", "5"]),
        &["--duration"],
    );
}

#[test]
fn run_max_imu_gap_nan() {
    usage_error(
        "run_max_imu_gap_nan",
        &with(&RUN, &["--max-imu-gap", "nan"]),
        &["--max-imu-gap"],
    );
}

#[test]
fn run_max_gps_gap_negative() {
    usage_error(
        "run_max_gps_gap_negative",
        &with(&RUN, &["--max-gps-gap=-1"]),
        &["--max-gps-gap"],
    );
}

#[test]
fn sense_max_truth_gap_zero() {
    usage_error(
        "sense_max_truth_gap_zero",
        &[
            "sense",
            "--truth",
            "truth.csv",
            "--max-truth-gap",
            "0",
            "--out",
            "out",
        ],
        &["--max-truth-gap"],
    );
}

#[test]
fn run_seed_overflow() {
    usage_error(
        "run_seed_overflow",
        &with(&RUN, &["--seed", "18446744073709551616"]),
        &["--seed"],
    );
}

#[test]
fn compare_engines_bogus() {
    usage_error(
        "compare_engines_bogus",
        &[
            "compare",
            "--engines",
            "bogus",
            "--imu",
            "imu.csv",
            "--gps",
            "gps.csv",
            "--truth",
            "truth.csv",
            "--out",
            "out",
        ],
        &["bogus"],
    );
}

#[test]
fn compare_engines_twice() {
    let case = Case::new("compare_engines_twice");
    let out = case.run(&[
        "compare",
        "--engines",
        "ekf,ekf",
        "--imu",
        "imu.csv",
        "--gps",
        "gps.csv",
        "--truth",
        "truth.csv",
        "--out",
        "out",
    ]);
    assert_error(&out, 1, &["--engines", "twice"]);
    assert_nothing_written(&case.out());
}

#[test]
fn compare_refuses_no_gps() {
    let case = Case::new("compare_refuses_no_gps");
    let out = case.run(&[
        "compare",
        "--no-gps",
        "--imu",
        "imu.csv",
        "--truth",
        "truth.csv",
        "--out",
        "out",
    ]);
    assert_error(&out, 1, &["--no-gps"]);
    assert_nothing_written(&case.out());
}

#[test]
fn simulate_duration_1e9_stops_at_impact() {
    let case = Case::new("simulate_duration_1e9_stops_at_impact");
    let out = case.run(&["simulate", "--duration", "1e9", "--out", "out"]);
    assert_ok(&out);
    assert_clean(&case.out());
    let truth = parse_output(&case.out().join("truth.csv"));
    let last = truth.t(truth.rows.len() - 1);
    assert!(
        last > 10.0 && last < 1000.0,
        "the flight ends at t = {last} s"
    );
    let imu = parse_output(&case.out().join("imu.csv"));
    assert!(imu.rows.len() < 100_000, "{} IMU rows", imu.rows.len());
}

#[test]
fn out_is_an_existing_file() {
    let case = Case::new("out_is_an_existing_file");
    case.write("out", "not a folder\n");
    let before = listing(&case.dir);
    let out = case.run(&RUN);
    assert_error(&out, 1, &["--out out", "not a folder"]);
    assert_eq!(case.read("out"), b"not a folder\n");
    assert_eq!(listing(&case.dir), before, "something was created");
}

const SENTINEL_IMU: &str = "t,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,-9.8\n0.01,0,0,0,0,0,-9.8\n";

#[test]
fn sense_does_not_replace_a_log_without_force() {
    let case = Case::new("sense_does_not_replace_a_log_without_force");
    case.write("out/imu.csv", SENTINEL_IMU);
    let out = case.run(&["sense", "--truth", "truth.csv", "--out", "out"]);
    assert_error(&out, 1, &["out/imu.csv", "--force"]);
    assert_eq!(case.read("out/imu.csv"), SENTINEL_IMU.as_bytes());
    assert_eq!(listing(&case.out()), ["imu.csv"]);
}

#[test]
fn sense_replaces_a_log_with_force() {
    let case = Case::new("sense_replaces_a_log_with_force");
    case.write("out/imu.csv", SENTINEL_IMU);
    let out = case.run(&["sense", "--truth", "truth.csv", "--out", "out", "--force"]);
    assert_ok(&out);
    assert_clean(&case.out());
    assert_eq!(parse_output(&case.out().join("imu.csv")).rows.len(), 601);
    assert_eq!(
        listing(&case.out()),
        ["gps.csv", "imu.csv", "scenario.toml"]
    );
}

#[test]
fn simulate_does_not_replace_a_log_without_force() {
    let case = Case::new("simulate_does_not_replace_a_log_without_force");
    case.write("out/truth.csv", "kept\n");
    let out = case.run(&["simulate", "--duration", "1", "--out", "out"]);
    assert_error(&out, 1, &["out/truth.csv", "--force"]);
    assert_eq!(case.read("out/truth.csv"), b"kept\n");
    assert_eq!(listing(&case.out()), ["truth.csv"]);
}

#[test]
fn sense_refuses_to_write_over_its_truth_even_with_force() {
    let case = Case::new("sense_refuses_to_write_over_its_truth_even_with_force");
    let truth = fixture().truth.clone();
    case.write("out/imu.csv", &truth);
    let out = case.run(&["sense", "--truth", "out/imu.csv", "--out", "out", "--force"]);
    assert_error(&out, 1, &["out/imu.csv", "input"]);
    assert_eq!(case.read("out/imu.csv"), truth.as_bytes());
    assert_eq!(listing(&case.out()), ["imu.csv"]);
}

#[test]
fn run_refuses_to_write_over_its_imu_input() {
    let case = Case::new("run_refuses_to_write_over_its_imu_input");
    let imu = fixture().imu.clone();
    case.write("out/estimates_ekf.csv", &imu);
    let out = case.run(&[
        "run",
        "--imu",
        "out/estimates_ekf.csv",
        "--gps",
        "gps.csv",
        "--out",
        "out",
    ]);
    assert_error(&out, 1, &["out/estimates_ekf.csv", "input"]);
    assert_eq!(case.read("out/estimates_ekf.csv"), imu.as_bytes());
    assert_eq!(listing(&case.out()), ["estimates_ekf.csv"]);
}

#[test]
fn run_out_is_the_folder_of_its_config() {
    let case = Case::new("run_out_is_the_folder_of_its_config");
    let scenario = fixture().scenario.clone();
    case.write("cfg/scenario.toml", &scenario);
    let out = case.run(&[
        "run",
        "--config",
        "cfg/scenario.toml",
        "--imu",
        "imu.csv",
        "--gps",
        "gps.csv",
        "--out",
        "cfg",
    ]);
    assert_error(&out, 1, &["cfg/scenario.toml", "input"]);
    assert_eq!(case.read("cfg/scenario.toml"), scenario.as_bytes());
    assert_eq!(listing(&case.path("cfg")), ["scenario.toml"]);
}

#[test]
fn run_no_gps_without_gps() {
    let case = Case::new("run_no_gps_without_gps");
    let out = case.run(&["run", "--no-gps", "--imu", "imu.csv", "--out", "out"]);
    assert_ok(&out);
    assert_clean(&case.out());
    assert_eq!(
        parse_output(&case.out().join("estimates_ekf.csv"))
            .rows
            .len(),
        601
    );
}

#[test]
fn run_no_gps_ignores_a_broken_gps_log() {
    let case = Case::new("run_no_gps_ignores_a_broken_gps_log");
    case.write("gps.csv", b"\xff\xfe garbage\n");
    let out = case.run(&[
        "run", "--no-gps", "--imu", "imu.csv", "--gps", "gps.csv", "--out", "out",
    ]);
    assert_ok(&out);
    assert_clean(&case.out());
}

#[test]
fn run_no_gps_removes_stale_innovations() {
    let case = Case::new("run_no_gps_removes_stale_innovations");
    assert_ok(&case.run(&RUN));
    assert!(case.out().join("innovations_ekf.csv").is_file());
    let out = case.run(&["run", "--no-gps", "--imu", "imu.csv", "--out", "out"]);
    assert_ok(&out);
    assert_clean(&case.out());
    assert!(
        !case.out().join("innovations_ekf.csv").exists(),
        "stale innovations_ekf.csv left: {:?}",
        listing(&case.out())
    );
    assert!(case.out().join("estimates_ekf.csv").is_file());
}

#[test]
fn run_smooth_over_the_memory_limit() {
    let case = Case::new("run_smooth_over_the_memory_limit");
    let out = case.run(&with(&RUN, &["--smooth", "--smooth-memory-gib", "1e-6"]));
    // 662 steps (601 IMU samples + 61 fixes) of ≈ 12 kB each: ≈ 0.0 GiB, above 1e-6.
    assert_error(
        &out,
        1,
        &[
            "smoothing 662 steps",
            "kB a step",
            "--smooth-memory-gib 0.000001",
        ],
    );
    assert_nothing_written(&case.out());
}

#[test]
fn run_smooth_with_the_particle_filter() {
    let case = Case::new("run_smooth_with_the_particle_filter");
    let out = case.run(&with(&RUN, &["--engine", "pf", "--smooth"]));
    assert_error(&out, 1, &["--smooth", "the pf engine has no smoother"]);
    assert_nothing_written(&case.out());
}

/// A scenario's comparison rows (the iterated smoother, the fixed lag) are said to be
/// compare's, not silently left out of `fusekit run`.
#[test]
fn run_says_it_does_not_run_the_comparison_rows() {
    let case = Case::new("run_says_it_does_not_run_the_comparison_rows");
    case.write(
        "rows.toml",
        "fixed_lag_s = 2.0\n[iterated_smoother]\nmax_iterations = 5\n[imm]\nboost_scale = 10.0\n",
    );
    let out = case.run(&with(&RUN, &["--config", "rows.toml"]));
    assert_ok(&out);
    for key in ["[iterated_smoother]", "fixed_lag_s", "[imm]"] {
        assert!(
            out.stdout.contains(&format!(
                "note: the scenario's {key} adds a row to `fusekit compare`"
            )),
            "{}",
            out.context()
        );
    }
}

/// The `accepted` column of `innovations_<engine>.csv` in `dir`.
fn accepted_fixes(dir: &Path) -> Vec<bool> {
    let t = parse_output(&dir.join("innovations_ekf.csv"));
    let k = t.header.iter().position(|h| h == "accepted").unwrap();
    t.rows.iter().map(|r| r[k] == "1").collect()
}

/// One fix 500 m north of the track: the default gate (0.9999, written into
/// `scenario.toml`) rejects it and only it; `--no-gate` and `gate_probability = 1` fuse it;
/// a config's own probability is kept.
#[test]
fn the_gate_is_on_by_default_and_written() {
    let case = Case::new("the_gate_is_on_by_default_and_written");
    let mut t = Gps.table();
    let bad = 30;
    // 500 m of latitude: 500 / 6.37e6 rad, NIS ≈ (500 m / σ of a few m)² ≫ χ²₃(0.9999) = 21.1.
    let lat: f64 = t.rows[bad][1].parse().unwrap();
    t.rows[bad][1] = format!("{}", lat + (500.0 / 6.371e6f64).to_degrees());
    case.write("gps.csv", t.text());
    case.write("loose.toml", "[filter]\ngate_probability = 0.99\n");
    case.write("off.toml", "[filter]\ngate_probability = 1.0\n");
    let runs: [(&str, &[&str], &str, bool); 4] = [
        ("default", &[], "0.9999", false),
        ("no_gate", &["--no-gate"], "1.0", true),
        ("one", &["--config", "off.toml"], "1.0", true),
        ("loose", &["--config", "loose.toml"], "0.99", false),
    ];
    for (out, extra, written, fused) in runs {
        let mut args = vec!["run", "--imu", "imu.csv", "--gps", "gps.csv", "--out", out];
        args.extend(extra);
        let run = case.run(&args);
        assert_ok(&run);
        let toml = fs::read_to_string(case.path(out).join("scenario.toml")).unwrap();
        assert!(
            toml.lines()
                .any(|l| l == format!("gate_probability = {written}")),
            "{out}: scenario.toml\n{toml}"
        );
        let accepted = accepted_fixes(&case.path(out));
        assert_eq!(accepted.len(), 61, "{out}");
        assert_eq!(accepted[bad], fused, "{out}: the 500 m fix");
        if out != "loose" {
            let others = accepted.iter().enumerate().filter(|&(k, &a)| k != bad && a);
            assert_eq!(others.count(), 60, "{out}: every other fix fused");
        }
    }
}

/// A full scale of 60 m/s² clips the burn's peak of ≈ 119 m/s²: `simulate` says how many
/// samples it clipped, and `run` and `compare` reading that log with the same config warn
/// of the samples at the full scale — and go on.
#[test]
fn saturated_imu_is_reported_by_every_command() {
    let case = Case::new("saturated_imu_is_reported_by_every_command");
    case.write("fs.toml", "[sensors.full_scale]\naccel_m_s2 = 60.0\n");
    let made = case.run(&[
        "simulate",
        "--config",
        "fs.toml",
        "--duration",
        "6",
        "--out",
        "sim",
    ]);
    assert_ok(&made);
    let clipped = saturated_count(&made.stderr, "IMU samples saturated");
    // The samples whose ideal specific force exceeds 60 m/s², give or take the samples at
    // the two crossings that the bias (≤ 0.22 m/s²) and the noise move across the threshold.
    let truth = Table::parse(&fs::read_to_string(case.path("sim").join("truth.csv")).unwrap());
    let f = truth.header.iter().position(|h| h == "fx").unwrap();
    let above = truth
        .rows
        .iter()
        .filter(|r| {
            r[f..f + 3]
                .iter()
                .any(|v| v.parse::<f64>().unwrap().abs() > 60.0)
        })
        .count();
    assert!(
        above > 0 && clipped.abs_diff(above) <= 4,
        "{clipped} clipped, {above} truth samples above\n{}",
        made.context()
    );
    let imu = Table::parse(&fs::read_to_string(case.path("sim").join("imu.csv")).unwrap());
    let at_scale = imu
        .rows
        .iter()
        .filter(|r| {
            r[4..7]
                .iter()
                .any(|v| v.parse::<f64>().unwrap().abs() == 60.0)
        })
        .count();
    assert_eq!(at_scale, clipped, "rows of imu.csv at ±60 m/s²");
    let logs = [
        "--imu",
        "sim/imu.csv",
        "--gps",
        "sim/gps.csv",
        "--config",
        "fs.toml",
    ];
    for (cmd, extra) in [
        ("run", &["--out", "r"][..]),
        (
            "compare",
            &["--truth", "sim/truth.csv", "--no-plots", "--out", "c"][..],
        ),
    ] {
        let mut args = vec![cmd];
        args.extend(logs);
        args.extend(extra);
        let out = case.run(&args);
        assert_ok(&out);
        let warned = saturated_count(&out.stderr, "IMU samples at the full scale (saturated)");
        assert_eq!(warned, clipped, "{cmd}\n{}", out.context());
    }
}

/// The count `N` of a warning "… N of M <what> …" in `stderr`.
fn saturated_count(stderr: &str, what: &str) -> usize {
    let line = stderr
        .lines()
        .find(|l| l.contains("warning") && l.contains(what))
        .unwrap_or_else(|| panic!("no warning of {what} in\n{stderr}"));
    let before = &line[..line.find(" of ").unwrap()];
    before.rsplit(' ').next().unwrap().parse().unwrap()
}

#[test]
fn run_initial_truth_without_the_first_imu_time() {
    let case = Case::new("run_initial_truth_without_the_first_imu_time");
    let mut t = Truth.table();
    t.shift(0, 100.0);
    case.write("late.csv", t.text());
    let out = case.run(&with(&RUN, &["--initial", "late.csv"]));
    assert_error(&out, 1, &["late.csv: ", "first IMU time"]);
    assert_nothing_written(&case.out());
}

/// `run --config file` with the fixture's logs succeeds.
fn assert_config_accepted(case: &Case, config: &str) {
    let out = case.run(&[
        "run", "--config", config, "--imu", "imu.csv", "--gps", "gps.csv", "--out", "again",
    ]);
    assert_ok(&out);
    assert_clean(&case.path("again"));
}

#[test]
fn scenario_of_simulate_is_accepted() {
    let case = Case::new("scenario_of_simulate_is_accepted");
    case.write("given.toml", &fixture().scenario);
    assert_config_accepted(&case, "given.toml");
}

#[test]
fn scenario_of_sense_is_accepted() {
    let case = Case::new("scenario_of_sense_is_accepted");
    assert_ok(&case.run(&["sense", "--truth", "truth.csv", "--out", "out"]));
    assert_config_accepted(&case, "out/scenario.toml");
}

#[test]
fn scenario_of_run_is_accepted() {
    let case = Case::new("scenario_of_run_is_accepted");
    assert_ok(&case.run(&with(&RUN, &["--engine", "ukf", "--seed", "7"])));
    assert_config_accepted(&case, "out/scenario.toml");
}

#[test]
fn scenario_of_compare_is_accepted() {
    let case = Case::new("scenario_of_compare_is_accepted");
    let out = case.run(&[
        "compare",
        "--no-plots",
        "--engines",
        "ekf,ukf",
        "--imu",
        "imu.csv",
        "--gps",
        "gps.csv",
        "--truth",
        "truth.csv",
        "--out",
        "out",
    ]);
    assert_ok(&out);
    assert_clean(&case.out());
    assert!(case.out().join("scenario.toml").is_file());
    assert_config_accepted(&case, "out/scenario.toml");
}

#[test]
fn scenario_with_a_pad_wait_round_trips() {
    let case = Case::new("scenario_with_a_pad_wait_round_trips");
    case.write(
        "pad.toml",
        "engine = \"eskf\"\n[filter]\ngate_probability = 0.999\n[pad]\nduration_s = 2.0\n",
    );
    let out = case.run(&[
        "simulate",
        "--duration",
        "3",
        "--config",
        "pad.toml",
        "--out",
        "logs",
    ]);
    assert_ok(&out);
    let out = case.run(&[
        "run",
        "--config",
        "logs/scenario.toml",
        "--imu",
        "logs/imu.csv",
        "--gps",
        "logs/gps.csv",
        "--out",
        "out",
    ]);
    assert_ok(&out);
    assert_clean(&case.out());
    assert!(out.stdout.contains("pad alignment"), "{}", out.context());
    assert!(case.out().join("estimates_eskf.csv").is_file());
}

// ---------------------------------------------------------------------------------------
// D. GPS coverage of the IMU log
// ---------------------------------------------------------------------------------------

fn coverage_refused(name: &str, edit: fn(&mut Table) -> usize, extra: &[&str], words: &str) {
    let mut t = Gps.table();
    let index = edit(&mut t);
    let needle = format!("gps.csv:{}: ", line(index));
    refused(name, Gps, t.text(), extra, &[&needle, words]);
}

fn shifted_back_20_s(t: &mut Table) -> usize {
    t.shift(0, -20.0);
    0
}

fn shifted_on_1_s(t: &mut Table) -> usize {
    t.shift(0, 1.0);
    let last_imu = Imu.table().times().last().copied().unwrap();
    t.times().iter().position(|&x| x > last_imu).unwrap()
}

fn first_2_s_only(t: &mut Table) -> usize {
    t.retain(|x| x <= 2.0);
    t.rows.len() - 1
}

fn starts_3_s_late(t: &mut Table) -> usize {
    t.retain(|x| x >= 3.0);
    0
}

cases! {
    gps_shifted_back_20_s: coverage_refused(shifted_back_20_s, &[], "outside the IMU log's span");
    gps_runs_past_the_imu_log: coverage_refused(shifted_on_1_s, &[], "outside the IMU log's span");
    gps_covers_only_the_first_2_s: coverage_refused(first_2_s_only, &["--max-gps-gap", "1"], "without GPS");
    gps_starts_3_s_late: coverage_refused(starts_3_s_late, &["--max-gps-gap", "1"], "without GPS");
}

// ---------------------------------------------------------------------------------------
// E. A filter that fails mid-run
// ---------------------------------------------------------------------------------------

fn filter_fails_mid_run(name: &str, engine: &str) {
    let case = Case::new(name);
    case.write("config.toml", "[sensors.full_scale]\ngyro_rad_s = 1e31\n");
    let mut t = Imu.table();
    let r = Imu.row();
    t.rows[r][1] = "1e30".into();
    let bad_t = t.t(r);
    case.write("imu.csv", t.text());
    let out = case.run(&[
        "run",
        "--engine",
        engine,
        "--config",
        "config.toml",
        "--imu",
        "imu.csv",
        "--gps",
        "gps.csv",
        "--out",
        "out",
    ]);
    assert_error(&out, 1, &["t = ", "imu.csv:"]);
    let bad_line = line(r).to_string();
    assert!(
        contains_needle(&out.stderr, &format!("imu.csv:{bad_line}"))
            || contains_needle(&out.stderr, &format!("line {bad_line}")),
        "the bad row's line {bad_line} is not named\n{}",
        out.context()
    );
    assert_clean(&case.out());
    let partial = case.out().join(format!("estimates_{engine}_partial.csv"));
    assert!(partial.is_file(), "no partial estimates\n{}", out.context());
    let p = parse_output(&partial);
    assert!(p.rows.len() > 10, "{} partial rows", p.rows.len());
    let last = p.t(p.rows.len() - 1);
    assert!(
        last < bad_t,
        "partial estimates reach t = {last} s, bad row at {bad_t} s"
    );
    let complete = case.out().join(format!("estimates_{engine}.csv"));
    assert!(
        !complete.exists(),
        "{} written after a failed run",
        complete.display()
    );
}

cases! {
    filter_fails_mid_run_ekf: filter_fails_mid_run("ekf");
    filter_fails_mid_run_eskf: filter_fails_mid_run("eskf");
    filter_fails_mid_run_ukf: filter_fails_mid_run("ukf");
}

/// `compare` over the same bad row names the same place, and writes nothing: a comparison
/// with an engine missing is no comparison.
#[test]
fn compare_filter_fails_mid_run() {
    let case = Case::new("compare_filter_fails_mid_run");
    case.write("config.toml", "[sensors.full_scale]\ngyro_rad_s = 1e31\n");
    let mut t = Imu.table();
    t.rows[Imu.row()][1] = "1e30".into();
    case.write("imu.csv", t.text());
    let out = case.run(&[
        "compare",
        "--no-plots",
        "--config",
        "config.toml",
        "--imu",
        "imu.csv",
        "--gps",
        "gps.csv",
        "--truth",
        "truth.csv",
        "--out",
        "out",
    ]);
    let bad_line = line(Imu.row()).to_string();
    assert_error(&out, 1, &["t = ", "imu.csv:", &bad_line]);
    assert_nothing_written(&case.out());
}

/// `compare` flies the truth's span: with a truth (and GPS) of the first 3 s, the IMU
/// samples after it are counted as not used.
#[test]
fn compare_counts_the_imu_samples_it_did_not_use() {
    let case = Case::new("compare_counts_the_imu_samples_it_did_not_use");
    for (kind, rows) in [(Truth, 301), (Gps, 31)] {
        let mut t = kind.table();
        t.retain(|x| x <= 3.0 + 1e-9);
        assert_eq!(t.rows.len(), rows);
        case.write(kind.file(), t.text());
    }
    let out = case.run(&COMPARE);
    assert_ok(&out);
    // 601 samples at 0, 0.01, …, 6 s: 300 after t = 3 s, 300 steps between the 301 used.
    assert!(
        out.stdout
            .contains("300 IMU steps (300 IMU samples of the log outside"),
        "{}",
        out.context()
    );
    let estimates = parse_output(&case.out().join("estimates_ekf_gps.csv"));
    assert_eq!(estimates.rows.len(), 301);
}

/// `run --initial` reads its truth with `--max-truth-gap`: a 2 s gap is refused by default
/// and accepted when the option allows it.
#[test]
fn run_initial_truth_gap() {
    let case = Case::new("run_initial_truth_gap");
    let (t, at, _, _) = with_gap(Truth);
    case.write("gappy.csv", t.text());
    let refused = case.run(&with(&RUN, &["--initial", "gappy.csv"]));
    let needle = format!("gappy.csv:{at}:1: gap of");
    assert_error(&refused, 1, &[&needle, "exceeds the maximum"]);
    assert_nothing_written(&case.out());
    let raised = case.run(&with(
        &RUN,
        &["--initial", "gappy.csv", "--max-truth-gap", "3"],
    ));
    assert_ok(&raised);
}

/// An `--out` that is a file is refused before the logs are read: the error is the
/// folder's, though the IMU log is malformed too.
#[test]
fn out_is_refused_before_the_logs_are_read() {
    let case = Case::new("out_is_refused_before_the_logs_are_read");
    case.write("out", "not a folder\n");
    case.write("imu.csv", "garbage\n");
    for args in [
        RUN.to_vec(),
        vec!["sense", "--truth", "imu.csv", "--out", "out"],
        vec![
            "compare",
            "--imu",
            "imu.csv",
            "--gps",
            "gps.csv",
            "--truth",
            "truth.csv",
            "--out",
            "out",
        ],
    ] {
        let out = case.run(&args);
        assert_error(&out, 1, &["--out out", "not a folder"]);
        assert!(!out.stderr.contains("imu.csv"), "{}", out.context());
    }
}

// ---------------------------------------------------------------------------------------
// F. A closed stdout
// ---------------------------------------------------------------------------------------

fn broken_pipe(name: &str, args: &[&str], outputs: &[&str]) {
    let case = Case::new(name);
    let mut child = spawn(args, &case.dir, true);
    drop(child.stdout.take());
    let output = child.wait_with_output().unwrap();
    let out = Outcome::new(args, output);
    assert_ok(&out);
    assert_clean(&case.out());
    for file in outputs {
        let path = case.out().join(file);
        assert!(path.is_file(), "{file} not written\n{}", out.context());
        // Complete: one estimate per IMU sample, one innovation per GPS fix.
        let rows = if file.starts_with("estimates") {
            601
        } else {
            61
        };
        if file.ends_with(".csv") {
            assert_eq!(parse_output(&path).rows.len(), rows, "{file}");
        }
    }
}

#[test]
fn broken_pipe_run() {
    broken_pipe(
        "broken_pipe_run",
        &RUN,
        &["estimates_ekf.csv", "innovations_ekf.csv", "scenario.toml"],
    );
}

#[test]
fn broken_pipe_compare() {
    broken_pipe(
        "broken_pipe_compare",
        &[
            "compare",
            "--no-plots",
            "--imu",
            "imu.csv",
            "--gps",
            "gps.csv",
            "--truth",
            "truth.csv",
            "--out",
            "out",
        ],
        &[
            "table.md",
            "estimates_ekf_gps.csv",
            "estimates_ins_only.csv",
            "innovations_ukf_gps.csv",
            "scenario.toml",
        ],
    );
}

// ---------------------------------------------------------------------------------------
// G. Precision: a 2 kHz IMU at epoch-second times
// ---------------------------------------------------------------------------------------

#[test]
fn epoch_second_times_at_2_khz() {
    let case = Case::new("epoch_second_times_at_2_khz");
    let epoch = 1.7e9;
    let mut t = Truth.table();
    t.shift(0, epoch);
    case.write("epoch_truth.csv", t.text());
    case.write("rate.toml", "[sensors]\nimu_rate_hz = 2000.0\n");
    let out = case.run(&[
        "sense",
        "--truth",
        "epoch_truth.csv",
        "--config",
        "rate.toml",
        "--out",
        "logs",
    ]);
    assert_ok(&out);
    assert_clean(&case.path("logs"));
    let imu = parse_output(&case.path("logs").join("imu.csv"));
    assert!(
        imu.rows.len() >= 11_990,
        "{} IMU rows at 2 kHz over 6 s",
        imu.rows.len()
    );
    let mut previous = f64::NEG_INFINITY;
    for (k, row) in imu.rows.iter().enumerate() {
        let v: f64 = row[0].parse().unwrap();
        assert!(v > previous, "imu.csv:{}: t = {v} after {previous}", k + 2);
        assert_eq!(
            format!("{v:e}"),
            row[0],
            "imu.csv:{}: t does not round-trip",
            k + 2
        );
        let nominal = epoch + k as f64 / 2000.0;
        assert!(
            (v - nominal).abs() < 1e-6,
            "imu.csv:{}: t = {v}, nominal {nominal}",
            k + 2
        );
        previous = v;
    }
    let out = case.run(&[
        "run",
        "--no-gps",
        "--imu",
        "logs/imu.csv",
        "--config",
        "logs/scenario.toml",
        "--out",
        "out",
    ]);
    assert_ok(&out);
    assert_clean(&case.out());
    let est = parse_output(&case.out().join("estimates_ekf.csv"));
    assert_eq!(est.rows.len(), imu.rows.len());
    assert!(
        est.times().windows(2).all(|w| w[1] > w[0]),
        "estimate times do not increase"
    );
}

// ---------------------------------------------------------------------------------------
// H. The summary line
// ---------------------------------------------------------------------------------------

#[test]
fn summary_gives_position_sigma_in_metres() {
    let case = Case::new("summary_gives_position_sigma_in_metres");
    let out = case.run(&RUN);
    assert_ok(&out);
    let summary = out
        .stdout
        .lines()
        .find(|l| l.contains("N/E/D"))
        .unwrap_or_else(|| panic!("no N/E/D summary\n{}", out.context()));
    let rest = summary.split("position N/E/D").nth(1).unwrap_or_else(|| {
        panic!(
            "the summary does not give the position σ\n{}",
            out.context()
        )
    });
    let (numbers, _) = rest
        .split_once(" m")
        .unwrap_or_else(|| panic!("no unit m after the position σ: {summary}"));
    let sigma: Vec<f64> = numbers
        .split('/')
        .map(|s| s.trim().parse().unwrap_or(f64::NAN))
        .collect();
    assert_eq!(sigma.len(), 3, "{summary}");
    for s in sigma {
        // Metres after 6 s of GPS at 20 m vertical σ and ~10 m horizontal: neither radians
        // (1e-6) nor kilometres.
        assert!(s > 0.01 && s < 100.0, "σ = {s} is not in metres: {summary}");
    }
}

// ---------------------------------------------------------------------------------------
// Faults: runs killed at random moments
// ---------------------------------------------------------------------------------------

/// The files of a folder (hidden staging folders aside) and their bytes.
fn contents(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    listing(dir)
        .into_iter()
        .filter(|n| !n.starts_with('.'))
        .map(|name| {
            let bytes = fs::read(dir.join(&name)).unwrap();
            (name, bytes)
        })
        .collect()
}

/// Runs are killed at random moments of their work, in empty folders and in folders that
/// hold a different complete run's outputs (another initial σ: other numbers, the same
/// names): every file under a final name is then, byte for byte, the old run's or the
/// new run's complete file — never a truncated or half-written one.
#[test]
fn killed_runs_never_leave_a_truncated_file() {
    let case = Case::new("killed_runs_never_leave_a_truncated_file");
    assert_ok(&case.run(&["simulate", "--out", "long"]));
    let args = |out: &'static str| -> [&'static str; 10] {
        [
            "run",
            "--engine",
            "ukf",
            "--smooth",
            "--imu",
            "long/imu.csv",
            "--gps",
            "long/gps.csv",
            "--out",
            out,
        ]
    };
    let started = Instant::now();
    let full = case.run(&args("full"));
    let full_time = started.elapsed();
    assert_ok(&full);
    assert_clean(&case.path("full"));
    let new = contents(&case.path("full"));
    assert!(
        new.contains_key("estimates_ukf_smoothed.csv"),
        "{:?}",
        new.keys()
    );
    case.write(
        "other.toml",
        "[initial_sigma]\nvelocity = [1.0, 1.0, 1.0]\n",
    );
    let mut other = args("old").to_vec();
    other.extend(["--config", "other.toml"]);
    assert_ok(&case.run(&other));
    let old = contents(&case.path("old"));
    assert_eq!(
        old.keys().collect::<Vec<_>>(),
        new.keys().collect::<Vec<_>>()
    );
    assert!(
        old.iter().all(|(name, bytes)| new[name] != *bytes),
        "the old run must differ in every file"
    );

    const FOLDERS: [&str; 8] = ["k0", "k1", "k2", "k3", "k4", "k5", "k6", "k7"];
    let mut lcg = Lcg(0x5eed_f00d);
    let mut interrupted = 0;
    for (i, &folder) in FOLDERS.iter().enumerate() {
        let dir = case.path(folder);
        fs::create_dir_all(&dir).unwrap();
        // Every other run replaces the different run's complete outputs.
        let prefilled = i % 2 == 1;
        if prefilled {
            for (name, bytes) in &old {
                fs::write(dir.join(name), bytes).unwrap();
            }
        }
        let delay = full_time.mul_f64(0.05 + lcg.unit());
        let mut child = spawn(&args(folder), &case.dir, false);
        std::thread::sleep(delay);
        let _ = child.kill();
        let status = child.wait().unwrap();
        if !status.success() {
            interrupted += 1;
        }
        for (name, got) in contents(&dir) {
            let is_new = new.get(&name) == Some(&got);
            let is_old = prefilled && old.get(&name) == Some(&got);
            assert!(
                is_new || is_old,
                "{folder}/{name} after a kill at {delay:?} ({status:?}) is neither run's complete file"
            );
        }
    }
    assert!(
        interrupted >= 2,
        "only {interrupted} of 8 kills interrupted a run"
    );
}

/// `compare` takes the rd08 example's comparison options (one type, `CompareOptions`):
/// each reaches the `scenario.toml` it writes, and a value outside its domain is refused
/// naming the key before anything is written.
#[test]
fn compare_takes_the_example_options() {
    let case = Case::new("compare_takes_the_example_options");
    let args = with(
        &COMPARE,
        &[
            "--engines",
            "ukf",
            "--q",
            "literal",
            "--init",
            "truth",
            "--sigma-points",
            "cubature",
            "--iterated",
            "--fixed-lag",
            "0.5",
        ],
    );
    // A fixed-lag run of an earlier comparison, with another lag: removed, not left to
    // look current.
    std::fs::create_dir_all(case.path("out")).unwrap();
    std::fs::write(case.path("out/estimates_ukf_gps_fl_3_s.csv"), "stale").unwrap();
    let out = case.run(&args);
    assert_ok(&out);
    let printed = &out.stdout;
    assert!(
        printed.contains("GPS + IEKS: ") && printed.contains("Gauss–Newton steps"),
        "{printed}"
    );
    assert!(printed.contains("UKF + GPS + FL 0.5 s"), "{printed}");
    assert!(case.path("out/estimates_ukf_gps_fl_0.5_s.csv").is_file());
    assert!(!case.path("out/estimates_ukf_gps_fl_3_s.csv").exists());
    let written: toml::Table = String::from_utf8(case.read("out/scenario.toml"))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(written["engine"].as_str(), Some("ukf"));
    assert!(written.contains_key("iterated_smoother"), "{written}");
    assert_eq!(written["fixed_lag_s"].as_float(), Some(0.5));
    assert_eq!(written["q_variant"].as_str(), Some("literal"));
    assert_eq!(written["initial_error"].as_str(), Some("truth"));
    assert_eq!(
        written["sigma_points"]["kind"].as_str(),
        Some("cubature"),
        "{written}"
    );
    assert!(listing(&case.out()).contains(&"estimates_ukf_gps.csv".to_string()));
    assert!(listing(&case.out()).contains(&"estimates_gps_ieks.csv".to_string()));

    let case = Case::new("compare_refuses_an_option_out_of_domain");
    let out = case.run(&with(&COMPARE, &["--pad-attitude-sigma=-1"]));
    assert_error(
        &out,
        1,
        &["after the command-line options", "attitude_sigma_deg"],
    );
    assert_nothing_written(&case.out());
}

/// `simulate --biases random` draws the biases from the seed and writes the model it used.
#[test]
fn simulate_biases_option_reaches_the_scenario() {
    let case = Case::new("simulate_biases_option_reaches_the_scenario");
    let out = case.run(&[
        "simulate",
        "--duration",
        "1",
        "--biases",
        "random",
        "--out",
        "out",
    ]);
    assert_ok(&out);
    let written: toml::Table = String::from_utf8(case.read("out/scenario.toml"))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(
        written["sensors"]["bias"]["kind"].as_str(),
        Some("random"),
        "{written}"
    );
}
