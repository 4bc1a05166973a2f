//! Conversion between `sensor_msgs/msg/Image` messages and the frame's image buffers.

use std::borrow::Cow;

use super::messages::{Header, ImageMsg};
use crate::io::{ColorImage, DepthImage, LabelImage};

/// Depth units of `16UC1` images per metre (millimetres, the ROS convention).
pub const DEPTH_16UC1_UNITS_PER_METRE: f64 = 1000.0;

/// What an image topic carries, which decides the encodings accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageRole {
    /// Depth: `16UC1`/`mono16` millimetres or `32FC1` metres.
    Depth,
    /// Color: `rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`.
    Color,
    /// Instance labels: `mono16`/`16UC1` (or 8-bit `mono8`/`8UC1`), 0 = background.
    Labels,
}

/// A pixel encoding this crate decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelEncoding {
    /// Unsigned 16-bit, one channel (`16UC1`, `mono16`).
    U16,
    /// 32-bit float, one channel (`32FC1`).
    F32,
    /// Unsigned 8-bit, one channel (`mono8`, `8UC1`).
    U8,
    /// RGB, 8 bits each.
    Rgb8,
    /// BGR, 8 bits each.
    Bgr8,
    /// RGBA, 8 bits each.
    Rgba8,
    /// BGRA, 8 bits each.
    Bgra8,
}

impl PixelEncoding {
    /// Bytes per pixel.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelEncoding::U8 => 1,
            PixelEncoding::U16 => 2,
            PixelEncoding::Rgb8 | PixelEncoding::Bgr8 => 3,
            PixelEncoding::F32 | PixelEncoding::Rgba8 | PixelEncoding::Bgra8 => 4,
        }
    }

    /// The encoding named `name` if `role` accepts it.
    pub fn for_role(name: &str, role: ImageRole) -> Option<Self> {
        let e = match name.to_ascii_lowercase().as_str() {
            "16uc1" | "mono16" => PixelEncoding::U16,
            "32fc1" => PixelEncoding::F32,
            "mono8" | "8uc1" => PixelEncoding::U8,
            "rgb8" => PixelEncoding::Rgb8,
            "bgr8" => PixelEncoding::Bgr8,
            "rgba8" => PixelEncoding::Rgba8,
            "bgra8" => PixelEncoding::Bgra8,
            _ => return None,
        };
        let ok = match role {
            ImageRole::Depth => matches!(e, PixelEncoding::U16 | PixelEncoding::F32),
            ImageRole::Color => {
                matches!(
                    e,
                    PixelEncoding::Rgb8
                        | PixelEncoding::Bgr8
                        | PixelEncoding::Rgba8
                        | PixelEncoding::Bgra8
                ) || (e == PixelEncoding::U8 && name.eq_ignore_ascii_case("mono8"))
            }
            ImageRole::Labels => matches!(e, PixelEncoding::U16 | PixelEncoding::U8),
        };
        ok.then_some(e)
    }
}

/// Why an image message cannot be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    /// The encoding is not one the role accepts.
    #[error("{0}")]
    Encoding(String),
    /// Size, step and data length disagree.
    #[error("{0}")]
    Layout(String),
}

/// Checks the encoding and the `width`/`height`/`step`/data length of an image for `role`.
pub fn check_image(msg: &ImageMsg<'_>, role: ImageRole) -> Result<PixelEncoding, ImageError> {
    let encoding = PixelEncoding::for_role(&msg.encoding, role)
        .ok_or_else(|| ImageError::Encoding(msg.encoding.clone()))?;
    if msg.width == 0 || msg.height == 0 {
        return Err(ImageError::Layout(format!(
            "empty image ({}x{})",
            msg.width, msg.height
        )));
    }
    let row_bytes = msg.width as u64 * encoding.bytes_per_pixel() as u64;
    if (msg.step as u64) < row_bytes {
        return Err(ImageError::Layout(format!(
            "step {} is less than width {} x {} bytes per pixel ({})",
            msg.step,
            msg.width,
            encoding.bytes_per_pixel(),
            msg.encoding
        )));
    }
    let needed = msg.step as u64 * msg.height as u64;
    if needed > msg.data.len() as u64 {
        return Err(ImageError::Layout(format!(
            "step {} x height {} = {} bytes but the data has {}",
            msg.step,
            msg.height,
            needed,
            msg.data.len()
        )));
    }
    Ok(encoding)
}

/// The pixel bytes of each row, without padding.
fn rows<'m>(msg: &'m ImageMsg<'_>, encoding: PixelEncoding) -> impl Iterator<Item = &'m [u8]> + 'm {
    let row_bytes = msg.width as usize * encoding.bytes_per_pixel();
    let step = msg.step as usize;
    // check_image guarantees step >= row_bytes and step * height <= data.len().
    msg.data
        .chunks(step.max(1))
        .take(msg.height as usize)
        .map(move |r| r.get(..row_bytes).unwrap_or(&[]))
}

