//! An indexed triangle mesh with per-vertex normals.

use nalgebra::{Point3, Vector3};

use crate::geometry::Similarity;

/// An indexed triangle mesh. Triangles are counter-clockwise seen from outside (their right-hand normal
/// points outward). Units and frame are those of the producer (e.g. metres in the object frame).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriangleMesh {
    /// Vertex positions.
    pub vertices: Vec<Point3<f64>>,
    /// Vertex indices of each triangle, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Unit outward normal per vertex (same length as `vertices`).
    pub normals: Vec<Vector3<f64>>,
}

impl TriangleMesh {
    /// Whether the mesh has no triangles.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// The three corner positions of triangle `t`. `None` if a vertex index is out of range.
    pub fn corners(&self, t: &[u32; 3]) -> Option<[Point3<f64>; 3]> {
        Some([
            *self.vertices.get(t[0] as usize)?,
            *self.vertices.get(t[1] as usize)?,
            *self.vertices.get(t[2] as usize)?,
        ])
    }

    /// Total surface area (square units). Triangles with an out-of-range vertex index are skipped.
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .filter_map(|t| self.corners(t))
            .map(|[a, b, c]| (b - a).cross(&(c - a)).norm() / 2.0)
            .sum()
    }

    /// Signed enclosed volume (cubic units) by the divergence theorem: positive for a closed mesh with
    /// outward-facing triangles. Meaningful only for watertight meshes.
    pub fn volume(&self) -> f64 {
        self.triangles
            .iter()
            .filter_map(|t| self.corners(t))
            .map(|[a, b, c]| a.coords.dot(&b.coords.cross(&c.coords)) / 6.0)
            .sum()
    }

    /// Whether the mesh is closed and consistently oriented: every undirected edge belongs to exactly two
    /// triangles, which traverse it in opposite directions. False for an empty mesh or bad vertex indices.
    pub fn is_watertight(&self) -> bool {
        let n = self.vertices.len() as u64;
        if self.triangles.is_empty() || self.triangles.iter().flatten().any(|&v| v as u64 >= n) {
            return false;
        }
        let mut directed: Vec<u64> = Vec::with_capacity(3 * self.triangles.len());
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k] as u64, t[(k + 1) % 3] as u64);
                if a == b {
                    return false;
                }
                directed.push(a << 32 | b);
            }
        }
        directed.sort_unstable();
        // Each directed edge once (consistent orientation, at most two triangles per edge) and its reverse
        // present (at least two).
        directed.windows(2).all(|w| w[0] != w[1])
            && directed.iter().all(|&e| {
                directed
                    .binary_search(&((e & 0xFFFF_FFFF) << 32 | e >> 32))
                    .is_ok()
            })
    }

    /// Euler characteristic `V − E + F` of the triangulation (2 per closed sphere-like component, 0 per torus).
    /// Counts only vertices used by some triangle.
    pub fn euler_characteristic(&self) -> i64 {
        let mut edges: Vec<u64> = Vec::with_capacity(3 * self.triangles.len());
        let mut used = vec![false; self.vertices.len()];
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (
                    t[k].min(t[(k + 1) % 3]) as u64,
                    t[k].max(t[(k + 1) % 3]) as u64,
                );
                edges.push(a << 32 | b);
                if let Some(u) = used.get_mut(t[k] as usize) {
                    *u = true;
                }
            }
        }
        edges.sort_unstable();
        edges.dedup();
        let v = used.iter().filter(|&&u| u).count() as i64;
        v - edges.len() as i64 + self.triangles.len() as i64
    }

    /// Maps the mesh through `target_from_source` (e.g. `world_from_object`): vertices by the full similarity,
    /// normals by its rotation. A negative scale would flip orientation and is not expected.
    pub fn transform(&self, target_from_source: &Similarity) -> TriangleMesh {
        TriangleMesh {
            vertices: self
                .vertices
                .iter()
                .map(|p| target_from_source.transform_point(p))
                .collect(),
            triangles: self.triangles.clone(),
            normals: self
                .normals
                .iter()
                .map(|n| target_from_source.isometry.rotation * n)
                .collect(),
        }
    }

    /// Maps the mesh through `target_from_source` in place (see [`TriangleMesh::transform`]).
    pub fn transform_in_place(&mut self, target_from_source: &Similarity) {
        for v in &mut self.vertices {
            *v = target_from_source.transform_point(v);
        }
        for n in &mut self.normals {
            *n = target_from_source.isometry.rotation * *n;
        }
    }

    /// Axis-aligned bounds `(min, max)`; `None` for a mesh without vertices.
    pub fn bounds(&self) -> Option<(Point3<f64>, Point3<f64>)> {
        let first = *self.vertices.first()?;
        Some(
            self.vertices
                .iter()
                .fold((first, first), |(lo, hi), v| (lo.inf(v), hi.sup(v))),
        )
    }

    /// Appends another mesh (its indices shifted). Normals are kept only if both meshes have them.
    pub fn append(&mut self, other: &TriangleMesh) {
        let keep_normals = self.normals.len() == self.vertices.len()
            && other.normals.len() == other.vertices.len();
        let offset = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| [t[0] + offset, t[1] + offset, t[2] + offset]),
        );
        if keep_normals {
            self.normals.extend_from_slice(&other.normals);
        } else {
            self.normals.clear();
        }
    }

    /// Reverses the orientation of every triangle (and the normals).
    pub fn flip(&mut self) {
        for t in &mut self.triangles {
            t.swap(1, 2);
        }
        for n in &mut self.normals {
            *n = -*n;
        }
    }

    /// Applies `f` to every vertex. Normals are dropped, since a general map does not preserve them.
    pub fn map_vertices(&mut self, f: impl Fn(Point3<f64>) -> Point3<f64>) {
        for v in &mut self.vertices {
            *v = f(*v);
        }
        self.normals.clear();
    }

    /// Recomputes per-vertex normals as area-weighted face normals.
    pub fn compute_normals(&mut self) {
        let mut normals = vec![Vector3::zeros(); self.vertices.len()];
        for t in &self.triangles {
            if let Some([a, b, c]) = self.corners(t) {
                let n = (b - a).cross(&(c - a));
                for &i in t {
                    normals[i as usize] += n;
                }
            }
        }
        for n in &mut normals {
            *n = n.try_normalize(1e-300).unwrap_or_else(Vector3::y);
        }
        self.normals = normals;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::isometry_from_xyzw;

    /// A unit right tetrahedron with outward triangles.
    fn tetrahedron() -> TriangleMesh {
        TriangleMesh {
            vertices: vec![
                Point3::origin(),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, 1.0, 0.0),
                Point3::new(0.0, 0.0, 1.0),
            ],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            normals: vec![Vector3::x(); 4],
        }
    }

    #[test]
    fn tetrahedron_measures() {
        let m = tetrahedron();
        assert!((m.volume() - 1.0 / 6.0).abs() < 1e-15);
        assert!((m.area() - (1.5 + 3f64.sqrt() / 2.0)).abs() < 1e-15);
        assert!(m.is_watertight());
        assert_eq!(m.euler_characteristic(), 2);
    }

    #[test]
    fn watertightness_failures() {
        let mut open = tetrahedron();
        open.triangles.pop();
        assert!(!open.is_watertight());
        let mut flipped = tetrahedron();
        flipped.triangles[3] = [1, 3, 2];
        assert!(!flipped.is_watertight());
        let mut bad = tetrahedron();
        bad.triangles[0] = [0, 2, 9];
        assert!(!bad.is_watertight());
        assert!(!TriangleMesh::default().is_watertight());
    }

    #[test]
    fn transform_scales_volume() {
        let iso = isometry_from_xyzw([1.0, 2.0, 3.0], [0.1, 0.2, 0.3, 0.9]).unwrap();
        let m = tetrahedron().transform(&Similarity::new(iso, 2.0));
        assert!((m.volume() - 8.0 / 6.0).abs() < 1e-12);
        assert!((m.normals[0].norm() - 1.0).abs() < 1e-12);
        assert!(m.is_watertight());
    }
}
