//! `groundtruth.json`: the objects of a synthetic scene, in the world frame. `eval` compares a map's
//! `scene.json` with it.

use std::path::Path;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::geometry::{isometry_from_xyzw, quaternion_to_xyzw};

/// Schema version of `groundtruth.json`.
pub const GROUNDTRUTH_VERSION: u32 = 1;

/// A rigid pose in files: translation (metres) and `[x, y, z, w]` quaternion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    /// Translation, metres.
    pub translation: [f64; 3],
    /// Rotation quaternion `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
}

impl PoseRecord {
    /// From an isometry.
    pub fn from_isometry(p: &Isometry3<f64>) -> Self {
        let t = p.translation.vector;
        Self {
            translation: [t.x, t.y, t.z],
            rotation_xyzw: quaternion_to_xyzw(&p.rotation),
        }
    }

    /// To an isometry; `None` for a zero or non-finite quaternion.
    pub fn to_isometry(&self) -> Option<Isometry3<f64>> {
        isometry_from_xyzw(self.translation, self.rotation_xyzw)
    }
}

/// One ground-truth object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthObject {
    /// Instance label in the masks (1-based).
    pub id: u16,
    /// Category name.
    pub category: String,
    /// Pose of the object frame (canonical: y up, centred on the bounding box, metres) in the world.
    pub world_from_object: PoseRecord,
    /// SDF scale: half the side of the normalized SDF cube, metres.
    pub scale: f64,
    /// Bounding-box size in the object frame (x, y, z), metres.
    pub extents: [f64; 3],
    /// Mesh file (object frame, metres), relative to the sequence folder.
    pub mesh: String,
    /// Procedural shape: base seed and index (see `synth::dataset::procedural_shape`).
    pub shape_seed: u64,
    /// Procedural shape index.
    pub shape_index: u64,
    /// The object is rotationally symmetric about its y axis although its category is not (a cup without
    /// a handle: the NOCS protocol's "handle not visible" case), so its orientation error ignores the
    /// rotation about y. Absent in older files: false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub symmetric_about_y: bool,
}

/// Ground truth of a synthetic sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Schema version.
    pub version: u32,
    /// Description of the world frame.
    pub world_frame: String,
    /// Support plane `n·x = d` in the world frame (unit normal, metres), if any.
    pub support_plane: Option<([f64; 3], f64)>,
    /// Objects.
    pub objects: Vec<GroundTruthObject>,
    /// Things in the scene that are no object of a category (clutter scenes): a detection on one is a
    /// false positive.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub distractors: Vec<GroundTruthDistractor>,
    /// The generator parameters (free-form, for reproduction).
    pub generator: serde_json::Value,
}

/// One distractor of a clutter scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthDistractor {
    /// Its label in the renderer (not in the recorded masks, which show only objects).
    pub id: u16,
    /// What it is (`box`, `book`, `large_cylinder`, …).
    pub kind: String,
    /// Pose of its mesh frame (y up, resting on y = 0) in the world, metres.
    pub world_from_object: PoseRecord,
    /// Axis-aligned extents of its mesh in its own frame, metres.
    pub extents: [f64; 3],
}

impl GroundTruth {
    /// Reads a `groundtruth.json`.
    pub fn read(path: &Path) -> Result<Self, crate::io::SequenceError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| crate::io::SequenceError::io("read", path, e))?;
        let gt: GroundTruth = serde_json::from_str(&text).map_err(|e| {
            crate::io::SequenceError::bad_file(path, format!("invalid ground truth: {e}"))
        })?;
        if gt.version != GROUNDTRUTH_VERSION {
            return Err(crate::io::SequenceError::bad_file(
                path,
                format!(
                    "ground-truth version {} (this build reads {GROUNDTRUTH_VERSION})",
                    gt.version
                ),
            ));
        }
        let range = crate::geometry::SCALE_RANGE_M;
        for o in &gt.objects {
            let bad = |reason: String| {
                crate::io::SequenceError::bad_file(path, format!("object {}: {reason}", o.id))
            };
            if o.world_from_object.to_isometry().is_none() {
                return Err(bad("world_from_object is not a finite rigid pose".into()));
            }
            if !(o.scale.is_finite() && range.contains(&o.scale)) {
                return Err(bad(format!(
                    "scale = {} is outside {:e}..={:e} m",
                    o.scale,
                    range.start(),
                    range.end()
                )));
            }
            if o.extents.iter().any(|e| !(e.is_finite() && *e >= 0.0)) {
                return Err(bad(format!(
                    "extents {:?} must be finite and non-negative",
                    o.extents
                )));
            }
        }
        Ok(gt)
    }
}
