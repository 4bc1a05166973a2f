//! Differentiable sphere-tracing depth renderer of an SDF grid (method §4), in the OpenCV optical camera frame.
//!
//! Forward ([`render_depth`]): per pixel, a ray `d = normalize((u−cx)/fx, (v−cy)/fy, 1)` is clipped to the
//! object's cube (slab test), then sphere-traced in object coordinates until the metric SDF drops below
//! `threshold · t` (a threshold relative to the ray parameter). The depth is `t · d.z`.
//!
//! Speed without changing a single hit: rays are culled and cut short where no step can hit (a box around
//! the grid vertices whose value is below the largest possible `threshold · t / s`, see `culling.rs`), only
//! the pixels inside that box's projected bounding rectangle are set up, and 8 rays are traced interleaved
//! per task so that their dependency chains overlap. Hits, their `t` and step counts equal the plain
//! per-pixel loop of method §4.1 (tested).
//!
//! Backward ([`Rendering::backward`]): the reference's analytic first-order approximation (method §4.2). The hit
//! parameter `t` is a constant and the depth derivative is that of one more sphere-tracing step at the hit
//! point, `∂D/∂θ = d.z · ∂(s · SDF(x_hit; θ))/∂θ`. Misses contribute nothing.
//!
//! The reference implementation works in the OpenGL camera frame; the math here is the same after the flips of
//! [`crate::geometry::opengl`] (reference camera `cx = 320` with pixel centre 0.5 is `cx = 319.5` here).

mod backward;
mod culling;
mod gradients;
pub(crate) mod sampling;
mod trace;

pub use gradients::{ObjectGradients, PoseGradient};
pub(crate) use gradients::{PoseAccumulator, rotation_matrix};
pub use trace::{Hit, PixelBox, PreparedGrid, Rendering, render_depth};

/// Most sphere-tracing steps per ray. The reference has no cap; this only guards against hangs on degenerate
/// fields (e.g. a field that is almost zero but positive far from the surface). Capped rays count as misses
/// and are reported in [`Rendering::capped_rays`].
pub const MAX_TRACE_STEPS: u32 = 1000;

/// Options of the renderer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RenderOptions {
    /// Reproduce the original CUDA kernel's SDF-gradient corner weights (method §4.2 table: corners 000–100
    /// receive the next corner's weight) instead of the correct trilinear weights. Only the SDF gradient is
    /// affected; pose and scale gradients are the same either way. Off by default.
    pub cuda_sdf_gradient_bug: bool,
}

/// Errors of the renderer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// The camera has a zero size, non-positive focal lengths or non-finite intrinsics.
    #[error(
        "invalid camera intrinsics {0:?}: size and focal lengths must be positive and finite, at most 2³² pixels"
    )]
    InvalidCamera(crate::geometry::PinholeCamera),
    /// The `camera_from_object` similarity cannot be rendered.
    #[error("invalid camera_from_object pose: {0}")]
    InvalidPose(String),
    /// The relative hit threshold is negative or not finite.
    #[error(
        "invalid render threshold {0}: it must be finite and ≥ 0 (relative to the ray parameter)"
    )]
    InvalidThreshold(f64),
    /// The backward pass got a per-hit gradient of the wrong length.
    #[error("depth gradient has {found} values but the rendering has {expected} hit pixels")]
    GradientLength {
        /// Number of hit pixels.
        expected: usize,
        /// Number of gradient values given.
        found: usize,
    },
    /// The backward pass got a different SDF resolution or camera size than the forward pass.
    #[error("backward inputs do not match the rendering: {0}")]
    Mismatch(String),
}

/// Checks that the camera is usable and the similarity is finite with a positive scale.
pub(crate) fn validate_inputs(
    camera: &crate::geometry::PinholeCamera,
    camera_from_object: &crate::geometry::Similarity,
) -> Result<(), RenderError> {
    // Hit pixels are indexed with u32.
    if !camera.is_valid() || camera.pixel_count() > u32::MAX as usize {
        return Err(RenderError::InvalidCamera(*camera));
    }
    validate_pose(camera_from_object)
}

/// Checks that a similarity is finite, with a positive scale and a unit quaternion.
pub(crate) fn validate_pose(
    camera_from_object: &crate::geometry::Similarity,
) -> Result<(), RenderError> {
    let s = camera_from_object.scale;
    if !(s.is_finite() && s > 0.0) {
        return Err(RenderError::InvalidPose(format!(
            "scale {s} must be finite and positive"
        )));
    }
    let t = camera_from_object.isometry.translation.vector;
    if !t.iter().all(|v| v.is_finite()) {
        return Err(RenderError::InvalidPose(format!(
            "translation {:?} is not finite",
            t.as_slice()
        )));
    }
    let q = camera_from_object.isometry.rotation.coords;
    if !q.iter().all(|v| v.is_finite()) || (q.norm() - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
        return Err(RenderError::InvalidPose(format!(
            "rotation quaternion {:?} (xyzw) is not a finite unit quaternion",
            q.as_slice()
        )));
    }
    Ok(())
}

/// Largest deviation of `|q|` from 1 accepted for a rotation (the formulas assume unit norm).
const UNIT_QUATERNION_TOLERANCE: f64 = 1e-6;
