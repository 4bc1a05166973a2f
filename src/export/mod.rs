//! Outputs of a map run (`outputs/<run>/`): `scene.json` (this module's schema, what `eval` reads) and the
//! scene files for viewers and simulators.

pub mod appearance;
pub mod foxglove;
pub mod glb;
pub mod physics;
mod protobuf;
pub mod run_dir;
pub mod scene_file;
pub mod sidecars;

pub use crate::records::scene::{SCENE_SCHEMA, SCENE_VERSION, SceneFile, SceneObject};
pub use run_dir::{RUN_MARKER, RunDir, RunDirError};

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
    #[error("cannot write {}: {cause}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        cause: std::io::Error,
    },
}

/// Folder of the convex collision pieces.
pub const COLLISION_DIR: &str = "collision";
/// Folder of the per-object URDFs.
pub const URDF_DIR: &str = "urdf";
/// Folder of the overlay pictures.
pub const OVERLAYS_DIR: &str = "overlays";
/// Overlay pictures per object (its first, middle and last fitted view).
pub const OVERLAY_VIEWS: usize = 3;
/// Thickness of the exported support box, metres.
pub const SUPPORT_THICKNESS_M: f64 = 0.05;
/// Margin of the support box around the objects, metres.
pub const SUPPORT_MARGIN_M: f64 = 0.3;

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
    move |cause| ExportError::Io {
        path: path.to_path_buf(),
        cause,
    }
}

fn mkdir(path: &Path) -> Result<(), ExportError> {
    std::fs::create_dir_all(path).map_err(io_error(path))
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    std::fs::write(path, bytes).map_err(io_error(path))
}

/// The support box below the objects: centred under their centroid, its top face on the plane.
fn support_box(
    plane: &crate::segment::Plane,
    positions: &[nalgebra::Point3<f64>],
) -> (nalgebra::Isometry3<f64>, [f64; 3]) {
    use nalgebra::{Point3, Vector3};
    let n = plane.normal;
    let c = positions.iter().fold(Vector3::zeros(), |a, p| a + p.coords)
        / positions.len().max(1) as f64;
    let on_plane = c - n * (n.dot(&c) - plane.offset);
    let rotation =
        nalgebra::UnitQuaternion::rotation_between(&Vector3::z(), &n).unwrap_or_else(|| {
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
    let local: Vec<Point3<f64>> = positions
        .iter()
        .map(|p| Point3::from(rotation.inverse() * (p.coords - on_plane)))
        .collect();
    let half = local.iter().fold([0.0f64; 2], |a, p| {
        [a[0].max(p.x.abs()), a[1].max(p.y.abs())]
    });
    let size = [
        2.0 * (half[0] + SUPPORT_MARGIN_M),
        2.0 * (half[1] + SUPPORT_MARGIN_M),
        SUPPORT_THICKNESS_M,
    ];
    let centre = on_plane - n * (SUPPORT_THICKNESS_M / 2.0);
    (
        nalgebra::Isometry3::from_parts(nalgebra::Translation3::from(centre), rotation),
        size,
    )
}

/// What the export wrote besides `scene.json`.
#[derive(Debug, Clone, Default)]
pub struct ExportReport {
    /// Files written, relative to the run folder.
    pub files: Vec<String>,
    /// Things a user should know (fallbacks, skipped objects).
    pub warnings: Vec<String>,
}

/// Writes a map's outputs into `dir` (a [`RunDir`] staging folder): per object the visual mesh
/// (`objects/<name>.obj`, object frame, metres), its convex pieces (`collision/<name>_hull<k>.obj`), a URDF
/// (`urdf/<name>.urdf`) and overlay pictures (`overlays/`, when `sequence` is given: it also colors the
/// meshes); `scene.glb`, `scene.urdf` (support), `scene.xml` (MJCF), and last `scene.json`, which is
/// returned. Objects whose mesh is degenerate are left out of the files and listed as skipped in the
/// returned scene; `result` itself is not changed.
pub fn write_map(
    dir: &Path,
    result: &MapResult,
    sequence: Option<&crate::io::Sequence>,
    source: &str,
) -> Result<(SceneFile, ExportReport), ExportError> {
    write_map_with(dir, result, sequence, source, &ExportOptions::default())
}

/// What [`write_map_with`] writes besides `scene.json`, `scene.glb` and the sidecars.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExportOptions {
    /// Write `scene.mcap` for Foxglove ([`foxglove`]).
    pub foxglove: bool,
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self { foxglove: true }
    }
}

