//! Latent prototypes of a category: a few latents, each the encoding of one training shape, chosen so that
//! every training shape's latent lies near one of them. A fit that has no predicted latent (the grid-search
//! initializer), or a predicted latent from a single view, can then start from the prototype whose decoded
//! shape best explains the points of all views, not only from the mean shape: a slim tall can and a short
//! wide tin lie far apart in the latent space, and a fit started from the mean reaches neither.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::vae::LATENT_SIZE;

/// Version of the prototype file format.
pub const PROTOTYPES_VERSION: u32 = 1;

/// Prototypes `sdfest train prototypes` picks by default.
pub const DEFAULT_PROTOTYPES: usize = 8;

/// Errors of the prototype file.
#[derive(Debug, thiserror::Error)]
pub enum PrototypeError {
    /// The file cannot be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a prototype file of this version.
    #[error("{}: not a latent prototype file: {reason}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// The file cannot be written (the message names it).
    #[error(transparent)]
    Write(crate::io::SequenceError),
    /// The file parses but its content cannot be used.
    #[error("{}: {reason}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
}

/// The prototype file (`prototypes.json` beside the VAE weights whose latent space it is).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentPrototypes {
    /// [`PROTOTYPES_VERSION`].
    pub version: u32,
    /// Category.
    pub category: String,
    /// The VAE weights that encoded the shapes, as given to the command.
    pub vae: String,
    /// FNV-1a 64 hash of those weights' bytes (hex): a model refuses prototypes of another latent space.
    pub vae_fnv1a64: String,
    /// The dataset whose training split was encoded, as given to the command.
    pub dataset: String,
    /// Training shapes encoded.
    pub encoded_shapes: usize,
    /// Dataset indices of the shapes chosen, in the order chosen.
    pub indices: Vec<u64>,
    /// Their latent means (μ), same order.
    pub latents: Vec<[f32; LATENT_SIZE]>,
    /// The largest Euclidean latent distance from an encoded shape to its nearest prototype (the covering
    /// radius the choice minimizes, latent units; the prior's standard deviation is 1).
    pub covering_radius: f32,
}

impl LatentPrototypes {
    /// Reads and checks a prototype file: its version, at least one latent, every value finite.
    pub fn read(path: &Path) -> Result<Self, PrototypeError> {
        let text = std::fs::read_to_string(path).map_err(|source| PrototypeError::Io {
            path: path.into(),
            source,
        })?;
        let file: Self = serde_json::from_str(&text).map_err(|e| PrototypeError::Parse {
            path: path.into(),
            reason: e.to_string(),
        })?;
        let invalid = |reason: String| PrototypeError::Invalid {
            path: path.into(),
            reason,
        };
        if file.version != PROTOTYPES_VERSION {
            return Err(invalid(format!(
                "version {} (this build reads {PROTOTYPES_VERSION})",
                file.version
            )));
        }
        if file.latents.is_empty() {
            return Err(invalid("no latents".into()));
        }
        if let Some(k) = file
            .latents
            .iter()
            .position(|z| z.iter().any(|v| !v.is_finite()))
        {
            return Err(invalid(format!("latent {k} is not finite")));
        }
        Ok(file)
    }

    /// Writes the file through a temporary sibling, renamed into place when complete.
    pub fn write(&self, path: &Path) -> Result<(), PrototypeError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| PrototypeError::Parse {
            path: path.into(),
            reason: e.to_string(),
        })?;
        crate::io::write_atomically(path, |tmp| std::fs::write(tmp, &text))
            .map_err(PrototypeError::Write)
    }
}

/// FNV-1a 64 hash of `bytes`, 16 hex digits: identifies the weights a prototype file belongs to.
pub fn fnv1a64_hex(bytes: &[u8]) -> String {
    let hash = bytes.iter().fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    format!("{hash:016x}")
}

fn distance(a: &[f32; LATENT_SIZE], b: &[f32; LATENT_SIZE]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f32>()
        .sqrt()
}

