//! `sensor_msgs/msg/CompressedImage` payloads as ROS 2 image_transport plugins write them.
//!
//! - **compressed** (color, and 16-bit depth or labels): the data is a whole JPEG or PNG file; `format` is
//!   `"jpeg"`, `"png"` or `"<encoding>; <jpeg|png> compressed <encoding>"`. The container is told by its
//!   magic bytes, not by `format`.
//! - **compressedDepth** (depth): `format` is `"16UC1; compressedDepth[ png|rvl]"` or `"32FC1; ..."`. The
//!   data starts with a 12-byte header (`int32` format, two `float32` quantization parameters `a`, `b`),
//!   then a 16-bit PNG or an RVL stream. `16UC1` values are millimetres; `32FC1` is stored as a quantized
//!   inverse depth `q`, decoded as `depth = a / (q − b)` metres, `q = 0` invalid (what
//!   compressed_depth_image_transport does).
//!
//! Every decoder checks sizes before allocating and returns an error for damaged data.

use std::io::Cursor;

use super::images::{DEPTH_16UC1_UNITS_PER_METRE, ImageError, ImageRole};
use super::messages::CompressedImageMsg;
use crate::geometry::camera::MAX_IMAGE_SIDE;
use crate::io::{ColorImage, DepthImage, LabelImage};

/// Bytes of compressedDepth's header before the image data: `int32` format and two `float32`.
pub const COMPRESSED_DEPTH_HEADER_BYTES: usize = 12;
/// Bytes of RVL's own size header (`uint32` columns, `uint32` rows).
const RVL_SIZE_BYTES: usize = 8;
/// PNG file signature.
const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";
/// JPEG start-of-image marker.
const JPEG_MAGIC: &[u8] = &[0xFF, 0xD8, 0xFF];

/// What the compressed bytes are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Container {
    Png,
    Jpeg,
}

/// How a depth message is coded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DepthCoding {
    /// image_transport `compressed`: a 16-bit PNG of millimetres.
    Plain,
    /// compressedDepth of `16UC1` millimetres.
    Millimetres(Codec),
    /// compressedDepth of `32FC1` metres as quantized inverse depth.
    InverseDepth(Codec),
}

/// compressedDepth's inner codec.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Codec {
    Png,
    Rvl,
}

fn layout(reason: impl Into<String>) -> ImageError {
    ImageError::Layout(reason.into())
}

fn container(data: &[u8], format: &str) -> Result<Container, ImageError> {
    if data.starts_with(PNG_MAGIC) {
        Ok(Container::Png)
    } else if data.starts_with(JPEG_MAGIC) {
        Ok(Container::Jpeg)
    } else {
        Err(layout(format!(
            "the {}-byte data of format '{format}' is neither PNG nor JPEG",
            data.len()
        )))
    }
}

fn depth_coding(format: &str) -> Result<DepthCoding, ImageError> {
    let Some(at) = format.find("compressedDepth") else {
        return Ok(DepthCoding::Plain);
    };
    let encoding = format
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_uppercase();
    let codec = match format
        .get(at + "compressedDepth".len()..)
        .unwrap_or("")
        .trim()
    {
        "" | "png" => Codec::Png,
        "rvl" => Codec::Rvl,
        other => {
            return Err(ImageError::Encoding(format!(
                "compressedDepth codec '{other}'"
            )));
        }
    };
    match encoding.as_str() {
        "16UC1" | "MONO16" => Ok(DepthCoding::Millimetres(codec)),
        "32FC1" => Ok(DepthCoding::InverseDepth(codec)),
        _ => Err(ImageError::Encoding(format!(
            "compressedDepth of '{encoding}' (16UC1 or 32FC1 expected)"
        ))),
    }
}

