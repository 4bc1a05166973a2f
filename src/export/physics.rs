//! Collision shapes and mass properties for simulators: the convex hull of a nearly convex visual mesh,
//! else a convex decomposition with parry3d's VHACD (falling back to the single convex hull), and the
//! mass, centre of mass and inertia of a
//! closed mesh of uniform density.

use nalgebra::{Matrix3, Point3, Vector3};

use crate::mesh::TriangleMesh;

thread_local! {
    /// Whether this thread is inside [`caught`]: a panic there is expected and handled.
    static CATCHING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs parry3d geometry that may panic on degenerate input (an internal `unwrap`), with the panic caught:
/// `None` when it panicked.
fn caught<R>(f: impl FnOnce() -> R) -> Option<R> {
    let before = CATCHING.with(|c| c.replace(true));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).ok();
    CATCHING.with(|c| c.set(before));
    result
}

/// Whether a panic now being reported on this thread is one that the collision-shape code catches and
/// handles (for a panic hook that keeps such panics out of the terminal).
pub fn panic_is_caught() -> bool {
    CATCHING.with(|c| c.get())
}

/// Voxel resolution of VHACD (parry's default).
pub const VHACD_RESOLUTION: u32 = 64;
/// Largest concavity VHACD leaves in a part (fraction of the object's size; parry's default 0.01).
pub const VHACD_CONCAVITY: f32 = 0.01;
/// Most convex pieces per object (simulators slow down with many).
pub const MAX_CONVEX_PIECES: u32 = 16;
/// Hulls thinner than this along any principal axis are dropped (MuJoCo rejects a whole model with a flat
/// hull: 0.1 µm failed, 1 µm compiled), metres.
pub const MIN_HULL_THICKNESS_M: f64 = 1e-4;

/// Smallest extent of a point set along its principal axes, metres.
fn thickness(mesh: &TriangleMesh) -> f64 {
    let n = mesh.vertices.len().max(1) as f64;
    let c = mesh
        .vertices
        .iter()
        .fold(Vector3::zeros(), |a, p| a + p.coords)
        / n;
    let cov = mesh.vertices.iter().fold(Matrix3::zeros(), |a, p| {
        let d = p.coords - c;
        a + d * d.transpose()
    });
    cov.symmetric_eigen()
        .eigenvectors
        .column_iter()
        .map(|axis| {
            let (lo, hi) =
                mesh.vertices
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                        let t = (p.coords - c).dot(&axis);
                        (lo.min(t), hi.max(t))
                    });
            hi - lo
        })
        .fold(f64::INFINITY, f64::min)
}

/// How an object's collision shape was made.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionShape {
    /// Convex pieces, object frame, metres.
    pub pieces: Vec<TriangleMesh>,
    /// `"vhacd"`, or `"convex_hull"` (a nearly convex mesh, or the fallback: then `note` says why).
    pub method: &'static str,
    /// Why the fallback was used, if it was.
    pub note: Option<String>,
}

/// Mass properties of a solid of uniform density, object frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassProperties {
    /// Volume, m³.
    pub volume_m3: f64,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass, metres.
    pub center_of_mass: Point3<f64>,
    /// Inertia tensor about the centre of mass (axes of the object frame), kg·m².
    pub inertia: Matrix3<f64>,
}

fn to_parry(p: &Point3<f64>) -> parry3d::math::Vector {
    parry3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32)
}

fn from_parry(v: &parry3d::math::Vector) -> Point3<f64> {
    Point3::new(v.x as f64, v.y as f64, v.z as f64)
}

/// A convex mesh from hull vertices and faces, with per-vertex normals pointing away from its centroid.
fn hull_mesh(vertices: Vec<Point3<f64>>, triangles: Vec<[u32; 3]>) -> TriangleMesh {
    let n = vertices.len().max(1) as f64;
    let c = vertices.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let normals = vertices
        .iter()
        .map(|p| {
            (p.coords - c)
                .try_normalize(1e-12)
                .unwrap_or_else(Vector3::y)
        })
        .collect();
    let mut mesh = TriangleMesh {
        vertices,
        triangles,
        normals,
    };
    orient_outward(&mut mesh);
    mesh
}

