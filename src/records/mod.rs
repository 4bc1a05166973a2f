//! The file records the tool writes and reads back: `scene.json` (a map run's objects, what `eval` reads)
//! and `groundtruth.json` (synthetic scenes' objects), with the pose record both use. A leaf of the crate:
//! plain serde types with their validation, so that every stage can name them without depending on the
//! stage that writes them.

pub mod groundtruth;
pub mod scene;

pub use groundtruth::{GROUNDTRUTH_VERSION, GroundTruth, GroundTruthObject, PoseRecord};
pub use scene::{SCENE_SCHEMA, SCENE_VERSION, SceneFile, SceneObject};
