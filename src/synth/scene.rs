//! Tabletop scenes and posed RGB-D sequences with ground truth (`sdfest synth scene`).
//!
//! World frame: z up, the table top is the plane z = 0 centred at the origin. Objects are procedural
//! held-out shapes resting on the table without overlap (or, optionally, in unconstrained orientations with
//! their lowest point on the table). The camera circles the table looking at its centre. Frames are rendered
//! by exact ray casting of the meshes, then passed through the [`SensorModel`].

use std::f64::consts::{FRAC_PI_2, TAU};
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::ShapeFamily;
use super::dataset::{HELD_OUT_OFFSET, procedural_shape, shape_seed};
use super::distractors::{DistractorKind, distractor_mesh};
use super::mesh_sdf::NORMALIZED_EXTENT;
use super::primitives::rounded_box;
use super::raycast::RayScene;
use super::sensor::{SensorModel, measure_depth, noisy_labels, shade};
use crate::geometry::{PinholeCamera, Similarity};
use crate::io::mcap::{McapWriter, McapWriterOptions};
use crate::io::{Frame, Instance, InstanceMasks, LabelImage, McapTopics, SequenceError};
use crate::mesh::TriangleMesh;
use crate::records::groundtruth::{
    GROUNDTRUTH_VERSION, GroundTruth, GroundTruthDistractor, GroundTruthObject, PoseRecord,
};

/// Placement attempts per object before the scene is declared impossible.
const PLACEMENT_TRIES: usize = 2000;
/// Clearance between object footprints, metres.
const PLACEMENT_MARGIN_M: f64 = 0.015;
/// An instance needs at least this many mask pixels in a frame to be listed in its detections.
pub const MIN_INSTANCE_PIXELS: usize = 50;
/// Table of clutter scenes (objects and distractors), metres.
pub const CLUTTER_TABLE_M: (f64, f64) = (1.4, 1.0);
/// Camera orbit radius over a clutter table, metres: the default 0.75 m would put the camera over the
/// edge of a 1.4 m table, with the near objects out of view.
pub const CLUTTER_ORBIT_RADIUS_M: f64 = 1.1;
/// Camera height over a clutter table, metres.
pub const CLUTTER_ORBIT_HEIGHT_M: f64 = 0.6;
/// Table slab thickness, metres.
const TABLE_THICKNESS_M: f64 = 0.04;
/// Floor below the table top, metres.
const FLOOR_DEPTH_M: f64 = 0.75;

/// Errors generating a scene.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The objects do not fit on the table.
    #[error(
        "cannot place object {index} ({category}, footprint radius {radius:.3} m) on a {w:.2} × {d:.2} m table \
         without overlap after {PLACEMENT_TRIES} tries: use fewer objects (--objects) or a larger table (--table)"
    )]
    CannotPlace {
        /// Object index.
        index: usize,
        /// Its category.
        category: String,
        /// Its footprint radius.
        radius: f64,
        /// Table width.
        w: f64,
        /// Table depth.
        d: f64,
    },
    /// A parameter is out of range.
    #[error("invalid parameter {name}: {reason}")]
    Parameter {
        /// The parameter.
        name: &'static str,
        /// Why.
        reason: String,
    },
    /// Writing failed.
    #[error(transparent)]
    Write(#[from] SequenceError),
    /// Ray-scene construction failed.
    #[error(transparent)]
    Ray(#[from] super::raycast::RaySceneError),
}

/// What to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneSpec {
    /// Category pool; objects cycle through a shuffled copy so categories mix.
    pub categories: Vec<ShapeFamily>,
    /// Number of objects.
    pub objects: usize,
    /// Table size (x, y), metres.
    pub table_size_m: (f64, f64),
    /// Whether objects rest upright on the table (else unconstrained orientations).
    pub upright: bool,
    /// Base seed of the procedural shapes (held-out indices are used).
    pub shape_seed: u64,
    /// Scene seed: layout, shape choice, trajectory and noise.
    pub seed: u64,
    /// Frames along the trajectory.
    pub frames: usize,
    /// Distance of the camera from the table's vertical axis, metres.
    pub orbit_radius_m: f64,
    /// Camera height above the table, metres.
    pub orbit_height_m: f64,
    /// Arc covered by the trajectory, degrees.
    pub orbit_arc_deg: f64,
    /// Intrinsics.
    pub camera: PinholeCamera,
    /// Depth sensor model.
    pub sensor: SensorModel,
    /// Whether masks get method §3.4-like boundary noise.
    pub mask_noise: bool,
    /// Where the objects' shapes come from.
    #[serde(default)]
    pub shapes: ShapeSource,
    /// Distractors placed among the objects ([`super::distractors`]): rendered, absent from the masks.
    #[serde(default)]
    pub distractors: usize,
}

