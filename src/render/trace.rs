//! Forward pass: ray setup, slab test against the object's cube and sphere tracing (method §4.1).

use rayon::prelude::*;

use super::culling::SliceMinima;
use super::sampling::{Cell, GridView};
use super::{MAX_TRACE_STEPS, RenderError, rotation_matrix, validate_inputs};
use crate::geometry::{PinholeCamera, Similarity};
use crate::io::DepthImage;
use crate::shape::SdfGrid;

/// Initial lower bound of the slab test (method §4.1 step 2).
const SLAB_T_MIN: f64 = -1e-10;
/// Initial upper bound of the slab test (method §4.1 step 2).
const SLAB_T_MAX: f64 = 1e10;
/// Ray/axis dot products at or below this magnitude count as parallel to the slab (method §4.1 step 2).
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
    /// The traced pixel rectangle (projected bounding box of the part of the cube where a hit is possible,
    /// clipped to the image), or `None` when nothing can be hit.
    pub traced: Option<PixelBox>,
    /// Rays stopped by [`MAX_TRACE_STEPS`] (counted as misses). 0 in normal operation.
    pub capped_rays: usize,
    /// SDF evaluations over all traced rays (hits and misses), a measure of the forward cost.
    pub sdf_evaluations: u64,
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

    /// The camera of the forward pass.
    pub fn camera(&self) -> &PinholeCamera {
        &self.camera
    }

    /// The `camera_from_object` pose of the forward pass.
    pub fn camera_from_object(&self) -> &Similarity {
        &self.camera_from_object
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
    pub threshold: f64,
    /// Culling box in metric object coordinates (`[lo, hi]` per axis, see [`super::culling`]); rays are
    /// traced only while inside it. `None`: no culling.
    culling: Option<[[f64; 2]; 3]>,
}