/// Split compressedDepth data into its quantization parameters `(a, b)` and the image bytes.
fn split_depth_header(data: &[u8]) -> Result<([f32; 2], &[u8]), ImageError> {
    if data.len() <= COMPRESSED_DEPTH_HEADER_BYTES {
        return Err(layout(format!(
            "compressedDepth data of {} bytes is not longer than its {COMPRESSED_DEPTH_HEADER_BYTES}-byte header",
            data.len()
        )));
    }
    let f = |i: usize| {
        let b = &data[i..i + 4];
        f32::from_le_bytes([b[0], b[1], b[2], b[3]])
    };
    Ok(([f(4), f(8)], &data[COMPRESSED_DEPTH_HEADER_BYTES..]))
}

fn check_size(width: u32, height: u32) -> Result<(), ImageError> {
    if width == 0 || height == 0 || width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(layout(format!(
            "image size {width}x{height} is empty or larger than {MAX_IMAGE_SIDE} pixels a side"
        )));
    }
    Ok(())
}

fn image_format(c: Container) -> image::ImageFormat {
    match c {
        Container::Png => image::ImageFormat::Png,
        Container::Jpeg => image::ImageFormat::Jpeg,
    }
}

fn dimensions(bytes: &[u8], c: Container) -> Result<(u32, u32), ImageError> {
    let (w, h) = image::ImageReader::with_format(Cursor::new(bytes), image_format(c))
        .into_dimensions()
        .map_err(|e| layout(format!("{c:?} header: {e}")))?;
    check_size(w, h)?;
    Ok((w, h))
}

fn decode_image(bytes: &[u8], c: Container) -> Result<image::DynamicImage, ImageError> {
    dimensions(bytes, c)?;
    image::ImageReader::with_format(Cursor::new(bytes), image_format(c))
        .decode()
        .map_err(|e| layout(format!("{c:?} data: {e}")))
}

fn rvl_size(bytes: &[u8]) -> Result<(u32, u32), ImageError> {
    if bytes.len() < RVL_SIZE_BYTES {
        return Err(layout("RVL data shorter than its size header"));
    }
    let u = |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    let (w, h) = (u(0), u(4));
    check_size(w, h)?;
    Ok((w, h))
}

/// Decodes an RVL stream (Wilson 2017, as compressed_depth_image_transport writes it): runs of zeros and of
/// non-zero values, the values as zig-zag deltas, all in 3-bit variable-length nibbles packed
/// most-significant first into little-endian 32-bit words.
fn decode_rvl(bytes: &[u8]) -> Result<(u32, u32, Vec<u16>), ImageError> {
    let (w, h) = rvl_size(bytes)?;
    let pixels = w as usize * h as usize;
    let mut words = bytes[RVL_SIZE_BYTES..]
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    let mut word = 0u32;
    let mut nibbles_left = 0u32;
    let mut next_value = || -> Result<u32, ImageError> {
        let mut value = 0u32;
        let mut shift = 0u32;
        loop {
            if nibbles_left == 0 {
                word = words
                    .next()
                    .ok_or_else(|| layout("RVL stream ends before all pixels are decoded"))?;
                nibbles_left = 8;
            }
            let nibble = word >> 28;
            word <<= 4;
            nibbles_left -= 1;
            if shift > 30 {
                return Err(layout("RVL value longer than 32 bits"));
            }
            value |= (nibble & 0x7) << shift;
            shift += 3;
            if nibble & 0x8 == 0 {
                return Ok(value);
            }
        }
    };
    let mut out = Vec::with_capacity(pixels);
    let mut previous = 0u16;
    while out.len() < pixels {
        let zeros = next_value()? as usize;
        let nonzeros_room = pixels - out.len();
        if zeros > nonzeros_room {
            return Err(layout("RVL run of zeros runs past the image"));
        }
        out.resize(out.len() + zeros, 0);
        let nonzeros = next_value()? as usize;
        if nonzeros > pixels - out.len() {
            return Err(layout("RVL run of values runs past the image"));
        }
        for _ in 0..nonzeros {
            let positive = next_value()?;
            let delta = ((positive >> 1) as i32) ^ -((positive & 1) as i32);
            previous = (previous as i32).wrapping_add(delta) as u16;
            out.push(previous);
        }
    }
    Ok((w, h, out))
}

