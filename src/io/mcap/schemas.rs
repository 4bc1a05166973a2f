//! `ros2msg` schema texts of the messages in [`super::messages`], as ROS 2 tools store them in MCAP
//! schema records: the main definition, then each dependency after a line of 80 `=` and a
//! `MSG: pkg/msg/Type` line. The field declarations are those of ROS 2 Humble (vision_msgs 4.x); the
//! upstream comments are left out, which no parser needs.

/// Schema encoding of ROS 2 `.msg` definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// Schema encodings whose type names this reader trusts for the layout it decodes (ROS 2 `.msg` and IDL).
pub const READABLE_SCHEMA_ENCODINGS: &[&str] = &[SCHEMA_ENCODING, "ros2idl", "omgidl"];
/// Message encoding of ROS 2 CDR payloads.
pub const MESSAGE_ENCODING: &str = "cdr";

/// Type name of images.
pub const IMAGE: &str = "sensor_msgs/msg/Image";
/// Type name of camera calibrations.
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";
/// Type name of compressed images (image_transport's `compressed` and `compressedDepth`).
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
/// Type name of odometry (a pose topic).
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
/// Type name of stamped poses (a pose topic).
pub const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";
/// Type name of stamped poses with covariance (a pose topic).
pub const POSE_WITH_COVARIANCE_STAMPED: &str = "geometry_msgs/msg/PoseWithCovarianceStamped";
/// Type name of transform batches.
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
/// Type name of 2D detections.
pub const DETECTION_2D_ARRAY: &str = "vision_msgs/msg/Detection2DArray";

const TIME: (&str, &str) = ("builtin_interfaces/msg/Time", "int32 sec\nuint32 nanosec\n");
const HEADER: (&str, &str) = (
    "std_msgs/msg/Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
);
const IMAGE_DEF: &str = "std_msgs/Header header\n\
uint32 height\n\
uint32 width\n\
string encoding\n\
uint8 is_bigendian\n\
uint32 step\n\
uint8[] data\n";
const REGION_OF_INTEREST: (&str, &str) = (
    "sensor_msgs/msg/RegionOfInterest",
    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
);
const CAMERA_INFO_DEF: &str = "std_msgs/Header header\n\
uint32 height\n\
uint32 width\n\
string distortion_model\n\
float64[] d\n\
float64[9] k\n\
float64[9] r\n\
float64[12] p\n\
uint32 binning_x\n\
uint32 binning_y\n\
RegionOfInterest roi\n";
const TRANSFORM_STAMPED: (&str, &str) = (
    "geometry_msgs/msg/TransformStamped",
    "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
);
const TRANSFORM: (&str, &str) = (
    "geometry_msgs/msg/Transform",
    "Vector3 translation\nQuaternion rotation\n",
);
const VECTOR3: (&str, &str) = (
    "geometry_msgs/msg/Vector3",
    "float64 x\nfloat64 y\nfloat64 z\n",
);
const QUATERNION: (&str, &str) = (
    "geometry_msgs/msg/Quaternion",
    "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
);
const POINT: (&str, &str) = (
    "geometry_msgs/msg/Point",
    "float64 x\nfloat64 y\nfloat64 z\n",
);
const POSE: (&str, &str) = (
    "geometry_msgs/msg/Pose",
    "Point position\nQuaternion orientation\n",
);
const POSE_WITH_COVARIANCE: (&str, &str) = (
    "geometry_msgs/msg/PoseWithCovariance",
    "Pose pose\nfloat64[36] covariance\n",
);
const TF_MESSAGE_DEF: &str = "geometry_msgs/TransformStamped[] transforms\n";
const DETECTION_2D: (&str, &str) = (
    "vision_msgs/msg/Detection2D",
    "std_msgs/Header header\nObjectHypothesisWithPose[] results\nBoundingBox2D bbox\nstring id\n",
);
const OBJECT_HYPOTHESIS_WITH_POSE: (&str, &str) = (
    "vision_msgs/msg/ObjectHypothesisWithPose",
    "ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n",
);
const OBJECT_HYPOTHESIS: (&str, &str) = (
    "vision_msgs/msg/ObjectHypothesis",
    "string class_id\nfloat64 score\n",
);
const BOUNDING_BOX_2D: (&str, &str) = (
    "vision_msgs/msg/BoundingBox2D",
    "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
);
const POSE_2D: (&str, &str) = (
    "vision_msgs/msg/Pose2D",
    "vision_msgs/Point2D position\nfloat64 theta\n",
);
const POINT_2D: (&str, &str) = ("vision_msgs/msg/Point2D", "float64 x\nfloat64 y\n");
const DETECTION_2D_ARRAY_DEF: &str = "std_msgs/Header header\nDetection2D[] detections\n";

