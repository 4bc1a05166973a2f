//! The fitting losses of method §5.2 (depth) and §5.3 (SDF at observed points) with their gradients, the
//! free-space and support terms we add to them, and the per-view inlier fraction.

use nalgebra::Point3;
use rayon::prelude::*;

use crate::geometry::Similarity;
use crate::io::DepthImage;
use crate::render::sampling::{GridView, corner_weights};
use crate::render::{PoseAccumulator, PoseGradient, RenderError, Rendering, rotation_matrix};
use crate::shape::SdfGrid;

/// An observed pixel is an inlier when `|D − D̂| / D` is below this (method §5.2 step 4, `best_inlier_ratio`).
pub const INLIER_RELATIVE_DEPTH_ERROR: f64 = 0.03;

/// Observed points per parallel task of the SDF loss (fixed, so that sums do not depend on the thread count).
const POINTS_PER_TASK: usize = 1024;

/// Errors of the losses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LossError {
    /// The observed depth image and the rendering differ in size.
    #[error(
        "observed depth is {observed_width}x{observed_height} but the rendering is {rendered_width}x{rendered_height}"
    )]
    SizeMismatch {
        /// Observed width, pixels.
        observed_width: u32,
        /// Observed height, pixels.
        observed_height: u32,
        /// Rendered width, pixels.
        rendered_width: u32,
        /// Rendered height, pixels.
        rendered_height: u32,
    },
    /// An observed point is not finite.
    #[error("observed point {index} is not finite: {point:?}")]
    NonFinitePoint {
        /// Index in the point list.
        index: usize,
        /// The point, camera frame, metres.
        point: [f64; 3],
    },
    /// The SDF gradient buffer does not have R³ values.
    #[error("SDF gradient buffer has {found} values, the grid {expected}")]
    GradientBuffer {
        /// Grid value count.
        expected: usize,
        /// Buffer length.
        found: usize,
    },
    /// The pose cannot be used (non-finite, non-positive scale, non-unit quaternion).
    #[error(transparent)]
    Pose(#[from] RenderError),
}

/// The depth loss of one view (method §5.2): mean `|D̂ − D|` over the pixels where both the observed depth `D`
/// and the rendered depth `D̂` are positive.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthLoss {
    /// Mean absolute depth difference over the overlap, metres; 0 when the overlap is empty (the reference
    /// gives NaN there).
    pub loss: f64,
    /// Number of overlap pixels. 0 means no gradient: the caller should report the view as not overlapping.
    pub overlap: usize,
    /// `dL/dD̂` for every hit of the rendering, in [`Rendering::hits`] order (`sign(D̂ − D)/overlap` on overlap
    /// pixels, 0 elsewhere), per metre; pass it (times the loss weight) to [`Rendering::backward`].
    pub grad_depth: Vec<f64>,
}

fn check_size(rendering: &Rendering, observed: &DepthImage) -> Result<(), LossError> {
    if (observed.width, observed.height) != (rendering.depth.width, rendering.depth.height) {
        return Err(LossError::SizeMismatch {
            observed_width: observed.width,
            observed_height: observed.height,
            rendered_width: rendering.depth.width,
            rendered_height: rendering.depth.height,
        });
    }
    Ok(())
}

#[inline]
fn valid_depth(d: f32) -> bool {
    d > 0.0 && d.is_finite()
}

/// The valid depth of `image` (metres) at a rendered hit's pixel, if the hit has a depth and the pixel a
/// valid one.
#[inline]
fn depth_at_hit(image: &DepthImage, hit: &crate::render::Hit) -> Option<f64> {
    let d = image.data.get(hit.pixel as usize).copied().unwrap_or(0.0);
    (hit.depth > 0.0 && valid_depth(d)).then_some(d as f64)
}

/// The depth loss of method §5.2 and its gradient with respect to the rendered depths. `observed` is the view's
/// depth (metres, 0 = invalid; mask and far-field filtering already applied) of the rendering's size.
pub fn depth_loss(rendering: &Rendering, observed: &DepthImage) -> Result<DepthLoss, LossError> {
    check_size(rendering, observed)?;
    let hits = rendering.hits();
    let mut grad_depth = vec![0.0; hits.len()];
    let mut sum = 0.0;
    let mut overlap = 0usize;
    for (hit, g) in hits.iter().zip(grad_depth.iter_mut()) {
        if let Some(d) = depth_at_hit(observed, hit) {
            let diff = hit.depth - d;
            sum += diff.abs();
            overlap += 1;
            // d|x|/dx with 0 at x = 0, as torch does.
            *g = if diff > 0.0 {
                1.0
            } else if diff < 0.0 {
                -1.0
            } else {
                0.0
            };
        }
    }
    if overlap == 0 {
        return Ok(DepthLoss {
            loss: 0.0,
            overlap,
            grad_depth,
        });
    }
    let inv = 1.0 / overlap as f64;
    grad_depth.iter_mut().for_each(|g| *g *= inv);
    Ok(DepthLoss {
        loss: sum * inv,
        overlap,
        grad_depth,
    })
}

