//! `sdfest._sdfest`: the Rust side of the Python package. The Python files in `sdfest/` wrap these
//! functions and classes with docstrings, type conversions and dataclasses; see `sdfest/_sdfest.pyi`.
//!
//! Arrays cross the boundary as numpy arrays of fixed dtypes (the wrapper converts): depth `float32`
//! metres (H, W), color `uint8` (H, W, 3), labels `uint16` (H, W), poses `float64` (4, 4) row-major,
//! points `float64` (N, 3). Records (scene, evaluation, metrics) cross as JSON text, the schema of the
//! files the CLI writes. Mapping and fitting run with the interpreter released.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Matrix4, Point3};
use numpy::{
    PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;

use sdfest::geometry::PinholeCamera;
use sdfest::io::{
    ColorImage, DepthImage, Frame as RustFrame, Instance, InstanceMasks, LabelImage, McapTopics,
    MemorySource, MissingPose, ReadOptions, Sequence as RustSequence,
};
use sdfest::map::{MapProgress, MapResult, MapSettings, Mapper as RustMapper, NoProgress};
use sdfest::shape::registry::ModelRegistry;

create_exception!(
    _sdfest,
    SdfestError,
    PyException,
    "An error reported by sdfest (bad input, models that do not load, a failed map); the message is \
     the Rust error's."
);

fn err(e: impl std::fmt::Display) -> PyErr {
    SdfestError::new_err(e.to_string())
}

/// Row-major 4×4 of an isometry.
fn matrix_of(iso: &Isometry3<f64>) -> Vec<f64> {
    let m = iso.to_homogeneous();
    (0..4)
        .flat_map(|r| (0..4).map(move |c| (r, c)))
        .map(|(r, c)| m[(r, c)])
        .collect()
}

fn isometry_of(a: &PyReadonlyArray2<'_, f64>, what: &str) -> PyResult<Isometry3<f64>> {
    if a.shape() != [4, 4] {
        return Err(err(format!("{what} must be 4x4, got {:?}", a.shape())));
    }
    let v = a.as_array();
    let m = Matrix4::from_fn(|r, c| v[[r, c]]);
    if (m.fixed_view::<1, 4>(3, 0) - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0)).norm() > 1e-9 {
        return Err(err(format!("{what}: the bottom row must be 0 0 0 1")));
    }
    sdfest::geometry::pose::isometry_from_matrix(&m)
        .map_err(|e| err(format!("{what} is not a rigid transform: {e}")))
}

/// One decoded frame of a sequence.
#[pyclass(module = "sdfest._sdfest", frozen)]
struct Frame {
    inner: RustFrame,
}

#[pymethods]
impl Frame {
    /// Index in the sequence.
    #[getter]
    fn index(&self) -> usize {
        self.inner.index
    }

    /// Time stamp, seconds.
    #[getter]
    fn timestamp(&self) -> f64 {
        self.inner.timestamp
    }

    /// Depth, metres, float32 (H, W); 0 where invalid.
    #[getter]
    fn depth<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let d = &self.inner.depth;
        PyArray1::from_slice(py, &d.data).reshape([d.height as usize, d.width as usize])
    }

    /// Color, uint8 (H, W, 3), or None.
    #[getter]
    fn color<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.inner
            .color
            .as_ref()
            .map(|c| {
                PyArray1::from_slice(py, &c.data)
                    .reshape([c.height as usize, c.width as usize, 3])
                    .map(Bound::into_any)
            })
            .transpose()
    }

    /// Instance labels, uint16 (H, W), 0 = background, or None.
    #[getter]
    fn labels<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArray2<u16>>>> {
        self.inner
            .masks
            .as_ref()
            .map(|m| {
                PyArray1::from_slice(py, &m.labels.data)
                    .reshape([m.labels.height as usize, m.labels.width as usize])
            })
            .transpose()
    }

    /// The instances of the labels: (label, category, score) tuples.
    #[getter]
    fn instances(&self) -> Vec<(u16, String, f32)> {
        self.inner.masks.as_ref().map_or_else(Vec::new, |m| {
            m.instances
                .iter()
                .map(|i| (i.label, i.category.clone(), i.score))
                .collect()
        })
    }

    /// Pose of the camera (OpenCV optical frame) in the world, float64 (4, 4), or None.
    #[getter]
    fn world_from_camera<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<Option<Bound<'py, PyArray2<f64>>>> {
        self.inner
            .world_from_camera
            .as_ref()
            .map(|p| PyArray1::from_vec(py, matrix_of(p)).reshape([4, 4]))
            .transpose()
    }

    /// Intrinsics: (fx, fy, cx, cy, width, height), pixels, pixel centres at integers.
    #[getter]
    fn intrinsics(&self) -> (f64, f64, f64, f64, u32, u32) {
        let c = &self.inner.camera;
        (c.fx, c.fy, c.cx, c.cy, c.width, c.height)
    }
}

