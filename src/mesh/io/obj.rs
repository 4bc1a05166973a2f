//! Wavefront OBJ: `v` positions and `f` faces; everything else is skipped.

use std::borrow::Cow;
use std::io::Write;
use std::path::Path;

use nalgebra::Point3;

use super::text::{bad_line, lines, parse_f64};
use super::{LoadReport, MAX_VERTICES, MeshIoError, RawMesh, check_writable};
use crate::io::write_atomically;
use crate::mesh::TriangleMesh;

/// Statements that carry no triangle geometry (texture coordinates, normals, grouping, materials, smoothing,
/// free-form attributes); they are skipped without being counted as unknown.
const IGNORED_KEYWORDS: &[&str] = &[
    "vt",
    "vn",
    "vp",
    "o",
    "g",
    "usemtl",
    "mtllib",
    "s",
    "mg",
    "cstype",
    "deg",
    "bmat",
    "step",
    "curv",
    "curv2",
    "surf",
    "parm",
    "trim",
    "hole",
    "scrv",
    "sp",
    "end",
    "con",
    "bevel",
    "c_interp",
    "d_interp",
    "lod",
    "shadow_obj",
    "trace_obj",
    "ctech",
    "stech",
    "maplib",
    "usemap",
];

/// Parses OBJ content.
pub(super) fn parse(
    bytes: &[u8],
    path: &Path,
    report: &mut LoadReport,
) -> Result<RawMesh, MeshIoError> {
    let mut mesh = RawMesh::default();
    // Positive indices may refer to vertices defined later in the file; those are checked at the end.
    let mut forward_refs: Vec<(usize, i64)> = Vec::new();
    let mut corners: Vec<u32> = Vec::new();
    let mut pending = String::new();
    let mut pending_start = 0;
    for (number, raw) in lines(bytes) {
        let line = String::from_utf8_lossy(raw);
        let trimmed = line.trim_end();
        if pending.is_empty() {
            pending_start = number;
        }
        // A trailing backslash continues the statement on the next line.
        if let Some(head) = trimmed.strip_suffix('\\') {
            pending.push_str(head);
            pending.push(' ');
            continue;
        }
        let statement: Cow<str> = if pending.is_empty() {
            Cow::Borrowed(trimmed)
        } else {
            pending.push_str(trimmed);
            Cow::Owned(std::mem::take(&mut pending))
        };
        parse_statement(
            &statement,
            pending_start,
            path,
            &mut mesh,
            &mut corners,
            &mut forward_refs,
            report,
        )?;
    }
    if !pending.is_empty() {
        parse_statement(
            &pending,
            pending_start,
            path,
            &mut mesh,
            &mut corners,
            &mut forward_refs,
            report,
        )?;
    }
    let vertex_count = mesh.vertices.len();
    if let Some(&(line, index)) = forward_refs
        .iter()
        .find(|&&(_, index)| index as u64 > vertex_count as u64)
    {
        return Err(MeshIoError::IndexOutOfRange {
            path: path.to_path_buf(),
            at: format!("line {line}"),
            index,
            vertex_count,
        });
    }
    Ok(mesh)
}

/// Parses one logical line (continuations joined) that starts at line `line`.
fn parse_statement(
    statement: &str,
    line: usize,
    path: &Path,
    mesh: &mut RawMesh,
    corners: &mut Vec<u32>,
    forward_refs: &mut Vec<(usize, i64)>,
    report: &mut LoadReport,
) -> Result<(), MeshIoError> {
    let content = statement.split('#').next().unwrap_or_default();
    let mut tokens = content.split_ascii_whitespace();
    let Some(keyword) = tokens.next() else {
        return Ok(());
    };
    match keyword {
        "v" => {
            let mut xyz = [0.0; 3];
            let mut n = 0;
            for token in tokens {
                // Extra values (the w weight, or the r g b colours of some exporters) must still be numbers.
                let value = parse_f64(token, path, line, "vertex")?;
                if let Some(slot) = xyz.get_mut(n) {
                    *slot = value;
                }
                n += 1;
            }
            if n < 3 {
                return Err(bad_line(
                    path,
                    line,
                    format!("vertex has {n} coordinates, needs 3"),
                ));
            }
            let vertex = mesh.vertices.len();
            if xyz.iter().any(|c| !c.is_finite()) {
                return Err(MeshIoError::NonFinite {
                    path: path.to_path_buf(),
                    at: format!("line {line}"),
                    vertex,
                });
            }
            if vertex >= MAX_VERTICES {
                return Err(bad_line(
                    path,
                    line,
                    "more vertices than u32 indices address",
                ));
            }
            mesh.vertices.push(Point3::from(xyz));
        }
        "f" | "fo" => {
            corners.clear();
            let defined = mesh.vertices.len();
            for token in tokens {
                // `v`, `v/vt`, `v//vn`, `v/vt/vn`: only the position index matters.
                let index_text = token.split('/').next().unwrap_or_default();
                let index: i64 = index_text.parse().map_err(|_| {
                    bad_line(
                        path,
                        line,
                        format!("malformed vertex index '{token}' in face"),
                    )
                })?;
                let resolved = if index > 0 {
                    if index as u64 > defined as u64 {
                        forward_refs.push((line, index));
                    }
                    index - 1
                } else if index < 0 {
                    // Relative index: -1 is the most recently defined vertex.
                    defined as i64 + index
                } else {
                    return Err(bad_line(
                        path,
                        line,
                        "vertex index 0 in face (OBJ indices start at 1)",
                    ));
                };
                let resolved =
                    u32::try_from(resolved).map_err(|_| MeshIoError::IndexOutOfRange {
                        path: path.to_path_buf(),
                        at: format!("line {line}"),
                        index,
                        vertex_count: defined,
                    })?;
                corners.push(resolved);
            }
            mesh.push_polygon(corners, report);
        }
        "l" | "p" => report.skipped_primitives += 1,
        k if IGNORED_KEYWORDS.contains(&k) => {}
        _ => report.unknown_statements += 1,
    }
    Ok(())
}

/// Writes `mesh` as OBJ (`v` lines, `vn` lines when there is a normal per vertex, triangular `f` lines),
/// through a temporary file in the same directory that is renamed into place when complete. Coordinates are
/// written in the shortest form that reads back to the same `f64`.
pub fn write_obj(path: &Path, mesh: &TriangleMesh) -> Result<(), MeshIoError> {
    check_writable(path, mesh)?;
    let with_normals = !mesh.normals.is_empty() && mesh.normals.len() == mesh.vertices.len();
    write_atomically(path, |tmp| -> std::io::Result<()> {
        let mut out = std::io::BufWriter::new(std::fs::File::create(tmp)?);
        writeln!(
            out,
            "# sdfest mesh: {} vertices, {} triangles",
            mesh.vertices.len(),
            mesh.triangles.len()
        )?;
        for v in &mesh.vertices {
            writeln!(out, "v {} {} {}", v.x, v.y, v.z)?;
        }
        if with_normals {
            for n in &mesh.normals {
                writeln!(out, "vn {} {} {}", n.x, n.y, n.z)?;
            }
        }
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|k| u64::from(k) + 1);
            if with_normals {
                writeln!(out, "f {a}//{a} {b}//{b} {c}//{c}")?;
            } else {
                writeln!(out, "f {a} {b} {c}")?;
            }
        }
        out.into_inner().map_err(|e| e.into_error())?.sync_all()
    })?;
    Ok(())
}
