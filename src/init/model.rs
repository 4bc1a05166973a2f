//! A trained initialization network as inference uses it ([`InitModel`]), and its weights file:
//! safetensors with the architecture and the training point count in the metadata. Training lives in
//! [`crate::train::init`]; this module is what mapping needs, so mapping does not depend on the trainer.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::fast_net::FastInitNet;
use super::network::InitNetConfig;
use crate::geometry::So3Grid;
use crate::shape::checkpoint::{load_state_dict_safetensors, save_state_dict_safetensors};

/// Final weights file name.
pub const INIT_WEIGHTS: &str = "init.safetensors";
/// Metadata key of the architecture (JSON of [`InitNetConfig`]).
pub const META_CONFIG: &str = "sdfest.init_net";
/// Metadata key of the training point count (views are subsampled to it at inference too).
pub const META_POINTS: &str = "sdfest.points";

/// Errors reading or writing an initialization-network weights file.
#[derive(Debug, thiserror::Error)]
pub enum InitWeightsError {
    /// The file cannot be read or written as safetensors.
    #[error(transparent)]
    Checkpoint(#[from] crate::shape::CheckpointError),
    /// The file is readable but is not a usable sdfest initialization network.
    #[error("{}: {reason}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// A trained network ready for inference: weights, architecture and the training point count.
#[derive(Debug, Clone)]
pub struct InitModel {
    /// Weights (hand-written passes, eval mode at inference).
    pub net: FastInitNet,
    /// Points per set the network was trained with.
    pub points: usize,
}

/// Saves `net` with its architecture and point count in the file's metadata.
pub fn save_init_weights(
    net: &FastInitNet,
    points: usize,
    path: &Path,
) -> Result<(), InitWeightsError> {
    let mut meta = HashMap::new();
    let json = serde_json::to_string(net.config()).map_err(|e| InitWeightsError::Invalid {
        path: path.to_path_buf(),
        reason: format!("architecture cannot be serialized: {e}"),
    })?;
    meta.insert(META_CONFIG.to_string(), json);
    meta.insert(META_POINTS.to_string(), points.to_string());
    Ok(save_state_dict_safetensors(
        &net.to_state_dict(),
        meta,
        path,
    )?)
}

/// Loads weights written by [`save_init_weights`] of an initialization network: its logits must be the
/// cells of the SO(3) grid of resolution 1.
pub fn load_init_weights(path: &Path) -> Result<InitModel, InitWeightsError> {
    let model = load_point_net_weights(path)?;
    let cells = So3Grid::new(1).map(|g| g.len()).unwrap_or(0);
    if model.net.config().cells != cells {
        return Err(InitWeightsError::Invalid {
            path: path.to_path_buf(),
            reason: format!(
                "{} orientation logits where the SO(3) grid of resolution 1 has {cells} cells",
                model.net.config().cells
            ),
        });
    }
    Ok(model)
}

/// Loads weights written by [`save_init_weights`] with any number of logits (the objectness classifier
/// has one per class).
pub fn load_point_net_weights(path: &Path) -> Result<InitModel, InitWeightsError> {
    let (dict, meta) = load_state_dict_safetensors(path)?;
    let bad = |reason: String| InitWeightsError::Invalid {
        path: path.to_path_buf(),
        reason,
    };
    let config: InitNetConfig = meta
        .get(META_CONFIG)
        .ok_or_else(|| {
            bad(format!(
                "no `{META_CONFIG}` metadata (not an sdfest init network file)"
            ))
        })
        .and_then(|j| {
            serde_json::from_str(j).map_err(|e| {
                bad(format!(
                    "`{META_CONFIG}` metadata is not a valid architecture: {e}"
                ))
            })
        })?;
    let points: usize = meta
        .get(META_POINTS)
        .ok_or_else(|| bad(format!("no `{META_POINTS}` metadata")))?
        .parse()
        .map_err(|e| bad(format!("`{META_POINTS}` metadata is not a count: {e}")))?;
    if points == 0 {
        return Err(bad(format!("`{META_POINTS}` metadata is 0")));
    }
    let net = FastInitNet::from_state_dict(&config, &dict).map_err(|e| bad(e.to_string()))?;
    Ok(InitModel { net, points })
}
