//! The sdfest folder layout (what `sdfest synth` writes; TUM-compatible file formats):
//!
//! ```text
//! camera.json        {"width", "height", "fx", "fy", "cx", "cy", "depth_scale"}  (depth units per metre)
//! poses.txt          one line per frame: "frame tx ty tz qx qy qz qw"  (world_from_camera, OpenCV optical)
//! depth/NNNNNN.png   16-bit, 0 = invalid
//! rgb/NNNNNN.png     8-bit RGB (optional)
//! masks/NNNNNN.png   16-bit instance labels, 0 = background (optional)
//! detections.jsonl   {"frame": N, "instances": [{"label": 1, "category": "mug", "score": 0.97}]}  (optional;
//!                    an instance may add "track_id": K, the object's id across frames)
//! groundtruth.json   objects with category, world_from_object, scale, mesh file (optional)
//! ```
//!
//! Frames are the files in `depth/`; a frame without a line in `poses.txt` has no pose. Time stamps are the
//! frame number divided by `frame_rate_hz` from `camera.json` (default 30 Hz).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::text::{parse_numbers, read_json, read_lines};
use super::{
    ColorImage, DepthImage, Frame, FrameMeta, FrameSource, Instance, InstanceMasks, LabelImage,
    SequenceError, SequenceFormat,
};
use crate::geometry::{PinholeCamera, isometry_from_xyzw, quaternion_to_xyzw};

/// Frame rate assumed when `camera.json` has none, Hz.
pub const DEFAULT_FRAME_RATE_HZ: f64 = 30.0;
/// Depth units per metre written by default (millimetres).
pub const DEFAULT_DEPTH_SCALE: f64 = 1000.0;

/// `camera.json` of the folder layout.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraFile {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel centres at integers).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Depth PNG units per metre (1000 = millimetres, 5000 = TUM).
    pub depth_scale: f64,
    /// Frame rate used to derive time stamps, Hz.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_rate_hz: Option<f64>,
}

/// Accepted depth units per metre: from metres (1) to 10 µm (100,000); anything else is a typo or a corrupt
/// file, and would put every depth pixel kilometres or micrometres away.
pub const DEPTH_SCALE_RANGE: std::ops::RangeInclusive<f64> = 1.0..=100_000.0;

/// Checks depth units per metre against [`DEPTH_SCALE_RANGE`]; the message names `what` (a field or flag).
pub fn check_depth_scale(what: &str, scale: f64) -> Result<(), String> {
    if scale.is_finite() && DEPTH_SCALE_RANGE.contains(&scale) {
        Ok(())
    } else {
        Err(format!(
            "{what} = {scale} depth units per metre is outside {}..={} (1000 = millimetres, 5000 = TUM)",
            DEPTH_SCALE_RANGE.start(),
            DEPTH_SCALE_RANGE.end()
        ))
    }
}

impl CameraFile {
    /// The pinhole camera described.
    pub fn camera(&self) -> PinholeCamera {
        PinholeCamera::new(self.width, self.height, self.fx, self.fy, self.cx, self.cy)
    }

    /// Reads and validates a `camera.json`: intrinsics ([`PinholeCamera::validate`]), `depth_scale`
    /// ([`DEPTH_SCALE_RANGE`]) and `frame_rate_hz` (positive); errors name the file and the field.
    pub fn read(path: &Path) -> Result<Self, SequenceError> {
        let file: CameraFile = read_json(path)?;
        file.camera()
            .validate()
            .and_then(|()| check_depth_scale("depth_scale", file.depth_scale))
            .map_err(|reason| SequenceError::bad_file(path, reason))?;
        if let Some(hz) = file.frame_rate_hz
            && !(hz > 0.0 && hz.is_finite() && hz <= MAX_FRAME_RATE_HZ)
        {
            return Err(SequenceError::bad_file(
                path,
                format!("frame_rate_hz = {hz} must be in (0, {MAX_FRAME_RATE_HZ}]"),
            ));
        }
        Ok(file)
    }
}

/// Highest accepted `frame_rate_hz` (high-speed depth cameras stay well below).
pub const MAX_FRAME_RATE_HZ: f64 = 10_000.0;

/// One line of `detections.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionLine {
    /// Frame number (the NNNNNN of the file names).
    pub frame: u64,
    /// Instances in that frame's mask.
    pub instances: Vec<Instance>,
}

struct FolderFrame {
    number: u64,
    depth: PathBuf,
    color: Option<PathBuf>,
    mask: Option<PathBuf>,
    world_from_camera: Option<Isometry3<f64>>,
}

/// Reader of the sdfest folder layout.
pub struct FolderSource {
    root: PathBuf,
    camera: CameraFile,
    frame_rate_hz: f64,
    frames: Vec<FolderFrame>,
    detections: BTreeMap<u64, Vec<Instance>>,
    warnings: Vec<String>,
}