/// Separator line between definitions.
const SEPARATOR: &str =
    "================================================================================";

fn complete(main: &str, dependencies: &[(&str, &str)]) -> String {
    let mut text = main.to_owned();
    for (name, def) in dependencies {
        text.push_str(SEPARATOR);
        text.push_str("\nMSG: ");
        text.push_str(name);
        text.push('\n');
        text.push_str(def);
    }
    text
}

/// The complete `ros2msg` definition of a type this crate writes; `None` for other types.
pub fn definition(type_name: &str) -> Option<String> {
    Some(match type_name {
        IMAGE => complete(IMAGE_DEF, &[HEADER, TIME]),
        CAMERA_INFO => complete(CAMERA_INFO_DEF, &[HEADER, TIME, REGION_OF_INTEREST]),
        TF_MESSAGE => complete(
            TF_MESSAGE_DEF,
            &[
                TRANSFORM_STAMPED,
                HEADER,
                TIME,
                TRANSFORM,
                VECTOR3,
                QUATERNION,
            ],
        ),
        DETECTION_2D_ARRAY => complete(
            DETECTION_2D_ARRAY_DEF,
            &[
                HEADER,
                TIME,
                DETECTION_2D,
                OBJECT_HYPOTHESIS_WITH_POSE,
                OBJECT_HYPOTHESIS,
                POSE_WITH_COVARIANCE,
                POSE,
                POINT,
                QUATERNION,
                BOUNDING_BOX_2D,
                POSE_2D,
                POINT_2D,
            ],
        ),
        _ => return None,
    })
}

/// Whether a schema name denotes `type_name` (`pkg/msg/Type`), also in the short `pkg/Type` form some
/// tools write.
pub fn names_type(schema_name: &str, type_name: &str) -> bool {
    if schema_name == type_name {
        return true;
    }
    match type_name.split_once("/msg/") {
        Some((pkg, ty)) => schema_name.split_once('/') == Some((pkg, ty)),
        None => false,
    }
}

/// Why a `Detection2DArray` schema text has a layout other than vision_msgs 3.x/4.x (the one decoded
/// here), or `None` if it looks compatible. vision_msgs 2.x (Foxy) put an `id` string first in
/// `ObjectHypothesisWithPose` and a `source_img` in `Detection2D`.
pub fn detection_layout_problem(schema_text: &str) -> Option<&'static str> {
    let declares = |field: &str| {
        schema_text.lines().any(|l| {
            let l = l.split('#').next().unwrap_or("").trim();
            l.split_whitespace().nth(1) == Some(field)
        })
    };
    if declares("source_img") || declares("is_tracking") || declares("tracking_id") {
        return Some(
            "vision_msgs 2.x layout (Detection2D with source_img/tracking fields); 4.x is needed",
        );
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_list_dependencies() {
        let text = definition(TF_MESSAGE).unwrap();
        assert!(text.starts_with("geometry_msgs/TransformStamped[] transforms\n"));
        assert!(text.contains(&format!(
            "{SEPARATOR}\nMSG: geometry_msgs/msg/Quaternion\nfloat64 x 0\n"
        )));
        assert_eq!(text.matches("MSG: ").count(), 6);
        assert!(definition("std_msgs/msg/String").is_none());
    }

    #[test]
    fn type_names() {
        assert!(names_type("sensor_msgs/msg/Image", IMAGE));
        assert!(names_type("sensor_msgs/Image", IMAGE));
        assert!(!names_type("sensor_msgs/msg/CompressedImage", IMAGE));
        assert!(detection_layout_problem(&definition(DETECTION_2D_ARRAY).unwrap()).is_none());
        assert!(
            detection_layout_problem("Header header\nsensor_msgs/Image source_img # x\n").is_some()
        );
    }
}
