//! rosbag2 bag folders: `metadata.yaml` (storage id, split files, topics and message counts, compression)
//! beside one or more storage files (`NAME_0.mcap`, `NAME_1.mcap`, ... or `NAME_0.db3`, ...), as
//! `ros2 bag record` writes them.
//!
//! The metadata is read for the list of files and for the message counts it promises (a bag whose recorder
//! was killed may hold fewer); the messages themselves come from the storage files.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::io::SequenceError;

/// Name of the metadata file of a bag folder.
pub const METADATA_FILE: &str = "metadata.yaml";

/// Storage plugin of a bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Storage {
    /// `mcap`: MCAP files.
    Mcap,
    /// `sqlite3`: SQLite databases (`.db3`).
    Sqlite,
}

/// How the bag's data is compressed by rosbag2 (independently of MCAP's own chunk compression).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BagCompression {
    /// Not compressed.
    None,
    /// Each message's payload is compressed with zstd (`compression_mode: MESSAGE`).
    MessageZstd,
}

/// One topic as `metadata.yaml` lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BagTopic {
    /// Topic name.
    pub name: String,
    /// Message type (`sensor_msgs/msg/CompressedImage`).
    pub type_name: String,
    /// Messages the metadata promises.
    pub message_count: u64,
}

/// What `metadata.yaml` says about a bag.
#[derive(Debug, Clone)]
pub struct BagInfo {
    /// The bag folder.
    pub folder: PathBuf,
    /// Format version of the metadata.
    pub version: u32,
    /// Storage plugin.
    pub storage: Storage,
    /// Storage files in recording order (absolute or relative to the current directory).
    pub files: Vec<PathBuf>,
    /// Topics with their promised message counts.
    pub topics: Vec<BagTopic>,
    /// rosbag2-level compression.
    pub compression: BagCompression,
    /// ROS distribution that wrote the bag, where recorded.
    pub ros_distro: String,
}

#[derive(Debug, Deserialize)]
struct MetadataFile {
    rosbag2_bagfile_information: Metadata,
}

#[derive(Debug, Deserialize)]
struct Metadata {
    #[serde(default)]
    version: u32,
    storage_identifier: String,
    #[serde(default)]
    relative_file_paths: Vec<String>,
    #[serde(default)]
    topics_with_message_count: Vec<TopicWithCount>,
    #[serde(default)]
    compression_format: String,
    #[serde(default)]
    compression_mode: String,
    #[serde(default)]
    ros_distro: String,
}

#[derive(Debug, Deserialize)]
struct TopicWithCount {
    topic_metadata: TopicMetadata,
    #[serde(default)]
    message_count: u64,
}

#[derive(Debug, Deserialize)]
struct TopicMetadata {
    name: String,
    #[serde(rename = "type")]
    type_name: String,
}

fn bad(folder: &Path, reason: impl std::fmt::Display) -> SequenceError {
    SequenceError::CorruptBag {
        path: folder.join(METADATA_FILE),
        reason: reason.to_string(),
    }
}

/// Whether `folder` is a rosbag2 bag folder (it has a `metadata.yaml`).
pub fn is_bag_folder(folder: &Path) -> bool {
    folder.join(METADATA_FILE).is_file()
}

