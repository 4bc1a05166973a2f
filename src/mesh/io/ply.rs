//! Stanford PLY: ASCII, binary little-endian and binary big-endian. Reads `x y z` (and `nx ny nz` when all
//! present) of the `vertex` element and the `vertex_indices`/`vertex_index` list of the `face` element;
//! every other element and property is read past.

use std::path::Path;

use nalgebra::{Point3, Vector3};

use super::text::{bad_line, lines};
use super::{LoadReport, MAX_VERTICES, MeshIoError, RawMesh};

/// Encoding of the data after the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    LittleEndian,
    BigEndian,
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn is_integer(self) -> bool {
        !matches!(self, Self::F32 | Self::F64)
    }
}

/// A property of an element.
#[derive(Debug, Clone)]
enum Kind {
    Scalar(Scalar),
    /// A list: the type of the count, then of the items.
    List(Scalar, Scalar),
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    /// Header line that declares it.
    line: usize,
    count: u64,
    properties: Vec<Property>,
}

/// The parsed header.
#[derive(Debug)]
struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Byte offset of the first data byte.
    data_start: usize,
    /// Number of header lines (ASCII data line numbers continue from here).
    lines: usize,
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header, MeshIoError> {
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut offset = 0usize;
    for (line, raw) in lines(bytes) {
        // Offset of the next line: this line, its terminator (\n, or \r\n stripped by `lines`).
        offset += raw.len();
        match bytes.get(offset) {
            Some(b'\r') => offset += 2,
            _ => offset += 1,
        }
        let text =
            std::str::from_utf8(raw).map_err(|_| bad_line(path, line, "header is not text"))?;
        let mut tokens = text.split_ascii_whitespace();
        let keyword = tokens.next().unwrap_or_default();
        if line == 1 {
            if keyword != "ply" {
                return Err(bad_line(
                    path,
                    line,
                    "not a PLY file (first line is not 'ply')",
                ));
            }
            continue;
        }
        match keyword {
            "" | "comment" | "obj_info" => {}
            "format" => {
                encoding = Some(match tokens.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::LittleEndian,
                    Some("binary_big_endian") => Encoding::BigEndian,
                    other => {
                        return Err(bad_line(
                            path,
                            line,
                            format!("unknown PLY format '{}'", other.unwrap_or_default()),
                        ));
                    }
                });
            }
            "element" => {
                let (Some(name), Some(count)) = (tokens.next(), tokens.next()) else {
                    return Err(bad_line(path, line, "element needs a name and a count"));
                };
                let count = count.parse().map_err(|_| {
                    bad_line(path, line, format!("malformed element count '{count}'"))
                })?;
                elements.push(Element {
                    name: name.to_string(),
                    line,
                    count,
                    properties: Vec::new(),
                });
            }
            "property" => {
                let scalar = |name: Option<&str>| {
                    let name = name.unwrap_or_default();
                    Scalar::from_name(name).ok_or_else(|| {
                        bad_line(path, line, format!("unknown property type '{name}'"))
                    })
                };
                let first = tokens.next();
                let kind = if first == Some("list") {
                    let count_type = scalar(tokens.next())?;
                    let item_type = scalar(tokens.next())?;
                    if !count_type.is_integer() {
                        return Err(bad_line(path, line, "list count type must be an integer"));
                    }
                    Kind::List(count_type, item_type)
                } else {
                    Kind::Scalar(scalar(first)?)
                };
                let name = tokens
                    .next()
                    .ok_or_else(|| bad_line(path, line, "property without a name"))?;
                let element = elements
                    .last_mut()
                    .ok_or_else(|| bad_line(path, line, "property before any element"))?;
                element.properties.push(Property {
                    name: name.to_string(),
                    kind,
                });
            }
            "end_header" => {
                let encoding =
                    encoding.ok_or_else(|| bad_line(path, line, "header has no 'format' line"))?;
                return Ok(Header {
                    encoding,
                    elements,
                    data_start: offset.min(bytes.len()),
                    lines: line,
                });
            }
            other => {
                return Err(bad_line(
                    path,
                    line,
                    format!("unknown header keyword '{other}'"),
                ));
            }
        }
    }
    Err(MeshIoError::Truncated {
        path: path.to_path_buf(),
        what: "PLY header (no 'end_header')".into(),
        offset: 0,
        needed: bytes.len() as u64 + 1,
        len: bytes.len() as u64,
    })
}

