//! MCAP recordings with ROS 2 CDR messages: [`McapSource`] reads posed RGB-D frames, [`McapWriter`] writes
//! them.
//!
//! Messages (ROS 2 Humble definitions, schema encoding `ros2msg`, message encoding `cdr`):
//! `sensor_msgs/msg/Image` depth (`16UC1` millimetres, 0 invalid; `32FC1` metres, NaN/inf/≤0 invalid),
//! color (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`) and instance labels (`mono16`/`16UC1`, 0 =
//! background); `sensor_msgs/msg/CameraInfo` (`k` row-major); `tf2_msgs/msg/TFMessage` on `/tf` and
//! `/tf_static`; `vision_msgs/msg/Detection2DArray` (vision_msgs 4.x: `id` = label value,
//! `results[0].hypothesis.class_id` = category, `score`). Topic names come from [`crate::io::McapTopics`].
//!
//! Layers: [`cdr`] (encoding), [`messages`] + [`schemas`] (typed messages and their definitions),
//! `images` (pixel formats), `tf` (transform tree), `container` (MCAP records), `index` (per-frame
//! index), `reader` and `writer`.

pub mod cdr;
mod container;
mod images;
mod index;
pub mod messages;
mod reader;
pub mod schemas;
mod tf;
mod writer;

use std::path::Path;

use super::SequenceError;

pub use images::{DEPTH_16UC1_UNITS_PER_METRE, DepthEncoding};
pub use index::{COLOR_MATCH_TOLERANCE_NS, TF_STATIC_TOPIC, TF_TOPIC};
pub use reader::McapSource;
pub use tf::EXTRAPOLATION_TOLERANCE_NS;
pub use writer::{DEFAULT_CHUNK_BYTES, DEFAULT_FIXED_FRAME, McapWriter, McapWriterOptions};

/// Whether the file starts with the MCAP magic bytes.
pub fn is_mcap(path: &Path) -> Result<bool, SequenceError> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| SequenceError::io("open", path, e))?;
    let mut buf = [0u8; 8];
    match f.read_exact(&mut buf) {
        Ok(()) => Ok(&buf == container::MAGIC),
        Err(_) => Ok(false),
    }
}
