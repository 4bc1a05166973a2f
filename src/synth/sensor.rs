//! A structured-light depth sensor model (Kinect / PrimeSense class) applied to exact ray-cast depth:
//! axial noise growing with depth (Nguyen et al. 2012), disparity quantization, dropout at grazing angles
//! and at depth edges, flying pixels at silhouettes, random speckle dropout, and the working range. Noise is
//! drawn from a counter-based hash of (seed, frame, pixel), so rendering is deterministic for a seed
//! whatever the thread count.

use serde::{Deserialize, Serialize};

use super::raycast::{Hit, z_depth};
use crate::geometry::PinholeCamera;
use crate::io::{ColorImage, DepthImage, LabelImage};

/// Parameters of the depth noise model (SI units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorModel {
    /// Whether any noise is applied (false = exact depth).
    pub enabled: bool,
    /// Axial noise σ(z) = a + b·(z − z0)², metres.
    pub sigma_a: f64,
    /// Quadratic coefficient of σ(z), 1/metre.
    pub sigma_b: f64,
    /// Depth of the noise minimum z0, metres.
    pub sigma_z0: f64,
    /// Focal length × baseline of the disparity model, pixel·metres (525 px × 0.075 m).
    pub focal_baseline: f64,
    /// Disparity resolution, pixels (1/8 sub-pixel).
    pub disparity_step: f64,
    /// Incidence cosine below which pixels are always dropped.
    pub grazing_cos_min: f64,
    /// Incidence cosine below which pixels are dropped with a probability falling to 0 at this value.
    pub grazing_cos_max: f64,
    /// Depth jump to a 4-neighbour that marks an edge pixel, metres.
    pub edge_jump: f64,
    /// Probability of dropping an edge pixel.
    pub edge_dropout: f64,
    /// Probability that an edge pixel becomes a flying pixel (blend of fore- and background depth).
    pub flying_pixel: f64,
    /// Probability of dropping any pixel.
    pub speckle_dropout: f64,
    /// Working range, metres.
    pub min_depth: f64,
    /// Working range, metres.
    pub max_depth: f64,
}

impl Default for SensorModel {
    fn default() -> Self {
        Self {
            enabled: true,
            sigma_a: 0.0012,
            sigma_b: 0.0019,
            sigma_z0: 0.4,
            focal_baseline: 525.0 * 0.075,
            disparity_step: 0.125,
            grazing_cos_min: 0.12,
            grazing_cos_max: 0.3,
            edge_jump: 0.04,
            edge_dropout: 0.25,
            flying_pixel: 0.2,
            speckle_dropout: 0.003,
            min_depth: 0.3,
            max_depth: 4.0,
        }
    }
}

impl SensorModel {
    /// Exact depth: no noise, dropout or range limits.
    pub fn exact() -> Self {
        Self {
            enabled: false,
            ..Self::default()
        }
    }
}

