//! The mapping pipeline (`sdfest map`): a posed RGB-D [`Sequence`] in, fitted objects in the world frame
//! out. Stages: detections per frame (the recording's instance masks, else the embedded support-plane
//! detector), association into tracks, view selection, initialization from the best view, joint multi-view
//! optimization (rayon across tracks), outlier-view rejection and a final refinement.
//!
//! [`map_sequence`] is the library entry point; the CLI adds progress bars and writes the outputs.

pub mod fit_error;
pub mod models;
pub mod object;
pub mod prototype_start;
pub mod schedule;
pub mod views;
pub mod void;

use std::collections::{BTreeMap, HashMap};
use std::time::Instant;

use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;

use crate::classify::{NONE_CLASS, Objectness};
use crate::fit::optimize::{FitSettings, FitView};
use crate::geometry::So3Grid;
use crate::io::{DepthImage, Frame, LabelImage, Sequence, SequenceError};
use crate::records::scene::{SkippedTrack, StageTimings};
use crate::segment::{DetectorSettings, FrameDetections, detect_on_support, from_masks};
use crate::track::{Track, Tracker, TrackerSettings, clean_view_pixels};
pub use models::{CategoryModel, ModelError};

pub use fit_error::TrackFitError;
pub use object::{ObjectFit, ObservedView, fit_track};
pub use schedule::{CoarseToFine, FitSchedule};
pub use views::{ViewCandidate, select_views};

/// Frames read and detected in parallel per batch (then associated in order).
const DETECTION_BATCH: usize = 8;
/// Frames the support plane is estimated from when the recording has masks and `upright` is asked for.
const UP_FRAMES: usize = 3;
/// Observed points within this above the support plane (down to [`SUPPORT_BAND_BELOW_M`] below it) are
/// dropped before fitting, metres.
pub const SUPPORT_CLEARANCE_M: f64 = 0.005;
/// Points down to this far below the support plane still count as the plane's (depth noise), metres.
pub const SUPPORT_BAND_BELOW_M: f64 = 0.03;
/// Smallest number of valid depth pixels of a view that is fitted.
pub const MIN_VIEW_PIXELS: usize = 50;

/// Which view seeds a track (method §5.2 `init_view`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InitView {
    /// The view whose SO(3)-grid probability peaks highest.
    Best,
    /// The first selected view.
    First,
}

/// Which initializer gives the per-view estimates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Initializer {
    /// The category's initialization network where it has one, else the grid search (the default).
    Auto,
    /// The initialization network; a category without one is an error.
    Network,
    /// The training-free grid search against the mean shape.
    GridSearch,
}

/// When the orientation prior "the object stands upright on the support plane, its +y along the plane's
/// normal" is applied. With the prior, rotationally symmetric objects are no longer also tried upside down.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UprightPrior {
    /// Never (`--no-upright`: scenes where objects may lie on their side).
    Off,
    /// For objects resting on the support plane (the default): every object found by the embedded
    /// detector, and a recorded track whose lowest observed points come within [`RESTING_MAX_GAP_M`] of
    /// the plane.
    Resting,
    /// For every object (`--upright`), resting or not.
    Always,
}

/// A track rests on the support plane when the lowest of its observed points (2nd percentile of their
/// height) lies at most this above the plane, metres: points within [`SUPPORT_CLEARANCE_M`] of it are
/// dropped as mask bleed, and an elevated camera sees a resting object's near side down to the table.
pub const RESTING_MAX_GAP_M: f64 = 0.03;
/// Percentile of the observed point heights taken as the track's lowest point (robust to stray points).
const RESTING_PERCENTILE: f64 = 0.02;

/// Settings of the pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct MapSettings {
    /// Embedded detector (frames without masks).
    pub detector: DetectorSettings,
    /// Association.
    pub tracker: TrackerSettings,
    /// Views per track used by the fit (K).
    pub max_views: usize,
    /// Which view seeds the track.
    pub init_view: InitView,
    /// Which initializer gives the per-view estimates.
    pub initializer: Initializer,
    /// Start the fit from the mean shape (latent 0) even when the network predicts a latent (method §5.2
    /// `mean_shape`).
    pub mean_shape: bool,
    /// Use the category's latent prototypes (`category.toml` `prototypes`; ignored with `mean_shape`): a
    /// grid-search track (no predicted latent) starts from the one whose shape best explains the points
    /// of all views, when it beats the mean shape.
    pub prototypes: bool,
    /// With `prototypes` and the coarse-to-fine schedule, a network track on a known support also adds the
    /// prototypes, each aligned at its first orientation hypothesis, to the starts the successive halving
    /// compares (`docs/method.md` §5.8; without a support it lost on the multi-view protocol, so it is not
    /// done there).
    pub prototype_halving: bool,
    /// In recordings with masks, pixels without depth and away from every mask ([`void::void_pixels`])
    /// are free space to the fit as far as their rays go (the sensor saw nothing there, and the masks say
    /// no object is there).
    pub void_free_space: bool,
    /// Multiply the grid probabilities by an upright prior from the support plane's normal (method §5.2
    /// prior, without retraining).
    pub upright: UprightPrior,
    /// Category of detector clusters (else chosen per track by the lowest normalized residual).
    pub category: Option<String>,
    /// Distinct best cells of the seed view taken as orientation hypotheses.
    pub seed_cells: usize,
    /// Hypotheses (after ranking by the mean-shape SDF of all views) refined by a short fit; 1 = the seed
    /// view's best cell only.
    pub hypotheses: usize,
    /// Headings (turns about the object's up axis, evenly spaced) tried per hypothesis for categories
    /// without rotational symmetry; above 1, rotationally symmetric categories are tried upright and
    /// upside down instead.
    pub headings: usize,
    /// Iterations of each hypothesis's short fit (reference schedule).
    pub hypothesis_iterations: usize,
    /// The joint optimization (method §5.2 defaults).
    pub fit: FitSettings,
    /// Views whose inlier fraction after the fit is below this are dropped before the refinement.
    pub min_inlier_fraction: f64,
    /// Iterations of the refinement without the dropped views.
    pub refine_iterations: usize,
    /// How the fit spends its iterations: coarse-to-fine (default) or the reference schedule, whose
    /// counts are `hypothesis_iterations`, `fit.iterations` and `refine_iterations`.
    pub schedule: FitSchedule,
    /// Use every n-th frame.
    pub frame_stride: usize,
    /// Judge tracks without a recorded category with the objectness classifier
    /// (`MODELS/objectness/objectness.safetensors`, when it exists): tracks it calls "none" are skipped,
    /// the others are fitted with its likeliest categories only.
    pub objectness: bool,
}

