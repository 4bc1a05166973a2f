//! A single RGB-D pair without a pose: a folder with `depth.png` (16-bit) and optionally `color.png` and
//! `camera.json` (the folder-layout intrinsics file). The camera pose is the identity, so the world frame
//! is the camera frame (OpenCV optical). Depth units default to 5000 per metre (the TUM RGB-D sensors, as
//! in the Open3D sample layout this mirrors); `camera.json`'s `depth_scale` or `ReadOptions` override it.

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;

use super::text::read_json;
use super::tum::{TUM_DEPTH_SCALE, ros_default_camera};
use super::{
    ColorImage, DepthImage, Frame, FrameMeta, FrameSource, ReadOptions, SequenceError,
    SequenceFormat,
};
use crate::geometry::PinholeCamera;

/// Reader of one RGB-D pair.
pub struct SinglePairSource {
    root: PathBuf,
    camera: PinholeCamera,
    depth_scale: f64,
    notes: Vec<String>,
}

impl SinglePairSource {
    /// Checks the folder and resolves intrinsics and depth units.
    pub fn open(root: &Path, options: &ReadOptions) -> Result<Self, SequenceError> {
        let json = root.join("camera.json");
        let file: Option<super::folder::CameraFile> = if json.is_file() {
            Some(read_json(&json)?)
        } else {
            None
        };
        let mut notes = vec!["no pose: identity assumed (world = camera frame)".to_string()];
        let camera = match (options.camera, file) {
            (Some(c), _) => c,
            (None, Some(f)) => f.camera(),
            (None, None) => {
                notes.push("intrinsics: ROS default 525/525/319.5/239.5 assumed (add camera.json or --intrinsics)".into());
                ros_default_camera()
            }
        };
        let depth_scale = match (options.depth_units_per_metre, file) {
            (Some(s), _) => s,
            (None, Some(f)) => f.depth_scale,
            (None, None) => {
                notes.push(format!("depth units: {TUM_DEPTH_SCALE} per metre assumed (TUM sensors; --depth-scale overrides)"));
                TUM_DEPTH_SCALE
            }
        };
        Ok(Self {
            root: root.to_path_buf(),
            camera,
            depth_scale,
            notes,
        })
    }
}

impl FrameSource for SinglePairSource {
    fn format(&self) -> SequenceFormat {
        SequenceFormat::SinglePair
    }
    fn path(&self) -> &Path {
        &self.root
    }
    fn len(&self) -> usize {
        1
    }
    fn meta(&self, _i: usize) -> FrameMeta {
        FrameMeta {
            timestamp: 0.0,
            has_pose: true,
        }
    }
    fn load(&self, i: usize) -> Result<Frame, SequenceError> {
        if i != 0 {
            return Err(SequenceError::OutOfRange { index: i, len: 1 });
        }
        let depth = DepthImage::read_png(&self.root.join("depth.png"), self.depth_scale)?;
        let color_path = self.root.join("color.png");
        let color = if color_path.is_file() {
            Some(ColorImage::read(&color_path)?)
        } else {
            None
        };
        Ok(Frame {
            index: 0,
            timestamp: 0.0,
            depth,
            color,
            camera: self.camera,
            world_from_camera: Some(Isometry3::identity()),
            masks: None,
        })
    }
    fn describe(&self) -> Vec<String> {
        let mut lines = vec![format!(
            "depth.png: 16-bit PNG, {} units/m",
            self.depth_scale
        )];
        lines.push(format!(
            "color.png: {}",
            if self.root.join("color.png").is_file() {
                "present"
            } else {
                "absent"
            }
        ));
        lines.extend(self.notes.iter().cloned());
        lines
    }
}
