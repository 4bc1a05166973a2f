//! The per-frame index of a recording, built in one streaming pass: which messages make up each frame
//! (one frame per depth image), its intrinsics, how its images are rectified and registered, and its pose.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;

use nalgebra::Isometry3;

use super::bag::Storage;
use super::compressed;
use super::container::ChannelDef;
use super::images::{ImageError, ImageRole, check_image};
use super::messages::{
    CameraInfoMsg, CompressedImageMsg, Detection2DArrayMsg, ImageMsg, PoseType, StampedPoseMsg,
    TfMessage,
};
use super::schemas;
use super::store::{FileSummary, Store, StoredAt, StoredMessage};
use super::tf::TfBuffer;
use crate::geometry::distortion::{Distortion, Undistortion};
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
    /// Camera calibration of the color images.
    ColorCameraInfo,
    /// Poses of the camera or of a body it is mounted on (`--pose-topic`).
    Pose,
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

/// Image transport suffixes tried after a topic's own name, in order: a recording made with
/// image_transport has `/camera/depth/image_rect_raw/compressedDepth` where the raw topic is not recorded.
const TRANSPORT_SUFFIXES: [&str; 2] = ["/compressedDepth", "/compressed"];

impl Role {
    /// The role of `topic` and its rank: 0 for the configured name itself, 1 + i for the name with
    /// [`TRANSPORT_SUFFIXES`]`[i]` (image topics only).
    fn of(topic: &str, topics: &McapTopics) -> (Role, usize) {
        let exact = match topic {
            t if t == topics.depth => Role::Depth,
            t if t == topics.color => Role::Color,
            t if t == topics.camera_info => Role::CameraInfo,
            t if t == topics.color_camera_info => Role::ColorCameraInfo,
            t if t == topics.masks => Role::Masks,
            t if t == topics.detections => Role::Detections,
            t if topics.pose.as_deref() == Some(t) => Role::Pose,
            TF_TOPIC => Role::Tf,
            TF_STATIC_TOPIC => Role::TfStatic,
            _ => Role::Other,
        };
        if exact != Role::Other {
            return (exact, 0);
        }
        for (rank, suffix) in TRANSPORT_SUFFIXES.iter().enumerate() {
            if let Some(base) = topic.strip_suffix(suffix) {
                let role = match base {
                    t if t == topics.depth => Role::Depth,
                    t if t == topics.color && *suffix == "/compressed" => Role::Color,
                    t if t == topics.masks && *suffix == "/compressed" => Role::Masks,
                    _ => continue,
                };
                return (role, rank + 1);
            }
        }
        (Role::Other, 0)
    }

    fn expected_types(self) -> &'static [&'static str] {
        match self {
            Role::Depth | Role::Color | Role::Masks => &[schemas::IMAGE, schemas::COMPRESSED_IMAGE],
            Role::CameraInfo | Role::ColorCameraInfo => &[schemas::CAMERA_INFO],
            Role::Detections => &[schemas::DETECTION_2D_ARRAY],
            Role::Pose => &[
                schemas::ODOMETRY,
                schemas::POSE_STAMPED,
                schemas::POSE_WITH_COVARIANCE_STAMPED,
            ],
            Role::Tf | Role::TfStatic => &[schemas::TF_MESSAGE],
            Role::Other => &[],
        }
    }

    fn label(self) -> &'static str {
        match self {
            Role::Depth => " [depth]",
            Role::Color => " [color]",
            Role::CameraInfo => " [camera info]",
            Role::ColorCameraInfo => " [color camera info]",
            Role::Pose => " [camera poses]",
            Role::Masks => " [instance masks]",
            Role::Detections => " [detections]",
            Role::Tf | Role::TfStatic => " [transforms]",
            Role::Other => "",
        }
    }
}

/// A message of a frame: where it is, its log time (for error messages), its file and whether it is a
/// `CompressedImage`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgRef {
    /// Storage location.
    pub location: StoredAt,
    /// Log time, nanoseconds.
    pub log_time: u64,
    /// A `sensor_msgs/msg/CompressedImage` rather than a raw `Image`.
    pub compressed: bool,
    /// The topic it was read from (the configured name or an image transport subtopic).
    pub topic: Arc<str>,
    /// Its number on that topic (0-based, storage order).
    pub index: u64,
}

