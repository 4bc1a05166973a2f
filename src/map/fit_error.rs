//! Why a track was not fitted with a category model.

/// Why a track was not fitted with a category model (the reason recorded for a skipped track).
#[derive(Debug, thiserror::Error)]
pub enum TrackFitError {
    /// No selected view has depth on the object.
    #[error("no view with depth")]
    NoViews,
    /// No selected view has points on the object.
    #[error("no view with points")]
    NoPoints,
    /// `--initializer network` for a category without a network.
    #[error("category '{0}' has no initialization network (use the grid search, or train one)")]
    NoNetwork(String),
    /// The upright prior could not be built.
    #[error(transparent)]
    Prior(#[from] crate::geometry::so3_grid::PriorError),
    /// The initialization network failed on a view (`--initializer network`).
    #[error(transparent)]
    Network(#[from] crate::init::network_init::NetworkInitError),
    /// The grid search failed on a view.
    #[error(transparent)]
    GridSearch(#[from] crate::init::grid_search::GridSearchError),
    /// The decoder failed (a non-finite latent).
    #[error(transparent)]
    Decoder(#[from] crate::shape::FastDecoderError),
    /// Every orientation hypothesis diverged in its short fit.
    #[error("every orientation hypothesis diverged")]
    HypothesesDiverged,
    /// The joint optimization failed.
    #[error("joint optimization failed: {0}")]
    Joint(crate::fit::optimize::FitError),
    /// The refinement without the dropped views failed.
    #[error("refinement failed: {0}")]
    Refinement(crate::fit::optimize::FitError),
    /// Rendering the final state failed.
    #[error(transparent)]
    Residuals(crate::fit::optimize::FitError),
    /// The loss or the score is not finite.
    #[error("the optimization diverged (non-finite loss)")]
    Diverged,
    /// Marching cubes failed.
    #[error(transparent)]
    Mesh(#[from] crate::mesh::MeshError),
    /// The fitted shape has no zero level inside the grid.
    #[error("the fitted shape has no surface (empty mesh)")]
    EmptyMesh,
}
