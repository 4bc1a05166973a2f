//! ROS 2 recordings with CDR messages: MCAP files, rosbag2 bag folders (`metadata.yaml` with split MCAP or
//! SQLite storage files) and bare `.db3` files. [`McapSource`] reads posed RGB-D frames from any of them,
//! [`McapWriter`] writes MCAP.
//!
//! Messages (ROS 2 Humble definitions, schema encoding `ros2msg`, message encoding `cdr`):
//! `sensor_msgs/msg/Image` depth (`16UC1` millimetres, 0 invalid; `32FC1` metres, NaN/inf/≤0 invalid),
//! color (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`) and instance labels (`mono16`/`16UC1`, 0 =
//! background); `sensor_msgs/msg/CameraInfo` (`k` row-major); `tf2_msgs/msg/TFMessage` on `/tf` and
//! `/tf_static`; `vision_msgs/msg/Detection2DArray` (vision_msgs 4.x: `id` = label value,
//! `results[0].hypothesis.class_id` = category, `score`). Topic names come from [`crate::io::McapTopics`].
//!
//! Color and depth may also be `sensor_msgs/msg/CompressedImage` (image_transport's `compressed` JPEG/PNG
//! and `compressedDepth` PNG/RVL, see `compressed`); a CameraInfo with lens distortion is undistorted;
//! depth on another optical frame than color is registered to the color camera; poses may come from an
//! Odometry or PoseStamped topic instead of `/tf`.
//!
//! Layers: [`cdr`] (encoding), [`messages`] + [`schemas`] (typed messages and their definitions),
//! `images` and `compressed` (pixel formats), `tf` (transform tree), `container` (MCAP records),
//! `sqlite` (rosbag2's SQLite storage), `bag` (`metadata.yaml`), `store` (messages of one or several
//! storage files), `index` (per-frame index), `register` (depth to color), `reader` and `writer`.

pub mod bag;
pub mod cdr;
pub mod compressed;
mod container;
mod images;
mod index;
pub mod messages;
mod reader;
mod register;
pub mod schemas;
mod sqlite;
mod store;
mod tf;
mod writer;

use std::path::Path;

use super::SequenceError;

pub use bag::is_bag_folder;
pub use images::{DEPTH_16UC1_UNITS_PER_METRE, DepthEncoding};
pub use index::{COLOR_MATCH_TOLERANCE_NS, TF_STATIC_TOPIC, TF_TOPIC};
pub use reader::McapSource;
pub use tf::EXTRAPOLATION_TOLERANCE_NS;
pub use writer::{DEFAULT_CHUNK_BYTES, DEFAULT_FIXED_FRAME, McapWriter, McapWriterOptions};

/// Whether the file starts with the MCAP magic bytes.
pub fn is_mcap(path: &Path) -> Result<bool, SequenceError> {
    starts_with(path, container::MAGIC)
}

/// Whether the file starts with the SQLite magic bytes (a rosbag2 `.db3`).
pub fn is_sqlite(path: &Path) -> Result<bool, SequenceError> {
    starts_with(path, sqlite::SQLITE_MAGIC)
}

/// Whether the file's first bytes are `magic` (a shorter file is not).
fn starts_with(path: &Path, magic: &[u8]) -> Result<bool, SequenceError> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(|e| SequenceError::io("open", path, e))?;
    let mut buf = Vec::with_capacity(magic.len());
    f.take(magic.len() as u64)
        .read_to_end(&mut buf)
        .map_err(|e| SequenceError::io("read", path, e))?;
    Ok(buf == magic)
}