/// Reads and checks the metadata of the bag folder `folder`.
///
/// Errors name `metadata.yaml` and what was wrong: not YAML of the rosbag2 layout, an unknown storage
/// plugin, FILE-mode or non-zstd compression, no files, a file that is missing or lies outside the folder.
pub fn read_metadata(folder: &Path) -> Result<BagInfo, SequenceError> {
    let path = folder.join(METADATA_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| SequenceError::io("read", &path, e))?;
    let file: MetadataFile = serde_yaml_ng::from_str(&text)
        .map_err(|e| bad(folder, format!("not rosbag2 metadata: {e}")))?;
    let m = file.rosbag2_bagfile_information;
    let storage = match m.storage_identifier.as_str() {
        "mcap" => Storage::Mcap,
        "sqlite3" => Storage::Sqlite,
        other => {
            return Err(bad(
                folder,
                format!("storage_identifier '{other}' is not supported (mcap or sqlite3)"),
            ));
        }
    };
    let compression = match (m.compression_mode.as_str(), m.compression_format.as_str()) {
        ("" | "NONE" | "none", _) => BagCompression::None,
        ("MESSAGE" | "message", "zstd") => BagCompression::MessageZstd,
        ("FILE" | "file", format) => {
            return Err(bad(
                folder,
                format!(
                    "compression_mode FILE ({format}) is not supported: the storage files are compressed whole; \
                     decompress them (e.g. `ros2 bag convert`, or `zstd -d` on each file and edit \
                     metadata.yaml) or record with MESSAGE mode or MCAP chunk compression"
                ),
            ));
        }
        (mode, format) => {
            return Err(bad(
                folder,
                format!(
                    "compression_mode '{mode}' with compression_format '{format}' is not supported (MESSAGE with zstd is)"
                ),
            ));
        }
    };
    if m.relative_file_paths.is_empty() {
        return Err(bad(folder, "relative_file_paths lists no storage file"));
    }
    let mut files = Vec::with_capacity(m.relative_file_paths.len());
    for name in &m.relative_file_paths {
        let relative = Path::new(name);
        // rosbag2 writes names relative to the folder (older versions prefix the folder's own name).
        let candidates = [
            folder.join(relative),
            folder.join(relative.file_name().unwrap_or(relative.as_os_str())),
        ];
        if relative.is_absolute()
            || relative
                .components()
                .any(|c| matches!(c, std::path::Component::ParentDir))
        {
            return Err(bad(
                folder,
                format!("storage file '{name}' lies outside the bag folder"),
            ));
        }
        let found = candidates
            .into_iter()
            .find(|p| p.is_file())
            .ok_or_else(|| {
                bad(
                    folder,
                    format!("storage file '{name}' listed in relative_file_paths does not exist"),
                )
            })?;
        files.push(found);
    }
    let topics = m
        .topics_with_message_count
        .into_iter()
        .map(|t| BagTopic {
            name: t.topic_metadata.name,
            type_name: t.topic_metadata.type_name,
            message_count: t.message_count,
        })
        .collect();
    Ok(BagInfo {
        folder: folder.to_path_buf(),
        version: m.version,
        storage,
        files,
        topics,
        compression,
        ros_distro: m.ros_distro,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, text: &str) {
        std::fs::write(dir.join(METADATA_FILE), text).unwrap();
    }

    const SQLITE_META: &str = "rosbag2_bagfile_information:
  version: 5
  storage_identifier: sqlite3
  duration:
    nanoseconds: 100
  starting_time:
    nanoseconds_since_epoch: 5
  message_count: 3
  topics_with_message_count:
    - topic_metadata:
        name: /tf
        type: tf2_msgs/msg/TFMessage
        serialization_format: cdr
        offered_qos_profiles: \"\"
      message_count: 3
  compression_format: \"\"
  compression_mode: \"\"
  relative_file_paths:
    - bag_0.db3
";

    #[test]
    fn reads_files_topics_and_counts() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), SQLITE_META);
        std::fs::write(dir.path().join("bag_0.db3"), b"x").unwrap();
        let info = read_metadata(dir.path()).unwrap();
        assert_eq!(info.storage, Storage::Sqlite);
        assert_eq!(info.version, 5);
        assert_eq!(info.files, vec![dir.path().join("bag_0.db3")]);
        assert_eq!(info.topics[0].message_count, 3);
        assert_eq!(info.compression, BagCompression::None);
    }

    #[test]
    fn bad_metadata_is_named() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), SQLITE_META);
        let e = read_metadata(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("bag_0.db3") && e.contains("does not exist"),
            "{e}"
        );
        write(dir.path(), &SQLITE_META.replace("bag_0.db3", "../x.db3"));
        let e = read_metadata(dir.path()).unwrap_err().to_string();
        assert!(e.contains("outside the bag folder"), "{e}");
        write(dir.path(), &SQLITE_META.replace("sqlite3", "rosbag_v1"));
        let e = read_metadata(dir.path()).unwrap_err().to_string();
        assert!(e.contains("rosbag_v1"), "{e}");
        write(
            dir.path(),
            &SQLITE_META
                .replace("compression_format: \"\"", "compression_format: zstd")
                .replace("compression_mode: \"\"", "compression_mode: FILE"),
        );
        let e = read_metadata(dir.path()).unwrap_err().to_string();
        assert!(e.contains("FILE"), "{e}");
        write(dir.path(), "rosbag2_bagfile_information: [1, 2");
        let e = read_metadata(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("metadata.yaml") && e.contains("not rosbag2 metadata"),
            "{e}"
        );
    }
}
