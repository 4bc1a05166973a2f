//! The command line's options (clap): every command and its flags, and their conversion to library
//! settings where that is pure parsing.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};

use sdfest::geometry::PinholeCamera;
use sdfest::io::{McapTopics, MissingPose, ReadOptions};

/// `--initializer`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum InitializerArg {
    /// The category's initialization network where it has one, else the grid search.
    Auto,
    /// The initialization network (a category without one is an error).
    Network,
    /// The training-free grid search against the mean shape.
    Grid,
}

impl From<InitializerArg> for sdfest::map::Initializer {
    fn from(a: InitializerArg) -> Self {
        match a {
            InitializerArg::Auto => Self::Auto,
            InitializerArg::Network => Self::Network,
            InitializerArg::Grid => Self::GridSearch,
        }
    }
}

/// `--schedule`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ScheduleArg {
    /// Hypotheses by successive halving on coarse views, the joint fit from coarse to full resolution.
    CoarseToFine,
    /// Every hypothesis and the whole joint fit at full resolution, the exact decoder at every iteration
    /// (the method's schedule, as before coarse-to-fine and the linearized decoder).
    Reference,
}

impl From<ScheduleArg> for sdfest::map::FitSchedule {
    fn from(a: ScheduleArg) -> Self {
        match a {
            ScheduleArg::CoarseToFine => Self::default(),
            ScheduleArg::Reference => Self::Reference,
        }
    }
}

/// `--init-view`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum InitViewArg {
    /// The view whose SO(3)-grid probability peaks highest (method §5.2).
    Best,
    /// The first view of the track.
    First,
}

impl From<InitViewArg> for sdfest::map::InitView {
    fn from(a: InitViewArg) -> Self {
        match a {
            InitViewArg::Best => Self::Best,
            InitViewArg::First => Self::First,
        }
    }
}

#[derive(Parser)]
#[command(
    name = "sdfest",
    version,
    about = "Object-level 3D maps from posed RGB-D recordings (SDFEst)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Print what a recording holds: format, topics or files, frames, intrinsics, depth range, poses, masks.
    Inspect {
        /// An .mcap file or a sequence folder (sdfest, TUM RGB-D, Redwood .log, single RGB-D pair).
        path: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        input: InputArgs,
    },
    /// Map a posed RGB-D recording: detect, track, initialize and fit every object; write scene.json and
    /// the meshes to the output folder.
    Map(MapArgs),
    /// Evaluate: compare a map (scene.json or its run folder) with a ground truth (groundtruth.json or a
    /// synthetic sequence folder), writing metrics.json and metrics.md; or run a protocol (`--protocol
    /// multiview`: method §8 on held-out shapes, the paper's Table IV; `--protocol sequence`: map + eval over
    /// synthetic tabletop sequences), with the ablations of method §5.5.
    Eval(EvalArgs),
    /// Generate synthetic data: procedural shape datasets, tabletop scenes and sequences.
    #[command(subcommand)]
    Synth(SynthCommand),
    /// Train the per-category models.
    #[command(subcommand)]
    Train(TrainCommand),
    /// Convert your own meshes (OBJ, STL, PLY, glTF/GLB; files or folders) into an SDF training dataset
    /// for a new category.
    Sdf(SdfArgs),
}

