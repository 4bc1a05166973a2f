//! The start shape of a track without a predicted latent: among the mean shape and the category's latent
//! prototypes ([`crate::shape::prototypes`]), the one that, placed at an orientation hypothesis and aligned
//! in position to the observed points, lies closest to them and least in what the cameras saw through.
//!
//! The hypotheses' positions come from the grid search against the mean shape, so a slim prototype scored
//! where the mean shape was placed loses to wider ones by its offset alone: each candidate is first
//! aligned by a few robust Gauss–Newton steps on the points' signed distances. Only its position moves:
//! the scale is the one measured from the points' extent, which every shape of the category shares
//! (each is normalized by its largest extent), and the orientation is the hypothesis's. Measured on the
//! development set's slimmest can, also aligning the scale let a slim prototype grow to match the width
//! of the visible side and reach below the table.

use nalgebra::{Matrix3, Point3, Vector3};

use crate::fit::optimize::FitView;
use crate::geometry::Similarity;
use crate::render::sampling::GridView;
use crate::segment::Plane;
use crate::shape::SdfGrid;

/// Gauss–Newton steps of the alignment.
pub const ALIGN_STEPS: usize = 6;
/// Residuals above this weigh less in the alignment (Huber) and are clipped in the score, metres: a stray
/// point or a part the shape cannot have does not decide the choice.
pub const RESIDUAL_CLIP_M: f64 = 0.02;
/// Surface samples of a candidate shape at most (evenly strided) for the free-space and support checks.
pub const SURFACE_SAMPLES: usize = 1024;
/// Levenberg damping of the alignment, relative to the mean diagonal of the normal matrix.
const DAMPING: f64 = 1e-2;

/// Mean clipped |signed distance| (metres) of `points` (world frame) to `shape` placed at
/// `world_from_object`.
pub fn clipped_distance(
    shape: &SdfGrid,
    points: &[Point3<f64>],
    world_from_object: &Similarity,
) -> f64 {
    if points.is_empty() {
        return f64::INFINITY;
    }
    let grid = GridView::new(shape);
    let s = world_from_object.scale;
    points
        .iter()
        .map(|p| {
            let o = world_from_object.inverse_transform_point(p);
            let cell = grid.locate_extrapolated([o.x, o.y, o.z]);
            (grid.value(&cell) * s).abs().min(RESIDUAL_CLIP_M)
        })
        .sum::<f64>()
        / points.len() as f64
}

/// `start` with its position aligned to `points` (world frame) by [`ALIGN_STEPS`] damped, Huber-weighted
/// Gauss–Newton steps on the residuals `s · SDF(o)`, and the aligned pose's [`clipped_distance`]. Steps
/// that do not lower that distance are not taken.
pub fn align_position(
    shape: &SdfGrid,
    points: &[Point3<f64>],
    start: &Similarity,
) -> (f64, Similarity) {
    let grid = GridView::new(shape);
    let mut pose = *start;
    let mut score = clipped_distance(shape, points, &pose);
    let huber = RESIDUAL_CLIP_M / 2.0;
    for _ in 0..ALIGN_STEPS {
        let r = pose.isometry.rotation;
        let s = pose.scale;
        let mut normal = Matrix3::<f64>::zeros();
        let mut rhs = Vector3::<f64>::zeros();
        for p in points {
            let o = pose.inverse_transform_point(p);
            let cell = grid.locate_extrapolated([o.x, o.y, o.z]);
            let (f, g_cell) = grid.value_and_gradient(&cell);
            let residual = s * f;
            // d(s·f)/dt = −R ∇f (∇f in normalized units: the scale cancels).
            let j = -(r * (Vector3::from(g_cell) * grid.inv_step));
            let w = if residual.abs() <= huber {
                1.0
            } else {
                huber / residual.abs()
            };
            normal += w * j * j.transpose();
            rhs -= w * residual * j;
        }
        let lambda = DAMPING * normal.trace() / 3.0;
        let Some(step) = (normal + Matrix3::identity() * lambda.max(1e-12))
            .cholesky()
            .map(|c| c.solve(&rhs))
        else {
            break;
        };
        let mut next = pose;
        next.isometry.translation.vector += step;
        let next_score = clipped_distance(shape, points, &next);
        // A step that does not lower the distance (or gives NaN) ends the alignment.
        if next_score.partial_cmp(&score) != Some(std::cmp::Ordering::Less) {
            break;
        }
        pose = next;
        score = next_score;
    }
    (score, pose)
}