/// A source of property values: ASCII tokens or binary words.
trait Values {
    /// Reads one value of type `t`; `what` names it for errors.
    fn read(&mut self, t: Scalar, what: &dyn Fn() -> String) -> Result<f64, MeshIoError>;
    /// Where the next value is, for errors ("line 12" or "byte 340").
    fn location(&self) -> String;
    /// An error at the current place: a line error for ASCII, a byte offset for binary data.
    fn error(&self, reason: String) -> MeshIoError;
    /// Moves to the start of the next element item (ASCII: the next line with tokens), so that
    /// [`Values::location`] names the item's own line.
    fn start_item(&mut self) -> Result<(), MeshIoError> {
        Ok(())
    }
}

/// ASCII data: whitespace-separated tokens, counted by line.
struct AsciiValues<'a> {
    path: &'a Path,
    lines: Box<dyn Iterator<Item = (usize, &'a [u8])> + 'a>,
    tokens: std::str::SplitAsciiWhitespace<'a>,
    line: usize,
}

impl<'a> AsciiValues<'a> {
    fn new(data: &'a [u8], first_line: usize, path: &'a Path) -> Self {
        Self {
            path,
            lines: Box::new(lines(data).map(move |(n, l)| (n + first_line - 1, l))),
            tokens: "".split_ascii_whitespace(),
            line: first_line,
        }
    }

    fn token(&mut self, what: &dyn Fn() -> String) -> Result<&'a str, MeshIoError> {
        loop {
            if let Some(t) = self.tokens.next() {
                return Ok(t);
            }
            let Some((n, raw)) = self.lines.next() else {
                return Err(bad_line(
                    self.path,
                    self.line,
                    format!("data ends before {} (truncated?)", what()),
                ));
            };
            self.line = n;
            let text = std::str::from_utf8(raw)
                .map_err(|_| bad_line(self.path, n, "ASCII data is not text"))?;
            self.tokens = text.split_ascii_whitespace();
        }
    }
}

impl Values for AsciiValues<'_> {
    fn read(&mut self, t: Scalar, what: &dyn Fn() -> String) -> Result<f64, MeshIoError> {
        let token = self.token(what)?;
        let malformed = || {
            bad_line(
                self.path,
                self.line,
                format!("malformed {t:?} '{token}' in {}", what()),
            )
        };
        if t.is_integer() {
            let v: i64 = token.parse().map_err(|_| malformed())?;
            Ok(v as f64)
        } else {
            token.parse::<f64>().map_err(|_| malformed())
        }
    }

    fn location(&self) -> String {
        format!("line {}", self.line)
    }

    fn error(&self, reason: String) -> MeshIoError {
        bad_line(self.path, self.line, reason)
    }

    fn start_item(&mut self) -> Result<(), MeshIoError> {
        while self.tokens.clone().next().is_none() {
            let Some((n, raw)) = self.lines.next() else {
                // The read that follows reports the end of the data.
                return Ok(());
            };
            self.line = n;
            let text = std::str::from_utf8(raw)
                .map_err(|_| bad_line(self.path, n, "ASCII data is not text"))?;
            self.tokens = text.split_ascii_whitespace();
        }
        Ok(())
    }
}

/// Binary data in either byte order.
struct BinaryValues<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    offset: usize,
    big_endian: bool,
}

impl BinaryValues<'_> {
    fn take<const N: usize>(&mut self, what: &dyn Fn() -> String) -> Result<[u8; N], MeshIoError> {
        let mut word: [u8; N] = self
            .bytes
            .get(self.offset..self.offset.saturating_add(N))
            .and_then(|w| w.try_into().ok())
            .ok_or_else(|| MeshIoError::Truncated {
                path: self.path.to_path_buf(),
                what: what(),
                offset: self.offset as u64,
                needed: N as u64,
                len: self.bytes.len() as u64,
            })?;
        self.offset += N;
        // Decode everything as little-endian.
        if self.big_endian {
            word.reverse();
        }
        Ok(word)
    }
}

