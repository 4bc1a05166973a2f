//! Reading and writing triangle mesh files: OBJ, STL (binary and ASCII), PLY (ASCII and binary) and glTF 2.0
//! (`.gltf` with external or embedded buffers, `.glb`).
//!
//! Users bring their own meshes (CAD exports, scans), which are often not watertight and sometimes damaged, so
//! every reader validates what it reads and answers bad input with a [`MeshIoError`] that names the file and the
//! line (text formats) or element and byte offset (binary formats); no input makes a reader panic. All readers
//! return an indexed [`TriangleMesh`]: polygons are fan-triangulated, STL corners are merged into shared
//! vertices, and degenerate triangles (a vertex index repeated) are dropped and counted in the [`LoadReport`].
//! Coordinates are returned as stored in the file (no unit conversion; glTF node transforms are applied).

mod base64;
mod error;
mod gltf_reader;
mod obj;
mod ply;
mod stl;
mod text;

use std::fmt;
use std::path::Path;

use nalgebra::{Point3, Vector3};

use super::TriangleMesh;

pub use error::MeshIoError;
pub use obj::write_obj;
pub use stl::write_stl_binary;

/// A mesh file format, chosen from the file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    /// Wavefront OBJ (`.obj`).
    Obj,
    /// Stereolithography, binary or ASCII (`.stl`).
    Stl,
    /// Stanford polygon format, ASCII or binary of either endianness (`.ply`).
    Ply,
    /// glTF 2.0 JSON with external or `data:` buffers (`.gltf`).
    Gltf,
    /// glTF 2.0 binary container (`.glb`).
    Glb,
}

impl MeshFormat {
    /// The format named by the extension of `path` (case-insensitive).
    pub fn from_path(path: &Path) -> Result<Self, MeshIoError> {
        let extension = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        match extension.as_str() {
            "obj" => Ok(Self::Obj),
            "stl" => Ok(Self::Stl),
            "ply" => Ok(Self::Ply),
            "gltf" => Ok(Self::Gltf),
            "glb" => Ok(Self::Glb),
            _ => Err(MeshIoError::UnknownExtension {
                path: path.to_path_buf(),
                extension,
            }),
        }
    }
}

impl fmt::Display for MeshFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Obj => "OBJ",
            Self::Stl => "STL",
            Self::Ply => "PLY",
            Self::Gltf => "glTF",
            Self::Glb => "GLB",
        })
    }
}

/// What a reader did to the file's content on the way to an indexed triangle mesh.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoadReport {
    /// The format read.
    pub format: MeshFormat,
    /// Faces dropped because a vertex index repeats (zero area by construction) or they have fewer than
    /// three corners. STL triangles whose corners coincide after vertex merging are counted here too.
    pub dropped_degenerate: usize,
    /// STL corners that were merged into an earlier vertex with exactly the same position
    /// (`3 × triangles − vertices`).
    pub merged_vertices: usize,
    /// Polygons with more than three corners that were fan-triangulated.
    pub triangulated_polygons: usize,
    /// Point and line primitives that were skipped (OBJ `p`/`l` statements, glTF Points/Lines modes).
    pub skipped_primitives: usize,
    /// OBJ statements with a keyword this reader does not know (free-form geometry, vendor extensions).
    pub unknown_statements: usize,
    /// Whether the file provided per-vertex normals that were kept (PLY `nx ny nz`, glTF `NORMAL`).
    pub has_normals: bool,
}

impl LoadReport {
    /// An empty report for `format`.
    fn new(format: MeshFormat) -> Self {
        Self {
            format,
            dropped_degenerate: 0,
            merged_vertices: 0,
            triangulated_polygons: 0,
            skipped_primitives: 0,
            unknown_statements: 0,
            has_normals: false,
        }
    }
}

/// Reads a triangle mesh, choosing the format from the extension (see [`MeshFormat::from_path`]).
pub fn load_mesh(path: &Path) -> Result<TriangleMesh, MeshIoError> {
    load_mesh_with_report(path).map(|(mesh, _)| mesh)
}

/// Reads a triangle mesh like [`load_mesh`] and tells what was merged, dropped or skipped.
pub fn load_mesh_with_report(path: &Path) -> Result<(TriangleMesh, LoadReport), MeshIoError> {
    let format = MeshFormat::from_path(path)?;
    let bytes = std::fs::read(path).map_err(|cause| MeshIoError::Io {
        action: "read",
        path: path.to_path_buf(),
        cause,
    })?;
    parse_mesh(&bytes, format, path)
}