/// A recording opened for reading; frames are decoded when indexed.
#[pyclass(module = "sdfest._sdfest", frozen)]
struct Sequence {
    inner: Arc<RustSequence>,
}

#[pymethods]
impl Sequence {
    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// Decodes frame `i` (0-based; negative counts from the end), with the interpreter released.
    fn frame(&self, py: Python<'_>, i: isize) -> PyResult<Frame> {
        let n = self.inner.len() as isize;
        let k = if i < 0 { i + n } else { i };
        if k < 0 || k >= n {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!(
                "frame {i} out of range: the sequence has {n} frames"
            )));
        }
        py.detach(|| self.inner.frame(k as usize))
            .map(|inner| Frame { inner })
            .map_err(err)
    }

    /// What the recording holds, as `sdfest inspect` lists it.
    fn describe(&self) -> Vec<String> {
        self.inner.source().describe()
    }

    /// What the reader found but could not use.
    fn warnings(&self) -> Vec<String> {
        self.inner.warnings()
    }

    /// (format, path, frames in the recording, frames kept, frames skipped without a pose).
    fn info(&self) -> (String, String, usize, usize, usize) {
        let i = self.inner.info();
        (
            i.format.to_string(),
            i.path.display().to_string(),
            i.raw_frame_count,
            i.frame_count,
            i.skipped_without_pose,
        )
    }
}

/// Opens a recording as `sdfest map` does (format detected from the path).
#[pyfunction]
#[pyo3(signature = (path, missing_pose = "skip", depth_topic = None, color_topic = None,
    camera_info_topic = None, color_camera_info_topic = None, mask_topic = None,
    detections_topic = None, pose_topic = None, pose_frame = None, fixed_frame = None))]
#[allow(clippy::too_many_arguments)]
fn read_sequence(
    py: Python<'_>,
    path: PathBuf,
    missing_pose: &str,
    depth_topic: Option<String>,
    color_topic: Option<String>,
    camera_info_topic: Option<String>,
    color_camera_info_topic: Option<String>,
    mask_topic: Option<String>,
    detections_topic: Option<String>,
    pose_topic: Option<String>,
    pose_frame: Option<String>,
    fixed_frame: Option<String>,
) -> PyResult<Sequence> {
    let missing_pose = match missing_pose {
        "skip" => MissingPose::Skip,
        "error" => MissingPose::Error,
        "keep" => MissingPose::Keep,
        other => {
            return Err(err(format!(
                "missing_pose must be 'skip', 'error' or 'keep', got '{other}'"
            )));
        }
    };
    let d = McapTopics::default();
    let options = ReadOptions {
        missing_pose,
        topics: McapTopics {
            depth: depth_topic.unwrap_or(d.depth),
            color: color_topic.unwrap_or(d.color),
            camera_info: camera_info_topic.unwrap_or(d.camera_info),
            color_camera_info: color_camera_info_topic.unwrap_or(d.color_camera_info),
            masks: mask_topic.unwrap_or(d.masks),
            detections: detections_topic.unwrap_or(d.detections),
            pose: pose_topic,
            pose_frame,
            fixed_frame,
        },
        ..ReadOptions::default()
    };
    // Opening indexes the whole recording: the interpreter is released meanwhile.
    py.detach(|| RustSequence::open(&path, &options))
        .map(|inner| Sequence {
            inner: Arc::new(inner),
        })
        .map_err(err)
}

