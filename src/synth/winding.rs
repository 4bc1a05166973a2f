//! Generalized winding number of a triangle soup (Jacobson et al. 2013), evaluated hierarchically with the
//! first-order far-field (dipole) approximation of Barill et al. 2018. It is 1 inside a closed
//! outward-oriented mesh, 0 outside, and degrades gracefully on meshes with holes or overlapping parts,
//! which is why it gives the inside/outside sign of SDFs computed from real (non-watertight) CAD meshes.

use std::f64::consts::PI;

use nalgebra::{Point3, Vector3};

use crate::mesh::TriangleMesh;

/// Triangles per BVH leaf.
const LEAF_SIZE: usize = 8;
/// A node is evaluated by its dipole when the query is farther than this many node radii from its centre.
const FAR_FIELD_RATIO: f64 = 2.5;

struct Node {
    /// Area-weighted centroid of the node's triangles.
    centre: Point3<f64>,
    /// Largest distance from `centre` to a vertex of the node.
    radius: f64,
    /// Sum of the triangles' area vectors (½ (b−a)×(c−a)).
    area_normal: Vector3<f64>,
    /// Children (internal) or a triangle range (leaf).
    kind: NodeKind,
}

enum NodeKind {
    Inner(usize, usize),
    Leaf(usize, usize),
}

/// A BVH over a mesh's triangles for fast winding-number queries.
pub struct WindingNumber {
    triangles: Vec<[Point3<f64>; 3]>,
    nodes: Vec<Node>,
}

impl WindingNumber {
    /// Builds the hierarchy.
    pub fn new(mesh: &TriangleMesh) -> Self {
        let mut triangles: Vec<[Point3<f64>; 3]> = mesh
            .triangles
            .iter()
            .filter_map(|t| mesh.corners(t))
            .collect();
        let mut nodes = Vec::new();
        if !triangles.is_empty() {
            let n = triangles.len();
            build(&mut triangles, 0, n, &mut nodes);
        }
        Self { triangles, nodes }
    }

    /// Winding number at `p` (≈1 inside, ≈0 outside).
    pub fn at(&self, p: &Point3<f64>) -> f64 {
        if self.nodes.is_empty() {
            return 0.0;
        }
        let mut stack = vec![0usize];
        let mut omega = 0.0;
        while let Some(i) = stack.pop() {
            let node = &self.nodes[i];
            let d = node.centre - p;
            let dist = d.norm();
            if dist > FAR_FIELD_RATIO * node.radius {
                omega += node.area_normal.dot(&d) / (dist * dist * dist);
                continue;
            }
            match node.kind {
                NodeKind::Inner(a, b) => {
                    stack.push(a);
                    stack.push(b);
                }
                NodeKind::Leaf(s, e) => {
                    for t in &self.triangles[s..e] {
                        omega += solid_angle(t, p);
                    }
                }
            }
        }
        omega / (4.0 * PI)
    }
}

/// Signed solid angle of triangle `t` seen from `p` (van Oosterom & Strackee 1983); positive when `p` lies
/// on the inner side of the outward-oriented triangle.
fn solid_angle(t: &[Point3<f64>; 3], p: &Point3<f64>) -> f64 {
    let a = t[0] - p;
    let b = t[1] - p;
    let c = t[2] - p;
    let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
    let num = a.dot(&b.cross(&c));
    let den = la * lb * lc + a.dot(&b) * lc + a.dot(&c) * lb + b.dot(&c) * la;
    2.0 * num.atan2(den)
}

fn build(tris: &mut [[Point3<f64>; 3]], start: usize, end: usize, nodes: &mut Vec<Node>) -> usize {
    let slice = &tris[start..end];
    let mut area_normal = Vector3::zeros();
    let mut weighted = Vector3::zeros();
    let mut total_area = 0.0;
    let mut lo = Point3::from(Vector3::repeat(f64::INFINITY));
    let mut hi = Point3::from(Vector3::repeat(f64::NEG_INFINITY));
    for t in slice {
        let an = 0.5 * (t[1] - t[0]).cross(&(t[2] - t[0]));
        let area = an.norm();
        area_normal += an;
        let centroid = (t[0].coords + t[1].coords + t[2].coords) / 3.0;
        weighted += centroid * area;
        total_area += area;
        for v in t {
            lo = lo.inf(v);
            hi = hi.sup(v);
        }
    }
    let centre = if total_area > 0.0 {
        Point3::from(weighted / total_area)
    } else {
        nalgebra::center(&lo, &hi)
    };
    let radius = slice
        .iter()
        .flat_map(|t| t.iter())
        .map(|v| (v - centre).norm())
        .fold(0.0, f64::max);
    let index = nodes.len();
    nodes.push(Node {
        centre,
        radius,
        area_normal,
        kind: NodeKind::Leaf(start, end),
    });
    if end - start > LEAF_SIZE {
        let extent = hi - lo;
        let axis = extent.imax();
        let mid = (end - start) / 2;
        let key = |t: &[Point3<f64>; 3]| t[0][axis] + t[1][axis] + t[2][axis];
        tris[start..end].select_nth_unstable_by(mid, |a, b| key(a).total_cmp(&key(b)));
        let left = build(tris, start, start + mid, nodes);
        let right = build(tris, start + mid, end, nodes);
        nodes[index].kind = NodeKind::Inner(left, right);
    }
    index
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::primitives::revolve;
    use nalgebra::Point2;

    #[test]
    fn inside_outside_of_closed_and_open_meshes() {
        let profile: Vec<Point2<f64>> = (0..=32)
            .map(|k| {
                let a = -PI / 2.0 + PI * k as f64 / 32.0;
                Point2::new(a.cos().max(0.0), a.sin())
            })
            .collect();
        let sphere = revolve(&profile, 64);
        let w = WindingNumber::new(&sphere);
        let inner = w.at(&Point3::new(0.1, 0.2, -0.3));
        // The dipole far field is a first-order approximation: about 1 % here, far from the 0.5 decision.
        assert!((inner - 1.0).abs() < 0.03, "{inner}");
        assert!((w.at(&Point3::new(0.9, 0.0, 0.0)) - 1.0).abs() < 0.05);
        assert!(w.at(&Point3::new(1.5, 0.3, 0.0)).abs() < 0.03);
        assert!(w.at(&Point3::new(0.0, 5.0, 0.0)).abs() < 0.01);
        // Remove the triangles of the top cap: the sign is still right away from the hole.
        let mut open = sphere.clone();
        open.triangles
            .retain(|t| open.vertices[t[0] as usize].y < 0.9);
        let w = WindingNumber::new(&open);
        assert!(w.at(&Point3::new(0.0, -0.5, 0.0)) > 0.9);
        assert!(w.at(&Point3::new(0.0, -1.5, 0.0)) < 0.1);
    }
}
