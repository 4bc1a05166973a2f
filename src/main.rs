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
    /// Generate synthetic data: procedural shape datasets (and, later, scenes and sequences).
    #[command(subcommand)]
    Synth(SynthCommand),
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
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{report}");
            }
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
    }
    Ok(())
}
