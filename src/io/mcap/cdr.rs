//! OMG CDR (XCDR1, "plain CDR") as used by ROS 2 for message payloads.
//!
//! A payload starts with a 4-byte encapsulation header (`00 00` big-endian, `00 01` little-endian, then two
//! option bytes). Every primitive of size n is aligned to n bytes (8 at most) relative to the first byte
//! after that header. Strings are a `u32` length counting a terminating NUL, then the bytes and the NUL;
//! sequences are a `u32` element count, then the elements; fixed-size arrays have no count.

/// Encapsulation identifier of big-endian plain CDR.
const CDR_BE: [u8; 2] = [0x00, 0x00];
/// Encapsulation identifier of little-endian plain CDR.
const CDR_LE: [u8; 2] = [0x00, 0x01];
/// Size of the encapsulation header.
pub const HEADER_LEN: usize = 4;

/// A CDR decoding failure, with the byte offset in the payload (after the header).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Fewer than 4 bytes, or an encapsulation other than plain CDR.
    #[error("bad CDR encapsulation header {0}")]
    BadHeader(String),
    /// The payload ended before a field.
    #[error("CDR payload ends at byte {len} while reading {what} at byte {offset}")]
    Truncated {
        /// What was being read.
        what: &'static str,
        /// Offset of the field.
        offset: usize,
        /// Payload length.
        len: usize,
    },
    /// A string is not UTF-8 or has no terminating NUL.
    #[error("bad string at byte {offset}: {reason}")]
    BadString {
        /// Offset of the string's length field.
        offset: usize,
        /// What was wrong.
        reason: &'static str,
    },
}

/// Reads primitives from a CDR payload, either byte order.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    /// Payload after the encapsulation header.
    buf: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl<'a> CdrReader<'a> {
    /// A reader over a complete message (encapsulation header included).
    pub fn new(message: &'a [u8]) -> Result<Self, CdrError> {
        let (header, buf) = message
            .split_first_chunk::<HEADER_LEN>()
            .ok_or_else(|| CdrError::BadHeader(format!("(message of {} bytes)", message.len())))?;
        let big_endian = match [header[0], header[1]] {
            CDR_BE => true,
            CDR_LE => false,
            other => {
                return Err(CdrError::BadHeader(format!(
                    "{:02x} {:02x} (only plain CDR, 00 00 or 00 01, is supported)",
                    other[0], other[1]
                )));
            }
        };
        Ok(Self {
            buf,
            pos: 0,
            big_endian,
        })
    }

    /// Whether the payload is big-endian.
    pub fn is_big_endian(&self) -> bool {
        self.big_endian
    }

    /// Current offset in the payload (after the header).
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Bytes left after the current position.
    pub fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    fn align(&mut self, n: usize) {
        let rem = self.pos % n;
        if rem != 0 {
            self.pos += n - rem;
        }
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(end) => {
                let s = &self.buf[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(CdrError::Truncated {
                what,
                offset: self.pos,
                len: self.buf.len(),
            }),
        }
    }

    fn fixed<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        if N > 1 {
            self.align(N);
        }
        let s = self.take(N, what)?;
        let mut out = [0u8; N];
        out.copy_from_slice(s);
        if self.big_endian {
            out.reverse();
        }
        Ok(out)
    }

    /// An unsigned byte.
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.fixed::<1>("uint8")?[0])
    }

    /// A boolean (one byte, non-zero = true).
    pub fn bool(&mut self) -> Result<bool, CdrError> {
        Ok(self.u8()? != 0)
    }

    /// An unsigned 16-bit integer.
    pub fn u16(&mut self) -> Result<u16, CdrError> {
        Ok(u16::from_le_bytes(self.fixed("uint16")?))
    }

    /// An unsigned 32-bit integer.
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.fixed("uint32")?))
    }

    /// A signed 32-bit integer.
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.fixed("int32")?))
    }

    /// A 32-bit float.
    pub fn f32(&mut self) -> Result<f32, CdrError> {
        Ok(f32::from_le_bytes(self.fixed("float32")?))
    }

    /// A 64-bit float.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.fixed("float64")?))
    }

    /// A fixed-size array of 64-bit floats (no count prefix).
    pub fn f64_array<const N: usize>(&mut self) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64()?;
        }
        Ok(out)
    }

    /// A sequence count, checked against the bytes left so that a corrupt count cannot make the caller
    /// allocate more than the message holds (`min_element_size` bytes per element at least).
    pub fn sequence_len(&mut self, min_element_size: usize) -> Result<usize, CdrError> {
        let offset = self.pos;
        let n = self.u32()? as usize;
        if n.saturating_mul(min_element_size.max(1)) > self.remaining() {
            return Err(CdrError::Truncated {
                what: "sequence",
                offset,
                len: self.buf.len(),
            });
        }
        Ok(n)
    }

    /// A `uint8[]` sequence, borrowed from the payload.
    pub fn byte_sequence(&mut self) -> Result<&'a [u8], CdrError> {
        let n = self.sequence_len(1)?;
        self.take(n, "uint8[] data")
    }

    /// A `float64[]` sequence.
    pub fn f64_sequence(&mut self) -> Result<Vec<f64>, CdrError> {
        let n = self.sequence_len(8)?;
        (0..n).map(|_| self.f64()).collect()
    }

    /// A string. Accepts the empty string written as length 0 as well as length 1 (just the NUL).
    pub fn string(&mut self) -> Result<String, CdrError> {
        let offset = self.pos;
        let n = self.u32()? as usize;
        if n == 0 {
            return Ok(String::new());
        }
        let bytes = self.take(n, "string")?;
        let (last, text) = bytes.split_last().ok_or(CdrError::BadString {
            offset,
            reason: "empty",
        })?;
        if *last != 0 {
            return Err(CdrError::BadString {
                offset,
                reason: "no terminating NUL",
            });
        }
        std::str::from_utf8(text)
            .map(str::to_owned)
            .map_err(|_| CdrError::BadString {
                offset,
                reason: "not UTF-8",
            })
    }
}

