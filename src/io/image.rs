//! Image buffers of a frame and their PNG encodings.

use std::path::Path;

use super::SequenceError;

/// A depth image in metres, row-major; 0 marks an invalid pixel (readers turn NaN and out-of-range values
/// into 0).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width × height` depths, metres.
    pub data: Vec<f32>,
}

impl DepthImage {
    /// An all-invalid depth image.
    pub fn zeros(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![0.0; width as usize * height as usize],
        }
    }

    /// Depth at column `u`, row `v`, metres (0 = invalid). Panics if out of bounds.
    #[inline]
    pub fn get(&self, u: u32, v: u32) -> f32 {
        self.data[v as usize * self.width as usize + u as usize]
    }

    /// Number of valid (positive, finite) pixels.
    pub fn valid_count(&self) -> usize {
        self.data
            .iter()
            .filter(|d| **d > 0.0 && d.is_finite())
            .count()
    }

    /// Smallest and largest valid depth, metres; `None` if no pixel is valid.
    pub fn range(&self) -> Option<(f32, f32)> {
        self.data
            .iter()
            .filter(|d| **d > 0.0 && d.is_finite())
            .fold(None, |acc, &d| match acc {
                None => Some((d, d)),
                Some((lo, hi)) => Some((lo.min(d), hi.max(d))),
            })
    }

    /// Reads a 16-bit PNG with `units_per_metre` depth units per metre (0 = invalid).
    pub fn read_png(path: &Path, units_per_metre: f64) -> Result<Self, SequenceError> {
        let img = image::open(path)
            .map_err(|e| SequenceError::bad_file(path, format!("cannot decode image: {e}")))?;
        Self::from_decoded(img, units_per_metre).map_err(|e| SequenceError::bad_file(path, e))
    }

    /// A decoded 16-bit single-channel image of `units_per_metre` depth units per metre (0 = invalid);
    /// other pixel types are an error.
    pub(crate) fn from_decoded(
        img: image::DynamicImage,
        units_per_metre: f64,
    ) -> Result<Self, String> {
        let img = match img {
            image::DynamicImage::ImageLuma16(g) => g,
            other => {
                return Err(format!(
                    "depth must be a 16-bit single-channel PNG, found {:?}",
                    other.color()
                ));
            }
        };
        let (width, height) = img.dimensions();
        let scale = 1.0 / units_per_metre;
        let data = img
            .into_raw()
            .into_iter()
            .map(|v| (v as f64 * scale) as f32)
            .collect();
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Writes a 16-bit PNG with `units_per_metre` depth units per metre; values that do not fit in 16 bits
    /// are written as 0 (invalid).
    pub fn write_png(&self, path: &Path, units_per_metre: f64) -> Result<(), SequenceError> {
        let raw: Vec<u16> = self
            .data
            .iter()
            .map(|&d| {
                let v = (d as f64 * units_per_metre).round();
                if d > 0.0 && v.is_finite() && v <= u16::MAX as f64 {
                    v as u16
                } else {
                    0
                }
            })
            .collect();
        let buf = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(self.width, self.height, raw)
            .ok_or_else(|| {
                SequenceError::bad_file(path, "depth buffer size does not match its dimensions")
            })?;
        write_atomically(path, |tmp| {
            buf.save_with_format(tmp, image::ImageFormat::Png)
        })
    }
}

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct ColorImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width × height × 3` bytes, RGB.
    pub data: Vec<u8>,
}

impl ColorImage {
    /// RGB at column `u`, row `v`. Panics if out of bounds.
    #[inline]
    pub fn get(&self, u: u32, v: u32) -> [u8; 3] {
        let i = 3 * (v as usize * self.width as usize + u as usize);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Reads any 8-bit PNG or JPEG and converts it to RGB.
    pub fn read(path: &Path) -> Result<Self, SequenceError> {
        let img = image::open(path)
            .map_err(|e| SequenceError::bad_file(path, format!("cannot decode image: {e}")))?;
        Ok(Self::from_decoded(&img))
    }

    /// A decoded image of any pixel type as RGB8 (alpha dropped, gray replicated).
    pub(crate) fn from_decoded(img: &image::DynamicImage) -> Self {
        let rgb = img.to_rgb8();
        let (width, height) = rgb.dimensions();
        Self {
            width,
            height,
            data: rgb.into_raw(),
        }
    }

    /// Writes an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), SequenceError> {
        let buf = image::RgbImage::from_raw(self.width, self.height, self.data.clone())
            .ok_or_else(|| {
                SequenceError::bad_file(path, "color buffer size does not match its dimensions")
            })?;
        write_atomically(path, |tmp| {
            buf.save_with_format(tmp, image::ImageFormat::Png)
        })
    }
}

/// A 16-bit instance label image, row-major; 0 = background.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width × height` labels.
    pub data: Vec<u16>,
}

