//! Backward pass: the analytic first-order depth gradient of method §4.2.

use rayon::prelude::*;

use super::sampling::{GridView, corner_weights, cuda_corner_weights};
use super::trace::{TraceFrame, unit_ray};
use super::{
    ObjectGradients, PoseAccumulator, PoseGradient, RenderError, RenderOptions, Rendering,
    rotation_matrix,
};
use crate::geometry::{PinholeCamera, Similarity};
use crate::shape::SdfGrid;

/// One task's pose accumulation and its SDF contributions (corner-000 index, 8 weighted corner values).
type ChunkGradient = (PoseAccumulator, Vec<(u32, [f32; 8])>);

/// Hits per parallel task of the backward pass (fixed, so that sums do not depend on the thread count).
const HITS_PER_TASK: usize = 512;

impl Rendering {
    /// Gradients of a loss `L` given `grad_depth[i] = dL/dD̂` for hit `i` of [`Rendering::hits`] (metres⁻¹
    /// in loss units): pose gradient in the camera frame and a dense R³ SDF gradient.
    ///
    /// `sdf`, `camera` and `camera_from_object` must be those of the forward pass (checked: camera and pose
    /// exactly, the grid by resolution).
    pub fn backward(
        &self,
        sdf: &SdfGrid,
        camera: &PinholeCamera,
        camera_from_object: &Similarity,
        grad_depth: &[f64],
        options: &RenderOptions,
    ) -> Result<ObjectGradients, RenderError> {
        let mut grad_sdf = vec![0.0f32; sdf.values().len()];
        let pose = self.accumulate_backward(
            sdf,
            camera,
            camera_from_object,
            grad_depth,
            options,
            &mut grad_sdf,
        )?;
        Ok(ObjectGradients {
            pose,
            sdf: grad_sdf,
        })
    }

    /// Like [`Rendering::backward`], but adds the SDF gradient into `grad_sdf` (R³ values, `[x][y][z]` C order)
    /// and returns only the pose gradient (camera frame). Lets several views and losses share one buffer.
    pub fn accumulate_backward(
        &self,
        sdf: &SdfGrid,
        camera: &PinholeCamera,
        camera_from_object: &Similarity,
        grad_depth: &[f64],
        options: &RenderOptions,
        grad_sdf: &mut [f32],
    ) -> Result<PoseGradient, RenderError> {
        self.check_backward_inputs(sdf, camera, camera_from_object, grad_depth, grad_sdf)?;
        let grid = GridView::new(sdf);
        let frame = TraceFrame::new(camera_from_object, 0.0);
        let q = camera_from_object.isometry.rotation;
        let r = rotation_matrix(&q);
        let p = camera_from_object.isometry.translation.vector;
        let p = [p.x, p.y, p.z];
        let width = camera.width;
        let ray = |pixel: u32| -> [f64; 3] {
            let v = pixel / width;
            let u = pixel - v * width;
            unit_ray(
                (u as f64 - camera.cx) / camera.fx,
                (v as f64 - camera.cy) / camera.fy,
            )
        };
        let inv_step = grid.inv_step;
        let hits = self.hits();

        let scale = camera_from_object.scale;
        let cuda = options.cuda_sdf_gradient_bug;

        // Pose: one more sphere-tracing step at the hit, D' = d.z (t + s·SDF(Rᵀ(t d − p)/s)). The per-hit SDF
        // contributions ∂D/∂sdf[corner] = w_corner · s · d.z are computed here too and scattered afterwards.
        let parts: Vec<ChunkGradient> = hits
            .par_chunks(HITS_PER_TASK)
            .zip(grad_depth.par_chunks(HITS_PER_TASK))
            .map(|(hits, grads)| {
                let mut acc = PoseAccumulator::default();
                let mut scatter = Vec::with_capacity(hits.len());
                for (hit, &g) in hits.iter().zip(grads) {
                    if g == 0.0 {
                        continue;
                    }
                    let d = ray(hit.pixel);
                    let (value, grad_c) = grid.value_and_gradient(&hit.cell);
                    let grad_n = [
                        grad_c[0] * inv_step,
                        grad_c[1] * inv_step,
                        grad_c[2] * inv_step,
                    ];
                    let n = frame.point(hit.t, &frame.to_object(&d));
                    let v = [
                        hit.t * d[0] - p[0],
                        hit.t * d[1] - p[1],
                        hit.t * d[2] - p[2],
                    ];
                    acc.add(g * d[2], value, grad_n, n, v);
                    let coef = g * scale * d[2];
                    let weights = if cuda {
                        cuda_corner_weights(hit.cell.frac)
                    } else {
                        corner_weights(hit.cell.frac)
                    };
                    scatter.push((hit.cell.base, weights.map(|w| (coef * w) as f32)));
                }
                (acc, scatter)
            })
            .collect();
        let offsets = grid.corner_offsets();
        let mut total = PoseAccumulator::default();
        for (acc, scatter) in &parts {
            total = total.merge(acc);
            for (base, contributions) in scatter {
                let base = *base as usize;
                for (offset, c) in offsets.iter().zip(contributions) {
                    if let Some(slot) = grad_sdf.get_mut(base + offset) {
                        *slot += c;
                    }
                }
            }
        }
        let pose = total.finish(&q, &r);
        Ok(pose)
    }

    fn check_backward_inputs(
        &self,
        sdf: &SdfGrid,
        camera: &PinholeCamera,
        camera_from_object: &Similarity,
        grad_depth: &[f64],
        grad_sdf: &[f32],
    ) -> Result<(), RenderError> {
        if grad_depth.len() != self.hits().len() {
            return Err(RenderError::GradientLength {
                expected: self.hits().len(),
                found: grad_depth.len(),
            });
        }
        if sdf.resolution() != self.resolution {
            return Err(RenderError::Mismatch(format!(
                "SDF resolution {} but the forward pass used {}",
                sdf.resolution(),
                self.resolution
            )));
        }
        if grad_sdf.len() != sdf.values().len() {
            return Err(RenderError::Mismatch(format!(
                "SDF gradient buffer has {} values, the grid {}",
                grad_sdf.len(),
                sdf.values().len()
            )));
        }
        if *camera != self.camera {
            return Err(RenderError::Mismatch(format!(
                "camera {camera:?} but the forward pass used {:?}",
                self.camera
            )));
        }
        if *camera_from_object != self.camera_from_object {
            return Err(RenderError::Mismatch(
                "camera_from_object differs from the forward pass".into(),
            ));
        }
        Ok(())
    }
}