impl FolderSource {
    /// Indexes the folder: reads `camera.json`, `poses.txt`, `detections.jsonl` and lists `depth/`.
    pub fn open(root: &Path) -> Result<Self, SequenceError> {
        let camera_path = root.join("camera.json");
        let camera = CameraFile::read(&camera_path)?;
        let frame_rate_hz = camera.frame_rate_hz.unwrap_or(DEFAULT_FRAME_RATE_HZ);
        let poses = read_poses(&root.join("poses.txt"))?;
        let detections = read_detections(&root.join("detections.jsonl"))?;
        let depth_dir = root.join("depth");
        let mut numbers = list_numbered_pngs(&depth_dir)?;
        numbers.sort_unstable();
        if numbers.is_empty() {
            return Err(SequenceError::Missing {
                path: depth_dir,
                what: "no depth/NNNNNN.png files".into(),
            });
        }
        let has_depth: std::collections::BTreeSet<u64> = numbers.iter().copied().collect();
        let orphan = |listed: Vec<u64>, file: &str| {
            (!listed.is_empty()).then(|| {
                format!(
                    "{file} lists {} frame(s) without a depth/NNNNNN.png (frames {}): ignored",
                    listed.len(),
                    super::first_frames(&listed)
                )
            })
        };
        let warnings = [
            orphan(
                poses
                    .keys()
                    .filter(|n| !has_depth.contains(n))
                    .copied()
                    .collect(),
                "poses.txt",
            ),
            orphan(
                detections
                    .keys()
                    .filter(|n| !has_depth.contains(n))
                    .copied()
                    .collect(),
                "detections.jsonl",
            ),
        ]
        .into_iter()
        .flatten()
        .collect();
        // Detections describe mask labels: a frame listed without its mask would silently fall back to the
        // embedded detector, so that is an error.
        if let Some(&number) = detections.keys().find(|n| {
            has_depth.contains(n) && !root.join("masks").join(frame_file_name(**n)).is_file()
        }) {
            return Err(SequenceError::Missing {
                path: root.join("masks").join(frame_file_name(number)),
                what: format!(
                    "detections.jsonl lists frame {number}, but its mask image is missing"
                ),
            });
        }
        let frames = numbers
            .into_iter()
            .map(|number| {
                let name = frame_file_name(number);
                let color = Some(root.join("rgb").join(&name)).filter(|p| p.is_file());
                let mask = Some(root.join("masks").join(&name)).filter(|p| p.is_file());
                FolderFrame {
                    number,
                    depth: depth_dir.join(&name),
                    color,
                    mask,
                    world_from_camera: poses.get(&number).copied(),
                }
            })
            .collect();
        Ok(Self {
            root: root.to_path_buf(),
            camera,
            frame_rate_hz,
            frames,
            detections,
            warnings,
        })
    }

    /// The parsed `camera.json`.
    pub fn camera_file(&self) -> &CameraFile {
        &self.camera
    }
}

impl FrameSource for FolderSource {
    fn format(&self) -> SequenceFormat {
        SequenceFormat::Folder
    }
    fn path(&self) -> &Path {
        &self.root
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
                timestamp: f.number as f64 / self.frame_rate_hz,
                has_pose: f.world_from_camera.is_some(),
            },
        )
    }
    fn image_files(&self, i: usize) -> Vec<PathBuf> {
        self.frames
            .get(i)
            .map(|f| super::sequence::depth_and_color(&f.depth, f.color.as_deref()))
            .unwrap_or_default()
    }
    fn load(&self, i: usize) -> Result<Frame, SequenceError> {
        let f = self.frames.get(i).ok_or(SequenceError::OutOfRange {
            index: i,
            len: self.frames.len(),
        })?;
        let depth = DepthImage::read_png(&f.depth, self.camera.depth_scale)?;
        let color = f.color.as_deref().map(ColorImage::read).transpose()?;
        let masks = match &f.mask {
            Some(p) => {
                let labels = LabelImage::read_png(p)?;
                let instances = self.detections.get(&f.number).cloned().unwrap_or_else(|| {
                    // Labels without a detections.jsonl entry have no known category.
                    labels
                        .labels()
                        .into_iter()
                        .map(|label| Instance {
                            label,
                            category: String::new(),
                            score: 1.0,
                            track_id: None,
                        })
                        .collect()
                });
                Some(InstanceMasks { labels, instances })
            }
            None => None,
        };
        Ok(Frame {
            index: i,
            timestamp: f.number as f64 / self.frame_rate_hz,
            depth,
            color,
            camera: self.camera.camera(),
            world_from_camera: f.world_from_camera,
            masks,
        })
    }
    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }
    fn describe(&self) -> Vec<String> {
        let n = self.frames.len();
        let count = |pred: fn(&FolderFrame) -> bool| self.frames.iter().filter(|f| pred(f)).count();
        vec![
            format!(
                "camera.json: {}x{}, depth scale {} units/m",
                self.camera.width, self.camera.height, self.camera.depth_scale
            ),
            format!("depth/: {n} 16-bit PNG files"),
            format!("rgb/: {} files", count(|f| f.color.is_some())),
            format!("masks/: {} files", count(|f| f.mask.is_some())),
            format!(
                "poses.txt: {} of {n} frames posed",
                count(|f| f.world_from_camera.is_some())
            ),
            format!("detections.jsonl: {} frames", self.detections.len()),
            format!(
                "groundtruth.json: {}",
                if self.root.join("groundtruth.json").is_file() {
                    "present"
                } else {
                    "absent"
                }
            ),
        ]
    }
}