/// Observed depth farther than the rendered surface by more than this marks that surface as lying in
/// observed free space (Kinect-like noise, quantization and mixed edge pixels stay below it), metres.
pub const FREE_SPACE_MARGIN_M: f64 = 0.006;

/// Free-space depth of a void pixel (no depth came back and no instance is there, [`crate::map::void`]):
/// the ray is free as far as it goes, metres.
pub const VOID_DEPTH_M: f32 = 1.0e3;
/// What one rendered hit on a void pixel adds to the free-space loss before normalization, metres: its
/// excess is unbounded, so a fixed one (the gradient is that of every violating hit).
pub const VOID_EXCESS_M: f64 = 0.02;

/// The free-space term of one view (our addition to method §5.2): the camera saw *through* the place where
/// the object is rendered, so that surface is not there.
#[derive(Debug, Clone, PartialEq)]
pub struct FreeSpaceLoss {
    /// Sum over violating hits of `D − margin − D̂` divided by the normalizer, metres.
    pub loss: f64,
    /// Hits whose observed depth lies more than the margin behind the rendered depth.
    pub violations: usize,
    /// `dL/dD̂` per hit in [`Rendering::hits`] order: `−1/normalizer` on violating hits, 0 elsewhere.
    pub grad_depth: Vec<f64>,
}

/// The free-space hinge of one view: for every rendered hit whose pixel has a valid depth in `free_space`
/// (the frame's observed depth outside the object's own pixels, metres, 0 = unknown, [`VOID_DEPTH_M`] =
/// free as far as the ray goes) farther than the
/// rendered depth plus `margin`, the loss grows by the excess, pushing the surface back along the ray until
/// the ray misses. An unknown depth says nothing; an observed surface in front of the render (an occluder)
/// is not free space. Dividing by `normalizer` (the view's observed object pixels) makes one free-space
/// pixel weigh as much as one observed pixel of the depth loss.
pub fn free_space_loss(
    rendering: &Rendering,
    free_space: &DepthImage,
    normalizer: usize,
    margin: f64,
) -> Result<FreeSpaceLoss, LossError> {
    check_size(rendering, free_space)?;
    let hits = rendering.hits();
    let mut grad_depth = vec![0.0; hits.len()];
    let inv = 1.0 / normalizer.max(1) as f64;
    let mut sum = 0.0;
    let mut violations = 0usize;
    for (hit, g) in hits.iter().zip(grad_depth.iter_mut()) {
        if let Some(d) = depth_at_hit(free_space, hit) {
            let excess = if d >= VOID_DEPTH_M as f64 {
                VOID_EXCESS_M
            } else {
                d - margin - hit.depth
            };
            if excess > 0.0 {
                sum += excess;
                violations += 1;
                *g = -inv;
            }
        }
    }
    Ok(FreeSpaceLoss {
        loss: sum * inv,
        violations,
        grad_depth,
    })
}

/// Inlier statistics of one view (method §5.2 step 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct InlierCount {
    /// Observed valid pixels whose rendered depth is within [`INLIER_RELATIVE_DEPTH_ERROR`] of the observation
    /// (relative to the observation; pixels the rendering misses are outliers).
    pub inliers: usize,
    /// Observed valid pixels (D > 0).
    pub valid: usize,
}

impl InlierCount {
    /// `inliers / valid`, or `None` without valid pixels.
    pub fn fraction(&self) -> Option<f64> {
        (self.valid > 0).then(|| self.inliers as f64 / self.valid as f64)
    }
}

