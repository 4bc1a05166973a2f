//! A map's `scene.json` against a synthetic `groundtruth.json`: objects are matched by category and
//! nearest position (Hungarian assignment, gated); matched pairs get the pose errors of method §7 (world
//! frame) and, when both meshes can be read, the posed point metrics at 1 cm; the rest count as misses and
//! false positives.

use std::path::Path;

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

use super::metrics::PointMetrics;
use super::pose::{AxisAngle, PoseErrors, SymmetryAxis};
use super::sampling::sample_surface;
use crate::export::SceneFile;
use crate::records::groundtruth::GroundTruth;
use crate::track::hungarian;

/// Predictions farther than this from a ground-truth object of their category are not matched to it,
/// metres.
pub const MATCH_RADIUS_M: f64 = 0.15;
/// The paper's named correctness criteria (method §7).
pub const NAMED_CRITERIA: [(&str, super::Thresholds); 4] = [
    ("10° 2 cm", super::pose::CORRECT_10DEG_2CM),
    ("5° 1 cm", super::pose::CORRECT_5DEG_1CM),
    ("10° 2 cm F@1cm ≥ 0.6", super::pose::CORRECT_10DEG_2CM_F06),
    ("5° 1 cm F@1cm ≥ 0.8", super::pose::CORRECT_5DEG_1CM_F08),
];
/// Points sampled per mesh for the shape metrics (method §7: 10,000).
pub const DEFAULT_POINTS: usize = 10_000;

/// One matched pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchedPair {
    /// Ground-truth object id.
    pub gt_id: u16,
    /// Predicted track id.
    pub track_id: usize,
    /// Category.
    pub category: String,
    /// Position error, metres.
    pub position_error_m: f64,
    /// Orientation error (symmetry-aware for bottle, bowl, can), degrees.
    pub orientation_error_deg: f64,
    /// Ratio of the predicted object's size to the true one's: their meshes' largest extents (the SDF
    /// scale normalizes a shape by its largest extent; a fitted aspect, method §5.9, can leave the fitted
    /// shape smaller than its cube, so the cubes no longer compare sizes). The cube ratio when an extent is
    /// missing.
    pub scale_ratio: f64,
    /// Ratio of the predicted SDF cube's scale to the true one (`scale_m` over the ground truth's scale).
    #[serde(default)]
    pub cube_scale_ratio: f64,
    /// Predicted minus true height, metres: the meshes' extents along their own y (up) axis, which is
    /// the height above the table for an upright object.
    #[serde(default)]
    pub height_error_m: f64,
    /// Posed point metrics at 1 cm, if both meshes were available.
    pub shape: Option<ShapeMetrics>,
}

/// Shape metrics of a matched pair (posed point sets, metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShapeMetrics {
    /// Symmetric chamfer distance (mean of accuracy and completeness), metres.
    pub chamfer_m: f64,
    /// Mean accuracy, metres.
    pub accuracy_m: f64,
    /// Mean completeness, metres.
    pub completeness_m: f64,
    /// Precision at 1 cm.
    pub precision_1cm: f64,
    /// Recall at 1 cm.
    pub recall_1cm: f64,
    /// F-score at 1 cm.
    pub fscore_1cm: f64,
}

/// An unmatched object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Unmatched {
    /// Ground-truth id or track id.
    pub id: usize,
    /// Category.
    pub category: String,
}

/// The comparison of one scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneEvaluation {
    /// Matched pairs.
    pub matched: Vec<MatchedPair>,
    /// Ground-truth objects without a prediction.
    pub missed: Vec<Unmatched>,
    /// Predictions without a ground-truth object.
    pub false_positives: Vec<Unmatched>,
    /// Warnings (meshes that could not be read).
    pub warnings: Vec<String>,
    /// How deep each fitted object lies in the recording's free space, when the recording was given
    /// ([`super::free_space`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub free_space: Vec<super::free_space::FreeSpaceRecord>,
    /// Detection counts regardless of category (for scans without masks, where the pipeline decides what
    /// is an object and of which category).
    #[serde(default)]
    pub detection: DetectionCounts,
}

