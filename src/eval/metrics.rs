//! Point-set reconstruction metrics of cpas-toolbox (method §7): accuracy, completeness, symmetric Chamfer
//! distance, precision, recall and F-score at a distance threshold, and the diameter used to normalize them.
//!
//! All distances are Euclidean, in the units of the points (metres for posed object points). Both sets must
//! be in the same frame (cpas poses both: ground truth with the true pose, the reconstruction with the
//! predicted one, so shape metrics include pose error).
//!
//! Nearest neighbours come from one kd-tree per point set ([`IndexedPoints`]), queried in parallel.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;
use rayon::prelude::*;

use super::EvalError;

/// The F-score distance threshold of cpas correctness criteria and of the paper's tables: 1 cm, hard-coded in
/// cpas `correct_thresh`.
pub const FSCORE_THRESHOLD_M: f64 = 0.01;

/// Below this precision or recall the F-score is defined as 0 (cpas `reconstruction_fscore`).
pub const FSCORE_MIN_RATE: f64 = 1e-7;

/// Relative slack of the diameter's pruning bound, so that rounding never drops a point of the extreme pair.
const DIAMETER_PRUNE_SLACK: f64 = 1e-9;

/// Name of the ground-truth set in errors.
const GT: &str = "ground-truth";
/// Name of the reconstructed set in errors.
const REC: &str = "reconstructed";

/// The unit in which distances are reported and thresholds are given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DistanceScale {
    /// Distances in the units of the points (metres).
    #[default]
    Metric,
    /// Distances divided by the diameter of the ground-truth set (cpas `normalize=True`), unitless. A
    /// ground truth of coincident points has diameter 0 and gives infinite or NaN values, as in cpas.
    GtDiameter,
}

/// A point set with a kd-tree over it, built once and queried many times.
pub struct IndexedPoints<'a> {
    points: &'a [Point3<f64>],
    tree: ImmutableKdTree<f64, 3>,
}

impl<'a> IndexedPoints<'a> {
    /// Builds the kd-tree of `points`. `set` names the set in errors (e.g. `"ground-truth"`).
    ///
    /// Errors if the set is empty or a point is not finite.
    pub fn new(points: &'a [Point3<f64>], set: &'static str) -> Result<Self, EvalError> {
        let coords = validated_coords(points, set)?;
        Ok(Self {
            points,
            tree: ImmutableKdTree::new_from_slice(&coords),
        })
    }

    /// The indexed points.
    pub fn points(&self) -> &'a [Point3<f64>] {
        self.points
    }

    /// Euclidean distance from `query` to its nearest indexed point (units of the points).
    pub fn nearest_distance(&self, query: &Point3<f64>) -> f64 {
        self.tree
            .nearest_one::<SquaredEuclidean>(&[query.x, query.y, query.z])
            .distance
            .sqrt()
    }

    /// For each query point, the distance to its nearest indexed point, in query order (parallel).
    pub fn nearest_distances(&self, queries: &[Point3<f64>]) -> Vec<f64> {
        queries
            .par_iter()
            .map(|q| self.nearest_distance(q))
            .collect()
    }
}

/// Checks that `points` is non-empty and finite and returns the coordinates as arrays for the kd-tree.
fn validated_coords(points: &[Point3<f64>], set: &'static str) -> Result<Vec<[f64; 3]>, EvalError> {
    validate(points, set)?;
    Ok(points.iter().map(|p| [p.x, p.y, p.z]).collect())
}

fn validate(points: &[Point3<f64>], set: &'static str) -> Result<(), EvalError> {
    if points.is_empty() {
        return Err(EvalError::EmptyPointSet { set });
    }
    match points
        .iter()
        .position(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        Some(index) => Err(EvalError::NonFinitePoint { set, index }),
        None => Ok(()),
    }
}

