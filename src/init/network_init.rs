//! The learned initializer (SPEC §5.2 `_nn_init`): one view's points through the initialization network in
//! eval mode. The points are moved to the OpenGL camera frame the network was trained in and centred; the
//! predicted position is relative to the centroid; the orientation logits become a probability per SO(3)
//! grid cell (softmax, times an optional prior, L1-normalized). Everything returned is in the OpenCV camera
//! frame of the view.
//!
//! The network was trained on sets of [`InitModel::points`] points; a view with more points is subsampled
//! to that count (evenly, deterministically) because the max-pooled features grow with the set size. The
//! original feeds all points at inference.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};

use super::grid_search::ViewEstimate;
use crate::geometry::opengl::cv_from_gl_rotation;
use crate::geometry::{Similarity, So3Grid};
use crate::train::init::InitModel;

/// Smallest scale the network may predict before it is replaced by the fallback, metres (its output is
/// unconstrained and can be negative).
pub const MIN_NETWORK_SCALE_M: f64 = 0.005;

/// Errors of the learned initializer.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NetworkInitError {
    /// No points.
    #[error("the view has no points to initialize from")]
    NoPoints,
    /// The network and the grid disagree on the number of cells.
    #[error("the network has {network} orientation logits but the grid has {grid} cells")]
    Cells {
        /// Logits of the network.
        network: usize,
        /// Cells of the grid.
        grid: usize,
    },
    /// The forward pass failed.
    #[error("initialization network: {0}")]
    Network(String),
}

/// One view's estimate by the network: the grid-cell probabilities and pose (as the grid search gives
/// them), plus the predicted latent and scale.
#[derive(Debug, Clone)]
pub struct NetworkEstimate {
    /// Probabilities, best cell and pose in the camera frame (OpenCV); the cells are rotations of the
    /// object in the *OpenGL* camera frame (see [`ViewEstimate::cell_rotation`]).
    pub estimate: ViewEstimate,
    /// Predicted latent shape.
    pub latent: [f32; 8],
    /// Predicted scale (half the SDF cube side), metres, before any fallback.
    pub raw_scale_m: f64,
}

/// Runs the network on one view. `points`: the view's points, OpenCV camera frame, metres. `prior` (one
/// weight per cell, in the network's OpenGL-camera cell frame) multiplies the probabilities.
/// `fallback_scale_m` replaces a predicted scale below [`MIN_NETWORK_SCALE_M`].
pub fn network_view_estimate(
    model: &InitModel,
    points: &[Point3<f64>],
    grid: &So3Grid,
    prior: Option<&[f64]>,
    fallback_scale_m: f64,
) -> Result<NetworkEstimate, NetworkInitError> {
    if points.is_empty() {
        return Err(NetworkInitError::NoPoints);
    }
    let cells = model.net.config().cells;
    if cells != grid.len() {
        return Err(NetworkInitError::Cells {
            network: cells,
            grid: grid.len(),
        });
    }
    let n = points.len().min(model.points.max(1));
    let step = points.len() as f64 / n as f64;
    let chosen: Vec<Point3<f64>> = (0..n).map(|i| points[(i as f64 * step) as usize]).collect();
    // OpenGL camera frame: (x, −y, −z).
    let gl: Vec<[f64; 3]> = chosen.iter().map(|p| [p.x, -p.y, -p.z]).collect();
    let mut centroid = [0.0f64; 3];
    for p in &gl {
        for k in 0..3 {
            centroid[k] += p[k] / n as f64;
        }
    }
    let flat: Vec<f32> = gl
        .iter()
        .flat_map(|p| (0..3).map(move |k| (p[k] - centroid[k]) as f32))
        .collect();
    let mut net = model.net.clone();
    let (out, _) = net
        .forward(&flat, 1, n, false)
        .map_err(|e| NetworkInitError::Network(e.to_string()))?;
    let logits = out.logits(0);
    let max = logits.iter().fold(f32::NEG_INFINITY, |a, &v| a.max(v)) as f64;
    let mut probabilities: Vec<f64> = logits.iter().map(|&l| (l as f64 - max).exp()).collect();
    if let Some(prior) = prior {
        for (p, w) in probabilities.iter_mut().zip(prior) {
            *p *= w.max(0.0);
        }
    }
    let sum: f64 = probabilities.iter().sum();
    if sum > 0.0 && sum.is_finite() {
        probabilities.iter_mut().for_each(|p| *p /= sum);
    } else {
        probabilities = vec![1.0 / cells as f64; cells];
    }
    let (best_cell, peak) = probabilities
        .iter()
        .enumerate()
        .fold((0, 0.0), |b, (i, &p)| if p > b.1 { (i, p) } else { b });
    let pos = out.position(0);
    let position_gl = [
        pos[0] as f64 + centroid[0],
        pos[1] as f64 + centroid[1],
        pos[2] as f64 + centroid[2],
    ];
    let position = Point3::new(position_gl[0], -position_gl[1], -position_gl[2]);
    let raw_scale = out.scale(0) as f64;
    let scale = if raw_scale.is_finite() && raw_scale >= MIN_NETWORK_SCALE_M {
        raw_scale
    } else {
        fallback_scale_m
    };
    let mut latent = [0f32; 8];
    latent.copy_from_slice(out.latent(0));
    let rotation: UnitQuaternion<f64> = cv_from_gl_rotation() * grid.quaternion(best_cell);
    Ok(NetworkEstimate {
        estimate: ViewEstimate {
            camera_from_object: Similarity::new(
                Isometry3::from_parts(Translation3::from(position.coords), rotation),
                scale,
            ),
            probabilities,
            best_cell,
            peak,
            best_loss_m: f64::NAN,
            positions: vec![position; cells],
            opengl_cells: true,
        },
        latent,
        raw_scale_m: raw_scale,
    })
}