/// Progress of a map on standard error: one line per stage.
struct PrintProgress;

impl MapProgress for PrintProgress {
    fn start(&self, stage: &'static str, total: u64) {
        eprintln!("sdfest: {stage} ({total})");
    }
}

/// A mesh as numpy arrays: vertices (N, 3) and triangles (M, 3).
type MeshArrays<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<u32>>);

/// The result of a map: what `scene.json` would say, with the meshes, and the recording for writing the
/// run folder.
#[pyclass(module = "sdfest._sdfest", frozen)]
struct Scene {
    result: MapResult,
    sequence: Arc<RustSequence>,
    source: String,
    /// The models folder, which `write` refuses to write into (as `sdfest map` does).
    models: PathBuf,
}

#[pymethods]
impl Scene {
    /// The scene as `scene.json` would hold it (JSON text).
    fn scene_json(&self) -> String {
        sdfest::export::scene_file::scene_file(&self.result, &self.source).to_json()
    }

    /// Mesh of object `k` (in `scene.json`'s order): vertices float64 (N, 3) in the object frame, metres,
    /// and triangles uint32 (M, 3).
    fn mesh<'py>(&self, py: Python<'py>, k: usize) -> PyResult<MeshArrays<'py>> {
        let o = self
            .result
            .objects
            .get(k)
            .ok_or_else(|| err(format!("no object {k}")))?;
        let v: Vec<f64> = o
            .fit
            .mesh
            .vertices
            .iter()
            .flat_map(|p| [p.x, p.y, p.z])
            .collect();
        let t: Vec<u32> = o.fit.mesh.triangles.iter().flatten().copied().collect();
        Ok((
            PyArray1::from_vec(py, v).reshape([o.fit.mesh.vertices.len(), 3])?,
            PyArray1::from_vec(py, t).reshape([o.fit.mesh.triangles.len(), 3])?,
        ))
    }

    /// Writes the run folder (scene.json, scene.glb, scene.mcap, sidecars, overlays) at `out`, as
    /// `sdfest map` does; `force` replaces a folder an earlier run wrote. Returns the folder.
    #[pyo3(signature = (out, force = false, mcap = true))]
    fn write(&self, py: Python<'_>, out: PathBuf, force: bool, mcap: bool) -> PyResult<String> {
        py.detach(|| -> Result<String, String> {
            // Never into, over or around the recording or the models (the checks of `sdfest map`).
            let input = self.sequence.info().path.clone();
            let run = sdfest::export::RunDir::create(&out, force, &[input.as_path(), &self.models])
                .map_err(|e| e.to_string())?;
            sdfest::export::write_map_with(
                run.path(),
                &self.result,
                Some(&self.sequence),
                &self.source,
                &sdfest::export::ExportOptions { foxglove: mcap },
            )
            .map_err(|e| e.to_string())?;
            let dest = run.commit().map_err(|e| e.to_string())?;
            Ok(dest.display().to_string())
        })
        .map_err(err)
    }
}

/// Parses a settings value of the Python wrapper.
fn settings_from(
    category: Option<String>,
    views: Option<usize>,
    iterations: Option<usize>,
    initializer: Option<&str>,
    objectness: bool,
    base: MapSettings,
) -> PyResult<MapSettings> {
    let mut s = base;
    s.category = category;
    if let Some(v) = views {
        s.max_views = v;
    }
    if let Some(i) = iterations {
        s.fit.iterations = i;
    }
    s.objectness = objectness;
    if let Some(init) = initializer {
        s.initializer = match init {
            "auto" => sdfest::map::Initializer::Auto,
            "network" => sdfest::map::Initializer::Network,
            "grid" => sdfest::map::Initializer::GridSearch,
            other => {
                return Err(err(format!(
                    "initializer must be 'auto', 'network' or 'grid', got '{other}'"
                )));
            }
        };
    }
    Ok(s)
}