/// Flips triangles whose normal points toward the centroid (convex meshes only).
fn orient_outward(mesh: &mut TriangleMesh) {
    let n = mesh.vertices.len().max(1) as f64;
    let c = mesh
        .vertices
        .iter()
        .fold(Vector3::zeros(), |a, p| a + p.coords)
        / n;
    for t in &mut mesh.triangles {
        let [a, b, d] = t.map(|i| mesh.vertices[i as usize]);
        let normal = (b - a).cross(&(d - a));
        if normal.dot(&(a.coords - c)) < 0.0 {
            t.swap(1, 2);
        }
    }
}

/// The convex hull of a mesh's vertices.
pub fn convex_hull(mesh: &TriangleMesh) -> Option<TriangleMesh> {
    if mesh.vertices.len() < 4 {
        return None;
    }
    let points: Vec<parry3d::math::Vector> = mesh.vertices.iter().map(to_parry).collect();
    let (v, t) = caught(|| parry3d::transformation::convex_hull(&points))?;
    if t.is_empty() {
        return None;
    }
    Some(hull_mesh(v.iter().map(from_parry).collect(), t))
}

/// A mesh whose convex hull exceeds its volume by at most this share is its own collision shape, one
/// hull. On the sample's can and bottle the hull exceeds the mesh by 4 % and 11 %, VHACD's pieces by 13 %
/// and 25 % (voxels at resolution 64 inflate them), and VHACD costs 40–150× the hull's time
/// (`examples/vhacd_cost`).
pub const CONVEX_ENOUGH_EXCESS: f64 = 0.12;

/// The collision shape of `mesh` (object frame, metres): its convex hull when that exceeds the mesh's
/// volume by at most [`CONVEX_ENOUGH_EXCESS`], or when it is no larger than the mesh's voxels at VHACD's
/// resolution (VHACD's pieces wrap those voxels, so they could not be tighter than the hull); else a convex
/// decomposition of those voxels with VHACD (the convex hull again when VHACD fails or yields nothing
/// usable).
pub fn collision_shape(mesh: &TriangleMesh) -> Option<CollisionShape> {
    let hull = convex_hull(mesh).filter(|h| thickness(h) >= MIN_HULL_THICKNESS_M);
    let hull_volume = hull
        .as_ref()
        .and_then(|h| mass_properties(h, 1.0))
        .map(|p| p.volume_m3);
    let one_hull = |hull: TriangleMesh| CollisionShape {
        pieces: vec![hull],
        method: "convex_hull",
        note: None,
    };
    if let (Some(h), Some(m)) = (hull_volume, mass_properties(mesh, 1.0))
        && h <= m.volume_m3 * (1.0 + CONVEX_ENOUGH_EXCESS)
    {
        return hull.map(one_hull);
    }
    let params = vhacd_parameters();
    let Some(voxels) = voxelize(mesh, &params) else {
        return decomposed(mesh, None);
    };
    if let Some(h) = hull_volume
        && h <= voxels.compute_volume() as f64
    {
        return hull.map(one_hull);
    }
    decomposed(mesh, decompose_voxels(voxels, &params))
}

/// Volume of the mesh's voxels at VHACD's resolution, m³: a lower bound of what VHACD's pieces enclose
/// (`None` when the voxelization failed).
pub fn voxelized_volume_m3(mesh: &TriangleMesh) -> Option<f64> {
    voxelize(mesh, &vhacd_parameters()).map(|v| v.compute_volume() as f64)
}

/// The mesh's voxels as VHACD makes them (`None` when the voxelization panicked).
fn voxelize(
    mesh: &TriangleMesh,
    params: &parry3d::transformation::vhacd::VHACDParameters,
) -> Option<parry3d::transformation::voxelization::VoxelSet> {
    let points: Vec<parry3d::math::Vector> = mesh.vertices.iter().map(to_parry).collect();
    caught(|| {
        parry3d::transformation::voxelization::VoxelSet::voxelize(
            &points,
            &mesh.triangles,
            params.resolution,
            params.fill_mode,
            false,
        )
    })
}

/// VHACD's convex pieces of `voxels` (`None` when it panicked).
#[allow(clippy::type_complexity)]
fn decompose_voxels(
    voxels: parry3d::transformation::voxelization::VoxelSet,
    params: &parry3d::transformation::vhacd::VHACDParameters,
) -> Option<Vec<(Vec<parry3d::math::Vector>, Vec<[u32; 3]>)>> {
    // VHACD asserts on some degenerate inputs: a panic there is a failure to fall back from.
    caught(|| {
        parry3d::transformation::vhacd::VHACD::from_voxels(params, voxels)
            .compute_convex_hulls(params.convex_hull_downsampling)
    })
}

