//! `scene.json`: the fitted objects of a map in the world frame, machine-readable and versioned. `sdfest
//! eval` reads it; evaluation scripts can too.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::records::groundtruth::PoseRecord;

/// Schema identifier written in every file.
pub const SCENE_SCHEMA: &str = "sdfest.scene";
/// Schema version this build writes and reads.
pub const SCENE_VERSION: u32 = 1;

/// Residuals of one view at the final fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewResidualRecord {
    /// Frame index (0-based, among the posed frames of the recording).
    pub frame: usize,
    /// Depth L1 over the pixels valid in both the observed and the rendered depth, metres.
    pub depth_loss_m: f64,
    /// Mean |SDF| of the observed points, metres.
    pub sdf_loss_m: f64,
    /// Fraction of observed pixels with |D − D̂|/D < 0.03.
    pub inlier_fraction: Option<f64>,
    /// Rendered pixels lying more than the free-space margin in front of the observed depth (the camera
    /// saw through them), per observed object pixel.
    #[serde(default)]
    pub free_space_fraction: f64,
    /// Whether the view was dropped as an outlier before the final refinement.
    pub dropped: bool,
}

/// A plane in files.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlaneRecord {
    /// Unit normal.
    pub normal: [f64; 3],
    /// Offset along the normal, metres.
    pub offset_m: f64,
}

/// How the track was initialized.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InitRecord {
    /// Initializer (`grid_search` or `network`).
    pub method: String,
    /// Frame of the view that seeded the track.
    pub seed_frame: usize,
    /// Peak SO(3)-grid probability of that view.
    pub peak_probability: f64,
    /// Orientation hypotheses refined by a short fit.
    pub hypotheses: usize,
    /// Index (in the category's prototype file) of the latent prototype the fit started from, when one
    /// explained the points better than the seed's latent; absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_prototype: Option<usize>,
}

/// Wall time spent on one object, seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ObjectTimings {
    /// Initialization (grid scores and hypotheses).
    pub init_s: f64,
    /// Joint optimization (all passes).
    pub fit_s: f64,
}

/// One fitted object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneObject {
    /// Track id (0-based).
    pub track_id: usize,
    /// Category name.
    pub category: String,
    /// Pose of the object's canonical frame (y up, centred on the SDF grid) in the world, metres.
    pub world_from_object: PoseRecord,
    /// SDF scale: half the side of the normalized SDF cube, metres.
    pub scale_m: f64,
    /// Latent shape code of the category's VAE.
    pub latent: Vec<f32>,
    /// Log ratio of height (object +y) to width that the decoded latent is stretched by (0: the latent's
    /// own shape; absent in files from before the aspect was fitted).
    #[serde(default)]
    pub log_aspect: f64,
    /// Size of the fitted mesh's bounding box in the object frame (x, y, z), metres.
    pub extents_m: [f64; 3],
    /// The fitted mesh (OBJ, object frame, metres), relative to the scene file's folder.
    pub mesh: Option<String>,
    /// Fit quality in [0, 1]: the mean inlier fraction of the views used.
    pub score: f64,
    /// Mean (1 − inlier fraction + free-space fraction) + mean |SDF| / 1 cm of the views used (lower is
    /// better).
    pub normalized_residual: f64,
    /// When the category was chosen by fitting every model: each category tried and its normalized
    /// residual.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub category_residuals: Vec<(String, f64)>,
    /// The objectness classifier's class probabilities (six categories and `none`, mean over the views),
    /// for tracks it judged (those without a recorded category).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class_probabilities: Option<std::collections::BTreeMap<String, f64>>,
    /// Frames of the views used in the final fit.
    pub views_used: Vec<usize>,
    /// Per-view residuals of all selected views (dropped ones included, marked).
    pub residuals: Vec<ViewResidualRecord>,
    /// Weighted total loss of the last iteration.
    pub final_loss: f64,
    /// Distance from the object's lowest surface point to the support plane it rests on (negative: below
    /// it), metres; `None` when it does not rest on the support. The fit pulls it to 0, so
    /// `world_from_object` is the pose the simulator files get.
    #[serde(default)]
    pub support_gap_m: Option<f64>,
    /// Initialization.
    pub init: InitRecord,
    /// Time spent.
    pub timings: ObjectTimings,
}

/// A track that produced no object, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkippedTrack {
    /// Track id.
    pub track_id: usize,
    /// Category, if known.
    pub category: Option<String>,
    /// Why it was left out.
    pub reason: String,
    /// The objectness classifier's class probabilities, when it judged the track.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class_probabilities: Option<std::collections::BTreeMap<String, f64>>,
    /// Centroid of the track's points in the world frame, metres (where the thing that was left out is).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centroid_m: Option<[f64; 3]>,
}

