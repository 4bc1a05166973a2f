//! Pinhole camera in the OpenCV optical frame (x right, y down, z forward).

use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

/// Longest accepted image side, pixels: larger images are certainly a corrupt header, and the per-pixel
/// buffers of such an image would not fit in memory.
pub const MAX_IMAGE_SIDE: u32 = 16_384;
/// Smallest accepted focal length as a multiple of the longer image side (a field of view of about 160°;
/// wider lenses are not pinhole cameras).
pub const MIN_FOCAL_PER_SIDE: f64 = 0.09;
/// Largest accepted focal length as a multiple of the longer image side (a field of view of about 0.6°).
pub const MAX_FOCAL_PER_SIDE: f64 = 100.0;

/// Pinhole intrinsics in pixels, OpenCV/ROS convention: the centre of pixel (column `u`, row `v`) has image
/// coordinates `(u, v)`, so `cx`, `cy` are the principal point in that convention (ROS `CameraInfo.k`).
///
/// The original SDFEst networks use `pixel_center = 0.5` cameras: their `cx = 320` for 640 pixels equals
/// `cx = 319.5` here.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PinholeCamera {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel-centre convention, see type docs).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl PinholeCamera {
    /// A camera from intrinsics.
    pub fn new(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        }
    }

    /// Whether every intrinsic is finite and the focal lengths and size are positive: what the projection
    /// maths needs. Inputs from files are held to the stricter [`PinholeCamera::validate`].
    pub fn is_valid(&self) -> bool {
        self.width > 0
            && self.height > 0
            && self.fx.is_finite()
            && self.fy.is_finite()
            && self.cx.is_finite()
            && self.cy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
    }

    /// Checks that the intrinsics describe a plausible pinhole image, naming the field at fault:
    /// - width and height in 1..=[`MAX_IMAGE_SIDE`] pixels;
    /// - `fx`, `fy` finite, within [`MIN_FOCAL_PER_SIDE`]..=[`MAX_FOCAL_PER_SIDE`] times the longer image
    ///   side (a field of view between about 0.6° and 160°);
    /// - the principal point (`cx`, `cy`) inside the image, pixel-centre convention: `-0.5..=width-0.5`.
    pub fn validate(&self) -> Result<(), String> {
        for (name, side) in [("width", self.width), ("height", self.height)] {
            if side == 0 || side > MAX_IMAGE_SIDE {
                return Err(format!(
                    "{name} = {side} pixels is outside 1..={MAX_IMAGE_SIDE}"
                ));
            }
        }
        let longer = f64::from(self.width.max(self.height));
        let (lo, hi) = (MIN_FOCAL_PER_SIDE * longer, MAX_FOCAL_PER_SIDE * longer);
        for (name, f) in [("fx", self.fx), ("fy", self.fy)] {
            if !(f.is_finite() && (lo..=hi).contains(&f)) {
                return Err(format!(
                    "{name} = {f} pixels is not a plausible focal length for a {}x{} image (expected {lo:.1}..={hi:.0})",
                    self.width, self.height
                ));
            }
        }
        for (name, c, side) in [("cx", self.cx, self.width), ("cy", self.cy, self.height)] {
            let max = f64::from(side) - 0.5;
            if !(c.is_finite() && (-0.5..=max).contains(&c)) {
                return Err(format!(
                    "{name} = {c} pixels puts the principal point outside the image (expected -0.5..={max})"
                ));
            }
        }
        Ok(())
    }

    /// Number of pixels.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Back-projects pixel (column `u`, row `v`, pixel centres at integers) with depth `z` metres to a
    /// point in the camera frame (OpenCV optical, metres).
    #[inline]
    pub fn backproject(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        Point3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }

    /// Projects a camera-frame point (OpenCV optical, metres) to image coordinates (column, row; pixel
    /// centres at integers). `None` for points at or behind the camera plane.
    #[inline]
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        Some(Point2::new(
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
        ))
    }

    /// Unit-free ray direction through the centre of pixel (`u`, `v`), with z = 1 (camera frame).
    #[inline]
    pub fn ray(&self, u: f64, v: f64) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// The same camera for an image scaled by `factor` (e.g. 0.5 for half resolution).
    pub fn scaled(&self, factor: f64) -> Self {
        Self {
            width: ((self.width as f64) * factor).round() as u32,
            height: ((self.height as f64) * factor).round() as u32,
            fx: self.fx * factor,
            fy: self.fy * factor,
            cx: (self.cx + 0.5) * factor - 0.5,
            cy: (self.cy + 0.5) * factor - 0.5,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_backproject() {
        let cam = PinholeCamera::new(640, 480, 525.0, 520.0, 319.5, 239.5);
        let p = cam.backproject(100.0, 300.0, 1.25);
        let uv = cam.project(&p).unwrap();
        assert!((uv.x - 100.0).abs() < 1e-9 && (uv.y - 300.0).abs() < 1e-9);
        assert!((p.z - 1.25).abs() < 1e-12);
        assert!(cam.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn scaled_camera_keeps_pixel_centres() {
        let cam = PinholeCamera::new(640, 480, 500.0, 500.0, 319.5, 239.5);
        let half = cam.scaled(0.5);
        assert_eq!((half.width, half.height), (320, 240));
        assert!((half.cx - 159.5).abs() < 1e-12);
    }
}
