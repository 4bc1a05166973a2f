//! STL, binary and ASCII. STL stores unshared triangle corners; they are merged by exact position.

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::hash::{BuildHasherDefault, Hasher};
use std::io::Write;
use std::path::Path;

use nalgebra::{Point3, Vector3};

use super::text::{bad_line, lines, parse_f64};
use super::{LoadReport, MAX_VERTICES, MeshIoError, RawMesh, check_writable};
use crate::io::write_atomically;
use crate::mesh::TriangleMesh;

/// Binary STL: 80-byte header, then a little-endian u32 triangle count.
const HEADER_LEN: usize = 80;
/// Offset of the first triangle record.
const DATA_START: usize = HEADER_LEN + 4;
/// One triangle record: normal and three corners as 12 f32, then a u16 attribute.
const RECORD_LEN: usize = 50;
/// Header of the files written here. It must not start with "solid", which readers take as a hint for ASCII.
const WRITER_HEADER: &[u8] = b"binary STL written by sdfest";

/// Parses STL content, ASCII when it starts with `solid` and parses as ASCII, binary otherwise.
pub(super) fn parse(
    bytes: &[u8],
    path: &Path,
    report: &mut LoadReport,
) -> Result<RawMesh, MeshIoError> {
    let starts_solid = bytes
        .trim_ascii_start()
        .get(..5)
        .is_some_and(|s| s.eq_ignore_ascii_case(b"solid"));
    if !starts_solid {
        return parse_binary(bytes, path, report);
    }
    let mut ascii_report = report.clone();
    match parse_ascii(bytes, path, &mut ascii_report) {
        Ok(mesh) => {
            *report = ascii_report;
            Ok(mesh)
        }
        Err(ascii_error) => {
            // Many binary files also start with "solid": fall back to binary when the size fits a binary file
            // or the content is not text; otherwise the ASCII error is the useful one.
            let fits_binary = binary_len(bytes) == Some(bytes.len() as u64);
            let is_text = std::str::from_utf8(bytes)
                .is_ok_and(|s| !s.chars().any(|c| c.is_control() && !c.is_whitespace()));
            if fits_binary || !is_text {
                parse_binary(bytes, path, report)
            } else {
                Err(ascii_error)
            }
        }
    }
}

/// File length a binary STL with the count in its header has, if the header is there.
fn binary_len(bytes: &[u8]) -> Option<u64> {
    let count = bytes.get(HEADER_LEN..DATA_START)?;
    let count = u32::from_le_bytes(count.try_into().ok()?);
    Some(DATA_START as u64 + u64::from(count) * RECORD_LEN as u64)
}

/// A multiply-xorshift hasher for position keys: the default SipHash made welding the bottleneck of STL
/// loading (keys come from the file, but a slow file is the worst an adversarial one can cause here).
#[derive(Default)]
struct PositionHasher(u64);

impl Hasher for PositionHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }

    fn write_u64(&mut self, word: u64) {
        const K: u64 = 0xf135_7aea_2e62_a9c5;
        let h = (self.0 ^ word).wrapping_mul(K);
        self.0 = h ^ (h >> 29);
    }

    fn write_usize(&mut self, word: usize) {
        self.write_u64(word as u64);
    }

    fn finish(&self) -> u64 {
        // Fold the high bits, which the multiplication mixes best, into the low ones the table uses.
        self.0 ^ (self.0 >> 32)
    }
}

/// Merges triangle corners with bit-identical positions into shared vertices.
struct Welder {
    mesh: RawMesh,
    index: HashMap<[u64; 3], u32, BuildHasherDefault<PositionHasher>>,
    corners: usize,
}

impl Welder {
    /// A welder expecting about `triangles` triangles (closed meshes have half as many vertices).
    fn new(triangles: usize) -> Self {
        Self {
            mesh: RawMesh::default(),
            index: HashMap::with_capacity_and_hasher(triangles / 2, BuildHasherDefault::default()),
            corners: 0,
        }
    }

