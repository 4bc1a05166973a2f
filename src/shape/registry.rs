//! Per-category models in `models/<category>/`: `category.toml` (priors and settings) and the weights it
//! names. Categories are looked up by name; a user adds one by adding a folder.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Name of the per-category settings file.
pub const CATEGORY_FILE: &str = "category.toml";

/// Symmetry of a category about an axis of its canonical frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Symmetry {
    /// No rotational symmetry (mug, laptop, camera).
    None,
    /// Rotationally symmetric about the object's y axis (bottle, bowl, can).
    Y,
}

/// `category.toml`: what the pipeline needs to know about a category besides its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CategoryConfig {
    /// Category name (the folder name).
    pub name: String,
    /// VAE latent size.
    pub latent_size: usize,
    /// SDF grid resolution.
    pub resolution: usize,
    /// Symmetry axis.
    pub symmetry: Symmetry,
    /// Mean side of the SDF cube (2 × scale), metres (method §3.4 `extent_mean`).
    pub extent_mean_m: f64,
    /// Standard deviation of that side, metres.
    pub extent_std_m: f64,
    /// Nearest camera distance of the training views, metres.
    pub distance_min_m: f64,
    /// Farthest camera distance of the training views, metres.
    pub distance_max_m: f64,
    /// Depth beyond this is ignored at inference (method §5.2 `far_field`), metres.
    pub far_field_m: f64,
    /// Density for the exported mass (mass = density × mesh volume), kg/m³.
    pub density_kg_m3: f64,
    /// VAE weights file (safetensors, burn layout), relative to the category folder.
    pub vae: String,
    /// Initialization-network weights, if trained.
    #[serde(default)]
    pub init: Option<String>,
    /// Latent prototypes of the VAE (`sdfest train prototypes`), if made: the fit starts from the one that
    /// best explains the points.
    #[serde(default)]
    pub prototypes: Option<String>,
}

/// Errors of the model registry.
#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    /// No folder for the category.
    #[error("no model for category '{name}' in {}: available are {}", root.display(), if available.is_empty() { "none".to_string() } else { available.join(", ") })]
    UnknownCategory {
        /// Requested name.
        name: String,
        /// Models folder.
        root: PathBuf,
        /// Categories found.
        available: Vec<String>,
    },
    /// `category.toml` cannot be read.
    #[error("{}: {reason}", path.display())]
    BadConfig {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// Longest accepted category name, characters.
pub const MAX_CATEGORY_NAME: usize = 64;

/// Checks that a category name can name a folder on every platform and a node in the exported files:
/// 1..=[`MAX_CATEGORY_NAME`] ASCII letters, digits, `_` or `-`, not starting with `-`.
pub fn check_category_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("the category name is empty".into());
    }
    if name.len() > MAX_CATEGORY_NAME {
        return Err(format!(
            "the category name has {} characters (at most {MAX_CATEGORY_NAME})",
            name.len()
        ));
    }
    if name.starts_with('-')
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err(format!(
            "category '{name}': use ASCII letters, digits, '_' and '-' only (it names a folder and file names)"
        ));
    }
    Ok(())
}

/// The models folder.
#[derive(Debug, Clone)]
pub struct ModelRegistry {
    root: PathBuf,
}

impl ModelRegistry {
    /// A registry over `root` (usually `models/`).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The models folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Names of the categories with a `category.toml`, sorted.
    pub fn categories(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(&self.root)
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .filter(|e| e.path().join(CATEGORY_FILE).is_file())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        names.sort();
        names
    }