impl Default for MapSettings {
    fn default() -> Self {
        Self {
            detector: DetectorSettings::default(),
            tracker: TrackerSettings::default(),
            max_views: 8,
            init_view: InitView::Best,
            initializer: Initializer::Auto,
            mean_shape: false,
            prototypes: true,
            prototype_halving: true,
            void_free_space: true,
            upright: UprightPrior::Resting,
            category: None,
            seed_cells: 6,
            hypotheses: 2,
            headings: 4,
            hypothesis_iterations: 30,
            fit: FitSettings::default(),
            min_inlier_fraction: 0.3,
            refine_iterations: 20,
            schedule: FitSchedule::default(),
            frame_stride: 1,
            objectness: true,
        }
    }
}

/// Depth beyond which `sdfest map` ignores what it sees by default (method §5.2: 2 m), metres.
pub const DEFAULT_FAR_FIELD_M: f64 = 2.0;

impl MapSettings {
    /// The settings of `sdfest map` without options: these defaults with the detector's and the
    /// association's far field at [`DEFAULT_FAR_FIELD_M`] (the detector alone defaults to a wider 4 m for
    /// callers that segment whole rooms).
    pub fn command_line() -> Self {
        Self::default().with_far_field(DEFAULT_FAR_FIELD_M)
    }

    /// These settings with depth beyond `far_field_m` (metres) ignored by the detector and the
    /// association.
    pub fn with_far_field(mut self, far_field_m: f64) -> Self {
        self.detector.far_field = far_field_m;
        self.tracker.far_field = far_field_m;
        self
    }

    /// Checks every setting that the pipeline divides by, indexes with or iterates over, naming the field:
    /// counts that must be at least 1, and distances, learning rates, weights and fractions that must be
    /// finite and in range. [`map_sequence`] calls it first.
    pub fn validate(&self) -> Result<(), MapError> {
        let bad =
            |field: &str, reason: String| Err(MapError::Settings(format!("{field}: {reason}")));
        for (field, value) in [
            ("max_views", self.max_views),
            ("seed_cells", self.seed_cells),
            ("hypotheses", self.hypotheses),
            ("headings", self.headings),
            ("frame_stride", self.frame_stride),
            ("tracker.min_views", self.tracker.min_views),
            (
                "tracker.max_points_per_view",
                self.tracker.max_points_per_view,
            ),
            (
                "tracker.max_points_per_track",
                self.tracker.max_points_per_track,
            ),
        ] {
            if value == 0 {
                return bad(field, "must be at least 1".into());
            }
        }
        for (field, value) in [
            ("detector.far_field", self.detector.far_field),
            ("tracker.far_field", self.tracker.far_field),
            ("tracker.gate_distance", self.tracker.gate_distance),
            ("tracker.overlap_radius", self.tracker.overlap_radius),
            ("fit.threshold", self.fit.threshold),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return bad(field, format!("{value} must be a positive finite number"));
            }
        }
        for (field, value) in [
            ("fit.lr_position", self.fit.lr_position),
            ("fit.lr_orientation", self.fit.lr_orientation),
            ("fit.lr_scale", self.fit.lr_scale),
            ("fit.lr_latent", self.fit.lr_latent),
            ("fit.depth_weight", self.fit.depth_weight),
            ("fit.sdf_weight", self.fit.sdf_weight),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(field, format!("{value} must be a finite number ≥ 0"));
            }
        }
        if !(0.0..=1.0).contains(&self.min_inlier_fraction) {
            return bad(
                "min_inlier_fraction",
                format!("{} must be in [0, 1]", self.min_inlier_fraction),
            );
        }
        if self.category.as_deref().is_some_and(str::is_empty) {
            return bad("category", "is empty".into());
        }
        Ok(())
    }
}

/// Progress reports of the pipeline (the CLI draws bars; the default does nothing).
pub trait MapProgress: Sync {
    /// A stage starts with `total` steps.
    fn start(&self, _stage: &'static str, _total: u64) {}
    /// One step of the current stage is done.
    fn step(&self) {}
    /// The current stage is done.
    fn finish(&self) {}
}

/// Reports nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProgress;
impl MapProgress for NoProgress {}

/// Why a run produced no map.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// Reading the recording failed.
    #[error(transparent)]
    Sequence(#[from] SequenceError),
    /// No frame can be placed in the world.
    #[error(
        "{path}: none of its {frames} frames has a camera pose (a single frame without a pose is mapped in its camera frame; a sequence needs poses)"
    )]
    NoPoses {
        /// The recording.
        path: String,
        /// Frames in it.
        frames: usize,
    },
    /// No frame has valid depth.
    #[error("{path}: no frame has valid depth")]
    NoDepth {
        /// The recording.
        path: String,
    },
    /// Nothing was found.
    #[error("{path}: no object found in {frames} frames ({detail})")]
    NoObjects {
        /// The recording.
        path: String,
        /// Frames read.
        frames: usize,
        /// What the stages saw.
        detail: String,
    },
    /// No category model can be loaded.
    #[error("no usable category model: {0}")]
    NoModels(String),
    /// The models folder has an objectness classifier that cannot be loaded.
    #[error(transparent)]
    Objectness(#[from] crate::classify::ObjectnessError),
    /// A requested category cannot be loaded.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Invalid settings.
    #[error("invalid setting: {0}")]
    Settings(String),
}

