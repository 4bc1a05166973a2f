//! Where an evaluation finds the meshes that a scene or ground-truth file names: files beside it, or
//! meshes held in memory.

/// Where an evaluation finds the meshes that a scene or ground-truth file names (object frame, metres).
pub trait MeshSource {
    /// The mesh named `name` (a path relative to the file's folder, e.g. `objects/mug_0.obj`).
    fn mesh(&self, name: &str) -> Result<std::borrow::Cow<'_, crate::mesh::TriangleMesh>, String>;
}

/// Meshes read from files relative to a folder.
impl MeshSource for std::path::Path {
    fn mesh(&self, name: &str) -> Result<std::borrow::Cow<'_, crate::mesh::TriangleMesh>, String> {
        crate::mesh::io::load_mesh(&self.join(name))
            .map(std::borrow::Cow::Owned)
            .map_err(|e| e.to_string())
    }
}

/// Meshes held in memory by name (e.g. [`crate::export::scene_file::object_meshes`] of a map result).
impl MeshSource for std::collections::HashMap<String, crate::mesh::TriangleMesh> {
    fn mesh(&self, name: &str) -> Result<std::borrow::Cow<'_, crate::mesh::TriangleMesh>, String> {
        self.get(name)
            .map(std::borrow::Cow::Borrowed)
            .ok_or_else(|| format!("no mesh named {name}"))
    }
}
