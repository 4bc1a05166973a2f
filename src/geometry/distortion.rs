//! Lens distortion models of ROS `CameraInfo` (OpenCV's formulas) and the undistortion of images to the
//! pinhole model of the same intrinsics.
//!
//! Coordinates are normalized image coordinates in the OpenCV optical frame (`x = X/Z`, `y = Y/Z`). Images
//! are undistorted by nearest-neighbour lookup: depth is never interpolated across an edge (which would
//! invent surfaces between foreground and background), and labels stay labels.

use super::camera::PinholeCamera;

/// Coefficients smaller than this in magnitude count as zero (a calibration file's "no distortion").
const NEGLIGIBLE_COEFFICIENT: f64 = 1e-12;

/// A lens distortion model with its coefficients.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Distortion {
    /// No distortion (an ideal pinhole, or all coefficients zero).
    None,
    /// `plumb_bob`: OpenCV's 5-parameter model, ROS order `[k1, k2, p1, p2, k3]`.
    PlumbBob {
        /// Radial `k1, k2, k3`.
        k: [f64; 3],
        /// Tangential `p1, p2`.
        p: [f64; 2],
    },
    /// `rational_polynomial`: OpenCV's 8-parameter model, ROS order `[k1, k2, p1, p2, k3, k4, k5, k6]`.
    RationalPolynomial {
        /// Radial numerator `k1, k2, k3` and denominator `k4, k5, k6`.
        k: [f64; 6],
        /// Tangential `p1, p2`.
        p: [f64; 2],
    },
    /// `equidistant`: OpenCV's fisheye model `[k1, k2, k3, k4]`.
    Equidistant {
        /// `k1..k4`.
        k: [f64; 4],
    },
}

impl Distortion {
    /// The model of a `CameraInfo`'s `distortion_model` and `d`. All-zero coefficients give
    /// [`Distortion::None`] whatever the model's name; a model this crate does not know, with non-zero
    /// coefficients, is an error naming it (never silently ignored).
    pub fn from_camera_info(model: &str, d: &[f64]) -> Result<Self, String> {
        if d.iter().all(|c| c.abs() < NEGLIGIBLE_COEFFICIENT) {
            return Ok(Distortion::None);
        }
        if let Some(c) = d.iter().find(|c| !c.is_finite()) {
            return Err(format!("distortion coefficient {c} is not finite"));
        }
        // Trailing zeros say nothing (drivers pad `d` to 8 or 14 entries): the model is read without them.
        let used = d
            .iter()
            .rposition(|c| c.abs() >= NEGLIGIBLE_COEFFICIENT)
            .map_or(0, |i| i + 1);
        let d = &d[..used];
        let at = |i: usize| d.get(i).copied().unwrap_or(0.0);
        match model {
            "plumb_bob" if d.len() <= 5 => Ok(Distortion::PlumbBob {
                k: [at(0), at(1), at(4)],
                p: [at(2), at(3)],
            }),
            // Some drivers write plumb_bob with 8 coefficients: that is OpenCV's rational model.
            "plumb_bob" | "rational_polynomial" if d.len() <= 8 => {
                Ok(Distortion::RationalPolynomial {
                    k: [at(0), at(1), at(4), at(5), at(6), at(7)],
                    p: [at(2), at(3)],
                })
            }
            "equidistant" | "fisheye" if d.len() <= 4 => Ok(Distortion::Equidistant {
                k: [at(0), at(1), at(2), at(3)],
            }),
            _ => Err(format!(
                "distortion model '{model}' with {} non-zero coefficients is not supported (plumb_bob, \
                 rational_polynomial and equidistant are); rectify the images first",
                d.iter()
                    .filter(|c| c.abs() >= NEGLIGIBLE_COEFFICIENT)
                    .count()
            )),
        }
    }

    /// Whether the model distorts at all.
    pub fn is_none(&self) -> bool {
        matches!(self, Distortion::None)
    }

