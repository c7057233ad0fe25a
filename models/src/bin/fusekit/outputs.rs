//! The output folder: checked before any work, written through a staging folder so that a
//! final name only ever holds a complete file, and cleared of a run's stale outputs.
//!
//! Every file of a command is written into a hidden staging folder inside `--out`; when
//! all are complete they are renamed into place (each rename atomic), and the outputs of
//! the same run name that this command did not write (an `innovations_ekf.csv` of an
//! earlier aided run, say) are removed. A command that fails, or is killed, leaves the
//! final names as they were: old complete files or none, never a truncated one.

use std::path::{Path, PathBuf};

use crate::Result;

/// Logs (data, not derived results): never replaced without `--force`.
pub const LOG_FILES: [&str; 3] = ["truth.csv", "imu.csv", "gps.csv"];

/// The checked output folder of one command.
#[derive(Debug)]
pub struct OutDir {
    /// Canonical, for comparing with the inputs.
    dir: PathBuf,
    /// As given, for the messages and the list of outputs.
    shown: PathBuf,
    /// The command's input files, canonical: never written over.
    inputs: Vec<PathBuf>,
    force: bool,
}

impl OutDir {
    /// Creates `dir` if missing and checks it is a folder; `inputs` are the files the
    /// command reads. With `force`, existing logs may be replaced.
    pub fn prepare(dir: &Path, inputs: &[&Path], force: bool) -> Result<Self> {
        if dir.exists() && !dir.is_dir() {
            return Err(format!("--out {}: exists and is not a folder", dir.display()).into());
        }
        std::fs::create_dir_all(dir).map_err(|e| format!("--out {}: {e}", dir.display()))?;
        let shown = dir.to_path_buf();
        let dir = dir
            .canonicalize()
            .map_err(|e| format!("--out {}: {e}", dir.display()))?;
        let inputs = inputs
            .iter()
            .filter_map(|p| p.canonicalize().ok())
            .collect();
        Ok(OutDir {
            dir,
            shown,
            inputs,
            force,
        })
    }

    /// Checks, before the work starts, that the command may write `names`: none is one of
    /// its inputs, and no existing log is replaced without `--force`.
    pub fn check(&self, names: &[String]) -> Result<()> {
        for name in names {
            let path = self.shown.join(name);
            if self.inputs.contains(&self.dir.join(name)) {
                return Err(format!(
                    "{}: is an input of this command; choose another --out",
                    path.display()
                )
                .into());
            }
            if path.is_dir() {
                return Err(format!("{}: is a folder, not a file", path.display()).into());
            }
            if !self.force && LOG_FILES.contains(&name.as_str()) && path.exists() {
                return Err(format!(
                    "{}: exists; pass --force to replace it (or choose another --out)",
                    path.display()
                )
                .into());
            }
        }
        Ok(())
    }

    /// A new, empty staging folder; the staging folders of killed commands are removed.
    pub fn stage(&self) -> Result<Staging<'_>> {
        remove_orphaned_staging(&self.dir);
        let dir = self
            .dir
            .join(format!("{STAGING_PREFIX}{}", std::process::id()));
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        }
        std::fs::create_dir(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        Ok(Staging {
            out: self,
            dir,
            committed: false,
        })
    }
}

/// The staging folder's name, followed by the process id of the command writing it.
const STAGING_PREFIX: &str = ".fusekit-staging-";

/// Removes the staging folders in `dir` whose process is gone (a command killed before
/// its commit). Only where `/proc` tells which processes run (Linux); elsewhere they stay,
/// hidden, and harm nothing.
fn remove_orphaned_staging(dir: &Path) {
    let (true, Ok(entries)) = (Path::new("/proc/self").exists(), std::fs::read_dir(dir)) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let pid = name
            .to_str()
            .and_then(|n| n.strip_prefix(STAGING_PREFIX))
            .and_then(|p| p.parse::<u32>().ok());
        if let Some(pid) = pid {
            if !Path::new("/proc").join(pid.to_string()).exists() {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
    }
}

/// Files being written for one command; removed unless [`Staging::commit`] moves them into
/// the output folder.
#[derive(Debug)]
pub struct Staging<'a> {
    out: &'a OutDir,
    dir: PathBuf,
    committed: bool,
}

