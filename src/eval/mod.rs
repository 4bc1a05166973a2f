//! Evaluation: the pose and shape metrics of the paper, as cpas-toolbox computes them (method §7), and the
//! surface sampling they need (method §8).
//!
//! - [`metrics`]: point-set accuracy, completeness, symmetric Chamfer distance, precision / recall / F-score
//!   at a distance threshold, diameter normalization ([`PointMetrics`] computes them all at once).
//! - [`sampling`]: uniform area-weighted points on a [`TriangleMesh`](crate::mesh::TriangleMesh).
//! - [`pose`]: position and orientation errors (with rotational symmetry), correctness thresholds, the named
//!   criteria (10°2cm, 5°1cm, with F-score) and threshold sweeps.
//! - [`aggregate`]: correct fractions per category and instance-weighted over all samples.
//!
//! Units: metres and radians; thresholds in degrees where the cpas configs give degrees.
//!
//! Deliberate difference from cpas: the symmetric orientation error defaults to a well-conditioned angle
//! ([`AxisAngle::Robust`]) instead of an unclipped `arccos`, which gives NaN (counted correct) when a dot
//! product rounds past ±1; [`AxisAngle::CpasUnclippedArccos`] reproduces cpas.

pub mod aggregate;
mod error;
pub mod free_space;
mod mesh_source;
pub mod metrics;
pub mod plots;
pub mod pose;
pub mod protocol;
pub mod sampling;
pub mod scene;

pub use aggregate::{CellCounts, CorrectnessCounts};
pub use error::EvalError;
pub use metrics::{
    DistanceScale, FSCORE_THRESHOLD_M, IndexedPoints, PointMetrics, ThresholdMetrics, diameter,
    fscore, mean_accuracy, mean_completeness, precision, recall, symmetric_chamfer,
};
pub use pose::{
    AxisAngle, PoseErrors, SymmetryAxis, ThresholdGrid, Thresholds, correct, cpas_criteria,
    orientation_error, position_error,
};
pub use sampling::{sample_outer_surface, sample_surface};
