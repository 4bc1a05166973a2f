//! Marching cubes on the vertex-sampled SDF grid (method §5.4), watertight by construction.
//!
//! The grid is padded by one vertex of value 1.0 on every side so the surface closes. Every grid edge whose
//! end values straddle the iso level gets one shared vertex (linear interpolation). Per cube the surface is
//! traced face by face: on each cube face the crossings are joined by segments, and the segments of the six
//! faces chain into closed loops that are fanned into triangles. An ambiguous face (alternating corner signs)
//! is resolved by the asymptotic decider (Nielson & Hamann 1991) from its four values alone, so the two cubes
//! sharing a face always agree and no cracks can appear. Interior ambiguities (tunnels) are not resolved; that
//! changes topology in rare thin places but never watertightness.

use nalgebra::{Point3, Vector3};

use super::TriangleMesh;
use crate::shape::SdfGrid;

/// Padding value (normalized units) around the grid: far outside any iso level the pipeline uses.
pub const PAD_VALUE: f64 = 1.0;
/// Grid values closer to the iso level than this many cells (normalized SDF units per cell) are moved to
/// that distance before [`extract_surface`], so that no surface vertex lands on a grid vertex (see
/// `PaddedField::new`).
pub const ISO_SNAP_CELLS: f64 = 0.01;

/// Marker for "no vertex on this edge".
const NO_VERTEX: u32 = u32::MAX;

/// Errors of surface extraction.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    /// A grid value is NaN or infinite.
    #[error(
        "SDF grid value at [{ix}][{iy}][{iz}] is not finite ({value}); cannot extract a surface"
    )]
    NotFinite {
        /// x index.
        ix: usize,
        /// y index.
        iy: usize,
        /// z index.
        iz: usize,
        /// The value.
        value: f32,
    },
    /// The iso level is not finite.
    #[error("iso level {iso_level} is not finite")]
    BadIsoLevel {
        /// The value given.
        iso_level: f64,
    },
    /// The scale is not a positive finite number.
    #[error("mesh scale {scale_m} m must be positive and finite")]
    BadScale {
        /// The value given (metres).
        scale_m: f64,
    },
    /// No grid edge crosses the iso level.
    #[error(
        "the SDF never crosses iso level {iso_level} (values span [{min}, {max}]); the surface is empty"
    )]
    EmptySurface {
        /// The iso level (normalized units).
        iso_level: f64,
        /// Smallest grid value.
        min: f64,
        /// Largest grid value.
        max: f64,
    },
    /// The mesh would need more than `u32::MAX` vertices.
    #[error("the surface has more than {max} vertices", max = u32::MAX - 1)]
    TooLarge,
}

/// The corners of the six cube faces, counter-clockwise seen from outside the cube. A corner's index is
/// `dx + 2·dy + 4·dz`.
const FACES: [[usize; 4]; 6] = [
    [0, 4, 6, 2], // x = 0
    [1, 3, 7, 5], // x = 1
    [0, 1, 5, 4], // y = 0
    [2, 6, 7, 3], // y = 1
    [0, 2, 3, 1], // z = 0
    [4, 5, 7, 6], // z = 1
];

/// The closed surface `{sdf = iso_level}` of `sdf` as a triangle mesh in metres in the object frame.
///
/// Grid vertex `i` sits at normalized coordinate `−1 + i·2/(R−1)` (method §5.4: skimage on the padded grid with
/// spacing `2/63`, shifted by `32.5·2/63` for R = 64); positions are multiplied by `scale_m` (the SDF scale,
/// half the side of the grid cube in metres). `iso_level` is in normalized SDF units (the pipeline uses 0.02).
/// Inside is `sdf < iso_level`; triangles are counter-clockwise seen from outside; normals are the normalized
/// SDF gradient (central differences), or the area-weighted face normal where the gradient vanishes.
pub fn extract_surface(
    sdf: &SdfGrid,
    iso_level: f64,
    scale_m: f64,
) -> Result<TriangleMesh, MeshError> {
    extract_surface_snapped(sdf, iso_level, scale_m, ISO_SNAP_CELLS)
}