/// How a frame's depth is brought into the frame's camera: undistorted, then (when depth and color are
/// different cameras) registered to the color camera.
#[derive(Debug, Clone, Default)]
pub struct Rectification {
    /// Undistortion table of the depth camera; `None` without distortion.
    pub depth: Option<Arc<Undistortion>>,
    /// Undistortion table of the color camera (also used for masks when they come with color); `None`
    /// without distortion or when depth and color share the depth table.
    pub color: Option<Arc<Undistortion>>,
    /// Depth registration to the color camera; `None` when depth and color are one camera.
    pub registration: Option<Registration>,
}

/// Reprojection of depth pixels into another camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// The (undistorted) depth camera.
    pub depth_camera: PinholeCamera,
    /// Pose of the depth optical frame in the color optical frame, metres.
    pub color_from_depth: Isometry3<f64>,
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
    /// Intrinsics of the frame's images after rectification: the depth camera, or the color camera when
    /// depth is registered to color.
    pub camera: PinholeCamera,
    /// Undistortion and registration of the frame's images.
    pub rectification: Rectification,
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
    /// Where the messages are, for loading.
    pub store: Store,
    /// Lines for `sdfest inspect`.
    pub description: Vec<String>,
    /// What was found but not used, for the run summary.
    pub warnings: Vec<String>,
}

#[derive(Debug, Clone)]
struct TopicStats {
    schema: String,
    messages: u64,
    role: Role,
    formats: BTreeSet<(String, u32, u32)>,
}

#[derive(Debug, Clone)]
struct ImageEntry {
    stamp_ns: i64,
    width: u32,
    height: u32,
    frame_id: String,
    msg: MsgRef,
}

#[derive(Debug, Clone)]
struct CameraEntry {
    stamp_ns: i64,
    log_time: u64,
    width: u32,
    height: u32,
    camera: PinholeCamera,
    /// The lens model, or why it cannot be undistorted (an error only where the calibration is used:
    /// a color calibration is read for registration alone).
    distortion: Result<Distortion, String>,
    /// The CameraInfo's topic, for errors.
    topic: Arc<str>,
}

/// Images of one role, by topic rank (see [`Role::of`]).
type Ranked = BTreeMap<usize, Vec<ImageEntry>>;

/// Everything the pass collects.
#[derive(Default)]
struct Collected {
    topics: BTreeMap<String, TopicStats>,
    /// Channels checked, by (file, channel id), with the role and rank they were given and their topic
    /// (shared by every message reference of the channel).
    checked_channels: BTreeMap<(usize, u16), (Role, usize, Arc<str>)>,
    depth: Ranked,
    color: Ranked,
    masks: Ranked,
    detections: Vec<(i64, MsgRef)>,
    cameras: Vec<CameraEntry>,
    color_cameras: Vec<CameraEntry>,
    /// Pose-topic messages: stamp, message, log time and number on the topic.
    poses: Vec<(i64, StampedPoseMsg, u64, u64)>,
    tf: TfBuffer,
    tf_dynamic: Vec<(String, String, i64, Isometry3<f64>)>,
}