/// The models of every category (or one) loaded once, and the settings of every map.
#[pyclass(module = "sdfest._sdfest", frozen)]
struct Mapper {
    inner: Mutex<RustMapper>,
    models: PathBuf,
}

#[pymethods]
impl Mapper {
    #[new]
    #[pyo3(signature = (models, category = None, views = None, iterations = None, initializer = None,
        objectness = true, far_field = sdfest::map::DEFAULT_FAR_FIELD_M))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        models: PathBuf,
        category: Option<String>,
        views: Option<usize>,
        iterations: Option<usize>,
        initializer: Option<&str>,
        objectness: bool,
        far_field: f64,
    ) -> PyResult<Self> {
        // The command line's settings, so that a map from Python equals `sdfest map`'s.
        let settings = settings_from(
            category,
            views,
            iterations,
            initializer,
            objectness,
            MapSettings::command_line().with_far_field(far_field),
        )?;
        let registry = ModelRegistry::new(&models);
        let mapper = py
            .detach(|| RustMapper::new(&registry, settings))
            .map_err(err)?;
        Ok(Self {
            inner: Mutex::new(mapper),
            models,
        })
    }

    /// Maps an opened sequence.
    #[pyo3(signature = (sequence, progress = false))]
    fn map_sequence(&self, py: Python<'_>, sequence: &Sequence, progress: bool) -> PyResult<Scene> {
        map_with(
            py,
            &self.inner,
            &self.models,
            sequence.inner.clone(),
            progress,
        )
    }

    /// Maps frames given as arrays (see `frames_source`).
    #[pyo3(signature = (frames, progress = false))]
    fn map_frames(
        &self,
        py: Python<'_>,
        frames: Vec<FrameInput>,
        progress: bool,
    ) -> PyResult<Scene> {
        let seq = sequence_of(frames)?;
        map_with(py, &self.inner, &self.models, Arc::new(seq), progress)
    }
}

fn map_with(
    py: Python<'_>,
    mapper: &Mutex<RustMapper>,
    models: &std::path::Path,
    seq: Arc<RustSequence>,
    progress: bool,
) -> PyResult<Scene> {
    let source = seq.info().path.display().to_string();
    let result = py
        .detach(|| {
            let mapper = mapper
                .lock()
                .map_err(|_| "the mapper failed earlier".to_string())?;
            if progress {
                mapper.map(&seq, &PrintProgress)
            } else {
                mapper.map(&seq, &NoProgress)
            }
            .map_err(|e| e.to_string())
        })
        .map_err(err)?;
    Ok(Scene {
        result,
        sequence: seq,
        source,
        models: models.to_path_buf(),
    })
}

/// One frame given by the caller: depth, optional color, labels and instances, the pose and intrinsics.
#[derive(FromPyObject)]
struct FrameInput<'py> {
    #[pyo3(item)]
    depth: PyReadonlyArray2<'py, f32>,
    #[pyo3(item)]
    color: Option<PyReadonlyArray3<'py, u8>>,
    #[pyo3(item)]
    labels: Option<PyReadonlyArray2<'py, u16>>,
    #[pyo3(item)]
    instances: Vec<(u16, String, f32)>,
    #[pyo3(item)]
    world_from_camera: PyReadonlyArray2<'py, f64>,
    #[pyo3(item)]
    intrinsics: (f64, f64, f64, f64),
    #[pyo3(item)]
    timestamp: f64,
}

