//! Free space of a map against its recording: how deep the fitted surfaces lie in space the camera saw
//! through. A fitted surface is in observed free space at a pixel when the recording's depth there lies
//! behind it; a pixel without depth says nothing, and an observed surface in front of the fitted one (an
//! occluder) is not free space. Independent of the fit: the exported meshes are ray cast exactly into
//! frames spread over the whole recording, not only the views the fit used.
//!
//! "How deep" is the distance from the fitted surface point to the nearest space the camera did not see
//! through: along its ray (the observed depth minus the fitted one) and sideways (the image distance, in
//! metres at the point's depth, to the nearest pixel whose observation stops in front of the point or is
//! missing). Sideways matters at silhouettes: a fit one pixel too wide renders edge pixels whose observed
//! depth is the far background, yet lies only a millimetre inside free space.

use serde::{Deserialize, Serialize};

use super::mesh_source::MeshSource;
use crate::export::SceneFile;
use crate::io::{Sequence, SequenceError};
use crate::synth::raycast::{RayScene, z_depth};

/// The bar: a fitted surface may lie at most this deep inside observed free space, metres.
pub const FREE_SPACE_TOLERANCE_M: f64 = 0.01;
/// The violation of an object is this percentile of its per-pixel depths inside free space, so that a
/// handful of mixed edge pixels does not decide it (a 2 % patch of the object's image does).
pub const FREE_SPACE_PERCENTILE: f64 = 0.98;
/// Frames of the recording evaluated, evenly spread over it.
pub const MAX_FREE_SPACE_FRAMES: usize = 12;
/// Depths inside free space are measured up to this (the sideways search stops there), metres.
pub const FREE_SPACE_SEARCH_M: f64 = 0.05;
/// ... and at most this many pixels sideways.
const MAX_SEARCH_PIXELS: i64 = 64;

/// One object's free-space figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FreeSpaceRecord {
    /// Track id of the object in the scene file.
    pub track_id: usize,
    /// Category.
    pub category: String,
    /// Frames in which the object's mesh covered at least one pixel.
    pub frames: usize,
    /// Rendered pixels of the object, over those frames.
    pub pixels: usize,
    /// [`FREE_SPACE_PERCENTILE`] over the rendered pixels of the depth inside free space (module docs;
    /// observed depth `D`, the mesh's depth `D̂`: 0 unless `D > D̂`; at most [`FREE_SPACE_SEARCH_M`]),
    /// metres.
    pub violation_m: f64,
    /// Fraction of the rendered pixels lying more than [`FREE_SPACE_TOLERANCE_M`] inside free space.
    pub fraction_beyond_tolerance: f64,
}

impl FreeSpaceRecord {
    /// Whether the object meets the bar of [`FREE_SPACE_TOLERANCE_M`].
    pub fn within_tolerance(&self) -> bool {
        self.violation_m <= FREE_SPACE_TOLERANCE_M
    }
}

/// The free-space figures of every object of `scene` whose mesh `meshes` can give, against the frames of
/// `sequence` (the recording that was mapped, posed frames in the same order). Objects whose mesh cannot
/// be read are named in the returned warnings. All objects are cast together, so that one fitted object
/// in front of another hides it as it would in the recording.
pub fn free_space_violations(
    scene: &SceneFile,
    meshes: &(impl MeshSource + ?Sized),
    sequence: &Sequence,
) -> Result<(Vec<FreeSpaceRecord>, Vec<String>), SequenceError> {
    let mut warnings = Vec::new();
    let mut ray_scene = RayScene::new();
    // Labels 1.. in scene order (0 is "no object").
    let mut objects: Vec<(u16, usize, String)> = Vec::new();
    for (k, o) in scene.objects.iter().enumerate() {
        let label = u16::try_from(k + 1).unwrap_or(u16::MAX);
        let (Some(name), Some(pose)) = (&o.mesh, o.world_from_object.to_isometry()) else {
            warnings.push(format!("track {}: no mesh or pose", o.track_id));
            continue;
        };
        let mesh = match meshes.mesh(name) {
            Ok(m) => m.into_owned(),
            Err(e) => {
                warnings.push(format!("track {}: {e}", o.track_id));
                continue;
            }
        };
        let mut posed = mesh;
        posed.transform_in_place(&crate::geometry::Similarity::new(pose, 1.0));
        if let Err(e) = ray_scene.add(&posed, label, [0.5, 0.5, 0.5]) {
            warnings.push(format!("track {}: {}", o.track_id, e.reason));
            continue;
        }
        objects.push((label, o.track_id, o.category.clone()));
    }
    let n = sequence.len();
    let stride = n.div_ceil(MAX_FREE_SPACE_FRAMES).max(1);
    // Per object: frames seen and the per-pixel depths inside free space.
    let mut excess: Vec<(usize, Vec<f64>)> = vec![(0, Vec::new()); objects.len()];
    for i in (0..n).step_by(stride) {
        let frame = sequence.frame(i)?;
        let Some(world_from_camera) = frame.world_from_camera else {
            continue;
        };
        let hits = ray_scene.render(&frame.camera, &world_from_camera);
        let w = frame.camera.width as usize;
        let mut seen = vec![false; objects.len()];
        for (pixel, hit) in hits.iter().enumerate() {
            let Some(hit) = hit else { continue };
            let Some(k) = objects.iter().position(|o| o.0 == hit.label) else {
                continue;
            };
            let (u, v) = (pixel % w, pixel / w);
            let rendered = z_depth(&frame.camera, u as f64, v as f64, hit.distance);
            excess[k].1.push(depth_inside(&frame, u, v, rendered));
            seen[k] = true;
        }
        for (k, s) in seen.iter().enumerate() {
            if *s {
                excess[k].0 += 1;
            }
        }
    }
    let records = objects
        .into_iter()
        .zip(excess)
        .map(|((_, track_id, category), (frames, mut depths))| {
            let pixels = depths.len();
            let beyond = depths
                .iter()
                .filter(|d| **d > FREE_SPACE_TOLERANCE_M)
                .count();
            let violation_m = if depths.is_empty() {
                0.0
            } else {
                let k = ((pixels - 1) as f64 * FREE_SPACE_PERCENTILE).round() as usize;
                *depths.select_nth_unstable_by(k, f64::total_cmp).1
            };
            FreeSpaceRecord {
                track_id,
                category,
                frames,
                pixels,
                violation_m,
                fraction_beyond_tolerance: beyond as f64 / pixels.max(1) as f64,
            }
        })
        .collect();
    Ok((records, warnings))
}

