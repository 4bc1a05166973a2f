//! The per-frame index of a recording, built in one streaming pass: which messages make up each frame
//! (one frame per depth image), its intrinsics and its pose.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use nalgebra::Isometry3;

use super::container::{self, ChannelDef, ChunkSpan, MessageLocation, ScannedMessage};
use super::images::{ImageError, ImageRole, check_image};
use super::messages::{CameraInfoMsg, Detection2DArrayMsg, ImageMsg, TfMessage};
use super::schemas;
use super::tf::TfBuffer;
use crate::geometry::{PinholeCamera, isometry_from_xyzw};
use crate::io::{McapTopics, SequenceError};

/// A color image belongs to a depth image when their stamps differ by at most this (20 ms), nanoseconds.
pub const COLOR_MATCH_TOLERANCE_NS: i64 = 20_000_000;
/// Topic of dynamic transforms.
pub const TF_TOPIC: &str = "/tf";
/// Topic of static transforms.
pub const TF_STATIC_TOPIC: &str = "/tf_static";
/// Distinct image formats listed per topic by `describe`.
const MAX_FORMATS_LISTED: usize = 4;

/// What a topic is used for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Depth images: one frame each.
    Depth,
    /// Color images.
    Color,
    /// Camera calibration of the depth images.
    CameraInfo,
    /// Instance label images.
    Masks,
    /// Detections giving each label's category.
    Detections,
    /// `/tf`.
    Tf,
    /// `/tf_static`.
    TfStatic,
    /// Not read (only listed).
    Other,
}

impl Role {
    fn of(topic: &str, topics: &McapTopics) -> Role {
        match topic {
            t if t == topics.depth => Role::Depth,
            t if t == topics.color => Role::Color,
            t if t == topics.camera_info => Role::CameraInfo,
            t if t == topics.masks => Role::Masks,
            t if t == topics.detections => Role::Detections,
            TF_TOPIC => Role::Tf,
            TF_STATIC_TOPIC => Role::TfStatic,
            _ => Role::Other,
        }
    }

    fn expected_type(self) -> Option<&'static str> {
        match self {
            Role::Depth | Role::Color | Role::Masks => Some(schemas::IMAGE),
            Role::CameraInfo => Some(schemas::CAMERA_INFO),
            Role::Detections => Some(schemas::DETECTION_2D_ARRAY),
            Role::Tf | Role::TfStatic => Some(schemas::TF_MESSAGE),
            Role::Other => None,
        }
    }

    fn label(self) -> &'static str {
        match self {
            Role::Depth => " [depth]",
            Role::Color => " [color]",
            Role::CameraInfo => " [camera info]",
            Role::Masks => " [instance masks]",
            Role::Detections => " [detections]",
            Role::Tf | Role::TfStatic => " [transforms]",
            Role::Other => "",
        }
    }
}

/// A message of a frame: where it is and its log time (for error messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MsgRef {
    /// Storage location.
    pub location: MessageLocation,
    /// Log time, nanoseconds.
    pub log_time: u64,
}

/// One frame of the index.
#[derive(Debug, Clone)]
pub struct FrameEntry {
    /// Depth header stamp, nanoseconds.
    pub stamp_ns: i64,
    /// Depth image message.
    pub depth: MsgRef,
    /// Matched color image message.
    pub color: Option<MsgRef>,
    /// Intrinsics from the matched CameraInfo.
    pub camera: PinholeCamera,
    /// Label image with the same stamp.
    pub masks: Option<MsgRef>,
    /// Detections with the same stamp.
    pub detections: Option<MsgRef>,
    /// Pose of the camera (OpenCV optical frame) in the fixed frame, metres.
    pub world_from_camera: Option<Isometry3<f64>>,
}

/// The index of a recording.
#[derive(Debug, Clone)]
pub struct FrameIndex {
    /// Frames sorted by stamp.
    pub frames: Vec<FrameEntry>,
    /// Chunk records, for loading.
    pub chunks: Vec<ChunkSpan>,
    /// Lines for `sdfest inspect`.
    pub description: Vec<String>,
}

