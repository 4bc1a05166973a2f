//! A minimal protocol buffers encoder (proto3 wire format): enough to write the Foxglove messages of
//! `scene.mcap` without a code generator. Fields are written in the order the caller gives; default values
//! may be written or left out, as proto3 readers accept both.

/// Wire types of the protocol buffers encoding.
const VARINT: u64 = 0;
const FIXED64: u64 = 1;
const LENGTH_DELIMITED: u64 = 2;
const FIXED32: u64 = 5;

/// An encoded message under construction.
#[derive(Debug, Default, Clone)]
pub struct Message(Vec<u8>);

impl Message {
    /// An empty message.
    pub fn new() -> Self {
        Self::default()
    }

    /// The encoded bytes.
    pub fn into_bytes(self) -> Vec<u8> {
        self.0
    }

    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }

    fn tag(&mut self, field: u32, wire: u64) {
        self.varint((u64::from(field) << 3) | wire);
    }

    /// A `double` field.
    pub fn double(&mut self, field: u32, v: f64) -> &mut Self {
        self.tag(field, FIXED64);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A `fixed32` field.
    pub fn fixed32(&mut self, field: u32, v: u32) -> &mut Self {
        self.tag(field, FIXED32);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A `bool` field.
    pub fn boolean(&mut self, field: u32, v: bool) -> &mut Self {
        self.tag(field, VARINT);
        self.varint(u64::from(v));
        self
    }

    /// An `int64` (or `int32`, or enum) field; negative values take ten bytes, as the format says.
    pub fn int64(&mut self, field: u32, v: i64) -> &mut Self {
        self.tag(field, VARINT);
        self.varint(v as u64);
        self
    }

    /// A `bytes` field.
    pub fn bytes(&mut self, field: u32, v: &[u8]) -> &mut Self {
        self.tag(field, LENGTH_DELIMITED);
        self.varint(v.len() as u64);
        self.0.extend_from_slice(v);
        self
    }

    /// A `string` field.
    pub fn string(&mut self, field: u32, v: &str) -> &mut Self {
        self.bytes(field, v.as_bytes())
    }

    /// An embedded message field, built by `build`.
    pub fn message(&mut self, field: u32, build: impl FnOnce(&mut Message)) -> &mut Self {
        let mut inner = Message::new();
        build(&mut inner);
        self.bytes(field, &inner.0)
    }

    /// A packed `repeated double` field.
    pub fn packed_doubles(&mut self, field: u32, values: &[f64]) -> &mut Self {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.bytes(field, &bytes)
    }

    /// A packed `repeated fixed32` field.
    pub fn packed_fixed32(&mut self, field: u32, values: &[u32]) -> &mut Self {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.bytes(field, &bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encodes_the_wire_format() {
        // Examples of the protocol buffers encoding guide: field 1 = 150 is 08 96 01; field 2 = "testing"
        // is 12 07 74 65 73 74 69 6e 67.
        let mut m = Message::new();
        m.int64(1, 150).string(2, "testing");
        assert_eq!(
            m.into_bytes(),
            [
                0x08, 0x96, 0x01, 0x12, 0x07, b't', b'e', b's', b't', b'i', b'n', b'g'
            ]
        );
        let mut m = Message::new();
        m.int64(1, -1);
        assert_eq!(m.into_bytes().len(), 11);
        let mut m = Message::new();
        m.double(3, 1.0).fixed32(4, 7).boolean(5, true);
        assert_eq!(
            m.into_bytes(),
            [
                0x19, 0, 0, 0, 0, 0, 0, 0xf0, 0x3f, 0x25, 7, 0, 0, 0, 0x28, 1
            ]
        );
    }
}