#[cfg(test)]
#[derive(Debug, PartialEq)]
enum Trace {
    Hit { t: f64, cell: Cell, steps: u32 },
    Miss { steps: u32 },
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
            culling: None,
        }
    }

    /// Restricts tracing to a culling box given in normalized object coordinates.
    pub fn with_culling(mut self, normalized_box: [[f64; 2]; 3]) -> Self {
        self.culling = Some(normalized_box.map(|[lo, hi]| [lo * self.scale, hi * self.scale]));
        self
    }

    /// The part `[t_min, t_max]` of the ray interval inside the culling box (unchanged `t_min`: the step
    /// sequence starts at the cube), or `None` when the ray misses the box.
    #[inline(always)]
    fn cull(
        &self,
        t_min: f64,
        t_max: f64,
        d_object: &[f64; 3],
        inv_d_object: &[f64; 3],
    ) -> Option<f64> {
        let Some(bounds) = &self.culling else {
            return Some(t_max);
        };
        let mut t_lo = t_min;
        let mut t_hi = t_max;
        for a in 0..3 {
            let o = self.origin_object[a];
            let [lo, hi] = bounds[a];
            if d_object[a].abs() > SLAB_PARALLEL_EPS {
                let t1 = (lo - o) * inv_d_object[a];
                let t2 = (hi - o) * inv_d_object[a];
                let (t1, t2) = if t1 > t2 { (t2, t1) } else { (t1, t2) };
                t_lo = if t1 > t_lo { t1 } else { t_lo };
                t_hi = if t2 < t_hi { t2 } else { t_hi };
                if t_lo > t_hi {
                    return None;
                }
            } else if o < lo || o > hi {
                return None;
            }
        }
        Some(t_hi)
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

    /// Slab test against the cube of half-size `s` (method §4.1 step 2, same bounds and epsilon): the ray
    /// interval inside it. Divides through one reciprocal per axis (last-bit differences only).
    #[inline(always)]
    fn clip(&self, d_object: &[f64; 3], inv_d_object: &[f64; 3]) -> Option<(f64, f64)> {
        let s = self.scale;
        let mut t_min = SLAB_T_MIN;
        let mut t_max = SLAB_T_MAX;
        for i in 0..3 {
            let e = self.axis_offsets[i];
            let f = d_object[i];
            if f.abs() > SLAB_PARALLEL_EPS {
                let inv_f = inv_d_object[i];
                let t1 = (e + s) * inv_f;
                let t2 = (e - s) * inv_f;
                let (t1, t2) = if t1 > t2 { (t2, t1) } else { (t1, t2) };
                t_min = if t1 > t_min { t1 } else { t_min };
                t_max = if t2 < t_max { t2 } else { t_max };
                if t_min > t_max || t_max < 0.0 {
                    return None;
                }
            } else if e.abs() > s {
                return None;
            }
        }
        Some((if t_min > 0.0 { t_min } else { 0.0 }, t_max))
    }

    /// Sphere tracing along unit ray `d` (camera frame) with the relative threshold (method §4.1 step 3): the
    /// plain scalar loop, the reference for the interleaved tracer.
    #[cfg(test)]
    fn trace(&self, grid: &GridView, d: &[f64; 3]) -> Trace {
        let d_object = self.to_object(d);
        let inv = [1.0 / d_object[0], 1.0 / d_object[1], 1.0 / d_object[2]];
        let Some((t_min, t_max)) = self.clip(&d_object, &inv) else {
            return Trace::Miss { steps: 0 };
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
        Trace::Miss { steps }
    }
}

#[inline(always)]
pub(crate) fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Unit ray through the centre of pixel (`u`, `v`) in the OpenCV camera frame.
#[inline(always)]
pub(crate) fn unit_ray(x: f64, y: f64) -> [f64; 3] {
    let inv_n = 1.0 / (x * x + y * y + 1.0).sqrt();
    [x * inv_n, y * inv_n, inv_n]
}

/// Rays traced concurrently by one task. Each sphere-tracing step is a long chain of dependent operations
/// (point, cell, 8 loads, lerps, next t); interleaving independent rays lets the CPU overlap those chains.
/// The arithmetic per ray is exactly that of the scalar loop.
const LANES: usize = 8;

/// The pixels of a block of rows in row-major order. Ray directions, their object-frame versions and the slab
/// reciprocals are computed a row at a time in a branch-free (vectorizable) pass.
struct PixelStream<'a> {
    frame: &'a TraceFrame,
    camera: &'a PinholeCamera,
    /// `(u − cx)/fx` of the traced columns.
    ray_x: &'a [f64],
    u_min: u32,
    /// Current row, and the last row of the block.
    v: u32,
    v_end: u32,
    /// Next column index into `ray_x`; `ray_x.len()` when the row is used up.
    i: usize,
    /// Per column of the current row: z of the unit ray, then `d_object` and `1/d_object` per axis.
    dz: Vec<f64>,
    d_object: [Vec<f64>; 3],
    inv_d_object: [Vec<f64>; 3],
}

impl<'a> PixelStream<'a> {
    fn new(
        frame: &'a TraceFrame,
        camera: &'a PinholeCamera,
        ray_x: &'a [f64],
        region: &PixelBox,
        rows: (u32, u32),
    ) -> Self {
        let n = ray_x.len();
        let mut stream = Self {
            frame,
            camera,
            ray_x,
            u_min: region.u_min,
            v: rows.0,
            v_end: rows.1,
            i: 0,
            dz: vec![0.0; n],
            d_object: [vec![0.0; n], vec![0.0; n], vec![0.0; n]],
            inv_d_object: [vec![0.0; n], vec![0.0; n], vec![0.0; n]],
        };
        stream.fill_row();
        stream
    }

    /// Ray data of every column of row `self.v`.
    fn fill_row(&mut self) {
        let n = self.ray_x.len();
        let y = (self.v as f64 - self.camera.cy) / self.camera.fy;
        let yy = y * y;
        let axes = &self.frame.axes;
        let ray_x = &self.ray_x[..n];
        let dz = &mut self.dz[..n];
        let [d0, d1, d2] = &mut self.d_object;
        let (d0, d1, d2) = (&mut d0[..n], &mut d1[..n], &mut d2[..n]);
        let [r0, r1, r2] = &mut self.inv_d_object;
        let (r0, r1, r2) = (&mut r0[..n], &mut r1[..n], &mut r2[..n]);
        for j in 0..n {
            let x = ray_x[j];
            // unit_ray, inlined so that the loop vectorizes.
            let inv_n = 1.0 / (x * x + yy + 1.0).sqrt();
            let d = [x * inv_n, y * inv_n, inv_n];
            dz[j] = inv_n;
            let f = [dot(&axes[0], &d), dot(&axes[1], &d), dot(&axes[2], &d)];
            d0[j] = f[0];
            d1[j] = f[1];
            d2[j] = f[2];
            r0[j] = 1.0 / f[0];
            r1[j] = 1.0 / f[1];
            r2[j] = 1.0 / f[2];
        }
    }

