//! Installing trained weights into a category's model folder (`models/<category>/`), so that mapping uses
//! them: the weights file is copied under a temporary name and renamed into place, and `category.toml` is
//! rewritten the same way, so an interrupted install leaves the old model working, never half a new one.

use std::path::{Path, PathBuf};

use super::vae::{TrainError, VAE_WEIGHTS};
use crate::init::model::INIT_WEIGHTS;
use crate::shape::registry::{CATEGORY_FILE, CategoryConfig, paper_category};

/// What an install wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Installed {
    /// The installed weights file.
    pub weights: PathBuf,
    /// The category's `category.toml` (written or updated).
    pub config: PathBuf,
}

/// Installs trained VAE weights as `category_dir/vae.safetensors`. A missing `category.toml` is created
/// with the paper's settings for the category (a new category gets the mug's, under its own name); an
/// existing one is kept as it is.
pub fn install_vae(
    category_dir: &Path,
    category: &str,
    trained: &Path,
) -> Result<Installed, TrainError> {
    let weights = category_dir.join(VAE_WEIGHTS);
    copy_atomically(trained, &weights)?;
    let config = category_dir.join(CATEGORY_FILE);
    if !config.is_file() {
        let settings = match paper_category(category) {
            Some(c) => c,
            None => CategoryConfig {
                name: category.to_string(),
                ..paper_category("mug").ok_or_else(|| TrainError::Setting {
                    name: "category",
                    reason: "the built-in mug settings are missing".into(),
                })?
            },
        };
        write_config(&config, &settings)?;
    }
    Ok(Installed { weights, config })
}

/// Installs a trained initialization network as `category_dir/init.safetensors` and names it in the
/// category's `category.toml` (`config`, the category's current settings, with `init` set).
pub fn install_init(
    category_dir: &Path,
    config: &CategoryConfig,
    trained: &Path,
) -> Result<Installed, TrainError> {
    let weights = category_dir.join(INIT_WEIGHTS);
    copy_atomically(trained, &weights)?;
    let path = category_dir.join(CATEGORY_FILE);
    let settings = CategoryConfig {
        init: Some(INIT_WEIGHTS.to_string()),
        ..config.clone()
    };
    write_config(&path, &settings)?;
    Ok(Installed {
        weights,
        config: path,
    })
}

/// Names a prototype file (relative to `category_dir`) in the category's `category.toml` (`config`, its
/// current settings, with `prototypes` set), rewritten atomically.
pub fn install_prototypes(
    category_dir: &Path,
    config: &CategoryConfig,
    relative: &str,
) -> Result<PathBuf, TrainError> {
    let path = category_dir.join(CATEGORY_FILE);
    write_config(
        &path,
        &CategoryConfig {
            prototypes: Some(relative.to_string()),
            ..config.clone()
        },
    )?;
    Ok(path)
}

fn temporary(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.partial.{}", std::process::id()))
}

fn io_err(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + use<> {
    let path = path.to_path_buf();
    move |cause| TrainError::Io {
        action,
        path,
        cause,
    }
}

/// Writes `bytes` to `path` under a temporary name and renames it into place.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err("create", dir))?;
    }
    let tmp = temporary(path);
    if let Err(e) = std::fs::write(&tmp, bytes) {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err("write", &tmp)(e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err("rename into", path)(e)
    })
}

fn copy_atomically(from: &Path, to: &Path) -> Result<(), TrainError> {
    let bytes = std::fs::read(from).map_err(io_err("read", from))?;
    write_atomically(to, &bytes)
}

fn write_config(path: &Path, config: &CategoryConfig) -> Result<(), TrainError> {
    let text = toml::to_string(config).map_err(|e| TrainError::Setting {
        name: "category.toml",
        reason: e.to_string(),
    })?;
    write_atomically(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn installs_weights_and_names_them_without_leftovers() {
        let tmp = tempfile::tempdir().unwrap();
        let trained = tmp.path().join("trained.bin");
        std::fs::write(&trained, b"weights").unwrap();
        let dir = tmp.path().join("models/newcat");
        let vae = install_vae(&dir, "newcat", &trained).unwrap();
        assert_eq!(std::fs::read(&vae.weights).unwrap(), b"weights");
        let config: CategoryConfig =
            toml::from_str(&std::fs::read_to_string(&vae.config).unwrap()).unwrap();
        assert_eq!(config.name, "newcat");
        assert!(config.init.is_none());
        let init = install_init(&dir, &config, &trained).unwrap();
        let config: CategoryConfig =
            toml::from_str(&std::fs::read_to_string(&init.config).unwrap()).unwrap();
        assert_eq!(config.init.as_deref(), Some(INIT_WEIGHTS));
        let names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
        // A missing source fails and leaves the installed model as it was.
        assert!(install_vae(&dir, "newcat", &tmp.path().join("missing")).is_err());
        assert_eq!(std::fs::read(&vae.weights).unwrap(), b"weights");
    }
}
