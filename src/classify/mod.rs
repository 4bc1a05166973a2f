//! Objectness: which of the six categories, or none, a detector cluster is, from its points. The network is
//! the initialization network's PointNet (method §3.1) with one logit per class in place of the 576
//! orientation cells; its 12 pose outputs are not trained and not read. Training is
//! [`crate::train::objectness`]; the model card is `models/objectness/MODEL_CARD.md`.
//!
//! Input frame ("support frame"): y along the support plane's normal (up), z the camera's viewing direction
//! made horizontal, x = y × z; origin at the points' centroid; metres, not rescaled, because size tells a
//! can from a bin.

use std::path::Path;

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};

use crate::init::fast_net::FastInitNet;
use crate::init::model::{InitWeightsError, load_point_net_weights};
use crate::init::network::InitNetError;

/// The classes, in logit order: the six categories, then "none".
pub const CLASSES: [&str; 7] = ["bottle", "bowl", "camera", "can", "laptop", "mug", "none"];
/// Index of the "none" class.
pub const NONE_CLASS: usize = 6;
/// Weights file of the classifier inside its model folder.
pub const OBJECTNESS_WEIGHTS: &str = "objectness.safetensors";
/// Folder of the classifier inside the models folder.
pub const OBJECTNESS_DIR: &str = "objectness";
/// Random point subsets per view whose probabilities are averaged (as the initializer averages its 8).
pub const SUBSETS_PER_VIEW: usize = 4;

/// Index of a class name.
pub fn class_index(name: &str) -> Option<usize> {
    CLASSES.iter().position(|c| *c == name)
}

/// `points` (camera frame, metres) in the support frame, given the support's unit normal in the camera
/// frame (`up_camera`, pointing away from the support). `None` for no points or a degenerate `up`.
pub fn support_frame(points: &[Point3<f64>], up_camera: &Vector3<f64>) -> Option<Vec<[f32; 3]>> {
    let y = up_camera.try_normalize(1e-9)?;
    // OpenCV optical frame: the camera looks along +z.
    let forward = Vector3::z();
    let z = (forward - y * forward.dot(&y))
        .try_normalize(1e-6)
        .unwrap_or_else(|| y.cross(&Vector3::x()).normalize());
    let x = y.cross(&z);
    if points.is_empty() {
        return None;
    }
    let c = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len() as f64;
    Some(
        points
            .iter()
            .map(|p| {
                let d = p.coords - c;
                [d.dot(&x) as f32, d.dot(&y) as f32, d.dot(&z) as f32]
            })
            .collect(),
    )
}

/// `n` points drawn from `points` (without replacement when there are enough, else with), flattened.
pub fn draw_points(points: &[[f32; 3]], n: usize, rng: &mut impl Rng) -> Vec<f32> {
    let mut out = Vec::with_capacity(n * 3);
    if points.len() >= n {
        for i in rand::seq::index::sample(rng, points.len(), n) {
            out.extend_from_slice(&points[i]);
        }
    } else if !points.is_empty() {
        for _ in 0..n {
            out.extend_from_slice(&points[rng.random_range(0..points.len())]);
        }
    }
    out
}

/// The trained classifier.
pub struct Objectness {
    net: FastInitNet,
    points: usize,
}

impl std::fmt::Debug for Objectness {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Objectness")
            .field("points", &self.points)
            .finish()
    }
}

/// Errors of the classifier.
#[derive(Debug, thiserror::Error)]
pub enum ObjectnessError {
    /// The weights could not be read.
    #[error("objectness classifier: {cause}")]
    Weights {
        /// Why.
        #[from]
        cause: InitWeightsError,
    },
    /// The file's network does not have one logit per class.
    #[error("objectness classifier {}: {cells} class logits, {} expected", path.display(), CLASSES.len())]
    Classes {
        /// The file.
        path: std::path::PathBuf,
        /// Logits found.
        cells: usize,
    },
    /// The forward pass failed.
    #[error("objectness classifier: {cause}")]
    Network {
        /// Why.
        #[from]
        cause: InitNetError,
    },
}

