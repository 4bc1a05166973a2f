//! `sdfest inspect`: what a recording holds.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use super::{MissingPose, ReadOptions, Sequence, SequenceError, SequenceFormat};
use crate::geometry::PinholeCamera;

/// Summary of a recording's contents, gathered by decoding every frame.
#[derive(Debug, Clone, Serialize)]
pub struct InspectReport {
    /// Format detected.
    pub format: SequenceFormat,
    /// Path read.
    pub path: String,
    /// Format-specific lines: topics, files, encodings, assumptions.
    pub contents: Vec<String>,
    /// Frames in the recording.
    pub frames: usize,
    /// Frames with a camera pose.
    pub frames_with_pose: usize,
    /// Frames with a color image.
    pub frames_with_color: usize,
    /// Frames with instance masks.
    pub frames_with_masks: usize,
    /// Image size of the first frame, pixels (width, height).
    pub resolution: Option<(u32, u32)>,
    /// Intrinsics of the first frame.
    pub camera: Option<PinholeCamera>,
    /// Whether any later frame has other intrinsics than the first.
    pub intrinsics_vary: bool,
    /// Smallest and largest valid depth over all frames, metres.
    pub depth_range_m: Option<(f32, f32)>,
    /// Mean fraction of valid depth pixels per frame.
    pub valid_depth_fraction: f64,
    /// First and last time stamp, seconds.
    pub time_span_s: Option<(f64, f64)>,
    /// Instances seen per category (summed over frames).
    pub categories: BTreeMap<String, usize>,
}

/// Decodes every frame of the recording at `path` and summarizes it. `progress(done, total)` is called after
/// each frame.
pub fn inspect(
    path: &Path,
    options: &ReadOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<InspectReport, SequenceError> {
    // Unposed frames are part of what a recording holds (counted below), unless poses are required.
    let mut options = options.clone();
    if options.missing_pose == MissingPose::Skip {
        options.missing_pose = MissingPose::Keep;
    }
    let seq = Sequence::open(path, &options)?;
    let mut report = InspectReport {
        format: seq.info().format,
        path: path.display().to_string(),
        contents: seq.source().describe(),
        frames: seq.len(),
        frames_with_pose: 0,
        frames_with_color: 0,
        frames_with_masks: 0,
        resolution: None,
        camera: None,
        intrinsics_vary: false,
        depth_range_m: None,
        valid_depth_fraction: 0.0,
        time_span_s: None,
        categories: BTreeMap::new(),
    };
    let mut valid_sum = 0.0;
    for (i, frame) in seq.frames().enumerate() {
        let frame = frame?;
        report.frames_with_pose += usize::from(frame.world_from_camera.is_some());
        report.frames_with_color += usize::from(frame.color.is_some());
        match report.camera {
            None => {
                report.camera = Some(frame.camera);
                report.resolution = Some((frame.depth.width, frame.depth.height));
            }
            Some(c) if c != frame.camera => report.intrinsics_vary = true,
            Some(_) => {}
        }
        if let Some((lo, hi)) = frame.depth.range() {
            report.depth_range_m = Some(match report.depth_range_m {
                None => (lo, hi),
                Some((a, b)) => (a.min(lo), b.max(hi)),
            });
        }
        valid_sum += frame.depth.valid_count() as f64 / frame.camera.pixel_count().max(1) as f64;
        report.time_span_s = Some(match report.time_span_s {
            None => (frame.timestamp, frame.timestamp),
            Some((a, b)) => (a.min(frame.timestamp), b.max(frame.timestamp)),
        });
        if let Some(m) = &frame.masks {
            report.frames_with_masks += 1;
            for inst in &m.instances {
                let name = if inst.category.is_empty() {
                    "(no category)".to_string()
                } else {
                    inst.category.clone()
                };
                *report.categories.entry(name).or_default() += 1;
            }
        }
        progress(i + 1, seq.len());
    }
    report.valid_depth_fraction = if seq.is_empty() {
        0.0
    } else {
        valid_sum / seq.len() as f64
    };
    Ok(report)
}

impl std::fmt::Display for InspectReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{}: {}", self.path, self.format)?;
        for line in &self.contents {
            writeln!(f, "  {line}")?;
        }
        writeln!(
            f,
            "frames:        {} ({} with pose, {} with color, {} with masks)",
            self.frames, self.frames_with_pose, self.frames_with_color, self.frames_with_masks
        )?;
        if let (Some((w, h)), Some(c)) = (self.resolution, self.camera) {
            writeln!(f, "resolution:    {w}x{h}")?;
            writeln!(
                f,
                "intrinsics:    fx {:.3} fy {:.3} cx {:.3} cy {:.3}{}",
                c.fx,
                c.fy,
                c.cx,
                c.cy,
                if self.intrinsics_vary {
                    " (varies between frames)"
                } else {
                    ""
                }
            )?;
        }
        match self.depth_range_m {
            Some((lo, hi)) => writeln!(
                f,
                "depth:         {lo:.3} – {hi:.3} m, {:.1} % of pixels valid",
                100.0 * self.valid_depth_fraction
            )?,
            None => writeln!(f, "depth:         no valid pixel")?,
        }
        if let Some((a, b)) = self.time_span_s {
            writeln!(f, "time:          {a:.3} – {b:.3} s ({:.3} s)", b - a)?;
        }
        if self.categories.is_empty() {
            writeln!(f, "categories:    none (no instance masks)")?;
        } else {
            let list: Vec<String> = self
                .categories
                .iter()
                .map(|(k, v)| format!("{k} ×{v}"))
                .collect();
            writeln!(f, "categories:    {}", list.join(", "))?;
        }
        Ok(())
    }
}