/// Greedy k-center choice (Gonzalez 1985): the latent nearest the origin (the prior's mean) first, then
/// repeatedly the latent farthest from those chosen, `count` at most. Returns the chosen indices and the
/// covering radius (largest distance of any latent to its nearest chosen one), within twice the optimum.
/// Farthest-point choice, not k-means, because a fit needs a start near the extremes of the family (the
/// slimmest can), which k-means centroids average away.
pub fn farthest_point_choice(latents: &[[f32; LATENT_SIZE]], count: usize) -> (Vec<usize>, f32) {
    let origin = [0.0; LATENT_SIZE];
    let Some(first) = (0..latents.len())
        .min_by(|&a, &b| distance(&latents[a], &origin).total_cmp(&distance(&latents[b], &origin)))
    else {
        return (Vec::new(), 0.0);
    };
    let mut chosen = vec![first];
    let mut nearest: Vec<f32> = latents
        .iter()
        .map(|z| distance(z, &latents[first]))
        .collect();
    while chosen.len() < count.min(latents.len()) {
        let (next, d) = nearest
            .iter()
            .copied()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((first, 0.0));
        if d <= 0.0 {
            break;
        }
        chosen.push(next);
        for (n, z) in nearest.iter_mut().zip(latents) {
            *n = n.min(distance(z, &latents[next]));
        }
    }
    let radius = nearest.iter().copied().fold(0.0, f32::max);
    (chosen, radius)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn z(v: f32, w: f32) -> [f32; LATENT_SIZE] {
        let mut z = [0.0; LATENT_SIZE];
        z[0] = v;
        z[1] = w;
        z
    }

    #[test]
    fn farthest_point_choice_starts_near_the_mean_and_reaches_the_extremes() {
        // A dense cluster at the origin and two outliers: k-means with 3 centres would split the cluster,
        // the k-center choice takes both outliers.
        let mut latents: Vec<_> = (0..20).map(|i| z(0.01 * i as f32, 0.0)).collect();
        latents.push(z(3.0, 0.0));
        latents.push(z(0.0, -2.0));
        let (chosen, radius) = farthest_point_choice(&latents, 3);
        assert_eq!(chosen, vec![0, 20, 21]);
        assert!((radius - 0.19).abs() < 1e-5, "{radius}");
        // Asking for more than there are distinct latents stops at the distinct ones.
        let same = vec![z(1.0, 1.0); 4];
        assert_eq!(farthest_point_choice(&same, 3).0, vec![0]);
        assert!(farthest_point_choice(&[], 3).0.is_empty());
    }

    #[test]
    fn fnv1a64_matches_its_reference_values() {
        // The published FNV-1a 64 test vectors.
        assert_eq!(fnv1a64_hex(b""), "cbf29ce484222325");
        assert_eq!(fnv1a64_hex(b"a"), "af63dc4c8601ec8c");
    }

    #[test]
    fn prototype_files_round_trip_and_bad_ones_are_named() {
        let dir = std::env::temp_dir().join(format!("sdfest-prototypes-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("prototypes.json");
        let file = LatentPrototypes {
            version: PROTOTYPES_VERSION,
            category: "can".into(),
            vae: "vae.safetensors".into(),
            vae_fnv1a64: fnv1a64_hex(b"weights"),
            dataset: "data/shapes/can".into(),
            encoded_shapes: 2,
            indices: vec![0, 1],
            latents: vec![z(0.0, 0.0), z(1.0, 2.0)],
            covering_radius: 0.0,
        };
        file.write(&path).unwrap();
        assert_eq!(LatentPrototypes::read(&path).unwrap(), file);
        std::fs::write(&path, r#"{"version": 1}"#).unwrap();
        let e = LatentPrototypes::read(&path).unwrap_err().to_string();
        assert!(
            e.contains("prototypes.json") && e.contains("not a latent prototype file"),
            "{e}"
        );
        let mut empty = file.clone();
        empty.latents.clear();
        empty.write(&path).unwrap();
        let e = LatentPrototypes::read(&path).unwrap_err().to_string();
        assert!(e.contains("no latents"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
