//! Mesh → SDF: any triangle mesh, normalized as method §1.4 (bounding-box centre at the origin, longest side
//! scaled to 2 × 0.9375 so two voxels of padding remain at R = 64), sampled on the vertex grid of
//! [`SdfGrid`] in normalized units. Unsigned distances come from parry3d's BVH point projection; the sign
//! from the generalized winding number, so open (non-watertight) meshes get the right sign away from their
//! holes. Meshes whose SDF jumps between neighbouring voxels are rejected as method §1.4 step 5 does.

use nalgebra::{Point3, Translation3, UnitQuaternion};
use rayon::prelude::*;

use super::winding::WindingNumber;
use crate::geometry::Similarity;
use crate::mesh::TriangleMesh;
use crate::shape::SdfGrid;

/// Fraction of the cube's side the longest mesh side spans after normalization: (64 − 2·2)/64.
pub const NORMALIZED_EXTENT: f64 = 0.9375;
/// Magnitude of the winding number above which a point is inside (the magnitude, so that a mesh whose
/// faces all point inward still has an inside).
const INSIDE_WINDING: f64 = 0.5;
/// Smallest accepted SDF resolution (voxels per side).
pub const MIN_SDF_RESOLUTION: usize = 8;
/// Largest accepted SDF resolution: 256³ values are 64 MiB; beyond that the grid (and the time to fill
/// it) is out of proportion to what the models use (64).
pub const MAX_SDF_RESOLUTION: usize = 256;
/// method §1.4 step 5: largest allowed difference between neighbouring voxels, in units of `2/R·√3`.
const NEIGHBOUR_JUMP_FACTOR: f64 = 1.1;

/// Why a mesh cannot be turned into an SDF.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MeshSdfError {
    /// No triangle, or all vertices coincide.
    #[error("mesh is empty or degenerate ({triangles} triangles, longest side {extent:e})")]
    Degenerate {
        /// Triangle count.
        triangles: usize,
        /// Longest bounding-box side.
        extent: f64,
    },
    /// A vertex coordinate is NaN or infinite.
    #[error("vertex {index} is not finite: {value:?}")]
    NonFinite {
        /// Vertex index.
        index: usize,
        /// Its coordinates.
        value: [f64; 3],
    },
    /// A triangle refers to a vertex that does not exist.
    #[error("triangle {index} refers to vertex {vertex}, but the mesh has {count} vertices")]
    BadIndex {
        /// Triangle index.
        index: usize,
        /// The vertex index.
        vertex: u32,
        /// Vertex count.
        count: usize,
    },
    /// The resolution is outside [`MIN_SDF_RESOLUTION`]..=[`MAX_SDF_RESOLUTION`].
    #[error("SDF resolution {0} is outside {MIN_SDF_RESOLUTION}..={MAX_SDF_RESOLUTION}")]
    Resolution(usize),
    /// No grid point is inside the mesh: it encloses no volume (a single triangle, a flat or open
    /// surface).
    #[error(
        "the mesh encloses no volume: no grid point is inside it ({triangles} triangles; an open or flat \
         surface has no inside)"
    )]
    NoInside {
        /// Triangle count.
        triangles: usize,
    },
    /// The sign field is inconsistent (holes, flipped parts): neighbouring voxels jump.
    #[error(
        "rejected: SDF jumps by {jump:.4} between neighbouring voxels at [{ix}][{iy}][{iz}] (limit {limit:.4}); \
         the mesh likely has large holes or inconsistently oriented parts"
    )]
    Inconsistent {
        /// Largest jump found.
        jump: f64,
        /// Limit.
        limit: f64,
        /// Voxel x index.
        ix: usize,
        /// Voxel y index.
        iy: usize,
        /// Voxel z index.
        iz: usize,
    },
}

/// Checks vertices and indices.
pub fn validate_mesh(mesh: &TriangleMesh) -> Result<(), MeshSdfError> {
    if let Some((index, v)) = mesh
        .vertices
        .iter()
        .enumerate()
        .find(|(_, v)| !v.coords.iter().all(|c| c.is_finite()))
    {
        return Err(MeshSdfError::NonFinite {
            index,
            value: [v.x, v.y, v.z],
        });
    }
    for (index, t) in mesh.triangles.iter().enumerate() {
        if let Some(&vertex) = t.iter().find(|&&i| i as usize >= mesh.vertices.len()) {
            return Err(MeshSdfError::BadIndex {
                index,
                vertex,
                count: mesh.vertices.len(),
            });
        }
    }
    let extent = mesh.bounds().map_or(0.0, |(lo, hi)| (hi - lo).max());
    if mesh.triangles.is_empty() || extent <= 0.0 {
        return Err(MeshSdfError::Degenerate {
            triangles: mesh.triangles.len(),
            extent,
        });
    }
    Ok(())
}