/// One fitted object.
#[derive(Debug, Clone)]
pub struct MappedObject {
    /// Track id.
    pub track_id: usize,
    /// Category.
    pub category: String,
    /// The fit.
    pub fit: ObjectFit,
    /// Normalized residual of every category tried, when the category was chosen by fitting.
    pub category_residuals: Vec<(String, f64)>,
    /// The objectness classifier's probability per class, when it judged the track.
    pub class_probabilities: Option<BTreeMap<String, f64>>,
    /// Density of the category for the exported mass, kg/m³.
    pub density_kg_m3: f64,
    /// Distance from the fitted mesh's lowest point to the support plane (negative: below it), metres, for
    /// objects fitted as resting on it; `None` otherwise.
    pub support_gap_m: Option<f64>,
    /// Per view fitted: frame and the row-major pixel indices of the object's cleaned mask.
    pub observed: Vec<(usize, Vec<u32>)>,
}

/// What a run found.
#[derive(Debug, Clone)]
pub struct MapResult {
    /// Fitted objects, by track id.
    pub objects: Vec<MappedObject>,
    /// Surface threshold of the renderer the fit used (normalized SDF units), for drawing the fit as it
    /// was optimized.
    pub fit_threshold: f64,
    /// Tracks that produced no object.
    pub skipped: Vec<SkippedTrack>,
    /// Tracks after association.
    pub tracks: usize,
    /// The support plane in the world (unit normal pointing up), when one was found.
    pub support: Option<crate::segment::Plane>,
    /// Frames used.
    pub frames: usize,
    /// Time per stage.
    pub timings: StageTimings,
    /// Things a user should know (frames without a plane, unknown categories, ...).
    pub warnings: Vec<String>,
}

/// A decoded frame, its detections (or why there are none) and its void pixels ([`void::void_pixels`],
/// recorded masks only).
type DetectedFrame = (Frame, Result<FrameDetections, String>, Option<Vec<bool>>);

/// What the detection stage keeps of a frame.
struct KeptFrame {
    world_from_camera: Isometry3<f64>,
    labels: LabelImage,
    /// [`void::void_pixels`] of a frame with recorded masks (with [`MapSettings::void_free_space`]).
    void: Option<Vec<bool>>,
}

/// Detections of one frame: the recording's masks if it has them, else the embedded detector.
fn detect(frame: &Frame, settings: &DetectorSettings) -> Result<FrameDetections, String> {
    if frame.masks.is_some() {
        return from_masks(frame).ok_or_else(|| "masks without instances".to_string());
    }
    detect_on_support(frame, settings).map_err(|e| e.to_string())
}

/// Maps a sequence with the category models of `registry` (loads them first: to map several recordings,
/// make a [`Mapper`] once and call [`Mapper::map`]).
pub fn map_sequence(
    sequence: &Sequence,
    registry: &crate::shape::registry::ModelRegistry,
    settings: &MapSettings,
    progress: &dyn MapProgress,
) -> Result<MapResult, MapError> {
    Mapper::new(registry, settings.clone())?.map(sequence, progress)
}

/// The mapping pipeline with its settings and the category models loaded once, for mapping many
/// recordings (an evaluation protocol, a batch of scans) without reloading the networks each time.
#[derive(Debug)]
pub struct Mapper {
    settings: MapSettings,
    models: BTreeMap<String, CategoryModel>,
    /// The objectness classifier, when the models folder has one and the settings use it.
    objectness: Option<std::sync::Mutex<Objectness>>,
    /// Categories of the registry whose models did not load (reported with every result).
    model_warnings: Vec<String>,
}

impl Mapper {
    /// Validates `settings` and loads the models: the one category of `settings.category`, which must
    /// load, or every category of `registry` that does (the others are reported in each result's
    /// warnings).
    pub fn new(
        registry: &crate::shape::registry::ModelRegistry,
        settings: MapSettings,
    ) -> Result<Self, MapError> {
        settings.validate()?;
        let needed: Vec<String> = match &settings.category {
            Some(c) => vec![c.clone()],
            None => registry.categories(),
        };
        let mut models = BTreeMap::new();
        let mut model_warnings = Vec::new();
        for name in &needed {
            match CategoryModel::load(registry, name) {
                Ok(m) => {
                    models.insert(name.clone(), m);
                }
                // A category fixed by the user must load.
                Err(e) if settings.category.is_some() => return Err(e.into()),
                Err(e) => model_warnings.push(format!("category model not used: {e}")),
            }
        }
        if models.is_empty() {
            return Err(MapError::NoModels(format!(
                "none of [{}] in {} loads",
                needed.join(", "),
                registry.root().display()
            )));
        }
        let path = registry
            .root()
            .join(crate::classify::OBJECTNESS_DIR)
            .join(crate::classify::OBJECTNESS_WEIGHTS);
        let objectness = if settings.objectness && path.is_file() {
            Some(std::sync::Mutex::new(Objectness::load(&path)?))
        } else {
            None
        };
        Ok(Self {
            settings,
            models,
            model_warnings,
            objectness,
        })
    }

    /// The settings every [`Mapper::map`] uses.
    pub fn settings(&self) -> &MapSettings {
        &self.settings
    }

    /// The categories whose models are loaded.
    pub fn categories(&self) -> impl Iterator<Item = &str> {
        self.models.keys().map(String::as_str)
    }

    /// Maps one recording: detections, tracks, initialization and the joint fit of every object, in the
    /// recording's world frame.
    pub fn map(
        &self,
        sequence: &Sequence,
        progress: &dyn MapProgress,
    ) -> Result<MapResult, MapError> {
        map_with_models(
            sequence,
            &self.models,
            self.objectness.as_ref(),
            &self.model_warnings,
            &self.settings,
            progress,
        )
    }
}

