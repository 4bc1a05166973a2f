//! Forward pass: ray setup, slab test against the object's cube and sphere tracing (SPEC §4.1).

use rayon::prelude::*;

use super::sampling::{Cell, GridView};
use super::{MAX_TRACE_STEPS, RenderError, rotation_matrix, validate_inputs};
use crate::geometry::{PinholeCamera, Similarity};
use crate::io::DepthImage;
use crate::shape::SdfGrid;

/// Initial lower bound of the slab test (SPEC §4.1 step 2).
const SLAB_T_MIN: f64 = -1e-10;
/// Initial upper bound of the slab test (SPEC §4.1 step 2).
const SLAB_T_MAX: f64 = 1e10;
/// Ray/axis dot products at or below this magnitude count as parallel to the slab (SPEC §4.1 step 2).
const SLAB_PARALLEL_EPS: f64 = 1e-20;
/// Cube corners closer to the camera plane than this (metres) make the projected bounding box unreliable;
/// the whole image is traced instead.
const MIN_CORNER_DEPTH: f64 = 1e-6;
/// Pixels added on each side of the projected bounding box, against rounding at its edges.
const BBOX_MARGIN_PIXELS: f64 = 1.0;
/// Image rows per parallel task.
const ROWS_PER_TASK: u32 = 4;

/// An inclusive rectangle of pixels (columns `u_min..=u_max`, rows `v_min..=v_max`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelBox {
    /// First column.
    pub u_min: u32,
    /// Last column (inclusive).
    pub u_max: u32,
    /// First row.
    pub v_min: u32,
    /// Last row (inclusive).
    pub v_max: u32,
}

impl PixelBox {
    /// Number of pixels in the box.
    pub fn pixel_count(&self) -> usize {
        (self.u_max - self.u_min + 1) as usize * (self.v_max - self.v_min + 1) as usize
    }
}

/// One pixel whose ray hit the surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Row-major pixel index `v · width + u`.
    pub pixel: u32,
    /// Sphere-tracing steps taken (SDF evaluations).
    pub steps: u32,
    /// Ray parameter of the hit (metres along the unit ray).
    pub t: f64,
    /// Depth `t · d.z`, metres (z of the hit point in the camera frame).
    pub depth: f64,
    /// The trilinear cell of the last SDF evaluation, reused by the backward pass.
    pub(crate) cell: Cell,
}

/// The result of [`render_depth`]: the depth image plus what the backward pass needs.
#[derive(Debug, Clone)]
pub struct Rendering {
    /// Rendered depth, metres; 0 where the ray missed (or was capped).
    pub depth: DepthImage,
    /// The traced pixel rectangle (projected bounding box of the object's cube, clipped to the image), or
    /// `None` when the cube is entirely outside the view.
    pub traced: Option<PixelBox>,
    /// Rays stopped by [`MAX_TRACE_STEPS`] (counted as misses). 0 in normal operation.
    pub capped_rays: usize,
    /// Hit pixels in row-major order.
    hits: Vec<Hit>,
    /// Forward inputs, checked by the backward pass.
    pub(crate) camera: PinholeCamera,
    pub(crate) camera_from_object: Similarity,
    pub(crate) resolution: usize,
}

impl Rendering {
    /// Hit pixels in row-major order; per-hit gradients passed to [`Rendering::backward`] follow this order.
    pub fn hits(&self) -> &[Hit] {
        &self.hits
    }

    /// Rendered depth of every hit, metres, in [`Rendering::hits`] order (full f64 precision, unlike
    /// [`Rendering::depth`]).
    pub fn hit_depths(&self) -> impl ExactSizeIterator<Item = f64> + '_ {
        self.hits.iter().map(|h| h.depth)
    }
}

/// Per-render constants of the ray/object geometry.
pub(crate) struct TraceFrame {
    /// Rows of Rᵀ, i.e. the object axes `a_i` in the camera frame.
    pub axes: [[f64; 3]; 3],
    /// `a_i · p`.
    pub axis_offsets: [f64; 3],
    /// Ray origin in object coordinates, `Rᵀ(−p)`, metres.
    pub origin_object: [f64; 3],
    pub scale: f64,
    pub inv_scale: f64,
    threshold: f64,
}

enum Trace {
    Hit { t: f64, cell: Cell, steps: u32 },
    Miss,
    Capped,
}

