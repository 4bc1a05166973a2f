//! sdfest: object-level 3D maps from posed RGB-D recordings.
//!
//! The crate implements the SDFEst method (Bruns & Jensfelt, RA-L 2022; `docs/method.md` describes it, and
//! code comments cite its sections as "method §N.M") as a batch mapping pipeline. Its modules are the
//! pipeline's stages, layered from [`geometry`] and [`io`] at the bottom to [`map`], [`export`], [`eval`]
//! and [`train`] at the top (`docs/architecture.md`; `tests/layers.rs` keeps the order):
//!
//! - [`io`]: posed RGB-D sequences (MCAP with ROS 2 CDR messages, folders, TUM RGB-D, Redwood `.log`).
//! - [`geometry`]: pinhole cameras (OpenCV optical frame), frame-named poses, the SO(3) grid.
//! - [`shape`]: signed distance field grids, the SDF VAE (burn) and its fast CPU decoder, the model registry.
//! - [`records`]: the file records `scene.json` and `groundtruth.json`.
//! - [`render`]: the differentiable sphere-tracing depth renderer of an SDF grid.
//! - [`mesh`]: triangle meshes: marching cubes of fitted SDFs, mesh file reading and writing.
//! - [`segment`], [`track`]: per-frame detections and their association into object tracks.
//! - [`init`]: per-view initialization (network or grid search over the SO(3) grid).
//! - [`fit`]: the fitting losses (depth, SDF at observed points) and the joint multi-view optimizer.
//! - [`map`]: the pipeline as one call ([`map::Mapper`]).
//! - [`export`]: the run folder: `scene.json`, `scene.glb` with collision meshes, URDF/MJCF sidecars.
//! - [`eval`]: pose and shape metrics of the paper (cpas-toolbox), scene evaluation, protocols.
//! - [`synth`]: procedural shapes, mesh → SDF, synthetic posed RGB-D sequences with ground truth.
//! - [`train`]: the VAE and initialization-network trainers.
//!
//! Conventions: SI units (metres, radians); every camera frame in a public type is the OpenCV optical
//! frame (x right, y down, z forward); poses are named `target_from_source`.
//!
//! Map the shipped sample with the shipped models and score it against its ground truth, all in memory:
//!
//! ```
//! use std::path::Path;
//! use sdfest::eval::scene::evaluate_scene_with;
//! use sdfest::export::scene_file::{object_meshes, scene_file};
//! use sdfest::io::{ReadOptions, Sequence};
//! use sdfest::map::{MapSettings, Mapper, NoProgress};
//! use sdfest::records::GroundTruth;
//! use sdfest::shape::registry::ModelRegistry;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let root = Path::new(env!("CARGO_MANIFEST_DIR"));
//! let sample = root.join("sequences/tabletop");
//! // The models are loaded once; `mapper.map` can then be called for many recordings.
//! let mapper = Mapper::new(&ModelRegistry::new(root.join("models")), MapSettings::default())?;
//! let sequence = Sequence::open(&sample, &ReadOptions::default())?;
//! let result = mapper.map(&sequence, &NoProgress)?;
//!
//! let scene = scene_file(&result, "tabletop");
//! let truth = GroundTruth::read(&sample.join("groundtruth.json"))?;
//! let evaluation = evaluate_scene_with(&scene, &object_meshes(&result), &truth, sample.as_path(), 2000, 0);
//! assert_eq!(evaluation.matched.len(), 4);
//! for m in &evaluation.matched {
//!     assert!(m.position_error_m < 0.02, "{} is {} m off", m.category, m.position_error_m);
//! }
//! # Ok(())
//! # }
//! ```

pub mod batch;
pub mod classify;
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