/// [`extract_surface`] with grid values closer to the level than `snap_cells` cells moved to that distance
/// (0: none, the extraction before session 12, which the evaluation shapes keep so that they stay the same
/// meshes).
pub fn extract_surface_snapped(
    sdf: &SdfGrid,
    iso_level: f64,
    scale_m: f64,
    snap_cells: f64,
) -> Result<TriangleMesh, MeshError> {
    if !iso_level.is_finite() {
        return Err(MeshError::BadIsoLevel { iso_level });
    }
    if !(scale_m.is_finite() && scale_m > 0.0) {
        return Err(MeshError::BadScale { scale_m });
    }
    let r = sdf.resolution();
    if let Some(i) = sdf.values().iter().position(|v| !v.is_finite()) {
        return Err(MeshError::NotFinite {
            ix: i / (r * r),
            iy: (i / r) % r,
            iz: i % r,
            value: sdf.values()[i],
        });
    }
    let field = PaddedField::new(sdf, iso_level, snap_cells);
    let (mut vertices, edge_vertex) = field.edge_vertices(scale_m)?;
    if vertices.is_empty() {
        let (min, max) = sdf
            .values()
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v as f64), hi.max(v as f64))
            });
        return Err(MeshError::EmptySurface {
            iso_level,
            min,
            max,
        });
    }
    let triangles = field.triangles(&edge_vertex, &mut vertices)?;
    let mut mesh = TriangleMesh {
        normals: vertices.iter().map(|v| v.normal).collect(),
        vertices: vertices.into_iter().map(|v| v.position).collect(),
        triangles,
    };
    repair_normals(&mut mesh);
    Ok(mesh)
}

/// A surface vertex before assembly.
struct EdgeVertex {
    position: Point3<f64>,
    normal: Vector3<f64>,
}

/// `sdf − iso` on the grid padded by one vertex per side (`P = R + 2` vertices per axis), `[x][y][z]` order.
struct PaddedField {
    p: usize,
    f: Vec<f64>,
    /// 1 where `f < 0` (inside), else 0: cheap sign tests for the many cells the surface misses.
    inside: Vec<u8>,
    /// Normalized coordinate of padded vertex 0, and the vertex spacing.
    origin: f64,
    step: f64,
}

impl PaddedField {
    fn new(sdf: &SdfGrid, iso: f64, snap_cells: f64) -> Self {
        let r = sdf.resolution();
        let p = r + 2;
        let mut f = vec![PAD_VALUE - iso; p * p * p];
        let values = sdf.values();
        for ix in 0..r {
            for iy in 0..r {
                let src = (ix * r + iy) * r;
                let dst = ((ix + 1) * p + iy + 1) * p + 1;
                for (d, s) in f[dst..dst + r].iter_mut().zip(&values[src..src + r]) {
                    *d = *s as f64 - iso;
                }
            }
        }
        let step = sdf.spacing();
        // A grid value at (or within rounding of) the level puts the crossings of every edge through that
        // vertex on the vertex itself: zero-area triangles that touch their neighbours, which mesh checks
        // (Open3D's `is_watertight`) call self-intersecting. Values that close are moved to the level ±
        // this share of a cell, which keeps the crossings apart and moves the surface by at most that much.
        let snap = snap_cells * step;
        for v in &mut f {
            if v.abs() < snap {
                *v = if *v < 0.0 { -snap } else { snap };
            }
        }
        let inside = f.iter().map(|&v| u8::from(v < 0.0)).collect();
        Self {
            p,
            f,
            inside,
            origin: -1.0 - step,
            step,
        }
    }

    #[inline]
    fn idx(&self, x: usize, y: usize, z: usize) -> usize {
        (x * self.p + y) * self.p + z
    }

    /// Central-difference gradient at a padded vertex (one-sided on the border), per normalized unit.
    fn gradient(&self, x: usize, y: usize, z: usize) -> Vector3<f64> {
        let last = self.p - 1;
        let diff = |lo: usize, hi: usize, at: &dyn Fn(usize) -> usize| {
            (self.f[at(hi)] - self.f[at(lo)]) / ((hi - lo) as f64 * self.step)
        };
        Vector3::new(
            diff(x.saturating_sub(1), (x + 1).min(last), &|v| {
                self.idx(v, y, z)
            }),
            diff(y.saturating_sub(1), (y + 1).min(last), &|v| {
                self.idx(x, v, z)
            }),
            diff(z.saturating_sub(1), (z + 1).min(last), &|v| {
                self.idx(x, y, v)
            }),
        )
    }