/// Checks that a channel has a type its role reads. Channels found under an image transport subtopic name
/// (rank > 0) that do not fit are not an error: they are listed and left alone.
fn check_channel(path: &Path, channel: &ChannelDef, role: Role) -> Result<(), SequenceError> {
    let expected_types = role.expected_types();
    if expected_types.is_empty() {
        return Ok(());
    }
    let expected_list = expected_types.join(" or ");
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
            format!("(none; expected {expected_list})"),
        ));
    };
    if !schemas::READABLE_SCHEMA_ENCODINGS.contains(&schema.encoding.as_str()) {
        return Err(unsupported(
            "schema encoding",
            format!("{} of {}", schema.encoding, schema.name),
        ));
    }
    if !expected_types
        .iter()
        .any(|t| schemas::names_type(&schema.name, t))
    {
        return Err(unsupported(
            "schema",
            format!("{} (expected {expected_list})", schema.name),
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

/// The message type a pose channel carries.
fn pose_type(channel: &ChannelDef) -> PoseType {
    match channel.schema.as_ref().map(|s| s.name.as_str()) {
        Some(n) if schemas::names_type(n, schemas::ODOMETRY) => PoseType::Odometry,
        Some(n) if schemas::names_type(n, schemas::POSE_WITH_COVARIANCE_STAMPED) => {
            PoseType::PoseWithCovarianceStamped
        }
        _ => PoseType::PoseStamped,
    }
}

fn is_compressed(channel: &ChannelDef) -> bool {
    channel
        .schema
        .as_ref()
        .is_some_and(|s| schemas::names_type(&s.name, schemas::COMPRESSED_IMAGE))
}

fn camera_entry(info: &CameraInfoMsg, log_time: u64, topic: &str) -> CameraEntry {
    let k = info.k;
    CameraEntry {
        stamp_ns: info.header.stamp.nanos(),
        log_time,
        width: info.width,
        height: info.height,
        camera: PinholeCamera::new(info.width, info.height, k[0], k[4], k[2], k[5]),
        distortion: Distortion::from_camera_info(&info.distortion_model, &info.d),
        topic: Arc::from(topic),
    }
}

impl Collected {
    fn message(&mut self, topics: &McapTopics, m: StoredMessage<'_>) -> Result<(), SequenceError> {
        let channel = m.channel;
        let path = m.file;
        let key = (m.file_index, channel.id);
        let (role, rank, topic) = match self.checked_channels.get(&key) {
            Some(known) => known.clone(),
            None => {
                let (role, rank) = Role::of(&channel.topic, topics);
                let role = match check_channel(path, channel, role) {
                    Ok(()) => role,
                    Err(_) if rank > 0 => Role::Other,
                    Err(e) => return Err(e),
                };
                let known = (role, rank, Arc::<str>::from(channel.topic.as_str()));
                self.checked_channels.insert(key, known.clone());
                known
            }
        };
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
        let index = stats.messages;
        stats.messages += 1;
        let bad = |reason: String| SequenceError::BadMessage {
            path: path.to_path_buf(),
            topic: channel.topic.clone(),
            index,
            log_time_ns: m.log_time,
            reason,
        };
        let compressed = is_compressed(channel);
        let msg = MsgRef {
            location: m.location,
            log_time: m.log_time,
            compressed,
            topic,
            index,
        };
        let image_role = match role {
            Role::Depth => Some(ImageRole::Depth),
            Role::Color => Some(ImageRole::Color),
            Role::Masks => Some(ImageRole::Labels),
            _ => None,
        };
        let image_error = |e: ImageError| match e {
            ImageError::Encoding(found) => SequenceError::Unsupported {
                path: path.to_path_buf(),
                topic: channel.topic.clone(),
                what: "image encoding",
                found,
            },
            ImageError::Layout(reason) => bad(reason),
        };
        if let Some(image_role) = image_role {
            let (header, encoding, width, height) = if compressed {
                let img = CompressedImageMsg::from_cdr(m.data).map_err(|e| bad(e.to_string()))?;
                let (w, h) = compressed::probe(&img, image_role).map_err(image_error)?;
                (img.header, img.format, w, h)
            } else {
                let img = ImageMsg::from_cdr(m.data).map_err(|e| bad(e.to_string()))?;
                check_image(&img, image_role).map_err(image_error)?;
                (img.header, img.encoding, img.width, img.height)
            };
            if stats.formats.len() < MAX_FORMATS_LISTED {
                stats.formats.insert((encoding, width, height));
            }
            let entry = ImageEntry {
                stamp_ns: header.stamp.nanos(),
                width,
                height,
                frame_id: header.frame_id,
                msg,
            };
            let list = match role {
                Role::Depth => &mut self.depth,
                Role::Color => &mut self.color,
                _ => &mut self.masks,
            };
            list.entry(rank).or_default().push(entry);
            return Ok(());
        }
        match role {
            Role::CameraInfo | Role::ColorCameraInfo => {
                let info = CameraInfoMsg::from_cdr(m.data).map_err(|e| bad(e.to_string()))?;
                let entry = camera_entry(&info, m.log_time, &channel.topic);
                if role == Role::CameraInfo {
                    self.cameras.push(entry);
                } else {
                    self.color_cameras.push(entry);
                }
            }
            Role::Detections => {
                // Decoded once here to report bad messages when opening, and again when the frame loads.
                let det = Detection2DArrayMsg::from_cdr(m.data).map_err(|e| bad(e.to_string()))?;
                self.detections.push((det.header.stamp.nanos(), msg));
            }
            Role::Pose => {
                let pose = StampedPoseMsg::from_cdr(m.data, pose_type(channel))
                    .map_err(|e| bad(e.to_string()))?;
                self.poses
                    .push((pose.header.stamp.nanos(), pose, m.log_time, index));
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
                    if role == Role::TfStatic {
                        self.tf.insert(
                            &t.header.frame_id,
                            &t.child_frame_id,
                            stamp,
                            parent_from_child,
                            true,
                        );
                    } else {
                        // Kept aside: a pose topic replaces the dynamic transforms.
                        self.tf_dynamic.push((
                            t.header.frame_id,
                            t.child_frame_id,
                            stamp,
                            parent_from_child,
                        ));
                    }
                }
            }
            Role::Other => {
                // Other image topics are listed with their formats; they are never an error.
                if stats.formats.len() < MAX_FORMATS_LISTED
                    && let Some(schema) = &channel.schema
                {
                    if schemas::names_type(&schema.name, schemas::IMAGE)
                        && let Ok(img) = ImageMsg::from_cdr(m.data)
                    {
                        stats
                            .formats
                            .insert((img.encoding.clone(), img.width, img.height));
                    } else if schemas::names_type(&schema.name, schemas::COMPRESSED_IMAGE)
                        && let Ok(img) = CompressedImageMsg::from_cdr(m.data)
                    {
                        stats.formats.insert((img.format, 0, 0));
                    }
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

/// The images of the best-ranked topic that has any (the configured name before its transport
/// subtopics), sorted by stamp.
fn best_ranked(ranked: &mut Ranked) -> Vec<ImageEntry> {
    let mut best = ranked
        .values_mut()
        .find(|v| !v.is_empty())
        .map(std::mem::take)
        .unwrap_or_default();
    best.sort_by_key(|e| e.stamp_ns);
    best
}

/// The entry of `entries` (sorted by stamp) latest at or before `stamp`, else the first one.
fn latest_at(entries: &[CameraEntry], stamp: i64) -> Option<&CameraEntry> {
    let k = entries
        .partition_point(|e| e.stamp_ns <= stamp)
        .saturating_sub(1);
    entries.get(k)
}

fn same_frame(a: &str, b: &str) -> bool {
    a.trim_start_matches('/') == b.trim_start_matches('/')
}

/// Undistortion tables, built once per distinct calibration: drivers publish a CameraInfo with every
/// image, and a table per message would hold 8 bytes per pixel for every frame.
#[derive(Default)]
struct Tables(BTreeMap<String, Option<Arc<Undistortion>>>);

impl Tables {
    /// The table of `entry`'s calibration, or why its lens cannot be undistorted.
    fn get(&mut self, entry: &CameraEntry) -> Result<Option<Arc<Undistortion>>, String> {
        let distortion = entry.distortion.clone().map_err(|e| {
            format!(
                "camera info on '{}' (log time {} ns): {e}",
                entry.topic, entry.log_time
            )
        })?;
        // Debug of f64 round-trips, so equal keys are equal calibrations.
        let key = format!("{:?} {:?}", entry.camera, distortion);
        Ok(self
            .0
            .entry(key)
            .or_insert_with(|| {
                (!distortion.is_none())
                    .then(|| Arc::new(Undistortion::new(&entry.camera, &distortion)))
            })
            .clone())
    }
}

/// The storage file that holds `msg`, or `path` for a one-file recording.
fn index_file(store: &Store, msg: &MsgRef, path: &Path) -> std::path::PathBuf {
    store
        .file_of(&msg.location)
        .map_or_else(|| path.to_path_buf(), Path::to_path_buf)
}

/// Scans the recording in `store` (named `path` in messages) and builds its frame index.
pub fn build(
    path: &Path,
    mut store: Store,
    topics: &McapTopics,
) -> Result<FrameIndex, SequenceError> {
    let mut c = Collected::default();
    let files = store.scan(|m| c.message(topics, m))?;
    let bad_frame = |frame: usize, reason: String| SequenceError::BadFrame {
        path: path.to_path_buf(),
        frame,
        reason,
    };
    let mut warnings = Vec::new();

    let depth = best_ranked(&mut c.depth);
    let color = best_ranked(&mut c.color);
    let masks = best_ranked(&mut c.masks);
    let Some(first_depth) = depth.first() else {
        let listed: Vec<&str> = c.topics.keys().map(String::as_str).collect();
        return Err(SequenceError::Missing {
            path: path.to_path_buf(),
            what: format!(
                "no sensor_msgs/msg/Image or CompressedImage messages on the depth topic '{}' or its \
                 /compressedDepth and /compressed subtopics (topics in the recording: {})",
                topics.depth,
                if listed.is_empty() {
                    "none".into()
                } else {
                    listed.join(", ")
                }
            ),
        });
    };
    let depth_topic = first_depth.msg.topic.clone();
    if c.cameras.is_empty() {
        return Err(SequenceError::Missing {
            path: path.to_path_buf(),
            what: format!(
                "no sensor_msgs/msg/CameraInfo on topic '{}': the intrinsics of the depth images on '{}' are unknown",
                topics.camera_info, depth_topic
            ),
        });
    }
    // Frames are matched to poses, colors and masks by stamp: two depth images with one stamp (a
    // recorder that writes no header stamps writes 0 everywhere) cannot be told apart.
    if let Some(pair) = depth.windows(2).find(|w| w[0].stamp_ns == w[1].stamp_ns) {
        let same = depth
            .iter()
            .filter(|d| d.stamp_ns == pair[0].stamp_ns)
            .count();
        return Err(SequenceError::BadMessage {
            path: index_file(&store, &pair[1].msg, path),
            topic: depth_topic.to_string(),
            index: pair[1].msg.index,
            log_time_ns: pair[1].msg.log_time,
            reason: format!(
                "{same} depth images share the header stamp {} ns: frames need distinct, increasing stamps \
                 to be matched with /tf, color and masks",
                pair[0].stamp_ns
            ),
        });
    }
    c.detections.sort_by_key(|d| d.0);
    c.cameras.sort_by_key(|e| e.stamp_ns);
    c.color_cameras.sort_by_key(|e| e.stamp_ns);

    match &topics.pose {
        Some(pose_topic) => {
            if c.poses.is_empty() {
                return Err(SequenceError::Missing {
                    path: path.to_path_buf(),
                    what: format!(
                        "no nav_msgs/msg/Odometry, geometry_msgs/msg/PoseStamped or PoseWithCovarianceStamped \
                         messages on the pose topic '{pose_topic}'"
                    ),
                });
            }
            for (stamp, pose, log_time, index) in &c.poses {
                let body = topics
                    .pose_frame
                    .clone()
                    .or_else(|| pose.child_frame_id.clone().filter(|f| !f.is_empty()))
                    .unwrap_or_else(|| first_depth.frame_id.clone());
                let parent_from_body = isometry_from_xyzw(pose.position, pose.orientation)
                    .ok_or_else(|| SequenceError::BadMessage {
                        path: path.to_path_buf(),
                        topic: pose_topic.clone(),
                        index: *index,
                        log_time_ns: *log_time,
                        reason: "pose has a non-finite position or a zero orientation".into(),
                    })?;
                if same_frame(&pose.header.frame_id, &body) {
                    return Err(SequenceError::BadMessage {
                        path: path.to_path_buf(),
                        topic: pose_topic.clone(),
                        index: *index,
                        log_time_ns: *log_time,
                        reason: format!(
                            "the pose of frame '{body}' is given in the frame '{}' itself",
                            pose.header.frame_id
                        ),
                    });
                }
                c.tf.insert(
                    &pose.header.frame_id,
                    &body,
                    *stamp,
                    parent_from_body,
                    false,
                );
            }
            if !c.tf_dynamic.is_empty() {
                warnings.push(format!(
                    "{} /tf transforms not used: camera poses come from {pose_topic}",
                    c.tf_dynamic.len()
                ));
            }
        }
        None => {
            for (parent, child, stamp, t) in &c.tf_dynamic {
                c.tf.insert(parent, child, *stamp, *t, false);
            }
        }
    }
    c.tf.finalize();

    if let Some(fixed) = &topics.fixed_frame
        && !c.tf.is_empty()
        && !c.tf.has_frame(fixed)
    {
        return Err(SequenceError::Missing {
            path: path.to_path_buf(),
            what: format!(
                "fixed frame '{fixed}' is not in the transform tree of /tf, /tf_static and the pose topic ({})",
                c.tf.describe().join("; ")
            ),
        });
    }

    let mut tables = Tables::default();
    let mut frames = Vec::with_capacity(depth.len());
    let mut fixed_frames: BTreeSet<String> = BTreeSet::new();
    let mut unregistered_warned = false;
    for (i, d) in depth.iter().enumerate() {
        let stamp = d.stamp_ns;
        let size = (d.width, d.height);
        let at = format!("t = {:.6} s", seconds(stamp));
        let cam =
            latest_at(&c.cameras, stamp).ok_or_else(|| bad_frame(i, "no camera info".into()))?;
        if (cam.width, cam.height) != size {
            return Err(bad_frame(
                i,
                format!(
                    "camera info on '{}' (log time {} ns) is for {}x{} images but the depth image on '{depth_topic}' at {at} is {}x{}",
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
        let mut rectification = Rectification {
            depth: tables.get(cam).map_err(|e| bad_frame(i, e))?,
            ..Rectification::default()
        };
        let mut camera = cam.camera;
        let mut camera_frame = d.frame_id.clone();
        let col = nearest(&color, stamp, COLOR_MATCH_TOLERANCE_NS);
        if let Some(col) = col {
            let other_frame = !col.frame_id.is_empty()
                && !d.frame_id.is_empty()
                && !same_frame(&col.frame_id, &d.frame_id);
            let other_size = (col.width, col.height) != size;
            match latest_at(&c.color_cameras, stamp) {
                Some(cc) if other_frame || other_size => {
                    if (cc.width, cc.height) != (col.width, col.height) {
                        return Err(bad_frame(
                            i,
                            format!(
                                "color camera info on '{}' is for {}x{} images but the color image on '{}' is {}x{}",
                                topics.color_camera_info,
                                cc.width,
                                cc.height,
                                col.msg.topic,
                                col.width,
                                col.height
                            ),
                        ));
                    }
                    cc.camera.validate().map_err(|reason| {
                        bad_frame(
                            i,
                            format!(
                                "color camera info on '{}' has implausible intrinsics: {reason}",
                                topics.color_camera_info
                            ),
                        )
                    })?;
                    let color_from_depth = if other_frame {
                        c.tf.lookup(&col.frame_id, &d.frame_id, stamp)
                            .map_err(|e| bad_frame(i, e.to_string()))?
                            .ok_or_else(|| {
                                bad_frame(
                                    i,
                                    format!(
                                        "depth (frame '{}') and color (frame '{}') are different cameras, but no \
                                         transform between them is known at {at}: depth cannot be registered to color",
                                        d.frame_id, col.frame_id
                                    ),
                                )
                            })?
                    } else {
                        Isometry3::identity()
                    };
                    rectification.color = tables.get(cc).map_err(|e| bad_frame(i, e))?;
                    rectification.registration = Some(Registration {
                        depth_camera: cam.camera,
                        color_from_depth,
                    });
                    camera = cc.camera;
                    camera_frame = col.frame_id.clone();
                }
                _ if other_size => {
                    return Err(bad_frame(
                        i,
                        format!(
                            "color image on '{}' is {}x{} but the depth image on '{depth_topic}' at {at} is {}x{}, \
                             and there is no color CameraInfo on '{}' to register depth to color with",
                            col.msg.topic,
                            col.width,
                            col.height,
                            size.0,
                            size.1,
                            topics.color_camera_info
                        ),
                    ));
                }
                _ => {
                    if other_frame && !unregistered_warned {
                        unregistered_warned = true;
                        warnings.push(format!(
                            "color is on frame '{}' and depth on '{}', but there is no color CameraInfo on '{}': \
                             color is taken as registered to depth",
                            col.frame_id, d.frame_id, topics.color_camera_info
                        ));
                    }
                }
            }
        }
        let frame_size = (camera.width, camera.height);
        let mask = exact(&masks, stamp, |e| e.stamp_ns);
        if let Some(m) = mask
            && (m.width, m.height) != frame_size
        {
            return Err(bad_frame(
                i,
                format!(
                    "mask on '{}' is {}x{} but the frame's images at {at} are {}x{}",
                    m.msg.topic, m.width, m.height, frame_size.0, frame_size.1
                ),
            ));
        }
        let detections = exact(&c.detections, stamp, |d| d.0).map(|d| d.1.clone());
        let world_from_camera = if c.tf.has_frame(&camera_frame) {
            let fixed = match &topics.fixed_frame {
                Some(f) => f.clone(),
                None => {
                    c.tf.root_of(&camera_frame)
                        .map_err(|e| bad_frame(i, e.to_string()))?
                }
            };
            let pose =
                c.tf.lookup(&fixed, &camera_frame, stamp)
                    .map_err(|e| bad_frame(i, format!("pose at {at}: {e}")))?;
            fixed_frames.insert(fixed);
            pose
        } else {
            None
        };
        frames.push(FrameEntry {
            stamp_ns: stamp,
            depth: d.msg.clone(),
            color: col.map(|e| e.msg.clone()),
            camera,
            rectification,
            masks: mask.map(|e| e.msg.clone()),
            detections,
            world_from_camera,
        });
    }

    if let Some(bag) = store.bag() {
        for t in &bag.topics {
            let found = c.topics.get(&t.name).map_or(0, |s| s.messages);
            if found != t.message_count {
                warnings.push(format!(
                    "metadata.yaml lists {} messages on {} but the storage files hold {found} (a recording that \
                     was not closed cleanly?)",
                    t.message_count, t.name
                ));
            }
        }
    }
    let description = describe(
        path,
        &store,
        &files,
        &c,
        &frames,
        topics,
        &fixed_frames,
        &depth_topic,
    );
    Ok(FrameIndex {
        frames,
        store,
        description,
        warnings,
    })
}

#[allow(clippy::too_many_arguments)]
fn describe(
    path: &Path,
    store: &Store,
    files: &[FileSummary],
    c: &Collected,
    frames: &[FrameEntry],
    topics: &McapTopics,
    fixed_frames: &BTreeSet<String>,
    depth_topic: &str,
) -> Vec<String> {
    let mut lines = Vec::new();
    match store.bag() {
        Some(bag) => lines.push(format!(
            "{}: rosbag2 bag folder ({} storage, metadata version {}{}), {} file(s)",
            path.display(),
            match bag.storage {
                Storage::Mcap => "MCAP",
                Storage::Sqlite => "SQLite",
            },
            bag.version,
            if bag.ros_distro.is_empty() {
                String::new()
            } else {
                format!(", ROS 2 {}", bag.ros_distro)
            },
            files.len()
        )),
        None if store.storage() == Storage::Sqlite => {
            lines.push(format!("{}: rosbag2 SQLite file", path.display()))
        }
        None => {}
    }
    for f in files {
        let name = if store.bag().is_some() {
            f.path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        } else {
            f.path.display().to_string()
        };
        match store.storage() {
            Storage::Mcap => lines.push(format!(
                "{name}: MCAP (profile '{}', written by '{}'), {} chunks, {} messages",
                f.profile, f.library, f.chunks, f.messages
            )),
            Storage::Sqlite => lines.push(format!("{name}: SQLite, {} messages", f.messages)),
        }
    }
    if let (Some(first), Some(last)) = (frames.first(), frames.last()) {
        lines.push(format!(
            "{} frames from '{}', t = {:.3} .. {:.3} s ({:.3} s); {} with a pose, {} with color, {} with masks",
            frames.len(),
            depth_topic,
            seconds(first.stamp_ns),
            seconds(last.stamp_ns),
            seconds(last.stamp_ns - first.stamp_ns),
            frames.iter().filter(|f| f.world_from_camera.is_some()).count(),
            frames.iter().filter(|f| f.color.is_some()).count(),
            frames.iter().filter(|f| f.masks.is_some()).count(),
        ));
        let r = &first.rectification;
        if r.depth.is_some() || r.color.is_some() {
            lines.push(
                "lens distortion: removed (nearest-neighbour undistortion to the same intrinsics)"
                    .into(),
            );
        }
        if let Some(reg) = &r.registration {
            let t = reg.color_from_depth.translation.vector;
            lines.push(format!(
                "depth registered to the color camera ({}x{}; color_from_depth translation {:.4} {:.4} {:.4} m)",
                first.camera.width, first.camera.height, t.x, t.y, t.z
            ));
        }
    }
    for (topic, s) in &c.topics {
        let formats: Vec<String> = s
            .formats
            .iter()
            .map(|(e, w, h)| {
                if *w == 0 {
                    format!("'{e}'")
                } else {
                    format!("{e} {w}x{h}")
                }
            })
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
        lines.push("no /tf, /tf_static or pose-topic transforms: frames have no pose".into());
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
