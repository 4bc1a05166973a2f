//! One posed RGB-D frame.

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::{ColorImage, DepthImage, LabelImage};
use crate::geometry::PinholeCamera;

/// One detected object instance in a frame's label image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    /// Value of this instance's pixels in the label image (never 0).
    pub label: u16,
    /// Category name (e.g. `"mug"`).
    pub category: String,
    /// Detector confidence in [0, 1]; 1 for ground-truth masks.
    pub score: f32,
    /// Identity of the physical object across frames, when the recording has one (a tracker's id, or a
    /// ground-truth instance id): detections with the same id are one track, whatever the baseline between
    /// the views. `None`: the pipeline associates by geometry.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track_id: Option<u64>,
}

/// Instance segmentation of a frame: a label image and the category of each label.
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceMasks {
    /// Per-pixel instance labels, same size as the depth image; 0 = background.
    pub labels: LabelImage,
    /// The instances, one per label value that has a category.
    pub instances: Vec<Instance>,
}

/// One frame of a posed RGB-D sequence.
#[derive(Debug, Clone)]
pub struct Frame {
    /// 0-based index of this frame in its sequence (after frames without a pose were skipped).
    pub index: usize,
    /// Acquisition time, seconds (recording clock; 0-based index for sources without time stamps).
    pub timestamp: f64,
    /// Depth in metres, 0 = invalid.
    pub depth: DepthImage,
    /// Registered color image of the same size, if recorded.
    pub color: Option<ColorImage>,
    /// Intrinsics of the depth image (OpenCV convention).
    pub camera: PinholeCamera,
    /// Camera pose: maps points from the camera frame (OpenCV optical) to the recording's fixed world
    /// frame, metres. `None` only when the sequence was opened with [`super::MissingPose::Keep`].
    pub world_from_camera: Option<Isometry3<f64>>,
    /// Instance masks with categories, if the recording has them.
    pub masks: Option<InstanceMasks>,
}

impl Frame {
    /// Checks the internal consistency of the frame's images and intrinsics.
    pub fn check(&self) -> Result<(), String> {
        self.camera.validate()?;
        let (w, h) = (self.depth.width, self.depth.height);
        if self.depth.data.len() != w as usize * h as usize {
            return Err("depth buffer size does not match its dimensions".into());
        }
        if (self.camera.width, self.camera.height) != (w, h) {
            return Err(format!(
                "camera is {}x{} but depth is {}x{}",
                self.camera.width, self.camera.height, w, h
            ));
        }
        if let Some(c) = &self.color
            && (c.width, c.height) != (w, h)
        {
            return Err(format!(
                "color is {}x{} but depth is {}x{}",
                c.width, c.height, w, h
            ));
        }
        if let Some(m) = &self.masks
            && (m.labels.width, m.labels.height) != (w, h)
        {
            return Err(format!(
                "mask is {}x{} but depth is {}x{}",
                m.labels.width, m.labels.height, w, h
            ));
        }
        Ok(())
    }
}
