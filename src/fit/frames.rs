//! Multi-view chain rule: each view renders `camera_from_object = camera_from_world ∘ world_from_object`, while
//! the optimizer's variables are the world-frame pose.

use nalgebra::{Isometry3, Quaternion};

use crate::geometry::Similarity;
use crate::render::PoseGradient;

/// The pose a view renders: `camera_from_world ∘ world_from_object` (scale unchanged).
pub fn camera_from_object(
    camera_from_world: &Isometry3<f64>,
    world_from_object: &Similarity,
) -> Similarity {
    world_from_object.premultiply(camera_from_world)
}

/// Maps a gradient with respect to `camera_from_object` (p_c, q_c, s) to one with respect to
/// `world_from_object` (p_w, q_w, s), given the view's `camera_from_world`.
///
/// `p_c = R_cw p_w + t_cw` gives `dL/dp_w = R_cwᵀ dL/dp_c`; `q_c = q_cw ⊗ q_w` gives
/// `dL/dq_w = L(q_cw)ᵀ dL/dq_c = q_cw* ⊗ dL/dq_c` (L = left-multiplication matrix, whose transpose is that of the
/// conjugate). The result stays orthogonal to `q_w`. Gradients of several views add after this mapping.
pub fn pose_gradient_to_world(
    gradient_camera: &PoseGradient,
    camera_from_world: &Isometry3<f64>,
) -> PoseGradient {
    let rotation = camera_from_world.rotation;
    let position = rotation.inverse_transform_vector(&gradient_camera.position);
    let orientation =
        (rotation.conjugate().into_inner() * Quaternion::from(gradient_camera.orientation)).coords;
    PoseGradient {
        position,
        orientation,
        scale: gradient_camera.scale,
    }
}
