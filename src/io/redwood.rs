//! Redwood / Open3D sequences: an `rgbd.match` pairing file ("depth/NNNNN.png color/NNNNN.jpg" per line), a
//! `.log` trajectory (per frame a line "id id n" and the 4×4 world_from_camera matrix, OpenCV optical frame)
//! and intrinsics in `camera*.json` (Open3D `PinholeCameraIntrinsic`, column-major `intrinsic_matrix`).
//! Depth PNGs have 1000 units per metre unless `ReadOptions::depth_units_per_metre` says otherwise.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix4};
use serde::Deserialize;

use super::png_sequence::{PngFrame, PngSequence};
use super::text::{parse_numbers, read_json, read_lines, require_listed_file};
use super::{ReadOptions, SequenceError, SequenceFormat};
use crate::geometry::PinholeCamera;

/// Depth units per metre of Redwood depth PNGs (millimetres).
pub const REDWOOD_DEPTH_SCALE: f64 = 1000.0;
/// Name of the trajectory preferred when a folder holds several `.log` files.
const PREFERRED_TRAJECTORY: &str = "trajectory.log";

#[derive(Deserialize)]
struct Open3dIntrinsics {
    width: u32,
    height: u32,
    intrinsic_matrix: [f64; 9],
}

/// Reader of Redwood `.log` sequences.
pub struct RedwoodSource;

impl RedwoodSource {
    /// Indexes a Redwood folder.
    pub fn open(root: &Path, options: &ReadOptions) -> Result<PngSequence, SequenceError> {
        let match_path = root.join("rgbd.match");
        let mut pairs = Vec::new();
        for line in read_lines(&match_path)? {
            let fields: Vec<&str> = line.text.split_whitespace().collect();
            let listed = |file: &str| {
                let path = root.join(file);
                require_listed_file(&match_path, line.number, &path).map(|()| path)
            };
            match fields.as_slice() {
                [depth] => pairs.push((listed(depth)?, None)),
                [depth, color] => pairs.push((listed(depth)?, Some(listed(color)?))),
                _ => {
                    return Err(SequenceError::bad_line(
                        &match_path,
                        line.number,
                        format!("expected 'depth_file color_file', found '{}'", line.text),
                    ));
                }
            }
        }
        let trajectory = find_trajectory(root)?;
        let poses = match &trajectory {
            Some(p) => read_log(p)?,
            None => Vec::new(),
        };
        let camera = match options.camera {
            Some(c) => c,
            None => read_camera(root)?,
        };
        let frames: Vec<PngFrame> = pairs
            .into_iter()
            .enumerate()
            .map(|(i, (depth, color))| PngFrame {
                stamp: i as f64,
                depth,
                color,
                world_from_camera: poses.iter().find(|(id, _)| *id == i).map(|(_, p)| *p),
            })
            .collect();
        let notes = vec![format!(
            "rgbd.match pairs; trajectory {}",
            trajectory
                .as_ref()
                .map_or("none".into(), |p| p.display().to_string())
        )];
        Ok(PngSequence {
            format: SequenceFormat::Redwood,
            root: root.to_path_buf(),
            camera,
            depth_scale: options.depth_units_per_metre.unwrap_or(REDWOOD_DEPTH_SCALE),
            frames,
            notes,
        })
    }
}

fn find_trajectory(root: &Path) -> Result<Option<PathBuf>, SequenceError> {
    let preferred = root.join(PREFERRED_TRAJECTORY);
    if preferred.is_file() {
        return Ok(Some(preferred));
    }
    let mut logs: Vec<PathBuf> = std::fs::read_dir(root)
        .map_err(|e| SequenceError::io("list", root, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "log"))
        .collect();
    logs.sort();
    Ok(logs.into_iter().next())
}

fn read_camera(root: &Path) -> Result<PinholeCamera, SequenceError> {
    let mut candidates: Vec<PathBuf> = std::fs::read_dir(root)
        .map_err(|e| SequenceError::io("list", root, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| x == "json")
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("camera"))
        })
        .collect();
    candidates.sort();
    let Some(path) = candidates.into_iter().next() else {
        return Err(SequenceError::Missing {
            path: root.to_path_buf(),
            what: "no camera*.json intrinsics file (pass --intrinsics fx,fy,cx,cy,width,height)"
                .into(),
        });
    };
    let k: Open3dIntrinsics = read_json(&path)?;
    // Column-major: [fx, 0, 0, 0, fy, 0, cx, cy, 1].
    let m = k.intrinsic_matrix;
    let camera = PinholeCamera::new(k.width, k.height, m[0], m[4], m[6], m[7]);
    camera
        .validate()
        .map_err(|reason| SequenceError::bad_file(&path, format!("intrinsic_matrix: {reason}")))?;
    Ok(camera)
}

/// Reads an Open3D `.log` trajectory: `(frame id, world_from_camera)` pairs.
pub fn read_log(path: &Path) -> Result<Vec<(usize, Isometry3<f64>)>, SequenceError> {
    let lines = read_lines(path)?;
    if lines.len() % 5 != 0 {
        let last = lines.last().map_or(0, |l| l.number);
        return Err(SequenceError::bad_line(
            path,
            last,
            format!(
                "{} lines is not a whole number of 5-line blocks",
                lines.len()
            ),
        ));
    }
    let mut out = Vec::with_capacity(lines.len() / 5);
    for block in lines.chunks(5) {
        let header: Vec<&str> = block[0].text.split_whitespace().collect();
        let id = match header.as_slice() {
            [a, _, _] => a.parse::<usize>().map_err(|_| {
                SequenceError::bad_line(
                    path,
                    block[0].number,
                    format!("frame id '{a}' is not a whole number"),
                )
            })?,
            _ => {
                return Err(SequenceError::bad_line(
                    path,
                    block[0].number,
                    format!("expected 'id id count', found '{}'", block[0].text),
                ));
            }
        };
        let mut m = Matrix4::zeros();
        for (r, line) in block[1..].iter().enumerate() {
            let row = parse_numbers(path, line, 4)?;
            for c in 0..4 {
                m[(r, c)] = row[c];
            }
        }
        let bottom = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
        if bottom.iter().zip([0.0, 0.0, 0.0, 1.0]).any(|(v, want)| {
            (v - want).abs().is_nan()
                || (v - want).abs() > crate::geometry::pose::ROTATION_TOLERANCE
        }) {
            return Err(SequenceError::bad_line(
                path,
                block[4].number,
                format!(
                    "frame {id}: bottom row {bottom:?} of a rigid transform must be [0, 0, 0, 1]"
                ),
            ));
        }
        if out.iter().any(|(seen, _)| *seen == id) {
            return Err(SequenceError::bad_line(
                path,
                block[0].number,
                format!("frame {id} listed twice"),
            ));
        }
        out.push((
            id,
            crate::geometry::pose::isometry_from_matrix(&m)
                .map_err(|reason| SequenceError::bad_line(path, block[1].number, reason))?,
        ));
    }
    Ok(out)
}
