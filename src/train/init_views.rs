//! Synthetic training views for the initialization network (method §3.4, `SDFVAEViewDataset`): a shape drawn
//! from the VAE prior, placed in front of the reference camera (640×480, 90° field of view) at a random distance,
//! image position, orientation and size, rendered by the sphere tracer, then degraded as the original does:
//! a slightly shifted and rotated copy of the silhouette becomes the mask, the pixels it adds carry one
//! constant outlier depth, and half of the views are blurred with a 5×5 Gaussian that mixes object and
//! outlier depth at the silhouette. The result is the centred point cloud in the OpenGL camera frame and the
//! targets (latent, position relative to the centroid, scale, grid cell).
//!
//! Deviations from the original, on purpose:
//! - The horizontal image position is drawn from U(−320, 320) px; the original draws U(−320, 240) (a bug,
//!   method §3.4). [`ViewConfig::reference_x_bug`] restores it.
//! - A view with fewer than [`ViewConfig::min_points`] points is drawn again (the original only redraws empty
//!   views; a handful of points would shrink the whole batch, which is subsampled to its smallest set).
//! - Only the pixels near the object are processed (the mask transform moves no pixel by more than
//!   [`MASK_MARGIN_PX`]); the result is the same as processing the whole image.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use rand::Rng;

use crate::geometry::opengl::flip_pose;
use crate::geometry::so3_grid::random_uniform_quaternion;
use crate::geometry::{PinholeCamera, Similarity, So3Grid};
use crate::render::render_depth;
use crate::shape::FastDecoder;
use crate::shape::LATENT_SIZE;
use crate::shape::registry::CategoryConfig;

/// Width of the reference training camera, pixels.
pub const VIEW_WIDTH: u32 = 640;
/// Height of the reference training camera, pixels.
pub const VIEW_HEIGHT: u32 = 480;
/// Focal length of the reference camera: `640 / tan(45°) / 2`, pixels.
pub const VIEW_FOCAL: f64 = 320.0;
/// Relative hit threshold of the training renders (method §3.4 `render_threshold`).
pub const VIEW_RENDER_THRESHOLD: f64 = 0.004;
/// Largest mask-noise rotation, degrees (torchvision `degrees=(0, 1)`).
pub const MASK_MAX_ANGLE_DEG: f64 = 1.0;
/// Largest vertical mask shift as a fraction of the height (`translate=(0, 0.01)`).
pub const MASK_MAX_SHIFT_FRACTION: f64 = 0.01;
/// Largest relative mask scale change (`scale=(0.999, 1.001)`).
pub const MASK_MAX_SCALE_CHANGE: f64 = 0.001;
/// No pixel moves farther than this under the mask transform (1° about the centre: ≤ 7 px, shift ≤ 5 px,
/// scale ≤ 0.4 px), plus the blur radius.
pub const MASK_MARGIN_PX: u32 = 16;
/// Outlier depth range, metres (`mask_noise_min/max`).
pub const OUTLIER_DEPTH_RANGE_M: (f64, f64) = (0.1, 2.0);
/// Probability of the Gaussian blur (`gaussian_noise_probability`).
pub const BLUR_PROBABILITY: f64 = 0.5;
/// Rows 0..2 of the 5×5 blur kernel (`gaussian_filter(impulse, sigma=1)`, method §3.4); rows 3, 4 mirror 1, 0.
pub const BLUR_KERNEL_ROWS: [[f32; 5]; 3] = [
    [0.00341325, 0.01414451, 0.02330747, 0.01414451, 0.00341325],
    [0.01414451, 0.05861496, 0.09658632, 0.05861496, 0.01414451],
    [0.02330747, 0.09658632, 0.15915589, 0.09658632, 0.02330747],
];
/// Draws of a view before giving up (a decoder that never yields a visible surface).
pub const MAX_VIEW_ATTEMPTS: usize = 200;