/// [`write_map`] with options.
pub fn write_map_with(
    dir: &Path,
    result: &MapResult,
    sequence: Option<&crate::io::Sequence>,
    source: &str,
    options: &ExportOptions,
) -> Result<(SceneFile, ExportReport), ExportError> {
    let started = std::time::Instant::now();
    let mut report = ExportReport::default();
    for d in [OBJECTS_DIR, COLLISION_DIR, URDF_DIR] {
        mkdir(&dir.join(d))?;
    }
    let frames = reload_frames(result, sequence, &mut report);
    let mut glb_objects = Vec::new();
    let mut sim_objects = Vec::new();
    let mut kept: Vec<&crate::map::MappedObject> = Vec::new();
    // Name and overlay pictures of each kept object, for scene.mcap.
    let mut shown: Vec<(String, Vec<(usize, crate::io::ColorImage)>)> = Vec::new();
    let mut skipped = Vec::new();
    // The work per object that writes nothing (convex decomposition, mass, colors, overlay pictures) runs
    // in parallel across objects; the files are then written in the objects' order.
    let prepared: Vec<Prepared> = {
        use rayon::prelude::*;
        result
            .objects
            .par_iter()
            .map(|o| prepare_object(o, &frames, result.fit_threshold))
            .collect()
    };
    for (o, prepared) in result.objects.iter().zip(prepared) {
        let name = object_name(&o.category, o.track_id);
        let (shape, mass, colors, overlays) = match prepared {
            Prepared::Skipped { reason, warning } => {
                skipped.push(crate::records::scene::SkippedTrack {
                    track_id: o.track_id,
                    category: Some(o.category.clone()),
                    reason: reason.into(),
                    class_probabilities: o.class_probabilities.clone(),
                    centroid_m: Some(
                        o.fit
                            .state
                            .world_from_object
                            .isometry
                            .translation
                            .vector
                            .into(),
                    ),
                });
                report.warnings.push(format!("{name}: {warning}"));
                continue;
            }
            Prepared::Object {
                shape,
                mass,
                colors,
                overlays,
            } => (shape, mass, colors, overlays),
        };
        if let Some(note) = &shape.note {
            report.warnings.push(format!("{name}: {note}"));
        }
        // The fit put resting objects on the support: the simulator gets the fitted pose.
        let sim_pose = o.fit.state.world_from_object.isometry;
        let visual_obj = format!("{OBJECTS_DIR}/{name}.obj");
        crate::mesh::io::write_obj(&dir.join(&visual_obj), &o.fit.mesh)?;
        let mut hull_objs = Vec::new();
        for (k, piece) in shape.pieces.iter().enumerate() {
            let rel = format!("{COLLISION_DIR}/{name}_hull{k}.obj");
            crate::mesh::io::write_obj(&dir.join(&rel), piece)?;
            hull_objs.push(rel);
        }
        if !overlays.is_empty() {
            mkdir(&dir.join(OVERLAYS_DIR))?;
        }
        for (frame, image) in &overlays {
            write_picture(
                dir,
                format!("{OVERLAYS_DIR}/{name}_frame{frame:06}.png"),
                image,
                &mut report,
            )?;
        }
        glb_objects.push(glb_object(&name, sim_pose, o, colors, &shape, &mass));
        shown.push((name.clone(), overlays));
        let com = mass.center_of_mass.coords;
        let sim = sidecars::SimObject {
            name: name.clone(),
            world_from_object: sim_pose,
            visual_obj: visual_obj.clone(),
            hull_objs,
            mass_kg: mass.mass_kg,
            center_of_mass: [com.x, com.y, com.z],
            inertia: mass.inertia,
        };
        let urdf = format!("{URDF_DIR}/{name}.urdf");
        write_file(&dir.join(&urdf), sidecars::object_urdf(&sim).as_bytes())?;
        report.files.push(urdf);
        sim_objects.push(sim);
        kept.push(o);
    }
    write_scene_overlay(dir, &frames, &kept, result.fit_threshold, &mut report)?;
    write_scene_files(dir, result, &kept, glb_objects, &sim_objects, &mut report)?;
    if options.foxglove {
        let objects: Vec<foxglove::SceneObject<'_>> = kept
            .iter()
            .zip(&shown)
            .map(|(o, (name, overlays))| foxglove::SceneObject {
                name,
                category: &o.category,
                track_id: o.track_id,
                score: o.fit.score,
                scale_m: o.fit.state.world_from_object.scale,
                world_from_object: o.fit.state.world_from_object.isometry,
                mesh: &o.fit.mesh,
                overlays,
            })
            .collect();
        foxglove::write_scene_mcap(&dir.join(foxglove::SCENE_MCAP), &objects, &frames)?;
        report.files.push(foxglove::SCENE_MCAP.into());
    }
    let mut scene = scene_file::scene_file(result, source);
    scene
        .objects
        .retain(|s| kept.iter().any(|o| o.track_id == s.track_id));
    scene.skipped.extend(skipped);
    scene.timings.export_s = started.elapsed().as_secs_f64();
    scene.warnings.extend(report.warnings.iter().cloned());
    let path = dir.join(SCENE_FILE);
    write_file(&path, (scene.to_json() + "\n").as_bytes())?;
    report.files.push(SCENE_FILE.into());
    Ok((scene, report))
}

