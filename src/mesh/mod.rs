//! Triangle meshes: the visual and collision geometry of objects.

pub mod io;

use nalgebra::{Point3, Vector3};

use crate::geometry::Similarity;

/// An indexed triangle mesh. Triangles are counter-clockwise seen from outside (outward normals).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriangleMesh {
    /// Vertex positions (frame and units as documented by the producer).
    pub vertices: Vec<Point3<f64>>,
    /// Vertex indices of each triangle.
    pub triangles: Vec<[u32; 3]>,
    /// Per-vertex unit normals; empty when not computed.
    pub normals: Vec<Vector3<f64>>,
}

impl TriangleMesh {
    /// Corner positions of triangle `t`.
    #[inline]
    pub fn corners(&self, t: &[u32; 3]) -> [Point3<f64>; 3] {
        [
            self.vertices[t[0] as usize],
            self.vertices[t[1] as usize],
            self.vertices[t[2] as usize],
        ]
    }

    /// Total surface area (square units of the vertices).
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = self.corners(t);
                0.5 * (b - a).cross(&(c - a)).norm()
            })
            .sum()
    }

    /// Signed enclosed volume by the divergence theorem (positive for outward-oriented closed meshes).
    pub fn volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = self.corners(t);
                a.coords.dot(&b.coords.cross(&c.coords)) / 6.0
            })
            .sum()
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

    /// Appends another mesh (indices shifted).
    pub fn append(&mut self, other: &TriangleMesh) {
        let offset = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| [t[0] + offset, t[1] + offset, t[2] + offset]),
        );
        if self.normals.len() + other.normals.len() == self.vertices.len() {
            self.normals.extend_from_slice(&other.normals);
        } else {
            self.normals.clear();
        }
    }

    /// Reverses the orientation of every triangle.
    pub fn flip(&mut self) {
        for t in &mut self.triangles {
            t.swap(1, 2);
        }
        for n in &mut self.normals {
            *n = -*n;
        }
    }

    /// Applies a similarity transform to the vertices (and rotates the normals).
    pub fn transform(&mut self, s: &Similarity) {
        for v in &mut self.vertices {
            *v = s.transform_point(v);
        }
        for n in &mut self.normals {
            *n = s.isometry.rotation * *n;
        }
    }

    /// Applies `f` to every vertex (normals are dropped, since a general map does not preserve them).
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
            let [a, b, c] = self.corners(t);
            let n = (b - a).cross(&(c - a));
            for &i in t {
                normals[i as usize] += n;
            }
        }
        for n in &mut normals {
            *n = n.try_normalize(1e-300).unwrap_or_else(Vector3::y);
        }
        self.normals = normals;
    }
}
