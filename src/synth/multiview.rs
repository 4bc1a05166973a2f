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

/// Renders `views` views of `mesh` (object frame = world frame, metres) from uniform random directions at
/// [`CAMERA_DISTANCE_M`], each optical axis through the origin. `category` labels the masks. Returns `None`
/// if a non-empty view could not be drawn (a degenerate mesh).
pub fn render_views(
    mesh: &TriangleMesh,
    category: &str,
    views: usize,
    rng: &mut impl Rng,
) -> Option<Vec<Frame>> {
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
            frame = render_view(&scene, category, k, &world_from_camera);
            if frame.is_some() {
                break;
            }
        }
        frames.push(frame?);
    }
    Some(frames)
}

/// Renders `mesh` (object frame = world frame, metres) with exact depth from each of the given camera
/// poses (OpenCV optical, protocol camera), with the object's mask labelled 1 and `category`. Returns
/// `None` if the mesh cannot be ray cast or a view does not see it.
pub fn render_views_from(
    mesh: &TriangleMesh,
    category: &str,
    world_from_cameras: &[Isometry3<f64>],
) -> Option<Vec<Frame>> {
    let mut scene = RayScene::new();
    scene.add(mesh, 1, [0.8, 0.8, 0.8]).ok()?;
    world_from_cameras
        .iter()
        .enumerate()
        .map(|(k, pose)| render_view(&scene, category, k, pose))
        .collect()
}

/// One exact view of the scene's single object; `None` when it is not seen.
fn render_view(
    scene: &RayScene,
    category: &str,
    k: usize,
    world_from_camera: &Isometry3<f64>,
) -> Option<Frame> {
    let camera = protocol_camera();
    let hits = scene.render(&camera, world_from_camera);
    let depth = measure_depth(
        &SensorModel::exact(),
        &camera,
        world_from_camera,
        &hits,
        0,
        k as u64,
    );
    if depth.valid_count() == 0 {
        return None;
    }
    let labels = LabelImage {
        width: camera.width,
        height: camera.height,
        data: depth.data.iter().map(|&d| u16::from(d > 0.0)).collect(),
    };
    Some(Frame {
        index: k,
        timestamp: k as f64,
        depth,
        color: None,
        camera,
        world_from_camera: Some(*world_from_camera),
        masks: Some(InstanceMasks {
            labels,
            instances: vec![Instance {
                label: 1,
                category: category.to_string(),
                score: 1.0,
                track_id: None,
            }],
        }),
    })
}

/// Errors writing the protocol's sequences.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolWriteError {
    /// The destination exists.
    #[error("{} already exists; remove it first", path.display())]
    Exists {
        /// The destination.
        path: std::path::PathBuf,
    },
    /// No non-empty view of a shape could be drawn.
    #[error("{category} shape {index}: no non-empty view")]
    NoView {
        /// Category.
        category: String,
        /// Shape index.
        index: u64,
    },
    /// Writing a sequence failed.
    #[error(transparent)]
    Sequence(#[from] crate::io::SequenceError),
    /// Writing a mesh failed.
    #[error(transparent)]
    Mesh(#[from] crate::mesh::io::MeshIoError),
    /// A file-system operation failed.
    #[error("cannot {action} {}: {cause}", path.display())]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The path.
        path: std::path::PathBuf,
        /// Cause.
        cause: std::io::Error,
    },
}

