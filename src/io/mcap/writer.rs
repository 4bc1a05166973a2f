//! [`McapWriter`]: writes posed RGB-D frames as a ROS 2 MCAP recording that [`super::McapSource`] and ROS 2
//! tools read.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;

use super::images::{DepthEncoding, encode_color, encode_depth, encode_labels};
use super::index::TF_TOPIC;
use super::messages::{
    BoundingBox2D, CameraInfoMsg, Detection2D, Detection2DArrayMsg, Header,
    ObjectHypothesisWithPose, TfMessage, Time, TransformStampedMsg,
};
use super::schemas;
use crate::geometry::quaternion_to_xyzw;
use crate::io::{Frame, LabelImage, McapTopics, SequenceError};

/// Fixed frame of the written `/tf` transforms when [`McapTopics::fixed_frame`] is `None`.
pub const DEFAULT_FIXED_FRAME: &str = "world";
/// Default target size of an uncompressed chunk (4 MiB).
pub const DEFAULT_CHUNK_BYTES: u64 = 4 << 20;

/// Options of [`McapWriter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct McapWriterOptions {
    /// Depth image encoding: `16UC1` millimetres (default) or `32FC1` metres.
    pub depth_encoding: DepthEncoding,
    /// Target size of an uncompressed chunk, bytes (chunks are zstd-compressed).
    pub chunk_bytes: u64,
}

impl Default for McapWriterOptions {
    fn default() -> Self {
        Self {
            depth_encoding: DepthEncoding::default(),
            chunk_bytes: DEFAULT_CHUNK_BYTES,
        }
    }
}

/// Writes frames to a ROS 2 MCAP file: per frame a `/tf` transform from the fixed frame to the camera
/// frame (if the frame has a pose), `CameraInfo`, the depth image, the `rgb8` color image and the `mono16`
/// mask with a `Detection2DArray` (if present), all stamped with the frame's timestamp. Output goes to a
/// temporary file that [`McapWriter::finish`] renames into place; dropping the writer unfinished deletes it.
///
/// Frames without a pose write no transform; a reader interpolating `/tf` gives such a frame a pose
/// when it lies between two posed frames.
pub struct McapWriter {
    path: PathBuf,
    tmp: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    topics: McapTopics,
    fixed_frame: String,
    options: McapWriterOptions,
    channels: HashMap<String, u16>,
    sequence: u32,
}

impl std::fmt::Debug for McapWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapWriter")
            .field("path", &self.path)
            .field("options", &self.options)
            .finish()
    }
}

fn temporary_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.partial.{}", std::process::id()))
}

