//! Meshes of fitted objects: the visual surface of an SDF by marching cubes (method §5.4).

mod marching_cubes;
mod triangle_mesh;

pub use marching_cubes::{MeshError, PAD_VALUE, extract_surface, extract_surface_snapped};
pub use triangle_mesh::TriangleMesh;

/// Iso level of the meshes the pipeline exports, normalized SDF units (method §5.4: 0.02 for the
/// REAL275/REDWOOD75 evaluation), slightly outside the zero level.
pub const MESH_ISO_LEVEL: f64 = 0.02;
pub mod io;
