//! Opening a recording by its path: the format is detected from what the path is and holds, and the
//! matching reader is started. Kept apart from `sequence` (the types every reader implements), so that the
//! readers depend on the types and this module on the readers, with no import running back.

use std::path::Path;

use super::SequenceError;
use super::sequence::{FrameSource, ReadOptions, Sequence};

impl Sequence {
    /// Opens a recording, detecting its format from the path: an `.mcap` or `.db3` file, a rosbag2 bag
    /// folder (`metadata.yaml`), a folder in the sdfest layout (`camera.json` + `poses.txt`), a TUM RGB-D
    /// folder (`rgb.txt` + `depth.txt`), a Redwood folder (`*.log` + `rgbd.match`), or a folder with one
    /// `depth.png` (+ `color.png`).
    pub fn open(path: impl AsRef<Path>, options: &ReadOptions) -> Result<Self, SequenceError> {
        let path = path.as_ref();
        let source = open_source(path, options)?;
        Self::from_source(source, options.missing_pose)
    }
}

/// The reader of a recording, its format detected from the path as in [`Sequence::open`]; for wrapping it
/// (e.g. with [`super::coco::CocoDetections::attach`]) before [`Sequence::from_source`].
pub fn open_source(
    path: &Path,
    options: &ReadOptions,
) -> Result<Box<dyn FrameSource>, SequenceError> {
    // The OS error itself, so that a symbolic-link loop or a permission problem is not reported as a
    // missing file.
    let meta = std::fs::metadata(path).map_err(|e| SequenceError::io("open", path, e))?;
    if meta.is_file() {
        if super::mcap::is_mcap(path)? {
            return Ok(Box::new(super::mcap::McapSource::open(path, options)?));
        }
        if super::mcap::is_sqlite(path)? {
            return Ok(Box::new(super::mcap::McapSource::open_sqlite(
                path, options,
            )?));
        }
        return Err(SequenceError::UnknownFormat {
            path: path.to_path_buf(),
            reason: "a file must be an MCAP recording (magic bytes \\x89MCAP0\\r\\n) or a rosbag2 SQLite file \
                     (.db3)"
                .into(),
        });
    }
    if super::mcap::is_bag_folder(path) {
        return Ok(Box::new(super::mcap::McapSource::open_bag(path, options)?));
    }
    if path.join("camera.json").is_file() && path.join("poses.txt").is_file() {
        return Ok(Box::new(super::folder::FolderSource::open(path)?));
    }
    if path.join("rgb.txt").is_file() && path.join("depth.txt").is_file() {
        return Ok(Box::new(super::tum::TumSource::open(path, options)?));
    }
    if path.join("rgbd.match").is_file() {
        return Ok(Box::new(super::redwood::RedwoodSource::open(
            path, options,
        )?));
    }
    if path.join("depth.png").is_file() {
        return Ok(Box::new(super::single::SinglePairSource::open(
            path, options,
        )?));
    }
    Err(SequenceError::UnknownFormat {
        path: path.to_path_buf(),
        reason: "expected an .mcap or .db3 file, a rosbag2 bag folder (metadata.yaml), or a folder with camera.json + poses.txt (sdfest), rgb.txt + depth.txt \
                 (TUM RGB-D), rgbd.match + a .log trajectory (Redwood), or depth.png (single pair)"
            .into(),
    })
}
