//! Where a recording's messages are stored: one MCAP file, or the storage files of a rosbag2 bag folder
//! (split MCAP files or SQLite databases), read as one recording. [`Store::scan`] streams over every
//! message once; [`Store::load`] fetches single messages afterwards by the location the scan reported.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::bag::{self, BagCompression, BagInfo, Storage};
use super::container::{self, ChannelDef, ChunkSpan, MessageLocation};
use super::sqlite;
use crate::io::SequenceError;

/// Largest decompressed size of one zstd-compressed message (rosbag2 MESSAGE mode), bytes: bounds what a
/// corrupt frame header could make the reader allocate.
const MAX_MESSAGE_BYTES: usize = 1 << 30;

/// Where one message is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StoredAt {
    /// In MCAP file number `file`.
    Mcap {
        /// Index of the storage file.
        file: usize,
        /// Location in that file.
        at: MessageLocation,
    },
    /// Row `row` of the `messages` table of SQLite file number `file`.
    Sqlite {
        /// Index of the storage file.
        file: usize,
        /// Row id.
        row: i64,
    },
}

impl StoredAt {
    fn file(&self) -> usize {
        match *self {
            StoredAt::Mcap { file, .. } | StoredAt::Sqlite { file, .. } => file,
        }
    }
}

/// A message handed out by [`Store::scan`].
pub struct StoredMessage<'a> {
    /// The storage file that holds it.
    pub file: &'a Path,
    /// Its channel (topic, encoding, schema); ids are per file.
    pub channel: &'a ChannelDef,
    /// Index of the storage file, which with the channel id identifies the channel.
    pub file_index: usize,
    /// Log (receive) time, nanoseconds.
    pub log_time: u64,
    /// Payload (CDR), decompressed.
    pub data: &'a [u8],
    /// Where it is stored.
    pub location: StoredAt,
}

/// What the scan of one storage file found besides its messages.
#[derive(Debug, Clone, Default)]
pub struct FileSummary {
    /// The file.
    pub path: PathBuf,
    /// MCAP profile (`ros2`); empty for SQLite.
    pub profile: String,
    /// Library that wrote an MCAP file; empty for SQLite.
    pub library: String,
    /// Chunks of an MCAP file.
    pub chunks: usize,
    /// Messages in the file.
    pub messages: u64,
}

/// The storage of a recording.
#[derive(Debug, Clone)]
pub struct Store {
    storage: Storage,
    files: Vec<PathBuf>,
    chunks: Vec<Vec<ChunkSpan>>,
    compression: BagCompression,
    bag: Option<BagInfo>,
}

fn decompress(
    compression: BagCompression,
    file: &Path,
    data: &[u8],
) -> Result<Option<Vec<u8>>, SequenceError> {
    match compression {
        BagCompression::None => Ok(None),
        BagCompression::MessageZstd => {
            let mut out = Vec::new();
            let mut decoder =
                zstd::stream::read::Decoder::new(data).map_err(|e| SequenceError::CorruptBag {
                    path: file.to_path_buf(),
                    reason: format!("zstd message: {e}"),
                })?;
            use std::io::Read;
            (&mut decoder)
                .take(MAX_MESSAGE_BYTES as u64 + 1)
                .read_to_end(&mut out)
                .map_err(|e| SequenceError::CorruptBag {
                    path: file.to_path_buf(),
                    reason: format!("zstd-compressed message does not decompress: {e}"),
                })?;
            if out.len() > MAX_MESSAGE_BYTES {
                return Err(SequenceError::CorruptBag {
                    path: file.to_path_buf(),
                    reason: format!(
                        "a message decompresses to more than {MAX_MESSAGE_BYTES} bytes"
                    ),
                });
            }
            Ok(Some(out))
        }
    }
}

impl Store {
    /// One MCAP file.
    pub fn mcap_file(path: &Path) -> Self {
        Self::files(Storage::Mcap, vec![path.to_path_buf()])
    }

    /// One rosbag2 SQLite file (`.db3`) opened without its folder.
    pub fn sqlite_file(path: &Path) -> Self {
        Self::files(Storage::Sqlite, vec![path.to_path_buf()])
    }

    fn files(storage: Storage, files: Vec<PathBuf>) -> Self {
        Self {
            storage,
            chunks: vec![Vec::new(); files.len()],
            files,
            compression: BagCompression::None,
            bag: None,
        }
    }

    /// The storage files of the bag folder `folder`, from its `metadata.yaml`.
    pub fn bag_folder(folder: &Path) -> Result<Self, SequenceError> {
        let info = bag::read_metadata(folder)?;
        let mut store = Self::files(info.storage, info.files.clone());
        store.compression = info.compression;
        store.bag = Some(info);
        Ok(store)
    }