/// Where a scene's shapes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeSource {
    /// Held-out shapes of the training families (random indices).
    #[default]
    Procedural,
    /// The evaluation shapes of [`super::eval_shapes`], never trained on. Object `k` of scene `seed` is
    /// shape `(seed·objects + k) / n` of category `(seed·objects + k) mod n` of the spec's `n` categories
    /// (in [`ShapeFamily::ALL`] order), so that consecutive seeds cover each category's shapes once.
    Evaluation,
    /// Held-out shapes of the broadened families ([`super::dataset::broadened_shape`]: 35 % variants such
    /// as thermoses, short and slim cans, handle-less cups), random indices as [`ShapeSource::Procedural`].
    Broadened,
}

impl Default for SceneSpec {
    fn default() -> Self {
        Self {
            categories: ShapeFamily::ALL.to_vec(),
            objects: 4,
            table_size_m: (1.0, 0.8),
            upright: true,
            shape_seed: 0,
            seed: 0,
            frames: 30,
            orbit_radius_m: 0.75,
            orbit_height_m: 0.5,
            orbit_arc_deg: 150.0,
            camera: PinholeCamera::new(640, 480, 525.0, 525.0, 319.5, 239.5),
            sensor: SensorModel::default(),
            mask_noise: false,
            shapes: ShapeSource::Procedural,
            distractors: 0,
        }
    }
}

/// One placed object.
#[derive(Debug, Clone)]
pub struct SceneObject {
    /// Instance label (1-based).
    pub id: u16,
    /// Shape family.
    pub family: ShapeFamily,
    /// Procedural shape index.
    pub shape_index: u64,
    /// Mesh in the object frame (canonical, metres).
    pub mesh: TriangleMesh,
    /// Pose in the world.
    pub world_from_object: Isometry3<f64>,
    /// SDF scale (half side of the normalized cube), metres.
    pub scale: f64,
    /// Albedo (linear RGB).
    pub albedo: [f32; 3],
}

/// One placed distractor.
#[derive(Debug, Clone)]
pub struct SceneDistractor {
    /// Renderer label, after the objects' (never in the recorded masks).
    pub id: u16,
    /// What it is.
    pub kind: DistractorKind,
    /// Mesh in its own frame (y up, resting on y = 0), metres.
    pub mesh: TriangleMesh,
    /// Pose in the world.
    pub world_from_object: Isometry3<f64>,
}

/// A generated scene: objects, static background and the camera trajectory.
pub struct Scene {
    /// The specification it was generated from.
    pub spec: SceneSpec,
    /// Objects.
    pub objects: Vec<SceneObject>,
    /// Distractors (clutter scenes).
    pub distractors: Vec<SceneDistractor>,
    /// Camera poses (world_from_camera, OpenCV optical).
    pub trajectory: Vec<Isometry3<f64>>,
    ray_scene: RayScene,
}

fn albedo_for(family: ShapeFamily, rng: &mut impl Rng) -> [f32; 3] {
    let base: [f32; 3] = match family {
        ShapeFamily::Mug => [0.8, 0.75, 0.7],
        ShapeFamily::Bowl => [0.7, 0.8, 0.85],
        ShapeFamily::Bottle => [0.3, 0.6, 0.35],
        ShapeFamily::Can => [0.8, 0.2, 0.2],
        ShapeFamily::Laptop => [0.5, 0.5, 0.55],
        ShapeFamily::Camera => [0.15, 0.15, 0.15],
    };
    base.map(|c| (c * rng.random_range(0.7f32..1.2)).clamp(0.02, 0.98))
}