/// The VHACD parameters of [`collision_shape`].
pub fn vhacd_parameters() -> parry3d::transformation::vhacd::VHACDParameters {
    parry3d::transformation::vhacd::VHACDParameters {
        resolution: VHACD_RESOLUTION,
        concavity: VHACD_CONCAVITY,
        max_convex_hulls: MAX_CONVEX_PIECES,
        ..Default::default()
    }
}

/// [`collision_shape`] with other VHACD parameters (for measuring their cost and fidelity).
pub fn collision_shape_with(
    mesh: &TriangleMesh,
    params: &parry3d::transformation::vhacd::VHACDParameters,
) -> Option<CollisionShape> {
    let hulls = voxelize(mesh, params).and_then(|voxels| decompose_voxels(voxels, params));
    decomposed(mesh, hulls)
}

/// The collision shape of VHACD's `hulls` of `mesh` (`None`: VHACD failed), or the convex hull when there
/// is no usable piece.
#[allow(clippy::type_complexity)]
fn decomposed(
    mesh: &TriangleMesh,
    hulls: Option<Vec<(Vec<parry3d::math::Vector>, Vec<[u32; 3]>)>>,
) -> Option<CollisionShape> {
    let (pieces, note) = match hulls {
        Some(hulls) => {
            let pieces: Vec<TriangleMesh> = hulls
                .into_iter()
                .filter(|(v, t)| v.len() >= 4 && !t.is_empty())
                .map(|(v, t)| hull_mesh(v.iter().map(from_parry).collect(), t))
                .filter(|m| {
                    thickness(m) >= MIN_HULL_THICKNESS_M && mass_properties(m, 1.0).is_some()
                })
                .collect();
            if pieces.is_empty() {
                (pieces, Some("VHACD produced no convex piece".to_string()))
            } else {
                (pieces, None)
            }
        }
        None => (Vec::new(), Some("VHACD failed on this mesh".to_string())),
    };
    if note.is_none() {
        return Some(CollisionShape {
            pieces,
            method: "vhacd",
            note: None,
        });
    }
    convex_hull(mesh).map(|hull| CollisionShape {
        pieces: vec![hull],
        method: "convex_hull",
        note: note.map(|n| format!("{n}; using the convex hull")),
    })
}

