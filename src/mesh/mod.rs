//! Meshes of fitted objects: the visual surface of an SDF by marching cubes (method §5.4).

mod marching_cubes;
mod triangle_mesh;

pub use marching_cubes::{MeshError, PAD_VALUE, extract_surface};
pub use triangle_mesh::TriangleMesh;
pub mod io;
