//! The evaluation protocols: the single-object multi-view experiment of method §8 (the paper's Table IV) and
//! map-then-evaluate over synthetic tabletop sequences, each with the ablations of method §5.5 as settings.

use nalgebra::Point3;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use super::metrics::{DistanceScale, PointMetrics};
use super::sampling::sample_surface;
use crate::io::{MemorySource, MissingPose, Sequence};
use crate::map::{InitView, MapSettings, Mapper, NoProgress};
use crate::shape::registry::ModelRegistry;
use crate::synth::ShapeFamily;
use crate::synth::dataset::{HELD_OUT_OFFSET, procedural_shape};

/// Points sampled on each mesh in the multi-view protocol (method §8: 20,000).
pub const MULTIVIEW_POINTS: usize = 20_000;
/// Iso level of the estimated mesh in the multi-view protocol (method §8: 0.01).
pub const MULTIVIEW_ISO: f64 = 0.01;

/// The ablations of method §5.5 (paper Table V), as changes to the pipeline settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ablation {
    /// The protocol's own settings.
    Standard,
    /// Seed from the view with the highest grid peak instead of the first.
    BestView,
    /// Depth loss only (SDF weight 0).
    DepthOnly,
    /// SDF loss only (depth weight 0).
    SdfOnly,
    /// No optimization at all: the initialization is the result.
    InitOnly,
    /// Pose optimized, the shape kept at its initial latent.
    NoShapeOpt,
    /// Shape initialized at the mean (latent 0) instead of the network's latent, then optimized. The
    /// training-free initializer always starts from the mean shape, so with it this equals `Standard`.
    MeanShape,
    /// Ours (method §5.6): without the free-space term.
    NoFreeSpace,
    /// Ours: without the support terms.
    NoSupport,
    /// Ours: without the upright prior for resting objects.
    NoUpright,
    /// Ours: without free space, support and upright prior, as the pipeline was before them.
    NoSceneTerms,
    /// Ours: the reference schedule (every hypothesis and the joint fit at full resolution) instead of
    /// coarse-to-fine, as the pipeline fitted before it.
    ReferenceSchedule,
    /// Ours: tracks without a recorded category fitted with every model and kept by the lowest
    /// plausible residual, without the objectness classifier (as before it).
    NoObjectness,
    /// Ours: observed points outside the SDF cube pull the pose and scale
    /// ([`crate::fit::losses::OutsidePoints::PullPose`], the default since session 11).
    PullOutside,
    /// The method's: observed points outside the SDF cube are ignored (method §5.3; as before session 11).
    IgnoreOutside,
    /// Ours: a measured scale is optimized from the first iteration on, not held through the coarse level
    /// ([`crate::map::CoarseToFine::hold_measured_scale`]; as before session 11).
    FreeScale,
    /// Ours: the exact decoder at every iteration instead of its expansion renewed every
    /// [`crate::fit::optimize::DEFAULT_RELINEARIZE_EVERY`] iterations (as before it).
    ExactDecoder,
    /// Ours: no latent prototypes; the fit starts from the seed's latent only (the network's, or the mean
    /// shape), as before session 12.
    NoPrototypes,
    /// Ours: network tracks do not add the latent prototypes to their halving's starts
    /// ([`crate::map::MapSettings::prototype_halving`] off; as before session 13).
    NoPrototypeHalving,
    /// Ours: every observed pixel at the full-resolution level, however large the object's projection
    /// ([`crate::map::CoarseToFine::full_pixels`] `None`; as before session 13).
    AllPixels,
    /// Ours: pixels without depth away from every recorded mask are unknown to the fit, not free space
    /// ([`crate::map::MapSettings::void_free_space`] off; as before session 14).
    NoVoid,
    /// Ours: the successive halving scores its starts by their residuals only, not also by their gap to the
    /// support ([`crate::map::CoarseToFine::score_support_gap`] off; as before session 14).
    NoGapScore,
    /// Ours: the successive halving does not score its starts' tops against the observed top
    /// ([`crate::map::CoarseToFine::score_top`] off; as before session 14's last change).
    NoTopScore,
    /// Ours: every object keeps its latent's own ratio of height to width
    /// ([`crate::fit::optimize::FitSettings::lr_aspect`] 0; as before session 15).
    NoAspect,
}