impl LabelImage {
    /// Label at column `u`, row `v`. Panics if out of bounds.
    #[inline]
    pub fn get(&self, u: u32, v: u32) -> u16 {
        self.data[v as usize * self.width as usize + u as usize]
    }

    /// Reads a 16-bit (or 8-bit) single-channel PNG of labels.
    pub fn read_png(path: &Path) -> Result<Self, SequenceError> {
        let img = image::open(path)
            .map_err(|e| SequenceError::bad_file(path, format!("cannot decode image: {e}")))?;
        Self::from_decoded(img).map_err(|e| SequenceError::bad_file(path, e))
    }

    /// A decoded 16- or 8-bit single-channel image of labels; other pixel types are an error.
    pub(crate) fn from_decoded(img: image::DynamicImage) -> Result<Self, String> {
        let labels = match img {
            image::DynamicImage::ImageLuma16(g) => g,
            image::DynamicImage::ImageLuma8(_) => img.to_luma16_raw_labels(),
            other => {
                return Err(format!(
                    "mask must be a single-channel PNG of labels, found {:?}",
                    other.color()
                ));
            }
        };
        let (width, height) = labels.dimensions();
        Ok(Self {
            width,
            height,
            data: labels.into_raw(),
        })
    }

    /// Writes a 16-bit single-channel PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), SequenceError> {
        let buf = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(
            self.width,
            self.height,
            self.data.clone(),
        )
        .ok_or_else(|| {
            SequenceError::bad_file(path, "mask buffer size does not match its dimensions")
        })?;
        write_atomically(path, |tmp| {
            buf.save_with_format(tmp, image::ImageFormat::Png)
        })
    }

    /// Labels present (excluding background), ascending.
    pub fn labels(&self) -> Vec<u16> {
        let mut seen = std::collections::BTreeSet::new();
        for &l in &self.data {
            if l != 0 {
                seen.insert(l);
            }
        }
        seen.into_iter().collect()
    }
}

/// Widening of 8-bit label images: keeps label values (not the 0..65535 intensity rescale of `to_luma16`).
trait RawLabels {
    fn to_luma16_raw_labels(&self) -> image::ImageBuffer<image::Luma<u16>, Vec<u16>>;
}

impl RawLabels for image::DynamicImage {
    fn to_luma16_raw_labels(&self) -> image::ImageBuffer<image::Luma<u16>, Vec<u16>> {
        let g8 = self.to_luma8();
        let (w, h) = g8.dimensions();
        let raw = g8.into_raw().into_iter().map(u16::from).collect();
        image::ImageBuffer::from_raw(w, h, raw).unwrap_or_else(|| image::ImageBuffer::new(w, h))
    }
}

/// Writes a file through a temporary sibling and renames it into place, so a reader never sees a partial file.
pub fn write_atomically<E: std::fmt::Display>(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), SequenceError> {
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{file_name}.partial.{}", std::process::id()));
    // The image crate picks the codec from the extension, so keep it on the temporary name.
    let tmp = match path.extension() {
        Some(ext) => tmp.with_extension(format!("partial.{}", ext.to_string_lossy())),
        None => tmp,
    };
    if let Err(e) = write(&tmp) {
        let _ = std::fs::remove_file(&tmp);
        return Err(SequenceError::bad_file(path, format!("cannot write: {e}")));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        SequenceError::io("rename into", path, e)
    })
}

/// Back-projects every valid pixel of a depth image (metres, 0 = invalid) that passes `keep(u, v)` to camera
/// frame points (OpenCV optical, metres), in row-major order.
pub fn backproject_depth(
    camera: &crate::geometry::PinholeCamera,
    depth: &DepthImage,
    mut keep: impl FnMut(u32, u32) -> bool,
) -> Vec<nalgebra::Point3<f64>> {
    backproject_depth_pixels(camera, depth, |u, v, _| keep(u, v))
        .into_iter()
        .map(|(p, _)| p)
        .collect()
}

/// [`backproject_depth`] with each point's pixel `(u, v)`, and `keep(u, v, depth_m)` also seeing the
/// depth (e.g. for a far-field cut).
pub fn backproject_depth_pixels(
    camera: &crate::geometry::PinholeCamera,
    depth: &DepthImage,
    mut keep: impl FnMut(u32, u32, f32) -> bool,
) -> Vec<(nalgebra::Point3<f64>, (u32, u32))> {
    let mut points = Vec::new();
    for v in 0..depth.height {
        for u in 0..depth.width {
            let z = depth.get(u, v);
            if z > 0.0 && keep(u, v, z) {
                points.push((camera.backproject(u as f64, v as f64, z as f64), (u, v)));
            }
        }
    }
    points
}