#[derive(Subcommand)]
pub enum TrainCommand {
    /// Train (or fine-tune, or resume) the initialization network of a category (method §3.4–3.5) on synthetic
    /// views drawn on the fly from its VAE. Ends with the held-out figures (`eval-init`).
    Init(InitArgs),
    /// Held-out figures of an initialization network on synthetic views it was never trained on: median
    /// position and scale error, top-1 cell (with neighbours; about the symmetry axis for bottle, bowl, can).
    EvalInit(EvalInitArgs),
    /// Reconstruction quality of a VAE on held-out procedural shapes (encode → decode → marching cubes →
    /// chamfer and F@1cm at the category's nominal size).
    EvalVae(EvalVaeArgs),
    /// Train (or resume) the objectness classifier (six categories or none) on the embedded detector's
    /// clusters in synthetic clutter scenes; ends with the held-out confusion matrix.
    Objectness(ObjectnessArgs),
    /// The confusion matrix of an objectness classifier on a cluster file of a training run (e.g. another
    /// run's heldout_clusters.bin), to compare classifiers on the same clusters.
    EvalObjectness(EvalObjectnessArgs),
    /// Train (or fine-tune, or resume) the SDF VAE of a category (method §1.3).
    Vae(VaeArgs),
    /// Encode a category's training shapes with its VAE and keep a few latents that cover them (the
    /// fit starts from the one that best explains the points); names the file in `category.toml`.
    Prototypes(PrototypesArgs),
}

/// Options of `TrainCommand::Prototypes`.
#[derive(Args)]
pub struct PrototypesArgs {
    /// Category.
    #[arg(long)]
    pub category: String,
    /// Models folder.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Dataset whose training split is encoded (default: data/shapes/CATEGORY); it should be the one the
    /// VAE was trained on.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Prototypes kept.
    #[arg(long, default_value_t = sdfest::shape::prototypes::DEFAULT_PROTOTYPES)]
    pub count: usize,
}

