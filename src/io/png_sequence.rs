//! A sequence of 16-bit PNG depth images with optional color and a pose per frame, behind one camera: the
//! common form of the TUM RGB-D, Redwood and single-pair layouts, whose readers only differ in how they find
//! the files, time stamps, poses and intrinsics.

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;

use super::{ColorImage, DepthImage, Frame, FrameMeta, FrameSource, SequenceError, SequenceFormat};
use crate::geometry::PinholeCamera;

/// One frame's files and pose.
#[derive(Debug, Clone)]
pub struct PngFrame {
    /// Time stamp, seconds.
    pub stamp: f64,
    /// 16-bit depth PNG.
    pub depth: PathBuf,
    /// Color image (PNG or JPEG), if paired.
    pub color: Option<PathBuf>,
    /// Camera pose (OpenCV optical), if known.
    pub world_from_camera: Option<Isometry3<f64>>,
}

/// A [`FrameSource`] over [`PngFrame`]s.
#[derive(Debug, Clone)]
pub struct PngSequence {
    /// Format it was read as.
    pub format: SequenceFormat,
    /// Folder read.
    pub root: PathBuf,
    /// Intrinsics of every frame.
    pub camera: PinholeCamera,
    /// Depth PNG units per metre.
    pub depth_scale: f64,
    /// Frames.
    pub frames: Vec<PngFrame>,
    /// Lines for `inspect` after the generic ones (files, assumptions).
    pub notes: Vec<String>,
}

impl FrameSource for PngSequence {
    fn format(&self) -> SequenceFormat {
        self.format
    }
    fn path(&self) -> &Path {
        &self.root
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn meta(&self, i: usize) -> FrameMeta {
        self.frames.get(i).map_or(
            FrameMeta {
                timestamp: 0.0,
                has_pose: false,
            },
            |f| FrameMeta {
                timestamp: f.stamp,
                has_pose: f.world_from_camera.is_some(),
            },
        )
    }
    fn image_files(&self, i: usize) -> Vec<PathBuf> {
        self.frames
            .get(i)
            .map(|f| super::sequence::depth_and_color(&f.depth, f.color.as_deref()))
            .unwrap_or_default()
    }
    fn load(&self, i: usize) -> Result<Frame, SequenceError> {
        let f = self.frames.get(i).ok_or(SequenceError::OutOfRange {
            index: i,
            len: self.frames.len(),
        })?;
        Ok(Frame {
            index: i,
            timestamp: f.stamp,
            depth: DepthImage::read_png(&f.depth, self.depth_scale)?,
            color: f.color.as_deref().map(ColorImage::read).transpose()?,
            camera: self.camera,
            world_from_camera: f.world_from_camera,
            masks: None,
        })
    }
    fn describe(&self) -> Vec<String> {
        let n = self.frames.len();
        let mut lines = vec![
            format!("{n} depth frames, 16-bit PNG, {} units/m", self.depth_scale),
            format!(
                "{} of {n} with color, {} with a pose",
                self.frames.iter().filter(|f| f.color.is_some()).count(),
                self.frames
                    .iter()
                    .filter(|f| f.world_from_camera.is_some())
                    .count()
            ),
        ];
        lines.extend(self.notes.iter().cloned());
        lines
    }
}