/// `world_from_camera` (OpenCV optical) of a camera at `eye` looking at `target` with world z up.
pub fn look_at(eye: &Point3<f64>, target: &Point3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let up = Vector3::z();
    let x = z.cross(&up).try_normalize(1e-9).unwrap_or_else(Vector3::x);
    let y = z.cross(&x);
    let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// An object drawn for a scene, before it is placed on the table.
struct Candidate {
    family: ShapeFamily,
    shape_index: u64,
    mesh: TriangleMesh,
    rotation: UnitQuaternion<f64>,
    min_z: f64,
    radius: f64,
    scale: f64,
    albedo: [f32; 3],
}

/// The scene's objects in draw order: category from the shuffled `pool`, a held-out shape, an orientation
/// (upright with a random heading, or uniform), its footprint on the table, SDF scale and color.
fn draw_candidates(
    spec: &SceneSpec,
    pool: &[ShapeFamily],
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<Vec<Candidate>, SceneError> {
    let mut candidates = Vec::with_capacity(spec.objects);
    for k in 0..spec.objects {
        let (family, shape_index, mesh) = match spec.shapes {
            ShapeSource::Procedural | ShapeSource::Broadened => {
                let family = pool[k % pool.len()];
                let shape_index = HELD_OUT_OFFSET + rng.random_range(0..10_000u64);
                let mesh = if spec.shapes == ShapeSource::Broadened {
                    super::dataset::broadened_shape(family, spec.shape_seed, shape_index)
                } else {
                    procedural_shape(family, spec.shape_seed, shape_index)
                };
                (family, shape_index, mesh)
            }
            ShapeSource::Evaluation => {
                // In a fixed order, so that a seed gives the same objects however the pool was listed.
                let families: Vec<ShapeFamily> = ShapeFamily::ALL
                    .into_iter()
                    .filter(|f| spec.categories.contains(f))
                    .collect();
                let global = spec.seed as usize * spec.objects + k;
                let family = families[global % families.len()];
                let index = global / families.len();
                let mesh =
                    super::eval_shapes::eval_shape(family, index).ok_or(SceneError::Parameter {
                        name: "shape",
                        reason: format!("evaluation shape {index} of {family} did not mesh"),
                    })?;
                (family, index as u64, mesh)
            }
        };
        let (lo, hi) = mesh.bounds().ok_or(SceneError::Parameter {
            name: "shape",
            reason: "empty mesh".into(),
        })?;
        let rotation = if spec.upright {
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(0.0..TAU))
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2)
        } else {
            crate::geometry::so3_grid::random_uniform_quaternion(rng)
        };
        // Footprint: the rotated mesh's extent in the table plane.
        let rotated: Vec<Point3<f64>> = mesh.vertices.iter().map(|v| rotation * v).collect();
        let min_z = rotated.iter().map(|v| v.z).fold(f64::INFINITY, f64::min);
        let radius =
            rotated.iter().map(|v| v.x.hypot(v.y)).fold(0.0, f64::max) + PLACEMENT_MARGIN_M;
        let scale = (hi - lo).max() / (2.0 * NORMALIZED_EXTENT);
        let albedo = albedo_for(family, rng);
        candidates.push(Candidate {
            family,
            shape_index,
            mesh,
            rotation,
            min_z,
            radius,
            scale,
            albedo,
        });
    }
    Ok(candidates)
}

