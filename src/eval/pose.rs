//! Pose errors and the correctness criteria of cpas-toolbox (method §7, `correct_thresh`).
//!
//! A prediction is correct under a set of [`Thresholds`] iff every threshold that is set holds: a position or
//! orientation error *above* its threshold fails (so `error ≤ threshold` passes), and an F-score *below* its
//! threshold fails. Poses are `camera_from_object` in the OpenCV camera frame, objects in the canonical
//! frame (y up, docs/architecture.md).

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};

use super::EvalError;

/// The rotational symmetry of a category, in the object's canonical frame. For a symmetric category only the
/// direction of the symmetry axis is compared; rotation about it is ignored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum SymmetryAxis {
    /// No symmetry: the full rotation is compared.
    #[default]
    Asymmetric,
    /// Rotationally symmetric about the object's x axis.
    X,
    /// Rotationally symmetric about the object's y axis (up in the ShapeNet convention).
    Y,
    /// Rotationally symmetric about the object's z axis.
    Z,
}

impl SymmetryAxis {
    /// The symmetry of a category as cpas `SYMMETRY_AXIS_DICT` has it: can, bowl and bottle about y; mug,
    /// laptop and camera asymmetric (mugs with no handle-visibility special case). `None` for any other
    /// name. Names are compared ignoring ASCII case.
    pub fn for_category(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "can" | "bowl" | "bottle" => Some(Self::Y),
            "mug" | "laptop" | "camera" => Some(Self::Asymmetric),
            _ => None,
        }
    }

    /// The unit symmetry axis in the object frame; `None` when asymmetric.
    pub fn axis(&self) -> Option<Vector3<f64>> {
        match self {
            Self::Asymmetric => None,
            Self::X => Some(Vector3::x()),
            Self::Y => Some(Vector3::y()),
            Self::Z => Some(Vector3::z()),
        }
    }
}

/// How the angle between two symmetry axes is computed (asymmetric orientation errors do not depend on it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum AxisAngle {
    /// `atan2(‖a × b‖, a · b)`: accurate at every angle, always in `[0, π]`, never NaN.
    #[default]
    Robust,
    /// cpas: `arccos(a · b)` with no clipping. A dot product that rounds above 1 (or below −1) gives NaN,
    /// and a NaN error passes every threshold, so a prediction with an exactly flipped axis may count as
    /// correct. Use only to reproduce reference numbers.
    CpasUnclippedArccos,
}

/// Position error `‖p_gt − p_pred‖` (metres, in the frame of both positions).
pub fn position_error(position_gt: &Point3<f64>, position_pred: &Point3<f64>) -> f64 {
    (position_gt - position_pred).norm()
}

/// Orientation error (radians) between the ground-truth and predicted `camera_from_object` rotations.
///
/// Asymmetric: the geodesic angle of `R_gt · R_pred⁻¹`, in `[0, π]`. Symmetric: the angle between the
/// symmetry axes `R_gt·e` and `R_pred·e`, computed as `angle` says.
pub fn orientation_error(
    orientation_gt: &UnitQuaternion<f64>,
    orientation_pred: &UnitQuaternion<f64>,
    symmetry: SymmetryAxis,
    angle: AxisAngle,
) -> f64 {
    match symmetry.axis() {
        None => {
            let r = orientation_gt * orientation_pred.inverse();
            2.0 * r.vector().norm().atan2(r.w.abs())
        }
        Some(e) => {
            let (a, b) = (orientation_gt * e, orientation_pred * e);
            match angle {
                AxisAngle::Robust => a.cross(&b).norm().atan2(a.dot(&b)),
                AxisAngle::CpasUnclippedArccos => a.dot(&b).acos(),
            }
        }
    }
}

/// The errors of one prediction against its ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseErrors {
    /// Position error, metres.
    pub position_m: f64,
    /// Orientation error, radians (NaN possible only with [`AxisAngle::CpasUnclippedArccos`]).
    pub orientation_rad: f64,
    /// F-score at 1 cm of the posed point sets (see `PointMetrics::at_1cm`), if computed.
    pub fscore: Option<f64>,
}