/// The transform `normalized_from_mesh` of method §1.4: subtract the bounding-box centre, scale the longest
/// side to `2 × NORMALIZED_EXTENT`.
pub fn normalization(mesh: &TriangleMesh) -> Result<Similarity, MeshSdfError> {
    validate_mesh(mesh)?;
    let (lo, hi) = mesh.bounds().ok_or(MeshSdfError::Degenerate {
        triangles: 0,
        extent: 0.0,
    })?;
    let centre = nalgebra::center(&lo, &hi);
    let s = 2.0 * NORMALIZED_EXTENT / (hi - lo).max();
    Ok(Similarity::new(
        nalgebra::Isometry3::from_parts(
            Translation3::from(-centre.coords * s),
            UnitQuaternion::identity(),
        ),
        s,
    ))
}

/// An SDF of resolution `resolution` in normalized units from a mesh, after normalizing it (method §1.4).
/// Returns the grid and `normalized_from_mesh`. The SDF scale of the object in the mesh's units is
/// `1 / normalized_from_mesh.scale`.
pub fn mesh_to_sdf(
    mesh: &TriangleMesh,
    resolution: usize,
) -> Result<(SdfGrid, Similarity), MeshSdfError> {
    check_resolution(resolution)?;
    let normalize = normalization(mesh)?;
    let mut normalized = mesh.clone();
    normalized.normals.clear();
    normalized.map_vertices(|v| normalize.transform_point(&v));
    let grid = sdf_of_normalized(&normalized, resolution)?;
    Ok((grid, normalize))
}

/// Checks a resolution against [`MIN_SDF_RESOLUTION`]..=[`MAX_SDF_RESOLUTION`] before anything is
/// allocated.
pub fn check_resolution(resolution: usize) -> Result<(), MeshSdfError> {
    if (MIN_SDF_RESOLUTION..=MAX_SDF_RESOLUTION).contains(&resolution) {
        Ok(())
    } else {
        Err(MeshSdfError::Resolution(resolution))
    }
}

/// Samples the SDF of an already normalized mesh on the grid, and checks it for sign consistency.
pub fn sdf_of_normalized(mesh: &TriangleMesh, resolution: usize) -> Result<SdfGrid, MeshSdfError> {
    check_resolution(resolution)?;
    validate_mesh(mesh)?;
    let vertices: Vec<parry3d::math::Vector> = mesh
        .vertices
        .iter()
        .map(|v| parry3d::math::Vector::new(v.x as f32, v.y as f32, v.z as f32))
        .collect();
    let trimesh = parry3d::shape::TriMesh::new(vertices, mesh.triangles.clone()).map_err(|_| {
        MeshSdfError::Degenerate {
            triangles: mesh.triangles.len(),
            extent: 0.0,
        }
    })?;
    let r = resolution;
    let step = 2.0 / (r as f64 - 1.0);
    let point = |i: usize| {
        Point3::new(
            -1.0 + (i / (r * r)) as f64 * step,
            -1.0 + ((i / r) % r) as f64 * step,
            -1.0 + (i % r) as f64 * step,
        )
    };
    let mut values = vec![0f32; r * r * r];
    values.par_chunks_mut(r).enumerate().for_each(|(row, out)| {
        use parry3d::query::PointQuery;
        for (iz, v) in out.iter_mut().enumerate() {
            let p = point(row * r + iz);
            let q = parry3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32);
            *v = (trimesh.project_local_point(q, false).point - q).length();
        }
    });
    let inside = signs_by_region(mesh, &values, r, step);
    if !inside.iter().any(|&i| i) {
        return Err(MeshSdfError::NoInside {
            triangles: mesh.triangles.len(),
        });
    }
    for (v, inside) in values.iter_mut().zip(inside) {
        if inside {
            *v = -*v;
        }
    }
    let grid = SdfGrid::new(values).map_err(|_| MeshSdfError::Resolution(r))?;
    check_consistency(&grid)?;
    Ok(grid)
}

