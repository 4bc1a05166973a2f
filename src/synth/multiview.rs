//! The single-object multi-view protocol of method §8 (NodeSLAM comparison): one object at the world
//! origin with the identity pose, and 1, 2 or 3 views from uniform random directions, each with the object
//! on the principal axis at 0.30 m, 640×480, fx = fy = 320 (pixel_center 0.5 cameras, i.e. cx = 319.5,
//! cy = 239.5 here), exact depth and perfect masks (depth ≠ 0). A view is redrawn when it is empty.

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use rand::Rng;

use super::raycast::RayScene;
use super::sensor::{SensorModel, measure_depth};
use crate::geometry::PinholeCamera;
use crate::geometry::so3_grid::random_uniform_quaternion;
use crate::io::{Frame, Instance, InstanceMasks, LabelImage};
use crate::mesh::TriangleMesh;

/// Camera distance from the object, metres (method §8 `camera_distance`).
pub const CAMERA_DISTANCE_M: f64 = 0.30;
/// Redraws of an empty view before giving up.
const MAX_REDRAWS: usize = 100;

/// The protocol camera: 640×480, fx = fy = 320, principal point at the image centre.
pub fn protocol_camera() -> PinholeCamera {
    PinholeCamera::new(640, 480, 320.0, 320.0, 319.5, 239.5)
}

/// Renders `views` views of `mesh` (object frame = world frame, metres). `category` labels the masks.
/// Returns `None` if a non-empty view could not be drawn (a degenerate mesh).
pub fn render_views(
    mesh: &TriangleMesh,
    category: &str,
    views: usize,
    rng: &mut impl Rng,
) -> Option<Vec<Frame>> {
    let camera = protocol_camera();
    let mut scene = RayScene::new();
    scene.add(mesh, 1, [0.8, 0.8, 0.8]).ok()?;
    let mut frames = Vec::with_capacity(views);
    for k in 0..views {
        let mut frame = None;
        for _ in 0..MAX_REDRAWS {
            let q = random_uniform_quaternion(rng);
            // The optical axis (+z) points at the origin from CAMERA_DISTANCE_M away.
            let eye = Point3::from(-(q * Vector3::z()) * CAMERA_DISTANCE_M);
            let world_from_camera = Isometry3::from_parts(Translation3::from(eye.coords), q);
            let hits = scene.render(&camera, &world_from_camera);
            let depth = measure_depth(
                &SensorModel::exact(),
                &camera,
                &world_from_camera,
                &hits,
                0,
                k as u64,
            );
            if depth.valid_count() == 0 {
                continue;
            }
            let labels = LabelImage {
                width: camera.width,
                height: camera.height,
                data: depth.data.iter().map(|&d| u16::from(d > 0.0)).collect(),
            };
            frame = Some(Frame {
                index: k,
                timestamp: k as f64,
                depth,
                color: None,
                camera,
                world_from_camera: Some(world_from_camera),
                masks: Some(InstanceMasks {
                    labels,
                    instances: vec![Instance {
                        label: 1,
                        category: category.to_string(),
                        score: 1.0,
                    }],
                }),
            });
            break;
        }
        frames.push(frame?);
    }
    Some(frames)
}
