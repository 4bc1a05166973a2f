//! The ROS 2 (Humble) messages this crate reads and writes, decoded from and encoded to CDR by hand.
//!
//! Field order and types follow the `.msg` definitions whose text is in [`super::schemas`]. Only the fields
//! kept here are decoded; everything is read in order, since CDR has no field tags.

use std::borrow::Cow;

use super::cdr::{CdrError, CdrReader, CdrWriteError, CdrWriter};

/// Nanoseconds per second.
const NANOS_PER_SECOND: i64 = 1_000_000_000;

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since the clock's epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds, in `0..1e9` for a normalized time.
    pub nanosec: u32,
}

impl Time {
    /// The time as nanoseconds since the epoch.
    pub fn nanos(&self) -> i64 {
        self.sec as i64 * NANOS_PER_SECOND + self.nanosec as i64
    }

    /// The time as seconds since the epoch.
    pub fn seconds(&self) -> f64 {
        self.nanos() as f64 / NANOS_PER_SECOND as f64
    }

    /// A normalized time from nanoseconds; `None` outside the `int32` seconds range.
    pub fn from_nanos(nanos: i64) -> Option<Self> {
        let sec = i32::try_from(nanos.div_euclid(NANOS_PER_SECOND)).ok()?;
        let nanosec = nanos.rem_euclid(NANOS_PER_SECOND) as u32;
        Some(Self { sec, nanosec })
    }

    /// The time nearest to `seconds` (rounded to a nanosecond); `None` if not finite or out of range.
    pub fn from_seconds(seconds: f64) -> Option<Self> {
        let nanos = (seconds * NANOS_PER_SECOND as f64).round();
        if !nanos.is_finite() || nanos.abs() > i64::MAX as f64 / 2.0 {
            return None;
        }
        Self::from_nanos(nanos as i64)
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            sec: r.i32()?,
            nanosec: r.u32()?,
        })
    }

    fn encode(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
}

/// `std_msgs/msg/Header`: acquisition time and coordinate frame of the data.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame of the data (a `/tf` frame name).
    pub frame_id: String,
}

impl Header {
    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            stamp: Time::decode(r)?,
            frame_id: r.string()?,
        })
    }

    fn encode(&self, w: &mut CdrWriter) -> Result<(), CdrWriteError> {
        self.stamp.encode(w);
        w.string(&self.frame_id)
    }
}

/// `sensor_msgs/msg/Image`: an uncompressed image, rows of `step` bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageMsg<'a> {
    /// Acquisition time and optical frame.
    pub header: Header,
    /// Number of rows.
    pub height: u32,
    /// Number of columns.
    pub width: u32,
    /// Pixel encoding (`16UC1`, `32FC1`, `rgb8`, `bgr8`, `mono16`, ...).
    pub encoding: String,
    /// Non-zero when multi-byte pixel values are big-endian.
    pub is_bigendian: u8,
    /// Row length in bytes (at least `width` × bytes per pixel; more with row padding).
    pub step: u32,
    /// `step × height` bytes of pixel data.
    pub data: Cow<'a, [u8]>,
}

impl<'a> ImageMsg<'a> {
    /// Decodes a CDR message, borrowing the pixel data.
    pub fn from_cdr(message: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(message)?;
        Ok(Self {
            header: Header::decode(&mut r)?,
            height: r.u32()?,
            width: r.u32()?,
            encoding: r.string()?,
            is_bigendian: r.u8()?,
            step: r.u32()?,
            data: Cow::Borrowed(r.byte_sequence()?),
        })
    }

    /// Encodes as little-endian CDR.
    pub fn to_cdr(&self) -> Result<Vec<u8>, CdrWriteError> {
        let mut w = CdrWriter::new(false);
        self.header.encode(&mut w)?;
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding)?;
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.byte_sequence(&self.data)?;
        Ok(w.into_bytes())
    }
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RegionOfInterest {
    /// Leftmost pixel.
    pub x_offset: u32,
    /// Topmost pixel.
    pub y_offset: u32,
    /// Rows (0 = full image).
    pub height: u32,
    /// Columns (0 = full image).
    pub width: u32,
    /// Whether a distinct rectified ROI should be computed.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`: calibration of a camera (pixels).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraInfoMsg {
    /// Acquisition time and optical frame.
    pub header: Header,
    /// Calibrated image rows.
    pub height: u32,
    /// Calibrated image columns.
    pub width: u32,
    /// Distortion model name (`plumb_bob`, ...).
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// 3×3 intrinsic matrix, row-major: `[fx 0 cx; 0 fy cy; 0 0 1]`.
    pub k: [f64; 9],
    /// 3×3 rectification rotation, row-major.
    pub r: [f64; 9],
    /// 3×4 projection matrix, row-major.
    pub p: [f64; 12],
    /// Horizontal binning (0 or 1 = none).
    pub binning_x: u32,
    /// Vertical binning (0 or 1 = none).
    pub binning_y: u32,
    /// Region of interest.
    pub roi: RegionOfInterest,
}

