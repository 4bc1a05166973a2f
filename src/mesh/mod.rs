//! Meshes of fitted objects: the visual surface of an SDF by marching cubes (method §5.4).

mod marching_cubes;
mod triangle_mesh;

pub use marching_cubes::{MeshError, PAD_VALUE, extract_surface, extract_surface_snapped};
pub use triangle_mesh::TriangleMesh;

/// Iso level of the meshes the pipeline exports, normalized SDF units, slightly outside the zero level
/// (method §5.4: 0.01 in the multi-view experiment, 0.02 for REAL275/REDWOOD75). 0.02 until session 13: on
/// our development set 0.01 gave heights within 1 cm 0.92 (0.90), all 48 objects within 1 cm of free space
/// (45) and chamfer 2.68 mm (3.20); 0 gave 0.85, 47 and 2.61 mm.
pub const MESH_ISO_LEVEL: f64 = 0.01;
pub mod io;
