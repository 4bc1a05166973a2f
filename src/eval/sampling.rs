//! Uniform, area-weighted point sampling on triangle meshes (the role of Open3D `sample_points_uniformly` in
//! cpas and in the multi-view evaluation, SPEC §7 and §8).
//!
//! The RNG stream differs from Open3D's, so samples agree with the reference statistically, not point by
//! point (SPEC §9 item 12).

use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::EvalError;
use crate::mesh::TriangleMesh;

/// Points sampled per mesh in the multi-view evaluation (SPEC §8).
pub const MULTIVIEW_SAMPLE_COUNT: usize = 20_000;
/// Ground-truth points sampled per object in the cpas evaluation (`num_gt_points`, SPEC §7).
pub const CPAS_GT_SAMPLE_COUNT: usize = 10_000;

/// Samples `n` points uniformly by area on the surface of `mesh`, in the mesh's frame and units.
///
/// A triangle is chosen with probability proportional to its area (cumulative area table and binary search),
/// then a point uniformly inside it (barycentric coordinates from `√r₁`). The result is a deterministic
/// function of `mesh`, `n` and `seed`.
///
/// Errors on a mesh without triangles, with a vertex index out of range, a non-finite vertex, or a total area
/// of zero. Degenerate triangles are allowed and never sampled.
pub fn sample_surface(
    mesh: &TriangleMesh,
    n: usize,
    seed: u64,
) -> Result<Vec<Point3<f64>>, EvalError> {
    let triangles = checked_triangles(mesh)?;
    let mut cumulative = Vec::with_capacity(triangles.len());
    let mut total = 0.0;
    for [a, b, c] in &triangles {
        total += (b - a).cross(&(c - a)).norm() / 2.0;
        cumulative.push(total);
    }
    if !(total > 0.0 && total.is_finite()) {
        return Err(EvalError::ZeroAreaMesh { area: total });
    }

    let last = triangles.len() - 1;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Ok((0..n)
        .map(|_| {
            let u = rng.random::<f64>() * total;
            // First triangle whose cumulative area exceeds u; zero-area triangles are never first. The clamp
            // covers u rounding up to `total`.
            let t = cumulative.partition_point(|&c| c <= u).min(last);
            let [a, b, c] = triangles[t];
            let s = rng.random::<f64>().sqrt();
            let r = rng.random::<f64>();
            Point3::from(a.coords * (1.0 - s) + b.coords * (s * (1.0 - r)) + c.coords * (s * r))
        })
        .collect())
}

/// The corners of every triangle, after checking indices and finiteness.
fn checked_triangles(mesh: &TriangleMesh) -> Result<Vec<[Point3<f64>; 3]>, EvalError> {
    if mesh.triangles.is_empty() {
        return Err(EvalError::EmptyMesh);
    }
    mesh.triangles
        .iter()
        .enumerate()
        .map(|(triangle, t)| {
            let corners = mesh.corners(t).ok_or_else(|| {
                let vertex_count = mesh.vertices.len();
                let vertex = t
                    .iter()
                    .copied()
                    .find(|&v| v as usize >= vertex_count)
                    .unwrap_or(t[0]);
                EvalError::VertexIndexOutOfRange {
                    triangle,
                    vertex,
                    vertex_count,
                }
            })?;
            // Only vertices in use are checked: an unused NaN vertex does not affect sampling.
            match corners
                .iter()
                .zip(t)
                .find(|(p, _)| !p.coords.iter().all(|c| c.is_finite()))
            {
                Some((_, &vertex)) => Err(EvalError::NonFiniteVertex {
                    vertex: vertex as usize,
                }),
                None => Ok(corners),
            }
        })
        .collect()
}