impl Scene {
    /// Lays out a scene from a spec (deterministic for the spec's seeds).
    pub fn generate(spec: &SceneSpec) -> Result<Self, SceneError> {
        validate(spec)?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(spec.seed, 0xC0FFEE));
        let mut pool = spec.categories.clone();
        // Fisher-Yates so that the first objects are of different categories.
        for i in (1..pool.len()).rev() {
            pool.swap(i, rng.random_range(0..=i));
        }
        let (tw, td) = spec.table_size_m;
        let candidates = draw_candidates(spec, &pool, &mut rng)?;
        // Largest footprints first: they are the hard ones to fit.
        let mut order: Vec<usize> = (0..candidates.len()).collect();
        order.sort_by(|&a, &b| candidates[b].radius.total_cmp(&candidates[a].radius));
        let mut placed: Vec<(Point3<f64>, f64)> = Vec::new();
        let mut positions = vec![Point3::origin(); candidates.len()];
        for &k in &order {
            let cand = &candidates[k];
            let radius = cand.radius;
            let Some(c) = free_spot(&mut rng, &placed, radius, spec.table_size_m) else {
                return Err(SceneError::CannotPlace {
                    index: k,
                    category: cand.family.name().into(),
                    radius,
                    w: tw,
                    d: td,
                });
            };
            placed.push((c, radius));
            positions[k] = c;
        }
        let objects: Vec<SceneObject> = candidates
            .into_iter()
            .zip(positions)
            .enumerate()
            .map(|(k, (cand, c))| SceneObject {
                id: k as u16 + 1,
                family: cand.family,
                shape_index: cand.shape_index,
                world_from_object: Isometry3::from_parts(
                    Translation3::new(c.x, c.y, -cand.min_z),
                    cand.rotation,
                ),
                mesh: cand.mesh,
                scale: cand.scale,
                albedo: cand.albedo,
            })
            .collect();
        let distractors = place_distractors(spec, objects.len(), &mut placed)?;
        let mut ray_scene = RayScene::new();
        for o in &objects {
            let mut m = o.mesh.clone();
            m.transform_in_place(&Similarity::new(o.world_from_object, 1.0));
            ray_scene.add(&m, o.id, o.albedo)?;
        }
        let mut color_rng =
            rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(spec.seed, DISTRACTOR_STREAM + 1));
        for d in &distractors {
            let mut m = d.mesh.clone();
            m.transform_in_place(&Similarity::new(d.world_from_object, 1.0));
            let albedo = [0; 3].map(|_| color_rng.random_range(0.1f32..0.9));
            ray_scene.add(&m, d.id, albedo)?;
        }
        let mut table = rounded_box(
            Vector3::new(tw / 2.0, td / 2.0, TABLE_THICKNESS_M / 2.0),
            0.005,
            1,
        );
        table.map_vertices(|v| v - Vector3::new(0.0, 0.0, TABLE_THICKNESS_M / 2.0));
        ray_scene.add(&table, 0, [0.55, 0.4, 0.25])?;
        let mut floor = rounded_box(Vector3::new(6.0, 6.0, 0.01), 0.001, 1);
        floor.map_vertices(|v| v - Vector3::new(0.0, 0.0, FLOOR_DEPTH_M + 0.01));
        ray_scene.add(&floor, 0, [0.45, 0.45, 0.45])?;
        let trajectory = orbit(spec, &mut rng);
        Ok(Self {
            spec: spec.clone(),
            objects,
            distractors,
            trajectory,
            ray_scene,
        })
    }

    /// Renders frame `k` of the trajectory: measured depth, shaded color, instance masks (objects only).
    pub fn render_frame(&self, k: usize) -> Frame {
        self.render_frame_labelled(k).0
    }

    /// Renders frame `k` as [`Self::render_frame`] does, and also returns the exact label of every pixel
    /// with the distractors' labels kept (objects `1..=objects`, distractors after them), for labelling
    /// what a detector finds.
    pub fn render_frame_labelled(&self, k: usize) -> (Frame, LabelImage) {
        let spec = &self.spec;
        let world_from_camera = self.trajectory[k];
        let hits = self.ray_scene.render(&spec.camera, &world_from_camera);
        let depth = measure_depth(
            &spec.sensor,
            &spec.camera,
            &world_from_camera,
            &hits,
            spec.seed,
            k as u64,
        );
        let color = shade(&spec.camera, &hits, &world_from_camera);
        let all = LabelImage {
            width: spec.camera.width,
            height: spec.camera.height,
            data: hits.iter().map(|h| h.map_or(0, |h| h.label)).collect(),
        };
        // The recorded masks show the objects only: distractors are background there.
        let last_object = self.objects.len() as u16;
        let exact = LabelImage {
            data: all
                .data
                .iter()
                .map(|&l| if l > last_object { 0 } else { l })
                .collect(),
            ..all.clone()
        };
        let labels = if spec.mask_noise {
            noisy_labels(&exact, spec.seed, k as u64)
        } else {
            exact
        };
        let mut counts = vec![0usize; self.objects.len() + 1];
        for &l in &labels.data {
            if let Some(c) = counts.get_mut(l as usize) {
                *c += 1;
            }
        }
        let instances = self
            .objects
            .iter()
            .filter(|o| counts[o.id as usize] >= MIN_INSTANCE_PIXELS)
            .map(|o| Instance {
                label: o.id,
                category: o.family.name().into(),
                score: 1.0,
                track_id: None,
            })
            .collect();
        let frame = Frame {
            index: k,
            timestamp: k as f64 / 30.0,
            depth,
            color: Some(color),
            camera: spec.camera,
            world_from_camera: Some(world_from_camera),
            masks: Some(InstanceMasks { labels, instances }),
        };
        (frame, all)
    }

    /// The ground truth of this scene; `mesh_dir` is the folder name the meshes are written to.
    pub fn ground_truth(&self, mesh_dir: &str) -> GroundTruth {
        let objects = self
            .objects
            .iter()
            .map(|o| {
                let (lo, hi) = o
                    .mesh
                    .bounds()
                    .unwrap_or((Point3::origin(), Point3::origin()));
                let e = hi - lo;
                GroundTruthObject {
                    id: o.id,
                    category: o.family.name().into(),
                    world_from_object: PoseRecord::from_isometry(&o.world_from_object),
                    scale: o.scale,
                    extents: [e.x, e.y, e.z],
                    mesh: format!("{mesh_dir}/{:03}_{}.obj", o.id, o.family.name()),
                    shape_seed: self.spec.shape_seed,
                    shape_index: o.shape_index,
                    symmetric_about_y: match self.spec.shapes {
                        ShapeSource::Evaluation => {
                            super::eval_shapes::eval_shape_symmetric_about_y(
                                o.family,
                                o.shape_index as usize,
                            )
                        }
                        ShapeSource::Broadened => super::dataset::broadened_symmetric_about_y(
                            o.family,
                            self.spec.shape_seed,
                            o.shape_index,
                        ),
                        ShapeSource::Procedural => false,
                    },
                }
            })
            .collect();
        GroundTruth {
            version: GROUNDTRUTH_VERSION,
            world_frame: "z up; table top is the plane z = 0 centred at the origin".into(),
            support_plane: Some(([0.0, 0.0, 1.0], 0.0)),
            objects,
            distractors: self
                .distractors
                .iter()
                .map(|d| {
                    let (lo, hi) = d.mesh.bounds().unwrap_or_default();
                    let e = hi - lo;
                    GroundTruthDistractor {
                        id: d.id,
                        kind: d.kind.name().into(),
                        world_from_object: PoseRecord::from_isometry(&d.world_from_object),
                        extents: [e.x, e.y, e.z],
                    }
                })
                .collect(),
            generator: serde_json::to_value(&self.spec).unwrap_or(serde_json::Value::Null),
        }
    }

    /// Renders all frames and writes the sequence as a folder and/or an MCAP recording, with
    /// `groundtruth.json` and the object meshes (OBJ). `progress(done, total)` after each frame.
    pub fn write(
        &self,
        folder: Option<&Path>,
        mcap: Option<&Path>,
        progress: &dyn Fn(usize, usize),
    ) -> Result<Vec<PathBuf>, SceneError> {
        let spec = &self.spec;
        let mut folder_writer = folder
            .map(|p| {
                crate::io::folder::FolderWriter::create(
                    p,
                    &spec.camera,
                    crate::io::folder::DEFAULT_DEPTH_SCALE,
                )
            })
            .transpose()?;
        let topics = McapTopics {
            fixed_frame: Some("world".into()),
            ..McapTopics::default()
        };
        let mut mcap_writer = mcap
            .map(|p| McapWriter::create(p, &topics, McapWriterOptions::default()))
            .transpose()?;
        for k in 0..self.trajectory.len() {
            let frame = self.render_frame(k);
            if let Some(w) = folder_writer.as_mut() {
                w.write_frame(&frame)?;
            }
            if let Some(w) = mcap_writer.as_mut() {
                w.write_frame(&frame, "camera_optical_frame")?;
            }
            progress(k + 1, self.trajectory.len());
        }
        let mut written = Vec::new();
        if let Some(w) = folder_writer {
            let gt = self.ground_truth("meshes");
            write_ground_truth(w.staging_dir(), &gt, &self.objects)?;
            written.push(w.finish()?);
        }
        if let (Some(w), Some(p)) = (mcap_writer, mcap) {
            w.finish()?;
            // The MCAP's ground truth sits beside it as NAME.groundtruth.json. Its meshes are the folder's when
            // the folder was written next to it, else NAME.meshes/.
            let stem = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let dir = p.parent().unwrap_or(Path::new("."));
            let shared = folder
                .filter(|f| f.parent().unwrap_or(Path::new(".")) == dir)
                .and_then(|f| f.file_name());
            let gt_name = format!("{stem}.groundtruth.json");
            match shared {
                Some(folder_name) => {
                    let gt =
                        self.ground_truth(&format!("{}/meshes", folder_name.to_string_lossy()));
                    write_ground_truth_named(dir, &gt_name, &gt, &[])?;
                }
                None => {
                    let gt = self.ground_truth(&format!("{stem}.meshes"));
                    write_ground_truth_named(dir, &gt_name, &gt, &self.objects)?;
                }
            }
            written.push(p.to_path_buf());
        }
        Ok(written)
    }
}