/// The frames of the views the objects used, loaded once (an unposed single frame gets the identity pose);
/// a frame that cannot be read again is a warning.
fn reload_frames(
    result: &MapResult,
    sequence: Option<&crate::io::Sequence>,
    report: &mut ExportReport,
) -> std::collections::BTreeMap<usize, crate::io::Frame> {
    let mut frames: std::collections::BTreeMap<usize, crate::io::Frame> = Default::default();
    if let Some(seq) = sequence {
        let mut needed: Vec<usize> = result
            .objects
            .iter()
            .flat_map(|o| o.observed.iter().map(|v| v.0))
            .collect();
        needed.sort_unstable();
        needed.dedup();
        for i in needed {
            match seq.frame(i) {
                Ok(mut f) => {
                    if f.world_from_camera.is_none() {
                        f.world_from_camera = Some(nalgebra::Isometry3::identity());
                    }
                    frames.insert(i, f);
                }
                Err(e) => report.warnings.push(format!("frame {i} not reloaded: {e}")),
            }
        }
    }
    frames
}

/// Mass properties of an object's visual mesh at `density`; an open visual mesh gets those of the union of
/// its convex pieces instead. `None` when neither has a volume.
fn object_mass(
    mesh: &crate::mesh::TriangleMesh,
    pieces: &[crate::mesh::TriangleMesh],
    density: f64,
) -> Option<physics::MassProperties> {
    physics::mass_properties(mesh, density).or_else(|| {
        // An open visual mesh: the pieces' union stands in for the solid.
        let parts: Vec<physics::MassProperties> = pieces
            .iter()
            .filter_map(|p| physics::mass_properties(p, density))
            .collect();
        let m: f64 = parts.iter().map(|p| p.mass_kg).sum();
        (m > 0.0).then(|| {
            let com = parts.iter().fold(nalgebra::Vector3::zeros(), |a, p| {
                a + p.center_of_mass.coords * p.mass_kg
            }) / m;
            let inertia = parts.iter().fold(nalgebra::Matrix3::zeros(), |a, p| {
                let d = p.center_of_mass.coords - com;
                a + p.inertia
                    + p.mass_kg * (nalgebra::Matrix3::identity() * d.dot(&d) - d * d.transpose())
            });
            physics::MassProperties {
                volume_m3: parts.iter().map(|p| p.volume_m3).sum(),
                mass_kg: m,
                center_of_mass: nalgebra::Point3::from(com),
                inertia,
            }
        })
    })
}