    /// The index of the vertex at `p`, added if new. `None` when the u32 index range is exhausted.
    fn vertex(&mut self, p: [f64; 3]) -> Option<u32> {
        self.corners += 1;
        // +0.0 and -0.0 are the same position.
        let key = p.map(|c| if c == 0.0 { 0 } else { c.to_bits() });
        match self.index.entry(key) {
            Entry::Occupied(e) => Some(*e.get()),
            Entry::Vacant(e) => {
                let next = self.mesh.vertices.len();
                if next >= MAX_VERTICES {
                    return None;
                }
                let k = next as u32;
                self.mesh.vertices.push(Point3::from(p));
                e.insert(k);
                Some(k)
            }
        }
    }

    fn finish(self, report: &mut LoadReport) -> RawMesh {
        report.merged_vertices = self.corners - self.mesh.vertices.len();
        self.mesh
    }
}

fn parse_binary(
    bytes: &[u8],
    path: &Path,
    report: &mut LoadReport,
) -> Result<RawMesh, MeshIoError> {
    let len = bytes.len() as u64;
    let truncated = |what: String, offset: usize, needed: usize| MeshIoError::Truncated {
        path: path.to_path_buf(),
        what,
        offset: offset as u64,
        needed: needed as u64,
        len,
    };
    let count = bytes
        .get(HEADER_LEN..DATA_START)
        .and_then(|c| c.try_into().ok())
        .map(u32::from_le_bytes)
        .ok_or_else(|| truncated("binary STL header and triangle count".into(), 0, DATA_START))?;
    // Capacity from what the data can hold, not from the (untrusted) count.
    let available = bytes.len().saturating_sub(DATA_START) / RECORD_LEN;
    let mut welder = Welder::new(available.min(count as usize));
    let mut record_bytes = bytes
        .get(DATA_START..)
        .unwrap_or_default()
        .chunks(RECORD_LEN);
    for t in 0..count as usize {
        let offset = DATA_START + t * RECORD_LEN;
        let record = record_bytes
            .next()
            .filter(|r| r.len() == RECORD_LEN)
            .ok_or_else(|| truncated(format!("triangle {t} of {count}"), offset, RECORD_LEN))?;
        let mut corners = [0u32; 3];
        for (c, slot) in corners.iter_mut().enumerate() {
            // Corner c starts after the 12-byte normal.
            let start = 12 + 12 * c;
            let mut p = [0.0f64; 3];
            for (axis, value) in p.iter_mut().enumerate() {
                let at = start + 4 * axis;
                let raw = record
                    .get(at..at + 4)
                    .and_then(|b| b.try_into().ok())
                    .map(f32::from_le_bytes)
                    .ok_or_else(|| truncated(format!("triangle {t}"), offset, RECORD_LEN))?;
                *value = f64::from(raw);
            }
            if p.iter().any(|v| !v.is_finite()) {
                return Err(MeshIoError::NonFinite {
                    path: path.to_path_buf(),
                    at: format!("triangle {t} corner {c} at byte {}", offset + start),
                    vertex: welder.mesh.vertices.len(),
                });
            }
            *slot = welder.vertex(p).ok_or_else(|| MeshIoError::BadBinary {
                path: path.to_path_buf(),
                at: format!("triangle {t} at byte {offset}"),
                reason: "more distinct vertices than u32 indices address".into(),
            })?;
        }
        welder.mesh.push_triangle(corners, report);
    }
    Ok(welder.finish(report))
}

/// Where the ASCII parser is in the `solid` / `facet` / `outer loop` nesting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AsciiState {
    OutsideSolid,
    InSolid,
    InFacet,
    InLoop,
}