/// Parses mesh file content already in memory. `path` names the cause in errors, and for `.gltf` its
/// directory is where external buffers are read from.
pub fn parse_mesh(
    bytes: &[u8],
    format: MeshFormat,
    path: &Path,
) -> Result<(TriangleMesh, LoadReport), MeshIoError> {
    let mut report = LoadReport::new(format);
    let raw = match format {
        MeshFormat::Obj => obj::parse(bytes, path, &mut report)?,
        MeshFormat::Stl => stl::parse(bytes, path, &mut report)?,
        MeshFormat::Ply => ply::parse(bytes, path, &mut report)?,
        MeshFormat::Gltf | MeshFormat::Glb => gltf_reader::parse(bytes, path, &mut report)?,
    };
    let mesh = raw.finish(path, &mut report)?;
    Ok((mesh, report))
}

/// Mesh data as parsed, before the checks and clean-up common to all formats.
#[derive(Debug, Default)]
struct RawMesh {
    vertices: Vec<Point3<f64>>,
    triangles: Vec<[u32; 3]>,
    /// Per-vertex normals; kept only when there is one for every vertex.
    normals: Vec<Vector3<f64>>,
}

impl RawMesh {
    /// Appends a polygon given by vertex indices, fan-triangulated around its first corner; faces with a
    /// repeated index are dropped triangle by triangle and counted.
    fn push_polygon(&mut self, corners: &[u32], report: &mut LoadReport) {
        let Some((&first, rest)) = corners.split_first() else {
            report.dropped_degenerate += 1;
            return;
        };
        if corners.len() < 3 {
            report.dropped_degenerate += 1;
            return;
        }
        if corners.len() > 3 {
            report.triangulated_polygons += 1;
        }
        for pair in rest.windows(2) {
            if let [b, c] = *pair {
                self.push_triangle([first, b, c], report);
            }
        }
    }

    /// Appends a triangle unless an index repeats (then counts it as degenerate).
    fn push_triangle(&mut self, t: [u32; 3], report: &mut LoadReport) {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            report.dropped_degenerate += 1;
        } else {
            self.triangles.push(t);
        }
    }

    /// Final validation shared by every format (a safety net behind the readers' own located checks).
    fn finish(self, path: &Path, report: &mut LoadReport) -> Result<TriangleMesh, MeshIoError> {
        let vertex_count = self.vertices.len();
        if let Some(vertex) = self
            .vertices
            .iter()
            .position(|v| !v.coords.iter().all(|c| c.is_finite()))
        {
            return Err(MeshIoError::NonFinite {
                path: path.to_path_buf(),
                at: format!("vertex {vertex}"),
                vertex,
            });
        }
        for (i, t) in self.triangles.iter().enumerate() {
            if let Some(&index) = t.iter().find(|&&k| k as usize >= vertex_count) {
                return Err(MeshIoError::IndexOutOfRange {
                    path: path.to_path_buf(),
                    at: format!("triangle {i}"),
                    index: i64::from(index),
                    vertex_count,
                });
            }
        }
        if self.triangles.is_empty() {
            let detail = if report.dropped_degenerate > 0 {
                format!(" ({} degenerate faces dropped)", report.dropped_degenerate)
            } else {
                String::new()
            };
            return Err(MeshIoError::Empty {
                path: path.to_path_buf(),
                detail,
            });
        }
        let keep_normals = self.normals.len() == vertex_count
            && self.normals.iter().all(|n| n.iter().all(|c| c.is_finite()));
        report.has_normals = keep_normals;
        Ok(TriangleMesh {
            vertices: self.vertices,
            triangles: self.triangles,
            normals: if keep_normals {
                self.normals
            } else {
                Vec::new()
            },
        })
    }
}

/// The largest vertex count an index of type `u32` can address.
const MAX_VERTICES: usize = u32::MAX as usize;

/// Checks that a mesh can be written and read back: finite vertices, every index in range and the counts
/// representable.
fn check_writable(path: &Path, mesh: &TriangleMesh) -> Result<(), MeshIoError> {
    let vertex_count = mesh.vertices.len();
    if let Some(i) = mesh
        .vertices
        .iter()
        .position(|v| !v.coords.iter().all(|c| c.is_finite()))
    {
        return Err(MeshIoError::InvalidMesh {
            path: path.to_path_buf(),
            reason: format!("vertex {i} has a non-finite coordinate"),
        });
    }
    if vertex_count > MAX_VERTICES || mesh.triangles.len() > MAX_VERTICES {
        return Err(MeshIoError::InvalidMesh {
            path: path.to_path_buf(),
            reason: format!(
                "{vertex_count} vertices and {} triangles exceed the u32 range",
                mesh.triangles.len()
            ),
        });
    }
    for (i, t) in mesh.triangles.iter().enumerate() {
        if let Some(k) = t.iter().find(|&&k| k as usize >= vertex_count) {
            return Err(MeshIoError::InvalidMesh {
                path: path.to_path_buf(),
                reason: format!("triangle {i} refers to vertex {k} of {vertex_count}"),
            });
        }
    }
    Ok(())
}
