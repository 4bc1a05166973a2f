//! The `sdfest` command line: argument parsing only; every command calls the library.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use sdfest::geometry::PinholeCamera;
use sdfest::io::{McapTopics, MissingPose, ReadOptions};

#[derive(Parser)]
#[command(
    name = "sdfest",
    version,
    about = "Object-level 3D maps from posed RGB-D recordings (SDFEst)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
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
    Sdf {
        /// Mesh files or folders (searched recursively).
        #[arg(required = true)]
        meshes: Vec<PathBuf>,
        /// Category name stored in the dataset.
        #[arg(long)]
        category: String,
        /// Every N-th mesh (sorted by path) is held out; 0 holds out none.
        #[arg(long, default_value_t = 10)]
        held_out_every: usize,
        /// SDF grid resolution.
        #[arg(long, default_value_t = 64)]
        resolution: usize,
        /// Output dataset folder (must not exist).
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum TrainCommand {
    /// Train (or fine-tune, or resume) the initialization network of a category (method §3.4–3.5) on synthetic
    /// views drawn on the fly from its VAE. Ends with the held-out figures (`eval-init`).
    Init {
        /// Category name: MODELS/CATEGORY must hold its VAE.
        #[arg(long)]
        category: String,
        /// Models folder.
        #[arg(long, default_value = "models")]
        models: PathBuf,
        /// Run folder for checkpoints, the log and the weights (default: MODELS/CATEGORY/init_training; only
        /// then are the weights installed into MODELS/CATEGORY and named in its category.toml).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Iterations to reach (the original: 500,000 on a GPU).
        #[arg(long, default_value_t = 500_000)]
        iterations: u64,
        /// Sets per batch.
        #[arg(long, default_value_t = 32)]
        batch_size: usize,
        /// Most points per set (the original: 2500).
        #[arg(long, default_value_t = 2500)]
        points: usize,
        /// Backbone widths, comma-separated (the original: 128,128,128,128,1024).
        #[arg(long, default_value = "128,128,128,128,1024", value_delimiter = ',')]
        backbone: Vec<usize>,
        /// Head widths, comma-separated (the original: 512,256,128).
        #[arg(long, default_value = "512,256,128", value_delimiter = ',')]
        head: Vec<usize>,
        /// Adam learning rate (on `--resume` it replaces the run's: a manual schedule).
        #[arg(long, default_value_t = 1e-3)]
        learning_rate: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Checkpoint interval, iterations.
        #[arg(long, default_value_t = 500)]
        checkpoint_every: u64,
        /// Continue from the run folder's last checkpoint.
        #[arg(long)]
        resume: bool,
        /// Start from these weights: an original SDFEst init checkpoint (.pt) or our .safetensors.
        #[arg(long)]
        init: Option<PathBuf>,
        /// Held-out views evaluated at the end (0: none).
        #[arg(long, default_value_t = 500)]
        eval_views: usize,
        /// Curriculum: draw the first N iterations' views without mask noise, outliers and blur.
        #[arg(long, default_value_t = 0)]
        clean_iterations: u64,
    },
    /// Held-out figures of an initialization network on synthetic views it was never trained on: median
    /// position and scale error, top-1 cell (with neighbours; about the symmetry axis for bottle, bowl, can).
    EvalInit {
        /// Category.
        #[arg(long)]
        category: String,
        /// Models folder.
        #[arg(long, default_value = "models")]
        models: PathBuf,
        /// Weights (default: the ones MODELS/CATEGORY/category.toml names).
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Views.
        #[arg(long, default_value_t = 500)]
        views: usize,
        /// Seed of the held-out stream.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Views without mask noise, outliers and blur (the method §3.4 augmentation is on by default).
        #[arg(long)]
        clean: bool,
        /// Random point subsets per view whose outputs are averaged (mapping uses 8; 1 = one subset).
        #[arg(long, default_value_t = sdfest::init::network_init::INFERENCE_SUBSETS)]
        subsets: usize,
        /// Also write the figures as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Reconstruction quality of a VAE on held-out procedural shapes (encode → decode → marching cubes →
    /// chamfer and F@1cm at the category's nominal size).
    EvalVae {
        /// Category.
        #[arg(long)]
        category: String,
        /// Dataset with the held-out split (default: data/shapes/CATEGORY).
        #[arg(long)]
        dataset: Option<PathBuf>,
        /// Weights (default: the newest in MODELS/CATEGORY).
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Models folder.
        #[arg(long, default_value = "models")]
        models: PathBuf,
        /// Held-out shapes evaluated at most.
        #[arg(long, default_value_t = 30)]
        shapes: usize,
    },
    /// Train (or fine-tune, or resume) the SDF VAE of a category (method §1.3).
    Vae {
        /// Category name; the model goes to MODELS/CATEGORY/.
        #[arg(long)]
        category: String,
        /// SDF dataset folder (default: data/shapes/CATEGORY, generated from the procedural family if absent).
        #[arg(long)]
        dataset: Option<PathBuf>,
        /// Models folder.
        #[arg(long, default_value = "models")]
        models: PathBuf,
        /// Run folder for checkpoints and the log (default: MODELS/CATEGORY/vae_training).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Iterations to reach.
        #[arg(long, default_value_t = 100_000)]
        iterations: u64,
        /// Samples per batch.
        #[arg(long, default_value_t = 16)]
        batch_size: usize,
        /// Adam learning rate.
        #[arg(long, default_value_t = 1e-3)]
        learning_rate: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Checkpoint interval, iterations.
        #[arg(long, default_value_t = 500)]
        checkpoint_every: u64,
        /// Continue from the run folder's last checkpoint.
        #[arg(long)]
        resume: bool,
        /// Start from these weights: an original SDFEst PyTorch checkpoint (.pt) or our .safetensors.
        #[arg(long)]
        init: Option<PathBuf>,
        /// Train on your own meshes (a folder of OBJ/STL/PLY/glTF/GLB, searched recursively): converted to
        /// SDFs into the dataset folder first (every 10th mesh held out); unreadable or rejected meshes are
        /// reported and skipped
        #[arg(long)]
        meshes: Option<PathBuf>,
        /// Training shapes to generate when the dataset is absent.
        #[arg(long, default_value_t = 300)]
        shapes: usize,
        /// KL-divergence weight after the warm-up (method §1.3: 3).
        #[arg(long, default_value_t = 3.0)]
        kld_weight: f32,
        /// Iterations with KL weight 0 before it steps to `--kld-weight` (method §1.3: 1000).
        #[arg(long, default_value_t = 1000)]
        kld_warm_up: u64,
    },
}

#[derive(Subcommand)]
enum SynthCommand {
    /// Procedural shapes of one category converted to SDF grids: a training dataset folder.
    Shapes {
        /// Category: bottle, bowl, camera, can, laptop or mug.
        #[arg(long)]
        category: String,
        /// Training shapes.
        #[arg(long, default_value_t = 400)]
        train: usize,
        /// Held-out shapes (never trained on).
        #[arg(long, default_value_t = 40)]
        held_out: usize,
        /// Base seed; shape i is generated from (seed, i).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// SDF grid resolution.
        #[arg(long, default_value_t = 64)]
        resolution: usize,
        /// Output folder (must not exist).
        #[arg(long)]
        out: PathBuf,
    },
    /// A tabletop scene with several objects, rendered along a camera orbit by exact ray casting, with a
    /// depth noise model, instance masks, shaded color and groundtruth.json.
    Scene {
        /// Output folder in the sdfest folder layout (must not exist).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also (or only) write an MCAP recording (ROS 2 CDR) to this file.
        #[arg(long)]
        mcap: Option<PathBuf>,
        /// Number of objects.
        #[arg(long, default_value_t = 4)]
        objects: usize,
        /// Category pool, comma-separated (default: all six).
        #[arg(long, value_delimiter = ',')]
        categories: Vec<String>,
        /// Frames along the orbit.
        #[arg(long, default_value_t = 30)]
        frames: usize,
        /// Scene seed (layout, shapes, trajectory, noise).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Table size "WIDTH,DEPTH" in metres.
        #[arg(long, default_value = "1.0,0.8")]
        table: String,
        /// Unconstrained object orientations instead of resting upright.
        #[arg(long)]
        unconstrained: bool,
        /// Add method §3.4-like boundary noise to the masks.
        #[arg(long)]
        mask_noise: bool,
        /// Exact depth (no noise model).
        #[arg(long)]
        exact_depth: bool,
        /// Image size "WIDTH,HEIGHT"; the focal length scales with the width (525 px at 640).
        #[arg(long, default_value = "640,480")]
        size: String,
        /// Orbit radius around the table centre, metres.
        #[arg(long, default_value_t = 0.75)]
        orbit_radius: f64,
        /// Camera height above the table, metres.
        #[arg(long, default_value_t = 0.5)]
        orbit_height: f64,
        /// Arc of the orbit, degrees.
        #[arg(long, default_value_t = 150.0)]
        arc: f64,
        /// Intrinsics "fx,fy,cx,cy,width,height" (pixels, pixel centres at integers); overrides --size.
        #[arg(long)]
        intrinsics: Option<String>,
    },
    /// The single-object multi-view protocol of method §8: held-out shapes at the origin, 1–3 views each from
    /// uniform random directions at 0.30 m (640×480, fx = fy = 320), exact depth and masks; one folder
    /// sequence with groundtruth.json per shape and view count.
    Multiview {
        /// Category (procedural family).
        #[arg(long)]
        category: String,
        /// Held-out shapes.
        #[arg(long, default_value_t = 10)]
        shapes: usize,
        /// View counts, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
        views: Vec<usize>,
        /// Seed of the view directions (one stream over all shapes and view counts, as method §8).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output folder (must not exist): OUT/<shape>_<views>v/.
        #[arg(long)]
        out: PathBuf,
    },
}

fn parse_pair(s: &str, what: &str) -> Result<(f64, f64)> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{what} '{s}': expected two numbers"))?;
    match v[..] {
        [a, b] if a > 0.0 && b > 0.0 => Ok((a, b)),
        _ => bail!("{what} '{s}': expected two positive numbers separated by a comma"),
    }
}

fn parse_family(name: &str) -> Result<sdfest::synth::ShapeFamily> {
    sdfest::synth::ShapeFamily::from_name(name).with_context(|| {
        let names: Vec<&str> = sdfest::synth::ShapeFamily::ALL
            .iter()
            .map(|f| f.name())
            .collect();
        format!(
            "unknown category '{name}': procedural families are {}",
            names.join(", ")
        )
    })
}

/// Options of `sdfest eval`.
#[derive(Args)]
struct EvalArgs {
    /// scene.json, or the run folder holding it (without --protocol).
    pred: Option<PathBuf>,
    /// groundtruth.json, or the sequence folder holding it (without --protocol).
    gt: Option<PathBuf>,
    /// Run a protocol instead: multiview or sequence.
    #[arg(long, value_parser = ["multiview", "sequence"])]
    protocol: Option<String>,
    /// Category of the multiview protocol (held-out procedural shapes).
    #[arg(long, default_value = "mug")]
    category: String,
    /// Held-out shapes of the multiview protocol.
    #[arg(long, default_value_t = 30)]
    shapes: usize,
    /// View counts of the multiview protocol, comma-separated.
    #[arg(long, default_value = "1,2,3", value_delimiter = ',')]
    views: Vec<usize>,
    /// Scenes of the sequence protocol (seeds 0..N).
    #[arg(long, default_value_t = 5)]
    scenes: u64,
    /// Categories of the sequence protocol's scenes, comma-separated (default: every category with a model).
    #[arg(long, value_delimiter = ',')]
    scene_categories: Vec<String>,
    /// Frames per sequence of the sequence protocol.
    #[arg(long, default_value_t = 20)]
    frames: usize,
    /// Ablation (method §5.5): standard, best_view, depth_only, sdf_only, init_only, no_shape_opt,
    /// mean_shape, or all.
    #[arg(long, default_value = "standard")]
    ablation: String,
    /// Per-view initializer of the protocols: auto, network or grid (see `map --initializer`).
    #[arg(long, default_value = "auto", value_parser = ["auto", "network", "grid"])]
    initializer: String,
    /// Models folder.
    #[arg(long, default_value = "models")]
    models: PathBuf,
    /// Output folder for metrics.json and metrics.md (default: beside the scene file, or
    /// outputs/eval_<protocol>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Points sampled per mesh for the shape metrics (0 skips them).
    #[arg(long, default_value_t = sdfest::eval::scene::DEFAULT_POINTS)]
    points: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

fn parse_ablations(text: &str) -> Result<Vec<sdfest::eval::protocol::Ablation>> {
    use sdfest::eval::protocol::Ablation;
    if text == "all" {
        return Ok(Ablation::ALL.to_vec());
    }
    text.split(',')
        .map(|a| {
            serde_json::from_value(serde_json::Value::String(a.trim().to_string())).map_err(|_| {
                anyhow::anyhow!(
                    "unknown ablation '{a}': standard, best_view, depth_only, sdf_only, init_only, no_shape_opt, mean_shape, all"
                )
            })
        })
        .collect()
}

fn write_plots(
    out: &std::path::Path,
    evaluations: &[&sdfest::eval::scene::SceneEvaluation],
) -> Result<()> {
    for (stem, svg) in sdfest::eval::plots::sweep_plots(evaluations) {
        let path = out.join(format!("{stem}.svg"));
        sdfest::io::write_atomically(&path, |tmp| std::fs::write(tmp, &svg))?;
    }
    Ok(())
}

fn write_metrics(
    out: &std::path::Path,
    json: &impl serde::Serialize,
    markdown: &str,
) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let json_path = out.join("metrics.json");
    let md_path = out.join("metrics.md");
    let text = serde_json::to_string_pretty(json)?;
    sdfest::io::write_atomically(&json_path, |tmp| std::fs::write(tmp, &text))?;
    sdfest::io::write_atomically(&md_path, |tmp| std::fs::write(tmp, markdown))?;
    Ok(())
}

fn parse_initializer(name: &str) -> sdfest::map::Initializer {
    match name {
        "network" => sdfest::map::Initializer::Network,
        "grid" => sdfest::map::Initializer::GridSearch,
        _ => sdfest::map::Initializer::Auto,
    }
}

fn run_eval(args: EvalArgs) -> Result<()> {
    use sdfest::eval::protocol;
    let registry = sdfest::shape::registry::ModelRegistry::new(&args.models);
    let ablations = parse_ablations(&args.ablation)?;
    match args.protocol.as_deref() {
        Some("multiview") => {
            let out = args.out.unwrap_or_else(|| {
                PathBuf::from(format!("outputs/eval_multiview_{}", args.category))
            });
            let total = (args.shapes * args.views.len() * ablations.len()) as u64;
            let bar = progress_bar(total, "views");
            let mut markdown = String::new();
            let mut all = Vec::new();
            for a in &ablations {
                let settings = a.apply(sdfest::map::MapSettings {
                    initializer: parse_initializer(&args.initializer),
                    ..protocol::multiview_settings()
                });
                let rows = protocol::multiview(
                    &args.category,
                    args.shapes,
                    &args.views,
                    &settings,
                    &registry,
                    args.seed,
                    &|| bar.inc(1),
                )?;
                markdown += &format!(
                    "### {a:?}\n\n{}\n",
                    protocol::multiview_markdown(&args.category, &rows)
                );
                all.push(serde_json::json!({"ablation": a, "rows": rows}));
            }
            bar.finish_and_clear();
            write_metrics(&out, &all, &markdown)?;
            emit(&format!(
                "{markdown}wrote {}/metrics.json and metrics.md\n",
                out.display()
            ))
        }
        Some(_) => {
            let out = args
                .out
                .unwrap_or_else(|| PathBuf::from("outputs/eval_sequence"));
            let categories: Vec<sdfest::synth::ShapeFamily> = if args.scene_categories.is_empty() {
                protocol::trained_families(&registry)
            } else {
                args.scene_categories
                    .iter()
                    .map(|c| parse_family(c))
                    .collect::<Result<_>>()?
            };
            if categories.is_empty() {
                bail!(
                    "no category with a trained model in {}",
                    args.models.display()
                );
            }
            let proto = protocol::SequenceProtocol::new(
                args.seed,
                args.scenes,
                categories,
                args.frames,
                args.points,
            );
            let bar = progress_bar(args.scenes * ablations.len() as u64, "scenes");
            let mut markdown = String::new();
            let mut all = Vec::new();
            for a in &ablations {
                let settings = a.apply(sdfest::map::MapSettings {
                    initializer: parse_initializer(&args.initializer),
                    ..sdfest::map::MapSettings::default()
                });
                let results = protocol::sequences(&proto, &settings, &registry, &|| bar.inc(1))?;
                if *a == protocol::Ablation::Standard {
                    std::fs::create_dir_all(&out)?;
                    let evals: Vec<&sdfest::eval::scene::SceneEvaluation> =
                        results.iter().map(|r| &r.evaluation).collect();
                    write_plots(&out, &evals)?;
                }
                markdown += &format!("### {a:?}\n\n{}\n", protocol::sequences_markdown(&results));
                all.push(serde_json::json!({"ablation": a, "scenes": results}));
            }
            bar.finish_and_clear();
            write_metrics(&out, &all, &markdown)?;
            emit(&format!(
                "{markdown}wrote {}/metrics.json and metrics.md\n",
                out.display()
            ))
        }
        None => {
            let (Some(pred), Some(gt)) = (args.pred, args.gt) else {
                bail!("give PRED and GT (a scene.json and a groundtruth.json), or --protocol");
            };
            let scene_path = if pred.is_dir() {
                pred.join(sdfest::export::SCENE_FILE)
            } else {
                pred.clone()
            };
            let gt_path = if gt.is_dir() {
                gt.join("groundtruth.json")
            } else {
                gt.clone()
            };
            let scene = sdfest::export::SceneFile::read(&scene_path)?;
            // A latent only means something to the model it came from.
            for o in &scene.objects {
                if let Ok(config) = registry.config(&o.category)
                    && o.latent.len() != config.latent_size
                {
                    bail!(
                        "{}: object {} ({}): latent has {} values, the {} model in {} has {}",
                        scene_path.display(),
                        o.track_id,
                        o.category,
                        o.latent.len(),
                        o.category,
                        args.models.display(),
                        config.latent_size
                    );
                }
            }
            let truth = sdfest::records::groundtruth::GroundTruth::read(&gt_path)?;
            let dir_of = |p: &std::path::Path| {
                p.parent()
                    .map(|d| d.to_path_buf())
                    .unwrap_or_else(|| PathBuf::from("."))
            };
            let evaluation = sdfest::eval::scene::evaluate_scene(
                &scene,
                &dir_of(&scene_path),
                &truth,
                &dir_of(&gt_path),
                args.points,
                args.seed,
            );
            let out = args.out.unwrap_or_else(|| dir_of(&scene_path));
            let markdown = evaluation.to_markdown();
            write_metrics(&out, &evaluation, &markdown)?;
            write_plots(&out, &[&evaluation])?;
            let mut text = markdown;
            for w in &evaluation.warnings {
                text += &format!("warning: {w}\n");
            }
            text += &format!("wrote {}/metrics.json and metrics.md\n", out.display());
            emit(&text)
        }
    }
}

/// Options of `sdfest map`.
#[derive(Args)]
struct MapArgs {
    /// An .mcap file or a sequence folder (sdfest, TUM RGB-D, Redwood .log, single RGB-D pair).
    input: PathBuf,
    /// Output folder (default: outputs/<input name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the output folder if it exists.
    #[arg(long)]
    force: bool,
    /// Models folder.
    #[arg(long, default_value = "models")]
    models: PathBuf,
    /// Category of objects found by the embedded detector (default: the best-fitting model per object).
    #[arg(long)]
    category: Option<String>,
    /// Views per object used by the fit.
    #[arg(long, default_value_t = sdfest::map::MapSettings::default().max_views)]
    views: usize,
    /// Which view seeds each object: best (highest SO(3)-grid peak) or first.
    #[arg(long, default_value = "best", value_parser = ["best", "first"])]
    init_view: String,
    /// Per-view initializer: auto (the category's initialization network where it has one, else the grid
    /// search), network, or grid (the training-free grid search against the mean shape).
    #[arg(long, default_value = "auto", value_parser = ["auto", "network", "grid"])]
    initializer: String,
    /// Orientation prior for every object: it stands upright on the support plane (by default only
    /// objects found by the embedded detector get it).
    #[arg(long, conflicts_with = "no_upright")]
    upright: bool,
    /// No upright prior, not even for objects found by the embedded detector.
    #[arg(long)]
    no_upright: bool,
    /// Iterations of the joint optimization (method §5.2 default 50).
    #[arg(long, default_value_t = sdfest::fit::optimize::FitSettings::default().iterations)]
    iterations: usize,
    /// Orientation hypotheses refined by a short fit per object (1 = the seed view's best cell only).
    #[arg(long, default_value_t = sdfest::map::MapSettings::default().hypotheses)]
    hypotheses: usize,
    /// Use every N-th frame.
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Depth beyond this is ignored by the detector, the association and the fit, metres (method §5.2: 2).
    #[arg(long, default_value_t = 2.0)]
    far_field: f64,
    /// Keep the latent at the mean shape (no shape optimization).
    #[arg(long)]
    no_shape_optimization: bool,
    #[command(flatten)]
    input_args: InputArgs,
}

/// Progress bars of the mapping stages.
struct MapBars {
    bar: std::sync::Mutex<Option<ProgressBar>>,
}

impl sdfest::map::MapProgress for MapBars {
    fn start(&self, stage: &'static str, total: u64) {
        if let Ok(mut b) = self.bar.lock() {
            *b = Some(progress_bar(total, stage));
        }
    }
    fn step(&self) {
        if let Ok(b) = self.bar.lock()
            && let Some(b) = b.as_ref()
        {
            b.inc(1);
        }
    }
    fn finish(&self) {
        if let Ok(mut b) = self.bar.lock()
            && let Some(b) = b.take()
        {
            b.finish_and_clear();
        }
    }
}

fn run_map(args: MapArgs) -> Result<()> {
    use sdfest::map::{InitView, MapSettings};
    let started = std::time::Instant::now();
    let mut options = args.input_args.read_options()?;
    // Frames without a pose are skipped by the pipeline (a lone unposed frame defines the world).
    if options.missing_pose == MissingPose::Skip {
        options.missing_pose = MissingPose::Keep;
    }
    let out = match args.out {
        Some(o) => o,
        None => {
            let stem = args
                .input
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "map".into());
            PathBuf::from("outputs").join(stem)
        }
    };
    if !(args.far_field > 0.0 && args.far_field.is_finite()) {
        bail!(
            "--far-field must be a positive distance in metres, got {}",
            args.far_field
        );
    }
    // Checked before any work: a run that would overwrite its input or a non-run folder stops here.
    let run_dir =
        sdfest::export::RunDir::create(&out, args.force, &[args.input.as_path(), &args.models])?;
    // The reader's errors name the file, topic or frame.
    let sequence = sdfest::io::Sequence::open(&args.input, &options)?;
    let defaults = MapSettings::default();
    let settings = MapSettings {
        detector: sdfest::segment::DetectorSettings {
            far_field: args.far_field,
            ..defaults.detector
        },
        tracker: sdfest::track::TrackerSettings {
            far_field: args.far_field,
            ..defaults.tracker
        },
        max_views: args.views,
        init_view: if args.init_view == "first" {
            InitView::First
        } else {
            InitView::Best
        },
        initializer: parse_initializer(&args.initializer),
        upright: if args.upright {
            sdfest::map::UprightPrior::Always
        } else if args.no_upright {
            sdfest::map::UprightPrior::Off
        } else {
            sdfest::map::UprightPrior::Detected
        },
        category: args.category,
        hypotheses: args.hypotheses,
        frame_stride: args.stride,
        fit: sdfest::fit::optimize::FitSettings {
            iterations: args.iterations,
            shape_optimization: !args.no_shape_optimization,
            ..defaults.fit
        },
        ..defaults
    };
    let registry = sdfest::shape::registry::ModelRegistry::new(&args.models);
    let bars = MapBars {
        bar: std::sync::Mutex::new(None),
    };
    let result = sdfest::map::map_sequence(&sequence, &registry, &settings, &bars)?;
    let bar = progress_bar(0, "export");
    bar.tick();
    // The summary is printed from the scene file as written (objects whose mesh could not be exported are
    // listed as skipped there, and its warnings hold the pipeline's and the export's).
    let (scene, report) = sdfest::export::write_map(
        run_dir.path(),
        &result,
        Some(&sequence),
        &args.input.display().to_string(),
    )?;
    bar.finish_and_clear();
    let notes = run_dir.notes().to_vec();
    let dest = run_dir.commit()?;
    let mut text = String::new();
    text += &format!(
        "mapped {} ({} frames, {} tracks): {} objects\n",
        args.input.display(),
        scene.frames,
        result.tracks,
        scene.objects.len()
    );
    for o in &scene.objects {
        let p = o.world_from_object.translation;
        text += &format!(
            "  {:<8} track {:>2}  at ({:+.3}, {:+.3}, {:+.3}) m  scale {:.3} m  score {:.2}  views {}/{}\n",
            o.category,
            o.track_id,
            p[0],
            p[1],
            p[2],
            o.scale_m,
            o.score,
            o.views_used.len(),
            o.residuals.len()
        );
    }
    for s in &scene.skipped {
        text += &format!("  skipped track {}: {}\n", s.track_id, s.reason);
    }
    for w in &scene.warnings {
        text += &format!("  warning: {w}\n");
    }
    for n in &notes {
        text += &format!("  note: {n}\n");
    }
    let t = &scene.timings;
    text += &format!(
        "time: detect {:.2} s, track {:.2} s, init {:.2} s, fit {:.2} s, export {:.2} s (total {:.2} s)\n",
        t.detect_s,
        t.track_s,
        t.init_s,
        t.fit_s,
        t.export_s,
        started.elapsed().as_secs_f64()
    );
    text += &format!(
        "wrote {} ({} files: scene.json, scene.glb, scene.xml, scene.urdf, objects/, collision/, urdf/, overlays/)\n",
        dest.display(),
        report.files.len()
    );
    emit(&text)
}