impl Ablation {
    /// Every ablation of the paper, in its order (ours are asked for by name).
    pub const ALL: [Ablation; 7] = [
        Ablation::Standard,
        Ablation::BestView,
        Ablation::DepthOnly,
        Ablation::SdfOnly,
        Ablation::InitOnly,
        Ablation::NoShapeOpt,
        Ablation::MeanShape,
    ];

    /// The settings with this ablation applied.
    pub fn apply(self, mut s: MapSettings) -> MapSettings {
        match self {
            Ablation::Standard => {}
            Ablation::NoFreeSpace => s.fit.free_space_weight = 0.0,
            Ablation::NoSupport => {
                s.fit.support_weight = 0.0;
                s.fit.contact_weight = 0.0;
            }
            Ablation::NoUpright => s.upright = crate::map::UprightPrior::Off,
            Ablation::NoSceneTerms => {
                s.fit.free_space_weight = 0.0;
                s.fit.support_weight = 0.0;
                s.fit.contact_weight = 0.0;
                s.upright = crate::map::UprightPrior::Off;
            }
            Ablation::ReferenceSchedule => s.schedule = crate::map::FitSchedule::Reference,
            Ablation::NoObjectness => s.objectness = false,
            Ablation::PullOutside => {
                s.fit.outside_points = crate::fit::losses::OutsidePoints::PullPose;
            }
            Ablation::FreeScale => {
                if let crate::map::FitSchedule::CoarseToFine(c) = &mut s.schedule {
                    c.hold_measured_scale = false;
                }
            }
            Ablation::IgnoreOutside => {
                s.fit.outside_points = crate::fit::losses::OutsidePoints::Ignored;
            }
            Ablation::ExactDecoder => s.fit.relinearize_every = 0,
            Ablation::AllPixels => {
                if let crate::map::FitSchedule::CoarseToFine(c) = &mut s.schedule {
                    c.full_pixels = None;
                }
            }
            Ablation::NoPrototypes => s.prototypes = false,
            Ablation::NoPrototypeHalving => s.prototype_halving = false,
            Ablation::NoVoid => s.void_free_space = false,
            Ablation::NoGapScore => {
                if let crate::map::FitSchedule::CoarseToFine(c) = &mut s.schedule {
                    c.score_support_gap = false;
                }
            }
            Ablation::NoTopScore => {
                if let crate::map::FitSchedule::CoarseToFine(c) = &mut s.schedule {
                    c.score_top = false;
                }
            }
            Ablation::NoAspect => s.fit.lr_aspect = 0.0,
            Ablation::MeanShape => s.mean_shape = true,
            Ablation::BestView => s.init_view = InitView::Best,
            Ablation::DepthOnly => s.fit.sdf_weight = 0.0,
            Ablation::SdfOnly => s.fit.depth_weight = 0.0,
            Ablation::InitOnly => {
                s.fit.iterations = 0;
                s.hypothesis_iterations = 0;
                s.refine_iterations = 0;
                s.schedule = crate::map::FitSchedule::Reference;
            }
            Ablation::NoShapeOpt => s.fit.shape_optimization = false,
        }
        s
    }
}

/// The pipeline settings of the multi-view protocol (method §8: first view, threshold 0.003, 30 iterations).
pub fn multiview_settings() -> MapSettings {
    let mut s = MapSettings {
        init_view: InitView::First,
        ..MapSettings::default()
    };
    s.fit.threshold = 0.003;
    s.fit.iterations = 30;
    s
}