/// Writes a CDR payload with its encapsulation header.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
    big_endian: bool,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new(false)
    }
}

impl CdrWriter {
    /// A writer of little-endian (`big_endian = false`, what ROS 2 writes) or big-endian CDR.
    pub fn new(big_endian: bool) -> Self {
        let mut buf = Vec::with_capacity(256);
        buf.extend_from_slice(if big_endian { &CDR_BE } else { &CDR_LE });
        buf.extend_from_slice(&[0, 0]);
        Self { buf, big_endian }
    }

    fn align(&mut self, n: usize) {
        let rem = (self.buf.len() - HEADER_LEN) % n;
        if rem != 0 {
            self.buf.resize(self.buf.len() + n - rem, 0);
        }
    }

    fn fixed<const N: usize>(&mut self, mut le_bytes: [u8; N]) {
        if N > 1 {
            self.align(N);
        }
        if self.big_endian {
            le_bytes.reverse();
        }
        self.buf.extend_from_slice(&le_bytes);
    }

    /// An unsigned byte.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// A boolean.
    pub fn bool(&mut self, v: bool) {
        self.u8(u8::from(v));
    }

    /// An unsigned 16-bit integer.
    pub fn u16(&mut self, v: u16) {
        self.fixed(v.to_le_bytes());
    }

    /// An unsigned 32-bit integer.
    pub fn u32(&mut self, v: u32) {
        self.fixed(v.to_le_bytes());
    }

    /// A signed 32-bit integer.
    pub fn i32(&mut self, v: i32) {
        self.fixed(v.to_le_bytes());
    }

    /// A 32-bit float.
    pub fn f32(&mut self, v: f32) {
        self.fixed(v.to_le_bytes());
    }

    /// A 64-bit float.
    pub fn f64(&mut self, v: f64) {
        self.fixed(v.to_le_bytes());
    }

    /// A fixed-size array of 64-bit floats (no count prefix).
    pub fn f64_array(&mut self, values: &[f64]) {
        for &v in values {
            self.f64(v);
        }
    }

