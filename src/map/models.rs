//! The per-category models the mapping stage uses, loaded once per run.

use std::path::PathBuf;

use crate::init::model::{InitModel, load_init_weights};
use crate::shape::prototypes::fnv1a64_hex;
use crate::shape::registry::{CategoryConfig, ModelRegistry, RegistryError};
use crate::shape::{
    FastDecoder, FastDecoderError, LATENT_SIZE, LatentPrototypes, SdfGrid, VaeConfig,
    load_vae_safetensors,
};

/// Errors loading a category's models.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// Unknown category or bad `category.toml`.
    #[error(transparent)]
    Registry(#[from] RegistryError),
    /// The category folder has no VAE weights.
    #[error("category '{category}' has no trained VAE in {} (still training, or not shipped)", dir.display())]
    NoWeights {
        /// Category.
        category: String,
        /// Its folder.
        dir: PathBuf,
    },
    /// The weights cannot be loaded.
    #[error("category '{category}': {reason}")]
    Load {
        /// Category.
        category: String,
        /// Why.
        reason: String,
    },
}

/// One category's decoder, its decoded mean shape and settings.
#[derive(Debug)]
pub struct CategoryModel {
    /// `category.toml`.
    pub config: CategoryConfig,
    /// The VAE decoder (fast CPU kernels).
    pub decoder: FastDecoder,
    /// Decoded latent 0 (the category's mean shape), normalized units.
    pub mean_shape: SdfGrid,
    /// The weights file loaded.
    pub weights: PathBuf,
    /// The initialization network, if `category.toml` names one.
    pub init_net: Option<InitModel>,
    /// Latent prototypes, if `category.toml` names a file; empty otherwise.
    pub prototypes: Vec<[f32; LATENT_SIZE]>,
    /// Their decoded shapes, decoded on first use ([`CategoryModel::prototype_shapes`]).
    prototype_shapes: std::sync::OnceLock<Vec<SdfGrid>>,
}

impl CategoryModel {
    /// Loads a category by name: the weights named by its `category.toml`. A category whose VAE is still
    /// training (only `vae_training/` checkpoints) is not used.
    pub fn load(registry: &ModelRegistry, name: &str) -> Result<Self, ModelError> {
        let config = registry.config(name)?;
        let dir = registry.dir(name);
        let weights = dir.join(&config.vae);
        if !weights.is_file() {
            return Err(ModelError::NoWeights {
                category: name.into(),
                dir,
            });
        }
        let load_err = |reason: String| ModelError::Load {
            category: name.into(),
            reason,
        };
        let vae_config = VaeConfig {
            latent_size: config.latent_size,
            ..VaeConfig::default()
        };
        let vae = load_vae_safetensors(&weights, &vae_config, &burn::prelude::Device::flex())
            .map_err(|e| load_err(format!("{}: {e}", weights.display())))?;
        let decoder = FastDecoder::from_decoder(&vae.decoder)
            .map_err(|e| load_err(format!("{}: {e}", weights.display())))?;
        let mean_shape = decoder
            .forward(&[0.0; LATENT_SIZE])
            .map_err(|e| load_err(e.to_string()))?;
        let init_net = match &config.init {
            Some(file) => {
                let path = dir.join(file);
                Some(
                    load_init_weights(&path)
                        .map_err(|e| load_err(format!("initialization network: {e}")))?,
                )
            }
            None => None,
        };
        let prototypes = match &config.prototypes {
            Some(file) => {
                let path = dir.join(file);
                let found = LatentPrototypes::read(&path).map_err(|e| load_err(e.to_string()))?;
                let bytes = std::fs::read(&weights)
                    .map_err(|e| load_err(format!("{}: {e}", weights.display())))?;
                if found.vae_fnv1a64 != fnv1a64_hex(&bytes) {
                    return Err(load_err(format!(
                        "{} belongs to other VAE weights than {} (made from {}); run `sdfest train prototypes --category {name}` again",
                        path.display(),
                        weights.display(),
                        found.vae
                    )));
                }
                found.latents
            }
            None => Vec::new(),
        };
        Ok(Self {
            config,
            decoder,
            mean_shape,
            weights,
            init_net,
            prototypes,
            prototype_shapes: std::sync::OnceLock::new(),
        })
    }

    /// The prototypes' decoded shapes (normalized units), same order as [`CategoryModel::prototypes`];
    /// decoded once, when a fit first asks (only grid-search tracks use them).
    pub fn prototype_shapes(&self) -> Result<&[SdfGrid], FastDecoderError> {
        if let Some(shapes) = self.prototype_shapes.get() {
            return Ok(shapes);
        }
        let shapes = self
            .prototypes
            .iter()
            .map(|z| self.decoder.forward(z))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(self.prototype_shapes.get_or_init(|| shapes))
    }
}

/// Categories of `registry` whose models load, and why the others do not.
pub fn load_all(registry: &ModelRegistry) -> (Vec<CategoryModel>, Vec<ModelError>) {
    let mut ok = Vec::new();
    let mut failed = Vec::new();
    for name in registry.categories() {
        match CategoryModel::load(registry, &name) {
            Ok(m) => ok.push(m),
            Err(e) => failed.push(e),
        }
    }
    (ok, failed)
}