/// One row of the multi-view table: means over the shapes, metres and fractions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MultiviewRow {
    /// Views per shape.
    pub views: usize,
    /// Shapes evaluated.
    pub shapes: usize,
    /// Shapes the pipeline produced no object for (counted as failures, left out of the means).
    pub failures: usize,
    /// Mean accuracy (the paper's P), metres.
    pub accuracy_m: f64,
    /// Mean symmetric chamfer distance, metres.
    pub chamfer_m: f64,
    /// Mean precision at 1 cm.
    pub precision_1cm: f64,
    /// Mean recall at 1 cm.
    pub recall_1cm: f64,
    /// Mean F-score at 1 cm (from each shape's P and R).
    pub fscore_1cm: f64,
}

/// The paper's own Table IV numbers for mugs (P/mm, CD/mm, P1cm/%, R1cm/% per view count 1, 2, 3).
pub const PAPER_TABLE_IV: [(usize, f64, f64, f64, f64); 3] = [
    (1, 4.625, 3.782, 86.53, 94.55),
    (2, 3.290, 2.818, 92.80, 96.62),
    (3, 2.572, 2.330, 96.40, 97.53),
];

/// Errors of a protocol run.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// The category has no procedural family.
    #[error("no procedural family '{0}' to draw held-out shapes from")]
    Family(String),
    /// A view could not be drawn.
    #[error("{category} shape {index}: no non-empty view could be drawn")]
    Views {
        /// Category.
        category: String,
        /// Shape index.
        index: u64,
    },
    /// Metrics failed.
    #[error(transparent)]
    Eval(#[from] super::EvalError),
    /// Reading frames failed.
    #[error(transparent)]
    Sequence(#[from] crate::io::SequenceError),
    /// Synthetic data generation failed.
    #[error(transparent)]
    Synth(#[from] crate::synth::scene::SceneError),
    /// The category models cannot be loaded, or the settings are invalid.
    #[error(transparent)]
    Map(#[from] crate::map::MapError),
}

/// Runs the multi-view protocol on `shapes` held-out procedural shapes of `category` for each view count,
/// with `settings` (e.g. [`multiview_settings`] with an ablation). `progress()` after each shape and count.
pub fn multiview(
    category: &str,
    shapes: usize,
    view_counts: &[usize],
    settings: &MapSettings,
    registry: &ModelRegistry,
    seed: u64,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<MultiviewRow>, ProtocolError> {
    let family =
        ShapeFamily::from_name(category).ok_or_else(|| ProtocolError::Family(category.into()))?;
    // One RNG stream over all shapes and view counts, as the reference does.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut per_count: Vec<Vec<Option<PointMetrics>>> = vec![Vec::new(); view_counts.len()];
    // The models are loaded once per view count, not once per shape.
    let mappers: Vec<Mapper> = view_counts
        .iter()
        .map(|&n| {
            Mapper::new(
                registry,
                MapSettings {
                    max_views: n,
                    category: Some(category.into()),
                    ..settings.clone()
                },
            )
        })
        .collect::<Result<_, _>>()?;
    for k in 0..shapes {
        let index = HELD_OUT_OFFSET + k as u64;
        let mesh = procedural_shape(family, 0, index);
        let gt_points = sample_surface(&mesh, MULTIVIEW_POINTS, index)?;
        for (c, &n) in view_counts.iter().enumerate() {
            let frames = crate::synth::multiview::render_views(&mesh, category, n, &mut rng)
                .ok_or(ProtocolError::Views {
                    category: category.into(),
                    index,
                })?;
            let seq = Sequence::from_source(
                Box::new(MemorySource::new(
                    format!("{category}-{index}-{n}v"),
                    frames,
                )),
                MissingPose::Skip,
            )?;
            let metrics = match mappers[c].map(&seq, &NoProgress) {
                Ok(result) => match result.objects.first() {
                    Some(o) => {
                        let est = crate::mesh::extract_surface(
                            &o.fit.sdf,
                            MULTIVIEW_ISO,
                            o.fit.state.world_from_object.scale,
                        )
                        .ok()
                        .filter(|m| !m.triangles.is_empty());
                        match est {
                            Some(est) => {
                                let pose = o.fit.state.world_from_object.isometry;
                                let pts: Vec<Point3<f64>> =
                                    sample_surface(&est, MULTIVIEW_POINTS, index + 1)?
                                        .into_iter()
                                        .map(|p| pose * p)
                                        .collect();
                                Some(PointMetrics::compute(
                                    &gt_points,
                                    &pts,
                                    &[],
                                    DistanceScale::Metric,
                                )?)
                            }
                            None => None,
                        }
                    }
                    None => None,
                },
                Err(_) => None,
            };
            per_count[c].push(metrics);
            progress();
        }
    }
    Ok(view_counts
        .iter()
        .zip(per_count)
        .map(|(&views, ms)| {
            let ok: Vec<&PointMetrics> = ms.iter().flatten().collect();
            let n = ok.len().max(1) as f64;
            let mean = |f: &dyn Fn(&PointMetrics) -> f64| ok.iter().map(|m| f(m)).sum::<f64>() / n;
            MultiviewRow {
                views,
                shapes: ms.len(),
                failures: ms.len() - ok.len(),
                accuracy_m: mean(&|m| m.mean_accuracy),
                chamfer_m: mean(&|m| m.symmetric_chamfer),
                precision_1cm: mean(&|m| m.at_1cm.precision),
                recall_1cm: mean(&|m| m.at_1cm.recall),
                fscore_1cm: mean(&|m| m.at_1cm.fscore),
            }
        })
        .collect())
}

/// The multi-view table in Markdown, with the paper's mug numbers beside ours.
pub fn multiview_markdown(category: &str, rows: &[MultiviewRow]) -> String {
    let mut s = format!(
        "| {category} | views | shapes (failed) | P/mm | CD/mm | P1cm/% | R1cm/% | F1cm/% |\n|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        s += &format!(
            "| ours | {} | {} ({}) | {:.3} | {:.3} | {:.2} | {:.2} | {:.2} |\n",
            r.views,
            r.shapes,
            r.failures,
            r.accuracy_m * 1e3,
            r.chamfer_m * 1e3,
            r.precision_1cm * 100.0,
            r.recall_1cm * 100.0,
            r.fscore_1cm * 100.0
        );
        if category == "mug"
            && let Some(p) = PAPER_TABLE_IV.iter().find(|p| p.0 == r.views)
        {
            s += &format!(
                "| paper (ShapeNet mugs) | {} | – | {:.3} | {:.3} | {:.2} | {:.2} | – |\n",
                p.0, p.1, p.2, p.3, p.4
            );
        }
    }
    s
}

/// The scenes of the sequence protocol.
#[derive(Debug, Clone)]
pub struct SequenceProtocol {
    /// Scene seeds (one synthetic tabletop sequence each).
    pub seeds: Vec<u64>,
    /// The scene generator's settings (categories, objects, frames, camera); `seed` is overridden.
    pub scene: crate::synth::scene::SceneSpec,
    /// Points per mesh for the shape metrics.
    pub points: usize,
    /// Keep each scene's sequence and run folder under this folder (`scene-<seed>/sequence`,
    /// `scene-<seed>/map`) instead of a temporary one that is removed.
    pub keep: Option<std::path::PathBuf>,
    /// Map the scenes without their masks (the embedded detector and the objectness classifier decide
    /// what is an object and of which category).
    pub no_masks: bool,
}

impl SequenceProtocol {
    /// The camera of the protocol's scenes: 320×240, f = 262.5 px (a Kinect-like 62° field of view at
    /// half the sensor resolution, as the shipped sample).
    pub fn camera() -> crate::geometry::PinholeCamera {
        crate::geometry::PinholeCamera::new(320, 240, 262.5, 262.5, 159.5, 119.5)
    }

    /// Clutter scenes: `distractors` per scene on the clutter table
    /// ([`crate::synth::scene::CLUTTER_TABLE_M`]), the camera orbiting far enough to see all of it; no
    /// change for 0.
    pub fn with_distractors(mut self, distractors: usize) -> Self {
        self.scene.distractors = distractors;
        if distractors > 0 {
            self.scene.table_size_m = crate::synth::scene::CLUTTER_TABLE_M;
            self.scene.orbit_radius_m = crate::synth::scene::CLUTTER_ORBIT_RADIUS_M;
            self.scene.orbit_height_m = crate::synth::scene::CLUTTER_ORBIT_HEIGHT_M;
        }
        self
    }

    /// The protocol over `scenes` seeds from `first_seed`, with `categories` drawn into the scenes
    /// (`frames` per scene; [`SequenceProtocol::camera`]) and `points` per mesh for the shape metrics.
    pub fn new(
        first_seed: u64,
        scenes: u64,
        categories: Vec<ShapeFamily>,
        frames: usize,
        points: usize,
    ) -> Self {
        Self {
            seeds: (first_seed..first_seed + scenes).collect(),
            scene: crate::synth::scene::SceneSpec {
                categories,
                frames,
                camera: Self::camera(),
                ..Default::default()
            },
            points,
            keep: None,
            no_masks: false,
        }
    }
}

/// The procedural families of the categories in `registry` that have trained VAE weights: what the
/// sequence protocol can draw and map.
pub fn trained_families(registry: &ModelRegistry) -> Vec<ShapeFamily> {
    registry
        .categories()
        .iter()
        .filter(|c| {
            registry
                .config(c)
                .is_ok_and(|config| registry.dir(c).join(&config.vae).is_file())
        })
        .filter_map(|c| ShapeFamily::from_name(c))
        .collect()
}

/// Per scene: the comparison with its ground truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceResult {
    /// Scene seed.
    pub seed: u64,
    /// Comparison (empty when mapping failed).
    pub evaluation: super::scene::SceneEvaluation,
    /// Why mapping failed, if it did.
    pub error: Option<String>,
}

/// Why one scene of the sequence protocol has no map.
#[derive(Debug, thiserror::Error)]
pub enum SceneRunError {
    /// Mapping failed.
    #[error(transparent)]
    Map(#[from] crate::map::MapError),
    /// Writing the run folder failed.
    #[error(transparent)]
    Export(#[from] crate::export::ExportError),
    /// The run folder cannot be created.
    #[error("cannot create {}: {cause}", path.display())]
    Io {
        /// The folder.
        path: std::path::PathBuf,
        /// Cause.
        cause: std::io::Error,
    },
}

/// Maps `seq` and writes its run folder into `run`.
fn map_and_write(
    mapper: &Mapper,
    seq: &Sequence,
    run: &std::path::Path,
    source: &str,
) -> Result<crate::export::SceneFile, SceneRunError> {
    let result = mapper.map(seq, &NoProgress)?;
    std::fs::create_dir_all(run).map_err(|cause| SceneRunError::Io {
        path: run.to_path_buf(),
        cause,
    })?;
    // No scene.mcap: without the recording it would hold the objects only.
    let options = crate::export::ExportOptions { foxglove: false };
    Ok(crate::export::write_map_with(run, &result, None, source, &options)?.0)
}

/// Generates each scene in a temporary folder, maps it with `settings`, and compares with its ground
/// truth. `progress()` after each scene.
pub fn sequences(
    protocol: &SequenceProtocol,
    settings: &MapSettings,
    registry: &ModelRegistry,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<SequenceResult>, ProtocolError> {
    let tmp = protocol.keep.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("sdfest-protocol-{}", std::process::id()))
    });
    let mapper = Mapper::new(registry, settings.clone())?;
    let mut out = Vec::new();
    for &seed in &protocol.seeds {
        let dir = tmp.join(format!("scene-{seed}"));
        let _ = std::fs::remove_dir_all(&dir);
        let spec = crate::synth::scene::SceneSpec {
            seed,
            ..protocol.scene.clone()
        };
        let scene = crate::synth::scene::Scene::generate(&spec)?;
        let folder = dir.join("sequence");
        scene.write(Some(&folder), None, &|_, _| {})?;
        if protocol.no_masks {
            // A recording without masks, as most real ones are.
            for (path, is_dir) in [
                (folder.join("masks"), true),
                (folder.join("detections.jsonl"), false),
            ] {
                let removed = if is_dir {
                    std::fs::remove_dir_all(&path)
                } else {
                    std::fs::remove_file(&path)
                };
                removed.map_err(|cause| crate::io::SequenceError::io("remove", &path, cause))?;
            }
        }
        let gt = crate::records::groundtruth::GroundTruth::read(&folder.join("groundtruth.json"))?;
        let seq = Sequence::open(&folder, &crate::io::ReadOptions::default())?;
        let run = dir.join("map");
        // A scene that fails to map is a recorded outcome of the protocol (its reason in the results),
        // not an error of the protocol.
        let result = map_and_write(&mapper, &seq, &run, &folder.display().to_string());
        let (evaluation, error) = match result {
            Ok(scene_file) => {
                let mut evaluation = super::scene::evaluate_scene(
                    &scene_file,
                    &run,
                    &gt,
                    &folder,
                    protocol.points,
                    seed,
                );
                let (free_space, warnings) =
                    super::free_space::free_space_violations(&scene_file, run.as_path(), &seq)?;
                evaluation.free_space = free_space;
                evaluation.warnings.extend(warnings);
                (evaluation, None)
            }
            Err(e) => {
                let empty = crate::export::SceneFile {
                    schema: crate::export::SCENE_SCHEMA.into(),
                    version: crate::export::SCENE_VERSION,
                    source: String::new(),
                    frames: 0,
                    up: None,
                    support_plane: None,
                    objects: Vec::new(),
                    skipped: Vec::new(),
                    warnings: Vec::new(),
                    timings: Default::default(),
                };
                (
                    super::scene::evaluate_scene(&empty, &run, &gt, &folder, 0, seed),
                    Some(e),
                )
            }
        };
        if protocol.keep.is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        }
        out.push(SequenceResult {
            seed,
            evaluation,
            error: error.map(|e| e.to_string()),
        });
        progress();
    }
    if protocol.keep.is_none() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    Ok(out)
}

/// A matched object's height counts as right within this, metres (the bar for upright objects).
pub const HEIGHT_TOLERANCE_M: f64 = 0.01;

/// The sequence table: per category and over all objects (instance-weighted), the fraction of
/// ground-truth objects meeting each named criterion (misses count as wrong), median errors, and the
/// false positives.
pub fn sequences_markdown(results: &[SequenceResult]) -> String {
    use std::collections::BTreeMap;
    let mut by_cat: BTreeMap<String, super::scene::SceneEvaluation> = BTreeMap::new();
    let mut all = empty_eval();
    for r in results {
        let e = &r.evaluation;
        for m in &e.matched {
            by_cat
                .entry(m.category.clone())
                .or_insert_with(empty_eval)
                .matched
                .push(m.clone());
        }
        for m in &e.missed {
            by_cat
                .entry(m.category.clone())
                .or_insert_with(empty_eval)
                .missed
                .push(m.clone());
        }
        for f in &e.free_space {
            by_cat
                .entry(f.category.clone())
                .or_insert_with(empty_eval)
                .free_space
                .push(f.clone());
        }
        all.matched.extend(e.matched.iter().cloned());
        all.missed.extend(e.missed.iter().cloned());
        all.free_space.extend(e.free_space.iter().cloned());
        all.false_positives
            .extend(e.false_positives.iter().cloned());
    }
    let median = |mut v: Vec<f64>| {
        if v.is_empty() {
            return f64::NAN;
        }
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut s = String::from("| category | objects | found |");
    for (name, _) in super::scene::NAMED_CRITERIA {
        s += &format!(" {name} |");
    }
    s += " median position error (mm) | median orientation error (°) | mean F@1cm | mean CD (mm) | height within 1 cm | free space within 1 cm |\n|---|---|---|";
    s += &"---|".repeat(super::scene::NAMED_CRITERIA.len() + 6);
    s += "\n";
    let mut rows: Vec<(String, &super::scene::SceneEvaluation)> =
        by_cat.iter().map(|(c, e)| (c.clone(), e)).collect();
    rows.push(("all".into(), &all));
    for (name, e) in rows {
        let n = e.matched.len() + e.missed.len();
        s += &format!("| {name} | {n} | {} |", e.matched.len());
        for (_, t) in super::scene::NAMED_CRITERIA {
            s += &format!(" {:.2} |", e.correct_fraction(&t));
        }
        let f: Vec<f64> = e
            .matched
            .iter()
            .filter_map(|m| m.shape.map(|x| x.fscore_1cm))
            .collect();
        let cd: Vec<f64> = e
            .matched
            .iter()
            .filter_map(|m| m.shape.map(|x| x.chamfer_m * 1e3))
            .collect();
        let mean = |v: &[f64], digits: usize| {
            if v.is_empty() {
                "–".to_string()
            } else {
                format!("{:.digits$}", v.iter().sum::<f64>() / v.len() as f64)
            }
        };
        let fraction = |ok: usize, n: usize| {
            if n == 0 {
                "–".to_string()
            } else {
                format!("{:.2}", ok as f64 / n as f64)
            }
        };
        let heights = e
            .matched
            .iter()
            .filter(|m| m.height_error_m.abs() <= HEIGHT_TOLERANCE_M)
            .count();
        let free = e.free_space.iter().filter(|r| r.within_tolerance()).count();
        s += &format!(
            " {:.1} | {:.1} | {} | {} | {} | {} |\n",
            median(e.matched.iter().map(|m| m.position_error_m * 1e3).collect()),
            median(e.matched.iter().map(|m| m.orientation_error_deg).collect()),
            mean(&f, 3),
            mean(&cd, 2),
            fraction(heights, e.matched.len()),
            fraction(free, e.free_space.len()),
        );
    }
    s += &format!(
        "\nfalse positives: {}; scenes that failed to map: {}\n",
        all.false_positives.len(),
        results.iter().filter(|r| r.error.is_some()).count()
    );
    let mut detection = super::scene::DetectionCounts::default();
    for r in results {
        detection.add(&r.evaluation.detection);
    }
    s += &format!(
        "detection regardless of category: precision {:.2} ({} of {} predictions on an object), recall {:.2} ({} of {} objects), category accuracy {:.2} ({} of {})\n",
        detection.precision(),
        detection.found,
        detection.predictions,
        detection.recall(),
        detection.found,
        detection.objects,
        detection.category_accuracy(),
        detection.right_category,
        detection.found,
    );
    let free: Vec<&super::free_space::FreeSpaceRecord> = results
        .iter()
        .flat_map(|r| &r.evaluation.free_space)
        .collect();
    if !free.is_empty() {
        let mut depths: Vec<f64> = free.iter().map(|r| r.violation_m * 1e3).collect();
        s += &format!(
            "fitted objects within {:.0} mm of observed free space: {} / {} (median depth inside free space {:.1} mm, worst {:.1} mm)\n",
            super::free_space::FREE_SPACE_TOLERANCE_M * 1e3,
            free.iter().filter(|r| r.within_tolerance()).count(),
            free.len(),
            median(depths.clone()),
            depths.iter_mut().fold(0.0f64, |a, b| a.max(*b)),
        );
    }
    s
}

fn empty_eval() -> super::scene::SceneEvaluation {
    super::scene::SceneEvaluation {
        matched: Vec::new(),
        missed: Vec::new(),
        false_positives: Vec::new(),
        warnings: Vec::new(),
        free_space: Vec::new(),
        detection: Default::default(),
    }
}