impl PoseErrors {
    /// Position and orientation errors of `camera_from_object_pred` against `camera_from_object_gt`, with no
    /// F-score.
    pub fn new(
        camera_from_object_gt: &Isometry3<f64>,
        camera_from_object_pred: &Isometry3<f64>,
        symmetry: SymmetryAxis,
        angle: AxisAngle,
    ) -> Self {
        Self {
            position_m: position_error(
                &camera_from_object_gt.translation.vector.into(),
                &camera_from_object_pred.translation.vector.into(),
            ),
            orientation_rad: orientation_error(
                &camera_from_object_gt.rotation,
                &camera_from_object_pred.rotation,
                symmetry,
                angle,
            ),
            fscore: None,
        }
    }

    /// The same errors with an F-score (fraction in `[0, 1]`).
    pub fn with_fscore(self, fscore: f64) -> Self {
        Self {
            fscore: Some(fscore),
            ..self
        }
    }

    /// The orientation error in degrees.
    pub fn orientation_deg(&self) -> f64 {
        self.orientation_rad.to_degrees()
    }
}

/// Correctness thresholds; `None` means that quantity is not checked.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Thresholds {
    /// Largest passing position error, metres.
    pub position_m: Option<f64>,
    /// Largest passing orientation error, degrees (the unit of the cpas configs; compared in radians as
    /// `deg · π / 180`).
    pub orientation_deg: Option<f64>,
    /// Smallest passing F-score at 1 cm.
    pub fscore: Option<f64>,
}

impl Thresholds {
    /// Position and orientation thresholds.
    pub const fn pose(position_m: f64, orientation_deg: f64) -> Self {
        Self {
            position_m: Some(position_m),
            orientation_deg: Some(orientation_deg),
            fscore: None,
        }
    }

    /// Position, orientation and F-score thresholds.
    pub const fn pose_and_fscore(position_m: f64, orientation_deg: f64, fscore: f64) -> Self {
        Self {
            position_m: Some(position_m),
            orientation_deg: Some(orientation_deg),
            fscore: Some(fscore),
        }
    }
}

/// Whether `errors` pass every threshold that is set (cpas `correct_thresh`). A NaN error passes, as in cpas.
///
/// Errors if an F-score threshold is set but `errors.fscore` is `None`.
pub fn correct(errors: &PoseErrors, thresholds: &Thresholds) -> Result<bool, EvalError> {
    if let Some(t) = thresholds.position_m
        && errors.position_m > t
    {
        return Ok(false);
    }
    if let Some(t) = thresholds.orientation_deg
        && errors.orientation_rad > t * std::f64::consts::PI / 180.0
    {
        return Ok(false);
    }
    if let Some(t) = thresholds.fscore {
        let f = errors
            .fscore
            .ok_or(EvalError::MissingFscore { threshold: t })?;
        if f < t {
            return Ok(false);
        }
    }
    Ok(true)
}

/// `correct_10deg2cm`: 2 cm, 10°.
pub const CORRECT_10DEG_2CM: Thresholds = Thresholds::pose(0.02, 10.0);
/// `correct_5deg1cm`: 1 cm, 5°.
pub const CORRECT_5DEG_1CM: Thresholds = Thresholds::pose(0.01, 5.0);
/// `correct_10deg2cm06`: 2 cm, 10°, F-score at 1 cm ≥ 0.6.
pub const CORRECT_10DEG_2CM_F06: Thresholds = Thresholds::pose_and_fscore(0.02, 10.0, 0.6);
/// `correct_5deg1cm08`: 1 cm, 5°, F-score at 1 cm ≥ 0.8.
pub const CORRECT_5DEG_1CM_F08: Thresholds = Thresholds::pose_and_fscore(0.01, 5.0, 0.8);

/// Position thresholds of the `correct_position` sweep, metres (the config's literals).
pub const POSITION_SWEEP_M: [f64; 11] = [
    0.0, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.035, 0.04, 0.045, 0.05,
];
/// Orientation thresholds of the `correct_degree` sweep, degrees.
pub const DEGREE_SWEEP: [f64; 21] = [
    0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0, 16.0,
    17.0, 18.0, 19.0, 20.0,
];
/// F-score thresholds of the `correct_fscore` sweep (the config lists 0.4 twice; it appears once here).
pub const FSCORE_SWEEP: [f64; 21] = [
    0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8,
    0.85, 0.9, 0.95, 1.0,
];

