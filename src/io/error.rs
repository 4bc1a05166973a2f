//! Errors of the sequence readers and writers. Every variant names the file, topic, frame or line at fault.

use std::path::PathBuf;

/// What went wrong while reading or writing a posed RGB-D sequence.
#[derive(Debug, thiserror::Error)]
pub enum SequenceError {
    /// An operating-system error on a file.
    #[error("cannot {action} {}: {cause}", path.display())]
    Io {
        /// What was attempted ("read", "create", "rename", ...).
        action: &'static str,
        /// The file at fault.
        path: PathBuf,
        /// The underlying error.
        cause: std::io::Error,
    },
    /// The path exists but is not in any supported layout.
    #[error("{}: not a supported sequence ({reason})", path.display())]
    UnknownFormat {
        /// The path given.
        path: PathBuf,
        /// What was looked for.
        reason: String,
    },
    /// A text file (trajectory, association list, intrinsics) has a malformed line.
    #[error("{}:{line}: {reason}", path.display())]
    BadLine {
        /// The file at fault.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        reason: String,
    },
    /// A file's content is invalid (JSON, PNG, ...).
    #[error("{}: {reason}", path.display())]
    BadFile {
        /// The file at fault.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// The MCAP container itself is damaged (truncated, bad magic, bad chunk).
    #[error("{}: corrupt MCAP: {reason}", path.display())]
    CorruptMcap {
        /// The recording.
        path: PathBuf,
        /// What the MCAP parser reported.
        reason: String,
    },
    /// A rosbag2 bag (its `metadata.yaml` or a SQLite storage file) is damaged or not a bag.
    #[error("{}: bad rosbag2 bag: {reason}", path.display())]
    CorruptBag {
        /// The bag folder or storage file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// A message on a topic cannot be decoded.
    #[error("{}: topic {topic}, message #{index} at {log_time_ns} ns: {reason}", path.display())]
    BadMessage {
        /// The recording, or the storage file of a bag that holds the message.
        path: PathBuf,
        /// The topic of the message.
        topic: String,
        /// The message's number on its topic (0-based, in storage order; across the files of a split
        /// bag).
        index: u64,
        /// The message log time, nanoseconds.
        log_time_ns: u64,
        /// What was wrong.
        reason: String,
    },
    /// A topic uses a schema or encoding this reader does not know.
    #[error("{}: topic {topic}: unsupported {what} '{found}'", path.display())]
    Unsupported {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// "schema", "message encoding" or "image encoding".
        what: &'static str,
        /// The value found.
        found: String,
    },
    /// Something the sequence needs is missing (no CameraInfo, no depth topic, ...).
    #[error("{}: {what}", path.display())]
    Missing {
        /// The recording.
        path: PathBuf,
        /// What is missing, with the topic or file expected.
        what: String,
    },
    /// One frame is inconsistent (sizes differ, no pose with `--require-poses`).
    #[error("{}: frame {frame}: {reason}", path.display())]
    BadFrame {
        /// The recording.
        path: PathBuf,
        /// 0-based frame index in the sequence (before skipping).
        frame: usize,
        /// What was wrong.
        reason: String,
    },
    /// A frame index past the end.
    #[error("frame {index} out of range: the sequence has {len} frames")]
    OutOfRange {
        /// Requested index.
        index: usize,
        /// Number of frames.
        len: usize,
    },
}

impl SequenceError {
    /// An [`SequenceError::Io`] for `path`.
    pub fn io(action: &'static str, path: impl Into<PathBuf>, cause: std::io::Error) -> Self {
        SequenceError::Io {
            action,
            path: path.into(),
            cause,
        }
    }

    /// A [`SequenceError::BadFile`] for `path`.
    pub fn bad_file(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        SequenceError::BadFile {
            path: path.into(),
            reason: reason.into(),
        }
    }

    /// A [`SequenceError::BadLine`] for `path`.
    pub fn bad_line(path: impl Into<PathBuf>, line: usize, reason: impl Into<String>) -> Self {
        SequenceError::BadLine {
            path: path.into(),
            line,
            reason: reason.into(),
        }
    }
}