    /// The next pixel whose ray enters the cube, ready to trace (rays that miss the cube need no lane).
    #[inline(always)]
    fn next_lane(&mut self) -> Option<Lane> {
        loop {
            if self.i >= self.ray_x.len() {
                if self.v >= self.v_end {
                    return None;
                }
                self.v += 1;
                self.i = 0;
                self.fill_row();
            }
            let j = self.i;
            self.i += 1;
            let (Some(&dz), Some(&f0), Some(&f1), Some(&f2), Some(&r0), Some(&r1), Some(&r2)) = (
                self.dz.get(j),
                self.d_object[0].get(j),
                self.d_object[1].get(j),
                self.d_object[2].get(j),
                self.inv_d_object[0].get(j),
                self.inv_d_object[1].get(j),
                self.inv_d_object[2].get(j),
            ) else {
                return None;
            };
            let d_object = [f0, f1, f2];
            let inv_d_object = [r0, r1, r2];
            let Some((t, t_max)) = self.frame.clip(&d_object, &inv_d_object) else {
                continue;
            };
            if let Some(t_max) = self.frame.cull(t, t_max, &d_object, &inv_d_object) {
                let pixel = self.v * self.camera.width + self.u_min + j as u32;
                return Some(Lane {
                    pixel,
                    dz,
                    d_object,
                    t,
                    t_max,
                });
            }
        }
    }
}

/// One ray in flight.
#[derive(Clone, Copy)]
struct Lane {
    pixel: u32,
    /// z of the unit camera-frame ray (depth = t · dz).
    dz: f64,
    d_object: [f64; 3],
    t: f64,
    t_max: f64,
}

/// What one task found.
#[derive(Default)]
struct TaskResult {
    hits: Vec<Hit>,
    capped: usize,
    evaluations: u64,
}

/// The rays in flight, structure-of-arrays. Dead lanes keep finite dummy values so that the branch-free
/// evaluation pass can process every lane.
struct Batch {
    t: [f64; LANES],
    t_max: [f64; LANES],
    d_object: [[f64; LANES]; 3],
    dz: [f64; LANES],
    pixel: [u32; LANES],
    steps: [u32; LANES],
    live: [bool; LANES],
}

impl Batch {
    /// Puts the next ray that needs tracing into lane `k` (or kills the lane when the pixels are used up).
    /// Returns whether the lane is live.
    #[inline(always)]
    fn refill(&mut self, k: usize, pixels: &mut PixelStream) -> bool {
        // A ray whose cube interval is empty (t_min = t_max) takes no step, as in the scalar loop.
        let lane = std::iter::from_fn(|| pixels.next_lane()).find(|l| l.t < l.t_max);
        let Some(lane) = lane else {
            self.live[k] = false;
            self.t[k] = 0.0;
            return false;
        };
        self.t[k] = lane.t;
        self.t_max[k] = lane.t_max;
        for a in 0..3 {
            self.d_object[a][k] = lane.d_object[a];
        }
        self.dz[k] = lane.dz;
        self.pixel[k] = lane.pixel;
        self.steps[k] = 0;
        self.live[k] = true;
        true
    }
}

