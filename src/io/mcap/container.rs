//! The MCAP container: one streaming pass over a file's records (schemas, channels, messages, chunks), and
//! random access to single messages afterwards through the locations that pass recorded.
//!
//! The pass uses the `mcap` crate's sans-io [`LinearReader`] over a buffered file, so memory stays at one
//! chunk. Every message's location is the file offset of its chunk and the message record's offset in the
//! decompressed chunk (the same offset an MCAP message index stores), or the file offset of a message
//! outside chunks. Indexed and unindexed files are read the same way; loading a message later reads and
//! decompresses just its chunk.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use mcap::records::{MessageHeader, Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::io::SequenceError;

/// MCAP magic bytes at the start and end of every file.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
/// Opcode and length prefix of every record.
const RECORD_PREFIX_LEN: u64 = 9;
/// Largest decompressed chunk accepted (1 GiB): a corrupt size field must not make the reader allocate
/// without bound. Recorders write chunks of a few MiB.
pub const MAX_CHUNK_BYTES: u64 = 1 << 30;
/// Read buffer of the streaming pass.
const READ_BUFFER_BYTES: usize = 1 << 20;

/// A schema record.
#[derive(Debug, Clone)]
pub struct SchemaDef {
    /// Type name (`sensor_msgs/msg/Image`).
    pub name: String,
    /// Schema encoding (`ros2msg`).
    pub encoding: String,
    /// Schema text.
    pub data: Vec<u8>,
}

/// A channel record with its schema.
#[derive(Debug, Clone)]
pub struct ChannelDef {
    /// Channel id.
    pub id: u16,
    /// Topic name.
    pub topic: String,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
    /// The schema, if the channel has one.
    pub schema: Option<SchemaDef>,
}

/// Where a message is stored in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageLocation {
    /// In chunk `chunk` (index into [`Scan::chunks`]), at record offset `offset` of the decompressed chunk.
    Chunk {
        /// Index of the chunk.
        chunk: usize,
        /// Record offset in the decompressed chunk.
        offset: u64,
    },
    /// A message record outside chunks: file offset of its opcode and its body length.
    Direct {
        /// File offset of the record.
        offset: u64,
        /// Body length in bytes.
        len: u64,
    },
}

/// A chunk record: file offset of its opcode and its body length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkSpan {
    /// File offset of the record.
    pub offset: u64,
    /// Body length in bytes.
    pub len: u64,
}

/// What the streaming pass found besides the messages it handed out.
#[derive(Debug, Clone, Default)]
pub struct Scan {
    /// Channels by id.
    pub channels: BTreeMap<u16, ChannelDef>,
    /// Chunk records in file order.
    pub chunks: Vec<ChunkSpan>,
    /// Profile of the header record (`ros2`).
    pub profile: String,
    /// Library that wrote the file.
    pub library: String,
}

fn corrupt(path: &Path, reason: impl std::fmt::Display) -> SequenceError {
    SequenceError::CorruptMcap {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// Feeds a sans-io reader from a list of in-memory slices.
fn feed(reader: &mut LinearReader, parts: &mut [&[u8]], need: usize) {
    let part = parts.iter_mut().find(|p| !p.is_empty());
    match part {
        Some(part) => {
            let n = need.min(part.len());
            reader.insert(n).copy_from_slice(&part[..n]);
            reader.notify_read(n);
            *part = &part[n..];
        }
        None => reader.notify_read(0),
    }
}

/// Calls `visit(offset, opcode, body)` for every record of a chunk record `body`, with the record's offset
/// in the decompressed chunk. Checks the chunk CRC before the first record.
pub fn for_each_chunk_record(
    body: &[u8],
    mut visit: impl FnMut(u64, u8, &[u8]) -> Result<(), SequenceError>,
    path: &Path,
    chunk_offset: u64,
) -> Result<(), SequenceError> {
    let at =
        |e: &dyn std::fmt::Display| corrupt(path, format!("chunk at byte {chunk_offset}: {e}"));
    let header = match mcap::parse_record(op::CHUNK, body) {
        Ok(Record::Chunk { header, .. }) => header,
        Ok(_) => return Err(at(&"not a chunk record")),
        Err(e) => return Err(at(&e)),
    };
    if header.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(at(&format!(
            "uncompressed size {} exceeds the {} byte limit",
            header.uncompressed_size, MAX_CHUNK_BYTES
        )));
    }
    let limit = (header.uncompressed_size.max(body.len() as u64)) as usize;
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let prefix = {
        let mut p = [0u8; RECORD_PREFIX_LEN as usize];
        p[0] = op::CHUNK;
        p[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
        p
    };
    let mut parts: [&[u8]; 2] = [&prefix, body];
    let mut offset = 0u64;
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| at(&e))? {
            LinearReadEvent::ReadRequest(need) => feed(&mut reader, &mut parts, need),
            LinearReadEvent::Record { opcode, data } => {
                visit(offset, opcode, data)?;
                offset += RECORD_PREFIX_LEN + data.len() as u64;
            }
        }
    }
    Ok(())
}

