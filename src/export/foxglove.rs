//! `scene.mcap`: the map as Foxglove shows it, in Foxglove's well-known protobuf schemas (MCAP profile
//! "protobuf"; the schemas are the official FileDescriptorSets, embedded from `foxglove/*.fds`).
//!
//! | topic | schema | what |
//! |---|---|---|
//! | [`OBJECTS_TOPIC`] | `foxglove.SceneUpdate` | one entity per object in [`WORLD_FRAME`]: its mesh as a triangle list at `world_from_object`, coloured by category, a label, and its category, track, score and scale as metadata |
//! | [`TF_TOPIC`] | `foxglove.FrameTransforms` | `world` → [`CAMERA_FRAME`] (OpenCV optical) at each used frame |
//! | [`POINTS_TOPIC`] | `foxglove.PointCloud` | each used frame's depth in [`CAMERA_FRAME`], every [`POINT_STEP_PIXELS`]-th pixel, with its color |
//! | [`COLOR_TOPIC`] | `foxglove.CompressedImage` | each used frame's color image (JPEG) |
//! | [`CALIBRATION_TOPIC`] | `foxglove.CameraCalibration` | each used frame's intrinsics |
//! | [`OVERLAY_TOPIC_PREFIX`]`<object>` | `foxglove.CompressedImage` | the fit drawn over the views of an object (PNG) |
//!
//! Log times are the recording's frame times; the scene update comes at the first frame's time with an
//! unlimited lifetime.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use mcap::records::MessageHeader;
use nalgebra::Isometry3;

use super::protobuf::Message;
use super::{ExportError, io_error};
use crate::io::{ColorImage, Frame};
use crate::mesh::TriangleMesh;

/// File name of the Foxglove recording in a run folder.
pub const SCENE_MCAP: &str = "scene.mcap";
/// Topic of the fitted objects.
pub const OBJECTS_TOPIC: &str = "/sdfest/objects";
/// Topic of the camera poses.
pub const TF_TOPIC: &str = "/tf";
/// Topic of the depth point clouds.
pub const POINTS_TOPIC: &str = "/sdfest/points";
/// Topic of the color frames.
pub const COLOR_TOPIC: &str = "/sdfest/color";
/// Topic of the camera calibrations.
pub const CALIBRATION_TOPIC: &str = "/sdfest/calibration";
/// Prefix of the per-object overlay topics.
pub const OVERLAY_TOPIC_PREFIX: &str = "/sdfest/overlay/";
/// The map's frame.
pub const WORLD_FRAME: &str = "world";
/// The camera's frame (OpenCV optical: x right, y down, z forward).
pub const CAMERA_FRAME: &str = "camera";
/// Every this many pixels in each direction a depth pixel becomes a point (1/16 of the pixels).
pub const POINT_STEP_PIXELS: u32 = 4;
/// JPEG quality of the color frames.
const JPEG_QUALITY: u8 = 85;
/// Height of an object's label above its origin along the object's up axis, as a multiple of its scale.
const LABEL_HEIGHT_PER_SCALE: f64 = 0.7;
/// Opacity of the object meshes (slightly see-through, so the points behind show).
const MESH_ALPHA: f64 = 0.85;

/// `PackedElementField.NumericType` values.
const UINT8: i64 = 1;
const FLOAT32: i64 = 7;

const SCENE_UPDATE_FDS: &[u8] = include_bytes!("foxglove/SceneUpdate.fds");
const FRAME_TRANSFORMS_FDS: &[u8] = include_bytes!("foxglove/FrameTransforms.fds");
const POINT_CLOUD_FDS: &[u8] = include_bytes!("foxglove/PointCloud.fds");
const COMPRESSED_IMAGE_FDS: &[u8] = include_bytes!("foxglove/CompressedImage.fds");
const CAMERA_CALIBRATION_FDS: &[u8] = include_bytes!("foxglove/CameraCalibration.fds");

/// An object as `scene.mcap` shows it.
#[derive(Debug, Clone, Copy)]
pub struct SceneObject<'a> {
    /// Its name in the run folder (`mug_03`).
    pub name: &'a str,
    /// Category.
    pub category: &'a str,
    /// Track id.
    pub track_id: usize,
    /// Fit score.
    pub score: f64,
    /// Scale, metres.
    pub scale_m: f64,
    /// Pose of the object frame in the world (the mesh's frame), metres.
    pub world_from_object: Isometry3<f64>,
    /// The visual mesh in the object frame, metres.
    pub mesh: &'a TriangleMesh,
    /// Overlay pictures by frame index.
    pub overlays: &'a [(usize, ColorImage)],
}

