//! The learned initializer (method §5.2 `_nn_init`): one view's points through the initialization network in
//! eval mode. The points are moved to the OpenGL camera frame the network was trained in and centred; the
//! predicted position is relative to the centroid; the orientation logits become a probability per SO(3)
//! grid cell (softmax, times an optional prior, L1-normalized). Everything returned is in the OpenCV camera
//! frame of the view.
//!
//! The network was trained on sets of at most [`InitModel::points`] points; a view with more points is
//! subsampled to that count (at random without replacement as in training, seeded by the point count so that
//! a view always gives the same estimate) because the max-pooled features grow with the set size. The
//! original feeds all points at inference. Instead of one subset, [`INFERENCE_SUBSETS`] independently drawn
//! subsets go through the network as one batch (eval mode: the members do not interact) and their outputs
//! are averaged, the orientation as the mean of the per-subset probabilities: this uses more of the view's
//! points than one subset can.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use rand::SeedableRng;

use super::grid_search::ViewEstimate;
use super::model::InitModel;
use crate::geometry::so3_grid::{apply_prior, softmax};
use crate::geometry::{Similarity, So3Grid};
use crate::shape::LATENT_SIZE;

/// Smallest scale the network may predict before it is replaced by the fallback, metres (its output is
/// unconstrained and can be negative).
pub const MIN_NETWORK_SCALE_M: f64 = 0.005;

/// Random subsets of a view averaged at inference (1 = a single subset).
pub const INFERENCE_SUBSETS: usize = 8;

/// The network's outputs for one view, averaged over subsets; position relative to the centroid of all the
/// view's points, OpenGL camera axes, metres.
#[derive(Debug, Clone)]
pub struct SubsetPrediction {
    /// Latent shape.
    pub latent: [f32; LATENT_SIZE],
    /// Position relative to the centroid, metres (OpenGL camera axes).
    pub position: [f64; 3],
    /// Scale (half the SDF cube side), metres.
    pub scale: f64,
    /// Orientation probability per grid cell (softmax of the logits, averaged over subsets; sums to 1).
    pub probabilities: Vec<f64>,
}

/// Runs `model` on `subsets` random subsets (at most [`InitModel::points`] points each, drawn with `seed`)
/// of `centred` (points minus their centroid, OpenGL camera frame, metres) and averages the outputs. A view
/// no larger than one subset is run once.
pub fn predict_subsets(
    model: &InitModel,
    centred: &[[f32; 3]],
    subsets: usize,
    seed: u64,
) -> Result<SubsetPrediction, NetworkInitError> {
    if centred.is_empty() {
        return Err(NetworkInitError::NoPoints);
    }
    let n = centred.len().min(model.points.max(1));
    let k = if n == centred.len() {
        1
    } else {
        subsets.max(1)
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut flat = Vec::with_capacity(k * n * 3);
    for _ in 0..k {
        for i in rand::seq::index::sample(&mut rng, centred.len(), n) {
            flat.extend_from_slice(&centred[i]);
        }
    }
    let mut net = model.net.clone();
    let (out, _) = net
        .forward(&flat, k, n, false)
        .map_err(|e| NetworkInitError::Network(e.to_string()))?;
    let cells = model.net.config().cells;
    let mut prediction = SubsetPrediction {
        latent: [0.0; LATENT_SIZE],
        position: [0.0; 3],
        scale: 0.0,
        probabilities: vec![0.0; cells],
    };
    for b in 0..k {
        for (acc, &v) in prediction.latent.iter_mut().zip(out.latent(b)) {
            *acc += v / k as f32;
        }
        for (acc, &v) in prediction.position.iter_mut().zip(out.position(b)) {
            *acc += v as f64 / k as f64;
        }
        prediction.scale += out.scale(b) as f64 / k as f64;
        let logits: Vec<f64> = out.logits(b).iter().map(|&l| l as f64).collect();
        for (acc, p) in prediction.probabilities.iter_mut().zip(softmax(&logits)) {
            *acc += p / k as f64;
        }
    }
    Ok(prediction)
}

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
    pub latent: [f32; LATENT_SIZE],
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
    // OpenGL camera frame: (x, −y, −z), centred on all the view's points as in training (method §3.3).
    let gl: Vec<[f64; 3]> = points.iter().map(|p| [p.x, -p.y, -p.z]).collect();
    let mut centroid = [0.0f64; 3];
    for p in &gl {
        for k in 0..3 {
            centroid[k] += p[k] / gl.len() as f64;
        }
    }
    let centred: Vec<[f32; 3]> = gl
        .iter()
        .map(|p| std::array::from_fn(|k| (p[k] - centroid[k]) as f32))
        .collect();
    let prediction = predict_subsets(model, &centred, INFERENCE_SUBSETS, points.len() as u64)?;
    let mut probabilities = prediction.probabilities;
    if let Some(prior) = prior {
        // A prior that rules out every cell the network favours leaves no information: uniform.
        probabilities = apply_prior(&probabilities, prior, None)
            .unwrap_or_else(|_| vec![1.0 / cells as f64; cells]);
    }
    let (best_cell, peak) = probabilities
        .iter()
        .enumerate()
        .fold((0, 0.0), |b, (i, &p)| if p > b.1 { (i, p) } else { b });
    let relative = prediction.position;
    if relative.iter().any(|v| !v.is_finite()) {
        return Err(NetworkInitError::NonFinite);
    }
    let raw_scale = prediction.scale;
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
    let latent = prediction.latent;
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

    fn deterministic_model(points: usize) -> InitModel {
        let config = crate::init::network::InitNetConfig::default();
        let dict = crate::init::fast_net::deterministic_init_state_dict(&config);
        InitModel {
            net: crate::init::fast_net::FastInitNet::from_state_dict(&config, &dict).unwrap(),
            points,
        }
    }

    fn cloud(n: usize) -> Vec<[f32; 3]> {
        (0..n)
            .map(|i| {
                let t = i as f32 * 0.37;
                [
                    0.03 * t.sin(),
                    0.02 * (1.3 * t).cos(),
                    0.01 * (0.7 * t).sin(),
                ]
            })
            .collect()
    }

    /// A view no larger than one subset goes through once, whatever the subset count, and matches a plain
    /// forward pass; a larger one averages distinct subsets into a distribution.
    #[test]
    fn subsets_average_into_one_prediction() {
        let small = cloud(40);
        let model = deterministic_model(64);
        let once = predict_subsets(&model, &small, 1, 0).unwrap();
        let many = predict_subsets(&model, &small, 8, 0).unwrap();
        assert_eq!(once.position, many.position);
        let flat: Vec<f32> = small.iter().flatten().copied().collect();
        let (out, _) = model.net.clone().forward(&flat, 1, 40, false).unwrap();
        for (a, b) in once.position.iter().zip(out.position(0)) {
            assert!((a - *b as f64).abs() < 1e-6);
        }
        let large = cloud(500);
        let one = predict_subsets(&model, &large, 1, 3).unwrap();
        let avg = predict_subsets(&model, &large, 8, 3).unwrap();
        assert!((avg.probabilities.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        assert_ne!(one.position, avg.position);
        // The average lies within the spread of the single subsets.
        let singles: Vec<f64> = (0..8)
            .map(|s| predict_subsets(&model, &large, 1, 100 + s).unwrap().scale)
            .collect();
        let (lo, hi) = singles
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        assert!(lo < hi, "subsets must differ");
        assert!(avg.scale > lo - (hi - lo) && avg.scale < hi + (hi - lo));
        assert!(matches!(
            predict_subsets(&model, &[], 8, 0),
            Err(NetworkInitError::NoPoints)
        ));
    }
}