impl CameraInfoMsg {
    /// Decodes a CDR message.
    pub fn from_cdr(message: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(message)?;
        Ok(Self {
            header: Header::decode(&mut r)?,
            height: r.u32()?,
            width: r.u32()?,
            distortion_model: r.string()?,
            d: r.f64_sequence()?,
            k: r.f64_array()?,
            r: r.f64_array()?,
            p: r.f64_array()?,
            binning_x: r.u32()?,
            binning_y: r.u32()?,
            roi: RegionOfInterest {
                x_offset: r.u32()?,
                y_offset: r.u32()?,
                height: r.u32()?,
                width: r.u32()?,
                do_rectify: r.bool()?,
            },
        })
    }

    /// Encodes as little-endian CDR.
    pub fn to_cdr(&self) -> Result<Vec<u8>, CdrWriteError> {
        let mut w = CdrWriter::new(false);
        self.header.encode(&mut w)?;
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model)?;
        w.f64_sequence(&self.d)?;
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        w.u32(self.roi.x_offset);
        w.u32(self.roi.y_offset);
        w.u32(self.roi.height);
        w.u32(self.roi.width);
        w.bool(self.roi.do_rectify);
        Ok(w.into_bytes())
    }
}

/// `sensor_msgs/msg/CompressedImage`: an image in a compressed container (`format` names it: `jpeg`,
/// `png`, image_transport's `"rgb8; jpeg compressed bgr8"`, or compressedDepth's `"16UC1; compressedDepth
/// png"`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CompressedImageMsg<'a> {
    /// Acquisition time and optical frame.
    pub header: Header,
    /// Container and pixel format.
    pub format: String,
    /// The compressed bytes.
    pub data: Cow<'a, [u8]>,
}

impl<'a> CompressedImageMsg<'a> {
    /// Decodes a CDR message, borrowing the data.
    pub fn from_cdr(message: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(message)?;
        Ok(Self {
            header: Header::decode(&mut r)?,
            format: r.string()?,
            data: Cow::Borrowed(r.byte_sequence()?),
        })
    }

    /// Encodes as little-endian CDR.
    pub fn to_cdr(&self) -> Result<Vec<u8>, CdrWriteError> {
        let mut w = CdrWriter::new(false);
        self.header.encode(&mut w)?;
        w.string(&self.format)?;
        w.byte_sequence(&self.data)?;
        Ok(w.into_bytes())
    }
}

/// A stamped pose from `nav_msgs/msg/Odometry`, `geometry_msgs/msg/PoseStamped` or
/// `geometry_msgs/msg/PoseWithCovarianceStamped`: the pose of a body in `header.frame_id`
/// (`parent_from_body`, metres, unit quaternion).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StampedPoseMsg {
    /// Time of the pose and the frame it is expressed in.
    pub header: Header,
    /// The body frame (Odometry's `child_frame_id`); `None` for the types that do not name it.
    pub child_frame_id: Option<String>,
    /// Position of the body origin, metres.
    pub position: [f64; 3],
    /// Orientation `[x, y, z, w]`.
    pub orientation: [f64; 4],
}

/// Which message type a [`StampedPoseMsg`] is decoded from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseType {
    /// `nav_msgs/msg/Odometry`.
    Odometry,
    /// `geometry_msgs/msg/PoseStamped`.
    PoseStamped,
    /// `geometry_msgs/msg/PoseWithCovarianceStamped`.
    PoseWithCovarianceStamped,
}

impl StampedPoseMsg {
    /// Decodes a CDR message of type `ty` (fields after the pose are not read).
    pub fn from_cdr(message: &[u8], ty: PoseType) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(message)?;
        let header = Header::decode(&mut r)?;
        let child_frame_id = match ty {
            PoseType::Odometry => Some(r.string()?),
            _ => None,
        };
        Ok(Self {
            header,
            child_frame_id,
            position: r.f64_array()?,
            orientation: r.f64_array()?,
        })
    }

    /// Encodes as little-endian CDR of type `ty` (covariances and twist zero), for tests and tools.
    pub fn to_cdr(&self, ty: PoseType) -> Result<Vec<u8>, CdrWriteError> {
        let mut w = CdrWriter::new(false);
        self.header.encode(&mut w)?;
        if ty == PoseType::Odometry {
            w.string(self.child_frame_id.as_deref().unwrap_or(""))?;
        }
        w.f64_array(&self.position);
        w.f64_array(&self.orientation);
        let covariance = [0.0; 36];
        if ty != PoseType::PoseStamped {
            w.f64_array(&covariance);
        }
        if ty == PoseType::Odometry {
            w.f64_array(&[0.0; 6]);
            w.f64_array(&covariance);
        }
        Ok(w.into_bytes())
    }
}

