//! MCAP recordings with ROS 2 CDR messages (reader in progress).

use std::path::{Path, PathBuf};

use super::{Frame, FrameMeta, FrameSource, ReadOptions, SequenceError, SequenceFormat};

/// MCAP magic bytes at the start of every file.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Whether the file starts with the MCAP magic bytes.
pub fn is_mcap(path: &Path) -> Result<bool, SequenceError> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| SequenceError::io("open", path, e))?;
    let mut buf = [0u8; 8];
    match f.read_exact(&mut buf) {
        Ok(()) => Ok(&buf == MAGIC),
        Err(_) => Ok(false),
    }
}

/// Reader of ROS 2 MCAP recordings.
pub struct McapSource {
    path: PathBuf,
}

impl McapSource {
    /// Opens and indexes a recording.
    pub fn open(path: &Path, _options: &ReadOptions) -> Result<Self, SequenceError> {
        Err(SequenceError::Missing {
            path: path.to_path_buf(),
            what: "MCAP reading is not implemented yet".into(),
        })
    }
}

impl FrameSource for McapSource {
    fn format(&self) -> SequenceFormat {
        SequenceFormat::Mcap
    }
    fn path(&self) -> &Path {
        &self.path
    }
    fn len(&self) -> usize {
        0
    }
    fn meta(&self, _i: usize) -> FrameMeta {
        FrameMeta {
            timestamp: 0.0,
            has_pose: false,
        }
    }
    fn load(&self, i: usize) -> Result<Frame, SequenceError> {
        Err(SequenceError::OutOfRange { index: i, len: 0 })
    }
    fn describe(&self) -> Vec<String> {
        Vec::new()
    }
}
