//! Fitting an object's pose, scale and shape to observed depth: the losses of method §5.2–5.3 with their
//! gradients, the free-space and support terms, and the chain rule from per-view camera-frame gradients to world-frame parameters.

mod frames;
pub mod losses;

pub use frames::{camera_from_object, pose_gradient_to_world};
pub use losses::{
    DepthLoss, FREE_SPACE_MARGIN_M, FreeSpaceLoss, INLIER_RELATIVE_DEPTH_ERROR, InlierCount,
    LossError, OutsidePoints, SdfLoss, accumulate_sdf_loss, accumulate_sdf_loss_with, depth_loss,
    free_space_loss, inlier_count, sdf_loss,
};
pub mod optimize;
pub mod pyramid;
pub mod support;
pub mod upright;
