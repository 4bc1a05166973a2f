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
    /// Generate synthetic data: procedural shape datasets, tabletop scenes and sequences.
    #[command(subcommand)]
    Synth(SynthCommand),
    /// Train the per-category models.
    #[command(subcommand)]
    Train(TrainCommand),
}

#[derive(Subcommand)]
enum TrainCommand {
    /// Train (or fine-tune, or resume) the SDF VAE of a category (SPEC §1.3).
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
        /// Training shapes to generate when the dataset is absent.
        #[arg(long, default_value_t = 300)]
        shapes: usize,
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
        /// Add SPEC §3.4-like boundary noise to the masks.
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
        if let Some(s) = self.depth_scale
            && !(s > 0.0 && s.is_finite())
        {
            bail!("--depth-scale must be a positive number of units per metre, got {s}");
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
    let camera = PinholeCamera::new(w as u32, h as u32, fx, fy, cx, cy);
    if !camera.is_valid() || w.fract() != 0.0 || h.fract() != 0.0 {
        bail!("--intrinsics '{s}': focal lengths and size must be positive (size in whole pixels)");
    }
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

fn main() -> std::process::ExitCode {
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
        Command::Inspect { path, json, input } => {
            let options = input.read_options()?;
            let bar = progress_bar(0, "frames");
            let report = sdfest::io::inspect::inspect(&path, &options, |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })
            .with_context(|| format!("inspecting {}", path.display()))?;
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
                camera: PinholeCamera::new(w as u32, h as u32, f, f, w / 2.0 - 0.5, h / 2.0 - 0.5),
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
            shapes,
        }) => {
            let dataset = dataset.unwrap_or_else(|| PathBuf::from("data/shapes").join(&category));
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
            std::fs::create_dir_all(&category_dir)?;
            let weights = category_dir.join(sdfest::train::vae::VAE_WEIGHTS);
            std::fs::copy(&summary.weights, &weights)
                .with_context(|| format!("copying weights to {}", weights.display()))?;
            let toml_path = category_dir.join(sdfest::shape::registry::CATEGORY_FILE);
            if !toml_path.is_file() {
                let config = sdfest::shape::registry::paper_category(&category).unwrap_or(
                    sdfest::shape::registry::CategoryConfig {
                        name: category.clone(),
                        ..sdfest::shape::registry::paper_category("mug")
                            .context("built-in mug settings")?
                    },
                );
                std::fs::write(&toml_path, toml::to_string(&config)?)?;
            }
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
    }
    Ok(())
}