    /// A sequence count (`u32`); errors when `n` does not fit.
    pub fn sequence_len(&mut self, n: usize) -> Result<(), CdrWriteError> {
        let n = u32::try_from(n).map_err(|_| CdrWriteError::TooLong(n))?;
        self.u32(n);
        Ok(())
    }

    /// A `uint8[]` sequence.
    pub fn byte_sequence(&mut self, bytes: &[u8]) -> Result<(), CdrWriteError> {
        self.sequence_len(bytes.len())?;
        self.buf.extend_from_slice(bytes);
        Ok(())
    }

    /// A `float64[]` sequence.
    pub fn f64_sequence(&mut self, values: &[f64]) -> Result<(), CdrWriteError> {
        self.sequence_len(values.len())?;
        self.f64_array(values);
        Ok(())
    }

    /// A string (length with the NUL, bytes, NUL).
    pub fn string(&mut self, s: &str) -> Result<(), CdrWriteError> {
        self.sequence_len(s.len() + 1)?;
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        Ok(())
    }

    /// The finished message (header and payload).
    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }
}

/// A value that CDR cannot represent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrWriteError {
    /// A sequence or string longer than `u32::MAX` elements.
    #[error("sequence of {0} elements does not fit a CDR length")]
    TooLong(usize),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_is_relative_to_payload() {
        let mut w = CdrWriter::new(false);
        w.u8(7);
        w.f64(1.5);
        w.string("ab").unwrap();
        w.u16(3);
        let bytes = w.into_bytes();
        // header 4 + u8 at 0, pad to 8, f64 at 8..16, u32 len at 16, "ab\0" at 20..23, pad 1, u16 at 24
        assert_eq!(bytes.len(), HEADER_LEN + 26);
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(
            &bytes[HEADER_LEN + 8..HEADER_LEN + 16],
            &1.5f64.to_le_bytes()
        );
        assert_eq!(
            &bytes[HEADER_LEN + 16..HEADER_LEN + 20],
            &3u32.to_le_bytes()
        );
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.u8().unwrap(), 7);
        assert_eq!(r.f64().unwrap(), 1.5);
        assert_eq!(r.string().unwrap(), "ab");
        assert_eq!(r.u16().unwrap(), 3);
        assert!(r.u8().is_err());
    }

    #[test]
    fn big_endian_round_trip() {
        let mut w = CdrWriter::new(true);
        w.i32(-5);
        w.f64_sequence(&[0.25, -2.0]).unwrap();
        w.f32(3.5);
        let bytes = w.into_bytes();
        assert_eq!(&bytes[..4], &[0, 0, 0, 0]);
        assert_eq!(&bytes[4..8], &(-5i32).to_be_bytes());
        let mut r = CdrReader::new(&bytes).unwrap();
        assert!(r.is_big_endian());
        assert_eq!(r.i32().unwrap(), -5);
        assert_eq!(r.f64_sequence().unwrap(), vec![0.25, -2.0]);
        assert_eq!(r.f32().unwrap(), 3.5);
    }

    #[test]
    fn corrupt_counts_are_errors() {
        let mut w = CdrWriter::new(false);
        w.u32(u32::MAX);
        let bytes = w.into_bytes();
        assert!(CdrReader::new(&bytes).unwrap().byte_sequence().is_err());
        assert!(CdrReader::new(&bytes).unwrap().string().is_err());
        assert!(CdrReader::new(&bytes).unwrap().f64_sequence().is_err());
        assert!(matches!(
            CdrReader::new(&[0, 1]),
            Err(CdrError::BadHeader(_))
        ));
        assert!(matches!(
            CdrReader::new(&[0, 2, 0, 0]),
            Err(CdrError::BadHeader(_))
        ));
        // Empty string written as length 0 or 1.
        assert_eq!(
            CdrReader::new(&[0, 1, 0, 0, 0, 0, 0, 0])
                .unwrap()
                .string()
                .unwrap(),
            ""
        );
        assert_eq!(
            CdrReader::new(&[0, 1, 0, 0, 1, 0, 0, 0, 0])
                .unwrap()
                .string()
                .unwrap(),
            ""
        );
    }
}
