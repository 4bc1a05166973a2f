//! `sdfest train prototypes`: encodes a category's training shapes with its VAE and keeps a few latents
//! that cover them (see [`crate::shape::prototypes`]).

use std::path::Path;

use super::vae::TrainError;
use crate::shape::prototypes::{
    LatentPrototypes, PROTOTYPES_VERSION, farthest_point_choice, fnv1a64_hex,
};
use crate::shape::{FastVae, StateDict};
use crate::synth::dataset::{ShapeDataset, Split};

/// Encodes every training shape of `dataset` with the VAE of `weights` (its latent means) and chooses
/// `count` of them by [`farthest_point_choice`]. `weights_bytes` are the weights file's bytes (their hash
/// ties the prototypes to them); `progress(done, total)` is called per shape.
pub fn choose_prototypes(
    state: &StateDict,
    weights_bytes: &[u8],
    weights_name: &str,
    dataset: &ShapeDataset,
    dataset_name: &str,
    count: usize,
    progress: &dyn Fn(usize, usize),
) -> Result<LatentPrototypes, TrainError> {
    let setting = |reason: String| TrainError::Setting {
        name: "prototypes",
        reason,
    };
    if count == 0 {
        return Err(setting("--count must be at least 1".into()));
    }
    let vae = FastVae::from_state_dict(state).map_err(|e| setting(e.to_string()))?;
    let entries = dataset.entries(Split::Train);
    if entries.is_empty() {
        return Err(setting(format!("{dataset_name} has no training shapes")));
    }
    let mut latents = Vec::with_capacity(entries.len());
    for (k, entry) in entries.iter().enumerate() {
        let target = dataset.load(entry)?;
        let (mean, _) = vae
            .encode(&target)
            .map_err(|e| setting(format!("{dataset_name}, shape {}: {e}", entry.index)))?;
        latents.push(mean);
        progress(k + 1, entries.len());
    }
    let (chosen, covering_radius) = farthest_point_choice(&latents, count);
    Ok(LatentPrototypes {
        version: PROTOTYPES_VERSION,
        category: dataset.manifest.category.clone(),
        vae: weights_name.into(),
        vae_fnv1a64: fnv1a64_hex(weights_bytes),
        dataset: dataset_name.into(),
        encoded_shapes: latents.len(),
        indices: chosen.iter().map(|&k| entries[k].index).collect(),
        latents: chosen.iter().map(|&k| latents[k]).collect(),
        covering_radius,
    })
}

/// Writes `prototypes` to `path` (atomically), creating its folder.
pub fn write_prototypes(path: &Path, prototypes: &LatentPrototypes) -> Result<(), TrainError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(super::vae::io_err("create", dir))?;
    }
    prototypes.write(path).map_err(|e| TrainError::Setting {
        name: "prototypes",
        reason: e.to_string(),
    })
}