fn sequence_of(frames: Vec<FrameInput<'_>>) -> PyResult<RustSequence> {
    let mut out = Vec::with_capacity(frames.len());
    for (k, f) in frames.into_iter().enumerate() {
        let shape = f.depth.shape();
        let (h, w) = (shape[0], shape[1]);
        let (width, height) = (
            u32::try_from(w).map_err(err)?,
            u32::try_from(h).map_err(err)?,
        );
        let depth = DepthImage {
            width,
            height,
            data: f.depth.as_array().iter().copied().collect(),
        };
        let color = match &f.color {
            Some(c) => {
                if c.shape() != [h, w, 3] {
                    return Err(err(format!(
                        "frame {k}: color is {:?}, depth is ({h}, {w}): expected ({h}, {w}, 3)",
                        c.shape()
                    )));
                }
                Some(ColorImage {
                    width,
                    height,
                    data: c.as_array().iter().copied().collect(),
                })
            }
            None => None,
        };
        let masks = match &f.labels {
            Some(l) => {
                if l.shape() != [h, w] {
                    return Err(err(format!(
                        "frame {k}: labels are {:?}, depth is ({h}, {w})",
                        l.shape()
                    )));
                }
                Some(InstanceMasks {
                    labels: LabelImage {
                        width,
                        height,
                        data: l.as_array().iter().copied().collect(),
                    },
                    instances: f
                        .instances
                        .iter()
                        .map(|(label, category, score)| Instance {
                            label: *label,
                            category: category.clone(),
                            score: *score,
                            track_id: None,
                        })
                        .collect(),
                })
            }
            None => None,
        };
        let (fx, fy, cx, cy) = f.intrinsics;
        let camera = PinholeCamera::new(width, height, fx, fy, cx, cy);
        camera
            .validate()
            .map_err(|e| err(format!("frame {k}: intrinsics: {e}")))?;
        let world_from_camera = isometry_of(
            &f.world_from_camera,
            &format!("frame {k}: world_from_camera"),
        )?;
        let frame = RustFrame {
            index: k,
            timestamp: f.timestamp,
            depth,
            color,
            camera,
            world_from_camera: Some(world_from_camera),
            masks,
        };
        frame.check().map_err(|e| err(format!("frame {k}: {e}")))?;
        out.push(frame);
    }
    if out.is_empty() {
        return Err(err("no frames given"));
    }
    RustSequence::from_source(
        Box::new(MemorySource::new("frames from Python", out)),
        MissingPose::Error,
    )
    .map_err(err)
}

/// Fits one object of `category` to the caller's views (the multi-view protocol's settings): frames as
/// for `Mapper.map_frames`, each with the object's mask as label 1.
#[pyfunction]
#[pyo3(signature = (frames, category, models, initializer = None, iterations = None))]
fn fit(
    py: Python<'_>,
    frames: Vec<FrameInput<'_>>,
    category: String,
    models: PathBuf,
    initializer: Option<&str>,
    iterations: Option<usize>,
) -> PyResult<Scene> {
    let n = frames.len();
    let seq = sequence_of(frames)?;
    let settings = settings_from(
        Some(category),
        Some(n),
        iterations,
        initializer,
        false,
        sdfest::eval::protocol::multiview_settings(),
    )?;
    let registry = ModelRegistry::new(&models);
    let mapper = py
        .detach(|| RustMapper::new(&registry, settings))
        .map_err(err)?;
    map_with(py, &Mutex::new(mapper), &models, Arc::new(seq), false)
}

fn points_of(a: &PyReadonlyArray2<'_, f64>, what: &str) -> PyResult<Vec<Point3<f64>>> {
    let s = a.shape();
    if s.len() != 2 || s[1] != 3 {
        return Err(err(format!("{what} must be an (N, 3) array, got {s:?}")));
    }
    let v = a.as_array();
    Ok((0..s[0])
        .map(|i| Point3::new(v[[i, 0]], v[[i, 1]], v[[i, 2]]))
        .collect())
}

