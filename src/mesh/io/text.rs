//! Line and number helpers shared by the text formats.

use std::path::Path;

use super::MeshIoError;

/// Lines of `bytes` with their 1-based numbers, without the `\n` or `\r\n` terminator.
pub(super) fn lines(bytes: &[u8]) -> impl Iterator<Item = (usize, &[u8])> {
    let bytes = bytes.strip_suffix(b"\n").unwrap_or(bytes);
    bytes
        .split(|&b| b == b'\n')
        .map(|l| l.strip_suffix(b"\r").unwrap_or(l))
        .enumerate()
        .map(|(i, l)| (i + 1, l))
}

/// A malformed-line error.
pub(super) fn bad_line(path: &Path, line: usize, reason: impl Into<String>) -> MeshIoError {
    MeshIoError::BadLine {
        path: path.to_path_buf(),
        line,
        reason: reason.into(),
    }
}

/// Parses a decimal floating-point token (NaN and infinity parse and are rejected by the caller's finiteness
/// check, so that they get the non-finite error rather than a syntax error).
pub(super) fn parse_f64(
    token: &str,
    path: &Path,
    line: usize,
    what: &str,
) -> Result<f64, MeshIoError> {
    token
        .parse::<f64>()
        .map_err(|_| bad_line(path, line, format!("malformed number '{token}' in {what}")))
}