fn map_with_models(
    sequence: &Sequence,
    models: &BTreeMap<String, CategoryModel>,
    objectness: Option<&std::sync::Mutex<Objectness>>,
    model_warnings: &[String],
    settings: &MapSettings,
    progress: &dyn MapProgress,
) -> Result<MapResult, MapError> {
    let mut warnings = sequence.warnings();
    let (frames, identity_world) = posed_frames(sequence, settings, &mut warnings)?;
    // Stage 1: detections per frame (parallel), association in frame order.
    let Detected {
        tracks,
        kept,
        planes,
        detect_s,
        track_s,
    } = detect_and_track(
        sequence,
        &frames,
        identity_world,
        settings,
        progress,
        &mut warnings,
    )?;
    let support = average_plane(&planes);
    if support.is_none() && settings.upright == UprightPrior::Always {
        warnings.push("no support plane found: the upright prior is not applied".into());
    }
    let up = match settings.upright {
        UprightPrior::Off => None,
        _ => support.map(|p| p.normal),
    };

    // Stage 2: the models, loaded by the Mapper.
    warnings.extend(model_warnings.iter().cloned());

    let t_fit = Instant::now();
    let (objects, skipped) = fit_tracks(
        sequence,
        &tracks,
        &kept,
        (models, objectness),
        (up, support.as_ref()),
        settings,
        progress,
    )?;
    let fit_total = t_fit.elapsed().as_secs_f64();
    // Split the fit stage's wall time by the objects' own init/fit shares.
    let (init_sum, fit_sum) = objects.iter().fold((0.0, 0.0), |a, o| {
        (a.0 + o.fit.timings.init_s, a.1 + o.fit.timings.fit_s)
    });
    let init_share = if init_sum + fit_sum > 0.0 {
        init_sum / (init_sum + fit_sum)
    } else {
        0.0
    };
    Ok(MapResult {
        objects,
        fit_threshold: settings.fit.threshold,
        skipped,
        tracks: tracks.len(),
        support,
        frames: frames.len(),
        timings: StageTimings {
            detect_s,
            track_s,
            init_s: fit_total * init_share,
            fit_s: fit_total * (1.0 - init_share),
            export_s: 0.0,
        },
        warnings,
    })
}

/// The frames to map (posed ones, after the stride) and whether a lone unposed frame defines the world;
/// frames without a pose are counted in `warnings`.
fn posed_frames(
    sequence: &Sequence,
    settings: &MapSettings,
    warnings: &mut Vec<String>,
) -> Result<(Vec<usize>, bool), MapError> {
    let path = sequence.info().path.display().to_string();
    let posed = (0..sequence.len())
        .filter(|&i| sequence.meta(i).is_some_and(|m| m.has_pose))
        .count();
    // A single unposed frame (one RGB-D pair) is mapped in its own camera frame.
    let identity_world = posed == 0 && sequence.len() == 1;
    if posed == 0 && !identity_world {
        return Err(MapError::NoPoses {
            path,
            frames: sequence.len(),
        });
    }
    if identity_world {
        warnings.push("the recording has no camera pose: its one frame defines the world".into());
    } else if posed < sequence.len() {
        let unposed: Vec<usize> = (0..sequence.len())
            .filter(|&i| !sequence.meta(i).is_some_and(|m| m.has_pose))
            .collect();
        warnings.push(format!(
            "{} of {} frames have no camera pose and were skipped (frames {}; --require-poses makes this an error)",
            unposed.len(),
            sequence.len(),
            crate::io::first_frames(&unposed)
        ));
    }
    let frames: Vec<usize> = (0..sequence.len())
        .step_by(settings.frame_stride)
        .filter(|&i| identity_world || sequence.meta(i).is_some_and(|m| m.has_pose))
        .collect();

    Ok((frames, identity_world))
}

/// What the detection stage hands to the fit.
struct Detected {
    /// Object tracks.
    tracks: Vec<Track>,
    /// Pose and labels of every frame with detections, by frame index.
    kept: HashMap<usize, KeptFrame>,
    /// Support planes seen, world frame (normal up).
    planes: Vec<crate::segment::Plane>,
    /// Detection time (without association), seconds.
    detect_s: f64,
    /// Association time, seconds.
    track_s: f64,
}

