//! The training-free initializer: for a category that has a VAE but no initialization network. Every cell
//! of the SO(3) grid is scored by the SDF loss of the view's points against the decoded mean shape, with the
//! position taken from the point centroid pushed back along the viewing ray by the expected half-depth and
//! the scale from the category prior; a softmax over the negative losses is the grid probability.
//!
//! Status: the position lands within 2 cm of the truth in the tests, but the heading of an asymmetric object
//! from one view of the mean shape is often wrong (a mug whose handle faces the camera scored 80–95° off):
//! the mapping stage combines it with the other views and the joint fit.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use rayon::prelude::*;

use crate::geometry::{Similarity, So3Grid};
use crate::shape::SdfGrid;

/// Points scored per cell (uniform subsample of the view's points).
pub const SCORED_POINTS: usize = 400;
/// The centroid of the visible surface lies in front of the object centre by about half the object's depth:
/// these fractions of the SDF scale are tried along the viewing ray, per cell.
pub const PUSH_BACK_FRACTIONS: [f64; 3] = [0.25, 0.5, 0.75];
/// Softmax temperature of the negative mean |SDF| losses, metres.
pub const TEMPERATURE_M: f64 = 0.002;

/// One view's estimate, in the camera frame (OpenCV optical).
#[derive(Debug, Clone)]
pub struct ViewEstimate {
    /// Pose and scale of the normalized SDF frame in the camera (scale = half the cube side, metres).
    pub camera_from_object: Similarity,
    /// Probability of each SO(3) grid cell.
    pub probabilities: Vec<f64>,
    /// Index of the most probable cell.
    pub best_cell: usize,
    /// Its probability (the best-view criterion).
    pub peak: f64,
    /// Mean |SDF| of the points at the best cell, metres.
    pub best_loss_m: f64,
    /// Best position of every cell (camera frame, metres): the centroid pushed back along the ray.
    pub positions: Vec<Point3<f64>>,
    /// Whether cell rotations are object → OpenGL camera (the network's cells) rather than object →
    /// OpenCV camera (the grid search's).
    pub opengl_cells: bool,
}

impl ViewEstimate {
    /// `camera_from_object` rotation (OpenCV camera frame) of cell `cell`.
    pub fn cell_rotation(&self, grid: &So3Grid, cell: usize) -> UnitQuaternion<f64> {
        if self.opengl_cells {
            crate::geometry::opengl::cv_from_gl_rotation() * grid.quaternion(cell)
        } else {
            grid.quaternion(cell)
        }
    }
}

/// Errors of the grid search.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridSearchError {
    /// No points.
    #[error("the view has no points to initialize from")]
    NoPoints,
    /// Bad scale prior.
    #[error("the scale prior {0} m is not positive")]
    Scale(f64),
}

/// Scores every cell of `grid` for the view's points (camera frame, metres) against `mean_shape` at scale
/// `scale_m`. `prior`, if given, multiplies the probabilities (e.g. an upright prior) before normalizing.
pub fn initialize_view(
    points: &[Point3<f64>],
    mean_shape: &SdfGrid,
    scale_m: f64,
    grid: &So3Grid,
    prior: Option<&[f64]>,
) -> Result<ViewEstimate, GridSearchError> {
    if points.is_empty() {
        return Err(GridSearchError::NoPoints);
    }
    if !(scale_m > 0.0 && scale_m.is_finite()) {
        return Err(GridSearchError::Scale(scale_m));
    }
    let step = (points.len() as f64 / SCORED_POINTS as f64).max(1.0);
    let sample: Vec<Point3<f64>> = (0..points.len().min(SCORED_POINTS))
        .map(|i| points[(i as f64 * step) as usize])
        .collect();
    let centroid = Point3::from(
        points
            .iter()
            .fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords)
            / points.len() as f64,
    );
    let ray = centroid
        .coords
        .try_normalize(1e-12)
        .unwrap_or_else(nalgebra::Vector3::z);
    let score = |q: &UnitQuaternion<f64>, position: &Point3<f64>| -> f64 {
        let inv = q.inverse();
        let total: f64 = sample
            .iter()
            .map(|p| {
                let o = inv * (p - position) / scale_m;
                // Extrapolated outside the grid, so points outside the cube are penalized, not ignored.
                (mean_shape.sample_extrapolated(&Point3::from(o)).value * scale_m).abs()
            })
            .sum();
        total / sample.len() as f64
    };
    let candidates: Vec<Point3<f64>> = PUSH_BACK_FRACTIONS
        .iter()
        .map(|f| centroid + ray * (f * scale_m))
        .collect();
    let (losses, positions): (Vec<f64>, Vec<Point3<f64>>) =
        grid.quaternions()
            .par_iter()
            .map(|q| {
                candidates.iter().map(|c| (score(q, c), *c)).fold(
                    (f64::INFINITY, centroid),
                    |a, b| if b.0 < a.0 { b } else { a },
                )
            })
            .unzip();
    let best_loss = losses.iter().cloned().fold(f64::INFINITY, f64::min);
    let mut probabilities: Vec<f64> = losses
        .iter()
        .map(|l| (-(l - best_loss) / TEMPERATURE_M).exp())
        .collect();
    if let Some(prior) = prior {
        for (p, w) in probabilities.iter_mut().zip(prior) {
            *p *= w.max(0.0);
        }
    }
    let sum: f64 = probabilities.iter().sum();
    if sum > 0.0 {
        for p in &mut probabilities {
            *p /= sum;
        }
    }
    let (best_cell, peak) = probabilities
        .iter()
        .enumerate()
        .fold((0, 0.0), |b, (i, &p)| if p > b.1 { (i, p) } else { b });
    let rotation: UnitQuaternion<f64> = grid.quaternion(best_cell);
    Ok(ViewEstimate {
        camera_from_object: Similarity::new(
            Isometry3::from_parts(Translation3::from(positions[best_cell].coords), rotation),
            scale_m,
        ),
        probabilities,
        best_cell,
        peak,
        best_loss_m: losses[best_cell],
        positions,
        opengl_cells: false,
    })
}