#[derive(Debug, Clone)]
struct TopicStats {
    schema: String,
    messages: u64,
    role: Role,
    formats: BTreeSet<(String, u32, u32)>,
}

#[derive(Debug, Clone, Copy)]
struct ImageEntry {
    stamp_ns: i64,
    width: u32,
    height: u32,
    msg: MsgRef,
}

#[derive(Debug, Clone)]
struct CameraEntry {
    stamp_ns: i64,
    log_time: u64,
    width: u32,
    height: u32,
    camera: PinholeCamera,
}

/// Everything the pass collects.
#[derive(Default)]
struct Collected {
    topics: BTreeMap<String, TopicStats>,
    checked_channels: BTreeSet<u16>,
    depth: Vec<(ImageEntry, String)>,
    color: Vec<ImageEntry>,
    masks: Vec<ImageEntry>,
    detections: Vec<(i64, MsgRef)>,
    cameras: Vec<CameraEntry>,
    tf: TfBuffer,
}

fn check_channel(path: &Path, channel: &ChannelDef, role: Role) -> Result<(), SequenceError> {
    let Some(expected) = role.expected_type() else {
        return Ok(());
    };
    let unsupported = |what: &'static str, found: String| SequenceError::Unsupported {
        path: path.to_path_buf(),
        topic: channel.topic.clone(),
        what,
        found,
    };
    if channel.message_encoding != schemas::MESSAGE_ENCODING {
        return Err(unsupported(
            "message encoding",
            channel.message_encoding.clone(),
        ));
    }
    let Some(schema) = &channel.schema else {
        return Err(unsupported(
            "schema",
            format!("(none; expected {expected})"),
        ));
    };
    if !schemas::READABLE_SCHEMA_ENCODINGS.contains(&schema.encoding.as_str()) {
        return Err(unsupported(
            "schema encoding",
            format!("{} of {}", schema.encoding, schema.name),
        ));
    }
    if !schemas::names_type(&schema.name, expected) {
        return Err(unsupported(
            "schema",
            format!("{} (expected {expected})", schema.name),
        ));
    }
    if role == Role::Detections
        && let Some(problem) =
            schemas::detection_layout_problem(&String::from_utf8_lossy(&schema.data))
    {
        return Err(unsupported(
            "schema",
            format!("{} ({problem})", schema.name),
        ));
    }
    Ok(())
}

