//! Closed, outward-oriented mesh primitives from which the procedural shape families are built: surfaces of
//! revolution about the y axis, rounded boxes and swept tubes.

use std::f64::consts::TAU;

use nalgebra::{Point2, Point3, Vector3};

use crate::mesh::TriangleMesh;

/// Profile radius below which a profile point counts as lying on the axis (becomes a pole vertex).
const AXIS_EPS: f64 = 1e-9;

/// Revolves a profile about the y axis. The profile is a polyline of `(radius, y)` points that starts and
/// ends on the axis (radius 0) and runs counter-clockwise in the (r, y) half-plane seen with +z toward the
/// viewer... in practice: bottom pole first, outer surface upward, top pole last (for a solid), or through
/// an inner wall back down to the inner bottom pole (for a hollow vessel). The result is closed; its
/// orientation is made outward by checking the signed volume.
pub fn revolve(profile: &[Point2<f64>], segments: usize) -> TriangleMesh {
    let segments = segments.max(3);
    let mut mesh = TriangleMesh::default();
    // Per profile point: either one pole vertex or a ring of `segments` vertices.
    let mut rings: Vec<Vec<u32>> = Vec::with_capacity(profile.len());
    for p in profile {
        let start = mesh.vertices.len() as u32;
        if p.x <= AXIS_EPS {
            mesh.vertices.push(Point3::new(0.0, p.y, 0.0));
            rings.push(vec![start]);
        } else {
            for s in 0..segments {
                let a = TAU * s as f64 / segments as f64;
                mesh.vertices
                    .push(Point3::new(p.x * a.cos(), p.y, -p.x * a.sin()));
            }
            rings.push((start..start + segments as u32).collect());
        }
    }
    for w in rings.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        match (a.len(), b.len()) {
            (1, 1) => {}
            (1, _) => {
                for s in 0..segments {
                    mesh.triangles.push([a[0], b[(s + 1) % segments], b[s]]);
                }
            }
            (_, 1) => {
                for s in 0..segments {
                    mesh.triangles.push([a[s], a[(s + 1) % segments], b[0]]);
                }
            }
            _ => {
                for s in 0..segments {
                    let s1 = (s + 1) % segments;
                    mesh.triangles.push([a[s], a[s1], b[s1]]);
                    mesh.triangles.push([a[s], b[s1], b[s]]);
                }
            }
        }
    }
    orient_outward(&mut mesh);
    mesh
}

/// A box with rounded edges and corners: half extents `half` (including the rounding), corner radius `r`
/// (clamped to the smallest half extent), centred at the origin.
pub fn rounded_box(half: Vector3<f64>, radius: f64, subdivisions: usize) -> TriangleMesh {
    let r = radius.clamp(1e-4, half.min());
    let inner = half - Vector3::repeat(r);
    // A cube-sphere with an odd number of cells per face edge: no vertex lies on a coordinate plane, so every
    // vertex moves unambiguously by ±inner per axis and the straddling cells stretch into the flat faces.
    let n = (subdivisions.max(1) * 2 + 1) as i64;
    let mut mesh = TriangleMesh::default();
    let mut index = std::collections::HashMap::new();
    let mut vertex = |mesh: &mut TriangleMesh, g: [i64; 3]| -> u32 {
        *index.entry(g).or_insert_with(|| {
            let c = Vector3::new(g[0] as f64, g[1] as f64, g[2] as f64) * (2.0 / n as f64)
                - Vector3::repeat(1.0);
            let d = c.normalize();
            let p = d * r
                + Vector3::new(
                    inner.x * c.x.signum(),
                    inner.y * c.y.signum(),
                    inner.z * c.z.signum(),
                );
            mesh.vertices.push(Point3::from(p));
            (mesh.vertices.len() - 1) as u32
        })
    };
    // Six faces of the integer lattice cube [0, n]³.
    for axis in 0..3 {
        for side in [0, n] {
            let (u_axis, v_axis) = ((axis + 1) % 3, (axis + 2) % 3);
            for i in 0..n {
                for j in 0..n {
                    let mut q = [[0i64; 3]; 4];
                    for (k, (di, dj)) in [(0, 0), (1, 0), (1, 1), (0, 1)].iter().enumerate() {
                        q[k][axis] = side;
                        q[k][u_axis] = i + di;
                        q[k][v_axis] = j + dj;
                    }
                    let ids: Vec<u32> = q.iter().map(|g| vertex(&mut mesh, *g)).collect();
                    if side == n {
                        mesh.triangles.push([ids[0], ids[1], ids[2]]);
                        mesh.triangles.push([ids[0], ids[2], ids[3]]);
                    } else {
                        mesh.triangles.push([ids[0], ids[2], ids[1]]);
                        mesh.triangles.push([ids[0], ids[3], ids[2]]);
                    }
                }
            }
        }
    }
    orient_outward(&mut mesh);
    mesh
}