/// Sphere tracing of every pixel of `pixels` (method §4.1 step 3), [`LANES`] rays at a time: a branch-free pass
/// evaluates the SDF for every lane, then a bookkeeping pass advances the lanes, records hits and refills
/// finished lanes. Per ray this is exactly the scalar loop
/// `while t < t_max { cap check; steps += 1; dist = s·SDF; if dist < threshold·t { hit }; t += dist }`.
/// Hits come out in row-major order.
fn trace_interleaved(frame: &TraceFrame, grid: &GridView, mut pixels: PixelStream) -> TaskResult {
    let mut out = TaskResult::default();
    let mut batch = Batch {
        t: [0.0; LANES],
        t_max: [0.0; LANES],
        d_object: [[0.0; LANES]; 3],
        dz: [0.0; LANES],
        pixel: [0; LANES],
        steps: [0; LANES],
        live: [false; LANES],
    };
    let mut live = 0;
    for k in 0..LANES {
        live += batch.refill(k, &mut pixels) as usize;
    }
    let mut cells = [Cell {
        base: 0,
        frac: [0.0; 3],
    }; LANES];
    let mut dist = [0.0; LANES];
    while live > 0 {
        for k in 0..LANES {
            let d = [
                batch.d_object[0][k],
                batch.d_object[1][k],
                batch.d_object[2][k],
            ];
            let cell = grid.locate_extrapolated(frame.point(batch.t[k], &d));
            dist[k] = grid.value(&cell) * frame.scale;
            cells[k] = cell;
        }
        for k in 0..LANES {
            if !batch.live[k] {
                continue;
            }
            batch.steps[k] += 1;
            let t = batch.t[k];
            let steps = batch.steps[k];
            let finished = if dist[k] < frame.threshold * t {
                out.hits.push(Hit {
                    pixel: batch.pixel[k],
                    steps,
                    t,
                    depth: t * batch.dz[k],
                    cell: cells[k],
                });
                true
            } else {
                let t = t + dist[k];
                batch.t[k] = t;
                // Written so that a NaN t also ends the ray.
                let inside = t < batch.t_max[k];
                if !inside {
                    true
                } else if steps == MAX_TRACE_STEPS {
                    out.capped += 1;
                    true
                } else {
                    false
                }
            };
            if finished {
                out.evaluations += steps as u64;
                if !batch.refill(k, &mut pixels) {
                    live -= 1;
                }
            }
        }
    }
    out.hits.sort_unstable_by_key(|h| h.pixel);
    out
}

/// The pixel rectangle covering the projection of a box in normalized object coordinates (clipped to the
/// cube), clipped to the image. The whole image when a corner is (nearly) on or behind the camera plane,
/// `None` when the box is behind the camera or projects outside the image.
fn traced_region(
    camera: &PinholeCamera,
    camera_from_object: &Similarity,
    normalized_box: &[[f64; 2]; 3],
) -> Option<PixelBox> {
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
        let side = |axis: usize, bit: usize| {
            let [lo, hi] = normalized_box[axis];
            s * if k & bit != 0 {
                hi.min(1.0)
            } else {
                lo.max(-1.0)
            }
        };
        let corner = nalgebra::Vector3::new(side(0, 4), side(1, 2), side(2, 1));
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

/// Renders the depth image of an SDF grid seen by `camera` (method §4.1, OpenCV optical frame).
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
    PreparedGrid::new(sdf).render_depth(camera, camera_from_object, threshold)
}

/// An SDF grid with what every rendering of it needs once (the minima of its slices, for the culling box),
/// so that the views of one fit iteration share that pass over the grid.
pub struct PreparedGrid<'a> {
    sdf: &'a SdfGrid,
    minima: SliceMinima,
}

impl<'a> PreparedGrid<'a> {
    /// One pass over `sdf`.
    pub fn new(sdf: &'a SdfGrid) -> Self {
        Self {
            sdf,
            minima: SliceMinima::new(sdf),
        }
    }

