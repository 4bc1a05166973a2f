//! Signed distance field grids in the normalized object frame.

mod grid;

pub use grid::{GridError, SdfGrid, TrilinearSample};
