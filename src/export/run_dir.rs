//! The run folder (`outputs/<run>/`): written under a temporary name beside its destination and renamed into
//! place only when complete, never overlapping the run's inputs, and replacing (with `--force`) only a folder
//! that an earlier run wrote, which it recognizes by a marker file.
//!
//! Why the marker: `--force` deletes what is at `--out`. Without a marker a typo (`--out .`, `--out` naming the
//! recording's own folder) deletes user data; with it, only folders this tool wrote can be replaced.

use std::path::{Component, Path, PathBuf};

/// Marker file written into every run folder; `--force` replaces only folders that carry it.
pub const RUN_MARKER: &str = ".sdfest-run";

/// Errors preparing or committing a run folder. Messages name the flag (`--out`, `--force`) and the path.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// The destination exists and may not be replaced.
    #[error("--out {} already exists (pass --force to replace an earlier run folder)", path.display())]
    Exists {
        /// The destination.
        path: PathBuf,
    },
    /// `--force` would delete something this tool did not write.
    #[error(
        "--force replaces only a folder written by an earlier sdfest run (one with a {RUN_MARKER} marker), and \
         --out {} is not one ({reason}); choose another --out, or remove it yourself",
        path.display()
    )]
    NotARunFolder {
        /// The destination.
        path: PathBuf,
        /// What it is instead.
        reason: &'static str,
    },
    /// The output would overlap an input (be it, lie inside it, or contain it).
    #[error("--out {} {relation} the input {}: outputs must not overlap inputs", out.display(), input.display())]
    OverlapsInput {
        /// The destination, resolved.
        out: PathBuf,
        /// The input, resolved.
        input: PathBuf,
        /// "is", "lies inside" or "contains".
        relation: &'static str,
    },
    /// `--out` is a symbolic link whose target does not exist.
    #[error("--out {} is a symbolic link to a path that does not exist", path.display())]
    DanglingLink {
        /// The link.
        path: PathBuf,
    },
    /// A folder left by an interrupted run that cannot be recognized as a run folder.
    #[error(
        "{} was left by an interrupted run but carries no {RUN_MARKER} marker, so it is not touched; remove it \
         and run again",
        path.display()
    )]
    StaleAside {
        /// The folder.
        path: PathBuf,
    },
    /// A file-system operation failed.
    #[error("cannot {action} {}: {cause}", path.display())]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The path.
        path: PathBuf,
        /// Cause (named `cause`, not `source`, so that its text, already in the message, is not printed twice
        /// by error-chain printers).
        cause: std::io::Error,
    },
}