/// Largest Euclidean distance between any two points (units of the points); 0 for a single point. Errors
/// name the set "ground-truth", since cpas normalizes by the diameter of the ground truth.
///
/// Exact: equal to the maximum over all pairs. cpas takes the maximum over the convex-hull vertices, which is
/// the same value. Points that cannot be an end of a longer pair than a first estimate are pruned (a point at
/// distance `r` from the centroid is at most `r + R` from any other, `R` the largest such radius), and the
/// rest are compared pairwise in parallel, which is fast for object surfaces and O(n²) at worst (a sphere).
pub fn diameter(points: &[Point3<f64>]) -> Result<f64, EvalError> {
    validate(points, GT)?;
    let n = points.len() as f64;
    let centroid = Point3::from(
        points
            .iter()
            .map(|p| p.coords)
            .sum::<nalgebra::Vector3<f64>>()
            / n,
    );
    let radii: Vec<f64> = points.iter().map(|p| (p - centroid).norm()).collect();
    let max_radius = radii.iter().copied().fold(0.0, f64::max);

    // Lower bound from the double-normal heuristic: the farthest point from the farthest point.
    let farthest = |from: &Point3<f64>| {
        points
            .iter()
            .map(|p| (p - from).norm())
            .enumerate()
            .fold(
                (0, 0.0),
                |best, (i, d)| if d > best.1 { (i, d) } else { best },
            )
    };
    let (a, _) = farthest(&centroid);
    let (b, _) = farthest(&points[a]);
    let lower = (points[b] - points[a]).norm();

    let keep = lower - max_radius - DIAMETER_PRUNE_SLACK * lower;
    let candidates: Vec<Point3<f64>> = points
        .iter()
        .zip(&radii)
        .filter(|(_, r)| **r >= keep)
        .map(|(p, _)| *p)
        .collect();
    let longest = (0..candidates.len())
        .into_par_iter()
        .map(|i| {
            candidates[i + 1..]
                .iter()
                .map(|q| (q - candidates[i]).norm())
                .fold(0.0, f64::max)
        })
        .reduce(|| 0.0, f64::max);
    Ok(longest.max(lower))
}

/// Distances of every reconstructed point to its nearest ground-truth point (units of the points).
pub fn accuracy_distances(gt: &[Point3<f64>], rec: &[Point3<f64>]) -> Result<Vec<f64>, EvalError> {
    validate(rec, REC)?;
    Ok(IndexedPoints::new(gt, GT)?.nearest_distances(rec))
}

/// Distances of every ground-truth point to its nearest reconstructed point (units of the points).
pub fn completeness_distances(
    gt: &[Point3<f64>],
    rec: &[Point3<f64>],
) -> Result<Vec<f64>, EvalError> {
    validate(gt, GT)?;
    Ok(IndexedPoints::new(rec, REC)?.nearest_distances(gt))
}

/// Mean over the reconstructed points of the distance to the nearest ground-truth point (cpas
/// `mean_accuracy`), in `scale` units.
pub fn mean_accuracy(
    gt: &[Point3<f64>],
    rec: &[Point3<f64>],
    scale: DistanceScale,
) -> Result<f64, EvalError> {
    Ok(mean(&accuracy_distances(gt, rec)?) / scale_divisor(gt, scale)?)
}

/// Mean over the ground-truth points of the distance to the nearest reconstructed point (cpas
/// `mean_completeness`), in `scale` units.
pub fn mean_completeness(
    gt: &[Point3<f64>],
    rec: &[Point3<f64>],
    scale: DistanceScale,
) -> Result<f64, EvalError> {
    Ok(mean(&completeness_distances(gt, rec)?) / scale_divisor(gt, scale)?)
}

/// Symmetric Chamfer distance: the arithmetic mean `(accuracy + completeness) / 2` of the two mean distances,
/// not squared (cpas `symmetric_chamfer`; the paper's CD), in `scale` units.
pub fn symmetric_chamfer(
    gt: &[Point3<f64>],
    rec: &[Point3<f64>],
    scale: DistanceScale,
) -> Result<f64, EvalError> {
    Ok(PointMetrics::compute(gt, rec, &[], scale)?.symmetric_chamfer)
}

