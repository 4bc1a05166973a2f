//! Training SDF datasets: procedural shapes of one family (or a user's mesh folder) converted to SDF grids
//! and stored as a folder a trainer can stream from.
//!
//! Layout: `manifest.json` (category, resolution, seed, one entry per shape with its split and metric SDF
//! scale) and `sdf/NNNNN.bin` (R³ little-endian f32, `[x][y][z]`, normalized units). Shape `i` of a
//! procedural family is generated from [`shape_seed`]`(seed, i)`, so a dataset can be recreated bit-for-bit
//! from its manifest; held-out shapes use indices from [`HELD_OUT_OFFSET`] on and are never trained on.

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::ShapeFamily;
use super::mesh_sdf::{MeshSdfError, mesh_to_sdf};
use crate::mesh::TriangleMesh;
use crate::shape::SdfGrid;

/// Shape indices at and above this offset form the held-out split.
pub const HELD_OUT_OFFSET: u64 = 1_000_000;
/// Manifest schema version.
pub const DATASET_VERSION: u32 = 1;

/// Errors of dataset generation and reading.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// File system error.
    #[error("cannot {action} {}: {cause}", path.display())]
    Io {
        /// What was attempted.
        action: &'static str,
        /// File at fault.
        path: PathBuf,
        /// Underlying error.
        cause: std::io::Error,
    },
    /// Manifest or SDF file is invalid.
    #[error("{}: {reason}", path.display())]
    Invalid {
        /// File at fault.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// No shape could be converted.
    #[error("no usable shape: all {count} were rejected (first: {first})")]
    Empty {
        /// Shapes tried.
        count: usize,
        /// The first rejection reason.
        first: String,
    },
}

/// Which split a shape belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Used for training.
    Train,
    /// Held out for evaluation; never trained on.
    HeldOut,
}

/// One shape of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeEntry {
    /// Shape index (procedural seed index, or position in the mesh folder).
    pub index: u64,
    /// Split.
    pub split: Split,
    /// SDF scale of the shape at its generated metric size: half the side of the SDF cube, metres.
    pub scale_m: f64,
    /// Source mesh file, for user meshes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mesh: Option<String>,
    /// SDF file, relative to the dataset folder.
    pub file: String,
}

/// `manifest.json` of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Schema version.
    pub version: u32,
    /// Category name.
    pub category: String,
    /// Procedural family, if generated.
    pub family: Option<ShapeFamily>,
    /// Grid resolution R.
    pub resolution: usize,
    /// Base seed.
    pub seed: u64,
    /// The procedural shapes are [`broadened_shape`]s (else [`procedural_shape`]s). Absent in older
    /// manifests: false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub broadened: bool,
    /// Shapes.
    pub shapes: Vec<ShapeEntry>,
    /// Shapes that were rejected, with the reason.
    pub rejected: Vec<(String, String)>,
}

/// The RNG seed of procedural shape `index` under base seed `seed`.
pub fn shape_seed(seed: u64, index: u64) -> u64 {
    // SplitMix64 of the pair: distinct, well-mixed seeds for neighbouring indices.
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(index)
        .wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Procedural shape `index` of `family` under `seed` (metres, canonical frame).
pub fn procedural_shape(family: ShapeFamily, seed: u64, index: u64) -> TriangleMesh {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(seed, index));
    family.generate(&mut rng)
}

/// Share of a broadened dataset's shapes drawn from the family's variants
/// ([`ShapeFamily::generate_variant`]).
pub const VARIANT_SHARE: f64 = 0.35;
/// Salt of the seed that decides whether a broadened shape is a variant (its own stream, so the classic
/// shapes of a broadened dataset are the classic dataset's shapes of the same indices).
const VARIANT_SALT: u64 = 0x7A81_A175;

/// Shape `index` of the broadened family: with probability [`VARIANT_SHARE`] a variant of the category's
/// wider variety, else [`procedural_shape`] of the same index.
pub fn broadened_shape(family: ShapeFamily, seed: u64, index: u64) -> TriangleMesh {
    broadened_variant(family, seed, index).unwrap_or_else(|| procedural_shape(family, seed, index))
}

/// The variant that [`broadened_shape`] gives for `index`, or `None` where it gives the classic shape.
pub fn broadened_variant(family: ShapeFamily, seed: u64, index: u64) -> Option<TriangleMesh> {
    variant_drawn(seed, index).and_then(|mut rng| family.generate_variant(&mut rng))
}

