//! Registration of a depth image to another camera (the color camera): every valid depth pixel is lifted to
//! 3D in the depth optical frame, moved into the color optical frame and splatted over the color pixels its
//! footprint covers (the pixel's corners projected, as librealsense's `align` does), the nearest surface
//! winning. Holes stay 0 (invalid); nothing is interpolated.

use super::index::Registration;
use crate::geometry::PinholeCamera;
use crate::io::DepthImage;

/// Largest side of one pixel's footprint in the color image, pixels: a depth pixel at a grazing angle or
/// very close to the color camera would otherwise smear across the image.
const MAX_FOOTPRINT_PIXELS: f64 = 16.0;

/// `depth` (metres, in `registration.depth_camera`, undistorted) as seen by `color_camera`: depth along
/// the color camera's optical axis, 0 where no depth pixel lands.
pub fn register_depth(
    depth: &DepthImage,
    registration: &Registration,
    color_camera: &PinholeCamera,
) -> DepthImage {
    let (w, h) = (color_camera.width as usize, color_camera.height as usize);
    let mut out = vec![f32::INFINITY; w * h];
    let dcam = &registration.depth_camera;
    let project = |u: f64, v: f64, z: f64| -> Option<(f64, f64, f64)> {
        let p = registration.color_from_depth * dcam.backproject(u, v, z);
        (p.z > 0.0).then(|| {
            (
                color_camera.fx * p.x / p.z + color_camera.cx,
                color_camera.fy * p.y / p.z + color_camera.cy,
                p.z,
            )
        })
    };
    for v in 0..depth.height {
        for u in 0..depth.width {
            let z = depth.get(u, v) as f64;
            if z <= 0.0 || !z.is_finite() {
                continue;
            }
            let (u, v) = (u as f64, v as f64);
            let (Some(a), Some(b)) = (project(u - 0.5, v - 0.5, z), project(u + 0.5, v + 0.5, z))
            else {
                continue;
            };
            let zc = (registration.color_from_depth * dcam.backproject(u, v, z)).z;
            if zc <= 0.0 {
                continue;
            }
            let (u0, u1) = (a.0.min(b.0), a.0.max(b.0));
            let (v0, v1) = (a.1.min(b.1), a.1.max(b.1));
            if u1 - u0 > MAX_FOOTPRINT_PIXELS || v1 - v0 > MAX_FOOTPRINT_PIXELS {
                continue;
            }
            // Pixel centres inside the footprint; at least the one nearest its centre.
            let range = |lo: f64, hi: f64, n: usize| -> Option<(usize, usize)> {
                let first = lo.ceil().max(0.0);
                let last = hi.floor().min(n as f64 - 1.0);
                if first <= last {
                    Some((first as usize, last as usize))
                } else {
                    let mid = ((lo + hi) / 2.0).round();
                    (mid >= 0.0 && mid < n as f64).then_some((mid as usize, mid as usize))
                }
            };
            let (Some((cu0, cu1)), Some((cv0, cv1))) = (range(u0, u1, w), range(v0, v1, h)) else {
                continue;
            };
            let zc = zc as f32;
            for row in out.chunks_exact_mut(w).take(cv1 + 1).skip(cv0) {
                for px in row.iter_mut().take(cu1 + 1).skip(cu0) {
                    if zc < *px {
                        *px = zc;
                    }
                }
            }
        }
    }
    DepthImage {
        width: color_camera.width,
        height: color_camera.height,
        data: out
            .into_iter()
            .map(|z| if z.is_finite() { z } else { 0.0 })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Isometry3;

    #[test]
    fn identity_registration_keeps_depth_and_a_baseline_shifts_it() {
        let cam = PinholeCamera::new(40, 30, 40.0, 40.0, 19.5, 14.5);
        let mut depth = DepthImage::zeros(40, 30);
        for v in 10..20 {
            for u in 10..20 {
                depth.data[v * 40 + u] = 1.0;
            }
        }
        let same = Registration {
            depth_camera: cam,
            color_from_depth: Isometry3::identity(),
        };
        assert_eq!(register_depth(&depth, &same, &cam).data, depth.data);
        // The color camera 5 cm to the right of the depth camera (x right): the square moves 2 pixels left.
        let shifted = Registration {
            depth_camera: cam,
            color_from_depth: Isometry3::translation(-0.05, 0.0, 0.0),
        };
        let out = register_depth(&depth, &shifted, &cam);
        assert_eq!(out.get(8, 15), 1.0);
        assert_eq!(out.get(17, 15), 1.0);
        assert_eq!(out.get(18, 15), 0.0);
    }
}
