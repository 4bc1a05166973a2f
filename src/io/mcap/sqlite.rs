//! rosbag2's SQLite storage (`.db3`, the default of ROS 2 Foxy to Humble): a `topics` table (id, name, type,
//! serialization format), a `messages` table (id, topic id, receive time in nanoseconds, CDR payload) and,
//! from ROS 2 Iron on, a `message_definitions` table with each type's `.msg` text.
//!
//! SQLite is compiled into the binary (`rusqlite`'s `bundled` feature), so no system library is needed.
//! Files are opened read-only; a damaged file gives [`SequenceError::CorruptBag`], never a panic.

use std::collections::BTreeMap;
use std::path::Path;

use rusqlite::{Connection, OpenFlags};

use super::container::{ChannelDef, SchemaDef};
use super::schemas;
use crate::io::SequenceError;

/// The first 16 bytes of every SQLite 3 database file.
pub const SQLITE_MAGIC: &[u8; 16] = b"SQLite format 3\0";

fn corrupt(path: &Path, reason: impl std::fmt::Display) -> SequenceError {
    SequenceError::CorruptBag {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

fn open(path: &Path) -> Result<Connection, SequenceError> {
    Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(|e| corrupt(path, format!("cannot open as SQLite: {e}")))
}

/// Whether `table` exists in the database.
fn has_table(db: &Connection, path: &Path, table: &str) -> Result<bool, SequenceError> {
    db.query_row(
        "SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = ?1",
        [table],
        |row| row.get::<_, i64>(0),
    )
    .map(|n| n > 0)
    .map_err(|e| corrupt(path, format!("not a readable SQLite database: {e}")))
}

/// The topics of a bag file as channels, by topic id, with the message definitions where the file has
/// them (the schema text is empty otherwise: the type name alone identifies the layout).
fn channels(db: &Connection, path: &Path) -> Result<BTreeMap<i64, ChannelDef>, SequenceError> {
    for table in ["topics", "messages"] {
        if !has_table(db, path, table)? {
            return Err(corrupt(
                path,
                format!("no '{table}' table: not a rosbag2 SQLite file"),
            ));
        }
    }
    let mut definitions: BTreeMap<String, (String, Vec<u8>)> = BTreeMap::new();
    if has_table(db, path, "message_definitions")? {
        let mut stmt = db
            .prepare(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions",
            )
            .map_err(|e| corrupt(path, format!("message_definitions: {e}")))?;
        let rows = stmt
            .query_map([], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                ))
            })
            .map_err(|e| corrupt(path, format!("message_definitions: {e}")))?;
        for row in rows {
            let (ty, encoding, text) =
                row.map_err(|e| corrupt(path, format!("message_definitions: {e}")))?;
            // rosbag2 writes `unknown` (and no text) where it had no definition: as if there were none.
            if encoding != "unknown" {
                definitions.insert(ty, (encoding, text.into_bytes()));
            }
        }
    }
    let mut stmt = db
        .prepare("SELECT id, name, type, serialization_format FROM topics")
        .map_err(|e| corrupt(path, format!("topics table: {e}")))?;
    let rows = stmt
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, String>(2)?,
                r.get::<_, String>(3)?,
            ))
        })
        .map_err(|e| corrupt(path, format!("topics table: {e}")))?;
    let mut out = BTreeMap::new();
    for row in rows {
        let (id, topic, ty, serialization) =
            row.map_err(|e| corrupt(path, format!("topics table: {e}")))?;
        let channel_id = u16::try_from(id).map_err(|_| {
            corrupt(
                path,
                format!("topic '{topic}' has the id {id}, outside 0..65535"),
            )
        })?;
        let (encoding, data) = definitions
            .get(&ty)
            .cloned()
            .unwrap_or_else(|| (schemas::SCHEMA_ENCODING.to_owned(), Vec::new()));
        out.insert(
            id,
            ChannelDef {
                id: channel_id,
                topic,
                message_encoding: serialization,
                schema: Some(SchemaDef {
                    name: ty,
                    encoding,
                    data,
                }),
            },
        );
    }
    Ok(out)
}

/// A message of [`scan`]: its topic, receive time (ns), payload and row id.
pub struct SqliteMessage<'a> {
    /// The topic's channel.
    pub channel: &'a ChannelDef,
    /// Receive time, nanoseconds.
    pub log_time: u64,
    /// CDR payload.
    pub data: &'a [u8],
    /// Row id in the `messages` table.
    pub row: i64,
}

/// Calls `visit` for every message of the file, in row order; returns the channels.
pub fn scan(
    path: &Path,
    mut visit: impl FnMut(SqliteMessage<'_>) -> Result<(), SequenceError>,
) -> Result<BTreeMap<i64, ChannelDef>, SequenceError> {
    let db = open(path)?;
    let channels = channels(&db, path)?;
    let mut stmt = db
        .prepare("SELECT id, topic_id, timestamp, data FROM messages ORDER BY id")
        .map_err(|e| corrupt(path, format!("messages table: {e}")))?;
    let mut rows = stmt
        .query([])
        .map_err(|e| corrupt(path, format!("messages table: {e}")))?;
    while let Some(row) = rows
        .next()
        .map_err(|e| corrupt(path, format!("messages table: {e}")))?
    {
        let read = |e: rusqlite::Error| corrupt(path, format!("messages table: {e}"));
        let id: i64 = row.get(0).map_err(read)?;
        let topic_id: i64 = row.get(1).map_err(read)?;
        let timestamp: i64 = row.get(2).map_err(read)?;
        let data = row.get_ref(3).map_err(read)?;
        let data = data
            .as_blob()
            .map_err(|_| corrupt(path, format!("message row {id}: data is not a blob")))?;
        let channel = channels.get(&topic_id).ok_or_else(|| {
            corrupt(
                path,
                format!("message row {id} refers to unknown topic id {topic_id}"),
            )
        })?;
        visit(SqliteMessage {
            channel,
            log_time: u64::try_from(timestamp).unwrap_or(0),
            data,
            row: id,
        })?;
    }
    Ok(channels)
}

/// Loads the payloads of the messages with the given row ids (results in the same order).
pub fn load_rows(path: &Path, rows: &[i64]) -> Result<Vec<Vec<u8>>, SequenceError> {
    let db = open(path)?;
    let mut stmt = db
        .prepare("SELECT data FROM messages WHERE id = ?1")
        .map_err(|e| corrupt(path, format!("messages table: {e}")))?;
    rows.iter()
        .map(|&row| {
            stmt.query_row([row], |r| r.get::<_, Vec<u8>>(0))
                .map_err(|e| corrupt(path, format!("message row {row}: {e} (file changed?)")))
        })
        .collect()
}
