//! The learned initializer (SPEC §5.2 `_nn_init`): one view's points through the initialization network in
//! eval mode. The points are moved to the OpenGL camera frame the network was trained in and centred; the
//! predicted position is relative to the centroid; the orientation logits become a probability per SO(3)
//! grid cell (softmax, times an optional prior, L1-normalized). Everything returned is in the OpenCV camera
//! frame of the view.
//!
//! The network was trained on sets of at most [`InitModel::points`] points; a view with more points is
//! subsampled to that count (at random without replacement as in training, seeded by the point count so that
//! a view always gives the same estimate) because the max-pooled features grow with the set size. The
//! original feeds all points at inference.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use rand::SeedableRng;

use super::grid_search::ViewEstimate;
use crate::geometry::{Similarity, So3Grid};
use crate::init::network::INIT_LATENT_SIZE;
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
    /// The prior does not have one weight per cell.
    #[error("orientation prior has {found} weights for {cells} cells")]
    Prior {
        /// Weights given.
        found: usize,
        /// Cells of the grid.
        cells: usize,
    },
    /// The network predicted a non-finite position.
    #[error("the initialization network predicted a non-finite position")]
    NonFinite,
}

/// The pose of the object in the view's OpenCV camera frame from the network's outputs: `position_rel_gl`
/// (relative to the centroid) and `centroid_gl` in the OpenGL camera frame, and the rotation of grid cell
/// `cell` (object → OpenGL camera).
pub fn camera_from_object_from_network(
    position_rel_gl: [f64; 3],
    centroid_gl: [f64; 3],
    cell_rotation_gl: &UnitQuaternion<f64>,
) -> Isometry3<f64> {
    let p = [
        position_rel_gl[0] + centroid_gl[0],
        position_rel_gl[1] + centroid_gl[1],
        position_rel_gl[2] + centroid_gl[2],
    ];
    let gl_from_object =
        Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), *cell_rotation_gl);
    crate::geometry::opengl::flip_pose(&gl_from_object)
}

/// One view's estimate by the network: the grid-cell probabilities and pose (as the grid search gives
/// them), plus the predicted latent and scale.
#[derive(Debug, Clone)]
pub struct NetworkEstimate {
    /// Probabilities, best cell and pose in the camera frame (OpenCV); the cells are rotations of the
    /// object in the *OpenGL* camera frame (see [`ViewEstimate::cell_rotation`]).
    pub estimate: ViewEstimate,
    /// Predicted latent shape.
    pub latent: [f32; INIT_LATENT_SIZE],
    /// Predicted scale (half the SDF cube side), metres, before any fallback.
    pub raw_scale_m: f64,
}

/// Runs the network on one view. `points`: the view's points, OpenCV camera frame, metres. `prior` (one
/// weight per cell, in the network's OpenGL-camera cell frame) multiplies the probabilities. A predicted
/// scale outside `scale_range_m` (or not finite) is replaced by `fallback_scale_m`.
pub fn network_view_estimate(
    model: &InitModel,
    points: &[Point3<f64>],
    grid: &So3Grid,
    prior: Option<&[f64]>,
    scale_range_m: (f64, f64),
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
    if let Some(prior) = prior
        && prior.len() != cells
    {
        return Err(NetworkInitError::Prior {
            found: prior.len(),
            cells,
        });
    }
    let n = points.len().min(model.points.max(1));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(points.len() as u64);
    let chosen: Vec<Point3<f64>> = rand::seq::index::sample(&mut rng, points.len(), n)
        .into_iter()
        .map(|i| points[i])
        .collect();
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
    let relative = [pos[0] as f64, pos[1] as f64, pos[2] as f64];
    if relative.iter().any(|v| !v.is_finite()) {
        return Err(NetworkInitError::NonFinite);
    }
    let raw_scale = out.scale(0) as f64;
    let scale = if raw_scale.is_finite()
        && raw_scale >= MIN_NETWORK_SCALE_M.max(scale_range_m.0)
        && raw_scale <= scale_range_m.1
    {
        raw_scale
    } else {
        fallback_scale_m
    };
    let camera_from_object =
        camera_from_object_from_network(relative, centroid, &grid.quaternion(best_cell));
    let position = Point3::from(camera_from_object.translation.vector);
    let mut latent = [0f32; INIT_LATENT_SIZE];
    latent.copy_from_slice(out.latent(0));
    Ok(NetworkEstimate {
        estimate: ViewEstimate {
            camera_from_object: Similarity::new(camera_from_object, scale),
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A synthetic training view's own targets, converted as the network's outputs are, give back the pose
    /// it was rendered with (OpenCV camera frame), up to the grid cell's rotation.
    #[test]
    fn targets_of_a_training_view_convert_back_to_its_pose() {
        let registry = crate::shape::registry::ModelRegistry::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models"
        ));
        let model = crate::map::models::CategoryModel::load(&registry, "mug").unwrap();
        let views = crate::train::init_views::ViewConfig::for_category(&model.config);
        let grid = So3Grid::new(1).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let v = crate::train::init_views::generate_view(&model.decoder, &views, &grid, &mut rng)
            .unwrap();
        let rel = v.position.map(|x| x as f64);
        let pose = camera_from_object_from_network(rel, v.centroid, &v.rotation);
        // The view was rendered with camera_cv_from_object = flip · camera_gl_from_object.
        let gl = Isometry3::from_parts(
            Translation3::new(
                rel[0] + v.centroid[0],
                rel[1] + v.centroid[1],
                rel[2] + v.centroid[2],
            ),
            v.rotation,
        );
        let expected = crate::geometry::opengl::flip_pose(&gl);
        assert!((pose.translation.vector - expected.translation.vector).norm() < 1e-9);
        assert!(pose.rotation.angle_to(&expected.rotation) < 1e-9);
        // In front of the camera (OpenCV z > 0), and the centroid is near the object.
        assert!(pose.translation.vector.z > 0.0);
        let c_cv = nalgebra::Vector3::new(v.centroid[0], -v.centroid[1], -v.centroid[2]);
        assert!((pose.translation.vector - c_cv).norm() < 0.5);
    }
}