/// Precision `P_τ`: the fraction of reconstructed points whose nearest ground-truth point is closer than
/// `threshold` (cpas `accuracy_thresh`). `threshold` is in `scale` units. The comparison is strict, as in
/// cpas (`d < τ`): a point exactly at `τ` does not count.
pub fn precision(
    gt: &[Point3<f64>],
    rec: &[Point3<f64>],
    threshold: f64,
    scale: DistanceScale,
) -> Result<f64, EvalError> {
    let divisor = scale_divisor(gt, scale)?;
    Ok(fraction_within(
        &accuracy_distances(gt, rec)?,
        threshold,
        divisor,
    ))
}

/// Recall `R_τ`: the fraction of ground-truth points whose nearest reconstructed point is closer than
/// `threshold` (cpas `completeness_thresh`), strict as [`precision`]. `threshold` is in `scale` units.
pub fn recall(
    gt: &[Point3<f64>],
    rec: &[Point3<f64>],
    threshold: f64,
    scale: DistanceScale,
) -> Result<f64, EvalError> {
    let divisor = scale_divisor(gt, scale)?;
    Ok(fraction_within(
        &completeness_distances(gt, rec)?,
        threshold,
        divisor,
    ))
}

/// F-score at `threshold` (cpas `reconstruction_fscore`): the harmonic mean of [`precision`] and [`recall`].
/// `threshold` is in `scale` units.
pub fn fscore(
    gt: &[Point3<f64>],
    rec: &[Point3<f64>],
    threshold: f64,
    scale: DistanceScale,
) -> Result<f64, EvalError> {
    let m = PointMetrics::compute(gt, rec, &[threshold], scale)?;
    Ok(m.thresholds.first().map_or(0.0, |t| t.fscore))
}

/// Harmonic mean `2PR/(P+R)` of a precision and a recall; 0 if either is below [`FSCORE_MIN_RATE`].
pub fn fscore_from(precision: f64, recall: f64) -> f64 {
    if precision < FSCORE_MIN_RATE || recall < FSCORE_MIN_RATE {
        0.0
    } else {
        2.0 / (1.0 / recall + 1.0 / precision)
    }
}

/// Precision, recall and F-score at one distance threshold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThresholdMetrics {
    /// The distance threshold τ, in the units of the [`PointMetrics`] it belongs to.
    pub threshold: f64,
    /// Fraction of reconstructed points closer than τ to the ground truth, in `[0, 1]`.
    pub precision: f64,
    /// Fraction of ground-truth points closer than τ to the reconstruction, in `[0, 1]`.
    pub recall: f64,
    /// `2PR/(P+R)`, or 0 if P or R is below [`FSCORE_MIN_RATE`].
    pub fscore: f64,
}

/// All point-set metrics of one reconstruction against its ground truth, from one kd-tree per set.
#[derive(Debug, Clone, PartialEq)]
pub struct PointMetrics {
    /// Unit of `mean_*`, `symmetric_chamfer` and `thresholds`.
    pub scale: DistanceScale,
    /// Diameter of the ground-truth set (units of the points); computed only for [`DistanceScale::GtDiameter`].
    pub gt_diameter: Option<f64>,
    /// Mean distance from the reconstruction to the ground truth, in `scale` units.
    pub mean_accuracy: f64,
    /// Mean distance from the ground truth to the reconstruction, in `scale` units.
    pub mean_completeness: f64,
    /// `(mean_accuracy + mean_completeness) / 2`, in `scale` units.
    pub symmetric_chamfer: f64,
    /// Precision, recall and F-score at [`FSCORE_THRESHOLD_M`] = 1 cm on metric distances, whatever `scale`
    /// (the cpas correctness F-score and the paper's P/R/F columns).
    pub at_1cm: ThresholdMetrics,
    /// Precision, recall and F-score at each requested threshold (in `scale` units), in the order requested.
    pub thresholds: Vec<ThresholdMetrics>,
}

