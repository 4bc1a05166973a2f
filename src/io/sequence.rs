//! The [`Sequence`] of frames, opened from any supported format, and the [`FrameSource`] trait that each
//! reader implements. Frames are loaded on demand so a long recording never has to fit in memory.

use std::path::{Path, PathBuf};

use super::{Frame, SequenceError};

/// The on-disk layout a sequence was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SequenceFormat {
    /// MCAP recording with ROS 2 CDR messages.
    Mcap,
    /// A rosbag2 bag folder (MCAP or SQLite storage, possibly split) or a bare `.db3` file.
    Rosbag2,
    /// The sdfest folder layout (`camera.json`, `poses.txt`, `depth/`, ...).
    Folder,
    /// A TUM RGB-D dataset as published (`rgb.txt`, `depth.txt`, `groundtruth.txt`).
    Tum,
    /// Redwood / Open3D `.log` trajectory with an `rgbd.match` pairing file.
    Redwood,
    /// A single RGB-D pair without a pose (the identity is assumed).
    SinglePair,
    /// Frames held in memory (synthetic protocols, programs that make their own frames).
    Memory,
}

impl std::fmt::Display for SequenceFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            SequenceFormat::Mcap => "MCAP (ROS 2 CDR)",
            SequenceFormat::Rosbag2 => "rosbag2 (ROS 2 CDR)",
            SequenceFormat::Folder => "sdfest folder",
            SequenceFormat::Tum => "TUM RGB-D",
            SequenceFormat::Redwood => "Redwood .log trajectory",
            SequenceFormat::SinglePair => "single RGB-D pair",
            SequenceFormat::Memory => "frames in memory",
        })
    }
}

/// What to do with frames that have no camera pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MissingPose {
    /// Skip them and count them in [`SequenceInfo::skipped_without_pose`] (the default).
    #[default]
    Skip,
    /// Fail with [`SequenceError::BadFrame`] naming the first such frame.
    Error,
    /// Keep them with `world_from_camera = None` (for inspection).
    Keep,
}

/// ROS 2 topic names read from an MCAP recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct McapTopics {
    /// `sensor_msgs/msg/Image` depth (`16UC1` millimetres or `32FC1` metres).
    pub depth: String,
    /// `sensor_msgs/msg/Image` or `CompressedImage` color (optional in the recording). Registered to
    /// depth, or a camera of its own with a CameraInfo on [`McapTopics::color_camera_info`] (depth is then
    /// registered to it).
    pub color: String,
    /// `sensor_msgs/msg/CameraInfo` of the depth image.
    pub camera_info: String,
    /// `sensor_msgs/msg/CameraInfo` of the color image, read only when color and depth are different
    /// cameras (another optical frame or image size).
    pub color_camera_info: String,
    /// `sensor_msgs/msg/Image` or PNG `CompressedImage` instance labels (`mono16`/`16UC1`, 0 =
    /// background), optional; in the color image when depth is registered to color.
    pub masks: String,
    /// `vision_msgs/msg/Detection2DArray` giving each label's category and score, optional.
    pub detections: String,
    /// Fixed frame of the transform tree; `None` picks the root of the tree.
    pub fixed_frame: Option<String>,
    /// A `nav_msgs/msg/Odometry`, `geometry_msgs/msg/PoseStamped` or `PoseWithCovarianceStamped` topic
    /// giving the camera trajectory instead of `/tf` (whose dynamic transforms are then not used;
    /// `/tf_static` still links the body to the camera).
    pub pose: Option<String>,
    /// The frame whose pose the pose topic gives; `None` takes Odometry's `child_frame_id`, or for the
    /// types without one the depth image's optical frame.
    pub pose_frame: Option<String>,
}

impl Default for McapTopics {
    fn default() -> Self {
        Self {
            depth: "/camera/depth/image_rect_raw".into(),
            color: "/camera/color/image_raw".into(),
            camera_info: "/camera/depth/camera_info".into(),
            color_camera_info: "/camera/color/camera_info".into(),
            masks: "/camera/instances/image".into(),
            detections: "/camera/instances/detections".into(),
            fixed_frame: None,
            pose: None,
            pose_frame: None,
        }
    }
}

/// Options for opening a sequence.
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    /// Policy for frames without a pose.
    pub missing_pose: MissingPose,
    /// Topic names for MCAP recordings.
    pub topics: McapTopics,
    /// Intrinsics to use where the format carries none (TUM, single pairs); `None` uses the format's
    /// documented default.
    pub camera: Option<crate::geometry::PinholeCamera>,
    /// Depth units per metre of PNG depth where the format does not say (TUM: 5000, Redwood: 1000).
    pub depth_units_per_metre: Option<f64>,
}

/// Cheap per-frame facts a source knows without decoding images.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMeta {
    /// Time stamp, seconds.
    pub timestamp: f64,
    /// Whether a camera pose is known for this frame.
    pub has_pose: bool,
}

/// A reader of one sequence format. Implementations index the recording when opened and decode a frame's
/// images only in [`FrameSource::load`].
pub trait FrameSource: Send + Sync {
    /// The format read.
    fn format(&self) -> SequenceFormat;
    /// The file or folder read.
    fn path(&self) -> &Path;
    /// Number of frames in the recording (before frames without a pose are skipped).
    fn len(&self) -> usize;
    /// Whether the recording has no frame.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Facts about frame `i` (raw index) known without decoding it.
    fn meta(&self, i: usize) -> FrameMeta;
    /// The image files frame `i` (raw index) is decoded from (depth, color), for matching external
    /// detections by file name; empty for recordings that are not image files (MCAP, memory).
    fn image_files(&self, _i: usize) -> Vec<PathBuf> {
        Vec::new()
    }
    /// Decodes frame `i` (raw index). `world_from_camera` is `None` when the frame has no pose.
    fn load(&self, i: usize) -> Result<Frame, SequenceError>;
    /// Human-readable lines describing the recording's contents (topics, files, encodings).
    fn describe(&self) -> Vec<String>;
    /// What the reader found but could not use (e.g. poses or detections for frames that have no depth
    /// image), each with a count and the first few frame numbers, for the run summary.
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
}