/// What was detected, matching predictions to ground-truth objects by position alone (Hungarian, within
/// [`MATCH_RADIUS_M`]), so that a found object of the wrong category counts as found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DetectionCounts {
    /// Predicted objects.
    pub predictions: usize,
    /// Ground-truth objects.
    pub objects: usize,
    /// Ground-truth objects with a prediction.
    pub found: usize,
    /// Of those, with the right category.
    pub right_category: usize,
}

impl DetectionCounts {
    /// Adds another scene's counts.
    pub fn add(&mut self, o: &DetectionCounts) {
        self.predictions += o.predictions;
        self.objects += o.objects;
        self.found += o.found;
        self.right_category += o.right_category;
    }

    /// Found / predictions (1 when nothing was predicted).
    pub fn precision(&self) -> f64 {
        if self.predictions == 0 {
            1.0
        } else {
            self.found as f64 / self.predictions as f64
        }
    }

    /// Found / objects (1 when there were none).
    pub fn recall(&self) -> f64 {
        if self.objects == 0 {
            1.0
        } else {
            self.found as f64 / self.objects as f64
        }
    }

    /// Right category / found (1 when nothing was found).
    pub fn category_accuracy(&self) -> f64 {
        if self.found == 0 {
            1.0
        } else {
            self.right_category as f64 / self.found as f64
        }
    }
}

/// The category-agnostic [`DetectionCounts`] of a scene.
pub fn detection_counts(scene: &SceneFile, gt: &GroundTruth) -> DetectionCounts {
    let matches = match_by(scene, gt, |_, _| true);
    let found: Vec<(usize, usize)> = matches
        .iter()
        .enumerate()
        .filter_map(|(i, j)| j.map(|j| (i, j)))
        .collect();
    DetectionCounts {
        predictions: scene.objects.len(),
        objects: gt.objects.len(),
        found: found.len(),
        right_category: found
            .iter()
            .filter(|&&(i, j)| gt.objects[i].category == scene.objects[j].category)
            .count(),
    }
}

impl SceneEvaluation {
    /// The pose errors of each matched pair (with its F-score when computed), for the aggregate tables.
    pub fn pose_errors(&self) -> Vec<(String, PoseErrors)> {
        self.matched
            .iter()
            .map(|m| {
                let e = PoseErrors {
                    position_m: m.position_error_m,
                    orientation_rad: m.orientation_error_deg.to_radians(),
                    fscore: m.shape.map(|s| s.fscore_1cm),
                };
                (m.category.clone(), e)
            })
            .collect()
    }
}

pub use super::mesh_source::MeshSource;

fn load_posed_points(
    meshes: &(impl MeshSource + ?Sized),
    name: &str,
    pose: &Isometry3<f64>,
    n: usize,
    seed: u64,
) -> Result<Vec<Point3<f64>>, String> {
    let mesh = meshes.mesh(name)?;
    let pts = sample_surface(&mesh, n, seed).map_err(|e| format!("{name}: {e}"))?;
    Ok(pts.into_iter().map(|p| pose * p).collect())
}

/// Compares `scene` (its meshes relative to `scene_dir`) with `gt` (meshes relative to `gt_dir`).
/// `points` per mesh for the shape metrics (0 skips them); `seed` makes the sampling reproducible.
pub fn evaluate_scene(
    scene: &SceneFile,
    scene_dir: &Path,
    gt: &GroundTruth,
    gt_dir: &Path,
    points: usize,
    seed: u64,
) -> SceneEvaluation {
    evaluate_scene_with(scene, scene_dir, gt, gt_dir, points, seed)
}