/// Volume, centre of mass and inertia of the closed, outward-oriented mesh at `density_kg_m3`, from the
/// signed tetrahedra between the origin and each triangle. `None` for a mesh without positive volume.
pub fn mass_properties(mesh: &TriangleMesh, density_kg_m3: f64) -> Option<MassProperties> {
    let mut volume = 0.0;
    let mut first = Vector3::zeros();
    // Second moment ∫ x xᵀ dV about the origin.
    let mut second = Matrix3::zeros();
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize].coords);
        let v = a.dot(&b.cross(&c)) / 6.0;
        volume += v;
        first += v * (a + b + c) / 4.0;
        let s = a + b + c;
        second += v / 20.0
            * (a * a.transpose() + b * b.transpose() + c * c.transpose() + s * s.transpose());
    }
    if !(volume > 0.0 && volume.is_finite()) {
        return None;
    }
    let com = first / volume;
    let mass = density_kg_m3 * volume;
    // Second moment about the centre of mass, then I = tr(C)·1 − C.
    let c = density_kg_m3 * second - mass * com * com.transpose();
    let inertia = Matrix3::identity() * c.trace() - c;
    Some(MassProperties {
        volume_m3: volume,
        mass_kg: mass,
        center_of_mass: Point3::from(com),
        inertia,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closed box between corners `lo` and `hi`, metres.
    fn box_mesh(lo: [f64; 3], hi: [f64; 3]) -> TriangleMesh {
        let v: Vec<Point3<f64>> = (0..8)
            .map(|i| {
                let pick = |bit: usize, k: usize| if (i >> bit) & 1 == 0 { lo[k] } else { hi[k] };
                Point3::new(pick(0, 0), pick(1, 1), pick(2, 2))
            })
            .collect();
        convex_hull(&TriangleMesh {
            vertices: v,
            triangles: Vec::new(),
            normals: Vec::new(),
        })
        .unwrap()
    }

    fn unit_cube() -> TriangleMesh {
        box_mesh([-0.5; 3], [0.5; 3])
    }

    #[test]
    fn cube_mass_properties_match_the_closed_form() {
        let cube = unit_cube();
        let p = mass_properties(&cube, 1000.0).unwrap();
        assert!((p.volume_m3 - 1.0).abs() < 1e-9, "{p:?}");
        assert!(p.center_of_mass.coords.norm() < 1e-9);
        // Solid cube: I = m (a² + a²) / 12 on the diagonal.
        let expected = 1000.0 * 2.0 / 12.0;
        for i in 0..3 {
            assert!((p.inertia[(i, i)] - expected).abs() < 1e-6, "{}", p.inertia);
            for j in 0..3 {
                if i != j {
                    assert!(p.inertia[(i, j)].abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn decomposition_of_a_convex_mesh_covers_its_volume() {
        let cube = unit_cube();
        let shape = collision_shape(&cube).unwrap();
        assert!(!shape.pieces.is_empty());
        let v: f64 = shape
            .pieces
            .iter()
            .map(|p| mass_properties(p, 1.0).unwrap().volume_m3)
            .sum();
        assert!((v - 1.0).abs() < 0.15, "pieces cover {v} m³ of 1 m³");
        // Convex: its own hull, one piece.
        assert_eq!((shape.method, shape.pieces.len()), ("convex_hull", 1));
    }

    #[test]
    fn caught_geometry_panics_are_flagged_while_they_unwind() {
        assert!(!panic_is_caught());
        let seen = std::cell::Cell::new(false);
        let r: Option<()> = caught(|| {
            seen.set(panic_is_caught());
            panic!("degenerate input")
        });
        assert!(r.is_none());
        assert!(seen.get());
        assert!(!panic_is_caught());
        assert_eq!(caught(|| 7), Some(7));
    }

    #[test]
    fn a_concave_mesh_is_decomposed() {
        // An L of two boxes: its hull exceeds it by about a third.
        let sdf = crate::shape::SdfGrid::from_fn(32, |p| {
            let boxed = |c: [f64; 3], h: [f64; 3]| {
                let q = [
                    (p.x - c[0]).abs() - h[0],
                    (p.y - c[1]).abs() - h[1],
                    (p.z - c[2]).abs() - h[2],
                ];
                let outside = Vector3::new(q[0].max(0.0), q[1].max(0.0), q[2].max(0.0)).norm();
                outside + q[0].max(q[1]).max(q[2]).min(0.0)
            };
            boxed([-0.3, 0.0, 0.0], [0.2, 0.7, 0.3]).min(boxed([0.2, -0.5, 0.0], [0.5, 0.2, 0.3]))
        });
        let mesh = crate::mesh::extract_surface(&sdf, 0.0, 0.1).unwrap();
        let hull = mass_properties(&convex_hull(&mesh).unwrap(), 1.0).unwrap();
        let solid = mass_properties(&mesh, 1.0).unwrap();
        assert!(hull.volume_m3 > solid.volume_m3 * (1.0 + CONVEX_ENOUGH_EXCESS));
        let shape = collision_shape(&mesh).unwrap();
        assert_eq!(shape.method, "vhacd");
        assert!(shape.pieces.len() >= 2, "{} pieces", shape.pieces.len());
    }

    #[test]
    fn a_hull_no_larger_than_the_voxels_is_kept() {
        // Two thin plates 1 cm apart: the hull exceeds them by a fifth, but VHACD's voxels (1.6 cm at
        // resolution 64) bridge the gap and inflate each plate, so no decomposition could be tighter.
        let plate = |y0: f64, y1: f64| box_mesh([-0.5, y0, -0.5], [0.5, y1, 0.5]);
        let (a, b) = (plate(0.0, 0.025), plate(0.035, 0.06));
        let offset = a.vertices.len() as u32;
        let mesh = TriangleMesh {
            vertices: a.vertices.iter().chain(&b.vertices).copied().collect(),
            triangles: a
                .triangles
                .iter()
                .copied()
                .chain(b.triangles.iter().map(|t| t.map(|i| i + offset)))
                .collect(),
            normals: Vec::new(),
        };
        let solid = mass_properties(&mesh, 1.0).unwrap().volume_m3;
        let hull = mass_properties(&convex_hull(&mesh).unwrap(), 1.0)
            .unwrap()
            .volume_m3;
        assert!(
            hull > solid * (1.0 + CONVEX_ENOUGH_EXCESS),
            "{hull} / {solid}"
        );
        assert!(voxelized_volume_m3(&mesh).unwrap() >= hull);
        let shape = collision_shape(&mesh).unwrap();
        assert_eq!((shape.method, shape.pieces.len()), ("convex_hull", 1));
    }
}
