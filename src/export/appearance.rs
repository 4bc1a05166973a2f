//! What a person looks at: per-vertex colors of a fitted mesh taken from the observed color images, and
//! overlay pictures of the rendered fit over an observed frame.

use nalgebra::Isometry3;

use crate::geometry::{PinholeCamera, Similarity};
use crate::io::{ColorImage, DepthImage};
use crate::mesh::TriangleMesh;

/// A vertex takes a pixel's color only if the observed depth there is within this of the vertex depth
/// (the vertex is visible, not occluded), metres.
pub const COLOR_DEPTH_TOLERANCE_M: f64 = 0.015;
/// Relative depth error below which a rendered pixel counts as an inlier (method §5.2: 0.03).
pub const OVERLAY_INLIER_RELATIVE: f64 = 0.03;
/// Weight of the fit tint in the overlay.
pub const OVERLAY_ALPHA: f64 = 0.55;

/// One observed view used for colors and overlays.
#[derive(Debug, Clone)]
pub struct ObservedImage<'a> {
    /// Intrinsics.
    pub camera: PinholeCamera,
    /// Pose of the camera in the world.
    pub world_from_camera: Isometry3<f64>,
    /// Observed depth (whole frame), metres.
    pub depth: &'a DepthImage,
    /// Observed color, if recorded.
    pub color: Option<&'a ColorImage>,
    /// Row-major pixel indices of the object's mask in this view.
    pub mask: &'a [u32],
}

fn srgb_to_linear(c: u8) -> f32 {
    let c = c as f32 / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear RGB per vertex of `mesh` (object frame, metres, placed by `world_from_object`): the mean of the
/// observed colors where the vertex is visible; gray where no view sees it. `None` without color images.
pub fn vertex_colors(
    mesh: &TriangleMesh,
    world_from_object: &Isometry3<f64>,
    views: &[ObservedImage],
) -> Option<Vec<[f32; 3]>> {
    if !views.iter().any(|v| v.color.is_some()) {
        return None;
    }
    let masks: Vec<std::collections::HashSet<u32>> = views
        .iter()
        .map(|v| v.mask.iter().copied().collect())
        .collect();
    Some(
        mesh.vertices
            .iter()
            .map(|p| {
                let w = world_from_object * p;
                let (mut sum, mut n) = ([0.0f32; 3], 0u32);
                for (v, mask) in views.iter().zip(&masks) {
                    let Some(color) = v.color else { continue };
                    let pc = v.world_from_camera.inverse_transform_point(&w);
                    let Some(uv) = v.camera.project(&pc) else {
                        continue;
                    };
                    let (u, r) = (uv.x.round(), uv.y.round());
                    if u < 0.0
                        || r < 0.0
                        || u >= v.camera.width as f64
                        || r >= v.camera.height as f64
                    {
                        continue;
                    }
                    let (u, r) = (u as u32, r as u32);
                    let d = v.depth.get(u, r) as f64;
                    if !mask.contains(&(r * v.camera.width + u))
                        || (d - pc.z).abs() > COLOR_DEPTH_TOLERANCE_M
                    {
                        continue;
                    }
                    let rgb = color.get(u, r);
                    for a in 0..3 {
                        sum[a] += srgb_to_linear(rgb[a]);
                    }
                    n += 1;
                }
                if n == 0 {
                    [0.5; 3]
                } else {
                    sum.map(|s| s / n as f32)
                }
            })
            .collect(),
    )
}

/// An overlay picture (RGB, the frame's size) of one object: see [`scene_overlay`].
pub fn overlay(
    view: &ObservedImage,
    sdf: &crate::shape::SdfGrid,
    world_from_object: &Similarity,
    threshold: f64,
) -> Result<ColorImage, crate::render::RenderError> {
    scene_overlay(view, &[(sdf, *world_from_object, view.mask)], threshold)
}

/// An overlay picture (RGB, the frame's size): the observed color (or the depth as gray) with the rendered
/// fits (nearest surface per pixel) tinted green where they agree with the observed depth (relative error
/// < 3 %) and red where not, each rendered silhouette outlined in yellow and each object's mask in white.
pub fn scene_overlay(
    view: &ObservedImage,
    objects: &[(&crate::shape::SdfGrid, Similarity, &[u32])],
    threshold: f64,
) -> Result<ColorImage, crate::render::RenderError> {
    let (w, h) = (view.camera.width, view.camera.height);
    let camera_from_world = view.world_from_camera.inverse();
    let mut rendered = DepthImage::zeros(w, h);
    let mut silhouettes: Vec<Vec<bool>> = Vec::new();
    for (sdf, world_from_object, _) in objects {
        let camera_from_object = world_from_object.premultiply(&camera_from_world);
        let r = crate::render::render_depth(sdf, &view.camera, &camera_from_object, threshold)?;
        silhouettes.push(r.depth.data.iter().map(|d| *d > 0.0).collect());
        for (out, d) in rendered.data.iter_mut().zip(&r.depth.data) {
            if *d > 0.0 && (*out == 0.0 || d < out) {
                *out = *d;
            }
        }
    }
    let mut data = Vec::with_capacity((w * h * 3) as usize);
    let (lo, hi) = view.depth.range().unwrap_or((0.0, 1.0));
    for r in 0..h {
        for u in 0..w {
            let base = match view.color {
                Some(c) => c.get(u, r).map(|v| v as f64),
                None => {
                    let d = view.depth.get(u, r);
                    let g = if d > 0.0 {
                        255.0 * (1.0 - ((d - lo) / (hi - lo).max(1e-6)) as f64)
                    } else {
                        0.0
                    };
                    [g; 3]
                }
            };
            let fit = rendered.get(u, r) as f64;
            let observed = view.depth.get(u, r) as f64;
            let px = if fit > 0.0 {
                let good =
                    observed > 0.0 && ((fit - observed) / observed).abs() < OVERLAY_INLIER_RELATIVE;
                let tint = if good {
                    [40.0, 220.0, 60.0]
                } else {
                    [230.0, 40.0, 40.0]
                };
                std::array::from_fn(|a| (1.0 - OVERLAY_ALPHA) * base[a] + OVERLAY_ALPHA * tint[a])
            } else {
                base
            };
            data.extend(px.map(|v| v.round().clamp(0.0, 255.0) as u8));
        }
    }
    let mut image = ColorImage {
        width: w,
        height: h,
        data,
    };
    let at = |set: &dyn Fn(u32) -> bool, u: i64, r: i64| {
        u >= 0 && r >= 0 && u < w as i64 && r < h as i64 && set(r as u32 * w + u as u32)
    };
    let edge = |set: &dyn Fn(u32) -> bool, u: i64, r: i64| {
        at(set, u, r)
            && [(1, 0), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|(du, dr)| !at(set, u + du, r + dr))
    };
    for (k, (_, _, mask)) in objects.iter().enumerate() {
        let mask: std::collections::HashSet<u32> = mask.iter().copied().collect();
        let in_mask = |i: u32| mask.contains(&i);
        let sil = &silhouettes[k];
        let in_render = |i: u32| sil[i as usize];
        for r in 0..h as i64 {
            for u in 0..w as i64 {
                let color = if edge(&in_mask, u, r) {
                    Some([255, 255, 255])
                } else if edge(&in_render, u, r) {
                    Some([255, 220, 0])
                } else {
                    None
                };
                if let Some(c) = color {
                    let i = ((r as u32 * w + u as u32) * 3) as usize;
                    image.data[i..i + 3].copy_from_slice(&c);
                }
            }
        }
    }
    Ok(image)
}