impl Collected {
    fn message(
        &mut self,
        path: &Path,
        topics: &McapTopics,
        m: ScannedMessage<'_>,
    ) -> Result<(), SequenceError> {
        let channel = m.channel;
        let role = Role::of(&channel.topic, topics);
        if self.checked_channels.insert(channel.id) {
            check_channel(path, channel, role)?;
        }
        let stats = self
            .topics
            .entry(channel.topic.clone())
            .or_insert_with(|| TopicStats {
                schema: channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_else(|| "(no schema)".into()),
                messages: 0,
                role,
                formats: BTreeSet::new(),
            });
        stats.messages += 1;
        let bad = |reason: String| SequenceError::BadMessage {
            path: path.to_path_buf(),
            topic: channel.topic.clone(),
            log_time_ns: m.log_time,
            reason,
        };
        let msg = MsgRef {
            location: m.location,
            log_time: m.log_time,
        };
        let image_role = match role {
            Role::Depth => Some(ImageRole::Depth),
            Role::Color => Some(ImageRole::Color),
            Role::Masks => Some(ImageRole::Labels),
            _ => None,
        };
        if let Some(image_role) = image_role {
            let img = ImageMsg::from_cdr(m.data).map_err(|e| bad(e.to_string()))?;
            if stats.formats.len() < MAX_FORMATS_LISTED {
                stats
                    .formats
                    .insert((img.encoding.clone(), img.width, img.height));
            }
            check_image(&img, image_role).map_err(|e| match e {
                ImageError::Encoding(found) => SequenceError::Unsupported {
                    path: path.to_path_buf(),
                    topic: channel.topic.clone(),
                    what: "image encoding",
                    found,
                },
                ImageError::Layout(reason) => bad(reason),
            })?;
            let entry = ImageEntry {
                stamp_ns: img.header.stamp.nanos(),
                width: img.width,
                height: img.height,
                msg,
            };
            match role {
                Role::Depth => self.depth.push((entry, img.header.frame_id)),
                Role::Color => self.color.push(entry),
                _ => self.masks.push(entry),
            }
            return Ok(());
        }
        match role {
            Role::CameraInfo => {
                let info = CameraInfoMsg::from_cdr(m.data).map_err(|e| bad(e.to_string()))?;
                let k = info.k;
                self.cameras.push(CameraEntry {
                    stamp_ns: info.header.stamp.nanos(),
                    log_time: m.log_time,
                    width: info.width,
                    height: info.height,
                    camera: PinholeCamera::new(info.width, info.height, k[0], k[4], k[2], k[5]),
                });
            }
            Role::Detections => {
                // Decoded once here to report bad messages when opening, and again when the frame loads.
                let det = Detection2DArrayMsg::from_cdr(m.data).map_err(|e| bad(e.to_string()))?;
                self.detections.push((det.header.stamp.nanos(), msg));
            }
            Role::Tf | Role::TfStatic => {
                let tf = TfMessage::from_cdr(m.data).map_err(|e| bad(e.to_string()))?;
                for t in tf.transforms {
                    let parent_from_child = isometry_from_xyzw(t.translation, t.rotation).ok_or_else(|| {
                        bad(format!(
                            "transform '{}' -> '{}' has a non-finite translation or a zero rotation",
                            t.header.frame_id, t.child_frame_id
                        ))
                    })?;
                    let stamp = t.header.stamp.nanos();
                    self.tf.insert(
                        &t.header.frame_id,
                        &t.child_frame_id,
                        stamp,
                        parent_from_child,
                        role == Role::TfStatic,
                    );
                }
            }
            Role::Other => {
                // Other image topics are listed with their formats; they are never an error.
                if channel
                    .schema
                    .as_ref()
                    .is_some_and(|s| schemas::names_type(&s.name, schemas::IMAGE))
                    && stats.formats.len() < MAX_FORMATS_LISTED
                    && let Ok(img) = ImageMsg::from_cdr(m.data)
                {
                    stats
                        .formats
                        .insert((img.encoding.clone(), img.width, img.height));
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// Index of the entry nearest to `stamp` among entries sorted by stamp, within `tolerance`.
fn nearest(entries: &[ImageEntry], stamp: i64, tolerance: i64) -> Option<&ImageEntry> {
    let i = entries.partition_point(|e| e.stamp_ns < stamp);
    let candidates = [
        i.checked_sub(1).and_then(|j| entries.get(j)),
        entries.get(i),
    ];
    candidates
        .into_iter()
        .flatten()
        .filter(|e| (e.stamp_ns - stamp).abs() <= tolerance)
        .min_by_key(|e| (e.stamp_ns - stamp).abs())
}

fn exact<T>(entries: &[T], stamp: i64, key: impl Fn(&T) -> i64) -> Option<&T> {
    let i = entries.partition_point(|e| key(e) < stamp);
    entries.get(i).filter(|e| key(e) == stamp)
}

/// Nanoseconds to seconds (a division, so that e.g. 100.1 s round-trips exactly).
pub fn seconds(ns: i64) -> f64 {
    ns as f64 / 1e9
}

/// Scans the recording at `path` and builds its frame index.
pub fn build(path: &Path, topics: &McapTopics) -> Result<FrameIndex, SequenceError> {
    let mut c = Collected::default();
    let scan = container::scan(path, |m| c.message(path, topics, m))?;
    let bad_frame = |frame: usize, reason: String| SequenceError::BadFrame {
        path: path.to_path_buf(),
        frame,
        reason,
    };

    if c.depth.is_empty() {
        let listed: Vec<&str> = c.topics.keys().map(String::as_str).collect();
        return Err(SequenceError::Missing {
            path: path.to_path_buf(),
            what: format!(
                "no sensor_msgs/msg/Image messages on the depth topic '{}' (topics in the file: {})",
                topics.depth,
                if listed.is_empty() {
                    "none".into()
                } else {
                    listed.join(", ")
                }
            ),
        });
    }
    if c.cameras.is_empty() {
        return Err(SequenceError::Missing {
            path: path.to_path_buf(),
            what: format!(
                "no sensor_msgs/msg/CameraInfo on topic '{}': the intrinsics of the depth images on '{}' are unknown",
                topics.camera_info, topics.depth
            ),
        });
    }
    c.depth.sort_by_key(|d| d.0.stamp_ns);
    // Frames are matched to poses, colors and masks by stamp: two depth images with one stamp (a
    // recorder that writes no header stamps writes 0 everywhere) cannot be told apart.
    if let Some(pair) = c
        .depth
        .windows(2)
        .find(|w| w[0].0.stamp_ns == w[1].0.stamp_ns)
    {
        let same = c
            .depth
            .iter()
            .filter(|d| d.0.stamp_ns == pair[0].0.stamp_ns)
            .count();
        return Err(SequenceError::BadMessage {
            path: path.to_path_buf(),
            topic: topics.depth.clone(),
            log_time_ns: pair[1].0.msg.log_time,
            reason: format!(
                "{same} depth images share the header stamp {} ns: frames need distinct, increasing stamps \
                 to be matched with /tf, color and masks",
                pair[0].0.stamp_ns
            ),
        });
    }
    c.color.sort_by_key(|e| e.stamp_ns);
    c.masks.sort_by_key(|e| e.stamp_ns);
    c.detections.sort_by_key(|d| d.0);
    c.cameras.sort_by_key(|e| e.stamp_ns);
    c.tf.finalize();

    if let Some(fixed) = &topics.fixed_frame
        && !c.tf.is_empty()
        && !c.tf.has_frame(fixed)
    {
        return Err(SequenceError::Missing {
            path: path.to_path_buf(),
            what: format!(
                "fixed frame '{fixed}' is not in the /tf tree ({})",
                c.tf.describe().join("; ")
            ),
        });
    }

    let mut frames = Vec::with_capacity(c.depth.len());
    let mut fixed_frames: BTreeSet<String> = BTreeSet::new();
    for (i, (depth, frame_id)) in c.depth.iter().enumerate() {
        let stamp = depth.stamp_ns;
        let size = (depth.width, depth.height);
        let at = format!("t = {:.6} s", seconds(stamp));
        let color = nearest(&c.color, stamp, COLOR_MATCH_TOLERANCE_NS);
        if let Some(col) = color
            && (col.width, col.height) != size
        {
            return Err(bad_frame(
                i,
                format!(
                    "color image on '{}' is {}x{} but the depth image on '{}' at {at} is {}x{}",
                    topics.color, col.width, col.height, topics.depth, size.0, size.1
                ),
            ));
        }
        // Latest calibration at or before the image, else the first one.
        let k = c.cameras.partition_point(|e| e.stamp_ns <= stamp);
        let cam = c
            .cameras
            .get(k.saturating_sub(1))
            .ok_or_else(|| bad_frame(i, "no camera info".into()))?;
        if (cam.width, cam.height) != size {
            return Err(bad_frame(
                i,
                format!(
                    "camera info on '{}' (log time {} ns) is for {}x{} images but the depth image at {at} is {}x{}",
                    topics.camera_info, cam.log_time, cam.width, cam.height, size.0, size.1
                ),
            ));
        }
        if let Err(reason) = cam.camera.validate() {
            return Err(bad_frame(
                i,
                format!(
                    "camera info on '{}' (log time {} ns) has implausible intrinsics: {reason}",
                    topics.camera_info, cam.log_time
                ),
            ));
        }
        let masks = exact(&c.masks, stamp, |e| e.stamp_ns);
        if let Some(m) = masks
            && (m.width, m.height) != size
        {
            return Err(bad_frame(
                i,
                format!(
                    "mask on '{}' is {}x{} but the depth image on '{}' at {at} is {}x{}",
                    topics.masks, m.width, m.height, topics.depth, size.0, size.1
                ),
            ));
        }
        let detections = exact(&c.detections, stamp, |d| d.0).map(|d| d.1);
        let world_from_camera = if c.tf.has_frame(frame_id) {
            let fixed = match &topics.fixed_frame {
                Some(f) => f.clone(),
                None => {
                    c.tf.root_of(frame_id)
                        .map_err(|e| bad_frame(i, e.to_string()))?
                }
            };
            let pose =
                c.tf.lookup(&fixed, frame_id, stamp)
                    .map_err(|e| bad_frame(i, format!("pose at {at}: {e}")))?;
            fixed_frames.insert(fixed);
            pose
        } else {
            None
        };
        frames.push(FrameEntry {
            stamp_ns: stamp,
            depth: depth.msg,
            color: color.map(|e| e.msg),
            camera: cam.camera,
            masks: masks.map(|e| e.msg),
            detections,
            world_from_camera,
        });
    }

    let description = describe(path, &scan, &c, &frames, topics, &fixed_frames);
    Ok(FrameIndex {
        frames,
        chunks: scan.chunks,
        description,
    })
}

fn describe(
    path: &Path,
    scan: &container::Scan,
    c: &Collected,
    frames: &[FrameEntry],
    topics: &McapTopics,
    fixed_frames: &BTreeSet<String>,
) -> Vec<String> {
    let mut lines = vec![format!(
        "{}: MCAP (profile '{}', written by '{}'), {} chunks",
        path.display(),
        scan.profile,
        scan.library,
        scan.chunks.len()
    )];
    if let (Some(first), Some(last)) = (frames.first(), frames.last()) {
        lines.push(format!(
            "{} frames from '{}', t = {:.3} .. {:.3} s ({:.3} s); {} with a pose, {} with color, {} with masks",
            frames.len(),
            topics.depth,
            seconds(first.stamp_ns),
            seconds(last.stamp_ns),
            seconds(last.stamp_ns - first.stamp_ns),
            frames.iter().filter(|f| f.world_from_camera.is_some()).count(),
            frames.iter().filter(|f| f.color.is_some()).count(),
            frames.iter().filter(|f| f.masks.is_some()).count(),
        ));
    }
    for (topic, s) in &c.topics {
        let formats: Vec<String> = s
            .formats
            .iter()
            .map(|(e, w, h)| format!("{e} {w}x{h}"))
            .collect();
        let formats = if formats.is_empty() {
            String::new()
        } else {
            format!(", {}", formats.join(", "))
        };
        lines.push(format!(
            "topic {topic}: {}, {} messages{formats}{}",
            s.schema,
            s.messages,
            s.role.label()
        ));
    }
    if c.tf.is_empty() {
        lines.push("no /tf or /tf_static transforms: frames have no pose".into());
    } else {
        lines.extend(c.tf.describe());
        let fixed: Vec<&str> = fixed_frames.iter().map(String::as_str).collect();
        let how = if topics.fixed_frame.is_some() {
            "given"
        } else {
            "root of the tf tree"
        };
        lines.push(format!(
            "fixed frame: {} ({how})",
            if fixed.is_empty() {
                "-".into()
            } else {
                fixed.join(", ")
            }
        ));
    }
    lines
}