    /// The bag's metadata, for a bag folder.
    pub fn bag(&self) -> Option<&BagInfo> {
        self.bag.as_ref()
    }

    /// The storage file that holds the message at `at`, for a bag folder (whose own path names no
    /// file); `None` for a one-file recording.
    pub fn file_of(&self, at: &StoredAt) -> Option<&Path> {
        self.bag.as_ref()?;
        self.files.get(at.file()).map(PathBuf::as_path)
    }

    /// The storage plugin.
    pub fn storage(&self) -> Storage {
        self.storage
    }

    /// Streams over every message of every file (files in recording order, messages in file order),
    /// recording what [`Store::load`] needs.
    pub fn scan(
        &mut self,
        mut visit: impl FnMut(StoredMessage<'_>) -> Result<(), SequenceError>,
    ) -> Result<Vec<FileSummary>, SequenceError> {
        let mut summaries = Vec::with_capacity(self.files.len());
        let compression = self.compression;
        for (file_index, path) in self.files.iter().enumerate() {
            let mut messages = 0u64;
            let mut summary = FileSummary {
                path: path.clone(),
                ..FileSummary::default()
            };
            let mut handle = |channel: &ChannelDef,
                              log_time: u64,
                              data: &[u8],
                              location: StoredAt|
             -> Result<(), SequenceError> {
                messages += 1;
                let owned = decompress(compression, path, data)?;
                visit(StoredMessage {
                    file: path,
                    channel,
                    file_index,
                    log_time,
                    data: owned.as_deref().unwrap_or(data),
                    location,
                })
            };
            match self.storage {
                Storage::Mcap => {
                    let scan = container::scan(path, |m| {
                        handle(
                            m.channel,
                            m.log_time,
                            m.data,
                            StoredAt::Mcap {
                                file: file_index,
                                at: m.location,
                            },
                        )
                    })?;
                    summary.profile = scan.profile;
                    summary.library = scan.library;
                    summary.chunks = scan.chunks.len();
                    if let Some(slot) = self.chunks.get_mut(file_index) {
                        *slot = scan.chunks;
                    }
                }
                Storage::Sqlite => {
                    sqlite::scan(path, |m| {
                        handle(
                            m.channel,
                            m.log_time,
                            m.data,
                            StoredAt::Sqlite {
                                file: file_index,
                                row: m.row,
                            },
                        )
                    })?;
                }
            }
            summary.messages = messages;
            summaries.push(summary);
        }
        Ok(summaries)
    }

    /// The payloads of the messages at `locations` (results in the same order), decompressed; each
    /// file and MCAP chunk involved is read once.
    pub fn load(&self, locations: &[StoredAt]) -> Result<Vec<Vec<u8>>, SequenceError> {
        let mut out: Vec<Option<Vec<u8>>> = vec![None; locations.len()];
        let mut by_file: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (slot, loc) in locations.iter().enumerate() {
            by_file.entry(loc.file()).or_default().push(slot);
        }
        for (file, slots) in by_file {
            let path = self
                .files
                .get(file)
                .ok_or_else(|| SequenceError::CorruptBag {
                    path: self.files.first().cloned().unwrap_or_default(),
                    reason: format!("no storage file number {file}"),
                })?;
            let payloads = match self.storage {
                Storage::Mcap => {
                    let at: Vec<MessageLocation> = slots
                        .iter()
                        .filter_map(|&s| match locations.get(s) {
                            Some(StoredAt::Mcap { at, .. }) => Some(*at),
                            _ => None,
                        })
                        .collect();
                    let chunks = self.chunks.get(file).map(Vec::as_slice).unwrap_or(&[]);
                    container::load_messages(path, chunks, &at)?
                }
                Storage::Sqlite => {
                    let rows: Vec<i64> = slots
                        .iter()
                        .filter_map(|&s| match locations.get(s) {
                            Some(StoredAt::Sqlite { row, .. }) => Some(*row),
                            _ => None,
                        })
                        .collect();
                    sqlite::load_rows(path, &rows)?
                }
            };
            if payloads.len() != slots.len() {
                return Err(SequenceError::CorruptBag {
                    path: path.clone(),
                    reason: "a message location does not match the file's storage".into(),
                });
            }
            for (slot, data) in slots.into_iter().zip(payloads) {
                let data = match decompress(self.compression, path, &data)? {
                    Some(d) => d,
                    None => data,
                };
                if let Some(o) = out.get_mut(slot) {
                    *o = Some(data);
                }
            }
        }
        out.into_iter()
            .map(|d| {
                d.ok_or_else(|| SequenceError::CorruptBag {
                    path: self.files.first().cloned().unwrap_or_default(),
                    reason: "a message was not found (file changed?)".into(),
                })
            })
            .collect()
    }
}