/// Detections of every frame (recorded masks, or the embedded detector), associated into tracks in frame
/// order; the support planes seen; frames without detections counted in `warnings`.
fn detect_and_track(
    sequence: &Sequence,
    frames: &[usize],
    identity_world: bool,
    settings: &MapSettings,
    progress: &dyn MapProgress,
    warnings: &mut Vec<String>,
) -> Result<Detected, MapError> {
    let path = sequence.info().path.display().to_string();
    // A lone unposed frame was taken by a hand-held or mounted camera held roughly upright: the support
    // is a plane facing image-up, not a wall behind the objects.
    let detector = DetectorSettings {
        up_hint: settings
            .detector
            .up_hint
            .or(identity_world.then(|| -Vector3::y())),
        ..settings.detector
    };
    let t0 = Instant::now();
    let mut track_s = 0.0;
    progress.start("detect", frames.len() as u64);
    // A recording shorter than the track-length filter keeps what every frame sees.
    let tracker_settings = TrackerSettings {
        min_views: settings.tracker.min_views.min(frames.len()).max(1),
        ..settings.tracker
    };
    let mut tracker = Tracker::new(tracker_settings);
    let mut kept: HashMap<usize, KeptFrame> = HashMap::new();
    // Support planes seen, world frame (normal toward the camera = up).
    let mut planes: Vec<crate::segment::Plane> = Vec::new();
    let (mut with_depth, mut detections, mut failures) = (0usize, 0usize, Vec::new());
    // Detections whose label does not occur in their frame's mask: nothing to fit, so counted.
    let mut absent_labels: Vec<String> = Vec::new();
    for batch in frames.chunks(DETECTION_BATCH) {
        let results: Vec<Result<DetectedFrame, SequenceError>> = batch
            .par_iter()
            .map(|&i| {
                let mut frame = sequence.frame(i)?;
                if identity_world {
                    frame.world_from_camera = Some(Isometry3::identity());
                }
                let dets = detect(&frame, &detector);
                let void = match &dets {
                    Ok(d) if settings.void_free_space && frame.masks.is_some() => Some(
                        void::void_pixels(&frame.depth, &d.labels, void::VOID_CLEARANCE_PX),
                    ),
                    _ => None,
                };
                progress.step();
                Ok((frame, dets, void))
            })
            .collect();
        for r in results {
            let (frame, dets, void) = r?;
            let Some(world_from_camera) = frame.world_from_camera else {
                continue;
            };
            absent_labels.extend(labels_absent_from_mask(&frame));
            if frame.depth.valid_count() > 0 {
                with_depth += 1;
            }
            match dets {
                Ok(d) => {
                    if let Some(plane) = &d.support_plane {
                        planes.push(plane_to_world(plane, &world_from_camera));
                    }
                    detections += d.detections.len();
                    let t = Instant::now();
                    tracker.push(&frame, &d);
                    track_s += t.elapsed().as_secs_f64();
                    kept.insert(
                        frame.index,
                        KeptFrame {
                            world_from_camera,
                            labels: d.labels,
                            void,
                        },
                    );
                }
                Err(reason) => failures.push((frame.index, reason)),
            }
            // Recordings with masks: the plane from a few frames, for the upright prior and the export.
            // Only the background is searched: a large flat side of an object is not a support.
            if planes.len() < UP_FRAMES
                && let Some(plane) = background_support(&frame, &detector)
            {
                planes.push(plane_to_world(&plane, &world_from_camera));
            }
        }
    }
    progress.finish();
    if with_depth == 0 {
        return Err(MapError::NoDepth { path });
    }
    warnings.extend(detection_warnings(&absent_labels, &failures, frames.len()));
    let t = Instant::now();
    let tracks = tracker.finish();
    track_s += t.elapsed().as_secs_f64();
    let detect_s = t0.elapsed().as_secs_f64() - track_s;
    if tracks.is_empty() {
        return Err(MapError::NoObjects {
            path,
            frames: frames.len(),
            detail: format!(
                "{detections} detections, none seen in {} or more frames",
                tracker_settings.min_views
            ),
        });
    }
    Ok(Detected {
        tracks,
        kept,
        planes,
        detect_s,
        track_s,
    })
}

/// The support plane of a frame with recorded masks (camera frame), searched in its background only: a
/// large flat side of an object is not a support. `None` without masks or without a plane.
fn background_support(frame: &Frame, detector: &DetectorSettings) -> Option<crate::segment::Plane> {
    let masks = frame.masks.as_ref()?;
    let mut background = frame.clone();
    background.masks = None;
    for (d, l) in background.depth.data.iter_mut().zip(&masks.labels.data) {
        if *l != 0 {
            *d = 0.0;
        }
    }
    detect_on_support(&background, detector).ok()?.support_plane
}

/// The detections of a frame whose label does not occur in its mask ("frame F label L"), to be counted.
fn labels_absent_from_mask(frame: &Frame) -> Vec<String> {
    let Some(m) = &frame.masks else {
        return Vec::new();
    };
    let present = m.labels.labels();
    m.instances
        .iter()
        .filter(|i| !present.contains(&i.label))
        .map(|i| format!("frame {} label {}", frame.index, i.label))
        .collect()
}

/// The counted warnings of the detection stage: detections without mask pixels, frames without detections.
fn detection_warnings(
    absent_labels: &[String],
    failures: &[(usize, String)],
    frames: usize,
) -> Vec<String> {
    let mut warnings = Vec::new();
    if !absent_labels.is_empty() {
        warnings.push(format!(
            "{} detection(s) name a label that does not occur in their frame's mask ({}): ignored",
            absent_labels.len(),
            crate::io::first_frames(absent_labels)
        ));
    }
    if let Some((frame, reason)) = failures.first() {
        warnings.push(format!(
            "{} of {frames} frames gave no detections (first: frame {frame}: {reason})",
            failures.len(),
        ));
    }
    warnings
}

/// Stage 3: views per track, then the fit of each (rayon across tracks). Returns the fitted objects and
/// the tracks left out with their reason.
#[allow(clippy::type_complexity)]
fn fit_tracks(
    sequence: &Sequence,
    tracks: &[Track],
    kept: &HashMap<usize, KeptFrame>,
    (models, objectness): (
        &BTreeMap<String, CategoryModel>,
        Option<&std::sync::Mutex<Objectness>>,
    ),
    (up, support): (Option<Vector3<f64>>, Option<&crate::segment::Plane>),
    settings: &MapSettings,
    progress: &dyn MapProgress,
) -> Result<(Vec<MappedObject>, Vec<SkippedTrack>), MapError> {
    let grid = So3Grid::new(1).map_err(|e| MapError::Settings(e.to_string()))?;
    let selections: Vec<Vec<(usize, Vec<u16>)>> = tracks
        .iter()
        .map(|t| select_track_views(t, kept, settings.max_views))
        .collect();
    let mut needed_frames: Vec<usize> = selections.iter().flatten().map(|v| v.0).collect();
    needed_frames.sort_unstable();
    needed_frames.dedup();
    let depths: HashMap<usize, (DepthImage, crate::geometry::PinholeCamera)> = needed_frames
        .par_iter()
        .map(|&i| sequence.frame(i).map(|f| (i, (f.depth, f.camera))))
        .collect::<Result<_, _>>()?;
    progress.start("fit", tracks.len() as u64);
    let outcomes: Vec<Result<MappedObject, SkippedTrack>> = tracks
        .par_iter()
        .zip(&selections)
        .map(|(track, selection)| {
            let r = fit_one(
                track,
                selection,
                kept,
                &depths,
                (models, objectness),
                (up, support),
                &grid,
                settings,
            );
            progress.step();
            r
        })
        .collect();
    progress.finish();
    let (mut objects, mut skipped) = (Vec::new(), Vec::new());
    for o in outcomes {
        match o {
            Ok(m) => objects.push(m),
            Err(s) => skipped.push(s),
        }
    }
    Ok((objects, skipped))
}