/// Counter-based uniform in [0, 1) from (seed, frame, pixel, stream).
pub fn hash_uniform(seed: u64, frame: u64, pixel: u64, stream: u64) -> f64 {
    let mut z = seed
        ^ frame.wrapping_mul(0xD1B5_4A32_D192_ED03)
        ^ pixel.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ stream.wrapping_mul(0xA24B_AED4_963E_E407);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

fn hash_normal(seed: u64, frame: u64, pixel: u64, stream: u64) -> f64 {
    let u1 = hash_uniform(seed, frame, pixel, stream).max(1e-300);
    let u2 = hash_uniform(seed, frame, pixel, stream + 1);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Exact per-pixel z-depth (0 = no hit) and labels of a ray-cast view.
pub fn exact_depth_and_labels(
    camera: &PinholeCamera,
    hits: &[Option<Hit>],
) -> (Vec<f64>, Vec<u16>) {
    let w = camera.width as usize;
    let mut depth = vec![0.0; hits.len()];
    let mut labels = vec![0u16; hits.len()];
    for (i, h) in hits.iter().enumerate() {
        if let Some(h) = h {
            depth[i] = z_depth(camera, (i % w) as f64, (i / w) as f64, h.distance);
            labels[i] = h.label;
        }
    }
    (depth, labels)
}

/// Applies the sensor model to a ray-cast view: returns the measured depth image (metres, 0 = invalid).
pub fn measure_depth(
    model: &SensorModel,
    camera: &PinholeCamera,
    world_from_camera: &nalgebra::Isometry3<f64>,
    hits: &[Option<Hit>],
    seed: u64,
    frame: u64,
) -> DepthImage {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let (exact, _) = exact_depth_and_labels(camera, hits);
    let mut out = DepthImage::zeros(camera.width, camera.height);
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let z = exact[i];
            if z <= 0.0 {
                continue;
            }
            if !model.enabled {
                out.data[i] = z as f32;
                continue;
            }
            let px = i as u64;
            let r = |stream: u64| hash_uniform(seed, frame, px, stream);
            if z < model.min_depth || z > model.max_depth || r(0) < model.speckle_dropout {
                continue;
            }
            // Grazing incidence: the projected pattern is too sparse to match.
            let ray = world_from_camera.rotation * camera.ray(u as f64, v as f64).normalize();
            let incidence = hits[i].map_or(1.0, |hit| hit.normal.dot(&ray).abs());
            if incidence < model.grazing_cos_min {
                continue;
            }
            if incidence < model.grazing_cos_max {
                let p = (model.grazing_cos_max - incidence)
                    / (model.grazing_cos_max - model.grazing_cos_min);
                if r(1) < p {
                    continue;
                }
            }
            // Depth edges: dropout or a flying pixel between the two surfaces.
            let mut far_neighbour = None;
            for (du, dv) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (nu, nv) = (u as i64 + du, v as i64 + dv);
                if nu < 0 || nv < 0 || nu >= w as i64 || nv >= h as i64 {
                    continue;
                }
                let nz = exact[nv as usize * w + nu as usize];
                if nz == 0.0 || (nz - z).abs() > model.edge_jump {
                    far_neighbour = Some(if nz == 0.0 { z + 0.5 } else { nz });
                }
            }
            let mut zm = z;
            if let Some(nz) = far_neighbour {
                let e = r(2);
                if e < model.edge_dropout {
                    continue;
                }
                if e < model.edge_dropout + model.flying_pixel {
                    let t = r(3);
                    zm = z + (nz - z) * t;
                }
            }
            // Axial noise, then disparity quantization.
            let sigma = model.sigma_a + model.sigma_b * (zm - model.sigma_z0).powi(2);
            zm += sigma * hash_normal(seed, frame, px, 4);
            let disparity = model.focal_baseline / zm.max(1e-3);
            let q = (disparity / model.disparity_step).round() * model.disparity_step;
            let zq = model.focal_baseline / q.max(1e-9);
            if zq > model.min_depth && zq < model.max_depth {
                out.data[i] = zq as f32;
            }
        }
    }
    out
}

/// Shaded color image: Lambertian albedo under a head light plus ambient (smooth, so PNGs stay small).
pub fn shade(
    camera: &PinholeCamera,
    hits: &[Option<Hit>],
    world_from_camera: &nalgebra::Isometry3<f64>,
) -> ColorImage {
    const AMBIENT: f64 = 0.35;
    const BACKGROUND: [u8; 3] = [40, 40, 46];
    let mut data = Vec::with_capacity(hits.len() * 3);
    let light = (world_from_camera.rotation * nalgebra::Vector3::new(0.3, -0.6, -1.0)).normalize();
    for h in hits {
        match h {
            Some(hit) => {
                let lambert = hit.normal.dot(&light).max(0.0);
                for c in 0..3 {
                    let v = (hit.albedo[c] as f64 * (AMBIENT + (1.0 - AMBIENT) * lambert))
                        .clamp(0.0, 1.0);
                    data.push((v.powf(1.0 / 2.2) * 255.0).round() as u8);
                }
            }
            None => data.extend_from_slice(&BACKGROUND),
        }
    }
    ColorImage {
        width: camera.width,
        height: camera.height,
        data,
    }
}

/// Mask boundary noise like method §3.4: one random affine warp of the label image per frame (rotation
/// U(0, 1)° about the image centre, vertical shift round(U(−4.8, 4.8)) px, scale U(0.999, 1.001)),
/// nearest-neighbour, filled with background.
pub fn noisy_labels(labels: &LabelImage, seed: u64, frame: u64) -> LabelImage {
    let r = |s: u64| hash_uniform(seed, frame, u64::MAX, s);
    let angle = r(20).to_radians();
    let ty = (r(21) * 9.6 - 4.8).round();
    let scale = 0.999 + 0.002 * r(22);
    let (w, h) = (labels.width as f64, labels.height as f64);
    let (cx, cy) = ((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    let (s, c) = angle.sin_cos();
    let mut out = LabelImage {
        width: labels.width,
        height: labels.height,
        data: vec![0; labels.data.len()],
    };
    for v in 0..labels.height {
        for u in 0..labels.width {
            // Inverse map: destination pixel → source pixel.
            let (x, y) = (u as f64 - cx, v as f64 - ty - cy);
            let (xs, ys) = ((c * x + s * y) / scale + cx, (-s * x + c * y) / scale + cy);
            let (us, vs) = (xs.round(), ys.round());
            if us >= 0.0 && vs >= 0.0 && us < w && vs < h {
                out.data[(v * labels.width + u) as usize] = labels.get(us as u32, vs as u32);
            }
        }
    }
    out
}