/// The method §3.4 training camera in the OpenCV convention of this crate (the reference's `cx = 320` with
/// pixel centres at +0.5 is 319.5 here).
pub fn view_camera() -> PinholeCamera {
    PinholeCamera::new(
        VIEW_WIDTH,
        VIEW_HEIGHT,
        VIEW_FOCAL,
        VIEW_FOCAL,
        VIEW_WIDTH as f64 / 2.0 - 0.5,
        VIEW_HEIGHT as f64 / 2.0 - 0.5,
    )
}

/// How views are drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewConfig {
    /// Nearest object distance, metres.
    pub distance_min_m: f64,
    /// Farthest object distance, metres.
    pub distance_max_m: f64,
    /// Mean SDF cube side, metres (scale = side / 2).
    pub extent_mean_m: f64,
    /// Standard deviation of the side, metres.
    pub extent_std_m: f64,
    /// Apply the mask noise and outlier depth.
    pub mask_noise: bool,
    /// Probability of the blur.
    pub blur_probability: f64,
    /// Draw the horizontal position from U(−320, 240) px as the original does.
    pub reference_x_bug: bool,
    /// Fewest points a view must have.
    pub min_points: usize,
}

impl ViewConfig {
    /// Checks the priors: `0 < distance_min_m ≤ distance_max_m`, a positive finite mean size, a finite
    /// non-negative spread and a blur probability in [0, 1]. The error names the `category.toml` field.
    pub fn validate(&self) -> Result<(), ViewError> {
        let bad = |field: &'static str, value: f64, rule: &'static str| {
            Err(ViewError::Prior { field, value, rule })
        };
        if !(self.distance_min_m.is_finite() && self.distance_min_m > 0.0) {
            return bad(
                "distance_min_m",
                self.distance_min_m,
                "must be positive and finite",
            );
        }
        if !(self.distance_max_m.is_finite() && self.distance_max_m >= self.distance_min_m) {
            return bad(
                "distance_max_m",
                self.distance_max_m,
                "must be finite and at least distance_min_m",
            );
        }
        if !(self.extent_mean_m.is_finite() && self.extent_mean_m > 0.0) {
            return bad(
                "extent_mean_m",
                self.extent_mean_m,
                "must be positive and finite",
            );
        }
        if !(self.extent_std_m.is_finite() && self.extent_std_m >= 0.0) {
            return bad(
                "extent_std_m",
                self.extent_std_m,
                "must be finite and non-negative",
            );
        }
        if !(0.0..=1.0).contains(&self.blur_probability) {
            return bad(
                "blur_probability",
                self.blur_probability,
                "must lie in [0, 1]",
            );
        }
        Ok(())
    }

    /// The method §3.4 settings for a category (its distance range and size prior).
    pub fn for_category(config: &CategoryConfig) -> Self {
        Self {
            distance_min_m: config.distance_min_m,
            distance_max_m: config.distance_max_m,
            extent_mean_m: config.extent_mean_m,
            extent_std_m: config.extent_std_m,
            mask_noise: true,
            blur_probability: BLUR_PROBABILITY,
            reference_x_bug: false,
            min_points: DEFAULT_MIN_POINTS,
        }
    }
}

/// Default of [`ViewConfig::min_points`].
pub const DEFAULT_MIN_POINTS: usize = 50;
/// Smallest drawn scale, metres (a size draw more than ~5 σ below the mean is clamped here).
const MIN_SCALE_M: f64 = 0.005;

/// One synthetic training view.
#[derive(Debug, Clone)]
pub struct SyntheticView {
    /// Centred points, OpenGL camera frame, metres.
    pub points: Vec<[f32; 3]>,
    /// The latent the shape was decoded from.
    pub latent: [f32; LATENT_SIZE],
    /// Object position minus the centroid, OpenGL camera frame, metres.
    pub position: [f32; 3],
    /// Half the SDF cube side, metres.
    pub scale: f32,
    /// `camera_gl_from_object` rotation.
    pub rotation: UnitQuaternion<f64>,
    /// Grid cell of `rotation`.
    pub cell: usize,
    /// The centroid that was subtracted, OpenGL camera frame, metres.
    pub centroid: [f64; 3],
    /// Points that were outliers (inside the noisy mask, outside the true silhouette).
    pub outliers: usize,
}