/// File name of frame `number`: `NNNNNN.png`.
pub fn frame_file_name(number: u64) -> String {
    format!("{number:06}.png")
}

fn list_numbered_pngs(dir: &Path) -> Result<Vec<u64>, SequenceError> {
    let entries = std::fs::read_dir(dir).map_err(|e| SequenceError::io("list", dir, e))?;
    let mut numbers = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| SequenceError::io("list", dir, e))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if let Some(stem) = name.strip_suffix(".png")
            && let Ok(n) = stem.parse::<u64>()
        {
            numbers.push(n);
        }
    }
    Ok(numbers)
}

fn read_poses(path: &Path) -> Result<BTreeMap<u64, Isometry3<f64>>, SequenceError> {
    let mut poses = BTreeMap::new();
    for line in read_lines(path)? {
        let v = parse_numbers(path, &line, 8)?;
        if v[0] < 0.0 || v[0].fract() != 0.0 {
            return Err(SequenceError::bad_line(
                path,
                line.number,
                format!("frame number {} is not a whole number", v[0]),
            ));
        }
        let pose =
            isometry_from_xyzw([v[1], v[2], v[3]], [v[4], v[5], v[6], v[7]]).ok_or_else(|| {
                SequenceError::bad_line(
                    path,
                    line.number,
                    "pose is not finite or its quaternion is not of unit norm",
                )
            })?;
        if poses.insert(v[0] as u64, pose).is_some() {
            return Err(SequenceError::bad_line(
                path,
                line.number,
                format!("frame {} listed twice", v[0]),
            ));
        }
    }
    Ok(poses)
}

fn read_detections(path: &Path) -> Result<BTreeMap<u64, Vec<Instance>>, SequenceError> {
    let mut out = BTreeMap::new();
    if !path.is_file() {
        return Ok(out);
    }
    for line in read_lines(path)? {
        let d: DetectionLine = serde_json::from_str(&line.text).map_err(|e| {
            SequenceError::bad_line(path, line.number, format!("invalid detection line: {e}"))
        })?;
        let bad = |reason: String| SequenceError::bad_line(path, line.number, reason);
        let mut seen = std::collections::BTreeSet::new();
        let mut seen_ids = std::collections::BTreeSet::new();
        for i in &d.instances {
            if let Some(id) = i.track_id
                && !seen_ids.insert(id)
            {
                return Err(bad(format!(
                    "frame {}: track_id {id} given to two instances (one object is one instance per frame)",
                    d.frame
                )));
            }
            if i.label == 0 {
                return Err(bad(format!("label 0 is background ({})", i.category)));
            }
            if !seen.insert(i.label) {
                return Err(bad(format!(
                    "frame {}: label {} listed twice (each mask label is one instance)",
                    d.frame, i.label
                )));
            }
            if i.category.trim().is_empty() {
                return Err(bad(format!(
                    "frame {}: label {} has an empty category",
                    d.frame, i.label
                )));
            }
            if !(i.score.is_finite() && (0.0..=1.0).contains(&i.score)) {
                return Err(bad(format!(
                    "frame {}: label {} has score {} outside [0, 1]",
                    d.frame, i.label, i.score
                )));
            }
        }
        if out.insert(d.frame, d.instances).is_some() {
            return Err(bad(format!("frame {} listed twice", d.frame)));
        }
    }
    Ok(out)
}

/// Writes a sequence in the folder layout. Everything goes to a temporary sibling folder that is renamed to
/// the destination in [`FolderWriter::finish`], so an interrupted write leaves no partial sequence.
pub struct FolderWriter {
    destination: PathBuf,
    staging: PathBuf,
    camera: CameraFile,
    poses: String,
    detections: String,
    next_number: u64,
}