/// The generator of shape `index`'s variant when the draw picks one ([`VARIANT_SHARE`]), else `None`.
fn variant_drawn(seed: u64, index: u64) -> Option<rand_chacha::ChaCha8Rng> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(seed ^ VARIANT_SALT, index));
    rng.random_bool(VARIANT_SHARE).then_some(rng)
}

/// Whether [`broadened_shape`] `index` is symmetric about its y axis where the classic shape is not: the
/// mug family's variant is a cup without a handle (scored about its axis, like the evaluation set's). Only
/// the draw is made, not the mesh: the mug family always has its variant.
pub fn broadened_symmetric_about_y(family: ShapeFamily, seed: u64, index: u64) -> bool {
    family == ShapeFamily::Mug && variant_drawn(seed, index).is_some()
}

impl Manifest {
    /// The mesh procedural shape `index` of this dataset was made from (metres, canonical frame):
    /// [`broadened_shape`] or [`procedural_shape`] as the dataset was generated; `None` for datasets of
    /// user meshes.
    pub fn procedural_mesh(&self, index: u64) -> Option<TriangleMesh> {
        let family = self.family?;
        Some(if self.broadened {
            broadened_shape(family, self.seed, index)
        } else {
            procedural_shape(family, self.seed, index)
        })
    }
}

/// Generates `train` + `held_out` procedural shapes into `dir` (created; must not exist); `broadened`
/// draws them from [`broadened_shape`]. `progress(done, total)` is called as shapes finish.
#[allow(clippy::too_many_arguments)] // the dataset's definition, each named where it is passed
pub fn generate_procedural(
    family: ShapeFamily,
    train: usize,
    held_out: usize,
    seed: u64,
    resolution: usize,
    broadened: bool,
    dir: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest, DatasetError> {
    let indices: Vec<(u64, Split)> = (0..train as u64)
        .map(|i| (i, Split::Train))
        .chain((0..held_out as u64).map(|i| (HELD_OUT_OFFSET + i, Split::HeldOut)))
        .collect();
    let sources: Vec<Source> = indices
        .into_iter()
        .map(|(i, split)| {
            let mesh = if broadened {
                broadened_shape(family, seed, i)
            } else {
                procedural_shape(family, seed, i)
            };
            (i, split, None, Ok(mesh))
        })
        .collect();
    write_dataset(
        family.name(),
        Some(family),
        (seed, broadened),
        resolution,
        sources,
        dir,
        progress,
    )
}

/// Converts user meshes into a dataset: every `held_out_every`-th mesh (sorted by path) is held out.
/// Unreadable or rejected meshes are reported in [`Manifest::rejected`] and skipped.
pub fn generate_from_meshes(
    category: &str,
    meshes: &[PathBuf],
    held_out_every: usize,
    resolution: usize,
    dir: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest, DatasetError> {
    let mut sorted = meshes.to_vec();
    sorted.sort();
    let sources = sorted
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let split = if held_out_every > 0 && i % held_out_every == held_out_every - 1 {
                Split::HeldOut
            } else {
                Split::Train
            };
            let mesh = crate::mesh::io::load_mesh(p).map_err(|e| e.to_string());
            (i as u64, split, Some(p.display().to_string()), mesh)
        })
        .collect();
    write_dataset(
        category,
        None,
        (0, false),
        resolution,
        sources,
        dir,
        progress,
    )
}

/// Mesh file extensions [`collect_mesh_files`] picks up (lower case).
pub const MESH_EXTENSIONS: [&str; 5] = ["obj", "stl", "ply", "gltf", "glb"];

/// Mesh files under `paths` (folders searched recursively, files by [`MESH_EXTENSIONS`]), sorted, each
/// once: folders are followed through symbolic links but visited once by their resolved path, so a link
/// loop ends and a mesh reached twice is converted once. A path that is neither a folder nor a mesh file is
/// an error.
pub fn collect_mesh_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>, DatasetError> {
    let io = |action, path: &Path| {
        let path = path.to_path_buf();
        move |cause| DatasetError::Io {
            action,
            path,
            cause,
        }
    };
    let mut files = std::collections::BTreeMap::new();
    let mut visited = std::collections::HashSet::new();
    let mut stack: Vec<(PathBuf, bool)> = paths.iter().map(|p| (p.clone(), true)).collect();
    while let Some((p, given)) = stack.pop() {
        let meta = std::fs::metadata(&p).map_err(io("read", &p))?;
        let resolved = std::fs::canonicalize(&p).map_err(io("resolve", &p))?;
        if meta.is_dir() {
            if !visited.insert(resolved) {
                continue;
            }
            for e in std::fs::read_dir(&p).map_err(io("list", &p))? {
                stack.push((e.map_err(io("list", &p))?.path(), false));
            }
        } else if p
            .extension()
            .is_some_and(|e| MESH_EXTENSIONS.contains(&e.to_string_lossy().to_lowercase().as_str()))
        {
            files.entry(resolved).or_insert(p);
        } else if given {
            return Err(DatasetError::Invalid {
                path: p,
                reason: "not a mesh file (expected .obj, .stl, .ply, .gltf or .glb) or folder"
                    .into(),
            });
        }
    }
    let mut out: Vec<PathBuf> = files.into_values().collect();
    out.sort();
    Ok(out)
}