fn write_ground_truth(
    dir: &Path,
    gt: &GroundTruth,
    objects: &[SceneObject],
) -> Result<(), SequenceError> {
    write_ground_truth_named(dir, "groundtruth.json", gt, objects)
}

fn write_ground_truth_named(
    dir: &Path,
    name: &str,
    gt: &GroundTruth,
    objects: &[SceneObject],
) -> Result<(), SequenceError> {
    for (o, g) in objects.iter().zip(&gt.objects) {
        let path = dir.join(&g.mesh);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|e| SequenceError::io("create", parent, e))?;
        }
        // Normals are left out: they are derivable and would double the file size.
        let mesh = TriangleMesh {
            normals: Vec::new(),
            ..o.mesh.clone()
        };
        crate::mesh::io::write_obj(&path, &mesh)
            .map_err(|e| SequenceError::bad_file(&path, e.to_string()))?;
    }
    let path = dir.join(name);
    let json = serde_json::to_string_pretty(gt)
        .map_err(|e| SequenceError::bad_file(&path, e.to_string()))?;
    crate::io::write_atomically(&path, |tmp| std::fs::write(tmp, &json))
}

/// A footprint centre on the table (`table` sides, metres) for a footprint of `radius` that overlaps none
/// of the `placed` ones, from up to [`PLACEMENT_TRIES`] uniform draws.
fn free_spot(
    rng: &mut impl Rng,
    placed: &[(Point3<f64>, f64)],
    radius: f64,
    (tw, td): (f64, f64),
) -> Option<Point3<f64>> {
    let (hx, hy) = (tw / 2.0 - radius, td / 2.0 - radius);
    if !(hx > 0.0 && hy > 0.0) {
        return None;
    }
    (0..PLACEMENT_TRIES)
        .map(|_| Point3::new(rng.random_range(-hx..hx), rng.random_range(-hy..hy), 0.0))
        .find(|c| placed.iter().all(|(p, r)| (p - c).norm() > r + radius))
}