/// Options of `sdfest train eval-objectness`.
#[derive(Args)]
pub struct EvalObjectnessArgs {
    /// Classifier weights.
    #[arg(long, default_value = "models/objectness/objectness.safetensors")]
    pub weights: PathBuf,
    /// Cluster file (`clusters.bin` or `heldout_clusters.bin` of a run folder).
    #[arg(long)]
    pub clusters: PathBuf,
    /// Seed of the point subsets.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Options of `sdfest train objectness`.
#[derive(Args)]
pub struct ObjectnessArgs {
    /// Run folder (clusters, checkpoints, log, quality.json, objectness.safetensors); the map reads
    /// MODELS/objectness/objectness.safetensors.
    #[arg(long, default_value = "models/objectness")]
    pub out: PathBuf,
    /// Training clutter scenes (seeds SEED..SEED+N).
    #[arg(long, default_value_t = 240)]
    pub scenes: u64,
    /// Held-out clutter scenes (seeds SEED+1000000..).
    #[arg(long, default_value_t = 40)]
    pub eval_scenes: u64,
    /// Iterations to reach.
    #[arg(long, default_value_t = 6000)]
    pub iterations: u64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Continue from the run folder's checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Share of each batch drawn from the "none" class (default: all seven classes equally often).
    #[arg(long)]
    pub none_share: Option<f64>,
    /// Draw the scenes' objects from the broadened families (35 % variants: thermoses, short and slim
    /// cans, handle-less cups, compact cameras, laptops opened 60–150°).
    #[arg(long)]
    pub broadened: bool,
}

/// Options every trainer takes.
#[derive(Args)]
pub struct TrainRunArgs {
    /// Category name: its models are MODELS/CATEGORY/ (`train init` needs its VAE there).
    #[arg(long)]
    pub category: String,
    /// Models folder.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Run folder for checkpoints, the log and the weights (default: MODELS/CATEGORY/vae_training or
    /// init_training; only then are the weights installed into MODELS/CATEGORY and named in its
    /// category.toml).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Adam learning rate (`train init --resume` replaces the run's with it: a manual schedule).
    #[arg(long, default_value_t = 1e-3)]
    pub learning_rate: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Checkpoint interval, iterations.
    #[arg(long, default_value_t = sdfest::train::DEFAULT_CHECKPOINT_EVERY)]
    pub checkpoint_every: u64,
    /// Continue from the run folder's last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Start from these weights: an original SDFEst PyTorch checkpoint (.pt) or our .safetensors.
    #[arg(long)]
    pub init: Option<PathBuf>,
}

/// Options of `TrainCommand::Init`.
#[derive(Args)]
pub struct InitArgs {
    #[command(flatten)]
    pub run: TrainRunArgs,
    /// Iterations to reach (the original: 500,000 on a GPU).
    #[arg(long, default_value_t = 500_000)]
    pub iterations: u64,
    /// Sets per batch.
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    /// Most points per set (the original: 2500).
    #[arg(long, default_value_t = 2500)]
    pub points: usize,
    /// Backbone widths, comma-separated (the original: 128,128,128,128,1024).
    #[arg(long, default_value = "128,128,128,128,1024", value_delimiter = ',')]
    pub backbone: Vec<usize>,
    /// Head widths, comma-separated (the original: 512,256,128).
    #[arg(long, default_value = "512,256,128", value_delimiter = ',')]
    pub head: Vec<usize>,
    /// Held-out views evaluated at the end (0: none).
    #[arg(long, default_value_t = 500)]
    pub eval_views: usize,
    /// Curriculum: draw the first N iterations' views without mask noise, outliers and blur.
    #[arg(long, default_value_t = 0)]
    pub clean_iterations: u64,
}

/// Options of `TrainCommand::EvalInit`.
#[derive(Args)]
pub struct EvalInitArgs {
    /// Category.
    #[arg(long)]
    pub category: String,
    /// Models folder.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Weights (default: the ones MODELS/CATEGORY/category.toml names).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Views.
    #[arg(long, default_value_t = 500)]
    pub views: usize,
    /// Seed of the held-out stream.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Views without mask noise, outliers and blur (the method §3.4 augmentation is on by default).
    #[arg(long)]
    pub clean: bool,
    /// Random point subsets per view whose outputs are averaged (mapping uses 8; 1 = one subset).
    #[arg(long, default_value_t = sdfest::init::network_init::INFERENCE_SUBSETS)]
    pub subsets: usize,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Options of `TrainCommand::EvalVae`.
#[derive(Args)]
pub struct EvalVaeArgs {
    /// Category.
    #[arg(long)]
    pub category: String,
    /// Dataset with the held-out split (default: data/shapes/CATEGORY).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Weights (default: the newest in MODELS/CATEGORY).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Models folder.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Held-out shapes evaluated at most.
    #[arg(long, default_value_t = 30)]
    pub shapes: usize,
}

/// Options of `TrainCommand::Vae`.
#[derive(Args)]
pub struct VaeArgs {
    #[command(flatten)]
    pub run: TrainRunArgs,
    /// SDF dataset folder (default: data/shapes/CATEGORY, generated from the procedural family if absent).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Iterations to reach.
    #[arg(long, default_value_t = 100_000)]
    pub iterations: u64,
    /// Samples per batch.
    #[arg(long, default_value_t = 16)]
    pub batch_size: usize,
    /// Train on your own meshes (a folder of OBJ/STL/PLY/glTF/GLB, searched recursively): converted to
    /// SDFs into the dataset folder first (every 10th mesh held out); unreadable or rejected meshes are
    /// reported and skipped
    #[arg(long)]
    pub meshes: Option<PathBuf>,
    /// Training shapes to generate when the dataset is absent.
    #[arg(long, default_value_t = 300)]
    pub shapes: usize,
    /// KL-divergence weight after the warm-up (method §1.3: 3).
    #[arg(long, default_value_t = 3.0)]
    pub kld_weight: f32,
    /// Iterations with KL weight 0 before it steps to `--kld-weight` (method §1.3: 1000).
    #[arg(long, default_value_t = 1000)]
    pub kld_warm_up: u64,
}

#[derive(Subcommand)]
pub enum SynthCommand {
    /// Procedural shapes of one category converted to SDF grids: a training dataset folder.
    Shapes(ShapesArgs),
    /// A tabletop scene with several objects, rendered along a camera orbit by exact ray casting, with a
    /// depth noise model, instance masks, shaded color and groundtruth.json.
    Scene(SceneArgs),
    /// The single-object multi-view protocol of method §8: held-out shapes at the origin, 1–3 views each from
    /// uniform random directions at 0.30 m (640×480, fx = fy = 320), exact depth and masks; one folder
    /// sequence with groundtruth.json per shape and view count.
    Multiview(MultiviewArgs),
}

/// Options of `SynthCommand::Shapes`.
#[derive(Args)]
pub struct ShapesArgs {
    /// Category: bottle, bowl, camera, can, laptop or mug.
    #[arg(long)]
    pub category: String,
    /// Training shapes.
    #[arg(long, default_value_t = 400)]
    pub train: usize,
    /// Held-out shapes (never trained on).
    #[arg(long, default_value_t = 40)]
    pub held_out: usize,
    /// Base seed; shape i is generated from (seed, i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// SDF grid resolution.
    #[arg(long, default_value_t = 64)]
    pub resolution: usize,
    /// Draw 35 % of the shapes from the category's broadened variety (thermoses, short and slim cans,
    /// laptops opened 60–150°, compact cameras, cups without a handle); the rest are the classic shapes of
    /// the same indices.
    #[arg(long)]
    pub broadened: bool,
    /// Output folder (must not exist).
    #[arg(long)]
    pub out: PathBuf,
}

/// Options of `SynthCommand::Scene`.
#[derive(Args)]
pub struct SceneArgs {
    /// Output folder in the sdfest folder layout (must not exist).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also (or only) write an MCAP recording (ROS 2 CDR) to this file.
    #[arg(long)]
    pub mcap: Option<PathBuf>,
    /// Number of objects.
    #[arg(long, default_value_t = 4)]
    pub objects: usize,
    /// Category pool, comma-separated (default: all six).
    #[arg(long, value_delimiter = ',')]
    pub categories: Vec<String>,
    /// Frames along the orbit.
    #[arg(long, default_value_t = 30)]
    pub frames: usize,
    /// Scene seed (layout, shapes, trajectory, noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Table size "WIDTH,DEPTH" in metres.
    #[arg(long, default_value = "1.0,0.8")]
    pub table: String,
    /// Unconstrained object orientations instead of resting upright.
    #[arg(long)]
    pub unconstrained: bool,
    /// Add method §3.4-like boundary noise to the masks.
    #[arg(long)]
    pub mask_noise: bool,
    /// Distractors to place among the objects (boxes, books, cylinders too large or small, panels,
    /// legs, compositions): rendered, listed in groundtruth.json, absent from the masks.
    #[arg(long, default_value_t = 0)]
    pub distractors: usize,
    /// Exact depth (no noise model).
    #[arg(long)]
    pub exact_depth: bool,
    /// Draw the evaluation shapes (other constructions, never trained on; object k of scene SEED is
    /// shape (SEED·objects + k) / n of category (SEED·objects + k) mod n) instead of held-out shapes of
    /// the training families.
    #[arg(long, conflicts_with = "broadened_shapes")]
    pub eval_shapes: bool,
    /// Draw held-out shapes of the broadened families (thermoses, short and slim cans, cups without a
    /// handle, laptops opened 60–150°, compact cameras: what `train vae --broadened` learns) instead of
    /// the classic families.
    #[arg(long)]
    pub broadened_shapes: bool,
    /// Image size "WIDTH,HEIGHT"; the focal length scales with the width (525 px at 640).
    #[arg(long, default_value = "640,480")]
    pub size: String,
    /// Orbit radius around the table centre, metres.
    #[arg(long, default_value_t = 0.75)]
    pub orbit_radius: f64,
    /// Camera height above the table, metres.
    #[arg(long, default_value_t = 0.5)]
    pub orbit_height: f64,
    /// Arc of the orbit, degrees.
    #[arg(long, default_value_t = 150.0)]
    pub arc: f64,
    /// Intrinsics "fx,fy,cx,cy,width,height" (pixels, pixel centres at integers); overrides --size.
    #[arg(long)]
    pub intrinsics: Option<String>,
}

/// Options of `SynthCommand::Multiview`.
#[derive(Args)]
pub struct MultiviewArgs {
    /// Category (procedural family).
    #[arg(long)]
    pub category: String,
    /// Held-out shapes.
    #[arg(long, default_value_t = 10)]
    pub shapes: usize,
    /// View counts, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    pub views: Vec<usize>,
    /// Seed of the view directions (one stream over all shapes and view counts, as method §8).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (must not exist): OUT/<shape>_<views>v/.
    #[arg(long)]
    pub out: PathBuf,
}

/// Options of `sdfest sdf`.
#[derive(Args)]
pub struct SdfArgs {
    /// Mesh files or folders (searched recursively).
    #[arg(required = true)]
    pub meshes: Vec<PathBuf>,
    /// Category name stored in the dataset.
    #[arg(long)]
    pub category: String,
    /// Every N-th mesh (sorted by path) is held out; 0 holds out none.
    #[arg(long, default_value_t = 10)]
    pub held_out_every: usize,
    /// SDF grid resolution.
    #[arg(long, default_value_t = 64)]
    pub resolution: usize,
    /// Output dataset folder (must not exist).
    #[arg(long)]
    pub out: PathBuf,
}

/// Options of `sdfest eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// scene.json, or the run folder holding it (without --protocol).
    pub pred: Option<PathBuf>,
    /// groundtruth.json, or the sequence folder holding it (without --protocol).
    pub gt: Option<PathBuf>,
    /// The recording that was mapped, for the free-space figures (default: GT when it is a sequence
    /// folder, else the scene file's source when it exists).
    #[arg(long)]
    pub recording: Option<PathBuf>,
    /// Run a protocol instead: multiview or sequence.
    #[arg(long, value_parser = ["multiview", "sequence"])]
    pub protocol: Option<String>,
    /// Category of the multiview protocol (held-out procedural shapes).
    #[arg(long, default_value = "mug")]
    pub category: String,
    /// Held-out shapes of the multiview protocol.
    #[arg(long, default_value_t = 30)]
    pub shapes: usize,
    /// View counts of the multiview protocol, comma-separated.
    #[arg(long, default_value = "1,2,3", value_delimiter = ',')]
    pub views: Vec<usize>,
    /// Scenes of the sequence protocol (seeds 0..N).
    #[arg(long, default_value_t = 5)]
    pub scenes: u64,
    /// Categories of the sequence protocol's scenes, comma-separated (default: every category with a model).
    #[arg(long, value_delimiter = ',')]
    pub scene_categories: Vec<String>,
    /// The sequence protocol's scenes draw the evaluation shapes (other constructions, never trained on)
    /// instead of held-out shapes of the training families.
    #[arg(long, conflicts_with = "broadened_shapes")]
    pub eval_shapes: bool,
    /// The sequence protocol's scenes draw held-out shapes of the broadened families (the variety the
    /// broadened VAEs learn): a development set for choices about shapes outside the classic families,
    /// so that the evaluation shapes stay unseen.
    #[arg(long)]
    pub broadened_shapes: bool,
    /// Distractors per scene of the sequence protocol (clutter scenes: a 1.4 × 1.0 m table, the camera
    /// orbiting at 1.1 m, 0.6 m above it).
    #[arg(long, default_value_t = 0)]
    pub distractors: usize,
    /// Map the sequence protocol's scenes without their masks (embedded detector + objectness classifier)
    /// and report detection precision, recall and category accuracy.
    #[arg(long)]
    pub no_masks: bool,
    /// Keep the sequence protocol's scenes and run folders under DIR/<ablation>/scene-<seed>/ (default: a
    /// temporary folder, removed).
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// Image size "WIDTH,HEIGHT" of the sequence protocol (default 320,240; the field of view stays).
    #[arg(long)]
    pub size: Option<String>,
    /// Frames per sequence of the sequence protocol.
    #[arg(long, default_value_t = 20)]
    pub frames: usize,
    /// Ablations, comma-separated (method §5.5): standard, best_view, depth_only, sdf_only, init_only,
    /// no_shape_opt, mean_shape, or all; ours: no_free_space, no_support, no_upright, no_scene_terms,
    /// reference_schedule, no_objectness, pull_outside, ignore_outside, exact_decoder, free_scale, no_prototypes, no_prototype_halving, all_pixels, no_void, no_gap_score, no_top_score, no_aspect.
    #[arg(long, default_value = "standard")]
    pub ablation: String,
    /// Per-view initializer of the protocols (see `map --initializer`).
    #[arg(long, value_enum, default_value_t = InitializerArg::Auto)]
    pub initializer: InitializerArg,
    /// Models folder.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Output folder for metrics.json and metrics.md (default: beside the scene file, or
    /// outputs/eval_<protocol>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Points sampled per mesh for the shape metrics (0 skips them).
    #[arg(long, default_value_t = sdfest::eval::scene::DEFAULT_POINTS)]
    pub points: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Options of `sdfest map`.
#[derive(Args)]
pub struct MapArgs {
    /// An .mcap or .db3 file, a rosbag2 bag folder or a sequence folder (sdfest, TUM RGB-D, Redwood .log,
    /// single RGB-D pair).
    #[arg(required_unless_present = "manifest", conflicts_with = "manifest")]
    pub input: Option<PathBuf>,
    /// Map every recording listed in this file (one per line: PATH, or PATH<TAB>NAME for the run folder's
    /// name; relative to the file's folder; # comments), each into OUT/NAME, and write OUT/batch.json and
    /// OUT/batch.md. A recording whose run folder is complete for the same input and settings is skipped.
    #[arg(long)]
    pub manifest: Option<PathBuf>,
    /// With --manifest: map only shard I of N (the entries whose position modulo N is I), for job arrays.
    #[arg(long, requires = "manifest")]
    pub shard: Option<String>,
    /// Output folder (default: outputs/<input name>; with --manifest the batch's folder, default
    /// outputs/<manifest name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace the output folder if it exists (with --manifest: map again even what is complete).
    #[arg(long)]
    pub force: bool,
    /// Do not write scene.mcap (the map, camera path, point clouds and images for Foxglove).
    #[arg(long)]
    pub no_mcap: bool,
    /// Models folder.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Category of objects found by the embedded detector (default: the best-fitting model per object).
    #[arg(long)]
    pub category: Option<String>,
    /// Views per object used by the fit.
    #[arg(long, default_value_t = sdfest::map::MapSettings::default().max_views)]
    pub views: usize,
    /// Which view seeds each object.
    #[arg(long, value_enum, default_value_t = InitViewArg::Best)]
    pub init_view: InitViewArg,
    /// Per-view initializer.
    #[arg(long, value_enum, default_value_t = InitializerArg::Auto)]
    pub initializer: InitializerArg,
    /// Orientation prior for every object: it stands upright on the support plane (by default only
    /// objects resting on the support get it: those found by the embedded detector, and recorded tracks
    /// whose lowest points come within 3 cm of the plane).
    #[arg(long, conflicts_with = "no_upright")]
    pub upright: bool,
    /// No upright prior, not even for objects resting on the support (scenes where objects may lie on
    /// their side); symmetric objects are then also tried upside down.
    #[arg(long)]
    pub no_upright: bool,
    /// Iterations of the joint optimization (method §5.2 default 50; coarse-to-fine runs 0.6 × this on
    /// coarse views, 0.5 × on middle ones and 0.5 × at full resolution).
    #[arg(long, default_value_t = sdfest::fit::optimize::FitSettings::default().iterations)]
    pub iterations: usize,
    /// How the fit spends its iterations.
    #[arg(long, value_enum, default_value_t = ScheduleArg::CoarseToFine)]
    pub schedule: ScheduleArg,
    /// The recording's mask labels are instance ids: an object keeps its label in every frame, so views
    /// are associated by label, however far apart (a `track_id` in `detections.jsonl` does the same per
    /// detection).
    #[arg(long)]
    pub consistent_labels: bool,
    /// Weight of the free-space term (rendered surface where the camera saw through); 0 turns it off.
    #[arg(long, default_value_t = sdfest::fit::optimize::FitSettings::default().free_space_weight)]
    pub free_space_weight: f64,
    /// Weight of the support terms (resting objects may not cross the support plane and should touch
    /// it; the contact term gets a third of it); 0 turns them off.
    #[arg(long, default_value_t = sdfest::fit::optimize::FitSettings::default().support_weight)]
    pub support_weight: f64,
    /// Weight of the upright term (objects under the upright prior keep their +y along the support's
    /// normal during the fit); 0 turns it off.
    #[arg(long, default_value_t = sdfest::fit::optimize::FitSettings::default().upright_weight)]
    pub upright_weight: f64,
    /// Orientation hypotheses refined by a short fit per object (1 = the seed view's best cell only).
    #[arg(long, default_value_t = sdfest::map::MapSettings::default().hypotheses)]
    pub hypotheses: usize,
    /// Use every N-th frame.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Depth beyond this is ignored by the detector, the association and the fit, metres (method §5.2: 2).
    #[arg(long, default_value_t = sdfest::map::DEFAULT_FAR_FIELD_M)]
    pub far_field: f64,
    /// Keep the latent at the mean shape (no shape optimization).
    #[arg(long)]
    pub no_shape_optimization: bool,
    /// Do not judge tracks without a recorded category with the objectness classifier (fit every
    /// category and keep the lowest residual, as before it existed).
    #[arg(long)]
    pub no_objectness: bool,
    /// Start grid-search tracks from the mean shape, not from the category's latent prototype that best
    /// explains them (as before prototypes existed).
    #[arg(long)]
    pub no_prototypes: bool,
    /// Do not add the categories' latent prototypes to the starts of network tracks' successive halving
    /// on a support (as before session 13: faster, less accurate on our development set and sequence
    /// protocol).
    #[arg(long)]
    pub no_prototype_halving: bool,
    /// With recorded masks, treat pixels without depth away from every mask as unknown (as before session
    /// 14), not as free space that no fitted surface may cover.
    #[arg(long)]
    pub no_void: bool,
    /// Keep every object at its latent's own ratio of height to width (as before session 15), instead of
    /// fitting that ratio too (docs/method.md §5.9).
    #[arg(long)]
    pub no_aspect: bool,
    /// Instance masks from a COCO dataset or results JSON (Detectron2, MMDetection, Ultralytics) instead
    /// of the recording's own; images are matched to frames by file name (docs/coco.md).
    #[arg(long)]
    pub coco: Option<PathBuf>,
    /// TOML file of `"detector category" = "sdfest category"` lines for --coco (default: cup → mug, and
    /// bowl, bottle, laptop, mug, can, camera as themselves).
    #[arg(long, requires = "coco")]
    pub category_map: Option<PathBuf>,
    /// --coco detections scoring below this are ignored.
    #[arg(long, requires = "coco", default_value_t = sdfest::io::coco::DEFAULT_MIN_SCORE)]
    pub coco_min_score: f32,
    #[command(flatten)]
    pub input_args: InputArgs,
}

/// Options for reading a recording.
#[derive(Args, Clone)]
pub struct InputArgs {
    /// ROS 2 depth topic (sensor_msgs/msg/Image 16UC1 mm or 32FC1 m, or CompressedImage; its
    /// /compressedDepth and /compressed subtopics are tried when it is absent).
    #[arg(long, default_value_t = McapTopics::default().depth)]
    pub depth_topic: String,
    /// ROS 2 color topic (Image or CompressedImage; /compressed is tried when it is absent).
    #[arg(long, default_value_t = McapTopics::default().color)]
    pub color_topic: String,
    /// ROS 2 CameraInfo topic of the depth image.
    #[arg(long, default_value_t = McapTopics::default().camera_info)]
    pub camera_info_topic: String,
    /// ROS 2 CameraInfo topic of the color image, used when color is another camera than depth (depth is
    /// then registered to color).
    #[arg(long, default_value_t = McapTopics::default().color_camera_info)]
    pub color_camera_info_topic: String,
    /// ROS 2 instance label image topic (mono16/16UC1 Image, or PNG CompressedImage).
    #[arg(long, default_value_t = McapTopics::default().masks)]
    pub mask_topic: String,
    /// ROS 2 vision_msgs/msg/Detection2DArray topic with each label's category.
    #[arg(long, default_value_t = McapTopics::default().detections)]
    pub detections_topic: String,
    /// Fixed frame of the transform tree (default: its root).
    #[arg(long)]
    pub fixed_frame: Option<String>,
    /// Camera poses from this nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped topic instead of
    /// /tf (interpolated to the depth stamps; /tf_static links the body to the camera).
    #[arg(long)]
    pub pose_topic: Option<String>,
    /// The frame whose pose --pose-topic gives (default: Odometry's child_frame_id, else the depth
    /// camera's optical frame).
    #[arg(long, requires = "pose_topic")]
    pub pose_frame: Option<String>,
    /// Intrinsics for formats without them: "fx,fy,cx,cy,width,height" (pixels; pixel centres at integers).
    #[arg(long)]
    pub intrinsics: Option<String>,
    /// Depth PNG units per metre where the format does not fix them (TUM 5000, Redwood 1000).
    #[arg(long)]
    pub depth_scale: Option<f64>,
    /// Fail on frames without a camera pose instead of skipping them with a warning.
    #[arg(long)]
    pub require_poses: bool,
}

impl InputArgs {
    pub fn read_options(&self) -> Result<ReadOptions> {
        let camera = self
            .intrinsics
            .as_deref()
            .map(parse_intrinsics)
            .transpose()?;
        if let Some(s) = self.depth_scale {
            sdfest::io::folder::check_depth_scale("--depth-scale", s)
                .map_err(anyhow::Error::msg)?;
        }
        Ok(ReadOptions {
            missing_pose: if self.require_poses {
                MissingPose::Error
            } else {
                MissingPose::Skip
            },
            topics: McapTopics {
                depth: self.depth_topic.clone(),
                color: self.color_topic.clone(),
                camera_info: self.camera_info_topic.clone(),
                color_camera_info: self.color_camera_info_topic.clone(),
                masks: self.mask_topic.clone(),
                detections: self.detections_topic.clone(),
                fixed_frame: self.fixed_frame.clone(),
                pose: self.pose_topic.clone(),
                pose_frame: self.pose_frame.clone(),
            },
            camera,
            depth_units_per_metre: self.depth_scale,
        })
    }
}

pub fn parse_intrinsics(s: &str) -> Result<PinholeCamera> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| {
            format!("--intrinsics '{s}': expected numbers fx,fy,cx,cy,width,height")
        })?;
    let [fx, fy, cx, cy, w, h] = v[..] else {
        bail!(
            "--intrinsics '{s}': expected 6 numbers fx,fy,cx,cy,width,height, got {}",
            v.len()
        );
    };
    if !(w.fract() == 0.0
        && h.fract() == 0.0
        && w >= 1.0
        && h >= 1.0
        && w <= f64::from(u32::MAX)
        && h <= f64::from(u32::MAX))
    {
        bail!("--intrinsics '{s}': width and height must be whole numbers of pixels");
    }
    let camera = PinholeCamera::new(w as u32, h as u32, fx, fy, cx, cy);
    camera
        .validate()
        .map_err(|reason| anyhow::anyhow!("--intrinsics '{s}': {reason}"))?;
    Ok(camera)
}