impl Values for BinaryValues<'_> {
    fn read(&mut self, t: Scalar, what: &dyn Fn() -> String) -> Result<f64, MeshIoError> {
        Ok(match t {
            Scalar::I8 => f64::from(i8::from_le_bytes(self.take(what)?)),
            Scalar::U8 => f64::from(u8::from_le_bytes(self.take(what)?)),
            Scalar::I16 => f64::from(i16::from_le_bytes(self.take(what)?)),
            Scalar::U16 => f64::from(u16::from_le_bytes(self.take(what)?)),
            Scalar::I32 => f64::from(i32::from_le_bytes(self.take(what)?)),
            Scalar::U32 => f64::from(u32::from_le_bytes(self.take(what)?)),
            Scalar::F32 => f64::from(f32::from_le_bytes(self.take(what)?)),
            Scalar::F64 => f64::from_le_bytes(self.take(what)?),
        })
    }

    fn location(&self) -> String {
        format!("byte {}", self.offset)
    }

    fn error(&self, reason: String) -> MeshIoError {
        MeshIoError::BadBinary {
            path: self.path.to_path_buf(),
            at: self.location(),
            reason,
        }
    }
}

/// Roles of the properties of the `vertex` element.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum VertexSlot {
    Position(usize),
    Normal(usize),
    Other,
}

/// Parses PLY content.
pub(super) fn parse(
    bytes: &[u8],
    path: &Path,
    report: &mut LoadReport,
) -> Result<RawMesh, MeshIoError> {
    let header = parse_header(bytes, path)?;
    let data = bytes.get(header.data_start..).unwrap_or_default();
    match header.encoding {
        Encoding::Ascii => {
            let mut values = AsciiValues::new(data, header.lines + 1, path);
            read_elements(&header, &mut values, path, report)
        }
        Encoding::LittleEndian | Encoding::BigEndian => {
            let mut values = BinaryValues {
                path,
                bytes,
                offset: header.data_start,
                big_endian: header.encoding == Encoding::BigEndian,
            };
            read_elements(&header, &mut values, path, report)
        }
    }
}

fn read_elements(
    header: &Header,
    values: &mut dyn Values,
    path: &Path,
    report: &mut LoadReport,
) -> Result<RawMesh, MeshIoError> {
    let vertex_element = header
        .elements
        .iter()
        .find(|e| e.name == "vertex")
        .ok_or_else(|| bad_line(path, header.lines, "PLY header has no 'vertex' element"))?;
    let vertex_count = usize::try_from(vertex_element.count)
        .ok()
        .filter(|&n| n <= MAX_VERTICES)
        .ok_or_else(|| bad_line(path, header.lines, "more vertices than u32 indices address"))?;
    let mut mesh = RawMesh::default();
    let mut corners: Vec<u32> = Vec::new();
    let (mut vertices_seen, mut faces_seen) = (false, false);
    for element in &header.elements {
        match element.name.as_str() {
            // Only the first `vertex` and `face` elements are geometry; repeats are read past.
            "vertex" if !vertices_seen => {
                vertices_seen = true;
                read_vertices(element, values, path, &mut mesh)?;
            }
            "face" if !faces_seen => {
                faces_seen = true;
                read_faces(
                    element,
                    values,
                    path,
                    vertex_count,
                    &mut corners,
                    &mut mesh,
                    report,
                )?;
            }
            _ => skip_element(element, values)?,
        }
    }
    Ok(mesh)
}