impl Objectness {
    /// Wraps a network with one logit per class, trained on `points`-point sets.
    pub fn new(net: FastInitNet, points: usize) -> Self {
        Self { net, points }
    }

    /// Loads `path` (an [`OBJECTNESS_WEIGHTS`] file).
    pub fn load(path: &Path) -> Result<Self, ObjectnessError> {
        let model = load_point_net_weights(path)?;
        let cells = model.net.config().cells;
        if cells != CLASSES.len() {
            return Err(ObjectnessError::Classes {
                path: path.to_path_buf(),
                cells,
            });
        }
        Ok(Self::new(model.net, model.points))
    }

    /// Points per set the network was trained on.
    pub fn points(&self) -> usize {
        self.points
    }

    /// The network (for training).
    pub fn net_mut(&mut self) -> &mut FastInitNet {
        &mut self.net
    }

    /// Class probabilities of each view (support-frame points, [`support_frame`]), each the mean of
    /// [`SUBSETS_PER_VIEW`] random subsets' softmax; views without points get `None`.
    pub fn classify_views(
        &mut self,
        views: &[Vec<[f32; 3]>],
        seed: u64,
    ) -> Result<Vec<Option<[f64; 7]>>, ObjectnessError> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let usable: Vec<usize> = (0..views.len()).filter(|&i| !views[i].is_empty()).collect();
        let mut out = vec![None; views.len()];
        if usable.is_empty() {
            return Ok(out);
        }
        let mut flat = Vec::with_capacity(usable.len() * SUBSETS_PER_VIEW * self.points * 3);
        for &i in &usable {
            for _ in 0..SUBSETS_PER_VIEW {
                flat.extend(draw_points(&views[i], self.points, &mut rng));
            }
        }
        let batch = usable.len() * SUBSETS_PER_VIEW;
        let (outputs, _) = self.net.forward(&flat, batch, self.points, false)?;
        for (k, &i) in usable.iter().enumerate() {
            let mut p = [0.0f64; 7];
            for s in 0..SUBSETS_PER_VIEW {
                for (acc, v) in p
                    .iter_mut()
                    .zip(softmax(outputs.logits(k * SUBSETS_PER_VIEW + s)))
                {
                    *acc += v / SUBSETS_PER_VIEW as f64;
                }
            }
            out[i] = Some(p);
        }
        Ok(out)
    }
}

/// Softmax of logits (numerically stable), as f64.
pub fn softmax(logits: &[f32]) -> Vec<f64> {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f64> = logits.iter().map(|&l| f64::from(l - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.into_iter().map(|v| v / s).collect()
}

/// The mean of per-view probabilities (views without points ignored); `None` when no view has any.
pub fn mean_probabilities(views: &[Option<[f64; 7]>]) -> Option<[f64; 7]> {
    let present: Vec<&[f64; 7]> = views.iter().flatten().collect();
    if present.is_empty() {
        return None;
    }
    let mut p = [0.0; 7];
    for v in &present {
        for (a, b) in p.iter_mut().zip(v.iter()) {
            *a += b / present.len() as f64;
        }
    }
    Some(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_support_frame_puts_up_on_y_and_the_view_on_z() {
        // Camera looking down 45° at a table: up in the camera frame is (0, -cos45, -sin45).
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let up = Vector3::new(0.0, -s, -s);
        let pts = [
            Point3::new(0.0, 0.0, 1.0),
            Point3::new(0.0, 0.0, 1.0) + up * 0.1,
        ];
        let f = support_frame(&pts, &up).unwrap();
        // The second point is 10 cm above the first: +y, and the centroid is the origin.
        assert!((f[1][1] - f[0][1] - 0.1).abs() < 1e-6);
        assert!((f[0][1] + f[1][1]).abs() < 1e-6);
        assert!(f.iter().all(|p| p[0].abs() < 1e-6 && p[2].abs() < 1e-6));
    }

    #[test]
    fn softmax_sums_to_one() {
        let p = softmax(&[1.0, 2.0, 3.0, -100.0]);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(p[2] > p[1] && p[1] > p[0]);
    }
}
