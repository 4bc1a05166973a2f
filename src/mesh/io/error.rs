//! Errors of the mesh readers and writers. Every variant names the file and where in it the fault is.

use std::path::PathBuf;

use crate::io::SequenceError;

/// What went wrong while reading or writing a triangle mesh file.
#[derive(Debug, thiserror::Error)]
pub enum MeshIoError {
    /// An operating-system error on a file (missing, unreadable, ...).
    #[error("cannot {action} {}: {cause}", path.display())]
    Io {
        /// What was attempted ("read", "create", ...).
        action: &'static str,
        /// The file at fault.
        path: PathBuf,
        /// The underlying error.
        cause: std::io::Error,
    },
    /// The extension names no supported mesh format.
    #[error(
        "{}: unknown mesh extension '{extension}' (expected obj, stl, ply, gltf or glb)",
        path.display()
    )]
    UnknownExtension {
        /// The file given.
        path: PathBuf,
        /// The extension found (empty when there is none).
        extension: String,
    },
    /// A text file (OBJ, ASCII STL, ASCII PLY, PLY header) has a malformed line.
    #[error("{}:{line}: {reason}", path.display())]
    BadLine {
        /// The file at fault.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        reason: String,
    },
    /// Binary content (binary STL or PLY, GLB, glTF buffers) is invalid at a known place.
    #[error("{}: {at}: {reason}", path.display())]
    BadBinary {
        /// The file at fault.
        path: PathBuf,
        /// Where: element and byte offset, e.g. "face 3 at byte 1024".
        at: String,
        /// What was wrong.
        reason: String,
    },
    /// Binary data ended before what the header or count promised.
    #[error("{}: truncated: {what} needs {needed} bytes from byte {offset}, file has {len}", path.display())]
    Truncated {
        /// The file at fault.
        path: PathBuf,
        /// What was being read, e.g. "triangle 7" or "buffer 0".
        what: String,
        /// Byte offset where the read started.
        offset: u64,
        /// Bytes the read needed.
        needed: u64,
        /// Total length of the data in bytes.
        len: u64,
    },
    /// A face refers to a vertex that does not exist.
    #[error("{}: {at}: vertex index {index} out of range (mesh has {vertex_count} vertices)", path.display())]
    IndexOutOfRange {
        /// The file at fault.
        path: PathBuf,
        /// Where, e.g. "line 12" or "face 3".
        at: String,
        /// The index as written in the file (OBJ: 1-based or negative).
        index: i64,
        /// Number of vertices available.
        vertex_count: usize,
    },
    /// A vertex coordinate is NaN or infinite.
    #[error("{}: {at}: vertex {vertex} has a non-finite coordinate", path.display())]
    NonFinite {
        /// The file at fault.
        path: PathBuf,
        /// Where, e.g. "line 5" or "vertex element at byte 300".
        at: String,
        /// 0-based vertex index.
        vertex: usize,
    },
    /// The glTF document is invalid or uses something this reader does not support.
    #[error("{}: glTF: {reason}", path.display())]
    Gltf {
        /// The file at fault.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// The file holds no (non-degenerate) triangles.
    #[error("{}: mesh has no triangles{detail}", path.display())]
    Empty {
        /// The file at fault.
        path: PathBuf,
        /// Extra context, e.g. " (4 degenerate triangles dropped)"; may be empty.
        detail: String,
    },
    /// The mesh given to a writer cannot be written (non-finite vertex, index out of range, too many
    /// triangles).
    #[error("{}: cannot write mesh: {reason}", path.display())]
    InvalidMesh {
        /// The file that was to be written.
        path: PathBuf,
        /// What was wrong with the mesh.
        reason: String,
    },
    /// Writing or renaming the output file failed.
    #[error(transparent)]
    Write(#[from] SequenceError),
}