fn io_err(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> RunDirError + use<> {
    let path = path.to_path_buf();
    move |cause| RunDirError::Io {
        action,
        path,
        cause,
    }
}

/// A run folder being written: files go to [`RunDir::path`] (a hidden sibling of the destination) and
/// [`RunDir::commit`] renames it into place. Dropping it uncommitted removes it, so a failed run leaves
/// nothing behind.
#[derive(Debug)]
pub struct RunDir {
    staging: PathBuf,
    destination: PathBuf,
    replace: bool,
    committed: bool,
    notes: Vec<String>,
}

impl RunDir {
    /// Starts a run folder for `destination` after checking, before any work is done, everything that
    /// could make the run fail at its end or destroy data:
    /// - `destination` may not be, lie inside, or contain any of `inputs` (symbolic links resolved);
    /// - an existing destination is an error unless `replace`, and even then it must be a run folder
    ///   (carry [`RUN_MARKER`]);
    /// - a dangling symbolic link is an error;
    /// - a folder moved aside by an interrupted earlier commit is restored (destination missing) or removed
    ///   (destination present), and reported in [`RunDir::notes`].
    pub fn create(
        destination: &Path,
        replace: bool,
        inputs: &[&Path],
    ) -> Result<Self, RunDirError> {
        let is_link =
            std::fs::symlink_metadata(destination).is_ok_and(|m| m.file_type().is_symlink());
        if is_link && let Err(e) = std::fs::metadata(destination) {
            if e.kind() == std::io::ErrorKind::NotFound {
                return Err(RunDirError::DanglingLink {
                    path: destination.to_path_buf(),
                });
            }
            // A link loop, or no permission: the OS says which.
            return Err(io_err("resolve", destination)(e));
        }
        let destination = resolve(destination).map_err(io_err("resolve", destination))?;
        for input in inputs {
            // An input that does not exist cannot be overwritten; its reader reports it.
            let Ok(input) = std::fs::canonicalize(input) else {
                continue;
            };
            let relation = if destination == input {
                Some("is")
            } else if destination.starts_with(&input) {
                Some("lies inside")
            } else if input.starts_with(&destination) {
                Some("contains")
            } else {
                None
            };
            if let Some(relation) = relation {
                return Err(RunDirError::OverlapsInput {
                    out: destination,
                    input,
                    relation,
                });
            }
        }
        let (parent, name) = split(&destination);
        let mut notes = Vec::new();
        recover_aside(&parent, &name, &destination, &mut notes)?;
        if destination.exists() {
            if !replace {
                return Err(RunDirError::Exists { path: destination });
            }
            check_run_folder(&destination)?;
        }
        std::fs::create_dir_all(&parent).map_err(io_err("create", &parent))?;
        remove_dead_partials(&parent, &name);
        let staging = parent.join(format!(
            ".{name}.partial-{}-{}",
            host_name(),
            std::process::id()
        ));
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(io_err("remove", &staging))?;
        }
        std::fs::create_dir_all(&staging).map_err(io_err("create", &staging))?;
        let marker = staging.join(RUN_MARKER);
        std::fs::write(&marker, marker_text()).map_err(io_err("write", &marker))?;
        Ok(Self {
            staging,
            destination,
            replace,
            committed: false,
            notes,
        })
    }

    /// Where to write the files now (the staging folder).
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The final location (absolute, symbolic links resolved).
    pub fn destination(&self) -> &Path {
        &self.destination
    }

    /// What [`RunDir::create`] repaired (restored or removed folders of interrupted runs), for the summary.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// Moves the finished folder to its destination, replacing an earlier run folder if allowed.
    pub fn commit(mut self) -> Result<PathBuf, RunDirError> {
        let (parent, name) = split(&self.destination);
        let mut old = None;
        if self.destination.exists() {
            if !self.replace {
                return Err(RunDirError::Exists {
                    path: self.destination.clone(),
                });
            }
            // Checked again: something may have appeared there while the run worked.
            check_run_folder(&self.destination)?;
            let aside = parent.join(format!(".{name}.old-{}", std::process::id()));
            std::fs::rename(&self.destination, &aside)
                .map_err(io_err("move aside", &self.destination))?;
            old = Some(aside);
        }
        if let Err(e) = std::fs::rename(&self.staging, &self.destination) {
            // Put the earlier run back so that a failed commit loses nothing.
            if let Some(old) = &old {
                let _ = std::fs::rename(old, &self.destination);
            }
            return Err(io_err("rename", &self.staging)(e));
        }
        self.committed = true;
        if let Some(old) = old {
            let _ = std::fs::remove_dir_all(old);
        }
        Ok(self.destination.clone())
    }
}

impl Drop for RunDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

/// Whether `dir` is a folder an earlier run wrote.
pub fn is_run_folder(dir: &Path) -> bool {
    dir.join(RUN_MARKER).is_file()
}

fn check_run_folder(destination: &Path) -> Result<(), RunDirError> {
    let reason = if !destination.is_dir() {
        "it is not a folder"
    } else if !is_run_folder(destination) {
        "it has no marker"
    } else {
        return Ok(());
    };
    Err(RunDirError::NotARunFolder {
        path: destination.to_path_buf(),
        reason,
    })
}

fn marker_text() -> String {
    let unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    serde_json::json!({
        "tool": "sdfest",
        "version": env!("CARGO_PKG_VERSION"),
        "created_unix_s": unix_s,
        "note": "written by sdfest; `sdfest map --force` may replace this folder",
    })
    .to_string()
        + "\n"
}

/// Parent folder and file name of a resolved destination.
fn split(destination: &Path) -> (PathBuf, String) {
    let parent = destination
        .parent()
        .map_or_else(|| PathBuf::from("/"), Path::to_path_buf);
    let name = destination
        .file_name()
        .map_or_else(|| "run".into(), |n| n.to_string_lossy().into_owned());
    (parent, name)
}

/// Absolute form of `path` with symbolic links of its existing part resolved and `.`/`..` of the rest
/// applied, so that two spellings of one place compare equal.
pub fn resolve(path: &Path) -> std::io::Result<PathBuf> {
    let absolute = std::path::absolute(path)?;
    let components: Vec<Component<'_>> = absolute.components().collect();
    // The longest prefix that exists is canonicalized; the rest does not exist, so its `..` are lexical.
    for k in (1..=components.len()).rev() {
        let prefix: PathBuf = components[..k].iter().collect();
        let Ok(mut out) = std::fs::canonicalize(&prefix) else {
            continue;
        };
        for component in &components[k..] {
            match component {
                Component::ParentDir => {
                    out.pop();
                }
                Component::CurDir => {}
                other => out.push(other.as_os_str()),
            }
        }
        return Ok(out);
    }
    Ok(absolute)
}

