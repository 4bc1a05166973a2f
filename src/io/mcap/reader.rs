//! [`McapSource`]: frames of a ROS 2 recording (MCAP file, rosbag2 bag folder or `.db3` file), indexed
//! once and decoded on demand.

use std::path::{Path, PathBuf};

use super::compressed;
use super::images::{self, ImageError};
use super::index::{self, FrameEntry, FrameIndex, MsgRef};
use super::messages::{CompressedImageMsg, Detection2DArrayMsg, ImageMsg};
use super::register::register_depth;
use super::store::{Store, StoredAt};
use crate::io::{
    ColorImage, DepthImage, Frame, FrameMeta, FrameSource, Instance, InstanceMasks, LabelImage,
    McapTopics, ReadOptions, SequenceError, SequenceFormat,
};

/// Reader of ROS 2 recordings (CDR messages): an MCAP file, a rosbag2 bag folder with MCAP or SQLite
/// storage, or a bare rosbag2 `.db3` file.
///
/// One frame per `sensor_msgs/msg/Image` on the depth topic, in stamp order, with the color image of the
/// nearest stamp (within [`index::COLOR_MATCH_TOLERANCE_NS`]), the latest `CameraInfo` at or before the
/// stamp (or the first one), the mask and detections of the same stamp, and the pose composed from
/// `/tf` + `/tf_static` from the fixed frame to the depth image's `frame_id` (an OpenCV optical frame,
/// as the ROS `*_optical_frame` convention makes it), interpolated to the stamp.
///
/// [`McapSource::open`] streams over the file once; [`FrameSource::load`] reads only the chunks that hold
/// the frame's messages and decodes only those messages.
#[derive(Debug)]
pub struct McapSource {
    path: PathBuf,
    topics: McapTopics,
    index: FrameIndex,
}

impl McapSource {
    /// Opens and indexes a recording with the topic names of `options.topics`.
    ///
    /// Errors: [`SequenceError::CorruptMcap`] for a damaged container, [`SequenceError::Unsupported`] for a
    /// topic with another schema, message encoding or image encoding, [`SequenceError::BadMessage`] for
    /// a message that does not decode, [`SequenceError::Missing`] without depth images or CameraInfo, and
    /// [`SequenceError::BadFrame`] when a frame's images or calibration disagree in size.
    pub fn open(path: &Path, options: &ReadOptions) -> Result<Self, SequenceError> {
        Self::from_store(path, Store::mcap_file(path), options)
    }

    /// Opens a rosbag2 bag folder (its `metadata.yaml` and storage files, split files read as one
    /// recording). Errors as [`McapSource::open`], and [`SequenceError::CorruptBag`] for bad metadata or a
    /// damaged SQLite file.
    pub fn open_bag(folder: &Path, options: &ReadOptions) -> Result<Self, SequenceError> {
        Self::from_store(folder, Store::bag_folder(folder)?, options)
    }

    /// Opens a rosbag2 SQLite file (`.db3`) without its folder.
    pub fn open_sqlite(path: &Path, options: &ReadOptions) -> Result<Self, SequenceError> {
        Self::from_store(path, Store::sqlite_file(path), options)
    }

    fn from_store(path: &Path, store: Store, options: &ReadOptions) -> Result<Self, SequenceError> {
        let index = index::build(path, store, &options.topics)?;
        Ok(Self {
            path: path.to_path_buf(),
            topics: options.topics.clone(),
            index,
        })
    }

    fn bad_message(
        &self,
        topic: &str,
        msg: &MsgRef,
        reason: impl std::fmt::Display,
    ) -> SequenceError {
        SequenceError::BadMessage {
            path: self
                .index
                .store
                .file_of(&msg.location)
                .map_or_else(|| self.path.clone(), Path::to_path_buf),
            topic: topic.to_owned(),
            index: msg.index,
            log_time_ns: msg.log_time,
            reason: reason.to_string(),
        }
    }

    fn bad_frame(&self, frame: usize, reason: String) -> SequenceError {
        SequenceError::BadFrame {
            path: self.path.clone(),
            frame,
            reason,
        }
    }

