//! [`McapSource`]: frames of a ROS 2 MCAP recording, indexed once and decoded on demand.

use std::path::{Path, PathBuf};

use super::container::{self, MessageLocation};
use super::images::{decode_color, decode_depth, decode_labels};
use super::index::{self, FrameEntry, FrameIndex, MsgRef};
use super::messages::{Detection2DArrayMsg, ImageMsg};
use crate::io::{
    Frame, FrameMeta, FrameSource, Instance, InstanceMasks, McapTopics, ReadOptions, SequenceError,
    SequenceFormat,
};

/// Reader of ROS 2 MCAP recordings (CDR messages).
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
        let index = index::build(path, &options.topics)?;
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
            path: self.path.clone(),
            topic: topic.to_owned(),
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

    fn image<'a>(
        &self,
        topic: &str,
        msg: &MsgRef,
        data: &'a [u8],
    ) -> Result<ImageMsg<'a>, SequenceError> {
        ImageMsg::from_cdr(data).map_err(|e| self.bad_message(topic, msg, e))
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
        let locations: Vec<MessageLocation> = refs.iter().map(|r| r.location).collect();
        let mut payloads =
            container::load_messages(&self.path, &self.index.chunks, &locations)?.into_iter();
        let mut next = || {
            payloads
                .next()
                .ok_or_else(|| self.bad_frame(i, "message missing".into()))
        };

        let depth_data = next()?;
        let depth_msg = self.image(&self.topics.depth, &entry.depth, &depth_data)?;
        let depth = decode_depth(&depth_msg)
            .map_err(|e| self.bad_message(&self.topics.depth, &entry.depth, e))?;
        let size = (depth.width, depth.height);

        let color = match &entry.color {
            Some(r) => {
                let data = next()?;
                let c = decode_color(&self.image(&self.topics.color, r, &data)?)
                    .map_err(|e| self.bad_message(&self.topics.color, r, e))?;
                if (c.width, c.height) != size {
                    return Err(self.bad_frame(
                        i,
                        format!(
                            "color is {}x{} but depth is {}x{}",
                            c.width, c.height, size.0, size.1
                        ),
                    ));
                }
                Some(c)
            }
            None => None,
        };
        let labels = match &entry.masks {
            Some(r) => {
                let data = next()?;
                let l = decode_labels(&self.image(&self.topics.masks, r, &data)?)
                    .map_err(|e| self.bad_message(&self.topics.masks, r, e))?;
                if (l.width, l.height) != size {
                    return Err(self.bad_frame(
                        i,
                        format!(
                            "mask is {}x{} but depth is {}x{}",
                            l.width, l.height, size.0, size.1
                        ),
                    ));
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
        SequenceFormat::Mcap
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
}
