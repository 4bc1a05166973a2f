//! VAE reconstruction quality on held-out shapes (issue bar: F@1cm ≥ 0.95): each held-out SDF is encoded
//! (latent = the encoder mean), decoded, meshed by marching cubes at the zero level and compared with the
//! shape's ground-truth mesh (its outer surface: the faces of overlapping parts embedded in another part
//! are not sampled), both at the category's nominal size (SDF scale = extent_mean / 2), by the
//! method §7 metrics on 10,000 surface samples each. The target grid itself is meshed and compared the same
//! way: that is the ceiling the 64³ representation allows, so a VAE below the bar can be told apart from a
//! grid too coarse for the family.

use serde::Serialize;

use crate::eval::{DistanceScale, PointMetrics, sample_outer_surface, sample_surface};
use crate::mesh::extract_surface;
use crate::shape::{FastVae, StateDict};
use crate::synth::dataset::{ShapeDataset, Split};
use crate::synth::mesh_sdf::normalization;

/// The stricter F-score threshold reported beside F@1cm, metres.
pub const STRICT_THRESHOLD_M: f64 = 0.005;
/// Surface samples per mesh (cpas `num_points`).
pub const QUALITY_SAMPLES: usize = 10_000;

/// Metrics of one held-out shape.
#[derive(Debug, Clone, Serialize)]
pub struct ShapeQuality {
    /// Shape index.
    pub index: u64,
    /// Symmetric chamfer distance, metres.
    pub chamfer_m: f64,
    /// F-score at 1 cm.
    pub fscore_1cm: f64,
    /// F-score at 5 mm (stricter: F@1cm saturates for small objects).
    pub fscore_5mm: f64,
    /// F-score at 1 cm of the target grid's own surface (the representation's ceiling).
    pub target_fscore_1cm: f64,
    /// F-score at 5 mm of the target grid's own surface.
    pub target_fscore_5mm: f64,
}

/// Aggregate quality.
#[derive(Debug, Clone, Serialize)]
pub struct VaeQuality {
    /// Nominal SDF scale used, metres.
    pub nominal_scale_m: f64,
    /// Per shape.
    pub shapes: Vec<ShapeQuality>,
    /// Mean chamfer, metres.
    pub mean_chamfer_m: f64,
    /// Mean F@1cm.
    pub mean_fscore_1cm: f64,
    /// Mean F@5mm.
    pub mean_fscore_5mm: f64,
    /// Shapes whose reconstruction had no surface (counted as F = 0).
    pub empty: usize,
    /// Mean F@1cm of the target grids' own surfaces: what a perfect VAE would reach.
    pub target_mean_fscore_1cm: f64,
    /// Mean F@5mm of the target grids' own surfaces.
    pub target_mean_fscore_5mm: f64,
}

/// Chamfer, F@1cm and F@5mm of the zero level of `grid` (at `scale_m`) against `gt_points`; `None` when
/// the grid has no surface.
fn grid_metrics(
    grid: &crate::shape::SdfGrid,
    scale_m: f64,
    gt_points: &[nalgebra::Point3<f64>],
    seed: u64,
) -> Result<Option<(f64, f64, f64)>, String> {
    let Ok(mesh) = extract_surface(grid, 0.0, scale_m) else {
        return Ok(None);
    };
    let points = sample_surface(&mesh, QUALITY_SAMPLES, seed).map_err(|e| e.to_string())?;
    let m = PointMetrics::compute(
        gt_points,
        &points,
        &[STRICT_THRESHOLD_M],
        DistanceScale::Metric,
    )
    .map_err(|e| e.to_string())?;
    Ok(Some((
        m.symmetric_chamfer,
        m.at_1cm.fscore,
        m.thresholds.first().map_or(0.0, |t| t.fscore),
    )))
}

/// Evaluates VAE weights (`StateDict` in PyTorch layout) on the held-out split of a procedural dataset.
pub fn vae_quality(
    weights: &StateDict,
    dataset: &ShapeDataset,
    nominal_scale_m: f64,
    max_shapes: usize,
) -> Result<VaeQuality, String> {
    let vae = FastVae::from_state_dict(weights).map_err(|e| e.to_string())?;
    if dataset.manifest.family.is_none() {
        return Err("only procedural datasets carry ground-truth meshes".into());
    }
    let mut shapes = Vec::new();
    let mut empty = 0;
    for entry in dataset.entries(Split::HeldOut).into_iter().take(max_shapes) {
        let target = dataset.load(entry).map_err(|e| e.to_string())?;
        let (mean, _) = vae.encode(&target).map_err(|e| e.to_string())?;
        let recon = vae.decoder().forward(&mean).map_err(|e| e.to_string())?;
        let gt_mesh = dataset
            .manifest
            .procedural_mesh(entry.index)
            .ok_or("only procedural datasets carry ground-truth meshes")?;
        let norm = normalization(&gt_mesh).map_err(|e| e.to_string())?;
        let mut gt = gt_mesh.clone();
        gt.map_vertices(|v| {
            nalgebra::Point3::from(norm.transform_point(&v).coords * nominal_scale_m)
        });
        let gt_points =
            sample_outer_surface(&gt, QUALITY_SAMPLES, entry.index).map_err(|e| e.to_string())?;
        let target_f = grid_metrics(&target, nominal_scale_m, &gt_points, entry.index + 2)?
            .map_or((0.0, 0.0), |(_, f1, f5)| (f1, f5));
        let Some((chamfer_m, fscore_1cm, fscore_5mm)) =
            grid_metrics(&recon, nominal_scale_m, &gt_points, entry.index + 1)?
        else {
            empty += 1;
            shapes.push(ShapeQuality {
                index: entry.index,
                chamfer_m: f64::NAN,
                fscore_1cm: 0.0,
                fscore_5mm: 0.0,
                target_fscore_1cm: target_f.0,
                target_fscore_5mm: target_f.1,
            });
            continue;
        };
        shapes.push(ShapeQuality {
            index: entry.index,
            chamfer_m,
            fscore_1cm,
            fscore_5mm,
            target_fscore_1cm: target_f.0,
            target_fscore_5mm: target_f.1,
        });
    }
    if shapes.is_empty() {
        return Err("the dataset has no held-out shapes".into());
    }
    let finite: Vec<f64> = shapes
        .iter()
        .map(|s| s.chamfer_m)
        .filter(|c| c.is_finite())
        .collect();
    Ok(VaeQuality {
        nominal_scale_m,
        mean_chamfer_m: finite.iter().sum::<f64>() / finite.len().max(1) as f64,
        mean_fscore_1cm: shapes.iter().map(|s| s.fscore_1cm).sum::<f64>() / shapes.len() as f64,
        mean_fscore_5mm: shapes.iter().map(|s| s.fscore_5mm).sum::<f64>() / shapes.len() as f64,
        target_mean_fscore_1cm: shapes.iter().map(|s| s.target_fscore_1cm).sum::<f64>()
            / shapes.len() as f64,
        target_mean_fscore_5mm: shapes.iter().map(|s| s.target_fscore_5mm).sum::<f64>()
            / shapes.len() as f64,
        shapes,
        empty,
    })
}