    /// Decodes an image message (raw or compressed) with `raw` or `packed`.
    fn decode<T>(
        &self,
        msg: &MsgRef,
        data: &[u8],
        raw: fn(&ImageMsg<'_>) -> Result<T, ImageError>,
        packed: fn(&CompressedImageMsg<'_>) -> Result<T, ImageError>,
    ) -> Result<T, SequenceError> {
        let topic = &*msg.topic;
        if msg.compressed {
            let m =
                CompressedImageMsg::from_cdr(data).map_err(|e| self.bad_message(topic, msg, e))?;
            packed(&m).map_err(|e| self.bad_message(topic, msg, e))
        } else {
            let m = ImageMsg::from_cdr(data).map_err(|e| self.bad_message(topic, msg, e))?;
            raw(&m).map_err(|e| self.bad_message(topic, msg, e))
        }
    }

    fn instances(&self, msg: &MsgRef, data: &[u8]) -> Result<Vec<Instance>, SequenceError> {
        let topic = &self.topics.detections;
        let det =
            Detection2DArrayMsg::from_cdr(data).map_err(|e| self.bad_message(topic, msg, e))?;
        let mut instances: Vec<Instance> = Vec::with_capacity(det.detections.len());
        for d in &det.detections {
            let label =
                d.id.trim()
                    .parse::<u16>()
                    .ok()
                    .filter(|&l| l != 0)
                    .ok_or_else(|| {
                        self.bad_message(
                            topic,
                            msg,
                            format!(
                                "detection id '{}' is not a mask label (an integer 1..65535)",
                                d.id
                            ),
                        )
                    })?;
            let best = d.results.first().ok_or_else(|| {
                self.bad_message(
                    topic,
                    msg,
                    format!("detection {label} has no class hypothesis (empty results)"),
                )
            })?;
            if instances.iter().all(|i| i.label != label) {
                instances.push(Instance {
                    label,
                    category: best.class_id.clone(),
                    score: best.score as f32,
                    track_id: None,
                });
            }
        }
        Ok(instances)
    }

    fn load_entry(&self, i: usize, entry: &FrameEntry) -> Result<Frame, SequenceError> {
        let refs: Vec<&MsgRef> = [
            Some(&entry.depth),
            entry.color.as_ref(),
            entry.masks.as_ref(),
            entry.detections.as_ref(),
        ]
        .into_iter()
        .flatten()
        .collect();
        let locations: Vec<StoredAt> = refs.iter().map(|r| r.location).collect();
        let mut payloads = self.index.store.load(&locations)?.into_iter();
        let mut next = || {
            payloads
                .next()
                .ok_or_else(|| self.bad_frame(i, "message missing".into()))
        };
        let rect = &entry.rectification;
        let size = (entry.camera.width, entry.camera.height);
        let wrong_size = |what: &str, (w, h): (u32, u32), expected: (u32, u32)| {
            self.bad_frame(
                i,
                format!(
                    "{what} is {w}x{h} but its camera info says {}x{}",
                    expected.0, expected.1
                ),
            )
        };

        let depth_data = next()?;
        let mut depth: DepthImage = self.decode(
            &entry.depth,
            &depth_data,
            images::decode_depth,
            compressed::decode_depth,
        )?;
        if let Some(table) = &rect.depth {
            depth.data = table.apply(&depth.data, 0.0).ok_or_else(|| {
                wrong_size(
                    "depth",
                    (depth.width, depth.height),
                    (table.camera.width, table.camera.height),
                )
            })?;
        }
        if let Some(reg) = &rect.registration {
            let expected = (reg.depth_camera.width, reg.depth_camera.height);
            if (depth.width, depth.height) != expected {
                return Err(wrong_size("depth", (depth.width, depth.height), expected));
            }
            depth = register_depth(&depth, reg, &entry.camera);
        }
        if (depth.width, depth.height) != size {
            return Err(wrong_size("depth", (depth.width, depth.height), size));
        }
        // Color and masks are in the frame's camera: the color camera when depth was registered to it,
        // else the depth camera.
        let image_table = if rect.registration.is_some() {
            rect.color.as_ref()
        } else {
            rect.depth.as_ref()
        };

        let color = match &entry.color {
            Some(r) => {
                let data = next()?;
                let mut c: ColorImage =
                    self.decode(r, &data, images::decode_color, compressed::decode_color)?;
                if (c.width, c.height) != size {
                    return Err(self.bad_frame(
                        i,
                        format!(
                            "color is {}x{} but depth is {}x{}",
                            c.width, c.height, size.0, size.1
                        ),
                    ));
                }
                if let Some(table) = image_table {
                    c.data = table
                        .apply_interleaved(&c.data, 3, 0)
                        .ok_or_else(|| wrong_size("color", (c.width, c.height), size))?;
                }
                Some(c)
            }
            None => None,
        };
        let labels = match &entry.masks {
            Some(r) => {
                let data = next()?;
                let mut l: LabelImage =
                    self.decode(r, &data, images::decode_labels, compressed::decode_labels)?;
                if (l.width, l.height) != size {
                    return Err(self.bad_frame(
                        i,
                        format!(
                            "mask is {}x{} but depth is {}x{}",
                            l.width, l.height, size.0, size.1
                        ),
                    ));
                }
                if let Some(table) = image_table {
                    l.data = table
                        .apply(&l.data, 0)
                        .ok_or_else(|| wrong_size("mask", (l.width, l.height), size))?;
                }
                Some(l)
            }
            None => None,
        };
        let instances = match &entry.detections {
            Some(r) => self.instances(r, &next()?)?,
            None => Vec::new(),
        };
        Ok(Frame {
            index: i,
            timestamp: index::seconds(entry.stamp_ns),
            depth,
            color,
            camera: entry.camera,
            world_from_camera: entry.world_from_camera,
            masks: labels.map(|labels| InstanceMasks { labels, instances }),
        })
    }
}

impl FrameSource for McapSource {
    fn format(&self) -> SequenceFormat {
        match (self.index.store.bag(), self.index.store.storage()) {
            (None, super::bag::Storage::Mcap) => SequenceFormat::Mcap,
            _ => SequenceFormat::Rosbag2,
        }
    }

    fn path(&self) -> &Path {
        &self.path
    }

    fn len(&self) -> usize {
        self.index.frames.len()
    }

    fn meta(&self, i: usize) -> FrameMeta {
        match self.index.frames.get(i) {
            Some(f) => FrameMeta {
                timestamp: index::seconds(f.stamp_ns),
                has_pose: f.world_from_camera.is_some(),
            },
            None => FrameMeta {
                timestamp: 0.0,
                has_pose: false,
            },
        }
    }

    fn load(&self, i: usize) -> Result<Frame, SequenceError> {
        let entry = self.index.frames.get(i).ok_or(SequenceError::OutOfRange {
            index: i,
            len: self.len(),
        })?;
        self.load_entry(i, entry)
    }

    fn describe(&self) -> Vec<String> {
        self.index.description.clone()
    }

    fn warnings(&self) -> Vec<String> {
        self.index.warnings.clone()
    }
}