impl TraceFrame {
    pub fn new(camera_from_object: &Similarity, threshold: f64) -> Self {
        let r = rotation_matrix(&camera_from_object.isometry.rotation);
        let p = camera_from_object.isometry.translation.vector;
        let mut axes = [[0.0; 3]; 3];
        let mut axis_offsets = [0.0; 3];
        let mut origin_object = [0.0; 3];
        for (i, axis) in axes.iter_mut().enumerate() {
            *axis = [r[(0, i)], r[(1, i)], r[(2, i)]];
            axis_offsets[i] = dot(axis, &[p.x, p.y, p.z]);
            origin_object[i] = dot(axis, &[-p.x, -p.y, -p.z]);
        }
        let scale = camera_from_object.scale;
        Self {
            axes,
            axis_offsets,
            origin_object,
            scale,
            inv_scale: 1.0 / scale,
            threshold,
        }
    }

    /// A ray direction rotated into the object frame, `Rᵀ d`.
    #[inline(always)]
    pub fn to_object(&self, d: &[f64; 3]) -> [f64; 3] {
        [
            dot(&self.axes[0], d),
            dot(&self.axes[1], d),
            dot(&self.axes[2], d),
        ]
    }

    /// Normalized object coordinates of the ray point at parameter `t`, `(o + t·d_o) / s`.
    #[inline(always)]
    pub fn point(&self, t: f64, d_object: &[f64; 3]) -> [f64; 3] {
        let o = &self.origin_object;
        [
            (o[0] + t * d_object[0]) * self.inv_scale,
            (o[1] + t * d_object[1]) * self.inv_scale,
            (o[2] + t * d_object[2]) * self.inv_scale,
        ]
    }

    /// Slab test against the cube of half-size `s` (SPEC §4.1 step 2): the ray interval inside it.
    #[inline(always)]
    fn clip(&self, d_object: &[f64; 3]) -> Option<(f64, f64)> {
        let s = self.scale;
        let mut t_min = SLAB_T_MIN;
        let mut t_max = SLAB_T_MAX;
        for i in 0..3 {
            let e = self.axis_offsets[i];
            let f = d_object[i];
            if f.abs() > SLAB_PARALLEL_EPS {
                let mut t1 = (e + s) / f;
                let mut t2 = (e - s) / f;
                if t1 > t2 {
                    std::mem::swap(&mut t1, &mut t2);
                }
                t_min = t_min.max(t1);
                t_max = t_max.min(t2);
                if t_min > t_max || t_max < 0.0 {
                    return None;
                }
            } else if e.abs() > s {
                return None;
            }
        }
        Some((t_min.max(0.0), t_max))
    }

    /// Sphere tracing along unit ray `d` (camera frame) with the relative threshold (SPEC §4.1 step 3).
    #[inline(always)]
    fn trace(&self, grid: &GridView, d: &[f64; 3]) -> Trace {
        let d_object = self.to_object(d);
        let Some((t_min, t_max)) = self.clip(&d_object) else {
            return Trace::Miss;
        };
        let mut t = t_min;
        let mut steps = 0;
        while t < t_max {
            if steps == MAX_TRACE_STEPS {
                return Trace::Capped;
            }
            steps += 1;
            let cell = grid.locate_extrapolated(self.point(t, &d_object));
            let dist = grid.value(&cell) * self.scale;
            if dist < self.threshold * t {
                return Trace::Hit { t, cell, steps };
            }
            t += dist;
        }
        Trace::Miss
    }
}

#[inline(always)]
pub(crate) fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Unit ray through the centre of pixel (`u`, `v`) in the OpenCV camera frame.
#[inline(always)]
pub(crate) fn unit_ray(x: f64, y: f64) -> [f64; 3] {
    let n = (x * x + y * y + 1.0).sqrt();
    [x / n, y / n, 1.0 / n]
}

