//! A single RGB-D pair without a pose: a folder with `depth.png` (16-bit) and optionally `color.png` and
//! `camera.json` (the folder-layout intrinsics file). The camera pose is the identity, so the world frame
//! is the camera frame (OpenCV optical). Depth units default to 5000 per metre (the TUM RGB-D sensors, as
//! in the Open3D sample layout this mirrors); `camera.json`'s `depth_scale` or `ReadOptions` override it.

use std::path::Path;

use nalgebra::Isometry3;

use super::png_sequence::{PngFrame, PngSequence};
use super::tum::{TUM_DEPTH_SCALE, ros_default_camera};
use super::{ReadOptions, SequenceError, SequenceFormat};

/// Reader of one RGB-D pair.
pub struct SinglePairSource;

impl SinglePairSource {
    /// Checks the folder and resolves intrinsics and depth units.
    pub fn open(root: &Path, options: &ReadOptions) -> Result<PngSequence, SequenceError> {
        let json = root.join("camera.json");
        let file = if json.is_file() {
            Some(super::folder::CameraFile::read(&json)?)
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
        let color = root.join("color.png");
        let frame = PngFrame {
            stamp: 0.0,
            depth: root.join("depth.png"),
            color: color.is_file().then_some(color),
            world_from_camera: Some(Isometry3::identity()),
        };
        Ok(PngSequence {
            format: SequenceFormat::SinglePair,
            root: root.to_path_buf(),
            camera,
            depth_scale,
            frames: vec![frame],
            notes,
        })
    }
}
