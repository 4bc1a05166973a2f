//! VAE reconstruction quality on held-out shapes (issue bar: F@1cm ≥ 0.95): each held-out SDF is encoded
//! (latent = the encoder mean), decoded, meshed by marching cubes at the zero level and compared with the
//! shape's ground-truth mesh, both at the category's nominal size (SDF scale = extent_mean / 2), by the
//! SPEC §7 metrics on 10,000 surface samples each.

use serde::Serialize;

use crate::eval::{DistanceScale, PointMetrics, sample_surface};
use crate::mesh::extract_surface;
use crate::shape::{FastVae, StateDict};
use crate::synth::dataset::{ShapeDataset, Split, procedural_shape};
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
}

/// Evaluates VAE weights (`StateDict` in PyTorch layout) on the held-out split of a procedural dataset.
pub fn vae_quality(
    weights: &StateDict,
    dataset: &ShapeDataset,
    nominal_scale_m: f64,
    max_shapes: usize,
) -> Result<VaeQuality, String> {
    let vae = FastVae::from_state_dict(weights).map_err(|e| e.to_string())?;
    let family = dataset
        .manifest
        .family
        .ok_or("only procedural datasets carry ground-truth meshes")?;
    let mut shapes = Vec::new();
    let mut empty = 0;
    for entry in dataset.entries(Split::HeldOut).into_iter().take(max_shapes) {
        let target = dataset.load(entry).map_err(|e| e.to_string())?;
        let (mean, _) = vae.encode(&target).map_err(|e| e.to_string())?;
        let recon = vae.decoder().forward(&mean).map_err(|e| e.to_string())?;
        let gt_mesh = procedural_shape(family, dataset.manifest.seed, entry.index);
        let norm = normalization(&gt_mesh).map_err(|e| e.to_string())?;
        let mut gt = gt_mesh.clone();
        gt.map_vertices(|v| {
            nalgebra::Point3::from(norm.transform_point(&v).coords * nominal_scale_m)
        });
        let gt_points =
            sample_surface(&gt, QUALITY_SAMPLES, entry.index).map_err(|e| e.to_string())?;
        let Ok(rec_mesh) = extract_surface(&recon, 0.0, nominal_scale_m) else {
            empty += 1;
            shapes.push(ShapeQuality {
                index: entry.index,
                chamfer_m: f64::NAN,
                fscore_1cm: 0.0,
                fscore_5mm: 0.0,
            });
            continue;
        };
        let rec_points = sample_surface(&rec_mesh, QUALITY_SAMPLES, entry.index + 1)
            .map_err(|e| e.to_string())?;
        let m = PointMetrics::compute(
            &gt_points,
            &rec_points,
            &[STRICT_THRESHOLD_M],
            DistanceScale::Metric,
        )
        .map_err(|e| e.to_string())?;
        shapes.push(ShapeQuality {
            index: entry.index,
            chamfer_m: m.symmetric_chamfer,
            fscore_1cm: m.at_1cm.fscore,
            fscore_5mm: m.thresholds.first().map_or(0.0, |t| t.fscore),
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
        shapes,
        empty,
    })
}