    /// [`render_depth`] of this grid.
    pub fn render_depth(
        &self,
        camera: &PinholeCamera,
        camera_from_object: &Similarity,
        threshold: f64,
    ) -> Result<Rendering, RenderError> {
        let (sdf, minima) = (self.sdf, &self.minima);
        validate_inputs(camera, camera_from_object)?;
        if !(threshold.is_finite() && threshold >= 0.0) {
            return Err(RenderError::InvalidThreshold(threshold));
        }
        // Largest ray parameter inside the cube: |p| + s·√3.
        let max_t = (camera_from_object.isometry.translation.vector.norm()
            + camera_from_object.scale * 3f64.sqrt())
            * (1.0 + 1e-12);
        let culling = minima.surface_box(threshold, max_t, camera_from_object.scale);
        // Only rays through the culling box can hit (no vertex low enough: none can).
        let traced = culling.and_then(|b| traced_region(camera, camera_from_object, &b));
        let mut rendering = Rendering {
            depth: DepthImage::zeros(camera.width, camera.height),
            traced,
            capped_rays: 0,
            sdf_evaluations: 0,
            hits: Vec::new(),
            camera: *camera,
            camera_from_object: *camera_from_object,
            resolution: sdf.resolution(),
        };
        let (Some(region), Some(culling)) = (traced, culling) else {
            return Ok(rendering);
        };
        let grid = GridView::new(sdf);
        let frame = TraceFrame::new(camera_from_object, threshold).with_culling(culling);
        let ray_x: Vec<f64> = (region.u_min..=region.u_max)
            .map(|u| (u as f64 - camera.cx) / camera.fx)
            .collect();
        let rows = region.v_max - region.v_min + 1;
        let tasks = rows.div_ceil(ROWS_PER_TASK);
        let parts: Vec<TaskResult> = (0..tasks)
            .into_par_iter()
            .map(|task| {
                let v_start = region.v_min + task * ROWS_PER_TASK;
                let v_end = (v_start + ROWS_PER_TASK - 1).min(region.v_max);
                let pixels = PixelStream::new(&frame, camera, &ray_x, &region, (v_start, v_end));
                trace_interleaved(&frame, &grid, pixels)
            })
            .collect();
        let total: usize = parts.iter().map(|p| p.hits.len()).sum();
        rendering.hits.reserve_exact(total);
        for part in parts {
            rendering.capped_rays += part.capped;
            rendering.sdf_evaluations += part.evaluations;
            rendering.hits.extend_from_slice(&part.hits);
        }
        for hit in &rendering.hits {
            if let Some(d) = rendering.depth.data.get_mut(hit.pixel as usize) {
                *d = hit.depth as f32;
            }
        }
        Ok(rendering)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};

    /// The interleaved tracer gives bit-identical results to the scalar loop, in row-major order.
    #[test]
    fn interleaved_tracing_equals_scalar_loop() {
        let sdf = SdfGrid::from_fn(32, |p| {
            let a = (p - Point3::new(0.2, 0.0, 0.0)).norm() - 0.4;
            let b = (p - Point3::new(-0.3, 0.2, 0.1)).norm() - 0.3;
            a.min(b)
        });
        let camera = PinholeCamera::new(160, 120, 160.0, 160.0, 79.5, 59.5);
        let q = UnitQuaternion::from_euler_angles(0.3, -0.5, 0.9);
        let pose = Similarity::new(
            Isometry3::from_parts(Translation3::new(0.01, -0.02, 0.4), q),
            0.1,
        );
        let rendering = render_depth(&sdf, &camera, &pose, 0.005).unwrap();
        let grid = GridView::new(&sdf);
        let frame = TraceFrame::new(&pose, 0.005);
        let mut expected = Vec::new();
        let mut evaluations = 0;
        for v in 0..camera.height {
            for u in 0..camera.width {
                let d = unit_ray(
                    (u as f64 - camera.cx) / camera.fx,
                    (v as f64 - camera.cy) / camera.fy,
                );
                match frame.trace(&grid, &d) {
                    Trace::Hit { t, cell, steps } => {
                        evaluations += steps as u64;
                        expected.push(Hit {
                            pixel: v * camera.width + u,
                            steps,
                            t,
                            depth: t * d[2],
                            cell,
                        });
                    }
                    Trace::Miss { steps } => evaluations += steps as u64,
                    Trace::Capped => panic!("capped"),
                }
            }
        }
        assert!(expected.len() > 1000);
        assert_eq!(rendering.hits(), &expected[..]);
        // Culling drops only steps that cannot hit.
        assert!(rendering.sdf_evaluations < evaluations);
    }
}