/// [`evaluate_scene`] with the meshes from any [`MeshSource`]: a folder, or meshes in memory, so that a
/// map result can be evaluated without writing it first.
pub fn evaluate_scene_with(
    scene: &SceneFile,
    scene_meshes: &(impl MeshSource + ?Sized),
    gt: &GroundTruth,
    gt_meshes: &(impl MeshSource + ?Sized),
    points: usize,
    seed: u64,
) -> SceneEvaluation {
    let m = scene.objects.len();
    let mut warnings = Vec::new();
    // For each ground-truth object the prediction it is matched with, if any.
    let matches = match_objects(scene, gt);
    let mut matched = Vec::new();
    let mut missed = Vec::new();
    let mut used = vec![false; m];
    for (i, g) in gt.objects.iter().enumerate() {
        let Some(j) = matches[i] else {
            missed.push(Unmatched {
                id: g.id as usize,
                category: g.category.clone(),
            });
            continue;
        };
        used[j] = true;
        let p = &scene.objects[j];
        let (Some(gt_pose), Some(pred_pose)) = (
            g.world_from_object.to_isometry(),
            p.world_from_object.to_isometry(),
        ) else {
            continue;
        };
        let errors = PoseErrors::new(
            &gt_pose,
            &pred_pose,
            if g.symmetric_about_y {
                SymmetryAxis::Y
            } else {
                SymmetryAxis::for_category(&g.category).unwrap_or(SymmetryAxis::Asymmetric)
            },
            AxisAngle::Robust,
        );
        let shape = if points > 0 {
            let gt_points = load_posed_points(gt_meshes, &g.mesh, &gt_pose, points, seed);
            let pred_points = match &p.mesh {
                Some(mesh) => {
                    load_posed_points(scene_meshes, mesh, &pred_pose, points, seed.wrapping_add(1))
                }
                None => Err(format!("track {}: no mesh in the scene file", p.track_id)),
            };
            match (gt_points, pred_points) {
                (Ok(a), Ok(b)) => match PointMetrics::compute(
                    &a,
                    &b,
                    &[super::FSCORE_THRESHOLD_M],
                    super::DistanceScale::Metric,
                ) {
                    Ok(pm) => pm.at(super::FSCORE_THRESHOLD_M).map(|t| ShapeMetrics {
                        chamfer_m: pm.symmetric_chamfer,
                        accuracy_m: pm.mean_accuracy,
                        completeness_m: pm.mean_completeness,
                        precision_1cm: t.precision,
                        recall_1cm: t.recall,
                        fscore_1cm: t.fscore,
                    }),
                    Err(e) => {
                        warnings.push(format!("object {}: {e}", g.id));
                        None
                    }
                },
                (Err(e), _) | (_, Err(e)) => {
                    warnings.push(format!("object {}: shape metrics skipped: {e}", g.id));
                    None
                }
            }
        } else {
            None
        };
        matched.push(MatchedPair {
            gt_id: g.id,
            track_id: p.track_id,
            category: g.category.clone(),
            position_error_m: errors.position_m,
            orientation_error_deg: errors.orientation_deg(),
            scale_ratio: size_ratio(&p.extents_m, &g.extents).unwrap_or(p.scale_m / g.scale),
            cube_scale_ratio: p.scale_m / g.scale,
            height_error_m: p.extents_m[1] - g.extents[1],
            shape,
        });
    }
    let false_positives = scene
        .objects
        .iter()
        .zip(&used)
        .filter(|(_, u)| !**u)
        .map(|(p, _)| Unmatched {
            id: p.track_id,
            category: p.category.clone(),
        })
        .collect();
    SceneEvaluation {
        matched,
        missed,
        false_positives,
        warnings,
        free_space: Vec::new(),
        detection: detection_counts(scene, gt),
    }
}

/// The prediction matched with each ground-truth object: same category, within [`MATCH_RADIUS_M`], one
/// to one, by the least total distance (Hungarian, with a "no match" column per object at the gate).
fn match_objects(scene: &SceneFile, gt: &GroundTruth) -> Vec<Option<usize>> {
    match_by(scene, gt, |p, g| p.category == g.category)
}