/// Errors of the view generator.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// No draw gave a visible object.
    #[error(
        "no visible view in {MAX_VIEW_ATTEMPTS} draws: the decoder yields no surface for prior samples or \
         the distance / size prior puts every object out of view"
    )]
    NoView,
    /// Decoding failed.
    #[error("decoding a prior sample: {0}")]
    Decode(String),
    /// Rendering failed.
    #[error("rendering a training view: {0}")]
    Render(String),
    /// A prior of `category.toml` cannot be sampled.
    #[error("category.toml: {field} = {value} {rule}")]
    Prior {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must satisfy.
        rule: &'static str,
    },
}

fn normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn blur_kernel() -> [[f32; 5]; 5] {
    let r = BLUR_KERNEL_ROWS;
    [r[0], r[1], r[2], r[1], r[0]]
}

/// Draws one view (method §3.4). `rng` drives every random choice, so a view is reproducible from its seed.
pub fn generate_view(
    decoder: &FastDecoder,
    config: &ViewConfig,
    grid: &So3Grid,
    rng: &mut impl Rng,
) -> Result<SyntheticView, ViewError> {
    config.validate()?;
    let camera = view_camera();
    for _ in 0..MAX_VIEW_ATTEMPTS {
        let mut latent = [0f32; LATENT_SIZE];
        for v in latent.iter_mut() {
            *v = normal(rng) as f32;
        }
        let sdf = decoder
            .forward(&latent)
            .map_err(|e| ViewError::Decode(e.to_string()))?;
        let z = rng.random_range(config.distance_min_m..=config.distance_max_m);
        let half_w = VIEW_WIDTH as f64 / 2.0;
        let half_h = VIEW_HEIGHT as f64 / 2.0;
        let x_max = if config.reference_x_bug {
            half_h
        } else {
            half_w
        };
        let x_pix = rng.random_range(-half_w..x_max);
        let y_pix = rng.random_range(-half_h..half_h);
        let position_gl = Point3::new(x_pix / VIEW_FOCAL * z, y_pix / VIEW_FOCAL * z, -z);
        let rotation = random_uniform_quaternion(rng);
        let scale =
            ((config.extent_mean_m + config.extent_std_m * normal(rng)) / 2.0).max(MIN_SCALE_M);
        let gl_from_object =
            Isometry3::from_parts(Translation3::from(position_gl.coords), rotation);
        let cv_from_object = Similarity::new(flip_pose(&gl_from_object), scale);
        let rendering = render_depth(&sdf, &camera, &cv_from_object, VIEW_RENDER_THRESHOLD)
            .map_err(|e| ViewError::Render(e.to_string()))?;
        let outlier_depth =
            rng.random_range(OUTLIER_DEPTH_RANGE_M.0..OUTLIER_DEPTH_RANGE_M.1) as f32;
        // The mask transform and blur are drawn even for an empty render, so that the number of draws per
        // view does not depend on the outcome.
        let angle = rng.random_range(0.0..MASK_MAX_ANGLE_DEG).to_radians();
        let max_shift = MASK_MAX_SHIFT_FRACTION * VIEW_HEIGHT as f64;
        let shift_y = rng.random_range(-max_shift..max_shift).round();
        let mask_scale = rng.random_range(1.0 - MASK_MAX_SCALE_CHANGE..1.0 + MASK_MAX_SCALE_CHANGE);
        let blur = rng.random::<f64>() < config.blur_probability;
        let hits = rendering.hits();
        if hits.is_empty() {
            continue;
        }
        let view = degrade(
            &rendering.depth.data,
            hits.iter().map(|h| h.pixel),
            &Degradation {
                mask_noise: config.mask_noise,
                angle,
                shift_y,
                scale: mask_scale,
                blur,
                outlier_depth,
            },
        );
        if view.points.len() < config.min_points.max(1) {
            continue;
        }
        let mut centroid = [0.0f64; 3];
        let pts: Vec<[f64; 3]> = view
            .points
            .iter()
            .map(|&(u, v, d)| {
                let p = camera.backproject(u as f64, v as f64, d as f64);
                [p.x, -p.y, -p.z]
            })
            .collect();
        for p in &pts {
            for k in 0..3 {
                centroid[k] += p[k] / pts.len() as f64;
            }
        }
        let points = pts
            .iter()
            .map(|p| {
                [
                    (p[0] - centroid[0]) as f32,
                    (p[1] - centroid[1]) as f32,
                    (p[2] - centroid[2]) as f32,
                ]
            })
            .collect();
        return Ok(SyntheticView {
            points,
            latent,
            position: [
                (position_gl.x - centroid[0]) as f32,
                (position_gl.y - centroid[1]) as f32,
                (position_gl.z - centroid[2]) as f32,
            ],
            scale: scale as f32,
            rotation,
            cell: grid.index_of(&rotation),
            centroid,
            outliers: view.outliers,
        });
    }
    Err(ViewError::NoView)
}