/// Counts the observed valid pixels with `|D − D̂| / D < INLIER_RELATIVE_DEPTH_ERROR` (the per-view report).
pub fn inlier_count(
    rendering: &Rendering,
    observed: &DepthImage,
) -> Result<InlierCount, LossError> {
    check_size(rendering, observed)?;
    let mut count = InlierCount::default();
    for (&d, &rendered) in observed.data.iter().zip(&rendering.depth.data) {
        if valid_depth(d) {
            count.valid += 1;
            let d = d as f64;
            if ((d - rendered as f64) / d).abs() < INLIER_RELATIVE_DEPTH_ERROR {
                count.inliers += 1;
            }
        }
    }
    Ok(count)
}

/// The SDF loss of one view (method §5.3): mean over observed points of `|s · SDF(o)|`, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct SdfLoss {
    /// Mean absolute metric SDF over all points (points outside the grid count as 0), metres; 0 without
    /// points.
    pub loss: f64,
    /// Number of observed points (the mean's denominator).
    pub points: usize,
    /// Points inside the grid (the only ones with a gradient).
    pub inside: usize,
    /// Gradient of `weight · loss` with respect to `camera_from_object` (camera frame).
    pub pose: PoseGradient,
}

/// The SDF loss (method §5.3) with its gradient: observed points in the camera frame (OpenCV optical, metres)
/// map to the object frame as `o = Rᵀ(x − p)/s`; the loss is the mean of `|s · trilinear(o)|`, with value 0
/// and no gradient for points outside the grid. Returns the loss with its pose gradient and the dense SDF
/// gradient (R³ values, `[x][y][z]` C order).
pub fn sdf_loss(
    sdf: &SdfGrid,
    points_camera: &[Point3<f64>],
    camera_from_object: &Similarity,
) -> Result<(SdfLoss, Vec<f32>), LossError> {
    let mut grad_sdf = vec![0.0f32; sdf.values().len()];
    let loss = accumulate_sdf_loss(sdf, points_camera, camera_from_object, 1.0, &mut grad_sdf)?;
    Ok((loss, grad_sdf))
}

/// Like [`sdf_loss`] for a weighted term `weight · L`: adds `weight · dL/dsdf` into `grad_sdf` and returns the
/// (unweighted) loss with the pose gradient of `weight · L`.
pub fn accumulate_sdf_loss(
    sdf: &SdfGrid,
    points_camera: &[Point3<f64>],
    camera_from_object: &Similarity,
    weight: f64,
    grad_sdf: &mut [f32],
) -> Result<SdfLoss, LossError> {
    accumulate_sdf_loss_with(
        sdf,
        points_camera,
        camera_from_object,
        weight,
        OutsidePoints::Ignored,
        grad_sdf,
    )
}

/// [`accumulate_sdf_loss`] with a choice of what points outside the grid do ([`OutsidePoints`]); the
/// loss's mean then includes them when they pull the pose.
pub fn accumulate_sdf_loss_with(
    sdf: &SdfGrid,
    points_camera: &[Point3<f64>],
    camera_from_object: &Similarity,
    weight: f64,
    outside: OutsidePoints,
    grad_sdf: &mut [f32],
) -> Result<SdfLoss, LossError> {
    crate::render::validate_pose(camera_from_object)?;
    if grad_sdf.len() != sdf.values().len() {
        return Err(LossError::GradientBuffer {
            expected: sdf.values().len(),
            found: grad_sdf.len(),
        });
    }
    if let Some(index) = points_camera
        .iter()
        .position(|p| !p.coords.iter().all(|v| v.is_finite()))
    {
        let p = points_camera[index];
        return Err(LossError::NonFinitePoint {
            index,
            point: [p.x, p.y, p.z],
        });
    }
    if points_camera.is_empty() {
        return Ok(SdfLoss {
            loss: 0.0,
            points: 0,
            inside: 0,
            pose: PoseGradient::default(),
        });
    }
    // dL/d(metric value) = sign(value) · weight / N.
    let coef = weight / points_camera.len() as f64;
    let samples = accumulate_sdf_samples(
        sdf,
        points_camera,
        camera_from_object,
        0.0,
        outside,
        |metric| {
            let sign = if metric > 0.0 {
                1.0
            } else if metric < 0.0 {
                -1.0
            } else {
                0.0
            };
            (metric.abs(), sign * coef)
        },
        grad_sdf,
    );
    let (sum, inside, pose) = (samples.sum, samples.inside, samples.pose);
    Ok(SdfLoss {
        loss: sum / points_camera.len() as f64,
        points: points_camera.len(),
        inside,
        pose,
    })
}