/// [`match_objects`] with `compatible(prediction, truth)` in place of the category test.
fn match_by(
    scene: &SceneFile,
    gt: &GroundTruth,
    compatible: impl Fn(
        &crate::export::SceneObject,
        &crate::records::groundtruth::GroundTruthObject,
    ) -> bool,
) -> Vec<Option<usize>> {
    let (n, m) = (gt.objects.len(), scene.objects.len());
    // Cost: distance for same-category pairs within the gate; the "no match" columns cost the gate.
    let cols = m + n;
    let mut costs = vec![f64::INFINITY; n * cols];
    for (i, g) in gt.objects.iter().enumerate() {
        let gp = g.world_from_object.translation;
        for (j, p) in scene.objects.iter().enumerate() {
            let pp = p.world_from_object.translation;
            let d = ((gp[0] - pp[0]).powi(2) + (gp[1] - pp[1]).powi(2) + (gp[2] - pp[2]).powi(2))
                .sqrt();
            costs[i * cols + j] = if compatible(p, g) && d <= MATCH_RADIUS_M {
                d
            } else {
                1e6
            };
        }
        for k in 0..n {
            costs[i * cols + m + k] = if k == i { MATCH_RADIUS_M } else { 1e6 };
        }
    }
    let assignment = if n > 0 {
        hungarian::assign(&costs, n, cols)
    } else {
        Vec::new()
    };
    (0..n)
        .map(|i| {
            let j = assignment[i];
            (j < m && costs[i * cols + j] <= MATCH_RADIUS_M).then_some(j)
        })
        .collect()
}

impl SceneEvaluation {
    /// Fraction of ground-truth objects that were found and meet `thresholds` (misses count as wrong).
    pub fn correct_fraction(&self, thresholds: &super::Thresholds) -> f64 {
        let total = self.matched.len() + self.missed.len();
        if total == 0 {
            return 0.0;
        }
        let ok = self
            .pose_errors()
            .iter()
            .filter(|(_, e)| super::correct(e, thresholds).unwrap_or(false))
            .count();
        ok as f64 / total as f64
    }

    /// A Markdown report: one row per matched object, then misses, false positives and the correct
    /// fractions of the paper's criteria.
    pub fn to_markdown(&self) -> String {
        let mut s = String::from(
            "| GT | track | category | position error (mm) | orientation error (°) | size ratio (cube scale ratio) | CD (mm) | P@1cm | R@1cm | F@1cm |\n|---|---|---|---|---|---|---|---|---|---|\n",
        );
        for m in &self.matched {
            let shape = m.shape.map_or("| – | – | – | – |".to_string(), |x| {
                format!(
                    "| {:.1} | {:.3} | {:.3} | {:.3} |",
                    x.chamfer_m * 1e3,
                    x.precision_1cm,
                    x.recall_1cm,
                    x.fscore_1cm
                )
            });
            s += &format!(
                "| {} | {} | {} | {:.1} | {:.1} | {:.3} ({:.3}) {}\n",
                m.gt_id,
                m.track_id,
                m.category,
                m.position_error_m * 1e3,
                m.orientation_error_deg,
                m.scale_ratio,
                m.cube_scale_ratio,
                shape
            );
        }
        s += "\n";
        for (what, list) in [
            ("missed", &self.missed),
            ("false positives", &self.false_positives),
        ] {
            let names: Vec<String> = list
                .iter()
                .map(|u| format!("{} {}", u.category, u.id))
                .collect();
            s += &format!(
                "{what}: {}\n",
                if names.is_empty() {
                    "none".into()
                } else {
                    names.join(", ")
                }
            );
        }
        s += "\n| criterion | correct |\n|---|---|\n";
        for (name, t) in NAMED_CRITERIA {
            s += &format!("| {name} | {:.3} |\n", self.correct_fraction(&t));
        }
        if !self.free_space.is_empty() {
            s += "\n";
            s += &super::free_space::free_space_markdown(&self.free_space);
        }
        s
    }
}

/// Ratio of the largest of `predicted` extents to the largest of `truth` (metres), if both are positive.
fn size_ratio(predicted: &[f64; 3], truth: &[f64; 3]) -> Option<f64> {
    let largest = |e: &[f64; 3]| e.iter().copied().fold(0.0f64, f64::max);
    let (p, t) = (largest(predicted), largest(truth));
    (p > 0.0 && t > 0.0 && p.is_finite() && t.is_finite()).then(|| p / t)
}