/// The image files of a frame decoded from a depth PNG and an optional color image, for
/// [`FrameSource::image_files`].
pub(crate) fn depth_and_color(depth: &Path, color: Option<&Path>) -> Vec<PathBuf> {
    std::iter::once(depth.to_path_buf())
        .chain(color.map(Path::to_path_buf))
        .collect()
}

/// Summary of an opened sequence.
#[derive(Debug, Clone)]
pub struct SequenceInfo {
    /// The format read.
    pub format: SequenceFormat,
    /// The file or folder read.
    pub path: PathBuf,
    /// Frames in the recording.
    pub raw_frame_count: usize,
    /// Frames kept (after the [`MissingPose`] policy).
    pub frame_count: usize,
    /// Frames skipped because they had no pose.
    pub skipped_without_pose: usize,
}

/// A posed RGB-D sequence with frames loaded on demand.
pub struct Sequence {
    source: Box<dyn FrameSource>,
    kept: Vec<usize>,
    info: SequenceInfo,
}

impl std::fmt::Debug for Sequence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sequence")
            .field("info", &self.info)
            .finish()
    }
}

impl Sequence {
    /// Wraps a reader, applying the missing-pose policy.
    pub fn from_source(
        source: Box<dyn FrameSource>,
        missing_pose: MissingPose,
    ) -> Result<Self, SequenceError> {
        let mut kept = Vec::with_capacity(source.len());
        let mut skipped = 0;
        for i in 0..source.len() {
            if source.meta(i).has_pose || missing_pose == MissingPose::Keep {
                kept.push(i);
            } else if missing_pose == MissingPose::Error {
                return Err(SequenceError::BadFrame {
                    path: source.path().to_path_buf(),
                    frame: i,
                    reason: format!(
                        "no camera pose at t = {:.6} s (poses are required; without --require-poses such frames are skipped and counted)",
                        source.meta(i).timestamp
                    ),
                });
            } else {
                skipped += 1;
            }
        }
        let info = SequenceInfo {
            format: source.format(),
            path: source.path().to_path_buf(),
            raw_frame_count: source.len(),
            frame_count: kept.len(),
            skipped_without_pose: skipped,
        };
        Ok(Self { source, kept, info })
    }

    /// Summary of the sequence.
    pub fn info(&self) -> &SequenceInfo {
        &self.info
    }

    /// What the reader found but could not use ([`FrameSource::warnings`]).
    pub fn warnings(&self) -> Vec<String> {
        self.source.warnings()
    }

    /// The underlying reader.
    pub fn source(&self) -> &dyn FrameSource {
        self.source.as_ref()
    }

    /// Number of frames kept.
    pub fn len(&self) -> usize {
        self.kept.len()
    }

    /// Whether no frame was kept.
    pub fn is_empty(&self) -> bool {
        self.kept.is_empty()
    }

    /// Cheap facts about kept frame `i`.
    pub fn meta(&self, i: usize) -> Option<FrameMeta> {
        self.kept.get(i).map(|&raw| self.source.meta(raw))
    }

    /// Decodes kept frame `i` (0-based); its [`Frame::index`] is `i`.
    pub fn frame(&self, i: usize) -> Result<Frame, SequenceError> {
        let raw = *self.kept.get(i).ok_or(SequenceError::OutOfRange {
            index: i,
            len: self.kept.len(),
        })?;
        let mut frame = self.source.load(raw)?;
        frame.index = i;
        frame.check().map_err(|reason| SequenceError::BadFrame {
            path: self.info.path.clone(),
            frame: raw,
            reason,
        })?;
        Ok(frame)
    }

    /// Iterates over the kept frames in order, decoding one at a time.
    pub fn frames(&self) -> impl Iterator<Item = Result<Frame, SequenceError>> + '_ {
        (0..self.len()).map(|i| self.frame(i))
    }
}

/// Frames held in memory as a [`FrameSource`], so the pipeline can run on frames a program made itself.
#[derive(Debug, Clone)]
pub struct MemorySource {
    name: PathBuf,
    frames: Vec<Frame>,
}

impl MemorySource {
    /// A source over `frames`; `name` stands in for the path in messages.
    pub fn new(name: impl Into<PathBuf>, frames: Vec<Frame>) -> Self {
        Self {
            name: name.into(),
            frames,
        }
    }
}

impl FrameSource for MemorySource {
    fn format(&self) -> SequenceFormat {
        SequenceFormat::Memory
    }
    fn path(&self) -> &Path {
        &self.name
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn meta(&self, i: usize) -> FrameMeta {
        self.frames.get(i).map_or(
            FrameMeta {
                timestamp: 0.0,
                has_pose: false,
            },
            |f| FrameMeta {
                timestamp: f.timestamp,
                has_pose: f.world_from_camera.is_some(),
            },
        )
    }
    fn load(&self, i: usize) -> Result<Frame, SequenceError> {
        self.frames
            .get(i)
            .cloned()
            .ok_or(SequenceError::OutOfRange {
                index: i,
                len: self.frames.len(),
            })
    }
    fn describe(&self) -> Vec<String> {
        vec![format!("{} frames in memory", self.frames.len())]
    }
}