/// `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in `header.frame_id`, i.e. the
/// transform `parent_from_child` (metres, unit quaternion).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TransformStampedMsg {
    /// Time of the transform and the parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// Translation of the child origin in the parent frame, metres.
    pub translation: [f64; 3],
    /// Rotation `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

impl TransformStampedMsg {
    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::decode(r)?,
            child_frame_id: r.string()?,
            translation: r.f64_array()?,
            rotation: r.f64_array()?,
        })
    }

    fn encode(&self, w: &mut CdrWriter) -> Result<(), CdrWriteError> {
        self.header.encode(w)?;
        w.string(&self.child_frame_id)?;
        w.f64_array(&self.translation);
        w.f64_array(&self.rotation);
        Ok(())
    }
}

/// `tf2_msgs/msg/TFMessage`: a batch of transforms (`/tf`, `/tf_static`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStampedMsg>,
}

/// Smallest CDR size of a `TransformStamped` (time, two empty strings, seven doubles).
const MIN_TRANSFORM_BYTES: usize = 8 + 4 + 4 + 7 * 8;

impl TfMessage {
    /// Decodes a CDR message.
    pub fn from_cdr(message: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(message)?;
        let n = r.sequence_len(MIN_TRANSFORM_BYTES)?;
        let transforms = (0..n)
            .map(|_| TransformStampedMsg::decode(&mut r))
            .collect::<Result<_, _>>()?;
        Ok(Self { transforms })
    }

    /// Encodes as little-endian CDR.
    pub fn to_cdr(&self) -> Result<Vec<u8>, CdrWriteError> {
        let mut w = CdrWriter::new(false);
        w.sequence_len(self.transforms.len())?;
        for t in &self.transforms {
            t.encode(&mut w)?;
        }
        Ok(w.into_bytes())
    }
}

/// `vision_msgs/msg/ObjectHypothesisWithPose` (vision_msgs 4.x): a class hypothesis and its pose.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectHypothesisWithPose {
    /// Class name or id (`hypothesis.class_id`).
    pub class_id: String,
    /// Confidence, by convention in [0, 1] (`hypothesis.score`).
    pub score: f64,
    /// Object position in the detection's frame, metres (`pose.pose.position`).
    pub position: [f64; 3],
    /// Object orientation `[x, y, z, w]` (`pose.pose.orientation`).
    pub orientation: [f64; 4],
    /// Row-major 6×6 pose covariance.
    pub covariance: [f64; 36],
}

impl Default for ObjectHypothesisWithPose {
    fn default() -> Self {
        Self {
            class_id: String::new(),
            score: 0.0,
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
            covariance: [0.0; 36],
        }
    }
}

/// `vision_msgs/msg/BoundingBox2D` (vision_msgs 4.x): a rotated box in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BoundingBox2D {
    /// Centre `[x (column), y (row)]`, pixels (`center.position`).
    pub center: [f64; 2],
    /// Rotation about the centre, radians, counter-clockwise (`center.theta`).
    pub theta: f64,
    /// Width, pixels.
    pub size_x: f64,
    /// Height, pixels.
    pub size_y: f64,
}

/// `vision_msgs/msg/Detection2D` (vision_msgs 4.x, ROS 2 Humble).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Detection2D {
    /// Time and frame of the source image.
    pub header: Header,
    /// Class hypotheses, best first.
    pub results: Vec<ObjectHypothesisWithPose>,
    /// Bounding box.
    pub bbox: BoundingBox2D,
    /// Detection id; sdfest stores the instance's label value in the mask here.
    pub id: String,
}

/// `vision_msgs/msg/Detection2DArray`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Detection2DArrayMsg {
    /// Time and frame of the source image.
    pub header: Header,
    /// The detections.
    pub detections: Vec<Detection2D>,
}

/// Smallest CDR size of an `ObjectHypothesisWithPose` (empty string, score, pose, covariance).
const MIN_HYPOTHESIS_BYTES: usize = 4 + 8 + 7 * 8 + 36 * 8;
/// Smallest CDR size of a `Detection2D` (header, empty results, box, empty id).
const MIN_DETECTION_BYTES: usize = 8 + 4 + 4 + 5 * 8 + 4;