/// Seed stream of the distractors, apart from the objects' so that a scene without distractors is the
/// scene it was before they existed.
const DISTRACTOR_STREAM: u64 = 0xD157_2AC7;

/// Draws and places `spec.distractors` distractors beside the objects already `placed` (footprint centres
/// and radii, extended with theirs), upright with a random heading, kinds cycling through a shuffled
/// [`DistractorKind::ALL`].
fn place_distractors(
    spec: &SceneSpec,
    objects: usize,
    placed: &mut Vec<(Point3<f64>, f64)>,
) -> Result<Vec<SceneDistractor>, SceneError> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(spec.seed, DISTRACTOR_STREAM));
    let mut kinds = DistractorKind::ALL.to_vec();
    for i in (1..kinds.len()).rev() {
        kinds.swap(i, rng.random_range(0..=i));
    }
    let (tw, td) = spec.table_size_m;
    let drawn: Vec<(DistractorKind, TriangleMesh, UnitQuaternion<f64>, f64)> = (0..spec
        .distractors)
        .map(|k| {
            let kind = kinds[k % kinds.len()];
            let mesh = distractor_mesh(kind, &mut rng);
            let rotation =
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(0.0..TAU))
                    * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2);
            let radius = mesh
                .vertices
                .iter()
                .map(|v| {
                    let r = rotation * v;
                    r.x.hypot(r.y)
                })
                .fold(0.0, f64::max)
                + PLACEMENT_MARGIN_M;
            (kind, mesh, rotation, radius)
        })
        .collect();
    // Largest first, as for the objects.
    let mut order: Vec<usize> = (0..drawn.len()).collect();
    order.sort_by(|&a, &b| drawn[b].3.total_cmp(&drawn[a].3));
    let mut out = Vec::with_capacity(spec.distractors);
    for k in order {
        let (kind, mesh, rotation, radius) = drawn[k].clone();
        let Some(c) = free_spot(&mut rng, placed, radius, spec.table_size_m) else {
            return Err(SceneError::CannotPlace {
                index: objects + k,
                category: format!("distractor {}", kind.name()),
                radius,
                w: tw,
                d: td,
            });
        };
        placed.push((c, radius));
        out.push(SceneDistractor {
            id: (objects + k + 1) as u16,
            kind,
            mesh,
            world_from_object: Isometry3::from_parts(Translation3::new(c.x, c.y, 0.0), rotation),
        });
    }
    out.sort_by_key(|d| d.id);
    Ok(out)
}

