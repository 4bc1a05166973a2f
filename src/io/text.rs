//! Line-oriented text files (trajectories, association lists): comments, blank lines and number parsing with
//! errors that name the file and line.

use std::path::Path;

use super::SequenceError;

/// A non-empty, non-comment line with its 1-based number.
pub(crate) struct Line {
    pub number: usize,
    pub text: String,
}

/// Reads `path` and returns its lines, skipping blank ones and those starting with `#`.
pub(crate) fn read_lines(path: &Path) -> Result<Vec<Line>, SequenceError> {
    let content = std::fs::read_to_string(path).map_err(|e| SequenceError::io("read", path, e))?;
    Ok(content
        .lines()
        .enumerate()
        .filter_map(|(i, l)| {
            let t = l.trim();
            (!t.is_empty() && !t.starts_with('#')).then(|| Line {
                number: i + 1,
                text: t.to_string(),
            })
        })
        .collect())
}

/// Parses exactly `n` whitespace-separated finite numbers.
pub(crate) fn parse_numbers(path: &Path, line: &Line, n: usize) -> Result<Vec<f64>, SequenceError> {
    let fields: Vec<&str> = line.text.split_whitespace().collect();
    if fields.len() != n {
        return Err(SequenceError::bad_line(
            path,
            line.number,
            format!(
                "expected {n} numbers, found {} fields in '{}'",
                fields.len(),
                line.text
            ),
        ));
    }
    fields
        .iter()
        .map(|f| match f.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(SequenceError::bad_line(
                path,
                line.number,
                format!("'{f}' is not a finite number"),
            )),
        })
        .collect()
}

/// Parses "timestamp filename" lines (TUM `rgb.txt` / `depth.txt`).
pub(crate) fn parse_stamped_files(path: &Path) -> Result<Vec<(f64, String, usize)>, SequenceError> {
    read_lines(path)?
        .into_iter()
        .map(|line| {
            let mut it = line.text.split_whitespace();
            let (Some(stamp), Some(file), None) = (it.next(), it.next(), it.next()) else {
                return Err(SequenceError::bad_line(
                    path,
                    line.number,
                    format!("expected 'timestamp filename', found '{}'", line.text),
                ));
            };
            match stamp.parse::<f64>() {
                Ok(t) if t.is_finite() => Ok((t, file.to_string(), line.number)),
                _ => Err(SequenceError::bad_line(
                    path,
                    line.number,
                    format!("'{stamp}' is not a time stamp"),
                )),
            }
        })
        .collect()
}

/// Checks that a file named on line `line` of the index file `list` exists, so that a wrong name is
/// reported when the recording is opened, not skipped silently by a run that never loads that frame.
pub(crate) fn require_listed_file(
    list: &Path,
    line: usize,
    file: &Path,
) -> Result<(), SequenceError> {
    match std::fs::metadata(file) {
        Ok(m) if m.is_file() => Ok(()),
        Ok(_) => Err(SequenceError::bad_line(
            list,
            line,
            format!("{} is not a file", file.display()),
        )),
        Err(e) => Err(SequenceError::bad_line(
            list,
            line,
            format!("{}: {e}", file.display()),
        )),
    }
}

/// Reads and parses a JSON file.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, SequenceError> {
    let content = std::fs::read_to_string(path).map_err(|e| SequenceError::io("read", path, e))?;
    serde_json::from_str(&content)
        .map_err(|e| SequenceError::bad_file(path, format!("invalid JSON: {e}")))
}
