//! Camera models, frame-named poses and the discretized SO(3) grid.

pub mod camera;
pub mod distortion;
pub mod healpix;
pub mod opengl;
pub mod pose;
pub mod so3_grid;

pub use camera::PinholeCamera;
pub use pose::{
    SCALE_RANGE_M, Similarity, isometry_from_xyzw, quaternion_from_xyzw, quaternion_to_xyzw,
};
pub use so3_grid::{So3Grid, geodesic_angle};
