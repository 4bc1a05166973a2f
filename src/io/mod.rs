//! Posed RGB-D sequences: the [`Frame`] and [`Sequence`] model, and readers and writers for the supported
//! formats (MCAP with ROS 2 CDR messages, the sdfest folder layout, TUM RGB-D, Redwood `.log`
//! trajectories and single RGB-D pairs).

mod error;
mod frame;
mod image;
mod open;
mod sequence;
mod text;

pub mod coco;
pub mod folder;
pub mod inspect;
pub mod mcap;
pub mod png_sequence;
pub mod redwood;
pub mod single;
pub mod tum;

pub use error::SequenceError;

/// How many frame numbers a warning lists before "…".
pub const LISTED_FRAMES: usize = 5;

/// The first [`LISTED_FRAMES`] of `numbers`, comma-separated, with "…" when there are more: for warnings
/// that count dropped frames and name the first few.
pub fn first_frames<T: std::fmt::Display>(numbers: &[T]) -> String {
    let mut text: Vec<String> = numbers
        .iter()
        .take(LISTED_FRAMES)
        .map(ToString::to_string)
        .collect();
    if numbers.len() > LISTED_FRAMES {
        text.push("…".into());
    }
    text.join(", ")
}
pub use frame::{Frame, Instance, InstanceMasks};
pub use image::{
    ColorImage, DepthImage, LabelImage, backproject_depth, backproject_depth_pixels,
    write_atomically,
};
pub use open::open_source;
pub use sequence::{
    FrameMeta, FrameSource, McapTopics, MemorySource, MissingPose, ReadOptions, Sequence,
    SequenceFormat, SequenceInfo,
};
