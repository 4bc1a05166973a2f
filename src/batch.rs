//! Mapping many recordings as one job: a manifest of inputs, a deterministic shard of it for job arrays
//! (Slurm, Kubernetes Indexed Jobs), a digest per run folder so a rerun skips what is done, and a summary
//! (`batch.json`, `batch.md`).
//!
//! The mapping itself is the caller's (the CLI maps one recording as `sdfest map` does); this module
//! decides what to run, records what happened and writes the summary.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::io::write_atomically;

/// File in a finished run folder recording the digest of its input and settings and what the run found.
pub const RUN_RECORD: &str = "batch_run.json";

/// FNV-1a 64-bit offset basis and prime: a stable digest for change detection (not for security).
const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// Errors of batch mapping.
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    /// The manifest cannot be read or has a bad line.
    #[error("{}: line {line}: {reason}", path.display())]
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// 1-based line number (0 for the file as a whole).
        line: usize,
        /// What was wrong.
        reason: String,
    },
    /// `--shard` is not `I/N` with `0 <= I < N`.
    #[error("--shard '{0}': expected I/N with 0 <= I < N (e.g. 0/4 for the first of four shards)")]
    Shard(String),
    /// A file or folder could not be read or written.
    #[error("{}: {reason}", path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}

/// One recording of a manifest.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ManifestEntry {
    /// The recording (relative paths are taken relative to the manifest's folder).
    pub input: PathBuf,
    /// Name of its run folder under the batch's output folder.
    pub name: String,
    /// 1-based line of the manifest.
    pub line: usize,
    /// Position among the manifest's entries (0-based), which decides the shard.
    pub position: usize,
}

/// A manifest: one recording per line, `PATH` or `PATH<TAB>NAME`; `#` starts a comment line.
#[derive(Debug, Clone)]
pub struct Manifest {
    /// The manifest file.
    pub path: PathBuf,
    /// Its entries in order.
    pub entries: Vec<ManifestEntry>,
}

/// Whether `name` can be a run folder's name: no path separators, not `.`/`..`, not hidden. A name given
/// after the tab may also hold no whitespace and no `#`: that would be a comment, which the manifest has
/// only as whole lines.
fn valid_name(name: &str, given: bool) -> bool {
    !name.is_empty()
        && !name.starts_with('.')
        && !name.contains(['/', '\\'])
        && !name.chars().any(char::is_control)
        && !(given && (name.contains('#') || name.chars().any(char::is_whitespace)))
}

impl Manifest {
    /// Reads a manifest. Errors name the line: an empty path, a run folder name that is not a plain file
    /// name, or two entries with one run folder (give them names).
    pub fn read(path: &Path) -> Result<Self, BatchError> {
        let bad = |line: usize, reason: String| BatchError::Manifest {
            path: path.to_path_buf(),
            line,
            reason,
        };
        let text =
            std::fs::read_to_string(path).map_err(|e| bad(0, format!("cannot read: {e}")))?;
        let base = path.parent().unwrap_or(Path::new("."));
        let mut entries: Vec<ManifestEntry> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let trimmed = raw.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let (input, name) = match raw.rsplit_once('\t') {
                Some((input, name)) => (input.trim(), Some(name.trim())),
                None => (trimmed, None),
            };
            if input.is_empty() {
                return Err(bad(line, "no recording path before the tab".into()));
            }
            let input_path = Path::new(input);
            let input_path = if input_path.is_absolute() {
                input_path.to_path_buf()
            } else {
                base.join(input_path)
            };
            let given = name.is_some();
            let name = match name {
                Some(n) => n.to_owned(),
                None => input_path
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default(),
            };
            if !valid_name(&name, given) {
                return Err(bad(
                    line,
                    format!(
                        "run folder name '{name}' must be a plain, visible file name without spaces or '#' \
                         (comments are whole lines starting with '#')"
                    ),
                ));
            }
            if let Some(other) = entries.iter().find(|e| e.name == name) {
                return Err(bad(
                    line,
                    format!(
                        "run folder '{name}' is also line {}'s: give one of them a name (PATH<TAB>NAME)",
                        other.line
                    ),
                ));
            }
            let position = entries.len();
            entries.push(ManifestEntry {
                input: input_path,
                name,
                line,
                position,
            });
        }
        if entries.is_empty() {
            return Err(bad(0, "no recording listed".into()));
        }
        Ok(Self {
            path: path.to_path_buf(),
            entries,
        })
    }

    /// The entries of `shard` (all of them without one).
    pub fn shard(&self, shard: Option<Shard>) -> Vec<&ManifestEntry> {
        self.entries
            .iter()
            .filter(|e| shard.is_none_or(|s| s.contains(e.position)))
            .collect()
    }
}

