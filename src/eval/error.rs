//! Errors of the evaluation stage.

/// Why a metric could not be computed from the given inputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    /// A point set that needs at least one point is empty.
    #[error("the {set} point set is empty")]
    EmptyPointSet {
        /// Which set (`"ground-truth"`, `"reconstructed"`, ...).
        set: &'static str,
    },
    /// A point has a NaN or infinite coordinate.
    #[error("point {index} of the {set} point set is not finite")]
    NonFinitePoint {
        /// Which set.
        set: &'static str,
        /// Index of the point in its set.
        index: usize,
    },
    /// The mesh to sample has no triangles.
    #[error("cannot sample a mesh without triangles")]
    EmptyMesh,
    /// The mesh to sample has triangles but their total area is zero (or not finite).
    #[error("cannot sample a mesh of total area {area} (all triangles degenerate)")]
    ZeroAreaMesh {
        /// The total area found, square units.
        area: f64,
    },
    /// Too few surface samples lie on the outer boundary (inward-facing normals, or no closed part).
    #[error(
        "only {kept} of {candidates} surface samples lie on the outer boundary of the mesh's solid (are its faces oriented inward?)"
    )]
    NoOuterSurface {
        /// Samples kept.
        kept: usize,
        /// Candidates drawn.
        candidates: usize,
    },
    /// A triangle names a vertex that does not exist.
    #[error("triangle {triangle} names vertex {vertex}, but the mesh has {vertex_count} vertices")]
    VertexIndexOutOfRange {
        /// Index of the triangle.
        triangle: usize,
        /// The offending vertex index.
        vertex: u32,
        /// Number of vertices of the mesh.
        vertex_count: usize,
    },
    /// A mesh vertex has a NaN or infinite coordinate.
    #[error("mesh vertex {vertex} is not finite")]
    NonFiniteVertex {
        /// Index of the vertex.
        vertex: usize,
    },
    /// A correctness criterion has an F-score threshold but the pose errors carry no F-score.
    #[error(
        "an F-score threshold of {threshold} is set, but no F-score was computed for this sample"
    )]
    MissingFscore {
        /// The F-score threshold that could not be checked.
        threshold: f64,
    },
}