impl PointMetrics {
    /// Computes every metric of `rec` against `gt` (same frame and units), with P/R/F at each of `thresholds`
    /// (given in `scale` units) besides the fixed 1 cm.
    ///
    /// Errors if a set is empty or has a non-finite point.
    pub fn compute(
        gt: &[Point3<f64>],
        rec: &[Point3<f64>],
        thresholds: &[f64],
        scale: DistanceScale,
    ) -> Result<Self, EvalError> {
        let gt_index = IndexedPoints::new(gt, GT)?;
        let rec_index = IndexedPoints::new(rec, REC)?;
        let (accuracy, completeness) = rayon::join(
            || gt_index.nearest_distances(rec),
            || rec_index.nearest_distances(gt),
        );
        Self::from_distances(gt, &accuracy, &completeness, thresholds, scale)
    }

    /// The metrics from precomputed nearest-neighbour distances (metric units): `accuracy` of every
    /// reconstructed point to the ground truth, `completeness` of every ground-truth point to the
    /// reconstruction. `gt` is needed only for [`DistanceScale::GtDiameter`].
    pub fn from_distances(
        gt: &[Point3<f64>],
        accuracy: &[f64],
        completeness: &[f64],
        thresholds: &[f64],
        scale: DistanceScale,
    ) -> Result<Self, EvalError> {
        if accuracy.is_empty() {
            return Err(EvalError::EmptyPointSet { set: REC });
        }
        if completeness.is_empty() {
            return Err(EvalError::EmptyPointSet { set: GT });
        }
        let gt_diameter = match scale {
            DistanceScale::Metric => None,
            DistanceScale::GtDiameter => Some(diameter(gt)?),
        };
        let divisor = gt_diameter.unwrap_or(1.0);
        let at = |threshold: f64, divisor: f64| {
            let precision = fraction_within(accuracy, threshold, divisor);
            let recall = fraction_within(completeness, threshold, divisor);
            ThresholdMetrics {
                threshold,
                precision,
                recall,
                fscore: fscore_from(precision, recall),
            }
        };
        let mean_accuracy = mean(accuracy) / divisor;
        let mean_completeness = mean(completeness) / divisor;
        Ok(Self {
            scale,
            gt_diameter,
            mean_accuracy,
            mean_completeness,
            symmetric_chamfer: (mean_completeness + mean_accuracy) / 2.0,
            at_1cm: at(FSCORE_THRESHOLD_M, 1.0),
            thresholds: thresholds.iter().map(|&t| at(t, divisor)).collect(),
        })
    }

    /// The P/R/F entry for exactly `threshold` (in `scale` units), if it was requested.
    pub fn at(&self, threshold: f64) -> Option<&ThresholdMetrics> {
        self.thresholds.iter().find(|t| t.threshold == threshold)
    }
}

/// Divisor turning metric distances into `scale` units.
fn scale_divisor(gt: &[Point3<f64>], scale: DistanceScale) -> Result<f64, EvalError> {
    match scale {
        DistanceScale::Metric => Ok(1.0),
        DistanceScale::GtDiameter => diameter(gt),
    }
}

/// Fraction of `distances` with `distance / divisor < threshold` (cpas divides, then compares strictly).
fn fraction_within(distances: &[f64], threshold: f64, divisor: f64) -> f64 {
    // d / 1.0 == d exactly, so metric distances compare exactly as cpas does.
    let inside = distances
        .iter()
        .filter(|&&d| d / divisor < threshold)
        .count();
    inside as f64 / distances.len() as f64
}

/// Sequential sum in index order, so the result does not depend on the thread count.
fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}
