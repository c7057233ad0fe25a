//! Every shell command in README.md and docs/*.md works as written.
//!
//! The commands are read from the documents themselves, so a new or edited one is tested
//! without touching this file, and one of a form this test does not know fails it:
//! - in ```` ```sh ```` blocks every line (with its `\` continuations; `#` starts a
//!   comment), in other fenced blocks the lines that start with `$ `, and outside them
//!   every inline code span that starts with `cargo `;
//! - `cargo run [--release] --example NAME [-- ARGS]` must name an example of the root
//!   package (the one `cargo run` picks in this workspace) and runs its binary with ARGS
//!   — shortened where the real one is long (a 6 s flight, 2 Monte Carlo runs or seeds,
//!   no plots);
//! - `cargo run [--release] -p fusekit-models --bin fusekit -- ARGS` runs the binary;
//! - `cargo bench --bench NAME` must name a declared benchmark (benchmarks are not run in
//!   tests: their figures belong to BENCHMARKS.md);
//! - `cargo test --workspace` is the command running this test.
//!
//! Each document's commands run in order in a fresh folder of their own, as a user would
//! run them from the repository's root, and each must exit with status 0.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository's root.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// The documents whose commands are tested.
fn documents() -> Vec<PathBuf> {
    let mut docs = vec![root().join("README.md")];
    let mut more: Vec<PathBuf> = fs::read_dir(root().join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    more.sort();
    docs.extend(more);
    docs
}

/// A command and where it was found (`file:line`).
#[derive(Debug)]
struct Documented {
    at: String,
    words: Vec<String>,
}

/// The text before an unquoted ` #` comment.
fn strip_comment(line: &str) -> &str {
    match line.find(" #") {
        Some(k) => &line[..k],
        None if line.trim_start().starts_with('#') => "",
        None => line,
    }
}

/// The commands of one document, in order.
fn commands(path: &Path) -> Vec<Documented> {
    let text = fs::read_to_string(path).unwrap();
    let name = path.strip_prefix(root()).unwrap().display().to_string();
    commands_in(&text, &name)
}

/// The commands of a document's `text`, located as `name:line`.
fn commands_in(text: &str, name: &str) -> Vec<Documented> {
    let mut found = Vec::new();
    let mut fence: Option<String> = None;
    let mut pending: Option<(usize, String)> = None;
    for (k, line) in text.lines().enumerate() {
        let number = k + 1;
        let trimmed = line.trim_start();
        if let Some(tag) = trimmed.strip_prefix("```") {
            fence = match fence {
                None => Some(tag.trim().to_string()),
                Some(_) => None,
            };
            continue;
        }
        let shell = matches!(fence.as_deref(), Some("sh" | "bash" | "shell"));
        let command = match &fence {
            Some(_) if shell => Some(strip_comment(line).trim().to_string()),
            Some(_) => trimmed.strip_prefix("$ ").map(|c| c.trim().to_string()),
            None => {
                for span in line.split('`').skip(1).step_by(2) {
                    if span.starts_with("cargo ") {
                        found.push(Documented {
                            at: format!("{name}:{number}"),
                            words: span.split_whitespace().map(str::to_string).collect(),
                        });
                    }
                }
                None
            }
        };
        let Some(command) = command else { continue };
        let (start, mut joined) = pending.take().unwrap_or((number, String::new()));
        match command.strip_suffix('\\') {
            Some(head) => {
                joined.push_str(head);
                joined.push(' ');
                pending = Some((start, joined));
            }
            None => {
                joined.push_str(&command);
                if !joined.trim().is_empty() {
                    found.push(Documented {
                        at: format!("{name}:{start}"),
                        words: joined.split_whitespace().map(str::to_string).collect(),
                    });
                }
            }
        }
    }
    found
}

/// What a documented command runs here: a program and its arguments.
enum Plan {
    Run(PathBuf, Vec<String>),
    Skip,
}

/// The examples and benchmarks declared in the root package.
fn declared(kind: &str) -> Vec<String> {
    let dir = match kind {
        "example" => "examples",
        _ => "benches",
    };
    fs::read_dir(root().join(dir))
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            let stem = p.file_stem()?.to_str()?.to_string();
            p.extension().is_some_and(|x| x == "rs").then_some(stem)
        })
        .collect()
}

/// `args` shortened where the documented command is long: same options, less work.
fn shortened(program: &str, mut args: Vec<String>) -> Vec<String> {
    let has = |args: &[String], flag: &str| args.iter().any(|a| a == flag);
    if let Some(k) = args.iter().position(|a| a == "--runs") {
        args[k + 1] = "2".into();
    }
    match program {
        "rd08" if !has(&args, "--help") => {
            if !has(&args, "--duration") {
                args.extend(["--duration".into(), "6".into()]);
            }
            args.push("--no-plots".into());
        }
        "simulate" | "iterated_smoother" | "imm" if !has(&args, "--duration") => {
            args.extend(["--duration".into(), "6".into()]);
        }
        "compare" => args.push("--no-plots".into()),
        _ => {}
    }
    args
}