impl McapWriter {
    /// Starts a recording at `path` with the topic names of `topics`; its `fixed_frame` (default
    /// [`DEFAULT_FIXED_FRAME`]) is the parent frame of the written camera poses.
    pub fn create(
        path: &Path,
        topics: &McapTopics,
        options: McapWriterOptions,
    ) -> Result<Self, SequenceError> {
        let tmp = temporary_path(path);
        let file = File::create(&tmp).map_err(|e| SequenceError::io("create", &tmp, e))?;
        let write_options = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("sdfest ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(options.chunk_bytes.max(1)))
            // Compression threads would only add overhead for chunks of a few MiB.
            .compression_threads(0);
        let writer = match write_options.create(BufWriter::new(file)) {
            Ok(w) => w,
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                return Err(SequenceError::bad_file(
                    path,
                    format!("cannot start MCAP: {e}"),
                ));
            }
        };
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            writer: Some(writer),
            topics: topics.clone(),
            fixed_frame: topics
                .fixed_frame
                .clone()
                .unwrap_or_else(|| DEFAULT_FIXED_FRAME.into()),
            options,
            channels: HashMap::new(),
            sequence: 0,
        })
    }

    fn error(&self, e: impl std::fmt::Display) -> SequenceError {
        SequenceError::bad_file(&self.path, format!("cannot write MCAP: {e}"))
    }

    fn write(
        &mut self,
        topic: &str,
        type_name: &str,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), SequenceError> {
        let writer = self
            .writer
            .as_mut()
            .ok_or_else(|| SequenceError::bad_file(&self.path, "writer already finished"))?;
        let channel_id = match self.channels.get(topic) {
            Some(&id) => id,
            None => {
                let definition = schemas::definition(type_name).unwrap_or_default();
                let id = writer
                    .add_schema(type_name, schemas::SCHEMA_ENCODING, definition.as_bytes())
                    .and_then(|schema| {
                        writer.add_channel(
                            schema,
                            topic,
                            schemas::MESSAGE_ENCODING,
                            &BTreeMap::new(),
                        )
                    });
                let id = id.map_err(|e| {
                    SequenceError::bad_file(&self.path, format!("cannot add topic {topic}: {e}"))
                })?;
                self.channels.insert(topic.to_owned(), id);
                id
            }
        };
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time,
            publish_time: log_time,
        };
        let result = self
            .writer
            .as_mut()
            .map(|w| w.write_to_known_channel(&header, data));
        match result {
            Some(Ok(())) => Ok(()),
            Some(Err(e)) => Err(self.error(e)),
            None => Err(self.error("writer already finished")),
        }
    }

    /// Appends one frame; the camera frame `camera_frame_id` (an OpenCV optical frame) names the images and
    /// the child frame of the pose.
    pub fn write_frame(
        &mut self,
        frame: &Frame,
        camera_frame_id: &str,
    ) -> Result<(), SequenceError> {
        let path = self.path.clone();
        let bad = |reason: String| SequenceError::BadFrame {
            path: path.clone(),
            frame: frame.index,
            reason,
        };
        frame.check().map_err(bad)?;
        let stamp = Time::from_seconds(frame.timestamp)
            .filter(|t| t.nanos() >= 0)
            .ok_or_else(|| {
                bad(format!(
                    "timestamp {} s is not a non-negative ROS time",
                    frame.timestamp
                ))
            })?;
        let log_time = stamp.nanos() as u64;
        let header = Header {
            stamp,
            frame_id: camera_frame_id.to_owned(),
        };
        let cdr = |e: super::cdr::CdrWriteError| bad(e.to_string());

        if let Some(world_from_camera) = &frame.world_from_camera {
            let t = world_from_camera.translation.vector;
            let tf = TfMessage {
                transforms: vec![TransformStampedMsg {
                    header: Header {
                        stamp,
                        frame_id: self.fixed_frame.clone(),
                    },
                    child_frame_id: camera_frame_id.to_owned(),
                    translation: [t.x, t.y, t.z],
                    rotation: quaternion_to_xyzw(&world_from_camera.rotation),
                }],
            };
            self.write(
                TF_TOPIC,
                schemas::TF_MESSAGE,
                log_time,
                &tf.to_cdr().map_err(cdr)?,
            )?;
        }

        let info = camera_info_msg(&frame.camera, header.clone());
        let topic = self.topics.camera_info.clone();
        self.write(
            &topic,
            schemas::CAMERA_INFO,
            log_time,
            &info.to_cdr().map_err(cdr)?,
        )?;

        let depth = encode_depth(&frame.depth, header.clone(), self.options.depth_encoding);
        let topic = self.topics.depth.clone();
        self.write(
            &topic,
            schemas::IMAGE,
            log_time,
            &depth.to_cdr().map_err(cdr)?,
        )?;

        if let Some(color) = &frame.color {
            let topic = self.topics.color.clone();
            self.write(
                &topic,
                schemas::IMAGE,
                log_time,
                &encode_color(color, header.clone()).to_cdr().map_err(cdr)?,
            )?;
        }

        if let Some(masks) = &frame.masks {
            let topic = self.topics.masks.clone();
            self.write(
                &topic,
                schemas::IMAGE,
                log_time,
                &encode_labels(&masks.labels, header.clone())
                    .to_cdr()
                    .map_err(cdr)?,
            )?;
            let msg = detections_msg(masks, &header);
            let topic = self.topics.detections.clone();
            self.write(
                &topic,
                schemas::DETECTION_2D_ARRAY,
                log_time,
                &msg.to_cdr().map_err(cdr)?,
            )?;
        }
        Ok(())
    }

    /// Writes the summary and moves the file into place.
    pub fn finish(mut self) -> Result<(), SequenceError> {
        let Some(mut writer) = self.writer.take() else {
            return Err(SequenceError::bad_file(
                &self.path,
                "writer already finished",
            ));
        };
        let result = writer.finish().map_err(|e| self.error(e)).and_then(|_| {
            let file = writer
                .into_inner()
                .into_inner()
                .map_err(|e| SequenceError::io("write", &self.tmp, e.into_error()))?;
            file.sync_all()
                .map_err(|e| SequenceError::io("write", &self.tmp, e))
        });
        let result = result.and_then(|()| {
            std::fs::rename(&self.tmp, &self.path)
                .map_err(|e| SequenceError::io("rename into", &self.path, e))
        });
        if result.is_err() {
            let _ = std::fs::remove_file(&self.tmp);
        }
        result
    }
}

impl Drop for McapWriter {
    fn drop(&mut self) {
        if let Some(writer) = self.writer.take() {
            // Unfinished (an error, or finish never called): leave no partial output.
            drop(writer);
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Axis-aligned pixel bounding box of every label (centre and size, pixels; a box covers whole pixels).
fn bounding_boxes(labels: &LabelImage) -> HashMap<u16, BoundingBox2D> {
    let mut extents: HashMap<u16, [u32; 4]> = HashMap::new();
    let width = labels.width.max(1) as usize;
    for (i, &l) in labels.data.iter().enumerate() {
        if l == 0 {
            continue;
        }
        let (u, v) = ((i % width) as u32, (i / width) as u32);
        let e = extents.entry(l).or_insert([u, v, u, v]);
        e[0] = e[0].min(u);
        e[1] = e[1].min(v);
        e[2] = e[2].max(u);
        e[3] = e[3].max(v);
    }
    extents
        .into_iter()
        .map(|(l, [u0, v0, u1, v1])| {
            let bbox = BoundingBox2D {
                center: [(u0 + u1) as f64 / 2.0, (v0 + v1) as f64 / 2.0],
                theta: 0.0,
                size_x: (u1 - u0 + 1) as f64,
                size_y: (v1 - v0 + 1) as f64,
            };
            (l, bbox)
        })
        .collect()
}

/// The `CameraInfo` of a pinhole camera: no distortion, identity rectification, `P = [K | 0]`.
fn camera_info_msg(cam: &crate::geometry::PinholeCamera, header: Header) -> CameraInfoMsg {
    CameraInfoMsg {
        header,
        height: cam.height,
        width: cam.width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        ..Default::default()
    }
}

/// The `Detection2DArray` of a frame's instances: label as `id`, category as `class_id`, and the label's
/// bounding box.
fn detections_msg(masks: &crate::io::InstanceMasks, header: &Header) -> Detection2DArrayMsg {
    let boxes = bounding_boxes(&masks.labels);
    let detections = masks
        .instances
        .iter()
        .map(|inst| Detection2D {
            header: header.clone(),
            results: vec![ObjectHypothesisWithPose {
                class_id: inst.category.clone(),
                score: inst.score as f64,
                ..Default::default()
            }],
            bbox: boxes.get(&inst.label).copied().unwrap_or_default(),
            id: inst.label.to_string(),
        })
        .collect();
    Detection2DArrayMsg {
        header: header.clone(),
        detections,
    }
}