/// Handles folders moved aside by an interrupted commit (`.<name>.old-<pid>`, or `.<name>.old` of earlier
/// versions).
fn recover_aside(
    parent: &Path,
    name: &str,
    destination: &Path,
    notes: &mut Vec<String>,
) -> Result<(), RunDirError> {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return Ok(());
    };
    let prefix = format!(".{name}.old-");
    let legacy = format!(".{name}.old");
    let mut asides: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .filter(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.starts_with(&prefix) || n == legacy
        })
        .map(|e| e.path())
        .collect();
    asides.sort();
    for aside in asides {
        if !is_run_folder(&aside) {
            if aside
                .file_name()
                .is_some_and(|n| n.to_string_lossy() == legacy)
            {
                notes.push(format!(
                    "{} was left by an interrupted run of an earlier version; it is not touched",
                    aside.display()
                ));
                continue;
            }
            return Err(RunDirError::StaleAside { path: aside });
        }
        if destination.exists() {
            std::fs::remove_dir_all(&aside).map_err(io_err("remove", &aside))?;
            notes.push(format!(
                "removed {}, an earlier run folder left by an interrupted run",
                aside.display()
            ));
        } else {
            std::fs::rename(&aside, destination).map_err(io_err("restore", &aside))?;
            notes.push(format!(
                "restored {} from {}, where an interrupted run had moved it",
                destination.display(),
                aside.display()
            ));
        }
    }
    Ok(())
}

/// This machine's name as a staging folder may carry it: letters, digits, `.` and `_` (others become
/// `_`); `host` where it cannot be read.
fn host_name() -> String {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    let name: String = name
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if name.is_empty() { "host".into() } else { name }
}

/// Removes staging folders of runs that were killed (their process is gone). Only this machine's: a staging
/// folder carries the host name and the process id, and on a shared file system another machine's live
/// run must not be taken for a dead one. Linux only: elsewhere there is no cheap liveness check, and a
/// leftover hidden folder is harmless.
fn remove_dead_partials(parent: &Path, name: &str) {
    let proc = Path::new("/proc/self");
    if !proc.exists() {
        return;
    }
    let prefix = format!(".{name}.partial-");
    let host = host_name();
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for entry in entries.filter_map(Result::ok) {
        let file_name = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = file_name.strip_prefix(&prefix) else {
            continue;
        };
        // `HOST-PID`, or a bare `PID` from before the host was recorded (taken as this machine's).
        let pid = match rest.rsplit_once('-') {
            Some((h, pid)) if h == host => pid,
            Some(_) => continue,
            None => rest,
        };
        if pid.parse::<u32>().is_err() || Path::new("/proc").join(pid).exists() {
            continue;
        }
        let path = entry.path();
        if is_run_folder(&path) {
            let _ = std::fs::remove_dir_all(path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_this_machines_dead_staging_folders_are_removed() {
        let tmp = tempfile::tempdir().unwrap();
        // A process id that cannot be alive (above the kernel's pid_max limit).
        let dead = 4_999_999u32;
        let mine = tmp
            .path()
            .join(format!(".run.partial-{}-{dead}", host_name()));
        let other = tmp.path().join(format!(".run.partial-elsewhere-{dead}"));
        for d in [&mine, &other] {
            std::fs::create_dir_all(d).unwrap();
            std::fs::write(d.join(RUN_MARKER), marker_text()).unwrap();
        }
        remove_dead_partials(tmp.path(), "run");
        assert!(
            !mine.exists(),
            "this machine's dead staging folder is removed"
        );
        assert!(other.exists(), "another machine's is left alone");
    }

    #[test]
    fn resolve_joins_spellings_of_one_place() {
        let tmp = tempfile::tempdir().unwrap();
        let a = tmp.path().join("a");
        std::fs::create_dir(&a).unwrap();
        let canonical = std::fs::canonicalize(&a).unwrap();
        assert_eq!(resolve(&a.join("../a")).unwrap(), canonical);
        assert_eq!(resolve(&a.join("x/../y")).unwrap(), canonical.join("y"));
        assert_eq!(resolve(&a.join("./b/c")).unwrap(), canonical.join("b/c"));
    }
}