/// RGB of a category (the same hue for the same category in every run).
pub fn category_color(category: &str) -> [f64; 3] {
    match category {
        "bottle" => [0.12, 0.47, 0.71],
        "bowl" => [1.0, 0.50, 0.05],
        "camera" => [0.17, 0.63, 0.17],
        "can" => [0.84, 0.15, 0.16],
        "laptop" => [0.58, 0.40, 0.74],
        "mug" => [0.89, 0.47, 0.76],
        other => {
            // Other categories: a hue from the name's bytes.
            let h = other
                .bytes()
                .fold(0u32, |a, b| a.wrapping_mul(31).wrapping_add(u32::from(b)));
            let t = f64::from(h % 360) / 360.0 * std::f64::consts::TAU;
            [
                0.5 + 0.4 * t.cos(),
                0.5 + 0.4 * (t + 2.1).cos(),
                0.5 + 0.4 * (t + 4.2).cos(),
            ]
        }
    }
}

fn nanos(seconds: f64) -> u64 {
    let ns = (seconds * 1e9).round();
    if ns.is_finite() && ns > 0.0 {
        ns as u64
    } else {
        0
    }
}

fn timestamp(m: &mut Message, field: u32, ns: u64) {
    m.message(field, |t| {
        t.int64(1, (ns / 1_000_000_000) as i64)
            .int64(2, (ns % 1_000_000_000) as i64);
    });
}

fn vector3(m: &mut Message, field: u32, v: [f64; 3]) {
    m.message(field, |t| {
        t.double(1, v[0]).double(2, v[1]).double(3, v[2]);
    });
}

fn quaternion(m: &mut Message, field: u32, q: &nalgebra::UnitQuaternion<f64>) {
    m.message(field, |t| {
        t.double(1, q.i)
            .double(2, q.j)
            .double(3, q.k)
            .double(4, q.w);
    });
}

fn pose(m: &mut Message, field: u32, iso: &Isometry3<f64>) {
    m.message(field, |p| {
        vector3(p, 1, iso.translation.vector.into());
        quaternion(p, 2, &iso.rotation);
    });
}

fn color(m: &mut Message, field: u32, rgb: [f64; 3], alpha: f64) {
    m.message(field, |c| {
        c.double(1, rgb[0])
            .double(2, rgb[1])
            .double(3, rgb[2])
            .double(4, alpha);
    });
}