/// Options for reading a recording.
#[derive(Args, Clone)]
struct InputArgs {
    /// MCAP depth image topic (sensor_msgs/msg/Image, 16UC1 mm or 32FC1 m).
    #[arg(long, default_value_t = McapTopics::default().depth)]
    depth_topic: String,
    /// MCAP color image topic.
    #[arg(long, default_value_t = McapTopics::default().color)]
    color_topic: String,
    /// MCAP CameraInfo topic of the depth image.
    #[arg(long, default_value_t = McapTopics::default().camera_info)]
    camera_info_topic: String,
    /// MCAP instance label image topic (mono16/16UC1).
    #[arg(long, default_value_t = McapTopics::default().masks)]
    mask_topic: String,
    /// MCAP vision_msgs/msg/Detection2DArray topic with each label's category.
    #[arg(long, default_value_t = McapTopics::default().detections)]
    detections_topic: String,
    /// Fixed frame of the /tf tree (default: its root).
    #[arg(long)]
    fixed_frame: Option<String>,
    /// Intrinsics for formats without them: "fx,fy,cx,cy,width,height" (pixels; pixel centres at integers).
    #[arg(long)]
    intrinsics: Option<String>,
    /// Depth PNG units per metre where the format does not fix them (TUM 5000, Redwood 1000).
    #[arg(long)]
    depth_scale: Option<f64>,
    /// Fail on frames without a camera pose instead of skipping them with a warning.
    #[arg(long)]
    require_poses: bool,
}

