//! Uniform, area-weighted point sampling on triangle meshes (the role of Open3D `sample_points_uniformly` in
//! cpas and in the multi-view evaluation, method §7 and §8).
//!
//! The RNG stream differs from Open3D's, so samples agree with the reference statistically, not point by
//! point (method §9 item 12).

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::EvalError;
use crate::mesh::TriangleMesh;
use crate::synth::winding::WindingNumber;

/// Points sampled per mesh in the multi-view evaluation (method §8).
pub const MULTIVIEW_SAMPLE_COUNT: usize = 20_000;
/// Ground-truth points sampled per object in the cpas evaluation (`num_gt_points`, method §7).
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
    let sampler = AreaSampler::new(&triangles)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Ok((0..n)
        .map(|_| sampler.draw(&triangles, &mut rng).0)
        .collect())
}

/// Offset along the face normal at which a sample's winding number is taken, as a fraction of the mesh's
/// bounding-box diagonal: far enough from the face for a stable value, well below any part's thickness.
const OUTER_PROBE_OFFSET: f64 = 1e-4;
/// A probe whose winding number is at least this in magnitude lies inside a part (another one, or its
/// own when the faces point inward).
const INSIDE_PART: f64 = 0.5;
/// Rounds of drawing before [`sample_outer_surface`] gives up (each draws `n` candidates).
const OUTER_SAMPLE_ROUNDS: usize = 64;

/// Like [`sample_surface`], but only on the outer boundary of the solid that the mesh's closed,
/// outward-oriented parts enclose: a sample is kept only if a probe just outside its face (along the face
/// normal) has a winding number below ½ in magnitude.
///
/// Procedural shapes are unions of overlapping closed parts (a camera body with a grip and a lens barrel
/// pushed into it); the faces embedded in another part are no surface of the object, and an SDF of the
/// object has no zero level there, so sampling them would count as missed surface. Coincident faces of
/// two parts (a shared flat patch) are both kept, so such a patch is sampled twice as densely.
///
/// Errors as [`sample_surface`], and when fewer than `n` samples survive `64·n` candidates (a mesh with
/// inward-facing normals).
pub fn sample_outer_surface(
    mesh: &TriangleMesh,
    n: usize,
    seed: u64,
) -> Result<Vec<Point3<f64>>, EvalError> {
    let triangles = checked_triangles(mesh)?;
    let sampler = AreaSampler::new(&triangles)?;
    let (lo, hi) = triangles.iter().flatten().fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(&p.coords), hi.sup(&p.coords)),
    );
    let offset = OUTER_PROBE_OFFSET * (hi - lo).norm();
    let winding = WindingNumber::new(mesh);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut kept = Vec::with_capacity(n);
    for _ in 0..OUTER_SAMPLE_ROUNDS {
        let candidates: Vec<(Point3<f64>, usize)> =
            (0..n).map(|_| sampler.draw(&triangles, &mut rng)).collect();
        let outer: Vec<bool> = candidates
            .par_iter()
            .map(|(p, t)| {
                let [a, b, c] = triangles[*t];
                let normal = (b - a).cross(&(c - a)).normalize();
                winding.at(&(p + normal * offset)).abs() < INSIDE_PART
            })
            .collect();
        kept.extend(
            candidates
                .into_iter()
                .zip(outer)
                .filter(|(_, o)| *o)
                .map(|((p, _), _)| p),
        );
        if kept.len() >= n {
            kept.truncate(n);
            return Ok(kept);
        }
    }
    Err(EvalError::NoOuterSurface {
        kept: kept.len(),
        candidates: n * OUTER_SAMPLE_ROUNDS,
    })
}

/// Area-proportional triangle choice: the cumulative area table.
struct AreaSampler {
    cumulative: Vec<f64>,
    total: f64,
}

impl AreaSampler {
    fn new(triangles: &[[Point3<f64>; 3]]) -> Result<Self, EvalError> {
        let mut cumulative = Vec::with_capacity(triangles.len());
        let mut total = 0.0;
        for [a, b, c] in triangles {
            total += (b - a).cross(&(c - a)).norm() / 2.0;
            cumulative.push(total);
        }
        if !(total > 0.0 && total.is_finite()) {
            return Err(EvalError::ZeroAreaMesh { area: total });
        }
        Ok(Self { cumulative, total })
    }

    /// One uniform sample and the index of its triangle.
    fn draw(&self, triangles: &[[Point3<f64>; 3]], rng: &mut ChaCha8Rng) -> (Point3<f64>, usize) {
        let u = rng.random::<f64>() * self.total;
        // First triangle whose cumulative area exceeds u; zero-area triangles are never first. The clamp
        // covers u rounding up to `total`.
        let t = self
            .cumulative
            .partition_point(|&c| c <= u)
            .min(triangles.len() - 1);
        let [a, b, c] = triangles[t];
        let s = rng.random::<f64>().sqrt();
        let r = rng.random::<f64>();
        (
            Point3::from(a.coords * (1.0 - s) + b.coords * (s * (1.0 - r)) + c.coords * (s * r)),
            t,
        )
    }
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