/// What the SDF loss does with observed points outside the SDF grid's cube.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OutsidePoints {
    /// They contribute nothing (method §5.3).
    #[default]
    Ignored,
    /// Their SDF is extrapolated linearly from the nearest boundary cell, and their derivative reaches
    /// only the pose and scale: an object fitted too small, whose cube leaves observed surface out, grows
    /// or moves to take it in instead of bending its shape at the cube's border (our addition).
    PullPose,
}

/// What [`accumulate_sdf_samples`] sums.
pub(crate) struct SdfSamples {
    /// Sum of the per-sample loss values.
    pub sum: f64,
    /// Samples inside the grid.
    pub inside: usize,
    /// Pose gradient of the summed loss derivatives, in the frame of the points.
    pub pose: PoseGradient,
}

/// Samples the metric distance `s · (SDF(o) − level)` to the level set `level` (normalized units; 0 is the
/// zero level) at points given in a target frame (`o = Rᵀ(x − p)/s` through `target_from_object`), and for
/// each sample inside the grid calls `per_sample(metric)`, which returns the sample's loss value and
/// `dL/d(metric)`; the derivatives are scattered into `grad_sdf` and chained to the pose. Points outside
/// the grid contribute nothing, unless `outside` is [`OutsidePoints::PullPose`]: then their SDF is
/// extrapolated linearly from the nearest boundary cell and their derivative reaches the pose only. Inputs
/// must be validated by the caller.
pub(crate) fn accumulate_sdf_samples(
    sdf: &SdfGrid,
    points: &[Point3<f64>],
    target_from_object: &Similarity,
    level: f64,
    outside: OutsidePoints,
    per_sample: impl Fn(f64) -> (f64, f64) + Sync,
    grad_sdf: &mut [f32],
) -> SdfSamples {
    let q = target_from_object.isometry.rotation;
    let r = rotation_matrix(&q);
    let grid = GridView::new(sdf);
    let rt = r.transpose();
    let p = target_from_object.isometry.translation.vector;
    let scale = target_from_object.scale;
    let inv_step = grid.inv_step;

    struct Part {
        acc: PoseAccumulator,
        sum: f64,
        inside: usize,
        /// Corner-000 index and the 8 weighted contributions to the SDF gradient, per point with a gradient.
        scatter: Vec<(u32, [f32; 8])>,
    }
    let per_sample = &per_sample;
    let parts: Vec<Part> = points
        .par_chunks(POINTS_PER_TASK)
        .map(|points| {
            let mut part = Part {
                acc: PoseAccumulator::default(),
                sum: 0.0,
                inside: 0,
                scatter: Vec::with_capacity(points.len()),
            };
            for x in points {
                let v = x.coords - p;
                let o = rt * v;
                let n = [o.x / scale, o.y / scale, o.z / scale];
                let (cell, inside) = match grid.locate_inside(n) {
                    Some(cell) => (cell, true),
                    None if outside == OutsidePoints::PullPose => {
                        (grid.locate_extrapolated(n), false)
                    }
                    None => continue,
                };
                let (value, grad_c) = grid.value_and_gradient(&cell);
                let value = value - level;
                let (loss, g) = per_sample(value * scale);
                part.sum += loss;
                part.inside += usize::from(inside);
                if g != 0.0 {
                    let grad_n = [
                        grad_c[0] * inv_step,
                        grad_c[1] * inv_step,
                        grad_c[2] * inv_step,
                    ];
                    part.acc.add(g, value, grad_n, n, [v.x, v.y, v.z]);
                }
                // A point outside the cube moves the pose only; the shape is not bent at the border.
                if g != 0.0 && inside {
                    let coef = g * scale;
                    part.scatter.push((
                        cell.base,
                        corner_weights(cell.frac).map(|w| (coef * w) as f32),
                    ));
                }
            }
            part
        })
        .collect();

    let mut acc = PoseAccumulator::default();
    let mut sum = 0.0;
    let mut inside = 0;
    let offsets = grid.corner_offsets();
    for part in &parts {
        acc = acc.merge(&part.acc);
        sum += part.sum;
        inside += part.inside;
        for (base, contributions) in &part.scatter {
            let base = *base as usize;
            for (offset, c) in offsets.iter().zip(contributions) {
                if let Some(slot) = grad_sdf.get_mut(base + offset) {
                    *slot += c;
                }
            }
        }
    }
    SdfSamples {
        sum,
        inside,
        pose: acc.finish(&q, &r),
    }
}