fn u16_values<'m>(msg: &'m ImageMsg<'_>) -> impl Iterator<Item = u16> + 'm {
    let big = msg.is_bigendian != 0;
    rows(msg, PixelEncoding::U16).flat_map(move |r| {
        r.chunks_exact(2).map(move |b| {
            if big {
                u16::from_be_bytes([b[0], b[1]])
            } else {
                u16::from_le_bytes([b[0], b[1]])
            }
        })
    })
}

/// Decodes a depth image (`16UC1`/`mono16` millimetres or `32FC1` metres) to metres; invalid pixels
/// (0, NaN, infinite, negative) become 0.
pub fn decode_depth(msg: &ImageMsg<'_>) -> Result<DepthImage, ImageError> {
    let encoding = check_image(msg, ImageRole::Depth)?;
    let scale = 1.0 / DEPTH_16UC1_UNITS_PER_METRE;
    let data: Vec<f32> = match encoding {
        PixelEncoding::U16 => u16_values(msg).map(|v| (v as f64 * scale) as f32).collect(),
        _ => {
            let big = msg.is_bigendian != 0;
            rows(msg, encoding)
                .flat_map(|r| {
                    r.chunks_exact(4).map(move |b| {
                        let b = [b[0], b[1], b[2], b[3]];
                        let d = if big {
                            f32::from_be_bytes(b)
                        } else {
                            f32::from_le_bytes(b)
                        };
                        if d.is_finite() && d > 0.0 { d } else { 0.0 }
                    })
                })
                .collect()
        }
    };
    Ok(DepthImage {
        width: msg.width,
        height: msg.height,
        data,
    })
}

/// Decodes a color image to RGB8 (alpha dropped, `mono8` replicated).
pub fn decode_color(msg: &ImageMsg<'_>) -> Result<ColorImage, ImageError> {
    let encoding = check_image(msg, ImageRole::Color)?;
    let mut data = Vec::with_capacity(msg.width as usize * msg.height as usize * 3);
    for row in rows(msg, encoding) {
        match encoding {
            PixelEncoding::Rgb8 => data.extend_from_slice(row),
            PixelEncoding::Bgr8 => row
                .chunks_exact(3)
                .for_each(|p| data.extend_from_slice(&[p[2], p[1], p[0]])),
            PixelEncoding::Rgba8 => row
                .chunks_exact(4)
                .for_each(|p| data.extend_from_slice(&[p[0], p[1], p[2]])),
            PixelEncoding::Bgra8 => row
                .chunks_exact(4)
                .for_each(|p| data.extend_from_slice(&[p[2], p[1], p[0]])),
            _ => row.iter().for_each(|&g| data.extend_from_slice(&[g, g, g])),
        }
    }
    Ok(ColorImage {
        width: msg.width,
        height: msg.height,
        data,
    })
}

/// Decodes an instance label image (16- or 8-bit, 0 = background).
pub fn decode_labels(msg: &ImageMsg<'_>) -> Result<LabelImage, ImageError> {
    let encoding = check_image(msg, ImageRole::Labels)?;
    let data = match encoding {
        PixelEncoding::U16 => u16_values(msg).collect(),
        _ => rows(msg, encoding)
            .flat_map(|r| r.iter().map(|&v| u16::from(v)))
            .collect(),
    };
    Ok(LabelImage {
        width: msg.width,
        height: msg.height,
        data,
    })
}

/// How depth is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DepthEncoding {
    /// `16UC1` millimetres (rounded; 0 = invalid, depths beyond 65.535 m become 0). What most RGB-D drivers
    /// publish.
    #[default]
    Millimetres16,
    /// `32FC1` metres (NaN = invalid).
    Metres32,
}

/// A `16UC1` (millimetres) or `32FC1` (metres) image message of a depth image (metres, 0 = invalid).
pub fn encode_depth(
    depth: &DepthImage,
    header: Header,
    encoding: DepthEncoding,
) -> ImageMsg<'static> {
    let (name, bytes_per_pixel, data): (&str, u32, Vec<u8>) = match encoding {
        DepthEncoding::Millimetres16 => (
            "16UC1",
            2,
            depth
                .data
                .iter()
                .flat_map(|&d| {
                    let v = (d as f64 * DEPTH_16UC1_UNITS_PER_METRE).round();
                    let mm = if d > 0.0 && v.is_finite() && v <= u16::MAX as f64 {
                        v as u16
                    } else {
                        0
                    };
                    mm.to_le_bytes()
                })
                .collect(),
        ),
        DepthEncoding::Metres32 => (
            "32FC1",
            4,
            depth
                .data
                .iter()
                .flat_map(|&d| {
                    (if d > 0.0 && d.is_finite() {
                        d
                    } else {
                        f32::NAN
                    })
                    .to_le_bytes()
                })
                .collect(),
        ),
    };
    ImageMsg {
        header,
        height: depth.height,
        width: depth.width,
        encoding: name.into(),
        is_bigendian: 0,
        step: depth.width.saturating_mul(bytes_per_pixel),
        data: Cow::Owned(data),
    }
}