    /// One vertex per crossed grid edge. Returns the vertices and, per axis, the vertex index of the edge
    /// starting at each padded grid vertex (or [`NO_VERTEX`]).
    fn edge_vertices(&self, scale_m: f64) -> Result<(Vec<EdgeVertex>, [Vec<u32>; 3]), MeshError> {
        let p = self.p;
        let n = p * p * p;
        let mut ids = [vec![NO_VERTEX; n], vec![NO_VERTEX; n], vec![NO_VERTEX; n]];
        let mut vertices = Vec::new();
        let strides = [p * p, p, 1];
        for (axis, (axis_ids, &stride)) in ids.iter_mut().zip(&strides).enumerate() {
            // Edges along `axis` start at every vertex but the last layer of that axis.
            let pairs = self.inside.iter().zip(&self.inside[stride..]);
            for (i, (id, (a, b))) in axis_ids.iter_mut().zip(pairs).enumerate() {
                if a == b {
                    continue;
                }
                let (x, y, z) = (i / (p * p), (i / p) % p, i % p);
                if [x, y, z][axis] + 1 >= p {
                    continue;
                }
                if vertices.len() >= NO_VERTEX as usize {
                    return Err(MeshError::TooLarge);
                }
                *id = vertices.len() as u32;
                vertices.push(self.edge_vertex([x, y, z], axis, scale_m));
            }
        }
        Ok((vertices, ids))
    }

    /// The surface vertex on the edge from padded vertex `c` along `axis` (whose ends straddle the level).
    fn edge_vertex(&self, c: [usize; 3], axis: usize, scale_m: f64) -> EdgeVertex {
        let mut c1 = c;
        c1[axis] += 1;
        let (f0, f1) = (
            self.f[self.idx(c[0], c[1], c[2])],
            self.f[self.idx(c1[0], c1[1], c1[2])],
        );
        // Signs differ, so f0 ≠ f1.
        let t = f0 / (f0 - f1);
        let mut pos = Vector3::new(c[0] as f64, c[1] as f64, c[2] as f64);
        pos[axis] += t;
        let g =
            self.gradient(c[0], c[1], c[2]) * (1.0 - t) + self.gradient(c1[0], c1[1], c1[2]) * t;
        EdgeVertex {
            position: Point3::from((pos * self.step).add_scalar(self.origin) * scale_m),
            normal: g.try_normalize(1e-300).unwrap_or_else(Vector3::zeros),
        }
    }