/// Shard `index` of `count`: the entries whose position modulo `count` is `index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 0-based shard index.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// Parses `I/N`.
    pub fn parse(text: &str) -> Result<Self, BatchError> {
        let err = || BatchError::Shard(text.to_owned());
        let (i, n) = text.split_once('/').ok_or_else(err)?;
        let index: usize = i.trim().parse().map_err(|_| err())?;
        let count: usize = n.trim().parse().map_err(|_| err())?;
        if count == 0 || index >= count {
            return Err(err());
        }
        Ok(Self { index, count })
    }

    /// Whether the entry at `position` belongs to this shard.
    pub fn contains(&self, position: usize) -> bool {
        position % self.count == self.index
    }

    /// Suffix of this shard's summary files (`_shard_1_of_4`).
    pub fn suffix(&self) -> String {
        format!("_shard_{}_of_{}", self.index, self.count)
    }
}

/// A running FNV-1a digest.
#[derive(Debug, Clone, Copy)]
pub struct Digest(u64);

impl Default for Digest {
    fn default() -> Self {
        Self(FNV_OFFSET)
    }
}

impl Digest {
    /// Adds bytes.
    pub fn add(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(FNV_PRIME);
        }
        // A separator, so that ("ab", "c") and ("a", "bc") differ.
        self.0 ^= 0xff;
        self.0 = self.0.wrapping_mul(FNV_PRIME);
    }

    /// Adds what identifies the files under `path` without reading them: each file's path relative to
    /// `path`, size and modification time (nanoseconds), in sorted order. Recordings are gigabytes;
    /// hashing their contents would cost as much as reading them.
    pub fn add_tree(&mut self, path: &Path) -> Result<(), BatchError> {
        let io = |p: &Path, e: std::io::Error| BatchError::Io {
            path: p.to_path_buf(),
            reason: e.to_string(),
        };
        let mut files = Vec::new();
        let mut stack = vec![path.to_path_buf()];
        let mut seen = std::collections::BTreeSet::new();
        while let Some(p) = stack.pop() {
            let meta = std::fs::metadata(&p).map_err(|e| io(&p, e))?;
            if meta.is_dir() {
                // Each folder once (by its canonical path): a symbolic-link loop ends.
                let canonical = std::fs::canonicalize(&p).map_err(|e| io(&p, e))?;
                if !seen.insert(canonical) {
                    continue;
                }
                for entry in std::fs::read_dir(&p).map_err(|e| io(&p, e))? {
                    stack.push(entry.map_err(|e| io(&p, e))?.path());
                }
            } else {
                let modified = meta
                    .modified()
                    .ok()
                    .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                    .map_or(0, |d| d.as_nanos());
                let relative = p.strip_prefix(path).unwrap_or(&p).to_path_buf();
                files.push((relative, meta.len(), modified));
            }
        }
        files.sort();
        for (relative, len, modified) in files {
            self.add(relative.to_string_lossy().as_bytes());
            self.add(&len.to_le_bytes());
            self.add(&modified.to_le_bytes());
        }
        Ok(())
    }

    /// The digest as 16 hexadecimal digits.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