    /// The folder of a category.
    pub fn dir(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// Reads a category's settings.
    pub fn config(&self, name: &str) -> Result<CategoryConfig, RegistryError> {
        let path = self.dir(name).join(CATEGORY_FILE);
        if !path.is_file() {
            return Err(RegistryError::UnknownCategory {
                name: name.into(),
                root: self.root.clone(),
                available: self.categories(),
            });
        }
        let text = std::fs::read_to_string(&path).map_err(|e| RegistryError::BadConfig {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        let config: CategoryConfig =
            toml::from_str(&text).map_err(|e| RegistryError::BadConfig {
                path: path.clone(),
                reason: e.to_string(),
            })?;
        if config.name != name {
            return Err(RegistryError::BadConfig {
                path,
                reason: format!("name '{}' does not match the folder '{name}'", config.name),
            });
        }
        Ok(config)
    }
}

/// The settings of the six categories of the paper (method §3.4 priors; densities for the exported mass).
pub fn paper_category(name: &str) -> Option<CategoryConfig> {
    let (symmetry, z_min, z_max, mean, std, density) = match name {
        "bottle" => (Symmetry::Y, 0.5, 1.5, 0.30, 0.10, 1000.0),
        "bowl" => (Symmetry::Y, 0.2, 1.5, 0.20, 0.05, 2300.0),
        "camera" => (Symmetry::None, 0.3, 1.5, 0.20, 0.05, 800.0),
        "can" => (Symmetry::Y, 0.2, 1.5, 0.10, 0.02, 1000.0),
        "laptop" => (Symmetry::None, 0.5, 1.5, 0.35, 0.10, 1400.0),
        "mug" => (Symmetry::None, 0.2, 1.5, 0.11, 0.01, 2300.0),
        _ => return None,
    };
    Some(CategoryConfig {
        name: name.into(),
        latent_size: super::LATENT_SIZE,
        resolution: 64,
        symmetry,
        extent_mean_m: mean,
        extent_std_m: std,
        distance_min_m: z_min,
        distance_max_m: z_max,
        far_field_m: 2.0,
        density_kg_m3: density,
        vae: "vae.safetensors".into(),
        init: None,
        prototypes: None,
    })
}

/// The newest VAE weights of a category folder: the file its `category.toml` names (the weights
/// mapping uses), else the shipped `vae.safetensors`, else the latest training checkpoint
/// (`vae_training/checkpoint/weights.safetensors`, intermediate weights).
pub fn latest_vae_weights(category_dir: &Path) -> Option<PathBuf> {
    let configured = std::fs::read_to_string(category_dir.join(CATEGORY_FILE))
        .ok()
        .and_then(|text| toml::from_str::<CategoryConfig>(&text).ok())
        .map(|config| category_dir.join(config.vae));
    configured
        .into_iter()
        .chain([
            category_dir.join("vae.safetensors"),
            category_dir.join("vae_training/checkpoint/weights.safetensors"),
        ])
        .find(|p| p.is_file())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_category_lists_the_available_ones() {
        let tmp = std::env::temp_dir().join(format!("sdfest-registry-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(tmp.join("mug")).unwrap();
        let mug = paper_category("mug").unwrap();
        std::fs::write(
            tmp.join("mug").join(CATEGORY_FILE),
            toml::to_string(&mug).unwrap(),
        )
        .unwrap();
        let reg = ModelRegistry::new(&tmp);
        assert_eq!(reg.categories(), vec!["mug".to_string()]);
        assert_eq!(reg.config("mug").unwrap(), mug);
        let e = reg.config("teapot").unwrap_err();
        assert!(
            e.to_string().contains("teapot") && e.to_string().contains("available are mug"),
            "{e}"
        );
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    #[test]
    fn the_newest_vae_weights_are_those_the_category_file_names() {
        let tmp = std::env::temp_dir().join(format!("sdfest-registry-vae-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(tmp.join("broad")).unwrap();
        std::fs::write(tmp.join("vae.safetensors"), b"x").unwrap();
        assert_eq!(latest_vae_weights(&tmp), Some(tmp.join("vae.safetensors")));
        let mug = CategoryConfig {
            vae: "broad/vae.safetensors".into(),
            ..paper_category("mug").unwrap()
        };
        std::fs::write(tmp.join(CATEGORY_FILE), toml::to_string(&mug).unwrap()).unwrap();
        // Named but absent: the shipped file still serves.
        assert_eq!(latest_vae_weights(&tmp), Some(tmp.join("vae.safetensors")));
        std::fs::write(tmp.join("broad/vae.safetensors"), b"x").unwrap();
        assert_eq!(
            latest_vae_weights(&tmp),
            Some(tmp.join("broad/vae.safetensors"))
        );
        std::fs::remove_dir_all(&tmp).unwrap();
    }
}