/// Grid vertices of `shape` within half a cell of its `level` set (normalized object frame), evenly
/// strided to at most [`SURFACE_SAMPLES`].
pub fn surface_samples(shape: &SdfGrid, level: f64) -> Vec<Point3<f64>> {
    let r = shape.resolution();
    let step = 2.0 / (r as f64 - 1.0);
    let coordinate = |i: usize| -1.0 + i as f64 * step;
    let values = shape.values();
    let shell: Vec<usize> = (0..values.len())
        .filter(|&k| (values[k] as f64 - level).abs() <= step / 2.0)
        .collect();
    let stride = shell.len().div_ceil(SURFACE_SAMPLES).max(1);
    shell
        .into_iter()
        .step_by(stride)
        .map(|k| {
            Point3::new(
                coordinate(k / (r * r)),
                coordinate(k / r % r),
                coordinate(k % r),
            )
        })
        .collect()
}

/// How deep (metres, each clipped at [`RESIDUAL_CLIP_M`]) the surface samples (`samples`, normalized object
/// frame) placed at `world_from_object` lie where the views' cameras saw through, on average over samples
/// and views: a sample counts in a view when the frame's depth outside the object (`free_space`) at its
/// pixel lies more than `margin` behind it. Plus their mean depth below the `support` plane, when one is
/// known (the object may not reach into the table).
pub fn free_space_violation(
    samples: &[Point3<f64>],
    world_from_object: &Similarity,
    views: &[FitView],
    support: Option<&Plane>,
    margin: f64,
) -> f64 {
    if samples.is_empty() {
        return 0.0;
    }
    let world: Vec<Point3<f64>> = samples
        .iter()
        .map(|o| world_from_object.transform_point(o))
        .collect();
    let mut seen_through = 0.0;
    let mut counted = 0usize;
    for view in views {
        let Some(free) = &view.free_space else {
            continue;
        };
        counted += world.len();
        for p in &world {
            let c = view.camera_from_world * p;
            let Some(px) = view.camera.project(&c) else {
                continue;
            };
            let (u, v) = (px.x.round(), px.y.round());
            if u < 0.0 || v < 0.0 || u >= free.width as f64 || v >= free.height as f64 {
                continue;
            }
            let d = free.data[v as usize * free.width as usize + u as usize] as f64;
            if d > 0.0 && d - margin > c.z {
                seen_through += (d - margin - c.z).min(RESIDUAL_CLIP_M);
            }
        }
    }
    let free_space = if counted > 0 {
        seen_through / counted as f64
    } else {
        0.0
    };
    let below = support.map_or(0.0, |plane| {
        world
            .iter()
            .map(|p| (-plane.distance(p)).clamp(0.0, RESIDUAL_CLIP_M))
            .sum::<f64>()
            / world.len() as f64
    });
    free_space + below
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    /// A sphere of radius 0.5 (normalized units) as a 32³ grid.
    fn sphere() -> SdfGrid {
        let r = 32;
        let mut values = Vec::with_capacity(r * r * r);
        for i in 0..r {
            for j in 0..r {
                for k in 0..r {
                    let c = |v: usize| -1.0 + 2.0 * v as f64 / (r - 1) as f64;
                    let d = (c(i).powi(2) + c(j).powi(2) + c(k).powi(2)).sqrt() - 0.5;
                    values.push(d as f32);
                }
            }
        }
        SdfGrid::new(values).unwrap()
    }

    #[test]
    fn alignment_recovers_an_offset() {
        let shape = sphere();
        let truth = Similarity::new(
            Isometry3::from_parts(
                Translation3::new(0.3, -0.1, 0.8),
                UnitQuaternion::from_euler_angles(0.2, -0.4, 0.1),
            ),
            0.08,
        );
        // Points on one hemisphere only (the side a camera sees), radius 0.5 · 0.08 = 4 cm.
        let mut points = Vec::new();
        for a in 0..24 {
            for b in 0..12 {
                let (th, ph) = (a as f64 * 0.26, b as f64 * 0.13);
                let o = Point3::new(th.cos() * ph.sin(), th.sin() * ph.sin(), ph.cos()) * 0.5;
                points.push(truth.transform_point(&o));
            }
        }
        let mut start = truth;
        start.isometry.translation.vector += Vector3::new(0.012, -0.008, 0.01);
        let before = clipped_distance(&shape, &points, &start);
        let (after, aligned) = align_position(&shape, &points, &start);
        assert!(after < 0.1 * before, "{before} -> {after}");
        assert!(
            (aligned.isometry.translation.vector - truth.isometry.translation.vector).norm() < 2e-3
        );
        assert_eq!(aligned.scale, start.scale);
        assert_eq!(aligned.isometry.rotation, start.isometry.rotation);
    }
}