impl FolderWriter {
    /// Starts a sequence with the given intrinsics and depth units per metre. Fails if `destination` exists.
    pub fn create(
        destination: &Path,
        camera: &PinholeCamera,
        depth_scale: f64,
    ) -> Result<Self, SequenceError> {
        if destination.exists() {
            return Err(SequenceError::bad_file(
                destination,
                "destination already exists; remove it first",
            ));
        }
        let name = destination
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "sequence".into());
        let staging = destination.with_file_name(format!(".{name}.partial.{}", std::process::id()));
        if staging.exists() {
            std::fs::remove_dir_all(&staging)
                .map_err(|e| SequenceError::io("remove", &staging, e))?;
        }
        for sub in ["depth", "rgb", "masks"] {
            let d = staging.join(sub);
            std::fs::create_dir_all(&d).map_err(|e| SequenceError::io("create", &d, e))?;
        }
        let camera = CameraFile {
            width: camera.width,
            height: camera.height,
            fx: camera.fx,
            fy: camera.fy,
            cx: camera.cx,
            cy: camera.cy,
            depth_scale,
            frame_rate_hz: None,
        };
        Ok(Self {
            destination: destination.to_path_buf(),
            staging,
            camera,
            poses: String::new(),
            detections: String::new(),
            next_number: 0,
        })
    }

    /// The staging folder, where extra files (e.g. `groundtruth.json`) can be written before `finish`.
    pub fn staging_dir(&self) -> &Path {
        &self.staging
    }

    /// Appends a frame (numbered consecutively from 0). Its images must match the camera's size.
    pub fn write_frame(&mut self, frame: &Frame) -> Result<(), SequenceError> {
        let number = self.next_number;
        let name = frame_file_name(number);
        if (frame.depth.width, frame.depth.height) != (self.camera.width, self.camera.height) {
            return Err(SequenceError::BadFrame {
                path: self.destination.clone(),
                frame: number as usize,
                reason: format!(
                    "depth is {}x{}, camera is {}x{}",
                    frame.depth.width, frame.depth.height, self.camera.width, self.camera.height
                ),
            });
        }
        frame.check().map_err(|reason| SequenceError::BadFrame {
            path: self.destination.clone(),
            frame: number as usize,
            reason,
        })?;
        frame.depth.write_png(
            &self.staging.join("depth").join(&name),
            self.camera.depth_scale,
        )?;
        if let Some(c) = &frame.color {
            c.write_png(&self.staging.join("rgb").join(&name))?;
        }
        if let Some(m) = &frame.masks {
            m.labels
                .write_png(&self.staging.join("masks").join(&name))?;
            let line = DetectionLine {
                frame: number,
                instances: m.instances.clone(),
            };
            let json = serde_json::to_string(&line)
                .map_err(|e| SequenceError::bad_file(&self.destination, e.to_string()))?;
            self.detections.push_str(&json);
            self.detections.push('\n');
        }
        if let Some(p) = &frame.world_from_camera {
            let t = p.translation.vector;
            let q = quaternion_to_xyzw(&p.rotation);
            self.poses.push_str(&format!(
                "{number} {:.9} {:.9} {:.9} {:.12} {:.12} {:.12} {:.12}\n",
                t.x, t.y, t.z, q[0], q[1], q[2], q[3]
            ));
        }
        self.next_number += 1;
        Ok(())
    }

    /// Writes `camera.json`, `poses.txt` and `detections.jsonl` and moves the folder into place.
    pub fn finish(self) -> Result<PathBuf, SequenceError> {
        let write = |name: &str, content: &str| {
            let p = self.staging.join(name);
            std::fs::write(&p, content).map_err(|e| SequenceError::io("write", &p, e))
        };
        let camera = serde_json::to_string_pretty(&self.camera)
            .map_err(|e| SequenceError::bad_file(&self.destination, e.to_string()))?;
        write("camera.json", &camera)?;
        write(
            "poses.txt",
            &format!(
                "# frame tx ty tz qx qy qz qw (world_from_camera, OpenCV optical, metres)\n{}",
                self.poses
            ),
        )?;
        if !self.detections.is_empty() {
            write("detections.jsonl", &self.detections)?;
        }
        for sub in ["rgb", "masks"] {
            // Optional streams that got no file are removed again.
            let _ = std::fs::remove_dir(self.staging.join(sub));
        }
        std::fs::rename(&self.staging, &self.destination)
            .map_err(|e| SequenceError::io("rename into", &self.destination, e))?;
        Ok(self.destination.clone())
    }
}

impl Drop for FolderWriter {
    fn drop(&mut self) {
        // After a successful finish the staging folder no longer exists; otherwise clean up the partial write.
        if self.staging.exists() {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}
