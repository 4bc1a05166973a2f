//! Training of the per-category models: the SDF VAE (method §1.3) and, on synthetic views rendered from it,
//! the initialization network (method §3.4–3.5); and the objectness classifier on clutter scenes.

pub mod init;
pub mod init_views;
pub mod install;
pub mod objectness;
pub mod prototypes;
pub mod quality;
pub mod vae;

/// Default checkpoint interval of both trainers, iterations (the CLI's `--checkpoint-every` default).
pub const DEFAULT_CHECKPOINT_EVERY: u64 = 500;