/// Writes the protocol as sdfest folders under `out` (which must not exist): for each of `shapes`
/// held-out shapes of `family` and each count in `views`, a folder `<index>_<n>v` with the rendered views,
/// the mesh (`meshes/001.obj`, object frame = world frame) and `groundtruth.json`. One random stream
/// (seeded by `seed`) draws all view directions, as method §8 does. Everything is written under a
/// temporary name and renamed into place at the end. `progress()` after each sequence. Returns the number
/// of sequences written.
pub fn write_protocol_sequences(
    family: super::ShapeFamily,
    category: &str,
    shapes: usize,
    views: &[usize],
    seed: u64,
    out: &std::path::Path,
    progress: &dyn Fn(),
) -> Result<usize, ProtocolWriteError> {
    use rand::SeedableRng;
    if out.exists() {
        return Err(ProtocolWriteError::Exists {
            path: out.to_path_buf(),
        });
    }
    let io = |action: &'static str, path: &std::path::Path| {
        let path = path.to_path_buf();
        move |cause| ProtocolWriteError::Io {
            action,
            path,
            cause,
        }
    };
    let staging = out.with_extension("partial");
    let _ = std::fs::remove_dir_all(&staging);
    std::fs::create_dir_all(&staging).map_err(io("create", &staging))?;
    let result = (|| {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut written = 0;
        for k in 0..shapes {
            let index = super::dataset::HELD_OUT_OFFSET + k as u64;
            let mesh = super::dataset::procedural_shape(family, 0, index);
            for &n in views {
                let frames = render_views(&mesh, category, n, &mut rng).ok_or_else(|| {
                    ProtocolWriteError::NoView {
                        category: category.into(),
                        index,
                    }
                })?;
                write_sequence(
                    &staging.join(format!("{index}_{n}v")),
                    &mesh,
                    category,
                    &frames,
                    n,
                    seed,
                    index,
                )?;
                written += 1;
                progress();
            }
        }
        Ok(written)
    })();
    match result {
        Ok(n) => {
            std::fs::rename(&staging, out).map_err(io("rename into", out))?;
            Ok(n)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            Err(e)
        }
    }
}

fn write_sequence(
    dir: &std::path::Path,
    mesh: &TriangleMesh,
    category: &str,
    frames: &[Frame],
    views: usize,
    seed: u64,
    index: u64,
) -> Result<(), ProtocolWriteError> {
    use crate::records::groundtruth::{
        GROUNDTRUTH_VERSION, GroundTruth, GroundTruthObject, PoseRecord,
    };
    let mut writer = crate::io::folder::FolderWriter::create(dir, &protocol_camera(), 4000.0)?;
    for f in frames {
        writer.write_frame(f)?;
    }
    let (lo, hi) = mesh.bounds().unwrap_or_default();
    let e = hi - lo;
    let gt = GroundTruth {
        version: GROUNDTRUTH_VERSION,
        world_frame: "the object frame (identity pose at the origin), method §8".into(),
        support_plane: None,
        objects: vec![GroundTruthObject {
            id: 1,
            category: category.into(),
            world_from_object: PoseRecord::from_isometry(&Isometry3::identity()),
            scale: e.max() / (2.0 * super::mesh_sdf::NORMALIZED_EXTENT),
            extents: [e.x, e.y, e.z],
            mesh: "meshes/001.obj".into(),
            shape_seed: 0,
            shape_index: index,
            symmetric_about_y: false,
        }],
        distractors: Vec::new(),
        generator: serde_json::json!({"protocol": "method §8", "views": views, "seed": seed}),
    };
    let mesh_dir = writer.staging_dir().join("meshes");
    std::fs::create_dir_all(&mesh_dir).map_err(|cause| ProtocolWriteError::Io {
        action: "create",
        path: mesh_dir.clone(),
        cause,
    })?;
    let plain = TriangleMesh {
        normals: Vec::new(),
        ..mesh.clone()
    };
    crate::mesh::io::write_obj(&mesh_dir.join("001.obj"), &plain)?;
    let gt_path = writer.staging_dir().join("groundtruth.json");
    let text = serde_json::to_string_pretty(&gt).unwrap_or_default();
    std::fs::write(&gt_path, text).map_err(|cause| ProtocolWriteError::Io {
        action: "write",
        path: gt_path.clone(),
        cause,
    })?;
    writer.finish()?;
    Ok(())
}
