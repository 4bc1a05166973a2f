//! The synthetic world: procedural category shapes, mesh → SDF conversion, and posed RGB-D sequences with
//! ground truth.

pub mod primitives;
pub mod shapes;

pub use shapes::ShapeFamily;
pub mod dataset;
pub mod distractors;
pub mod eval_shapes;
pub mod mesh_sdf;
pub mod multiview;
pub mod raycast;
pub mod scene;
pub mod sensor;
pub mod winding;