    /// Triangles of every cube that the surface crosses. May append loop-centre vertices to `vertices`.
    fn triangles(
        &self,
        edge_vertex: &[Vec<u32>; 3],
        vertices: &mut Vec<EdgeVertex>,
    ) -> Result<Vec<[u32; 3]>, MeshError> {
        let p = self.p;
        let corner_offsets: [usize; 8] =
            std::array::from_fn(|c| (c & 1) * p * p + ((c >> 1) & 1) * p + ((c >> 2) & 1));
        let mut triangles = Vec::new();
        let mut loop_vertices: Vec<u32> = Vec::with_capacity(12);
        for x in 0..p - 1 {
            for y in 0..p - 1 {
                for z in 0..p - 1 {
                    let base = self.idx(x, y, z);
                    let count: u8 = corner_offsets.iter().map(|o| self.inside[base + o]).sum();
                    if count == 0 || count == 8 {
                        continue;
                    }
                    let f: [f64; 8] = std::array::from_fn(|c| self.f[base + corner_offsets[c]]);
                    let inside: [bool; 8] = std::array::from_fn(|c| f[c] < 0.0);
                    // Surface vertex of the cube edge between corners a and b (differing in one bit).
                    let vertex = |a: usize, b: usize| {
                        let axis = (a ^ b).trailing_zeros() as usize;
                        edge_vertex[axis][base + corner_offsets[a & b]]
                    };
                    // Oriented segments (from, to, face); every crossed edge starts one and ends one.
                    let mut links = [(NO_VERTEX, NO_VERTEX, 0usize); 12];
                    let mut n_links = 0;
                    for (face_id, face) in FACES.iter().enumerate() {
                        for (from, to) in face_segments(face, &f, &inside) {
                            if let Some(link) = links.get_mut(n_links) {
                                *link = (
                                    vertex(face[from], face[(from + 1) % 4]),
                                    vertex(face[to], face[(to + 1) % 4]),
                                    face_id,
                                );
                                n_links += 1;
                            }
                        }
                    }
                    let links = &mut links[..n_links];
                    for s in 0..links.len() {
                        if links[s].0 == NO_VERTEX {
                            continue;
                        }
                        // Chain the segments into a loop, noting whether it crosses some face twice.
                        loop_vertices.clear();
                        let mut faces_seen = 0u8;
                        let mut face_twice = false;
                        let start = links[s].0;
                        let mut current = s;
                        loop {
                            let (a, b, face_id) = links[current];
                            loop_vertices.push(a);
                            links[current].0 = NO_VERTEX;
                            face_twice |= faces_seen & (1 << face_id) != 0;
                            faces_seen |= 1 << face_id;
                            if b == start {
                                break;
                            }
                            match links.iter().position(|l| l.0 == b) {
                                Some(n) => current = n,
                                None => break, // cannot happen: face segments pair up every crossing
                            }
                        }
                        // Segments keep the inside on their left seen from outside the cube, so loops run
                        // clockwise seen from outside the surface: fan them in reverse.
                        if face_twice {
                            // Both segments of an ambiguous face are on this loop: a fan from a loop vertex could
                            // add a chord across that face which the neighbouring cube adds too (an edge of four
                            // triangles). Fan from a new centre vertex instead, so every edge stays in this cube.
                            let centre = loop_centre(vertices, &loop_vertices)?;
                            for k in 0..loop_vertices.len() {
                                let next = loop_vertices[(k + 1) % loop_vertices.len()];
                                triangles.push([centre, next, loop_vertices[k]]);
                            }
                        } else {
                            for k in 1..loop_vertices.len().saturating_sub(1) {
                                triangles.push([
                                    loop_vertices[0],
                                    loop_vertices[k + 1],
                                    loop_vertices[k],
                                ]);
                            }
                        }
                    }
                }
            }
        }
        Ok(triangles)
    }
}

/// Appends the mean of the loop's vertices (position and normal) and returns its index.
fn loop_centre(vertices: &mut Vec<EdgeVertex>, loop_vertices: &[u32]) -> Result<u32, MeshError> {
    if vertices.len() >= NO_VERTEX as usize {
        return Err(MeshError::TooLarge);
    }
    let mut position = Vector3::zeros();
    let mut normal = Vector3::zeros();
    for &v in loop_vertices {
        position += vertices[v as usize].position.coords;
        normal += vertices[v as usize].normal;
    }
    vertices.push(EdgeVertex {
        position: Point3::from(position / loop_vertices.len() as f64),
        normal: normal.try_normalize(1e-300).unwrap_or_else(Vector3::zeros),
    });
    Ok((vertices.len() - 1) as u32)
}

/// The surface segments on one cube face as pairs of face-edge indices `(from, to)` (edge `k` joins face
/// corners `k` and `k+1`), oriented with the inside on the left seen from outside the cube: each runs from an
/// edge where the boundary (counter-clockwise) leaves the inside to one where it enters it.
fn face_segments(
    face: &[usize; 4],
    f: &[f64; 8],
    inside: &[bool; 8],
) -> impl Iterator<Item = (usize, usize)> {
    let ins: [bool; 4] = std::array::from_fn(|k| inside[face[k]]);
    let exits = (0..4).filter(move |&k| ins[k] && !ins[(k + 1) % 4]);
    let crossings = (0..4).filter(|&k| ins[k] != ins[(k + 1) % 4]).count();
    let connected = if crossings == 4 {
        // Alternating signs: the bilinear saddle lies inside iff f_in·f_in' > f_out·f_out' (both diagonals'
        // products are positive; the comparison uses only this face's values, so both cubes agree).
        let k0 = if ins[0] { 0 } else { 1 };
        f[face[k0]] * f[face[k0 + 2]] > f[face[k0 + 1]] * f[face[(k0 + 3) % 4]]
    } else {
        false
    };
    exits.map(move |k| {
        let entry = if crossings == 2 {
            // The only edge where the boundary enters the inside.
            (0..4).find(|&m| !ins[m] && ins[(m + 1) % 4]).unwrap_or(k)
        } else if connected {
            (k + 1) % 4
        } else {
            (k + 3) % 4
        };
        (k, entry)
    })
}

