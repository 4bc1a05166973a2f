//! sdfest: object-level 3D maps from posed RGB-D recordings.
//!
//! The crate follows the pipeline stages of the SDFEst method (Bruns & Jensfelt, RA-L 2022); each module
//! is one stage with typed inputs and outputs so that evaluation scripts can drive any stage directly:
//!
//! - [`io`]: posed RGB-D sequences (MCAP with ROS 2 CDR messages, folders, TUM RGB-D, Redwood `.log`).
//! - [`geometry`]: pinhole cameras (OpenCV optical frame), frame-named poses, the SO(3) grid.
//! - [`shape`]: signed distance field grids, the SDF VAE (burn) and its fast CPU decoder.
//! - [`render`]: the differentiable sphere-tracing depth renderer of an SDF grid.
//! - [`mesh`]: triangle meshes: marching cubes of fitted SDFs, mesh file reading and writing.
//! - [`eval`]: pose and shape metrics of the paper (cpas-toolbox), surface sampling, aggregation.
//! - [`synth`]: procedural shapes, mesh → SDF, synthetic posed RGB-D sequences with ground truth.
//! - [`fit`]: the fitting losses (depth, SDF at observed points) and the multi-view chain rule.
//!
//! Conventions: SI units (metres, radians); every camera frame in a public type is the OpenCV optical
//! frame (x right, y down, z forward); poses are named `target_from_source`.

pub mod eval;
pub mod export;
pub mod fit;
pub mod geometry;
pub mod init;
pub mod io;
pub mod map;
pub mod markup;
pub mod mesh;
pub mod optim;
pub mod records;
pub mod render;
pub mod segment;
pub mod shape;
pub mod synth;
pub mod track;
pub mod train;