fn plan(doc: &Documented) -> Plan {
    let w: Vec<&str> = doc.words.iter().map(String::as_str).collect();
    let at = &doc.at;
    let after_dashes = |w: &[&str]| -> Vec<String> {
        match w.iter().position(|x| *x == "--") {
            Some(k) => w[k + 1..].iter().map(|s| s.to_string()).collect(),
            None => Vec::new(),
        }
    };
    let cargo_part = |w: &[&str]| -> Vec<String> {
        let end = w.iter().position(|x| *x == "--").unwrap_or(w.len());
        w[..end]
            .iter()
            .filter(|x| **x != "--release")
            .map(|s| s.to_string())
            .collect()
    };
    match w.as_slice() {
        ["cargo", "test", "--workspace"] => Plan::Skip,
        ["cargo", "bench", "--bench", name] => {
            assert!(
                declared("bench").iter().any(|b| b == name),
                "{at}: no benchmark `{name}` in benches/"
            );
            let manifest = fs::read_to_string(root().join("Cargo.toml")).unwrap();
            assert!(
                manifest.contains(&format!("[[bench]]\nname = \"{name}\"")),
                "{at}: benchmark `{name}` is not declared in Cargo.toml"
            );
            Plan::Skip
        }
        ["cargo", "run", ..] => {
            let cargo = cargo_part(&w);
            let args = after_dashes(&w);
            let bin = Path::new(env!("CARGO_BIN_EXE_fusekit"));
            match cargo.iter().map(String::as_str).collect::<Vec<_>>().as_slice() {
                ["cargo", "run", "--example", name] => {
                    assert!(
                        declared("example").iter().any(|e| e == name),
                        "{at}: no example `{name}` in the root package's examples/"
                    );
                    let exe = bin.parent().unwrap().join("examples").join(name);
                    assert!(
                        exe.is_file(),
                        "{at}: {} is not built (`cargo test --workspace` builds the examples)",
                        exe.display()
                    );
                    Plan::Run(exe, shortened(name, args))
                }
                ["cargo", "run", "-p", "fusekit-models", "--bin", "fusekit"] => {
                    let sub = args.first().cloned().unwrap_or_default();
                    Plan::Run(bin.to_path_buf(), shortened(&sub, args))
                }
                other => panic!(
                    "{at}: `{}` does not run as written in this workspace (or this test does not know its form)",
                    other.join(" ")
                ),
            }
        }
        _ => panic!(
            "{at}: `{}`: a command form this test does not know",
            doc.words.join(" ")
        ),
    }
}

#[test]
fn every_documented_command_runs_as_written() {
    let top = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("doc_commands")
        .join(std::process::id().to_string());
    // Each document's commands run in order in a folder of its own (a later one may read
    // what an earlier one wrote); the documents run side by side.
    let ran: usize = std::thread::scope(|scope| {
        let runs: Vec<_> = documents()
            .into_iter()
            .map(|doc| {
                let top = &top;
                scope.spawn(move || run_document(&doc, top))
            })
            .collect();
        runs.into_iter()
            .map(|r| r.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .sum()
    });
    // README's main job, docs/cli.md's four commands, docs/rd08.md's and
    // docs/framework.md's examples at the least.
    assert!(ran >= 7, "only {ran} documented commands ran");
    let _ = fs::remove_dir_all(&top);
}

/// Runs `doc`'s commands in order in its folder under `top`: how many ran.
fn run_document(doc: &Path, top: &Path) -> usize {
    let found = commands(doc);
    let stem = doc.file_stem().unwrap().to_string_lossy().into_owned();
    let dir = top.join(stem);
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    let mut ran = 0;
    for command in &found {
        let Plan::Run(program, args) = plan(command) else {
            continue;
        };
        let out = Command::new(&program)
            .args(&args)
            .current_dir(&dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}: `{}` ran as `{} {}`: {:?}\n{}{}",
            command.at,
            command.words.join(" "),
            program.display(),
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        ran += 1;
    }
    ran
}

/// The reader finds commands in shell blocks (with continuations and comments), `$ `
/// lines of other blocks and inline spans — and refuses a `--bin` that `cargo run` would
/// not find from the root.
#[test]
fn the_reader_finds_every_form_and_refuses_a_wrong_bin() {
    let text = "Run `cargo run --example rd08` or:\n\n```sh\n# a comment\ncargo run --release -p fusekit-models --bin fusekit -- run \\\n    --imu a.csv   # trailing\n```\n\n```text\n$ cargo bench --bench engines\nnot a command\n```\n";
    let found = commands_in(text, "docs/example.md");
    let words: Vec<String> = found.iter().map(|d| d.words.join(" ")).collect();
    assert_eq!(
        words,
        [
            "cargo run --example rd08",
            "cargo run --release -p fusekit-models --bin fusekit -- run --imu a.csv",
            "cargo bench --bench engines",
        ]
    );
    assert_eq!(found[1].at, "docs/example.md:5");
    let wrong = Documented {
        at: "x".into(),
        words: [
            "cargo",
            "run",
            "--release",
            "--bin",
            "fusekit",
            "--",
            "simulate",
        ]
        .map(String::from)
        .to_vec(),
    };
    let refused = std::panic::catch_unwind(|| plan(&wrong));
    assert!(
        refused.is_err(),
        "`cargo run --bin fusekit` from the root must be refused"
    );
}