/// Replaces zero normals (vanishing SDF gradient) by area-weighted face normals.
fn repair_normals(mesh: &mut TriangleMesh) {
    if mesh.normals.iter().all(|n| n.norm_squared() > 0.0) {
        return;
    }
    let mut face_normals = vec![Vector3::zeros(); mesh.vertices.len()];
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|v| mesh.vertices[v as usize]);
        let n = (b - a).cross(&(c - a));
        for &v in t {
            face_normals[v as usize] += n;
        }
    }
    for (n, fallback) in mesh.normals.iter_mut().zip(face_normals) {
        if n.norm_squared() == 0.0 {
            *n = fallback.try_normalize(1e-300).unwrap_or_else(Vector3::z);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_values_on_the_level_give_no_degenerate_triangles() {
        // The octahedron |x| + |y| + |z| = 10 cells: many grid vertices lie exactly on it (the step is a
        // power of two), each with three neighbours inside, whose three crossings would coincide.
        let r = 33;
        let step = 2.0 / (r as f64 - 1.0);
        let l1 = |p: &Point3<f64>| p.x.abs() + p.y.abs() + p.z.abs();
        let sdf = SdfGrid::from_fn(r, |p| (l1(&p) - 10.0 * step) / 3f64.sqrt());
        let m = extract_surface(&sdf, 0.0, 1.0).unwrap();
        assert!(m.is_watertight());
        let smallest = m
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| m.vertices[v as usize]);
                (b - a).cross(&(c - a)).norm() / 2.0
            })
            .fold(f64::INFINITY, f64::min);
        // Without the snap, the triangles at those vertices have zero area.
        assert!(
            smallest > 1e-3 * (ISO_SNAP_CELLS * step).powi(2),
            "{smallest}"
        );
        let largest = m.vertices.iter().map(l1).fold(0.0, f64::max);
        assert!((largest - 10.0 * step).abs() < 0.05 * step, "{largest}");
    }

    #[test]
    fn single_inside_vertex_gives_a_closed_octahedron() {
        // One vertex inside a 3³ grid: the surface is a small closed diamond around it.
        let sdf = SdfGrid::from_fn(3, |p| if p.coords.norm() < 1e-9 { -1.0 } else { 1.0 });
        let m = extract_surface(&sdf, 0.0, 1.0).unwrap();
        assert_eq!(m.vertices.len(), 6);
        assert_eq!(m.triangles.len(), 8);
        assert!(m.is_watertight());
        // Vertices halfway along the edges (values −1 and 1): an octahedron of radius 0.5.
        assert!((m.volume() - 4.0 / 3.0 * 0.5f64.powi(3)).abs() < 1e-12);
    }

    #[test]
    fn ambiguous_face_follows_the_asymptotic_decider() {
        // Vertices (1,1,1) and (2,2,1) inside, diagonal on a shared cube face whose other corners are +1: the
        // bilinear saddle is inside iff inner² > 1, and then the two blobs join into one.
        for (inner, euler) in [(-2.0, 2), (-0.5, 4)] {
            let values = (0..27)
                .map(|i| if i == 13 || i == 25 { inner } else { 1.0 })
                .collect();
            let m = extract_surface(&SdfGrid::new(values).unwrap(), 0.0, 1.0).unwrap();
            assert!(m.is_watertight(), "inner {inner}");
            assert_eq!(m.euler_characteristic(), euler, "inner {inner}");
        }
    }
}
