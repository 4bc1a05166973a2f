//! Marching cubes (method §5.4) on analytic SDFs: measures, watertightness, orientation, topology.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::f64::consts::PI;

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use sdfest::geometry::{Similarity, isometry_from_xyzw};
use sdfest::mesh::{MeshError, TriangleMesh, extract_surface};
use sdfest::shape::SdfGrid;

const SCALE_M: f64 = 0.1;

fn sphere(r: f64) -> impl Fn(Point3<f64>) -> f64 {
    move |p| p.coords.norm() - r
}

fn assert_outward(mesh: &TriangleMesh, centre: &Point3<f64>) {
    for (v, n) in mesh.vertices.iter().zip(&mesh.normals) {
        assert!((n.norm() - 1.0).abs() < 1e-9);
        assert!(
            n.dot(&(v - centre).normalize()) > 0.99,
            "normal {n:?} at {v:?}"
        );
    }
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
        let face = (b - a).cross(&(c - a));
        let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
        assert!(
            face.dot(&(centroid - centre)) > 0.0,
            "inward triangle {t:?}"
        );
    }
}

#[test]
fn sphere_area_volume_and_orientation() {
    let sdf = SdfGrid::from_fn(64, sphere(0.5));
    for iso in [0.0, 0.02] {
        let start = std::time::Instant::now();
        let mesh = extract_surface(&sdf, iso, SCALE_M).unwrap();
        println!(
            "sphere 64³ iso {iso}: {} vertices, {} triangles in {:.2} ms",
            mesh.vertices.len(),
            mesh.triangles.len(),
            start.elapsed().as_secs_f64() * 1e3
        );
        let r = (0.5 + iso) * SCALE_M;
        let area = 4.0 * PI * r * r;
        let volume = 4.0 / 3.0 * PI * r * r * r;
        println!(
            "  area {:.6} vs {area:.6} ({:+.3} %), volume {:.7} vs {volume:.7} ({:+.3} %)",
            mesh.area(),
            (mesh.area() / area - 1.0) * 100.0,
            mesh.volume(),
            (mesh.volume() / volume - 1.0) * 100.0
        );
        assert!((mesh.area() / area - 1.0).abs() < 0.01);
        assert!((mesh.volume() / volume - 1.0).abs() < 0.01);
        assert!(mesh.is_watertight());
        assert_eq!(mesh.euler_characteristic(), 2);
        assert_outward(&mesh, &Point3::origin());
        // Every vertex lies on the sphere (to interpolation accuracy, a fraction of the 2/63 spacing).
        for v in &mesh.vertices {
            assert!((v.coords.norm() - r).abs() < 0.05 * 2.0 / 63.0 * SCALE_M);
        }
    }
}

#[test]
fn vertices_sit_on_the_reference_grid() {
    // A plane x = c crossing between grid vertices: every vertex at −1 + i·2/63 in y and z, x = c exactly.
    let c = 0.123;
    let sdf = SdfGrid::from_fn(64, |p| (p.x - c).max(p.y.abs() - 0.5).max(p.z.abs() - 0.5));
    let mesh = extract_surface(&sdf, 0.0, 1.0).unwrap();
    let step = 2.0 / 63.0;
    let on_grid = |v: f64| ((v + 1.0) / step - ((v + 1.0) / step).round()).abs() < 1e-9;
    let mut checked = 0;
    for v in &mesh.vertices {
        if (v.x - c).abs() < 1e-6 {
            assert!(on_grid(v.y) && on_grid(v.z), "{v:?}");
            checked += 1;
        }
    }
    assert!(checked > 500);
}

#[test]
fn torus_is_watertight_genus_one() {
    let (big, small) = (0.5, 0.2);
    let sdf = SdfGrid::from_fn(64, |p| {
        let q = (p.x * p.x + p.z * p.z).sqrt() - big;
        (q * q + p.y * p.y).sqrt() - small
    });
    let mesh = extract_surface(&sdf, 0.0, SCALE_M).unwrap();
    assert!(mesh.is_watertight());
    assert_eq!(mesh.euler_characteristic(), 0);
    let volume = 2.0 * PI * PI * big * small * small * SCALE_M.powi(3);
    assert!(
        (mesh.volume() / volume - 1.0).abs() < 0.01,
        "{} vs {volume}",
        mesh.volume()
    );
}

#[test]
fn two_spheres_give_two_components() {
    let sdf = SdfGrid::from_fn(64, |p| {
        let a = (p - Point3::new(-0.45, 0.0, 0.1)).norm() - 0.35;
        let b = (p - Point3::new(0.45, 0.05, 0.0)).norm() - 0.3;
        a.min(b)
    });
    let mesh = extract_surface(&sdf, 0.0, SCALE_M).unwrap();
    assert!(mesh.is_watertight());
    assert_eq!(mesh.euler_characteristic(), 4);
    let volume = 4.0 / 3.0 * PI * (0.35f64.powi(3) + 0.3f64.powi(3)) * SCALE_M.powi(3);
    assert!((mesh.volume() / volume - 1.0).abs() < 0.01);
}