/// A track without a recorded category is an object when the objectness classifier gives "not none" at
/// least this probability.
pub const MIN_OBJECT_PROBABILITY: f64 = 0.5;
/// Categories whose probability is at least this share of the likeliest one's are fitted (and the lowest
/// residual among them wins)…
pub const CANDIDATE_SHARE: f64 = 0.5;
/// …at most this many.
pub const MAX_CANDIDATES: usize = 2;

/// Class probabilities of a track from its fit views (support frame of each view's camera).
fn judge_objectness(
    net: &std::sync::Mutex<Objectness>,
    views: &[ObservedView],
    plane: &crate::segment::Plane,
    track: usize,
) -> Result<[f64; 7], String> {
    let sets: Vec<Vec<[f32; 3]>> = views
        .iter()
        .filter_map(|v| {
            let up_camera = v.world_from_camera.rotation.inverse() * plane.normal;
            crate::classify::support_frame(&v.fit.points, &up_camera)
        })
        .collect();
    let mut net = net
        .lock()
        .map_err(|_| "classifier lock poisoned".to_string())?;
    let per_view = net
        .classify_views(&sets, track as u64)
        .map_err(|e| e.to_string())?;
    crate::classify::mean_probabilities(&per_view).ok_or_else(|| "no view with points".into())
}

/// The categories to fit, likeliest first: within [`CANDIDATE_SHARE`] of the best, at most
/// [`MAX_CANDIDATES`], with a model.
fn likely_categories<'a>(
    probabilities: &[f64; 7],
    models: &'a BTreeMap<String, CategoryModel>,
) -> Vec<&'a CategoryModel> {
    let mut order: Vec<usize> = (0..NONE_CLASS).collect();
    order.sort_by(|&a, &b| probabilities[b].total_cmp(&probabilities[a]));
    let best = probabilities[order[0]];
    order
        .into_iter()
        .filter(|&c| probabilities[c] >= CANDIDATE_SHARE * best)
        .filter_map(|c| models.get(crate::classify::CLASSES[c]))
        .take(MAX_CANDIDATES)
        .collect()
}

/// A category explains a detector cluster only if its fitted SDF cube side lies within this many prior
/// standard deviations of the category's mean.
pub const SIZE_GATE_SIGMAS: f64 = 4.0;
/// ... and its normalized residual is at most this, when the residual alone tells objects from clutter
/// (`--no-objectness`, or no classifier or support plane: synthetic objects fit at 0.1–0.3 before the
/// free-space term, 0.2–0.55 with it).
pub const MAX_DETECTOR_RESIDUAL: f64 = 0.6;
/// ... or at most this, when the objectness classifier called the track an object first. A detector cluster
/// covers less of its object than a recorded mask (the rim of the support band, a lid cut from its
/// base in some views), so a right fit explains less of the view; the classifier has already rejected the
/// clutter that the tighter gate is for. Chosen on the development clutter scenes (seeds 2000–2009): there
/// every cluster whose fit fell between 0.6 and 1.0 was a real object of the fitted category.
pub const MAX_CLASSIFIED_RESIDUAL: f64 = 1.0;

/// The lowest point of an object fitted to a detector cluster lies at most this far above the support, metres.
/// Far more than a right fit's gap (the support term holds the shipped sample's objects within 1 mm; a poor
/// fit of a can floats 3–5 cm), far less than the seat of a chair over the floor (0.36 m in the living-room
/// sample).
pub const MAX_DETECTOR_FLOAT_M: f64 = 0.1;

fn plausible(
    fit: &ObjectFit,
    config: &crate::shape::registry::CategoryConfig,
    max_residual: f64,
) -> bool {
    let side = 2.0 * fit.state.world_from_object.scale;
    (side - config.extent_mean_m).abs() <= SIZE_GATE_SIGMAS * config.extent_std_m
        && fit.normalized_residual <= max_residual
}

/// Whether the views' observed points (world frame) come down to the support plane: the 2nd percentile
/// of their heights above it lies within [`RESTING_MAX_GAP_M`] (and not below the plane's noise band).
fn rests_on(views: &[ObservedView], plane: &crate::segment::Plane) -> bool {
    height_percentile(views.iter().map(|v| &v.fit), plane, RESTING_PERCENTILE)
        .is_some_and(|lowest| (-SUPPORT_BAND_BELOW_M..=RESTING_MAX_GAP_M).contains(&lowest))
}

/// The `q` quantile (0–1) of the heights above `plane` of the views' observed points, metres; `None`
/// without points.
pub(super) fn height_percentile<'a>(
    views: impl Iterator<Item = &'a FitView>,
    plane: &crate::segment::Plane,
    q: f64,
) -> Option<f64> {
    let mut heights: Vec<f64> = views
        .flat_map(|v| {
            let world_from_camera = v.camera_from_world.inverse();
            v.points
                .iter()
                .map(move |p| plane.distance(&(world_from_camera * p)))
        })
        .collect();
    if heights.is_empty() {
        return None;
    }
    let k = ((heights.len() - 1) as f64 * q).round() as usize;
    Some(*heights.select_nth_unstable_by(k, f64::total_cmp).1)
}