/// A closed tube of circular cross-section `radius` swept along the polyline `path` (at least 2 points),
/// with flat end caps. Frames are propagated by parallel transport, so the tube does not twist.
pub fn tube(path: &[Point3<f64>], radius: f64, sides: usize) -> TriangleMesh {
    let sides = sides.max(3);
    let mut mesh = TriangleMesh::default();
    if path.len() < 2 {
        return mesh;
    }
    let tangent = |i: usize| -> Vector3<f64> {
        let a = path[i.saturating_sub(1)];
        let b = path[(i + 1).min(path.len() - 1)];
        (b - a).try_normalize(1e-12).unwrap_or_else(Vector3::z)
    };
    let t0 = tangent(0);
    let seed = if t0.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let mut normal = (seed - t0 * seed.dot(&t0)).normalize();
    for (i, p) in path.iter().enumerate() {
        let t = tangent(i);
        normal = (normal - t * normal.dot(&t))
            .try_normalize(1e-12)
            .unwrap_or(normal);
        let binormal = t.cross(&normal);
        for s in 0..sides {
            let a = TAU * s as f64 / sides as f64;
            mesh.vertices
                .push(p + (normal * a.cos() + binormal * a.sin()) * radius);
        }
    }
    let ring = |i: usize, s: usize| (i * sides + s % sides) as u32;
    for i in 0..path.len() - 1 {
        for s in 0..sides {
            mesh.triangles
                .push([ring(i, s), ring(i, s + 1), ring(i + 1, s + 1)]);
            mesh.triangles
                .push([ring(i, s), ring(i + 1, s + 1), ring(i + 1, s)]);
        }
    }
    for (end, i) in [(0usize, 0usize), (1, path.len() - 1)] {
        let centre = mesh.vertices.len() as u32;
        mesh.vertices.push(path[i]);
        for s in 0..sides {
            if end == 0 {
                mesh.triangles.push([centre, ring(i, s + 1), ring(i, s)]);
            } else {
                mesh.triangles.push([centre, ring(i, s), ring(i, s + 1)]);
            }
        }
    }
    orient_outward(&mut mesh);
    mesh
}

/// Flips the mesh if its signed volume is negative.
pub fn orient_outward(mesh: &mut TriangleMesh) {
    if mesh.volume() < 0.0 {
        mesh.flip();
    }
}

/// Samples a quadratic Bézier curve in the profile plane (excluding the start point).
pub fn bezier2(a: Point2<f64>, c: Point2<f64>, b: Point2<f64>, steps: usize) -> Vec<Point2<f64>> {
    (1..=steps.max(1))
        .map(|k| {
            let t = k as f64 / steps.max(1) as f64;
            let u = 1.0 - t;
            Point2::from(a.coords * (u * u) + c.coords * (2.0 * u * t) + b.coords * (t * t))
        })
        .collect()
}

/// Samples a circular arc around `centre` from angle `a0` to `a1` (radians, excluding the start point).
pub fn arc(centre: Point2<f64>, radius: f64, a0: f64, a1: f64, steps: usize) -> Vec<Point2<f64>> {
    (1..=steps.max(1))
        .map(|k| {
            let a = a0 + (a1 - a0) * k as f64 / steps.max(1) as f64;
            Point2::new(centre.x + radius * a.cos(), centre.y + radius * a.sin())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_closed(mesh: &TriangleMesh) {
        let mut edges = std::collections::HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
            }
        }
        for (&(a, b), &n) in &edges {
            assert_eq!(n, 1, "directed edge {a}->{b} used {n} times");
            assert_eq!(
                edges.get(&(b, a)),
                Some(&1),
                "edge {a}->{b} has no opposite"
            );
        }
    }

    #[test]
    fn revolved_cylinder_volume() {
        let profile = [
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            Point2::new(1.0, 2.0),
            Point2::new(0.0, 2.0),
        ];
        let m = revolve(&profile, 256);
        assert_closed(&m);
        let exact = std::f64::consts::PI * 2.0;
        assert!((m.volume() - exact).abs() / exact < 1e-3, "{}", m.volume());
    }

    #[test]
    fn rounded_box_volume_and_closure() {
        let half = Vector3::new(0.3, 0.2, 0.1);
        let m = rounded_box(half, 1e-4, 2);
        assert_closed(&m);
        assert!((m.volume() - 8.0 * 0.3 * 0.2 * 0.1).abs() < 1e-4);
        let (lo, hi) = m.bounds().unwrap();
        assert!((hi - lo - half * 2.0).norm() < 3e-5, "{:?}", hi - lo);
    }

    #[test]
    fn tube_volume() {
        let path: Vec<Point3<f64>> = (0..=10)
            .map(|i| Point3::new(0.0, 0.0, i as f64 * 0.1))
            .collect();
        let m = tube(&path, 0.1, 128);
        assert_closed(&m);
        let exact = std::f64::consts::PI * 0.01;
        assert!((m.volume() - exact).abs() / exact < 1e-3);
    }
}