/// What an object's files are made of, computed without writing.
enum Prepared {
    /// The object cannot be exported: `reason` for `scene.json`, `warning` for the user.
    Skipped {
        reason: &'static str,
        warning: &'static str,
    },
    /// Collision pieces, mass properties, vertex colors (with views) and overlay pictures by frame.
    Object {
        shape: physics::CollisionShape,
        mass: physics::MassProperties,
        colors: Option<Vec<[f32; 3]>>,
        overlays: Vec<(usize, crate::io::ColorImage)>,
    },
}

/// The convex decomposition, mass properties, vertex colors and up to [`OVERLAY_VIEWS`] overlay pictures
/// (the fit over its first, middle and last view) of one object.
fn prepare_object(
    o: &crate::map::MappedObject,
    frames: &std::collections::BTreeMap<usize, crate::io::Frame>,
    threshold: f64,
) -> Prepared {
    use appearance::ObservedImage;
    let Some(shape) = physics::collision_shape(&o.fit.mesh) else {
        return Prepared::Skipped {
            reason: "degenerate mesh: no convex hull",
            warning: "degenerate mesh, skipped",
        };
    };
    let Some(mass) = object_mass(&o.fit.mesh, &shape.pieces, o.density_kg_m3) else {
        return Prepared::Skipped {
            reason: "degenerate mesh: no volume",
            warning: "mesh without volume, skipped",
        };
    };
    let views: Vec<(usize, ObservedImage)> = o
        .observed
        .iter()
        .filter_map(|(i, mask)| {
            let f = frames.get(i)?;
            Some((
                *i,
                ObservedImage {
                    camera: f.camera,
                    world_from_camera: f.world_from_camera?,
                    depth: &f.depth,
                    color: f.color.as_ref(),
                    mask,
                },
            ))
        })
        .collect();
    let images: Vec<ObservedImage> = views.iter().map(|(_, v)| v.clone()).collect();
    let colors = appearance::vertex_colors(
        &o.fit.mesh,
        &o.fit.state.world_from_object.isometry,
        &images,
    );
    let n = views.len();
    let mut picks = if n == 0 {
        Vec::new()
    } else {
        vec![0, n / 2, n - 1]
    };
    picks.dedup();
    let overlays = picks
        .into_iter()
        .take(OVERLAY_VIEWS)
        .filter_map(|k| {
            let (frame, view) = &views[k];
            appearance::overlay(view, &o.fit.sdf, &o.fit.state.world_from_object, threshold)
                .ok()
                .map(|image| (*frame, image))
        })
        .collect();
    Prepared::Object {
        shape,
        mass,
        colors,
        overlays,
    }
}

/// The `scene.glb` node of an object: visual mesh with vertex colors, convex pieces, mass properties
/// (principal axes) and the fit's record as extras.
fn glb_object(
    name: &str,
    sim_pose: nalgebra::Isometry3<f64>,
    o: &crate::map::MappedObject,
    colors: Option<Vec<[f32; 3]>>,
    shape: &physics::CollisionShape,
    mass: &physics::MassProperties,
) -> glb::GlbObject {
    let eig = mass.inertia.symmetric_eigen();
    let mut axes = eig.eigenvectors;
    if axes.determinant() < 0.0 {
        axes.column_mut(2).neg_mut();
    }
    let com = mass.center_of_mass.coords;
    glb::GlbObject {
        name: name.to_string(),
        world_from_object: sim_pose,
        visual: o.fit.mesh.clone(),
        colors,
        hulls: shape.pieces.clone(),
        mass: Some(glb::GlbMass {
            mass_kg: mass.mass_kg,
            center_of_mass: [com.x, com.y, com.z],
            inertia_diagonal: [eig.eigenvalues[0], eig.eigenvalues[1], eig.eigenvalues[2]],
            inertia_orientation: nalgebra::UnitQuaternion::from_matrix(&axes),
        }),
        extras: serde_json::json!({
            "category": o.category,
            "track_id": o.track_id,
            "latent": o.fit.state.latent,
            "log_aspect": o.fit.state.log_aspect,
            "scale_m": o.fit.state.world_from_object.scale,
            "score": o.fit.score,
            "views_used": o.fit.residuals.iter().filter(|r| !r.dropped).map(|r| r.frame).collect::<Vec<_>>(),
            "residuals": o.fit.residuals,
            "collision": shape.method,
            "mass_kg": mass.mass_kg,
            "support_gap_m": o.support_gap_m,
        }),
    }
}