/// An `rgb8` image message.
pub fn encode_color(color: &ColorImage, header: Header) -> ImageMsg<'static> {
    ImageMsg {
        header,
        height: color.height,
        width: color.width,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: color.width.saturating_mul(3),
        data: Cow::Owned(color.data.clone()),
    }
}

/// A `mono16` label image message.
pub fn encode_labels(labels: &LabelImage, header: Header) -> ImageMsg<'static> {
    ImageMsg {
        header,
        height: labels.height,
        width: labels.width,
        encoding: "mono16".into(),
        is_bigendian: 0,
        step: labels.width.saturating_mul(2),
        data: Cow::Owned(labels.data.iter().flat_map(|v| v.to_le_bytes()).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(
        encoding: &str,
        width: u32,
        height: u32,
        step: u32,
        big: bool,
        data: Vec<u8>,
    ) -> ImageMsg<'static> {
        ImageMsg {
            header: Header::default(),
            height,
            width,
            encoding: encoding.into(),
            is_bigendian: u8::from(big),
            step,
            data: Cow::Owned(data),
        }
    }

    #[test]
    fn depth_16uc1_with_padding_and_big_endian() {
        // 2x2, step 6 (2 bytes padding per row), big-endian.
        let data = vec![
            0x03, 0xE8, 0x00, 0x00, 0xFF, 0xFF, 0x07, 0xD0, 0x00, 0x01, 0xAA, 0xAA,
        ];
        let d = decode_depth(&msg("16UC1", 2, 2, 6, true, data)).unwrap();
        assert_eq!(d.data, vec![1.0, 0.0, 2.0, 0.001]);
    }

    #[test]
    fn depth_32fc1_invalid_values() {
        let vals = [1.5f32, f32::NAN, f32::INFINITY, -1.0];
        let data = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let d = decode_depth(&msg("32FC1", 4, 1, 16, false, data)).unwrap();
        assert_eq!(d.data, vec![1.5, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn color_orders() {
        let bgr = decode_color(&msg("bgr8", 1, 1, 3, false, vec![1, 2, 3])).unwrap();
        assert_eq!(bgr.data, vec![3, 2, 1]);
        let bgra = decode_color(&msg("bgra8", 1, 1, 4, false, vec![1, 2, 3, 4])).unwrap();
        assert_eq!(bgra.data, vec![3, 2, 1]);
        let rgba = decode_color(&msg("rgba8", 1, 1, 4, false, vec![1, 2, 3, 4])).unwrap();
        assert_eq!(rgba.data, vec![1, 2, 3]);
        let mono = decode_color(&msg("mono8", 1, 1, 1, false, vec![9])).unwrap();
        assert_eq!(mono.data, vec![9, 9, 9]);
    }

    #[test]
    fn layout_errors() {
        let short_step = msg("16UC1", 4, 1, 6, false, vec![0; 8]);
        assert!(matches!(
            decode_depth(&short_step),
            Err(ImageError::Layout(_))
        ));
        let short_data = msg("16UC1", 4, 2, 8, false, vec![0; 15]);
        assert!(matches!(
            decode_depth(&short_data),
            Err(ImageError::Layout(_))
        ));
        let unknown = msg("yuv422", 1, 1, 2, false, vec![0; 2]);
        assert!(matches!(
            decode_depth(&unknown),
            Err(ImageError::Encoding(_))
        ));
        assert!(matches!(
            decode_color(&msg("16UC1", 1, 1, 2, false, vec![0; 2])),
            Err(ImageError::Encoding(_))
        ));
    }

    #[test]
    fn encode_decode_round_trip() {
        let depth = DepthImage {
            width: 2,
            height: 1,
            data: vec![1.234, 0.0],
        };
        let back = decode_depth(&encode_depth(
            &depth,
            Header::default(),
            DepthEncoding::Millimetres16,
        ))
        .unwrap();
        assert_eq!(back.data, vec![(1234.0f64 / 1000.0) as f32, 0.0]);
        let back = decode_depth(&encode_depth(
            &depth,
            Header::default(),
            DepthEncoding::Metres32,
        ))
        .unwrap();
        assert_eq!(back.data, depth.data);
        let labels = LabelImage {
            width: 2,
            height: 1,
            data: vec![0, 513],
        };
        assert_eq!(
            decode_labels(&encode_labels(&labels, Header::default())).unwrap(),
            labels
        );
    }
}