/// Reads `len` bytes at `offset` of `file`.
fn read_at(file: &mut File, path: &Path, offset: u64, len: u64) -> Result<Vec<u8>, SequenceError> {
    let file_len = file
        .metadata()
        .map_err(|e| SequenceError::io("read", path, e))?
        .len();
    if offset.checked_add(len).is_none_or(|end| end > file_len) {
        return Err(corrupt(
            path,
            format!("record at byte {offset} of {len} bytes runs past the end ({file_len} bytes)"),
        ));
    }
    file.seek(SeekFrom::Start(offset))
        .map_err(|e| SequenceError::io("seek in", path, e))?;
    let mut buf = vec![0u8; len as usize];
    file.read_exact(&mut buf)
        .map_err(|e| SequenceError::io("read", path, e))?;
    Ok(buf)
}

/// The stored payload of a message record body.
fn message_payload(body: &[u8]) -> Option<(MessageHeader, Vec<u8>)> {
    match mcap::parse_record(op::MESSAGE, body) {
        Ok(Record::Message { header, data }) => Some((header, data.into_owned())),
        _ => None,
    }
}

/// Loads the payloads of the messages at `locations` (any order; results in the same order), reading and
/// decompressing each chunk involved once.
pub fn load_messages(
    path: &Path,
    chunks: &[ChunkSpan],
    locations: &[MessageLocation],
) -> Result<Vec<Vec<u8>>, SequenceError> {
    let mut file = File::open(path).map_err(|e| SequenceError::io("open", path, e))?;
    let mut out: Vec<Option<Vec<u8>>> = vec![None; locations.len()];
    // Chunk index -> [(record offset, output slot)].
    let mut by_chunk: BTreeMap<usize, Vec<(u64, usize)>> = BTreeMap::new();
    for (slot, loc) in locations.iter().enumerate() {
        match *loc {
            MessageLocation::Chunk { chunk, offset } => {
                by_chunk.entry(chunk).or_default().push((offset, slot))
            }
            MessageLocation::Direct { offset, len } => {
                let body = read_at(
                    &mut file,
                    path,
                    offset.saturating_add(RECORD_PREFIX_LEN),
                    len,
                )?;
                let (_, data) = message_payload(&body)
                    .ok_or_else(|| corrupt(path, format!("no message record at byte {offset}")))?;
                out[slot] = Some(data);
            }
        }
    }
    for (chunk, wanted) in by_chunk {
        let span = chunks
            .get(chunk)
            .ok_or_else(|| corrupt(path, format!("no chunk number {chunk}")))?;
        let body = read_at(
            &mut file,
            path,
            span.offset.saturating_add(RECORD_PREFIX_LEN),
            span.len,
        )?;
        for_each_chunk_record(
            &body,
            |offset, opcode, data| {
                for &(_, slot) in wanted.iter().filter(|(o, _)| *o == offset) {
                    if opcode != op::MESSAGE {
                        return Err(corrupt(
                            path,
                            format!(
                                "chunk at byte {}: no message at offset {offset}",
                                span.offset
                            ),
                        ));
                    }
                    out[slot] = message_payload(data).map(|(_, d)| d);
                }
                Ok(())
            },
            path,
            span.offset,
        )?;
    }
    out.into_iter()
        .zip(locations)
        .map(|(data, loc)| {
            data.ok_or_else(|| {
                corrupt(
                    path,
                    format!("message at {loc:?} not found (file changed?)"),
                )
            })
        })
        .collect()
}

/// A message handed out by [`scan`].
pub struct ScannedMessage<'a> {
    /// Its channel.
    pub channel: &'a ChannelDef,
    /// Log time, nanoseconds.
    pub log_time: u64,
    /// Payload (CDR for ROS 2).
    pub data: &'a [u8],
    /// Where it is stored.
    pub location: MessageLocation,
}

/// Record handling shared by top-level and chunk records.
struct Linker<'p, F> {
    path: &'p Path,
    schemas: BTreeMap<u16, SchemaDef>,
    scan: Scan,
    visit: F,
}