fn parse_ascii(bytes: &[u8], path: &Path, report: &mut LoadReport) -> Result<RawMesh, MeshIoError> {
    let mut welder = Welder::new(0);
    let mut state = AsciiState::OutsideSolid;
    let mut corners: Vec<u32> = Vec::new();
    let mut last_line = 0;
    let mut facets = 0usize;
    for (line, raw) in lines(bytes) {
        last_line = line;
        let text = std::str::from_utf8(raw).map_err(|_| bad_line(path, line, "not UTF-8 text"))?;
        let mut tokens = text.split_ascii_whitespace();
        let Some(keyword) = tokens.next() else {
            continue;
        };
        let keyword = keyword.to_ascii_lowercase();
        let unexpected = || {
            bad_line(
                path,
                line,
                format!("unexpected '{keyword}' (state: {state:?})"),
            )
        };
        state = match (keyword.as_str(), state) {
            ("solid", AsciiState::OutsideSolid) => AsciiState::InSolid,
            ("endsolid", AsciiState::InSolid) => AsciiState::OutsideSolid,
            ("facet", AsciiState::InSolid) => {
                // The facet normal is recomputed from the corners by users; it is only checked for syntax.
                for token in tokens.skip(1) {
                    parse_f64(token, path, line, "facet normal")?;
                }
                AsciiState::InFacet
            }
            ("outer", AsciiState::InFacet) => {
                corners.clear();
                AsciiState::InLoop
            }
            ("vertex", AsciiState::InLoop) => {
                let mut p = [0.0; 3];
                let mut n = 0;
                for token in tokens {
                    let value = parse_f64(token, path, line, "vertex")?;
                    match p.get_mut(n) {
                        Some(slot) => *slot = value,
                        None => {
                            return Err(bad_line(path, line, "vertex has more than 3 coordinates"));
                        }
                    }
                    n += 1;
                }
                if n != 3 {
                    return Err(bad_line(
                        path,
                        line,
                        format!("vertex has {n} coordinates, needs 3"),
                    ));
                }
                if p.iter().any(|v| !v.is_finite()) {
                    return Err(MeshIoError::NonFinite {
                        path: path.to_path_buf(),
                        at: format!("line {line}"),
                        vertex: welder.mesh.vertices.len(),
                    });
                }
                let k = welder.vertex(p).ok_or_else(|| {
                    bad_line(path, line, "more vertices than u32 indices address")
                })?;
                corners.push(k);
                AsciiState::InLoop
            }
            ("endloop", AsciiState::InLoop) => {
                welder.mesh.push_polygon(&corners, report);
                facets += 1;
                AsciiState::InFacet
            }
            ("endfacet", AsciiState::InFacet) => AsciiState::InSolid,
            _ => return Err(unexpected()),
        };
    }
    if state != AsciiState::OutsideSolid {
        return Err(bad_line(
            path,
            last_line,
            format!("file ends inside a {state:?} block (truncated?)"),
        ));
    }
    if facets == 0 {
        return Err(bad_line(path, last_line, "ASCII STL without facets"));
    }
    Ok(welder.finish(report))
}

/// Writes `mesh` as binary STL (f32 coordinates, so precision beyond f32 is lost; facet normals computed
/// from the corners, zero for degenerate triangles), through a temporary file in the same directory that is
/// renamed into place when complete. The header does not start with "solid".
pub fn write_stl_binary(path: &Path, mesh: &TriangleMesh) -> Result<(), MeshIoError> {
    check_writable(path, mesh)?;
    let vertex = |k: u32| {
        mesh.vertices
            .get(k as usize)
            .copied()
            .unwrap_or_else(Point3::origin)
    };
    write_atomically(path, |tmp| -> std::io::Result<()> {
        let mut out = std::io::BufWriter::new(std::fs::File::create(tmp)?);
        let mut header = [b' '; HEADER_LEN];
        header
            .iter_mut()
            .zip(WRITER_HEADER)
            .for_each(|(h, &c)| *h = c);
        out.write_all(&header)?;
        // check_writable guarantees the count fits.
        out.write_all(&(mesh.triangles.len() as u32).to_le_bytes())?;
        for t in &mesh.triangles {
            let [a, b, c] = t.map(vertex);
            let normal = (b - a)
                .cross(&(c - a))
                .try_normalize(f64::MIN_POSITIVE)
                .unwrap_or_else(Vector3::zeros);
            for v in [normal, a.coords, b.coords, c.coords] {
                for x in v.iter() {
                    out.write_all(&(*x as f32).to_le_bytes())?;
                }
            }
            out.write_all(&0u16.to_le_bytes())?;
        }
        out.into_inner().map_err(|e| e.into_error())?.sync_all()
    })?;
    Ok(())
}