#[test]
fn box_volume() {
    let h = Vector3::new(0.6, 0.35, 0.2);
    let sdf = SdfGrid::from_fn(64, |p| {
        let d = p.coords.abs() - h;
        d.map(|v| v.max(0.0)).norm() + d.max().min(0.0)
    });
    let mesh = extract_surface(&sdf, 0.0, SCALE_M).unwrap();
    assert!(mesh.is_watertight());
    assert_eq!(mesh.euler_characteristic(), 2);
    let volume = 8.0 * h.x * h.y * h.z * SCALE_M.powi(3);
    assert!(
        (mesh.volume() / volume - 1.0).abs() < 0.01,
        "{} vs {volume}",
        mesh.volume()
    );
    // Marching cubes chamfers the 12 sharp edges (skimage does too): ~4 % less area here.
    let area = 8.0 * (h.x * h.y + h.y * h.z + h.x * h.z) * SCALE_M.powi(2);
    assert!(
        (mesh.area() / area - 1.0).abs() < 0.05,
        "{} vs {area}",
        mesh.area()
    );
}

#[test]
fn surface_touching_the_grid_border_is_closed_by_the_padding() {
    // A sphere larger than the cube: the padding caps it with the cube faces.
    let sdf = SdfGrid::from_fn(32, sphere(1.2));
    let mesh = extract_surface(&sdf, 0.0, 1.0).unwrap();
    assert!(mesh.is_watertight());
    assert_eq!(mesh.euler_characteristic(), 2);
    // Ball ∩ cube: the ball (7.238) less six caps of height 0.2 (0.142 each) = 6.38, plus a sliver of the
    // padding cell (up to 0.2/1.2 of a 2/31 spacing on each of the six faces).
    assert!(
        mesh.volume() > 6.3 && mesh.volume() < 6.7,
        "{}",
        mesh.volume()
    );
}

#[test]
fn random_fields_are_watertight() {
    // Noise has many ambiguous faces and cubes: every mesh must still be closed and consistently oriented.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    for trial in 0..400 {
        let r = rng.random_range(2..14);
        let values: Vec<f32> = (0..r * r * r)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let sdf = SdfGrid::new(values).unwrap();
        let iso = rng.random_range(-0.3..0.3);
        match extract_surface(&sdf, iso, 1.0) {
            Ok(mesh) => {
                assert!(mesh.is_watertight(), "trial {trial}");
                assert!(mesh.volume() > 0.0, "trial {trial}");
                assert_eq!(mesh.euler_characteristic() % 2, 0, "trial {trial}");
            }
            Err(MeshError::EmptySurface { .. }) => {}
            Err(e) => panic!("trial {trial}: {e}"),
        }
    }
}

#[test]
fn errors() {
    let sdf = SdfGrid::from_fn(8, sphere(0.5));
    assert!(matches!(
        extract_surface(&sdf, 2.0, 1.0),
        Err(MeshError::EmptySurface { .. })
    ));
    assert!(matches!(
        extract_surface(&sdf, -0.9, 1.0),
        Err(MeshError::EmptySurface { .. })
    ));
    assert!(matches!(
        extract_surface(&sdf, f64::NAN, 1.0),
        Err(MeshError::BadIsoLevel { .. })
    ));
    assert!(matches!(
        extract_surface(&sdf, 0.0, 0.0),
        Err(MeshError::BadScale { .. })
    ));
    assert!(matches!(
        extract_surface(&sdf, 0.0, f64::INFINITY),
        Err(MeshError::BadScale { .. })
    ));
    let mut bad = sdf.clone();
    bad.values_mut()[8 + 2] = f32::NAN;
    assert!(matches!(
        extract_surface(&bad, 0.0, 1.0),
        Err(MeshError::NotFinite {
            ix: 0,
            iy: 1,
            iz: 2,
            ..
        })
    ));
}

#[test]
fn placing_the_mesh_in_the_world() {
    let sdf = SdfGrid::from_fn(32, sphere(0.5));
    let mesh = extract_surface(&sdf, 0.02, 0.08).unwrap();
    let world_from_object = Similarity::new(
        isometry_from_xyzw([1.0, -2.0, 0.5], [0.2, 0.1, -0.3, 0.9]).unwrap(),
        1.0,
    );
    let placed = mesh.transform(&world_from_object);
    assert!(placed.is_watertight());
    assert!((placed.volume() - mesh.volume()).abs() < 1e-12);
    assert_outward(&placed, &Point3::new(1.0, -2.0, 0.5));
}