fn read_vertices(
    element: &Element,
    values: &mut dyn Values,
    path: &Path,
    mesh: &mut RawMesh,
) -> Result<(), MeshIoError> {
    let slots: Vec<VertexSlot> = element
        .properties
        .iter()
        .map(|p| match (p.name.as_str(), &p.kind) {
            ("x", Kind::Scalar(_)) => VertexSlot::Position(0),
            ("y", Kind::Scalar(_)) => VertexSlot::Position(1),
            ("z", Kind::Scalar(_)) => VertexSlot::Position(2),
            ("nx", Kind::Scalar(_)) => VertexSlot::Normal(0),
            ("ny", Kind::Scalar(_)) => VertexSlot::Normal(1),
            ("nz", Kind::Scalar(_)) => VertexSlot::Normal(2),
            _ => VertexSlot::Other,
        })
        .collect();
    for (axis, name) in ["x", "y", "z"].iter().enumerate() {
        if !slots.contains(&VertexSlot::Position(axis)) {
            return Err(bad_line(
                path,
                element.line,
                format!("element vertex has no scalar property '{name}'"),
            ));
        }
    }
    let with_normals = (0..3).all(|axis| slots.contains(&VertexSlot::Normal(axis)));
    for i in 0..element.count {
        values.start_item()?;
        let at = values.location();
        let mut p = [0.0; 3];
        let mut n = [0.0; 3];
        for (property, slot) in element.properties.iter().zip(&slots) {
            let what = || format!("vertex {i} property '{}'", property.name);
            match (slot, &property.kind) {
                (VertexSlot::Position(axis), Kind::Scalar(t)) => {
                    if let Some(c) = p.get_mut(*axis) {
                        *c = values.read(*t, &what)?;
                    }
                }
                (VertexSlot::Normal(axis), Kind::Scalar(t)) => {
                    if let Some(c) = n.get_mut(*axis) {
                        *c = values.read(*t, &what)?;
                    }
                }
                _ => skip_property(&property.kind, values, &what)?,
            }
        }
        if p.iter().any(|c| !c.is_finite()) {
            return Err(MeshIoError::NonFinite {
                path: path.to_path_buf(),
                at: format!("vertex {i} at {at}"),
                vertex: i as usize,
            });
        }
        mesh.vertices.push(Point3::from(p));
        if with_normals {
            mesh.normals.push(Vector3::from(n));
        }
    }
    Ok(())
}

fn read_faces(
    element: &Element,
    values: &mut dyn Values,
    path: &Path,
    vertex_count: usize,
    corners: &mut Vec<u32>,
    mesh: &mut RawMesh,
    report: &mut LoadReport,
) -> Result<(), MeshIoError> {
    let indices = element
        .properties
        .iter()
        .position(|p| {
            matches!(p.kind, Kind::List(..))
                && matches!(p.name.as_str(), "vertex_indices" | "vertex_index")
        })
        .ok_or_else(|| {
            bad_line(
                path,
                element.line,
                "element face has no list property 'vertex_indices' or 'vertex_index'",
            )
        })?;
    for f in 0..element.count {
        values.start_item()?;
        let at = values.location();
        for (k, property) in element.properties.iter().enumerate() {
            let what = || format!("face {f} property '{}'", property.name);
            match (&property.kind, k == indices) {
                (Kind::List(count_type, item_type), true) => {
                    let count = list_count(values.read(*count_type, &what)?, values, &what)?;
                    corners.clear();
                    for _ in 0..count {
                        let v = values.read(*item_type, &what)?;
                        if v.fract() != 0.0 {
                            return Err(
                                values.error(format!("non-integer vertex index {v} in {}", what()))
                            );
                        }
                        if v < 0.0 || v >= vertex_count as f64 {
                            return Err(MeshIoError::IndexOutOfRange {
                                path: path.to_path_buf(),
                                at: format!("face {f} at {at}"),
                                index: v as i64,
                                vertex_count,
                            });
                        }
                        corners.push(v as u32);
                    }
                    mesh.push_polygon(corners, report);
                }
                (kind, _) => skip_property(kind, values, &what)?,
            }
        }
    }
    Ok(())
}

/// Validates a list length read from the file.
fn list_count(
    count: f64,
    values: &dyn Values,
    what: &dyn Fn() -> String,
) -> Result<u64, MeshIoError> {
    if count < 0.0 || count.fract() != 0.0 {
        return Err(values.error(format!("invalid list length {count} in {}", what())));
    }
    Ok(count as u64)
}

fn skip_property(
    kind: &Kind,
    values: &mut dyn Values,
    what: &dyn Fn() -> String,
) -> Result<(), MeshIoError> {
    match kind {
        Kind::Scalar(t) => {
            values.read(*t, what)?;
        }
        Kind::List(count_type, item_type) => {
            let count = values.read(*count_type, what)?;
            // A negative or fractional count cannot be skipped over; reading stops at the data end anyway.
            let count = if count > 0.0 { count as u64 } else { 0 };
            for _ in 0..count {
                values.read(*item_type, what)?;
            }
        }
    }
    Ok(())
}

fn skip_element(element: &Element, values: &mut dyn Values) -> Result<(), MeshIoError> {
    // Without properties an element occupies no data, however large its count.
    if element.properties.is_empty() {
        return Ok(());
    }
    for i in 0..element.count {
        for property in &element.properties {
            let what = || format!("{} {i} property '{}'", element.name, property.name);
            skip_property(&property.kind, values, &what)?;
        }
    }
    Ok(())
}