/// The `foxglove.SceneUpdate` of the objects.
fn scene_update(objects: &[SceneObject<'_>], ns: u64) -> Vec<u8> {
    let mut update = Message::new();
    for o in objects {
        update.message(2, |e| {
            timestamp(e, 1, ns);
            e.string(2, WORLD_FRAME).string(3, o.name).boolean(5, true);
            for (key, value) in [
                ("category", o.category.to_owned()),
                ("track_id", o.track_id.to_string()),
                ("score", format!("{:.3}", o.score)),
                ("scale_m", format!("{:.4}", o.scale_m)),
            ] {
                e.message(6, |kv| {
                    kv.string(1, key).string(2, &value);
                });
            }
            let rgb = category_color(o.category);
            e.message(12, |t| {
                pose(t, 1, &o.world_from_object);
                for v in &o.mesh.vertices {
                    t.message(2, |p| {
                        p.double(1, v.x).double(2, v.y).double(3, v.z);
                    });
                }
                color(t, 3, rgb, MESH_ALPHA);
                let indices: Vec<u32> = o.mesh.triangles.iter().flatten().copied().collect();
                t.packed_fixed32(5, &indices);
            });
            e.message(13, |t| {
                // Above the object along its own up axis (+y of the canonical frame).
                let at = o.world_from_object
                    * nalgebra::Point3::new(0.0, LABEL_HEIGHT_PER_SCALE * o.scale_m, 0.0);
                pose(t, 1, &Isometry3::translation(at.x, at.y, at.z));
                t.boolean(2, true).double(3, 14.0).boolean(4, true);
                color(t, 5, [1.0, 1.0, 1.0], 1.0);
                t.string(6, &format!("{} {}", o.category, o.track_id));
            });
        });
    }
    update.into_bytes()
}

fn frame_transforms(world_from_camera: &Isometry3<f64>, ns: u64) -> Vec<u8> {
    let mut m = Message::new();
    m.message(1, |t| {
        timestamp(t, 1, ns);
        t.string(2, WORLD_FRAME).string(3, CAMERA_FRAME);
        vector3(t, 4, world_from_camera.translation.vector.into());
        quaternion(t, 5, &world_from_camera.rotation);
    });
    m.into_bytes()
}

/// Bytes per point: x, y, z as float32, then red, green, blue, alpha as uint8.
const POINT_BYTES: u32 = 16;

fn point_cloud(frame: &Frame, ns: u64) -> Vec<u8> {
    let cam = &frame.camera;
    let mut data = Vec::new();
    for v in (0..frame.depth.height).step_by(POINT_STEP_PIXELS as usize) {
        for u in (0..frame.depth.width).step_by(POINT_STEP_PIXELS as usize) {
            let z = frame.depth.get(u, v);
            if z <= 0.0 || !z.is_finite() {
                continue;
            }
            let p = cam.backproject(u as f64, v as f64, z as f64);
            for c in [p.x, p.y, p.z] {
                data.extend_from_slice(&(c as f32).to_le_bytes());
            }
            let rgb = frame
                .color
                .as_ref()
                .map_or([200, 200, 200], |c| c.get(u, v));
            data.extend_from_slice(&[rgb[0], rgb[1], rgb[2], 255]);
        }
    }
    let mut m = Message::new();
    timestamp(&mut m, 1, ns);
    m.string(2, CAMERA_FRAME);
    pose(&mut m, 3, &Isometry3::identity());
    m.fixed32(4, POINT_BYTES);
    for (name, offset, ty) in [
        ("x", 0, FLOAT32),
        ("y", 4, FLOAT32),
        ("z", 8, FLOAT32),
        ("red", 12, UINT8),
        ("green", 13, UINT8),
        ("blue", 14, UINT8),
        ("alpha", 15, UINT8),
    ] {
        m.message(5, |f| {
            f.string(1, name).fixed32(2, offset).int64(3, ty);
        });
    }
    m.bytes(6, &data);
    m.into_bytes()
}

fn compressed_image(bytes: &[u8], format: &str, ns: u64) -> Vec<u8> {
    let mut m = Message::new();
    timestamp(&mut m, 1, ns);
    m.bytes(2, bytes).string(3, format).string(4, CAMERA_FRAME);
    m.into_bytes()
}

fn calibration(frame: &Frame, ns: u64) -> Vec<u8> {
    let c = &frame.camera;
    let mut m = Message::new();
    timestamp(&mut m, 1, ns);
    m.fixed32(2, c.width)
        .fixed32(3, c.height)
        .string(4, "plumb_bob")
        .packed_doubles(5, &[0.0; 5])
        .packed_doubles(6, &[c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0])
        .packed_doubles(7, &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
        .packed_doubles(
            8,
            &[
                c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
        )
        .string(9, CAMERA_FRAME);
    m.into_bytes()
}

fn encode_image(image: &ColorImage, format: image::ImageFormat) -> Option<Vec<u8>> {
    let buf = image::RgbImage::from_raw(image.width, image.height, image.data.clone())?;
    let mut out = std::io::Cursor::new(Vec::new());
    match format {
        image::ImageFormat::Jpeg => {
            let encoder =
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, JPEG_QUALITY);
            buf.write_with_encoder(encoder).ok()?;
        }
        f => buf.write_to(&mut out, f).ok()?,
    }
    Some(out.into_inner())
}

/// The encoded messages of one frame.
struct FrameMessages {
    ns: u64,
    transforms: Vec<u8>,
    calibration: Vec<u8>,
    points: Vec<u8>,
    color: Option<Vec<u8>>,
}

fn frame_messages(frame: &Frame) -> FrameMessages {
    let ns = nanos(frame.timestamp);
    let world_from_camera = frame.world_from_camera.unwrap_or_else(Isometry3::identity);
    FrameMessages {
        ns,
        transforms: frame_transforms(&world_from_camera, ns),
        calibration: calibration(frame, ns),
        points: point_cloud(frame, ns),
        color: frame
            .color
            .as_ref()
            .and_then(|c| encode_image(c, image::ImageFormat::Jpeg))
            .map(|jpeg| compressed_image(&jpeg, "jpeg", ns)),
    }
}

/// Writes `scene.mcap` at `path`: the objects, and for each frame of `frames` (those the objects used)
/// its camera pose, point cloud, color image and calibration, and the objects' overlay pictures.
pub fn write_scene_mcap(
    path: &Path,
    objects: &[SceneObject<'_>],
    frames: &BTreeMap<usize, Frame>,
) -> Result<(), ExportError> {
    let other = |e: &dyn std::fmt::Display| ExportError::Io {
        path: path.to_path_buf(),
        cause: std::io::Error::other(e.to_string()),
    };
    let file = File::create(path).map_err(io_error(path))?;
    let mut writer = mcap::WriteOptions::new()
        .profile("")
        .library(concat!("sdfest ", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .create(BufWriter::new(file))
        .map_err(|e| other(&e))?;
    let mut channels: HashMap<String, u16> = HashMap::new();
    let mut sequence = 0u32;
    let mut write = |topic: &str,
                     schema: &str,
                     descriptor: &[u8],
                     ns: u64,
                     data: &[u8]|
     -> Result<(), ExportError> {
        let id = match channels.get(topic) {
            Some(&id) => id,
            None => {
                let schema_id = writer
                    .add_schema(schema, "protobuf", descriptor)
                    .map_err(|e| other(&e))?;
                let id = writer
                    .add_channel(schema_id, topic, "protobuf", &BTreeMap::new())
                    .map_err(|e| other(&e))?;
                channels.insert(topic.to_owned(), id);
                id
            }
        };
        sequence = sequence.wrapping_add(1);
        writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: id,
                    sequence,
                    log_time: ns,
                    publish_time: ns,
                },
                data,
            )
            .map_err(|e| other(&e))
    };
    let first_ns = frames.values().next().map_or(0, |f| nanos(f.timestamp));
    write(
        OBJECTS_TOPIC,
        "foxglove.SceneUpdate",
        SCENE_UPDATE_FDS,
        first_ns,
        &scene_update(objects, first_ns),
    )?;
    // The per-frame messages are encoded in parallel (JPEG and point clouds are most of the cost), then
    // written in time order.
    let per_frame: Vec<FrameMessages> = {
        use rayon::prelude::*;
        let list: Vec<&Frame> = frames.values().collect();
        list.par_iter().map(|f| frame_messages(f)).collect()
    };
    for m in &per_frame {
        write(
            TF_TOPIC,
            "foxglove.FrameTransforms",
            FRAME_TRANSFORMS_FDS,
            m.ns,
            &m.transforms,
        )?;
        write(
            CALIBRATION_TOPIC,
            "foxglove.CameraCalibration",
            CAMERA_CALIBRATION_FDS,
            m.ns,
            &m.calibration,
        )?;
        write(
            POINTS_TOPIC,
            "foxglove.PointCloud",
            POINT_CLOUD_FDS,
            m.ns,
            &m.points,
        )?;
        if let Some(color) = &m.color {
            write(
                COLOR_TOPIC,
                "foxglove.CompressedImage",
                COMPRESSED_IMAGE_FDS,
                m.ns,
                color,
            )?;
        }
    }
    let overlays: Vec<(String, u64, Option<Vec<u8>>)> = {
        use rayon::prelude::*;
        let list: Vec<(&str, &usize, &ColorImage)> = objects
            .iter()
            .flat_map(|o| o.overlays.iter().map(move |(i, img)| (o.name, i, img)))
            .collect();
        list.par_iter()
            .map(|(name, index, image)| {
                let ns = frames.get(index).map_or(first_ns, |f| nanos(f.timestamp));
                let png = encode_image(image, image::ImageFormat::Png)
                    .map(|png| compressed_image(&png, "png", ns));
                (format!("{OVERLAY_TOPIC_PREFIX}{name}"), ns, png)
            })
            .collect()
    };
    for (topic, ns, message) in &overlays {
        if let Some(message) = message {
            write(
                topic,
                "foxglove.CompressedImage",
                COMPRESSED_IMAGE_FDS,
                *ns,
                message,
            )?;
        }
    }
    writer.finish().map_err(|e| other(&e))?;
    Ok(())
}