/// 16-bit gray values of a PNG, row-major.
fn png_u16(bytes: &[u8]) -> Result<(u32, u32, Vec<u16>), ImageError> {
    match decode_image(bytes, Container::Png)? {
        image::DynamicImage::ImageLuma16(g) => {
            let (w, h) = g.dimensions();
            Ok((w, h, g.into_raw()))
        }
        other => Err(layout(format!(
            "PNG of {:?} pixels where one 16-bit channel is needed",
            other.color()
        ))),
    }
}

/// Width and height of a compressed image for `role`, read from the headers only (no pixel decoding).
pub fn probe(msg: &CompressedImageMsg<'_>, role: ImageRole) -> Result<(u32, u32), ImageError> {
    let data = &msg.data[..];
    match role {
        ImageRole::Depth => match depth_coding(&msg.format)? {
            DepthCoding::Plain => match container(data, &msg.format)? {
                Container::Png => dimensions(data, Container::Png),
                Container::Jpeg => Err(ImageError::Encoding(format!(
                    "{} (JPEG is lossy: depth needs PNG or compressedDepth)",
                    msg.format
                ))),
            },
            DepthCoding::Millimetres(codec) | DepthCoding::InverseDepth(codec) => {
                let (_, bytes) = split_depth_header(data)?;
                match codec {
                    Codec::Png => dimensions(bytes, container(bytes, &msg.format)?),
                    Codec::Rvl => rvl_size(bytes),
                }
            }
        },
        ImageRole::Color => {
            if msg.format.contains("compressedDepth") {
                return Err(ImageError::Encoding(format!(
                    "{} (a depth format on the color topic)",
                    msg.format
                )));
            }
            dimensions(data, container(data, &msg.format)?)
        }
        ImageRole::Labels => match container(data, &msg.format)? {
            Container::Png => dimensions(data, Container::Png),
            Container::Jpeg => Err(ImageError::Encoding(format!(
                "{} (JPEG is lossy: instance labels need PNG)",
                msg.format
            ))),
        },
    }
}

/// Decodes a compressed depth image to metres (0 = invalid).
pub fn decode_depth(msg: &CompressedImageMsg<'_>) -> Result<DepthImage, ImageError> {
    let data = &msg.data[..];
    let mm_scale = 1.0 / DEPTH_16UC1_UNITS_PER_METRE;
    let from_mm = |(w, h, v): (u32, u32, Vec<u16>)| DepthImage {
        width: w,
        height: h,
        data: v.iter().map(|&mm| (mm as f64 * mm_scale) as f32).collect(),
    };
    let raw = |codec: Codec, bytes: &[u8]| match codec {
        Codec::Png => png_u16(bytes),
        Codec::Rvl => decode_rvl(bytes),
    };
    match depth_coding(&msg.format)? {
        DepthCoding::Plain => {
            probe(msg, ImageRole::Depth)?;
            DepthImage::from_decoded(
                decode_image(data, Container::Png)?,
                DEPTH_16UC1_UNITS_PER_METRE,
            )
            .map_err(layout)
        }
        DepthCoding::Millimetres(codec) => {
            let (_, bytes) = split_depth_header(data)?;
            Ok(from_mm(raw(codec, bytes)?))
        }
        DepthCoding::InverseDepth(codec) => {
            let ([a, b], bytes) = split_depth_header(data)?;
            if !a.is_finite() || !b.is_finite() {
                return Err(layout(format!(
                    "compressedDepth quantization parameters {a}, {b} are not finite"
                )));
            }
            let (w, h, q) = raw(codec, bytes)?;
            let data = q
                .iter()
                .map(|&q| {
                    if q == 0 {
                        return 0.0;
                    }
                    let d = a / (q as f32 - b);
                    if d.is_finite() && d > 0.0 { d } else { 0.0 }
                })
                .collect();
            Ok(DepthImage {
                width: w,
                height: h,
                data,
            })
        }
    }
}