/// Winding-number evaluations per connected region of voxels; a region whose votes disagree (its voxels
/// leak through a hole of an open mesh) is evaluated voxel by voxel instead.
const VOTES_PER_REGION: usize = 9;
/// Voxels closer to the surface than this many voxel spacings are evaluated individually, so cracks of up to
/// about twice this width cannot connect the inside to the outside.
const SHELL_VOXELS: f64 = 1.5;
/// Slack on the no-crossing test between neighbouring voxels, in normalized units (f32 rounding).
const CROSSING_SLACK: f64 = 1e-5;

/// Inside flags for every voxel. Neighbouring voxels whose unsigned distances sum to more than the spacing
/// cannot have the surface between them, so they share a sign: voxels farther than [`SHELL_VOXELS`] from
/// the surface are grouped into such regions (union-find) and the winding number is evaluated only on a few
/// members of each; voxels of the shell near the surface, and regions whose votes disagree, are evaluated
/// one by one. That is several times fewer evaluations than one per voxel, with the same result.
fn signs_by_region(mesh: &TriangleMesh, dist: &[f32], r: usize, step: f64) -> Vec<bool> {
    let n = dist.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            parent[i as usize] = parent[parent[i as usize] as usize];
            i = parent[i as usize];
        }
        i
    }
    let strides = [r * r, r, 1];
    for i in 0..n {
        let coords = [i / (r * r), (i / r) % r, i % r];
        for axis in 0..3 {
            if coords[axis] + 1 < r {
                let j = i + strides[axis];
                let shell = SHELL_VOXELS * step;
                let (di, dj) = (dist[i] as f64, dist[j] as f64);
                if di > shell && dj > shell && di + dj > step + CROSSING_SLACK {
                    let (a, b) = (find(&mut parent, i as u32), find(&mut parent, j as u32));
                    if a != b {
                        parent[a.max(b) as usize] = a.min(b);
                    }
                }
            }
        }
    }
    // Members of each region, a few per region spread over its voxel list.
    let mut members: std::collections::HashMap<u32, Vec<u32>> = std::collections::HashMap::new();
    for i in 0..n as u32 {
        let root = find(&mut parent, i);
        members.entry(root).or_default().push(i);
    }
    let winding = WindingNumber::new(mesh);
    let point = |i: usize| {
        Point3::new(
            -1.0 + (i / (r * r)) as f64 * step,
            -1.0 + ((i / r) % r) as f64 * step,
            -1.0 + (i % r) as f64 * step,
        )
    };
    let regions: Vec<(u32, Vec<u32>)> = members.into_iter().collect();
    let decided: Vec<Vec<(u32, bool)>> = regions
        .par_iter()
        .map(|(_, list)| {
            let k = list.len().min(VOTES_PER_REGION);
            let votes = (0..k)
                .filter(|&v| {
                    winding.at(&point(list[v * list.len() / k] as usize)).abs() > INSIDE_WINDING
                })
                .count();
            if votes == 0 || votes == k {
                list.iter().map(|&i| (i, votes == k)).collect()
            } else {
                list.iter()
                    .map(|&i| (i, winding.at(&point(i as usize)).abs() > INSIDE_WINDING))
                    .collect()
            }
        })
        .collect();
    let mut inside = vec![false; n];
    for (i, v) in decided.into_iter().flatten() {
        inside[i as usize] = v;
    }
    inside
}

/// method §1.4 step 5: rejects grids where neighbouring voxels differ by more than `2/R·√3·1.1`.
pub fn check_consistency(grid: &SdfGrid) -> Result<(), MeshSdfError> {
    let r = grid.resolution();
    let limit = 2.0 / r as f64 * 3f64.sqrt() * NEIGHBOUR_JUMP_FACTOR;
    let mut worst = (0.0, 0, 0, 0);
    for ix in 0..r {
        for iy in 0..r {
            for iz in 0..r {
                let v = grid.at(ix, iy, iz) as f64;
                for (dx, dy, dz) in [(1, 0, 0), (0, 1, 0), (0, 0, 1)] {
                    let (jx, jy, jz) = (ix + dx, iy + dy, iz + dz);
                    if jx < r && jy < r && jz < r {
                        let jump = (grid.at(jx, jy, jz) as f64 - v).abs();
                        if jump > worst.0 {
                            worst = (jump, ix, iy, iz);
                        }
                    }
                }
            }
        }
    }
    if worst.0 > limit {
        return Err(MeshSdfError::Inconsistent {
            jump: worst.0,
            limit,
            ix: worst.1,
            iy: worst.2,
            iz: worst.3,
        });
    }
    Ok(())
}
