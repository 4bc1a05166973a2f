//! Exact ray casting of triangle meshes (parry3d BVHs) for the synthetic sensor: depth, instance labels,
//! surface normals and albedo per pixel. It is independent of the SDF renderer on purpose, so tests of the
//! fitting on synthetic data are not circular.

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;

use crate::geometry::PinholeCamera;
use crate::mesh::TriangleMesh;

/// Largest ray length considered, metres.
pub const MAX_RAY_LENGTH_M: f64 = 50.0;

struct Item {
    label: u16,
    albedo: [f32; 3],
    mesh: parry3d::shape::TriMesh,
    centre: Point3<f64>,
    radius: f64,
}

/// A static scene of triangle meshes in the world frame.
#[derive(Default)]
pub struct RayScene {
    items: Vec<Item>,
}

/// The nearest surface along a ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the unit ray, metres.
    pub distance: f64,
    /// Instance label of the mesh hit (0 = background geometry such as the table).
    pub label: u16,
    /// Unit surface normal at the hit, world frame, facing the ray origin.
    pub normal: Vector3<f64>,
    /// Albedo (linear RGB in [0, 1]) of the mesh hit.
    pub albedo: [f32; 3],
}

/// Error adding a mesh to a scene.
#[derive(Debug, thiserror::Error)]
#[error("mesh with label {label} cannot be ray cast: {reason}")]
pub struct RaySceneError {
    /// Label of the mesh.
    pub label: u16,
    /// Why.
    pub reason: String,
}

impl RayScene {
    /// An empty scene.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a mesh given in world coordinates (metres) with an instance label (0 = background) and albedo.
    pub fn add(
        &mut self,
        mesh: &TriangleMesh,
        label: u16,
        albedo: [f32; 3],
    ) -> Result<(), RaySceneError> {
        let (lo, hi) = mesh.bounds().ok_or(RaySceneError {
            label,
            reason: "no vertices".into(),
        })?;
        let vertices: Vec<parry3d::math::Vector> = mesh
            .vertices
            .iter()
            .map(|v| parry3d::math::Vector::new(v.x as f32, v.y as f32, v.z as f32))
            .collect();
        let trimesh =
            parry3d::shape::TriMesh::new(vertices, mesh.triangles.clone()).map_err(|e| {
                RaySceneError {
                    label,
                    reason: format!("{e:?}"),
                }
            })?;
        let centre = nalgebra::center(&lo, &hi);
        self.items.push(Item {
            label,
            albedo,
            mesh: trimesh,
            centre,
            radius: (hi - lo).norm() / 2.0,
        });
        Ok(())
    }

    /// The nearest hit along the ray from `origin` in unit direction `dir` (world frame).
    pub fn cast(&self, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<Hit> {
        use parry3d::query::RayCast;
        let ray = parry3d::query::Ray::new(
            parry3d::math::Vector::new(origin.x as f32, origin.y as f32, origin.z as f32),
            parry3d::math::Vector::new(dir.x as f32, dir.y as f32, dir.z as f32),
        );
        let mut best: Option<Hit> = None;
        for item in &self.items {
            // Bounding-sphere rejection before the BVH query.
            let oc = item.centre - origin;
            let along = oc.dot(dir);
            if (oc - dir * along).norm_squared() > item.radius * item.radius
                || along + item.radius < 0.0
                || best.is_some_and(|b| along - item.radius > b.distance)
            {
                continue;
            }
            let max = best.map_or(MAX_RAY_LENGTH_M, |b| b.distance) as f32;
            if let Some(hit) = item.mesh.cast_local_ray_and_get_normal(&ray, max, false) {
                let mut n = Vector3::new(
                    hit.normal.x as f64,
                    hit.normal.y as f64,
                    hit.normal.z as f64,
                );
                if n.dot(dir) > 0.0 {
                    n = -n;
                }
                best = Some(Hit {
                    distance: hit.time_of_impact as f64,
                    label: item.label,
                    normal: n,
                    albedo: item.albedo,
                });
            }
        }
        best
    }

    /// Renders a camera view: per pixel (row-major) the nearest hit, if any.
    pub fn render(
        &self,
        camera: &PinholeCamera,
        world_from_camera: &Isometry3<f64>,
    ) -> Vec<Option<Hit>> {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let origin = Point3::from(world_from_camera.translation.vector);
        let mut out = vec![None; w * h];
        out.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
            for (u, px) in row.iter_mut().enumerate() {
                let dir = (world_from_camera.rotation * camera.ray(u as f64, v as f64)).normalize();
                *px = self.cast(&origin, &dir);
            }
        });
        out
    }
}

/// Z-depth (metres, OpenCV camera frame) of a hit at `distance` along the ray through pixel (u, v).
pub fn z_depth(camera: &PinholeCamera, u: f64, v: f64, distance: f64) -> f64 {
    distance / camera.ray(u, v).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::primitives::rounded_box;

    #[test]
    fn box_depth_matches_analytic_depth() {
        // A 0.4 × 0.3 × 0.2 box whose front face (z = 0.9 m) faces the camera at the origin.
        let mut m = rounded_box(Vector3::new(0.2, 0.15, 0.1), 1e-6, 1);
        m.map_vertices(|v| v + Vector3::new(0.0, 0.0, 1.0));
        let mut scene = RayScene::new();
        scene.add(&m, 7, [1.0, 0.0, 0.0]).unwrap();
        let cam = PinholeCamera::new(64, 48, 40.0, 40.0, 31.5, 23.5);
        let hits = scene.render(&cam, &Isometry3::identity());
        let mut inside = 0;
        for v in 0..48 {
            for u in 0..64 {
                let x = (u as f64 - 31.5) / 40.0 * 0.9;
                let y = (v as f64 - 23.5) / 40.0 * 0.9;
                let expect_hit = x.abs() < 0.2 - 1e-3 && y.abs() < 0.15 - 1e-3;
                let hit = hits[v * 64 + u];
                if expect_hit {
                    let hit = hit.expect("pixel on the box face must hit");
                    inside += 1;
                    assert_eq!(hit.label, 7);
                    assert!((z_depth(&cam, u as f64, v as f64, hit.distance) - 0.9).abs() < 1e-5);
                    assert!((hit.normal - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-5);
                }
            }
        }
        assert!(inside > 200, "{inside}");
    }
}
