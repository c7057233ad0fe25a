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

    /// A new, empty staging folder.
    pub fn stage(&self) -> Result<Staging<'_>> {
        let dir = self
            .dir
            .join(format!(".fusekit-staging-{}", std::process::id()));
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