fn validate(spec: &SceneSpec) -> Result<(), SceneError> {
    let bad = |name, reason: &str| {
        Err(SceneError::Parameter {
            name,
            reason: reason.into(),
        })
    };
    if spec.categories.is_empty() {
        return bad("categories", "at least one category is needed");
    }
    if spec.objects == 0 || spec.objects > 64 {
        return bad("objects", "between 1 and 64 objects");
    }
    if spec.frames == 0 {
        return bad("frames", "at least one frame");
    }
    if spec.distractors > 64 {
        return bad("distractors", "at most 64 distractors");
    }
    let (w, d) = spec.table_size_m;
    if !(w > 0.05 && d > 0.05 && w.is_finite() && d.is_finite()) {
        return bad("table", "both sides must exceed 5 cm");
    }
    if !(spec.orbit_radius_m > 0.1
        && spec.orbit_height_m > 0.0
        && spec.orbit_radius_m.is_finite()
        && spec.orbit_height_m.is_finite())
    {
        return bad("orbit", "radius must exceed 0.1 m and height 0 m");
    }
    if !spec.camera.is_valid() {
        return bad("camera", "invalid intrinsics");
    }
    Ok(())
}

fn orbit(spec: &SceneSpec, rng: &mut impl Rng) -> Vec<Isometry3<f64>> {
    let start = rng.random_range(0.0..TAU);
    let arc = spec.orbit_arc_deg.to_radians();
    (0..spec.frames)
        .map(|k| {
            let s = if spec.frames > 1 {
                k as f64 / (spec.frames - 1) as f64
            } else {
                0.0
            };
            let a = start + arc * s;
            // Gentle height and radius wobble, as a hand-held scan would have.
            let r = spec.orbit_radius_m * (1.0 + 0.05 * (3.0 * a).sin());
            let h = spec.orbit_height_m * (1.0 + 0.08 * (2.0 * a + 1.0).cos());
            let eye = Point3::new(r * a.cos(), r * a.sin(), h);
            let target = Point3::new(0.02 * (5.0 * a).sin(), 0.02 * (4.0 * a).cos(), 0.03);
            look_at(&eye, &target)
        })
        .collect()
}
