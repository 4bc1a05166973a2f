//! Mesh → SDF against closed-form SDFs, on open meshes, and the method §1.4 normalization.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::f64::consts::PI;

use nalgebra::{Point2, Point3, Vector3};
use sdfest::mesh::TriangleMesh;
use sdfest::synth::mesh_sdf::{MeshSdfError, NORMALIZED_EXTENT, mesh_to_sdf, normalization};
use sdfest::synth::primitives::{revolve, rounded_box};

const R: usize = 32;

fn sphere_mesh(radius: f64) -> TriangleMesh {
    let profile: Vec<Point2<f64>> = (0..=96)
        .map(|k| {
            let a = -PI / 2.0 + PI * k as f64 / 96.0;
            Point2::new((radius * a.cos()).max(0.0), radius * a.sin())
        })
        .collect();
    revolve(&profile, 192)
}

fn max_error(grid: &sdfest::shape::SdfGrid, f: impl Fn(Point3<f64>) -> f64) -> f64 {
    let r = grid.resolution();
    let step = grid.spacing();
    let mut worst = 0.0f64;
    for ix in 0..r {
        for iy in 0..r {
            for iz in 0..r {
                let p = Point3::new(
                    -1.0 + ix as f64 * step,
                    -1.0 + iy as f64 * step,
                    -1.0 + iz as f64 * step,
                );
                worst = worst.max((grid.at(ix, iy, iz) as f64 - f(p)).abs());
            }
        }
    }
    worst
}

#[test]
fn sphere_sdf_matches_closed_form() {
    let (grid, norm) = mesh_to_sdf(&sphere_mesh(0.05), R).unwrap();
    assert!((norm.scale - 2.0 * NORMALIZED_EXTENT / 0.1).abs() < 1e-6);
    // Faceting of the tessellated sphere is below 1e-3 in normalized units.
    let err = max_error(&grid, |p| p.coords.norm() - NORMALIZED_EXTENT);
    assert!(err < 2e-3, "max error {err}");
}

#[test]
fn box_sdf_matches_closed_form() {
    let half = Vector3::new(1.0, 0.5, 0.25);
    let (grid, _) = mesh_to_sdf(&rounded_box(half, 1e-6, 1), R).unwrap();
    let h = half * (NORMALIZED_EXTENT / 1.0);
    let err = max_error(&grid, |p| {
        let q = p.coords.abs() - h;
        q.sup(&Vector3::zeros()).norm() + q.max().min(0.0)
    });
    assert!(err < 1e-4, "max error {err}");
}

#[test]
fn cylinder_sdf_matches_closed_form() {
    // Radius 0.5, height 2 (the longest side) → normalized radius 0.46875, half height 0.9375.
    let profile = [
        Point2::new(0.0, -1.0),
        Point2::new(0.5, -1.0),
        Point2::new(0.5, 1.0),
        Point2::new(0.0, 1.0),
    ];
    let (grid, _) = mesh_to_sdf(&revolve(&profile, 256), R).unwrap();
    let (rn, hn) = (0.5 * NORMALIZED_EXTENT, NORMALIZED_EXTENT);
    let err = max_error(&grid, |p| {
        let d = Vector3::new((p.x * p.x + p.z * p.z).sqrt() - rn, p.y.abs() - hn, 0.0);
        d.x.max(d.y).min(0.0) + Vector3::new(d.x.max(0.0), d.y.max(0.0), 0.0).norm()
    });
    assert!(err < 2e-3, "max error {err}");
}

#[test]
fn open_mesh_with_cracks_keeps_the_right_sign() {
    let closed = sphere_mesh(1.0);
    // Remove every 40th triangle (small holes, each smaller than a voxel) and split all shared vertices:
    // a triangle soup that is not watertight in any sense.
    let mut open = TriangleMesh::default();
    for (i, t) in closed.triangles.iter().enumerate() {
        if i % 40 == 7 {
            continue;
        }
        let base = open.vertices.len() as u32;
        open.vertices.extend(closed.corners(t).unwrap());
        open.triangles.push([base, base + 1, base + 2]);
    }
    let (grid, _) = mesh_to_sdf(&open, R).unwrap();
    let (reference, _) = mesh_to_sdf(&closed, R).unwrap();
    let c = R / 2;
    assert!(
        grid.at(c, c, c) < -0.8,
        "centre must be inside: {}",
        grid.at(c, c, c)
    );
    let mut sign_errors = 0;
    for (a, b) in grid.values().iter().zip(reference.values()) {
        if a.signum() != b.signum() && b.abs() > 0.05 {
            sign_errors += 1;
        }
    }
    assert_eq!(sign_errors, 0);
}

#[test]
fn normalization_is_bbox_centre_and_longest_side() {
    let mut m = rounded_box(Vector3::new(0.2, 0.1, 0.05), 1e-6, 1);
    m.map_vertices(|v| v + Vector3::new(3.0, -1.0, 0.5));
    let n = normalization(&m).unwrap();
    let (lo, hi) = m.bounds().unwrap();
    let a = n.transform_point(&lo);
    let b = n.transform_point(&hi);
    assert!((a.coords + b.coords).norm() < 1e-9, "centred");
    assert!(((b - a).max() - 2.0 * NORMALIZED_EXTENT).abs() < 1e-9);
    assert!((n.scale - 2.0 * NORMALIZED_EXTENT / (hi - lo).max()).abs() < 1e-9);
    assert!((n.scale / (2.0 * NORMALIZED_EXTENT / 0.4) - 1.0).abs() < 1e-3);
}

#[test]
fn bad_meshes_are_rejected_with_reasons() {
    assert!(matches!(
        mesh_to_sdf(&TriangleMesh::default(), R),
        Err(MeshSdfError::Degenerate { .. })
    ));
    let mut m = sphere_mesh(1.0);
    m.vertices[3].x = f64::NAN;
    assert!(matches!(
        mesh_to_sdf(&m, R),
        Err(MeshSdfError::NonFinite { index: 3, .. })
    ));
    let mut m = sphere_mesh(1.0);
    m.triangles.push([0, 1, 1_000_000]);
    assert!(matches!(
        mesh_to_sdf(&m, R),
        Err(MeshSdfError::BadIndex {
            vertex: 1_000_000,
            ..
        })
    ));
    // A sphere with a large hole (top cap removed): the sign flips across the opening and the SDF jumps.
    let mut holed = sphere_mesh(1.0);
    let verts = holed.vertices.clone();
    holed
        .triangles
        .retain(|t| t.iter().all(|&i| verts[i as usize].y < 0.6));
    let e = mesh_to_sdf(&holed, R).unwrap_err();
    assert!(matches!(e, MeshSdfError::Inconsistent { .. }), "{e}");
    assert!(e.to_string().contains("holes"));
}