impl Detection2DArrayMsg {
    /// Decodes a CDR message.
    pub fn from_cdr(message: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(message)?;
        let header = Header::decode(&mut r)?;
        let n = r.sequence_len(MIN_DETECTION_BYTES)?;
        let mut detections = Vec::with_capacity(n);
        for _ in 0..n {
            let header = Header::decode(&mut r)?;
            let m = r.sequence_len(MIN_HYPOTHESIS_BYTES)?;
            let mut results = Vec::with_capacity(m);
            for _ in 0..m {
                results.push(ObjectHypothesisWithPose {
                    class_id: r.string()?,
                    score: r.f64()?,
                    position: r.f64_array()?,
                    orientation: r.f64_array()?,
                    covariance: r.f64_array()?,
                });
            }
            let bbox = BoundingBox2D {
                center: r.f64_array()?,
                theta: r.f64()?,
                size_x: r.f64()?,
                size_y: r.f64()?,
            };
            detections.push(Detection2D {
                header,
                results,
                bbox,
                id: r.string()?,
            });
        }
        Ok(Self { header, detections })
    }

    /// Encodes as little-endian CDR.
    pub fn to_cdr(&self) -> Result<Vec<u8>, CdrWriteError> {
        let mut w = CdrWriter::new(false);
        self.header.encode(&mut w)?;
        w.sequence_len(self.detections.len())?;
        for d in &self.detections {
            d.header.encode(&mut w)?;
            w.sequence_len(d.results.len())?;
            for h in &d.results {
                w.string(&h.class_id)?;
                w.f64(h.score);
                w.f64_array(&h.position);
                w.f64_array(&h.orientation);
                w.f64_array(&h.covariance);
            }
            w.f64_array(&d.bbox.center);
            w.f64(d.bbox.theta);
            w.f64(d.bbox.size_x);
            w.f64(d.bbox.size_y);
            w.string(&d.id)?;
        }
        Ok(w.into_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_conversions() {
        let t = Time::from_seconds(-1.25).unwrap();
        assert_eq!((t.sec, t.nanosec), (-2, 750_000_000));
        assert_eq!(t.nanos(), -1_250_000_000);
        assert_eq!(Time::from_seconds(100.1).unwrap().nanos(), 100_100_000_000);
        assert!(Time::from_seconds(f64::NAN).is_none());
        assert!(Time::from_seconds(1e12).is_none());
    }

    #[test]
    fn messages_round_trip() {
        let header = Header {
            stamp: Time { sec: 3, nanosec: 9 },
            frame_id: "cam".into(),
        };
        let img = ImageMsg {
            header: header.clone(),
            height: 1,
            width: 2,
            encoding: "16UC1".into(),
            is_bigendian: 0,
            step: 4,
            data: Cow::Owned(vec![1, 2, 3, 4]),
        };
        let bytes = img.to_cdr().unwrap();
        assert_eq!(ImageMsg::from_cdr(&bytes).unwrap(), img);

        let info = CameraInfoMsg {
            header: header.clone(),
            height: 48,
            width: 64,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, 0.0, 0.0, 0.0, 0.0],
            k: [50.0, 0.0, 31.5, 0.0, 51.0, 23.5, 0.0, 0.0, 1.0],
            ..Default::default()
        };
        assert_eq!(
            CameraInfoMsg::from_cdr(&info.to_cdr().unwrap()).unwrap(),
            info
        );

        let tf = TfMessage {
            transforms: vec![TransformStampedMsg {
                header: header.clone(),
                child_frame_id: "child".into(),
                translation: [1.0, 2.0, 3.0],
                rotation: [0.0, 0.0, 0.0, 1.0],
            }],
        };
        assert_eq!(TfMessage::from_cdr(&tf.to_cdr().unwrap()).unwrap(), tf);

        let det = Detection2DArrayMsg {
            header: header.clone(),
            detections: vec![Detection2D {
                header,
                results: vec![ObjectHypothesisWithPose {
                    class_id: "mug".into(),
                    score: 0.5,
                    ..Default::default()
                }],
                bbox: BoundingBox2D {
                    center: [3.0, 4.0],
                    theta: 0.0,
                    size_x: 2.0,
                    size_y: 1.0,
                },
                id: "7".into(),
            }],
        };
        assert_eq!(
            Detection2DArrayMsg::from_cdr(&det.to_cdr().unwrap()).unwrap(),
            det
        );
    }
}