/// A named grid of threshold combinations (a cpas correctness metric): every combination of one position,
/// one orientation and one F-score threshold, `None` meaning unchecked. The IoU axis of cpas is omitted: it
/// is unused (`[null]`) in every config.
#[derive(Debug, Clone, PartialEq)]
pub struct ThresholdGrid {
    /// Metric name, as in the cpas configs (`correct_10deg2cm`, ...).
    pub name: String,
    /// Position thresholds, metres.
    pub position_m: Vec<Option<f64>>,
    /// Orientation thresholds, degrees.
    pub orientation_deg: Vec<Option<f64>>,
    /// F-score thresholds.
    pub fscore: Vec<Option<f64>>,
}

impl ThresholdGrid {
    /// A grid of one cell.
    pub fn single(name: &str, thresholds: Thresholds) -> Self {
        Self {
            name: name.to_owned(),
            position_m: vec![thresholds.position_m],
            orientation_deg: vec![thresholds.orientation_deg],
            fscore: vec![thresholds.fscore],
        }
    }

    /// A sweep over position thresholds (metres), other quantities unchecked.
    pub fn position_sweep(name: &str, thresholds_m: &[f64]) -> Self {
        Self {
            name: name.to_owned(),
            position_m: thresholds_m.iter().copied().map(Some).collect(),
            orientation_deg: vec![None],
            fscore: vec![None],
        }
    }

    /// A sweep over orientation thresholds (degrees), other quantities unchecked.
    pub fn degree_sweep(name: &str, thresholds_deg: &[f64]) -> Self {
        Self {
            name: name.to_owned(),
            position_m: vec![None],
            orientation_deg: thresholds_deg.iter().copied().map(Some).collect(),
            fscore: vec![None],
        }
    }

    /// A sweep over F-score thresholds, other quantities unchecked.
    pub fn fscore_sweep(name: &str, thresholds: &[f64]) -> Self {
        Self {
            name: name.to_owned(),
            position_m: vec![None],
            orientation_deg: vec![None],
            fscore: thresholds.iter().copied().map(Some).collect(),
        }
    }

    /// Every threshold combination, position slowest and F-score fastest (C order of cpas'
    /// `correct_counters[pi, di, ii, fi]`).
    pub fn cells(&self) -> Vec<Thresholds> {
        let mut cells = Vec::with_capacity(self.len());
        for &position_m in &self.position_m {
            for &orientation_deg in &self.orientation_deg {
                for &fscore in &self.fscore {
                    cells.push(Thresholds {
                        position_m,
                        orientation_deg,
                        fscore,
                    });
                }
            }
        }
        cells
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.position_m.len() * self.orientation_deg.len() * self.fscore.len()
    }

    /// Whether the grid has no cell.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether some cell checks the F-score.
    pub fn needs_fscore(&self) -> bool {
        self.fscore.iter().any(Option::is_some)
    }

    /// Correctness of `errors` in every cell, in [`ThresholdGrid::cells`] order.
    pub fn evaluate(&self, errors: &PoseErrors) -> Result<Vec<bool>, EvalError> {
        self.cells().iter().map(|t| correct(errors, t)).collect()
    }
}

/// The correctness metrics of the REAL275 and REDWOOD75 configs, in config order: `correct_position`,
/// `correct_degree`, `correct_fscore`, `correct_10deg2cm`, `correct_5deg1cm`, `correct_10deg2cm06`,
/// `correct_5deg1cm08`.
pub fn cpas_criteria() -> Vec<ThresholdGrid> {
    vec![
        ThresholdGrid::position_sweep("correct_position", &POSITION_SWEEP_M),
        ThresholdGrid::degree_sweep("correct_degree", &DEGREE_SWEEP),
        ThresholdGrid::fscore_sweep("correct_fscore", &FSCORE_SWEEP),
        ThresholdGrid::single("correct_10deg2cm", CORRECT_10DEG_2CM),
        ThresholdGrid::single("correct_5deg1cm", CORRECT_5DEG_1CM),
        ThresholdGrid::single("correct_10deg2cm06", CORRECT_10DEG_2CM_F06),
        ThresholdGrid::single("correct_5deg1cm08", CORRECT_5DEG_1CM_F08),
    ]
}