/// The point metrics of method §7 (cpas-toolbox's): mean accuracy and completeness, symmetric chamfer,
/// precision / recall / F-score at 1 cm and at `thresholds`. With `normalize`, distances and thresholds
/// are in units of the ground truth's diameter. Returns JSON text.
#[pyfunction]
#[pyo3(signature = (gt, rec, thresholds = vec![], normalize = false))]
fn point_metrics(
    py: Python<'_>,
    gt: PyReadonlyArray2<'_, f64>,
    rec: PyReadonlyArray2<'_, f64>,
    thresholds: Vec<f64>,
    normalize: bool,
) -> PyResult<String> {
    let gt = points_of(&gt, "gt")?;
    let rec = points_of(&rec, "rec")?;
    if let Some(t) = thresholds.iter().find(|t| !(t.is_finite() && **t > 0.0)) {
        return Err(err(format!(
            "thresholds must be positive distances, got {t}"
        )));
    }
    let scale = if normalize {
        sdfest::eval::DistanceScale::GtDiameter
    } else {
        sdfest::eval::DistanceScale::Metric
    };
    let m = py
        .detach(|| sdfest::eval::PointMetrics::compute(&gt, &rec, &thresholds, scale))
        .map_err(err)?;
    let at = |t: &sdfest::eval::ThresholdMetrics| {
        serde_json::json!({
            "threshold": t.threshold,
            "precision": t.precision,
            "recall": t.recall,
            "fscore": t.fscore,
        })
    };
    Ok(serde_json::json!({
        "mean_accuracy": m.mean_accuracy,
        "mean_completeness": m.mean_completeness,
        "symmetric_chamfer": m.symmetric_chamfer,
        "gt_diameter": m.gt_diameter,
        "at_1cm": at(&m.at_1cm),
        "thresholds": m.thresholds.iter().map(at).collect::<Vec<_>>(),
    })
    .to_string())
}

/// Position error (metres) and orientation error (degrees) of `pred` against `gt` (4×4 poses), the
/// orientation about the `symmetry` axis (`none`, `x`, `y`, `z`) for rotationally symmetric objects.
#[pyfunction]
#[pyo3(signature = (gt, pred, symmetry = "none"))]
fn pose_errors(
    gt: PyReadonlyArray2<'_, f64>,
    pred: PyReadonlyArray2<'_, f64>,
    symmetry: &str,
) -> PyResult<(f64, f64)> {
    use sdfest::eval::{AxisAngle, SymmetryAxis};
    let axis = match symmetry {
        "none" => SymmetryAxis::Asymmetric,
        "x" => SymmetryAxis::X,
        "y" => SymmetryAxis::Y,
        "z" => SymmetryAxis::Z,
        other => {
            return Err(err(format!(
                "symmetry must be 'none', 'x', 'y' or 'z', got '{other}'"
            )));
        }
    };
    let gt = isometry_of(&gt, "gt")?;
    let pred = isometry_of(&pred, "pred")?;
    let position = sdfest::eval::pose::position_error(
        &Point3::from(gt.translation.vector),
        &Point3::from(pred.translation.vector),
    );
    let angle =
        sdfest::eval::orientation_error(&gt.rotation, &pred.rotation, axis, AxisAngle::Robust);
    Ok((position, angle.to_degrees()))
}

/// Compares a run folder's `scene.json` with a `groundtruth.json`, as `sdfest eval` does; returns the
/// evaluation as JSON text (the `metrics.json` record).
#[pyfunction]
#[pyo3(signature = (scene_dir, groundtruth, points = 2000, seed = 0))]
fn evaluate(
    py: Python<'_>,
    scene_dir: PathBuf,
    groundtruth: PathBuf,
    points: usize,
    seed: u64,
) -> PyResult<String> {
    py.detach(|| -> Result<String, String> {
        let scene = sdfest::export::SceneFile::read(&scene_dir.join("scene.json"))
            .map_err(|e| e.to_string())?;
        let gt = sdfest::records::groundtruth::GroundTruth::read(&groundtruth)
            .map_err(|e| e.to_string())?;
        let gt_dir = groundtruth.parent().map(PathBuf::from).unwrap_or_default();
        let e = sdfest::eval::scene::evaluate_scene(&scene, &scene_dir, &gt, &gt_dir, points, seed);
        serde_json::to_string(&e).map_err(|e| e.to_string())
    })
    .map_err(err)
}

/// The extension module.
#[pymodule]
fn _sdfest(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("SdfestError", m.py().get_type::<SdfestError>())?;
    m.add_class::<Frame>()?;
    m.add_class::<Sequence>()?;
    m.add_class::<Scene>()?;
    m.add_class::<Mapper>()?;
    m.add_function(wrap_pyfunction!(read_sequence, m)?)?;
    m.add_function(wrap_pyfunction!(fit, m)?)?;
    m.add_function(wrap_pyfunction!(point_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(pose_errors, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