impl InputArgs {
    fn read_options(&self) -> Result<ReadOptions> {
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
                masks: self.mask_topic.clone(),
                detections: self.detections_topic.clone(),
                fixed_frame: self.fixed_frame.clone(),
            },
            camera,
            depth_units_per_metre: self.depth_scale,
        })
    }
}

fn parse_intrinsics(s: &str) -> Result<PinholeCamera> {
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

/// Writes to stdout, returning write errors (a closed pipe) instead of panicking like `print!`.
fn emit(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())?;
    out.flush()?;
    Ok(())
}

fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:>10} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// glibc returns freed blocks above 128 KiB (adaptively up to 32 MiB) to the kernel and trims the heap
/// top, so every training step's multi-megabyte activations were page-faulted in again: 28 % of a step in
/// the kernel. Keeping them in the heap made `train init` steps 1.6× faster (measured 199 → 126 ms).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    /// Largest mmap threshold glibc accepts on 64-bit (HEAP_MAX_SIZE / 2).
    const MMAP_THRESHOLD: i32 = 32 << 20;
    /// Free memory at the heap top kept before trimming.
    const TRIM_THRESHOLD: i32 = 1 << 30;
    // SAFETY: mallopt only changes allocator tunables; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
        libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}

fn main() -> std::process::ExitCode {
    keep_freed_memory();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        // A closed stdout (`sdfest inspect … | head`) is not an error of the command.
        Err(e)
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) =>
        {
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Map(args) => run_map(args)?,
        Command::Eval(args) => run_eval(args)?,
        Command::Inspect { path, json, input } => {
            let options = input.read_options()?;
            let bar = progress_bar(0, "frames");
            let report = sdfest::io::inspect::inspect(&path, &options, |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })?;
            bar.finish_and_clear();
            let text = if json {
                format!("{}\n", serde_json::to_string_pretty(&report)?)
            } else {
                report.to_string()
            };
            emit(&text)?;
        }
        Command::Synth(SynthCommand::Shapes {
            category,
            train,
            held_out,
            seed,
            resolution,
            out,
        }) => {
            let family = sdfest::synth::ShapeFamily::from_name(&category).with_context(|| {
                let names: Vec<&str> = sdfest::synth::ShapeFamily::ALL
                    .iter()
                    .map(|f| f.name())
                    .collect();
                format!(
                    "unknown category '{category}': procedural families are {}",
                    names.join(", ")
                )
            })?;
            let bar = progress_bar((train + held_out) as u64, "shapes");
            let start = std::time::Instant::now();
            let manifest = sdfest::synth::dataset::generate_procedural(
                family,
                train,
                held_out,
                seed,
                resolution,
                &out,
                &|done, _| bar.set_position(done as u64),
            )?;
            bar.finish_and_clear();
            let secs = start.elapsed().as_secs_f64();
            println!(
                "{} {category} shapes ({} rejected) as {resolution}³ SDFs in {secs:.1} s ({:.2} s per shape) -> {}",
                manifest.shapes.len(),
                manifest.rejected.len(),
                secs / (train + held_out).max(1) as f64,
                out.display()
            );
            for (name, reason) in &manifest.rejected {
                println!("  rejected {name}: {reason}");
            }
        }
        Command::Synth(SynthCommand::Scene {
            out,
            mcap,
            objects,
            categories,
            frames,
            seed,
            table,
            unconstrained,
            mask_noise,
            exact_depth,
            size,
            orbit_radius,
            orbit_height,
            arc,
            intrinsics,
        }) => {
            if out.is_none() && mcap.is_none() {
                bail!("nothing to write: give --out FOLDER and/or --mcap FILE");
            }
            let categories = if categories.is_empty() {
                sdfest::synth::ShapeFamily::ALL.to_vec()
            } else {
                categories
                    .iter()
                    .map(|c| parse_family(c))
                    .collect::<Result<_>>()?
            };
            let (w, h) = parse_pair(&size, "--size")?;
            if w.fract() != 0.0 || h.fract() != 0.0 {
                bail!("--size '{size}': whole pixels expected");
            }
            let f = 525.0 * w / 640.0;
            let spec = sdfest::synth::scene::SceneSpec {
                categories,
                objects,
                table_size_m: parse_pair(&table, "--table")?,
                upright: !unconstrained,
                seed,
                frames,
                orbit_radius_m: orbit_radius,
                orbit_height_m: orbit_height,
                orbit_arc_deg: arc,
                camera: match intrinsics.as_deref() {
                    Some(s) => parse_intrinsics(s)?,
                    None => {
                        PinholeCamera::new(w as u32, h as u32, f, f, w / 2.0 - 0.5, h / 2.0 - 0.5)
                    }
                },
                sensor: if exact_depth {
                    sdfest::synth::sensor::SensorModel::exact()
                } else {
                    Default::default()
                },
                mask_noise,
                ..Default::default()
            };
            let start = std::time::Instant::now();
            let scene = sdfest::synth::scene::Scene::generate(&spec)?;
            let bar = progress_bar(frames as u64, "frames");
            let written = scene.write(out.as_deref(), mcap.as_deref(), &|done, _| {
                bar.set_position(done as u64)
            })?;
            bar.finish_and_clear();
            let names: Vec<String> = scene
                .objects
                .iter()
                .map(|o| format!("{}#{}", o.family, o.id))
                .collect();
            println!(
                "scene with {} objects ({}), {frames} frames in {:.1} s",
                names.len(),
                names.join(", "),
                start.elapsed().as_secs_f64()
            );
            for p in written {
                println!("  wrote {}", p.display());
            }
        }
        Command::Train(TrainCommand::Vae {
            category,
            dataset,
            models,
            out,
            iterations,
            batch_size,
            learning_rate,
            seed,
            checkpoint_every,
            resume,
            init,
            meshes,
            shapes,
            kld_weight,
            kld_warm_up,
        }) => {
            let dataset = dataset.unwrap_or_else(|| PathBuf::from("data/shapes").join(&category));
            if let Some(dir) = &meshes
                && !dataset.join("manifest.json").is_file()
            {
                let files = sdfest::synth::dataset::collect_mesh_files(std::slice::from_ref(dir))?;
                if files.is_empty() {
                    bail!(
                        "no mesh files (.obj, .stl, .ply, .gltf, .glb) under {}",
                        dir.display()
                    );
                }
                let bar = progress_bar(files.len() as u64, "meshes");
                let manifest = sdfest::synth::dataset::generate_from_meshes(
                    &category,
                    &files,
                    10,
                    64,
                    &dataset,
                    &|d, _| bar.set_position(d as u64),
                )?;
                bar.finish_and_clear();
                for (name, reason) in &manifest.rejected {
                    println!("  skipped {name}: {reason}");
                }
                if manifest.shapes.is_empty() {
                    bail!(
                        "none of the {} meshes under {} could be used",
                        files.len(),
                        dir.display()
                    );
                }
                println!(
                    "{} of {} meshes converted -> {}",
                    manifest.shapes.len(),
                    files.len(),
                    dataset.display()
                );
            }
            if !dataset.join("manifest.json").is_file() {
                let family = parse_family(&category).with_context(|| {
                    format!(
                        "no dataset at {} and no procedural family to generate one",
                        dataset.display()
                    )
                })?;
                let held_out = (shapes / 10).max(1);
                let bar = progress_bar((shapes + held_out) as u64, "shapes");
                sdfest::synth::dataset::generate_procedural(
                    family,
                    shapes,
                    held_out,
                    seed,
                    64,
                    &dataset,
                    &|d, _| bar.set_position(d as u64),
                )?;
                bar.finish_and_clear();
                println!(
                    "generated {shapes} + {held_out} held-out {category} shapes -> {}",
                    dataset.display()
                );
            }
            let category_dir = models.join(&category);
            // Only a run in the category's own folder replaces the shipped weights.
            let install = out.is_none();
            let out = out.unwrap_or_else(|| category_dir.join("vae_training"));
            let config = sdfest::train::vae::VaeTrainConfig {
                dataset,
                out: out.clone(),
                iterations,
                batch_size,
                learning_rate,
                seed,
                checkpoint_every,
                init,
                kld_weight,
                warm_up_iterations: kld_warm_up,
                ..Default::default()
            };
            let bar = progress_bar(iterations, "iterations");
            bar.set_style(
                ProgressStyle::with_template(
                    "{msg} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            let summary = sdfest::train::vae::train_vae(&config, resume, &|it, last| {
                bar.set_position(it);
                if let Some(l) = last {
                    bar.set_message(format!(
                        "loss {:.1} (l2s {:.2} l2l {:.1} pc {:.2} kld {:.1})",
                        l.total, l.l2_small, l.l2_large, l.pc, l.kld
                    ));
                }
            })?;
            bar.finish_and_clear();
            if !install {
                println!(
                    "trained {category} VAE to iteration {} ({} this run) in {:.0} s -> {} (not installed: --out is outside {})",
                    summary.iteration,
                    summary.iterations_run,
                    summary.seconds,
                    summary.weights.display(),
                    category_dir.display()
                );
                return Ok(());
            }
            let installed =
                sdfest::train::install::install_vae(&category_dir, &category, &summary.weights)?;
            let weights = installed.weights;
            println!(
                "trained {category} VAE to iteration {} ({} this run) in {:.0} s ({:.0} ms per iteration); last loss {}",
                summary.iteration,
                summary.iterations_run,
                summary.seconds,
                1e3 * summary.seconds / summary.iterations_run.max(1) as f64,
                summary
                    .last
                    .as_ref()
                    .map_or("-".into(), |l| format!("{:.2}", l.total))
            );
            println!(
                "  weights -> {}, checkpoints and log -> {}",
                weights.display(),
                out.display()
            );
        }
        Command::Synth(SynthCommand::Multiview {
            category,
            shapes,
            views,
            seed,
            out,
        }) => {
            let family = parse_family(&category)?;
            let bar = progress_bar((shapes * views.len()) as u64, "sequences");
            let written = sdfest::synth::multiview::write_protocol_sequences(
                family,
                &category,
                shapes,
                &views,
                seed,
                &out,
                &|| bar.inc(1),
            )?;
            bar.finish_and_clear();
            println!(
                "{written} sequences ({shapes} held-out {category} shapes × views {views:?}) -> {}",
                out.display()
            );
        }
        Command::Train(TrainCommand::Init {
            category,
            models,
            out,
            iterations,
            batch_size,
            points,
            backbone,
            head,
            learning_rate,
            seed,
            checkpoint_every,
            resume,
            init,
            eval_views,
            clean_iterations,
        }) => {
            let registry = sdfest::shape::registry::ModelRegistry::new(&models);
            let model = sdfest::map::models::CategoryModel::load(&registry, &category)?;
            let category_dir = registry.dir(&category);
            let install = out.is_none();
            let out = out.unwrap_or_else(|| category_dir.join("init_training"));
            let grid_cells = sdfest::geometry::So3Grid::new(1)?.len();
            let config = sdfest::train::init::InitTrainConfig {
                iterations,
                batch_size,
                max_points: points,
                learning_rate,
                seed,
                checkpoint_every,
                init,
                clean_iterations,
                network: sdfest::init::network::InitNetConfig {
                    backbone,
                    head,
                    cells: grid_cells,
                    ..Default::default()
                },
                ..sdfest::train::init::InitTrainConfig::new(&category, out.clone())
            };
            let views = sdfest::train::init::category_views(&model.config);
            views.validate().with_context(|| {
                registry
                    .dir(&category)
                    .join(sdfest::shape::registry::CATEGORY_FILE)
                    .display()
                    .to_string()
            })?;
            let bar = progress_bar(iterations, "iterations");
            bar.set_style(
                ProgressStyle::with_template(
                    "{msg} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            let summary = sdfest::train::init::train_init(
                &config,
                &model.decoder,
                &views,
                resume,
                &|it, last| {
                    bar.set_position(it);
                    if let Some(l) = last {
                        bar.set_message(format!(
                            "loss {:.2} (latent {:.3}, position rms {:.1} mm, scale rms {:.1} mm, orientation CE {:.2}) {} points",
                            l.loss.total,
                            l.loss.latent,
                            1e3 * (3.0 * l.loss.position).sqrt(),
                            1e3 * l.loss.scale.sqrt(),
                            l.loss.orientation,
                            l.points
                        ));
                    }
                },
            )?;
            bar.finish_and_clear();
            println!(
                "trained {category} initialization network to iteration {} ({} this run) in {:.0} s ({:.0} ms per iteration); last loss {}",
                summary.iteration,
                summary.iterations_run,
                summary.seconds,
                1e3 * summary.seconds / summary.iterations_run.max(1) as f64,
                summary
                    .last
                    .as_ref()
                    .map_or("-".into(), |l| format!("{:.3}", l.loss.total))
            );
            let mut weights = summary.weights.clone();
            if install {
                let installed = sdfest::train::install::install_init(
                    &category_dir,
                    &model.config,
                    &summary.weights,
                )?;
                weights = installed.weights;
                println!(
                    "  weights -> {} (named in {})",
                    weights.display(),
                    installed.config.display()
                );
            } else {
                println!(
                    "  weights -> {} (not installed: --out is outside {})",
                    weights.display(),
                    category_dir.display()
                );
            }
            println!("  checkpoints and log -> {}", out.display());
            if eval_views > 0 {
                let trained = sdfest::train::init::load_init_weights(&weights)?;
                let q = sdfest::train::init::evaluate_init(
                    &trained,
                    &model.decoder,
                    &views,
                    model.config.symmetry,
                    eval_views,
                    seed,
                    sdfest::init::network_init::INFERENCE_SUBSETS,
                )?;
                print_init_quality(&category, &q);
                let path = out.join("quality.json");
                std::fs::write(&path, serde_json::to_string_pretty(&q)?)?;
                println!("  held-out figures -> {}", path.display());
            }
        }
        Command::Train(TrainCommand::EvalInit {
            category,
            models,
            weights,
            views,
            seed,
            clean,
            subsets,
            json,
        }) => {
            let registry = sdfest::shape::registry::ModelRegistry::new(&models);
            let model = sdfest::map::models::CategoryModel::load(&registry, &category)?;
            let weights = match weights {
                Some(w) => w,
                None => registry.dir(&category).join(model.config.init.clone().with_context(|| {
                    format!(
                        "{} names no initialization network (train one with `sdfest train init --category {category}`)",
                        registry.dir(&category).join(sdfest::shape::registry::CATEGORY_FILE).display()
                    )
                })?),
            };
            let trained = sdfest::train::init::load_init_weights(&weights)?;
            let mut view_config = sdfest::train::init::category_views(&model.config);
            if clean {
                view_config.mask_noise = false;
                view_config.blur_probability = 0.0;
            }
            let q = sdfest::train::init::evaluate_init(
                &trained,
                &model.decoder,
                &view_config,
                model.config.symmetry,
                views,
                seed,
                subsets,
            )?;
            println!("{}", weights.display());
            print_init_quality(&category, &q);
            if let Some(path) = json {
                let record = serde_json::json!({
                    "weights": weights,
                    "augmented": !clean,
                    "seed": seed,
                    "subsets": subsets,
                    "quality": q,
                });
                std::fs::write(&path, serde_json::to_string_pretty(&record)?)
                    .with_context(|| format!("writing {}", path.display()))?;
                println!("  -> {}", path.display());
            }
        }
        Command::Train(TrainCommand::EvalVae {
            category,
            dataset,
            weights,
            models,
            shapes,
        }) => {
            let dataset = dataset.unwrap_or_else(|| PathBuf::from("data/shapes").join(&category));
            let ds = sdfest::synth::dataset::ShapeDataset::open(&dataset)?;
            let weights = weights
                .or_else(|| sdfest::shape::registry::latest_vae_weights(&models.join(&category)))
                .with_context(|| {
                    format!("no VAE weights in {}", models.join(&category).display())
                })?;
            let device = burn::prelude::Device::flex();
            let config = sdfest::shape::VaeConfig::default();
            let state = sdfest::shape::load_vae_safetensors(&weights, &config, &device)?
                .to_state_dict(&config)?;
            let nominal = sdfest::shape::registry::paper_category(&category)
                .map_or(0.055, |c| c.extent_mean_m / 2.0);
            let q = sdfest::train::quality::vae_quality(&state, &ds, nominal, shapes)
                .map_err(anyhow::Error::msg)?;
            println!(
                "{category} VAE ({}) on {} held-out shapes at scale {nominal:.3} m: mean chamfer {:.2} mm, mean F@1cm {:.3}, mean F@5mm {:.3} ({} without surface); the target grids themselves: F@1cm {:.3}, F@5mm {:.3}",
                weights.display(),
                q.shapes.len(),
                1e3 * q.mean_chamfer_m,
                q.mean_fscore_1cm,
                q.mean_fscore_5mm,
                q.empty,
                q.target_mean_fscore_1cm,
                q.target_mean_fscore_5mm
            );
        }
        Command::Sdf {
            meshes,
            category,
            held_out_every,
            resolution,
            out,
        } => {
            let files = sdfest::synth::dataset::collect_mesh_files(&meshes)?;
            if files.is_empty() {
                bail!("no mesh files (.obj, .stl, .ply, .gltf, .glb) under the given paths");
            }
            let bar = progress_bar(files.len() as u64, "meshes");
            let start = std::time::Instant::now();
            let manifest = sdfest::synth::dataset::generate_from_meshes(
                &category,
                &files,
                held_out_every,
                resolution,
                &out,
                &|d, _| bar.set_position(d as u64),
            )?;
            bar.finish_and_clear();
            let secs = start.elapsed().as_secs_f64();
            for (name, reason) in &manifest.rejected {
                println!("  skipped {name}: {reason}");
            }
            println!(
                "{} of {} meshes converted to {resolution}³ SDFs ({} rejected) in {secs:.1} s ({:.2} s per mesh) -> {}",
                manifest.shapes.len(),
                files.len(),
                manifest.rejected.len(),
                secs / files.len() as f64,
                out.display()
            );
        }
    }
    Ok(())
}

fn print_init_quality(category: &str, q: &sdfest::train::init::InitQuality) {
    println!(
        "{category} initialization network on {} held-out synthetic views: median position error {:.1} mm, median scale error {:.1} mm ({:.1} %), top-1 cell {:.1} %, with neighbours {:.1} %{}, median rotation error {:.1}°, median latent RMS {:.2}",
        q.views,
        1e3 * q.median_position_error_m,
        1e3 * q.median_scale_error_m,
        100.0 * q.median_relative_scale_error,
        100.0 * q.top1_cell,
        100.0 * q.top1_with_neighbours,
        q.symmetric_with_neighbours
            .map_or(String::new(), |s| format!(
                ", symmetry axis within the neighbour radius {:.1} %",
                100.0 * s
            )),
        q.median_rotation_error_deg,
        q.median_latent_rms
    );
}
