//! TUM RGB-D datasets as published: `rgb.txt`, `depth.txt` ("timestamp filename"), `groundtruth.txt`
//! ("timestamp tx ty tz qx qy qz qw", world_from_camera of the color camera's optical frame), 16-bit depth
//! PNGs with 5000 units per metre.
//!
//! Frames are the depth images; each gets the color image with the nearest time stamp within
//! [`ASSOCIATION_TOLERANCE_S`] and the ground-truth pose interpolated to its time stamp (linear in
//! translation, slerp in rotation). Intrinsics: `camera.json` in the folder if present, else the published
//! calibration of the `freiburg1/2/3` sensor named in the folder name, else the ROS default (525, 525, 319.5,
//! 239.5); `ReadOptions::camera` overrides all of them.

use std::path::Path;

use nalgebra::Isometry3;

use super::png_sequence::{PngFrame, PngSequence};
use super::text::{parse_numbers, parse_stamped_files, read_lines, require_listed_file};
use super::{ReadOptions, SequenceError, SequenceFormat};
use crate::geometry::pose::interpolate_isometry;
use crate::geometry::{PinholeCamera, isometry_from_xyzw};

/// Depth units per metre of TUM RGB-D depth PNGs.
pub const TUM_DEPTH_SCALE: f64 = 5000.0;
/// Largest time difference for pairing depth with color, and for using a pose sample at the ends of the
/// trajectory without a bracketing sample, seconds.
pub const ASSOCIATION_TOLERANCE_S: f64 = 0.020;
/// Largest gap between two trajectory samples across which a pose is interpolated, seconds.
pub const MAX_INTERPOLATION_GAP_S: f64 = 0.5;

/// The ROS default intrinsics for 640×480 Kinect-class sensors.
pub fn ros_default_camera() -> PinholeCamera {
    PinholeCamera::new(640, 480, 525.0, 525.0, 319.5, 239.5)
}

/// Published TUM calibration for the sensor named in a folder name (`freiburg1`, `fr2`, ...), if any.
pub fn tum_sensor_camera(folder_name: &str) -> Option<PinholeCamera> {
    let n = folder_name.to_ascii_lowercase();
    let has = |k: &str| n.contains(&format!("freiburg{k}")) || n.contains(&format!("fr{k}_"));
    if has("1") {
        Some(PinholeCamera::new(640, 480, 517.3, 516.5, 318.6, 255.3))
    } else if has("2") {
        Some(PinholeCamera::new(640, 480, 520.9, 521.0, 325.1, 249.7))
    } else if has("3") {
        Some(PinholeCamera::new(640, 480, 535.4, 539.2, 320.1, 247.6))
    } else {
        None
    }
}

/// Reader of TUM RGB-D folders.
pub struct TumSource;

impl TumSource {
    /// Indexes a TUM RGB-D folder.
    pub fn open(root: &Path, options: &ReadOptions) -> Result<PngSequence, SequenceError> {
        let depth_list = parse_stamped_files(&root.join("depth.txt"))?;
        let rgb_list = parse_stamped_files(&root.join("rgb.txt"))?;
        let gt_path = root.join("groundtruth.txt");
        let trajectory = if gt_path.is_file() {
            read_trajectory(&gt_path)?
        } else {
            Vec::new()
        };
        let (camera, camera_origin) = resolve_camera(root, options)?;
        let depth_scale = options.depth_units_per_metre.unwrap_or(TUM_DEPTH_SCALE);
        let frames: Vec<PngFrame> = depth_list
            .into_iter()
            .map(|(stamp, file, line)| {
                let depth = root.join(file);
                require_listed_file(&root.join("depth.txt"), line, &depth)?;
                let color = match nearest(&rgb_list, stamp, |e| e.0) {
                    Some((_, file, line)) => {
                        let color = root.join(file);
                        require_listed_file(&root.join("rgb.txt"), *line, &color)?;
                        Some(color)
                    }
                    None => None,
                };
                Ok(PngFrame {
                    stamp,
                    depth,
                    color,
                    world_from_camera: pose_at(&trajectory, stamp),
                })
            })
            .collect::<Result<_, SequenceError>>()?;
        let paired = frames.iter().filter(|f| f.color.is_some()).count();
        let notes = vec![
            format!(
                "rgb.txt: {paired} of {} depth frames paired within {} ms",
                frames.len(),
                ASSOCIATION_TOLERANCE_S * 1e3
            ),
            format!("groundtruth.txt: {} samples", trajectory.len()),
            format!("intrinsics: {camera_origin}"),
        ];
        Ok(PngSequence {
            format: SequenceFormat::Tum,
            root: root.to_path_buf(),
            camera,
            depth_scale,
            frames,
            notes,
        })
    }
}

fn resolve_camera(
    root: &Path,
    options: &ReadOptions,
) -> Result<(PinholeCamera, String), SequenceError> {
    if let Some(c) = options.camera {
        return Ok((c, "given on the command line".into()));
    }
    let json = root.join("camera.json");
    if json.is_file() {
        let c = super::folder::CameraFile::read(&json)?;
        return Ok((c.camera(), "camera.json".into()));
    }
    let name = root
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(match tum_sensor_camera(&name) {
        Some(c) => (
            c,
            "published TUM calibration for the sensor in the folder name".into(),
        ),
        None => (
            ros_default_camera(),
            "ROS default (no calibration found; pass --intrinsics to override)".into(),
        ),
    })
}

/// The element whose time stamp is nearest to `t`, if within [`ASSOCIATION_TOLERANCE_S`].
fn nearest<T>(items: &[T], t: f64, stamp: impl Fn(&T) -> f64) -> Option<&T> {
    items
        .iter()
        .map(|e| ((stamp(e) - t).abs(), e))
        .filter(|(d, _)| *d <= ASSOCIATION_TOLERANCE_S)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, e)| e)
}

/// Reads a "timestamp tx ty tz qx qy qz qw" trajectory, sorted by time.
pub(crate) fn read_trajectory(path: &Path) -> Result<Vec<(f64, Isometry3<f64>)>, SequenceError> {
    let mut out = Vec::new();
    for line in read_lines(path)? {
        let v = parse_numbers(path, &line, 8)?;
        let pose =
            isometry_from_xyzw([v[1], v[2], v[3]], [v[4], v[5], v[6], v[7]]).ok_or_else(|| {
                SequenceError::bad_line(
                    path,
                    line.number,
                    "pose is not finite or its quaternion is not of unit norm",
                )
            })?;
        out.push((v[0], pose));
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(out)
}

/// The pose at time `t`: interpolated between the bracketing samples (if they are at most
/// [`MAX_INTERPOLATION_GAP_S`] apart), or the nearest sample within [`ASSOCIATION_TOLERANCE_S`] at the ends.
pub(crate) fn pose_at(trajectory: &[(f64, Isometry3<f64>)], t: f64) -> Option<Isometry3<f64>> {
    let after = trajectory.partition_point(|(s, _)| *s < t);
    if after < trajectory.len() && after > 0 {
        let (t0, p0) = &trajectory[after - 1];
        let (t1, p1) = &trajectory[after];
        if t1 - t0 <= MAX_INTERPOLATION_GAP_S {
            let w = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
            return Some(interpolate_isometry(p0, p1, w));
        }
    }
    nearest(trajectory, t, |e| e.0).map(|e| e.1)
}