/// One picture of the whole map over the frame that sees the most objects.
fn write_scene_overlay(
    dir: &Path,
    frames: &std::collections::BTreeMap<usize, crate::io::Frame>,
    kept: &[&crate::map::MappedObject],
    threshold: f64,
    report: &mut ExportReport,
) -> Result<(), ExportError> {
    if let Some((_, frame)) = frames.iter().max_by_key(|(i, _)| {
        kept.iter()
            .filter(|o| o.observed.iter().any(|v| v.0 == **i))
            .count()
    }) && let Some(world_from_camera) = frame.world_from_camera
    {
        let members: Vec<(&crate::shape::SdfGrid, crate::geometry::Similarity, &[u32])> = kept
            .iter()
            .filter_map(|o| {
                let mask = o.observed.iter().find(|v| v.0 == frame.index)?;
                Some((&o.fit.sdf, o.fit.state.world_from_object, mask.1.as_slice()))
            })
            .collect();
        let view = appearance::ObservedImage {
            camera: frame.camera,
            world_from_camera,
            depth: &frame.depth,
            color: frame.color.as_ref(),
            mask: &[],
        };
        if let Ok(image) = appearance::scene_overlay(&view, &members, threshold) {
            mkdir(&dir.join(OVERLAYS_DIR))?;
            write_picture(
                dir,
                format!("{OVERLAYS_DIR}/scene_frame{:06}.png", frame.index),
                &image,
                report,
            )?;
        }
    }
    Ok(())
}

/// The whole-scene files: `scene.glb` (objects and the support as a static box), `scene.xml` (MJCF) and
/// `scene.urdf` (the support), for the exported objects `kept`.
fn write_scene_files(
    dir: &Path,
    result: &MapResult,
    kept: &[&crate::map::MappedObject],
    glb_objects: Vec<glb::GlbObject>,
    sim_objects: &[sidecars::SimObject],
    report: &mut ExportReport,
) -> Result<(), ExportError> {
    let up = result
        .support
        .map(|p| p.normal)
        .unwrap_or_else(nalgebra::Vector3::z);
    let positions: Vec<nalgebra::Point3<f64>> = kept
        .iter()
        .map(|o| nalgebra::Point3::from(o.fit.state.world_from_object.isometry.translation.vector))
        .collect();
    let support = result.support.map(|p| support_box(&p, &positions));
    let glb_support = support.map(|(pose, size)| glb::GlbSupport {
        world_from_box: pose,
        size,
    });
    let sim_support = support.map(|(pose, size)| sidecars::SimSupport {
        world_from_box: pose,
        size,
    });
    write_file(
        &dir.join("scene.glb"),
        &glb::scene_glb(&glb_objects, glb_support.as_ref(), &up),
    )?;
    write_file(
        &dir.join("scene.xml"),
        sidecars::scene_mjcf(sim_objects, sim_support.as_ref(), &up).as_bytes(),
    )?;
    report
        .files
        .extend(["scene.glb".into(), "scene.xml".into()]);
    if let Some(s) = &sim_support {
        write_file(
            &dir.join("scene.urdf"),
            sidecars::support_urdf(s).as_bytes(),
        )?;
        report.files.push("scene.urdf".into());
    } else {
        report
            .warnings
            .push("no support plane: scene.urdf and the static collider are not written".into());
    }
    Ok(())
}

/// Writes an overlay picture to `dir/rel` and lists it in the report.
fn write_picture(
    dir: &Path,
    rel: String,
    image: &crate::io::ColorImage,
    report: &mut ExportReport,
) -> Result<(), ExportError> {
    image
        .write_png(&dir.join(&rel))
        .map_err(|e| ExportError::Io {
            path: dir.join(&rel),
            cause: std::io::Error::other(e.to_string()),
        })?;
    report.files.push(rel);
    Ok(())
}