    /// The distorted normalized coordinates of the undistorted `(x, y)` (OpenCV's `projectPoints`).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let tangential = |p: [f64; 2]| {
            (
                2.0 * p[0] * x * y + p[1] * (r2 + 2.0 * x * x),
                p[0] * (r2 + 2.0 * y * y) + 2.0 * p[1] * x * y,
            )
        };
        match *self {
            Distortion::None => (x, y),
            Distortion::PlumbBob { k, p } => {
                let radial = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]));
                let (tx, ty) = tangential(p);
                (x * radial + tx, y * radial + ty)
            }
            Distortion::RationalPolynomial { k, p } => {
                let radial = (1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2])))
                    / (1.0 + r2 * (k[3] + r2 * (k[4] + r2 * k[5])));
                let (tx, ty) = tangential(p);
                (x * radial + tx, y * radial + ty)
            }
            Distortion::Equidistant { k } => {
                let r = r2.sqrt();
                if r < 1e-12 {
                    return (x, y);
                }
                let theta = r.atan();
                let t2 = theta * theta;
                let theta_d = theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))));
                (x * theta_d / r, y * theta_d / r)
            }
        }
    }
}

/// A lookup table that undistorts images of one camera to the pinhole model of the same intrinsics and
/// size: for each output pixel, the row-major index of the input pixel nearest to where it was imaged, or
/// `None` where that lies outside the image.
#[derive(Debug, Clone, PartialEq)]
pub struct Undistortion {
    /// The camera (its intrinsics are kept; only the distortion is removed).
    pub camera: PinholeCamera,
    source: Vec<Option<u32>>,
}

impl Undistortion {
    /// The table of `camera` with `distortion`.
    pub fn new(camera: &PinholeCamera, distortion: &Distortion) -> Self {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut source = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let x = (u as f64 - camera.cx) / camera.fx;
                let y = (v as f64 - camera.cy) / camera.fy;
                let (xd, yd) = distortion.distort(x, y);
                let us = (camera.fx * xd + camera.cx).round();
                let vs = (camera.fy * yd + camera.cy).round();
                let inside = us >= 0.0 && vs >= 0.0 && us < w as f64 && vs < h as f64;
                source.push(inside.then(|| (vs as usize * w + us as usize) as u32));
            }
        }
        Self {
            camera: *camera,
            source,
        }
    }

    /// Undistorts a row-major image of the camera's size, `fill` where nothing was imaged; `None` when
    /// `data` has another size.
    pub fn apply<T: Copy>(&self, data: &[T], fill: T) -> Option<Vec<T>> {
        if data.len() != self.source.len() {
            return None;
        }
        Some(
            self.source
                .iter()
                .map(|s| {
                    s.and_then(|i| data.get(i as usize).copied())
                        .unwrap_or(fill)
                })
                .collect(),
        )
    }

    /// Undistorts an interleaved image of `channels` values per pixel (RGB: 3).
    pub fn apply_interleaved<T: Copy>(
        &self,
        data: &[T],
        channels: usize,
        fill: T,
    ) -> Option<Vec<T>> {
        if data.len() != self.source.len() * channels {
            return None;
        }
        let mut out = Vec::with_capacity(data.len());
        for s in &self.source {
            match s {
                Some(i) => {
                    let at = *i as usize * channels;
                    out.extend_from_slice(data.get(at..at + channels)?);
                }
                None => out.extend(std::iter::repeat_n(fill, channels)),
            }
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_coefficients_are_no_distortion_and_unknown_models_are_errors() {
        assert_eq!(
            Distortion::from_camera_info("plumb_bob", &[0.0; 5]).unwrap(),
            Distortion::None
        );
        assert_eq!(
            Distortion::from_camera_info("", &[]).unwrap(),
            Distortion::None
        );
        let e = Distortion::from_camera_info("kannala_brandt", &[0.1, 0.0]).unwrap_err();
        assert!(e.contains("kannala_brandt"), "{e}");
        assert!(Distortion::from_camera_info("plumb_bob", &[f64::NAN, 0.0]).is_err());
        // A 14-entry rational model whose tilt and thin-prism terms are zero is the 8-entry one.
        let mut d = vec![0.1, -0.02, 0.001, 0.0, 0.003, 0.05, 0.0, 0.01];
        let eight = Distortion::from_camera_info("rational_polynomial", &d).unwrap();
        d.extend([0.0; 6]);
        assert_eq!(
            Distortion::from_camera_info("rational_polynomial", &d).unwrap(),
            eight
        );
    }

    #[test]
    fn identity_table_without_distortion() {
        let cam = PinholeCamera::new(8, 6, 10.0, 10.0, 3.5, 2.5);
        let table = Undistortion::new(&cam, &Distortion::None);
        let data: Vec<u16> = (0..48).collect();
        assert_eq!(table.apply(&data, 0).unwrap(), data);
        assert!(table.apply(&data[..47], 0).is_none());
    }
}