/// Height of the mesh's lowest vertex above the plane, metres (negative: below it).
fn support_gap(fit: &ObjectFit, plane: &crate::segment::Plane) -> Option<f64> {
    let pose = fit.state.world_from_object.isometry;
    let lowest = fit
        .mesh
        .vertices
        .iter()
        .map(|p| plane.distance(&(pose * p)))
        .fold(f64::INFINITY, f64::min);
    lowest.is_finite().then_some(lowest)
}

fn plane_to_world(
    plane: &crate::segment::Plane,
    world_from_camera: &Isometry3<f64>,
) -> crate::segment::Plane {
    let normal = world_from_camera.rotation * plane.normal;
    let point = world_from_camera * nalgebra::Point3::from(plane.normal * plane.offset);
    crate::segment::Plane {
        normal,
        offset: normal.dot(&point.coords),
    }
}

/// Planes from two frames are the same support if their normals agree within this angle…
const PLANE_AGREE_DEG: f64 = 10.0;
/// …and their offsets within this distance, metres.
const PLANE_AGREE_M: f64 = 0.03;

/// The support plane seen from several frames: the per-frame plane that agrees with the most others (the
/// detector may pick a different plane in some frames), averaged over those that agree with it (normals
/// summed, median offset).
fn average_plane(planes: &[crate::segment::Plane]) -> Option<crate::segment::Plane> {
    let cos = PLANE_AGREE_DEG.to_radians().cos();
    let agree = |a: &crate::segment::Plane, b: &crate::segment::Plane| {
        a.normal.dot(&b.normal) >= cos && (a.offset - b.offset).abs() <= PLANE_AGREE_M
    };
    let best = planes
        .iter()
        .max_by_key(|p| planes.iter().filter(|q| agree(p, q)).count())?;
    let members: Vec<&crate::segment::Plane> = planes.iter().filter(|q| agree(best, q)).collect();
    let normal = members
        .iter()
        .map(|p| p.normal)
        .sum::<Vector3<f64>>()
        .try_normalize(1e-9)?;
    let mut offsets: Vec<f64> = members.iter().map(|p| p.offset).collect();
    offsets.sort_by(f64::total_cmp);
    Some(crate::segment::Plane {
        normal,
        offset: offsets[offsets.len() / 2],
    })
}