/// Decodes a compressed color image (JPEG or PNG) to RGB8.
pub fn decode_color(msg: &CompressedImageMsg<'_>) -> Result<ColorImage, ImageError> {
    probe(msg, ImageRole::Color)?;
    let data = &msg.data[..];
    Ok(ColorImage::from_decoded(&decode_image(
        data,
        container(data, &msg.format)?,
    )?))
}

/// Decodes a PNG instance label image (16- or 8-bit gray, 0 = background).
pub fn decode_labels(msg: &CompressedImageMsg<'_>) -> Result<LabelImage, ImageError> {
    probe(msg, ImageRole::Labels)?;
    LabelImage::from_decoded(decode_image(&msg.data, Container::Png)?).map_err(layout)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::mcap::messages::Header;
    use std::borrow::Cow;

    /// The RVL encoder of compressed_depth_image_transport, written from its description, to test the
    /// decoder against.
    fn encode_rvl(w: u32, h: u32, values: &[u16]) -> Vec<u8> {
        let mut words: Vec<u32> = Vec::new();
        let (mut word, mut nibbles) = (0u32, 0u32);
        {
            let mut emit = |mut value: u32| loop {
                let mut nibble = value & 0x7;
                value >>= 3;
                if value != 0 {
                    nibble |= 0x8;
                }
                word = (word << 4) | nibble;
                nibbles += 1;
                if nibbles == 8 {
                    words.push(word);
                    nibbles = 0;
                    word = 0;
                }
                if value == 0 {
                    break;
                }
            };
            let mut i = 0;
            let mut previous = 0u16;
            while i < values.len() {
                let zeros = values[i..].iter().take_while(|&&v| v == 0).count();
                emit(zeros as u32);
                i += zeros;
                let nonzeros = values[i..].iter().take_while(|&&v| v != 0).count();
                emit(nonzeros as u32);
                for &v in &values[i..i + nonzeros] {
                    let delta = v as i32 - previous as i32;
                    emit(((delta << 1) ^ (delta >> 31)) as u32);
                    previous = v;
                }
                i += nonzeros;
            }
        }
        if nibbles > 0 {
            words.push(word << (4 * (8 - nibbles)));
        }
        let mut out = w.to_le_bytes().to_vec();
        out.extend(h.to_le_bytes());
        out.extend(words.iter().flat_map(|w| w.to_le_bytes()));
        out
    }

    fn msg(format: &str, data: Vec<u8>) -> CompressedImageMsg<'static> {
        CompressedImageMsg {
            header: Header::default(),
            format: format.into(),
            data: Cow::Owned(data),
        }
    }

    #[test]
    fn rvl_round_trip_and_truncation() {
        let values: Vec<u16> = (0..60u16)
            .map(|i| if i % 7 < 2 { 0 } else { 400 + i * 37 })
            .collect();
        let rvl = encode_rvl(10, 6, &values);
        assert_eq!(decode_rvl(&rvl).unwrap(), (10, 6, values.clone()));
        let mut data = vec![0u8; COMPRESSED_DEPTH_HEADER_BYTES];
        data.extend(&rvl);
        let depth = decode_depth(&msg("16UC1; compressedDepth rvl", data.clone())).unwrap();
        assert_eq!(depth.data[2], 0.474);
        // Every cut of the stream is an error, never a panic.
        for cut in 0..data.len() {
            let r = decode_depth(&msg("16UC1; compressedDepth rvl", data[..cut].to_vec()));
            assert!(r.is_err(), "cut at {cut}");
        }
    }

    #[test]
    fn bad_formats_are_named() {
        let e = decode_depth(&msg("8UC3; compressedDepth png", vec![0; 20])).unwrap_err();
        assert!(e.to_string().contains("8UC3"), "{e}");
        let e = decode_color(&msg("jpeg", b"GIF89a...".to_vec())).unwrap_err();
        assert!(e.to_string().contains("neither PNG nor JPEG"), "{e}");
        let jpeg_magic = [0xFF, 0xD8, 0xFF, 0xE0, 0, 0];
        let e = decode_labels(&msg("jpeg", jpeg_magic.to_vec())).unwrap_err();
        assert!(e.to_string().contains("lossy"), "{e}");
    }
}