/// The random mask and depth degradation of one view.
#[derive(Debug, Clone, Copy)]
struct Degradation {
    mask_noise: bool,
    /// Mask rotation about the image centre, radians.
    angle: f64,
    /// Vertical mask shift, pixels (integer).
    shift_y: f64,
    /// Mask scale factor.
    scale: f64,
    blur: bool,
    /// Depth of the pixels the noisy mask adds, metres.
    outlier_depth: f32,
}

/// Pixels that survive the degradation: `(u, v, depth)`, and how many of them are outliers.
struct DegradedView {
    points: Vec<(u32, u32, f32)>,
    outliers: usize,
}

/// method §3.4 augmentation steps 1–4 on the window around the rendered object.
fn degrade(depth: &[f32], hit_pixels: impl Iterator<Item = u32>, d: &Degradation) -> DegradedView {
    let mut hit_pixels = hit_pixels.peekable();
    if hit_pixels.peek().is_none() {
        return DegradedView {
            points: Vec::new(),
            outliers: 0,
        };
    }
    let (w, h) = (VIEW_WIDTH as i64, VIEW_HEIGHT as i64);
    let (mut u0, mut u1, mut v0, mut v1) = (i64::MAX, i64::MIN, i64::MAX, i64::MIN);
    for p in hit_pixels {
        let (u, v) = ((p % VIEW_WIDTH) as i64, (p / VIEW_WIDTH) as i64);
        u0 = u0.min(u);
        u1 = u1.max(u);
        v0 = v0.min(v);
        v1 = v1.max(v);
    }
    let m = MASK_MARGIN_PX as i64;
    let (u0, u1, v0, v1) = (
        (u0 - m).max(0),
        (u1 + m).min(w - 1),
        (v0 - m).max(0),
        (v1 + m).min(h - 1),
    );
    let ww = (u1 - u0 + 1) as usize;
    let wh = (v1 - v0 + 1) as usize;
    let exact = |u: i64, v: i64| -> bool {
        u >= 0 && v >= 0 && u < w && v < h && depth[(v * w + u) as usize] > 0.0
    };
    // Step 2: the final mask is the exact mask seen through the inverse of the affine map about the image
    // centre (torchvision: centre at (W/2, H/2) in pixel-edge coordinates), nearest neighbour, fill 0.
    let (cu, cv) = (w as f64 / 2.0 - 0.5, h as f64 / 2.0 - 0.5);
    let (sin, cos) = d.angle.sin_cos();
    let final_mask = |u: i64, v: i64| -> bool {
        if !d.mask_noise {
            return exact(u, v);
        }
        let (x, y) = (u as f64 - cu, v as f64 - cv - d.shift_y);
        let (xs, ys) = (x / d.scale, y / d.scale);
        let (xi, yi) = (cos * xs + sin * ys, -sin * xs + cos * ys);
        exact((xi + cu).round() as i64, (yi + cv).round() as i64)
    };
    // Depth after step 2: object depth inside the exact mask, the outlier constant elsewhere (in the image).
    let value = |u: i64, v: i64| -> f32 {
        if u < 0 || v < 0 || u >= w || v >= h {
            0.0 // conv2d zero padding at the image border
        } else if exact(u, v) {
            depth[(v * w + u) as usize]
        } else if d.mask_noise {
            d.outlier_depth
        } else {
            0.0
        }
    };
    let kernel = blur_kernel();
    let mut points = Vec::new();
    let mut outliers = 0;
    for j in 0..wh {
        let v = v0 + j as i64;
        for i in 0..ww {
            let u = u0 + i as i64;
            if !final_mask(u, v) {
                continue;
            }
            let z = if d.blur {
                // The reference sets depth 0 to NaN before the blur and keeps a pixel's old value where the
                // result is NaN: without mask noise, a pixel whose kernel touches the background keeps its
                // depth. (With mask noise every in-image pixel has a depth; the image border pads with 0.)
                let mut acc = 0.0f32;
                let mut touches_background = false;
                for (ky, row) in kernel.iter().enumerate() {
                    for (kx, &k) in row.iter().enumerate() {
                        let (uu, vv) = (u + kx as i64 - 2, v + ky as i64 - 2);
                        let inside = uu >= 0 && vv >= 0 && uu < w && vv < h;
                        if inside && !d.mask_noise && !exact(uu, vv) {
                            touches_background = true;
                        }
                        acc += k * value(uu, vv);
                    }
                }
                if touches_background { value(u, v) } else { acc }
            } else {
                value(u, v)
            };
            if z > 0.0 && z.is_finite() {
                if !exact(u, v) {
                    outliers += 1;
                }
                points.push((u as u32, v as u32, z));
            }
        }
    }
    DegradedView { points, outliers }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_kernel_sums_to_one() {
        let s: f32 = blur_kernel().iter().flatten().sum();
        assert!((s - 1.0).abs() < 1e-6, "{s}");
    }

    #[test]
    fn degradation_without_noise_keeps_the_silhouette() {
        let mut depth = vec![0f32; (VIEW_WIDTH * VIEW_HEIGHT) as usize];
        let mut hits = Vec::new();
        for v in 200..220u32 {
            for u in 300..330u32 {
                depth[(v * VIEW_WIDTH + u) as usize] = 0.5;
                hits.push(v * VIEW_WIDTH + u);
            }
        }
        let none = Degradation {
            mask_noise: false,
            angle: 0.0,
            shift_y: 0.0,
            scale: 1.0,
            blur: false,
            outlier_depth: 1.0,
        };
        let out = degrade(&depth, hits.iter().copied(), &none);
        assert_eq!(out.points.len(), 600);
        assert_eq!(out.outliers, 0);
        // A 3-px downward shift of the mask: 3 rows of outliers below, 3 rows of the object lost above.
        let shifted = Degradation {
            mask_noise: true,
            shift_y: 3.0,
            ..none
        };
        let out = degrade(&depth, hits.iter().copied(), &shifted);
        assert_eq!(out.points.len(), 600);
        assert_eq!(out.outliers, 90);
        assert!(out.points.iter().filter(|p| p.2 == 1.0).count() == 90);
        assert!(out.points.iter().all(|p| p.1 >= 203));
        // Blur mixes the outlier depth into the object's border pixels.
        let blurred = Degradation {
            blur: true,
            ..shifted
        };
        let out = degrade(&depth, hits.iter().copied(), &blurred);
        let border = out
            .points
            .iter()
            .find(|p| p.0 == 300 && p.1 == 210)
            .unwrap();
        assert!(border.2 > 0.5 && border.2 < 1.0, "{}", border.2);
    }
}