/// How deep the fitted point at pixel (u, v), `rendered` metres deep, lies inside the frame's free space:
/// the lesser of its distance to the observed surface behind it and its sideways distance to the nearest
/// pixel not seen through at that depth (module docs), capped at [`FREE_SPACE_SEARCH_M`]; 0 when the
/// pixel itself was not seen through.
fn depth_inside(frame: &crate::io::Frame, u: usize, v: usize, rendered: f64) -> f64 {
    let (w, h) = (frame.depth.width as i64, frame.depth.height as i64);
    let observed = |x: i64, y: i64| -> f64 {
        if x < 0 || y < 0 || x >= w || y >= h {
            return 0.0;
        }
        frame.depth.data[(y * w + x) as usize] as f64
    };
    let seen_through = |d: f64| d.is_finite() && d > rendered;
    let (u, v) = (u as i64, v as i64);
    let d = observed(u, v);
    if !seen_through(d) {
        return 0.0;
    }
    let along = (d - rendered).min(FREE_SPACE_SEARCH_M);
    // Metres per pixel sideways at the point's depth.
    let metres_per_pixel = rendered / frame.camera.fx.max(f64::MIN_POSITIVE);
    let reach = ((along / metres_per_pixel).ceil() as i64).clamp(1, MAX_SEARCH_PIXELS);
    for r in 1..=reach {
        // The ring of Chebyshev radius r.
        let ring = (-r..=r).flat_map(|t| [(t, -r), (t, r), (-r, t), (r, t)]);
        for (dx, dy) in ring {
            if !seen_through(observed(u + dx, v + dy)) {
                return along.min(r as f64 * metres_per_pixel);
            }
        }
    }
    along.min(reach as f64 * metres_per_pixel)
}

/// A Markdown table of the records, with the count meeting the bar.
pub fn free_space_markdown(records: &[FreeSpaceRecord]) -> String {
    let mut s = format!(
        "Free space (fitted surface inside space the recording saw through; {:.0}th percentile over the \
         object's pixels in up to {MAX_FREE_SPACE_FRAMES} frames):\n\n| track | category | frames | pixels | \
         depth inside free space (mm) | pixels beyond {:.0} mm |\n|---|---|---|---|---|---|\n",
        FREE_SPACE_PERCENTILE * 100.0,
        FREE_SPACE_TOLERANCE_M * 1e3
    );
    for r in records {
        s += &format!(
            "| {} | {} | {} | {} | {:.1} | {:.1} % |\n",
            r.track_id,
            r.category,
            r.frames,
            r.pixels,
            r.violation_m * 1e3,
            r.fraction_beyond_tolerance * 100.0
        );
    }
    let ok = records.iter().filter(|r| r.within_tolerance()).count();
    s += &format!(
        "\nwithin {:.0} mm of free space: {ok} / {} objects\n",
        FREE_SPACE_TOLERANCE_M * 1e3,
        records.len()
    );
    s
}