type Source = (u64, Split, Option<String>, Result<TriangleMesh, String>);

fn write_dataset(
    category: &str,
    family: Option<ShapeFamily>,
    (seed, broadened): (u64, bool),
    resolution: usize,
    sources: Vec<Source>,
    dir: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest, DatasetError> {
    let invalid = |reason: String| DatasetError::Invalid {
        path: dir.to_path_buf(),
        reason,
    };
    crate::shape::registry::check_category_name(category)
        .map_err(|reason| invalid(format!("--category: {reason}")))?;
    // Checked once here, before any mesh is converted (or memory allocated for a grid).
    super::mesh_sdf::check_resolution(resolution)
        .map_err(|e| invalid(format!("--resolution: {e}")))?;
    if dir.exists() {
        return Err(invalid("already exists; remove it first".into()));
    }
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dataset".into());
    let staging = dir.with_file_name(format!(".{name}.partial.{}", std::process::id()));
    let sdf_dir = staging.join("sdf");
    std::fs::create_dir_all(&sdf_dir).map_err(|e| DatasetError::Io {
        action: "create",
        path: sdf_dir.clone(),
        cause: e,
    })?;
    let total = sources.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<ShapeEntry, (String, String)>> = sources
        .into_par_iter()
        .map(|(index, split, mesh_name, mesh)| {
            let label = mesh_name
                .clone()
                .unwrap_or_else(|| format!("{category} #{index}"));
            let result = mesh
                .and_then(|m| mesh_to_sdf(&m, resolution).map_err(|e: MeshSdfError| e.to_string()))
                .and_then(|(grid, norm)| {
                    let file = format!("sdf/{index:07}.bin");
                    write_sdf(&staging.join(&file), &grid).map_err(|e| e.to_string())?;
                    Ok(ShapeEntry {
                        index,
                        split,
                        scale_m: 1.0 / norm.scale,
                        mesh: mesh_name,
                        file,
                    })
                })
                .map_err(|reason| (label, reason));
            progress(
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                total,
            );
            result
        })
        .collect();
    let mut shapes = Vec::new();
    let mut rejected = Vec::new();
    for r in results {
        match r {
            Ok(e) => shapes.push(e),
            Err(e) => rejected.push(e),
        }
    }
    if shapes.is_empty() {
        let _ = std::fs::remove_dir_all(&staging);
        return Err(DatasetError::Empty {
            count: total,
            first: rejected
                .first()
                .map(|r| format!("{}: {}", r.0, r.1))
                .unwrap_or_default(),
        });
    }
    let manifest = Manifest {
        version: DATASET_VERSION,
        category: category.to_string(),
        family,
        resolution,
        seed,
        broadened,
        shapes,
        rejected,
    };
    let path = staging.join("manifest.json");
    let json = serde_json::to_string_pretty(&manifest).map_err(|e| DatasetError::Invalid {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    std::fs::write(&path, json).map_err(|e| DatasetError::Io {
        action: "write",
        path,
        cause: e,
    })?;
    std::fs::rename(&staging, dir).map_err(|e| DatasetError::Io {
        action: "rename into",
        path: dir.to_path_buf(),
        cause: e,
    })?;
    Ok(manifest)
}

/// Writes a grid as little-endian f32.
pub fn write_sdf(path: &Path, grid: &SdfGrid) -> Result<(), DatasetError> {
    let bytes: Vec<u8> = grid.values().iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).map_err(|e| DatasetError::Io {
        action: "write",
        path: path.to_path_buf(),
        cause: e,
    })
}

/// Reads a little-endian f32 grid of resolution `r`.
pub fn read_sdf(path: &Path, r: usize) -> Result<SdfGrid, DatasetError> {
    let bytes = std::fs::read(path).map_err(|e| DatasetError::Io {
        action: "read",
        path: path.to_path_buf(),
        cause: e,
    })?;
    if bytes.len() != 4 * r * r * r {
        return Err(DatasetError::Invalid {
            path: path.to_path_buf(),
            reason: format!(
                "{} bytes, expected {} for {r}³ f32",
                bytes.len(),
                4 * r * r * r
            ),
        });
    }
    let values = bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    SdfGrid::new(values).map_err(|e| DatasetError::Invalid {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// A dataset folder opened for reading.
#[derive(Debug, Clone)]
pub struct ShapeDataset {
    root: PathBuf,
    /// The parsed manifest.
    pub manifest: Manifest,
}

impl ShapeDataset {
    /// Opens a dataset folder.
    pub fn open(root: &Path) -> Result<Self, DatasetError> {
        let path = root.join("manifest.json");
        let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::Io {
            action: "read",
            path: path.clone(),
            cause: e,
        })?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| DatasetError::Invalid {
                path: path.clone(),
                reason: e.to_string(),
            })?;
        if manifest.version != DATASET_VERSION {
            return Err(DatasetError::Invalid {
                path,
                reason: format!(
                    "version {} (this build reads {DATASET_VERSION})",
                    manifest.version
                ),
            });
        }
        Ok(Self {
            root: root.to_path_buf(),
            manifest,
        })
    }

    /// Entries of one split.
    pub fn entries(&self, split: Split) -> Vec<&ShapeEntry> {
        self.manifest
            .shapes
            .iter()
            .filter(|e| e.split == split)
            .collect()
    }

    /// Loads the SDF of an entry.
    pub fn load(&self, entry: &ShapeEntry) -> Result<SdfGrid, DatasetError> {
        read_sdf(&self.root.join(&entry.file), self.manifest.resolution)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn broadened_mugs_without_a_handle_are_symmetric() {
        // A broadened mug is the classic one or a handle-less cup; only the cup is scored about its axis.
        let (mut cups, mut mugs) = (0, 0);
        for index in HELD_OUT_OFFSET..HELD_OUT_OFFSET + 12 {
            let classic = procedural_shape(ShapeFamily::Mug, 0, index);
            let broadened = broadened_shape(ShapeFamily::Mug, 0, index);
            let is_cup = broadened_symmetric_about_y(ShapeFamily::Mug, 0, index);
            assert_eq!(
                is_cup,
                broadened.vertices != classic.vertices,
                "shape {index}"
            );
            if is_cup { cups += 1 } else { mugs += 1 }
        }
        assert!(cups > 0 && mugs > 0, "{cups} cups, {mugs} mugs");
        assert!(!(0..12).any(|i| broadened_symmetric_about_y(ShapeFamily::Can, 0, i)));
    }

    fn manifest(broadened: bool) -> Manifest {
        Manifest {
            version: DATASET_VERSION,
            category: "can".into(),
            family: Some(ShapeFamily::Can),
            resolution: 64,
            seed: 0,
            broadened,
            shapes: Vec::new(),
            rejected: Vec::new(),
        }
    }

    #[test]
    fn a_broadened_dataset_names_the_meshes_it_was_made_from() {
        let broad = manifest(true);
        let classic = manifest(false);
        let mut variants = 0;
        for index in HELD_OUT_OFFSET..HELD_OUT_OFFSET + 20 {
            let mesh = broad.procedural_mesh(index).unwrap();
            assert_eq!(mesh, broadened_shape(ShapeFamily::Can, 0, index));
            assert_eq!(
                classic.procedural_mesh(index).unwrap(),
                procedural_shape(ShapeFamily::Can, 0, index)
            );
            variants += usize::from(mesh != procedural_shape(ShapeFamily::Can, 0, index));
        }
        // About VARIANT_SHARE of the shapes are variants.
        assert!((2..=14).contains(&variants), "{variants} variants of 20");
        // The flag survives the file, and older files without it read as classic.
        let json = serde_json::to_string(&broad).unwrap();
        assert!(serde_json::from_str::<Manifest>(&json).unwrap().broadened);
        let old = json.replace("\"broadened\":true,", "");
        assert!(!serde_json::from_str::<Manifest>(&old).unwrap().broadened);
        let user = Manifest {
            family: None,
            ..manifest(false)
        };
        assert!(user.procedural_mesh(0).is_none());
    }
}