/// Up to `k` views of a track (frame, its labels), diverse in direction and large in area.
fn select_track_views(
    track: &Track,
    kept: &HashMap<usize, KeptFrame>,
    k: usize,
) -> Vec<(usize, Vec<u16>)> {
    // A merged track can have two detections in one frame: the view is their union.
    let mut by_frame: BTreeMap<usize, (Vec<u16>, usize)> = BTreeMap::new();
    for v in &track.views {
        let e = by_frame.entry(v.frame).or_default();
        e.0.push(v.label);
        e.1 += v.pixels;
    }
    let centroid = track.centroid();
    let frames: Vec<(usize, Vec<u16>, usize)> = by_frame
        .into_iter()
        .filter(|(f, _)| kept.contains_key(f))
        .map(|(f, (l, p))| (f, l, p))
        .collect();
    let candidates: Vec<ViewCandidate> = frames
        .iter()
        .map(|(f, _, p)| {
            let eye = kept[f].world_from_camera.translation.vector;
            ViewCandidate {
                frame: *f,
                direction: (eye - centroid.coords)
                    .try_normalize(1e-9)
                    .unwrap_or_else(Vector3::z),
                pixels: *p,
            }
        })
        .collect();
    let mut picked = select_views(&candidates, k);
    picked.sort_unstable();
    picked
        .into_iter()
        .map(|i| (frames[i].0, frames[i].1.clone()))
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn fit_one(
    track: &Track,
    selection: &[(usize, Vec<u16>)],
    kept: &HashMap<usize, KeptFrame>,
    depths: &HashMap<usize, (DepthImage, crate::geometry::PinholeCamera)>,
    (models, objectness): (
        &BTreeMap<String, CategoryModel>,
        Option<&std::sync::Mutex<Objectness>>,
    ),
    (up, support): (Option<Vector3<f64>>, Option<&crate::segment::Plane>),
    grid: &So3Grid,
    settings: &MapSettings,
) -> Result<MappedObject, SkippedTrack> {
    let mut class_probabilities: Option<BTreeMap<String, f64>> = None;
    let skip = |reason: String, probabilities: &Option<BTreeMap<String, f64>>| SkippedTrack {
        track_id: track.id,
        category: track.category.clone(),
        reason,
        class_probabilities: probabilities.clone(),
        centroid_m: Some(track.centroid().coords.into()),
    };
    let views = observed_views(selection, kept, depths, support, settings);
    if views.is_empty() {
        return Err(skip(
            format!("no view with at least {MIN_VIEW_PIXELS} valid depth pixels"),
            &None,
        ));
    }
    let candidates: Vec<&CategoryModel> = match (&track.category, &settings.category) {
        (Some(c), _) | (None, Some(c)) => match models.get(c) {
            Some(m) => vec![m],
            None => {
                return Err(skip(
                    format!(
                        "no model for category '{c}' (available: {})",
                        models.keys().cloned().collect::<Vec<_>>().join(", ")
                    ),
                    &None,
                ));
            }
        },
        (None, None) => match (objectness, support) {
            (Some(net), Some(plane)) => {
                let probabilities = judge_objectness(net, &views, plane, track.id)
                    .map_err(|e| skip(format!("objectness classifier failed: {e}"), &None))?;
                let named: BTreeMap<String, f64> = crate::classify::CLASSES
                    .iter()
                    .zip(probabilities)
                    .map(|(c, p)| (c.to_string(), p))
                    .collect();
                class_probabilities = Some(named);
                let object = 1.0 - probabilities[NONE_CLASS];
                if object < MIN_OBJECT_PROBABILITY {
                    return Err(skip(
                        format!(
                            "not an object: the objectness classifier gives it {:.2} (none {:.2}, at least {MIN_OBJECT_PROBABILITY} needed)",
                            object, probabilities[NONE_CLASS]
                        ),
                        &class_probabilities,
                    ));
                }
                let chosen = likely_categories(&probabilities, models);
                if chosen.is_empty() {
                    return Err(skip(
                        "its likeliest categories have no model".into(),
                        &class_probabilities,
                    ));
                }
                chosen
            }
            _ => models.values().collect(),
        },
    };
    // Detector clusters stand on the support plane by construction; recorded tracks when their points
    // come down to it.
    let resting = support.filter(|plane| track.category.is_none() || rests_on(&views, plane));
    let up = match settings.upright {
        UprightPrior::Always => up,
        UprightPrior::Resting if resting.is_some() => up,
        _ => None,
    };
    let mut best: Option<(String, f64, ObjectFit)> = None;
    let mut tried = Vec::new();
    let mut reasons = Vec::new();
    let chosen_by_fit = candidates.len() > 1 || track.category.is_none();
    let max_residual = if class_probabilities.is_some() {
        MAX_CLASSIFIED_RESIDUAL
    } else {
        MAX_DETECTOR_RESIDUAL
    };
    for model in candidates {
        match fit_track(model, &views, up, resting, grid, settings) {
            // A detector cluster is only an object of a category that explains it at a plausible size.
            Ok(fit) if chosen_by_fit && !plausible(&fit, &model.config, max_residual) => {
                reasons.push(format!(
                    "{}: implausible fit (size {:.3} m vs prior {:.3} ± {:.3} m, normalized residual {:.2})",
                    model.config.name,
                    2.0 * fit.state.world_from_object.scale,
                    model.config.extent_mean_m,
                    model.config.extent_std_m,
                    fit.normalized_residual
                ));
            }
            // A detector cluster stands on the support, so must its object: a fit that floats above it
            // explains only the top of something taller (a chair's seat over the floor).
            // (A track without a category is taken for a detector cluster, as `resting` above does.)
            Ok(fit)
                if let Some(gap) = resting
                    .and_then(|plane| support_gap(&fit, plane))
                    .filter(|gap| track.category.is_none() && *gap > MAX_DETECTOR_FLOAT_M) =>
            {
                reasons.push(format!(
                    "{}: the fit floats {gap:.3} m above the support it stands on (at most {MAX_DETECTOR_FLOAT_M} m)",
                    model.config.name,
                ));
            }
            Ok(fit) => {
                tried.push((model.config.name.clone(), fit.normalized_residual));
                if best
                    .as_ref()
                    .is_none_or(|b| fit.normalized_residual < b.2.normalized_residual)
                {
                    best = Some((model.config.name.clone(), model.config.density_kg_m3, fit));
                }
            }
            Err(reason) => reasons.push(format!("{}: {reason}", model.config.name)),
        }
    }
    let Some((category, density_kg_m3, fit)) = best else {
        return Err(skip(reasons.join("; "), &class_probabilities));
    };
    let support_gap_m = resting.and_then(|plane| support_gap(&fit, plane));
    Ok(MappedObject {
        track_id: track.id,
        category,
        fit,
        category_residuals: if tried.len() > 1 { tried } else { Vec::new() },
        class_probabilities,
        density_kg_m3,
        support_gap_m,
        observed: views
            .iter()
            .map(|v| {
                let mask = v
                    .fit
                    .depth
                    .data
                    .iter()
                    .enumerate()
                    .filter(|(_, d)| **d > 0.0)
                    .map(|(i, _)| i as u32)
                    .collect();
                (v.frame, mask)
            })
            .collect(),
    })
}

/// The track's selected views as fit inputs: each view's mask pixels with clean depth, minus the points on
/// or just below the support plane (mask edges bleed onto the table); views with fewer than
/// [`MIN_VIEW_PIXELS`] left are dropped.
fn observed_views(
    selection: &[(usize, Vec<u16>)],
    kept: &HashMap<usize, KeptFrame>,
    depths: &HashMap<usize, (DepthImage, crate::geometry::PinholeCamera)>,
    support: Option<&crate::segment::Plane>,
    settings: &MapSettings,
) -> Vec<ObservedView> {
    let mut views = Vec::new();
    for (frame, labels) in selection {
        let (Some(k), Some((depth, camera))) = (kept.get(frame), depths.get(frame)) else {
            continue;
        };
        let mut pixels = clean_view_pixels(depth, &k.labels, labels, &settings.tracker);
        // Mask edges bleed onto the table: points on or below the support plane are not the object's.
        if let Some(plane) = support {
            let w = depth.width;
            pixels.retain(|&(i, d)| {
                let p = k.world_from_camera * camera.backproject((i % w) as f64, (i / w) as f64, d);
                // Far below the plane is another support (a shelf seen in other frames), not bleed.
                let h = plane.distance(&p);
                !(-SUPPORT_BAND_BELOW_M..=SUPPORT_CLEARANCE_M).contains(&h)
            });
        }
        if pixels.len() < MIN_VIEW_PIXELS {
            continue;
        }
        let mut masked = DepthImage::zeros(depth.width, depth.height);
        // Free space: everything the frame observed except the object's own pixels (its mask pixels
        // dropped above are background or table seen past the object's edge).
        let mut free_space = depth.clone();
        if let Some(void) = &k.void {
            for (f, _) in free_space.data.iter_mut().zip(void).filter(|(_, v)| **v) {
                *f = crate::fit::losses::VOID_DEPTH_M;
            }
        }
        for (i, d) in pixels {
            masked.data[i as usize] = d as f32;
            free_space.data[i as usize] = 0.0;
        }
        views.push(ObservedView {
            frame: *frame,
            world_from_camera: k.world_from_camera,
            fit: FitView::new(*camera, &k.world_from_camera, masked).with_free_space(free_space),
        });
    }
    views
}