/// The pixel rectangle covering the projection of the object's cube, clipped to the image. The whole image
/// when a corner is (nearly) on or behind the camera plane, `None` when the cube is behind the camera or
/// projects outside the image.
fn traced_region(camera: &PinholeCamera, camera_from_object: &Similarity) -> Option<PixelBox> {
    let full = PixelBox {
        u_min: 0,
        u_max: camera.width - 1,
        v_min: 0,
        v_max: camera.height - 1,
    };
    let r = rotation_matrix(&camera_from_object.isometry.rotation);
    let p = camera_from_object.isometry.translation.vector;
    let s = camera_from_object.scale;
    let (mut u_lo, mut u_hi, mut v_lo, mut v_hi) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    let (mut any_near, mut all_behind) = (false, true);
    for k in 0..8 {
        let corner = nalgebra::Vector3::new(
            if k & 4 != 0 { s } else { -s },
            if k & 2 != 0 { s } else { -s },
            if k & 1 != 0 { s } else { -s },
        );
        let c = p + r * corner;
        if c.z > 0.0 {
            all_behind = false;
        }
        if c.z <= MIN_CORNER_DEPTH {
            any_near = true;
            continue;
        }
        let u = camera.fx * c.x / c.z + camera.cx;
        let v = camera.fy * c.y / c.z + camera.cy;
        u_lo = u_lo.min(u);
        u_hi = u_hi.max(u);
        v_lo = v_lo.min(v);
        v_hi = v_hi.max(v);
    }
    if all_behind {
        return None;
    }
    if any_near {
        return Some(full);
    }
    let clip = |lo: f64, hi: f64, size: u32| -> Option<(u32, u32)> {
        let lo = (lo - BBOX_MARGIN_PIXELS).floor().max(0.0);
        let hi = (hi + BBOX_MARGIN_PIXELS).ceil().min(size as f64 - 1.0);
        (lo <= hi).then_some((lo as u32, hi as u32))
    };
    let (u_min, u_max) = clip(u_lo, u_hi, camera.width)?;
    let (v_min, v_max) = clip(v_lo, v_hi, camera.height)?;
    Some(PixelBox {
        u_min,
        u_max,
        v_min,
        v_max,
    })
}

/// Renders the depth image of an SDF grid seen by `camera` (SPEC §4.1, OpenCV optical frame).
///
/// - `camera_from_object`: rotation and translation (metres) of the normalized SDF frame in the camera frame;
///   `scale` = half the side of the SDF cube in metres.
/// - `threshold`: hit when the metric SDF is below `threshold · t` (relative to the ray parameter `t`, metres;
///   the models use 0.005).
///
/// Rays start at the camera centre; there is no near or far plane other than the cube. Errors on an invalid
/// camera, a non-finite or non-positive pose scale, or a negative threshold.
pub fn render_depth(
    sdf: &SdfGrid,
    camera: &PinholeCamera,
    camera_from_object: &Similarity,
    threshold: f64,
) -> Result<Rendering, RenderError> {
    validate_inputs(camera, camera_from_object)?;
    if !(threshold.is_finite() && threshold >= 0.0) {
        return Err(RenderError::InvalidThreshold(threshold));
    }
    let traced = traced_region(camera, camera_from_object);
    let mut rendering = Rendering {
        depth: DepthImage::zeros(camera.width, camera.height),
        traced,
        capped_rays: 0,
        hits: Vec::new(),
        camera: *camera,
        camera_from_object: *camera_from_object,
        resolution: sdf.resolution(),
    };
    let Some(region) = traced else {
        return Ok(rendering);
    };
    let grid = GridView::new(sdf);
    let frame = TraceFrame::new(camera_from_object, threshold);
    let ray_x: Vec<f64> = (region.u_min..=region.u_max)
        .map(|u| (u as f64 - camera.cx) / camera.fx)
        .collect();
    let rows = region.v_max - region.v_min + 1;
    let tasks = rows.div_ceil(ROWS_PER_TASK);
    let parts: Vec<(Vec<Hit>, usize)> = (0..tasks)
        .into_par_iter()
        .map(|task| {
            let mut hits = Vec::new();
            let mut capped = 0;
            let v_start = region.v_min + task * ROWS_PER_TASK;
            let v_end = (v_start + ROWS_PER_TASK - 1).min(region.v_max);
            for v in v_start..=v_end {
                let y = (v as f64 - camera.cy) / camera.fy;
                let row = v * camera.width;
                for (u, &x) in (region.u_min..).zip(&ray_x) {
                    let d = unit_ray(x, y);
                    match frame.trace(&grid, &d) {
                        Trace::Hit { t, cell, steps } => {
                            hits.push(Hit {
                                pixel: row + u,
                                steps,
                                t,
                                depth: t * d[2],
                                cell,
                            });
                        }
                        Trace::Miss => {}
                        Trace::Capped => capped += 1,
                    }
                }
            }
            (hits, capped)
        })
        .collect();
    let total: usize = parts.iter().map(|(h, _)| h.len()).sum();
    rendering.hits.reserve_exact(total);
    for (hits, capped) in parts {
        rendering.capped_rays += capped;
        rendering.hits.extend_from_slice(&hits);
    }
    for hit in &rendering.hits {
        if let Some(d) = rendering.depth.data.get_mut(hit.pixel as usize) {
            *d = hit.depth as f32;
        }
    }
    Ok(rendering)
}