/// What happened to one recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Mapped in this run.
    Mapped,
    /// Its run folder was already complete for the same input and settings.
    Skipped,
    /// Mapping failed; the others went on.
    Failed,
}

/// The outcome of one recording, as `batch.json` lists it and its run folder's [`RUN_RECORD`] keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunOutcome {
    /// The recording as the manifest names it (resolved).
    pub input: PathBuf,
    /// Its run folder.
    pub out: PathBuf,
    /// Digest of its input, settings and models.
    pub digest: String,
    /// What happened.
    pub status: Status,
    /// Objects mapped.
    pub objects: usize,
    /// Their categories, in the order of `scene.json`.
    pub categories: Vec<String>,
    /// Frames used.
    pub frames: usize,
    /// Seconds the mapping took (of the run that mapped it, for a skipped one).
    pub seconds: f64,
    /// The run's warnings.
    pub warnings: Vec<String>,
    /// Why it failed.
    pub error: Option<String>,
}

impl RunOutcome {
    /// The record a finished run folder keeps, if it has one that reads.
    pub fn recorded(run_folder: &Path) -> Option<RunOutcome> {
        let text = std::fs::read_to_string(run_folder.join(RUN_RECORD)).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// Writes this outcome as the run folder's record (before the folder is committed, so that a
    /// folder with a record is a complete one).
    pub fn write_record(&self, run_folder: &Path) -> Result<(), BatchError> {
        let path = run_folder.join(RUN_RECORD);
        let text = serde_json::to_string_pretty(self).map_err(|e| BatchError::Io {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        write_atomically(&path, |tmp| std::fs::write(tmp, &text)).map_err(|e| BatchError::Io {
            path: path.clone(),
            reason: e.to_string(),
        })
    }
}

/// The summary of a batch.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BatchReport {
    /// The manifest.
    pub manifest: PathBuf,
    /// The shard run (`None`: all entries).
    pub shard: Option<(usize, usize)>,
    /// One outcome per entry of the shard, in manifest order.
    pub runs: Vec<RunOutcome>,
    /// Seconds the batch took.
    pub seconds: f64,
}

impl BatchReport {
    /// Recordings that failed.
    pub fn failed(&self) -> usize {
        self.runs
            .iter()
            .filter(|r| r.status == Status::Failed)
            .count()
    }

    /// Counts of mapped, skipped and failed recordings.
    pub fn counts(&self) -> (usize, usize, usize) {
        let n = |s| self.runs.iter().filter(|r| r.status == s).count();
        (n(Status::Mapped), n(Status::Skipped), n(Status::Failed))
    }

    /// The Markdown summary: a table of the recordings, then the failures and warnings.
    pub fn markdown(&self) -> String {
        let (mapped, skipped, failed) = self.counts();
        let mut md = format!(
            "# Batch: {}{}\n\n{} recordings: {mapped} mapped, {skipped} skipped (already complete), {failed} failed; {:.1} s.\n\n",
            self.manifest.display(),
            self.shard
                .map(|(i, n)| format!(" (shard {i} of {n})"))
                .unwrap_or_default(),
            self.runs.len(),
            self.seconds
        );
        md += "| recording | status | objects | categories | frames | time (s) | warnings |\n";
        md += "|---|---|---|---|---|---|---|\n";
        for r in &self.runs {
            md += &format!(
                "| {} | {} | {} | {} | {} | {:.1} | {} |\n",
                r.input.display(),
                match r.status {
                    Status::Mapped => "mapped",
                    Status::Skipped => "skipped",
                    Status::Failed => "**failed**",
                },
                r.objects,
                r.categories.join(", "),
                r.frames,
                r.seconds,
                r.warnings.len()
            );
        }
        let failures: Vec<&RunOutcome> = self
            .runs
            .iter()
            .filter(|r| r.status == Status::Failed)
            .collect();
        if !failures.is_empty() {
            md += "\n## Failures\n\n";
            for r in failures {
                md += &format!(
                    "- `{}`: {}\n",
                    r.input.display(),
                    r.error.as_deref().unwrap_or("")
                );
            }
        }
        let warned: Vec<&RunOutcome> = self
            .runs
            .iter()
            .filter(|r| !r.warnings.is_empty())
            .collect();
        if !warned.is_empty() {
            md += "\n## Warnings\n\n";
            for r in warned {
                for w in &r.warnings {
                    md += &format!("- `{}`: {w}\n", r.input.display());
                }
            }
        }
        md
    }

    /// Writes `batch{suffix}.json` and `batch{suffix}.md` into `folder` (each atomically); returns
    /// their paths.
    pub fn write(&self, folder: &Path, suffix: &str) -> Result<[PathBuf; 2], BatchError> {
        let json_path = folder.join(format!("batch{suffix}.json"));
        let md_path = folder.join(format!("batch{suffix}.md"));
        let io = |path: &Path, e: &dyn std::fmt::Display| BatchError::Io {
            path: path.to_path_buf(),
            reason: e.to_string(),
        };
        let json = serde_json::to_string_pretty(self).map_err(|e| io(&json_path, &e))?;
        write_atomically(&json_path, |tmp| std::fs::write(tmp, &json))
            .map_err(|e| io(&json_path, &e))?;
        let md = self.markdown();
        write_atomically(&md_path, |tmp| std::fs::write(tmp, &md)).map_err(|e| io(&md_path, &e))?;
        Ok([json_path, md_path])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manifest_lines_names_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let m = dir.path().join("list.txt");
        std::fs::write(
            &m,
            "# scans\n\na/scan.mcap\n/abs/other\tnamed\n  b/scan2  \n",
        )
        .unwrap();
        let man = Manifest::read(&m).unwrap();
        let names: Vec<&str> = man.entries.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["scan", "named", "scan2"]);
        assert_eq!(man.entries[0].input, dir.path().join("a/scan.mcap"));
        assert_eq!(man.entries[1].input, PathBuf::from("/abs/other"));
        assert_eq!(man.entries[2].line, 5);
        std::fs::write(&m, "a/scan.mcap\nb/scan.mcap\n").unwrap();
        let e = Manifest::read(&m).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("line 1's"), "{e}");
        std::fs::write(&m, "a\t../up\n").unwrap();
        assert!(
            Manifest::read(&m)
                .unwrap_err()
                .to_string()
                .contains("plain")
        );
        std::fs::write(&m, "# nothing\n").unwrap();
        assert!(
            Manifest::read(&m)
                .unwrap_err()
                .to_string()
                .contains("no recording")
        );
    }

    #[test]
    fn shards_partition_the_entries() {
        for text in ["1", "2/2", "-1/3", "1/0", "a/b"] {
            assert!(Shard::parse(text).is_err(), "{text}");
        }
        let n = 3;
        let mut covered = [0usize; 10];
        for i in 0..n {
            let s = Shard::parse(&format!("{i}/{n}")).unwrap();
            for (p, c) in covered.iter_mut().enumerate() {
                if s.contains(p) {
                    *c += 1;
                }
            }
        }
        assert!(covered.iter().all(|&c| c == 1));
    }

    #[test]
    fn digest_follows_files_and_settings() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.png"), b"1").unwrap();
        let digest = |settings: &str| {
            let mut d = Digest::default();
            d.add(settings.as_bytes());
            d.add_tree(dir.path()).unwrap();
            d.hex()
        };
        let first = digest("s");
        assert_eq!(first, digest("s"));
        assert_ne!(first, digest("t"));
        std::fs::write(dir.path().join("a.png"), b"12").unwrap();
        assert_ne!(first, digest("s"));
    }
}