/// Wall time per pipeline stage, seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageTimings {
    /// Reading frames and detecting objects.
    pub detect_s: f64,
    /// Associating detections into tracks (inside the detection loop; the merge at the end).
    pub track_s: f64,
    /// Initialization of all tracks.
    pub init_s: f64,
    /// Joint optimization of all tracks.
    pub fit_s: f64,
    /// Meshing and export.
    pub export_s: f64,
}

/// `scene.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneFile {
    /// Always [`SCENE_SCHEMA`].
    pub schema: String,
    /// Always [`SCENE_VERSION`] for files this build writes.
    pub version: u32,
    /// The recording mapped.
    pub source: String,
    /// Frames read (posed frames, after the stride).
    pub frames: usize,
    /// Unit up direction of the world (the support-plane normal), if found.
    pub up: Option<[f64; 3]>,
    /// The support plane `normal · x = offset` in the world (unit normal pointing up), if found.
    pub support_plane: Option<PlaneRecord>,
    /// Fitted objects.
    pub objects: Vec<SceneObject>,
    /// Tracks left out (diverged, empty mesh, ...).
    pub skipped: Vec<SkippedTrack>,
    /// What the run dropped or could not use (frames without a pose, detections without mask pixels, ...),
    /// each with a count and the first few frames.
    #[serde(default)]
    pub warnings: Vec<String>,
    /// Time per stage.
    pub timings: StageTimings,
}

pub use crate::geometry::SCALE_RANGE_M;
/// Largest |log_aspect| accepted in a scene file (the fit itself stays within ±0.405).
const MAX_LOG_ASPECT_RECORD: f64 = 1.0;

/// Longest latent code accepted in a scene file (the SDFEst VAE uses 8).
pub const MAX_LATENT_SIZE: usize = 1024;

/// Errors reading `scene.json`.
#[derive(Debug, thiserror::Error)]
pub enum SceneFileError {
    /// The file cannot be read.
    #[error("cannot read {}: {cause}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// Cause.
        cause: std::io::Error,
    },
    /// Not a valid scene file.
    #[error("{}: {reason}", path.display())]
    Invalid {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
    },
}

impl SceneFile {
    /// Reads and validates a `scene.json`.
    pub fn read(path: &Path) -> Result<Self, SceneFileError> {
        let text = std::fs::read_to_string(path).map_err(|cause| SceneFileError::Io {
            path: path.to_path_buf(),
            cause,
        })?;
        let invalid = |reason: String| SceneFileError::Invalid {
            path: path.to_path_buf(),
            reason,
        };
        let scene: SceneFile =
            serde_json::from_str(&text).map_err(|e| invalid(format!("not a scene file: {e}")))?;
        if scene.schema != SCENE_SCHEMA {
            return Err(invalid(format!(
                "schema '{}' (expected '{SCENE_SCHEMA}')",
                scene.schema
            )));
        }
        if scene.version != SCENE_VERSION {
            return Err(invalid(format!(
                "version {} (this build reads {SCENE_VERSION})",
                scene.version
            )));
        }
        let mut latent_sizes = std::collections::BTreeMap::new();
        for o in &scene.objects {
            let object = format!("object {} ({})", o.track_id, o.category);
            if o.world_from_object.to_isometry().is_none() {
                return Err(invalid(format!(
                    "{object}: world_from_object is not a finite rigid pose"
                )));
            }
            if !(o.scale_m.is_finite() && SCALE_RANGE_M.contains(&o.scale_m)) {
                return Err(invalid(format!(
                    "{object}: scale_m = {} is outside {:e}..={:e} m",
                    o.scale_m,
                    SCALE_RANGE_M.start(),
                    SCALE_RANGE_M.end()
                )));
            }
            if o.latent.is_empty()
                || o.latent.len() > MAX_LATENT_SIZE
                || o.latent.iter().any(|v| !v.is_finite())
            {
                return Err(invalid(format!(
                    "{object}: latent must be 1..={MAX_LATENT_SIZE} finite numbers, got {}",
                    o.latent.len()
                )));
            }
            if !(o.log_aspect.is_finite() && o.log_aspect.abs() <= MAX_LOG_ASPECT_RECORD) {
                return Err(invalid(format!(
                    "{object}: log_aspect = {} is not a finite number within ±{MAX_LOG_ASPECT_RECORD}",
                    o.log_aspect
                )));
            }
            let first = *latent_sizes
                .entry(o.category.as_str())
                .or_insert(o.latent.len());
            if first != o.latent.len() {
                return Err(invalid(format!(
                    "{object}: latent has {} values, another {} object has {first}",
                    o.latent.len(),
                    o.category
                )));
            }
        }
        Ok(scene)
    }

    /// Serializes to pretty JSON.
    pub fn to_json(&self) -> String {
        // Plain data with finite floats: serialization cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}