impl<F: FnMut(ScannedMessage<'_>) -> Result<(), SequenceError>> Linker<'_, F> {
    fn record(
        &mut self,
        opcode: u8,
        body: &[u8],
        location: MessageLocation,
    ) -> Result<(), SequenceError> {
        let path = self.path;
        let parse = |opcode| {
            mcap::parse_record(opcode, body)
                .map_err(|e| corrupt(path, format!("{location:?}: {e}")))
        };
        match opcode {
            op::HEADER => {
                if let Record::Header(h) = parse(opcode)? {
                    self.scan.profile = h.profile;
                    self.scan.library = h.library;
                }
            }
            op::SCHEMA => {
                if let Record::Schema { header, data } = parse(opcode)? {
                    if header.id == 0 {
                        return Err(corrupt(path, "schema with id 0"));
                    }
                    let def = SchemaDef {
                        name: header.name,
                        encoding: header.encoding,
                        data: data.into_owned(),
                    };
                    self.schemas.insert(header.id, def);
                }
            }
            op::CHANNEL => {
                if let Record::Channel(c) = parse(opcode)? {
                    let schema = match c.schema_id {
                        0 => None,
                        id => Some(self.schemas.get(&id).cloned().ok_or_else(|| {
                            corrupt(
                                path,
                                format!("channel '{}' refers to unknown schema {id}", c.topic),
                            )
                        })?),
                    };
                    let def = ChannelDef {
                        id: c.id,
                        topic: c.topic,
                        message_encoding: c.message_encoding,
                        schema,
                    };
                    self.scan.channels.insert(c.id, def);
                }
            }
            op::MESSAGE => {
                if let Record::Message { header, data } = parse(opcode)? {
                    let channel = self.scan.channels.get(&header.channel_id).ok_or_else(|| {
                        corrupt(
                            path,
                            format!(
                                "message at {location:?} on unknown channel {}",
                                header.channel_id
                            ),
                        )
                    })?;
                    (self.visit)(ScannedMessage {
                        channel,
                        log_time: header.log_time,
                        data: &data,
                        location,
                    })?;
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// Streams over every record of the file once, calling `visit` for each message in file order.
pub fn scan(
    path: &Path,
    visit: impl FnMut(ScannedMessage<'_>) -> Result<(), SequenceError>,
) -> Result<Scan, SequenceError> {
    let file = File::open(path).map_err(|e| SequenceError::io("open", path, e))?;
    let file_len = file
        .metadata()
        .map_err(|e| SequenceError::io("read", path, e))?
        .len();
    let mut input = BufReader::with_capacity(READ_BUFFER_BYTES, file);
    // No record can be longer than the file: bounds every allocation a corrupt length could ask for.
    let limit = usize::try_from(file_len).unwrap_or(usize::MAX);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_record_length_limit(limit)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true),
    );
    let mut linker = Linker {
        path,
        schemas: BTreeMap::new(),
        scan: Scan::default(),
        visit,
    };
    let mut offset = MAGIC.len() as u64;
    while let Some(event) = reader.next_event() {
        let event = event.map_err(|e| match e {
            // A length that runs past the end of the file is a cut-off file, the common case (a
            // recorder that was killed, a partial copy), and is named as such.
            mcap::McapError::RecordTooLarge { opcode, len }
                if offset.saturating_add(RECORD_PREFIX_LEN).saturating_add(len) > file_len =>
            {
                corrupt(
                    path,
                    format!(
                        "truncated: the record (opcode {opcode:#04x}) at byte {offset} needs {len} bytes, but the \
                         {file_len}-byte file ends {} bytes after its header",
                        file_len.saturating_sub(offset.saturating_add(RECORD_PREFIX_LEN))
                    ),
                )
            }
            mcap::McapError::UnexpectedEof => corrupt(
                path,
                format!("truncated: the {file_len}-byte file ends inside the record at byte {offset}"),
            ),
            e => corrupt(path, format!("after byte {offset}: {e}")),
        })?;
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let n = loop {
                    match input.read(reader.insert(need)) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => return Err(SequenceError::io("read", path, e)),
                    }
                };
                reader.notify_read(n);
            }
            LinearReadEvent::Record { opcode, data } => {
                let record_offset = offset;
                let len = data.len() as u64;
                offset += RECORD_PREFIX_LEN + len;
                if opcode == op::CHUNK {
                    let chunk = linker.scan.chunks.len();
                    linker.scan.chunks.push(ChunkSpan {
                        offset: record_offset,
                        len,
                    });
                    for_each_chunk_record(
                        data,
                        |inner, opcode, body| {
                            linker.record(
                                opcode,
                                body,
                                MessageLocation::Chunk {
                                    chunk,
                                    offset: inner,
                                },
                            )
                        },
                        path,
                        record_offset,
                    )?;
                } else {
                    linker.record(
                        opcode,
                        data,
                        MessageLocation::Direct {
                            offset: record_offset,
                            len,
                        },
                    )?;
                }
            }
        }
    }
    Ok(linker.scan)
}