impl Staging<'_> {
    /// Where to write the output `name`.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// The staging folder (for writers that name their own files, e.g. the figures).
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Moves every staged file into the output folder, then removes the outputs named in
    /// `stale` that were not written this time. Returns the final paths, in the order
    /// `staged` lists them.
    pub fn commit(mut self, staged: &[PathBuf], stale: &[String]) -> Result<Vec<PathBuf>> {
        let names: Vec<String> = staged
            .iter()
            .map(|p| {
                p.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .ok_or_else(|| format!("{}: not a file name", p.display()))
            })
            .collect::<std::result::Result<_, _>>()?;
        self.out.check(&names)?;
        let mut done = Vec::with_capacity(names.len());
        for name in &names {
            let (from, to) = (self.dir.join(name), self.out.dir.join(name));
            std::fs::rename(&from, &to).map_err(|e| format!("{}: {e}", to.display()))?;
            done.push(self.out.shown.join(name));
        }
        for name in stale.iter().filter(|n| !names.contains(n)) {
            let path = self.out.dir.join(name);
            if path.is_file() {
                std::fs::remove_file(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            }
        }
        self.committed = true;
        let _ = std::fs::remove_dir_all(&self.dir);
        Ok(done)
    }
}

impl Drop for Staging<'_> {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_files::{empty_dir, listing};
    use std::fs;

    /// A command that fails after writing some of its outputs (its innovations write
    /// failed, say) leaves the output folder exactly as it was.
    #[test]
    fn a_failed_command_changes_no_output() {
        let dir = empty_dir("outputs-failed");
        fs::write(dir.join("estimates_ekf.csv"), "old estimates").unwrap();
        fs::write(dir.join("scenario.toml"), "old scenario").unwrap();
        let out = OutDir::prepare(&dir, &[], false).unwrap();
        let attempt = || -> Result<Vec<PathBuf>> {
            let staging = out.stage()?;
            fs::write(staging.path("estimates_ekf.csv"), "new estimates")?;
            Err("innovations_ekf.csv: disk full".into())
        };
        assert!(attempt().is_err());
        assert_eq!(
            listing(&dir),
            ["estimates_ekf.csv", "scenario.toml"],
            "no staging left"
        );
        assert_eq!(
            fs::read_to_string(dir.join("estimates_ekf.csv")).unwrap(),
            "old estimates"
        );
        assert_eq!(
            fs::read_to_string(dir.join("scenario.toml")).unwrap(),
            "old scenario"
        );
    }

    /// A commit moves every staged file into place and removes the run's stale outputs.
    #[test]
    fn a_commit_replaces_the_outputs_and_clears_stale_ones() {
        let dir = empty_dir("outputs-commit");
        fs::write(dir.join("estimates_ekf.csv"), "old").unwrap();
        fs::write(dir.join("innovations_ekf.csv"), "old").unwrap();
        fs::write(dir.join("notes.txt"), "the user's").unwrap();
        let out = OutDir::prepare(&dir, &[], false).unwrap();
        let staging = out.stage().unwrap();
        let file = staging.path("estimates_ekf.csv");
        fs::write(&file, "new").unwrap();
        let stale = [
            "estimates_ekf.csv".to_string(),
            "innovations_ekf.csv".to_string(),
        ];
        let done = staging.commit(&[file], &stale).unwrap();
        assert_eq!(done, [dir.join("estimates_ekf.csv")]);
        assert_eq!(
            fs::read_to_string(dir.join("estimates_ekf.csv")).unwrap(),
            "new"
        );
        assert!(!dir.join("innovations_ekf.csv").exists());
        assert_eq!(
            fs::read_to_string(dir.join("notes.txt")).unwrap(),
            "the user's"
        );
    }

    /// The staging folder of a killed command (its process gone) is removed by the next
    /// command writing there; a live command's is left alone.
    #[test]
    #[cfg(target_os = "linux")]
    fn orphaned_staging_is_removed() {
        let dir = empty_dir("outputs-orphans");
        // Process ids are below 2^22 on Linux (pid_max): u32::MAX - 1 runs nowhere.
        let dead = dir.join(format!("{STAGING_PREFIX}{}", u32::MAX - 1));
        fs::create_dir(&dead).unwrap();
        fs::write(dead.join("estimates_ekf.csv"), "half").unwrap();
        let live = dir.join(format!("{STAGING_PREFIX}1"));
        fs::create_dir(&live).unwrap();
        let out = OutDir::prepare(&dir, &[], false).unwrap();
        let staging = out.stage().unwrap();
        assert!(!dead.exists(), "the orphan stays");
        assert!(live.exists(), "pid 1's staging removed");
        drop(staging);
    }
}
