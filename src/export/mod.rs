//! Outputs of a map run (`outputs/<run>/`): `scene.json` (this module's schema, what `eval` reads) and the
//! scene files for viewers and simulators.

pub mod scene_json;

pub use scene_json::{SCENE_SCHEMA, SCENE_VERSION, SceneFile, SceneObject};

use std::path::{Path, PathBuf};

use crate::map::MapResult;

/// Folder of the per-object meshes inside a run folder.
pub const OBJECTS_DIR: &str = "objects";
/// Name of the scene file inside a run folder.
pub const SCENE_FILE: &str = "scene.json";

/// Node and file name of an object: `<category>_<track>`.
pub fn object_name(category: &str, track_id: usize) -> String {
    format!("{category}_{track_id}")
}

/// Errors of the export.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A mesh cannot be written.
    #[error(transparent)]
    Mesh(#[from] crate::mesh::io::MeshIoError),
    /// A file cannot be written.
    #[error("cannot write {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
}

/// Writes a map's outputs into `dir` (a [`RunDir`] staging folder): `scene.json` and
/// `objects/<category>_<track>.obj` (object frame, metres); sets the result's export time. Returns the
/// scene file written.
pub fn write_map(
    dir: &Path,
    result: &mut MapResult,
    source: &str,
) -> Result<SceneFile, ExportError> {
    let started = std::time::Instant::now();
    let objects = dir.join(OBJECTS_DIR);
    std::fs::create_dir_all(&objects).map_err(|source| ExportError::Io {
        path: objects.clone(),
        source,
    })?;
    for o in &result.objects {
        let path = objects.join(format!("{}.obj", object_name(&o.category, o.track_id)));
        crate::mesh::io::write_obj(&path, &o.fit.mesh)?;
    }
    result.timings.export_s = started.elapsed().as_secs_f64();
    let scene = result.to_scene_file(source);
    let path = dir.join(SCENE_FILE);
    std::fs::write(&path, scene.to_json() + "\n").map_err(|source| ExportError::Io {
        path: path.clone(),
        source,
    })?;
    Ok(scene)
}

/// Errors writing a run folder.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// The destination exists and may not be replaced.
    #[error("{} already exists (pass --force to replace it)", path.display())]
    Exists {
        /// The destination.
        path: PathBuf,
    },
    /// A file-system operation failed.
    #[error("cannot {action} {}: {source}", path.display())]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The path.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
}

/// A run folder written under a temporary name next to its destination and renamed into place only when
/// complete, so a failed run never leaves a partial output behind (dropping it uncommitted removes it).
#[derive(Debug)]
pub struct RunDir {
    staging: PathBuf,
    destination: PathBuf,
    replace: bool,
    committed: bool,
}

impl RunDir {
    /// Starts a run folder for `destination`; with `replace`, an existing destination is replaced at
    /// [`RunDir::commit`], else it is an error now.
    pub fn create(destination: &Path, replace: bool) -> Result<Self, RunDirError> {
        if destination.exists() && !replace {
            return Err(RunDirError::Exists {
                path: destination.to_path_buf(),
            });
        }
        let name = destination
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "run".into());
        let parent = destination
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(|source| RunDirError::Io {
            action: "create",
            path: parent.to_path_buf(),
            source,
        })?;
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if staging.exists() {
            let _ = std::fs::remove_dir_all(&staging);
        }
        std::fs::create_dir_all(&staging).map_err(|source| RunDirError::Io {
            action: "create",
            path: staging.clone(),
            source,
        })?;
        Ok(Self {
            staging,
            destination: destination.to_path_buf(),
            replace,
            committed: false,
        })
    }

    /// Where to write the files now (the staging folder).
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The final location.
    pub fn destination(&self) -> &Path {
        &self.destination
    }

    /// Moves the finished folder to its destination (replacing an old one if allowed).
    pub fn commit(mut self) -> Result<PathBuf, RunDirError> {
        let io = |action, path: &Path| {
            let path = path.to_path_buf();
            move |source| RunDirError::Io {
                action,
                path,
                source,
            }
        };
        let mut old = None;
        if self.destination.exists() {
            if !self.replace {
                return Err(RunDirError::Exists {
                    path: self.destination.clone(),
                });
            }
            let aside = self.staging.with_extension("old");
            std::fs::rename(&self.destination, &aside).map_err(io("move aside", &self.destination))?;
            old = Some(aside);
        }
        std::fs::rename(&self.staging, &self.destination).map_err(io("rename", &self.staging))?;
        self.committed = true;
        if let Some(old) = old {
            let _ = std::fs::remove_dir_all(old);
        }
        Ok(self.destination.clone())
    }
}

impl Drop for RunDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}
