//! `sdfest train`: the VAE and initialization-network trainers and their held-out evaluations.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use indicatif::ProgressStyle;

use super::args::*;
use super::{emit, parse_family, progress_bar};

/// Runs one `sdfest train` command.
pub fn run(command: TrainCommand) -> Result<()> {
    match command {
        TrainCommand::Vae(args) => vae(args),
        TrainCommand::Init(args) => init(args),
        TrainCommand::EvalInit(args) => eval_init(args),
        TrainCommand::EvalVae(args) => eval_vae(args),
        TrainCommand::Objectness(args) => objectness(args),
        TrainCommand::EvalObjectness(args) => eval_objectness(args),
        TrainCommand::Prototypes(args) => prototypes(args),
    }
}

/// `TrainCommand::Vae`.
fn vae(args: VaeArgs) -> Result<()> {
    let VaeArgs {
        run:
            TrainRunArgs {
                category,
                models,
                out,
                learning_rate,
                seed,
                checkpoint_every,
                resume,
                init,
            },
        dataset,
        iterations,
        batch_size,
        meshes,
        shapes,
        kld_weight,
        kld_warm_up,
    } = args;
    let dataset = dataset.unwrap_or_else(|| PathBuf::from("data/shapes").join(&category));
    prepare_dataset(&category, &dataset, meshes.as_deref(), shapes, seed)?;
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
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}")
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
    Ok(())
}

/// `TrainCommand::Init`.
fn init(args: InitArgs) -> Result<()> {
    let InitArgs {
        run:
            TrainRunArgs {
                category,
                models,
                out,
                learning_rate,
                seed,
                checkpoint_every,
                resume,
                init,
            },
        iterations,
        batch_size,
        points,
        backbone,
        head,
        eval_views,
        clean_iterations,
    } = args;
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
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}")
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
        let installed =
            sdfest::train::install::install_init(&category_dir, &model.config, &summary.weights)?;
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
        held_out_figures(&category, &model, &views, &weights, eval_views, seed, &out)?;
    }
    Ok(())
}

/// `TrainCommand::EvalInit`.
fn eval_init(args: EvalInitArgs) -> Result<()> {
    let EvalInitArgs {
        category,
        models,
        weights,
        views,
        seed,
        clean,
        subsets,
        json,
    } = args;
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
    Ok(())
}

/// `TrainCommand::EvalVae`.
fn eval_vae(args: EvalVaeArgs) -> Result<()> {
    let EvalVaeArgs {
        category,
        dataset,
        weights,
        models,
        shapes,
    } = args;
    let dataset = dataset.unwrap_or_else(|| PathBuf::from("data/shapes").join(&category));
    let ds = sdfest::synth::dataset::ShapeDataset::open(&dataset)?;
    let weights = weights
        .or_else(|| sdfest::shape::registry::latest_vae_weights(&models.join(&category)))
        .with_context(|| format!("no VAE weights in {}", models.join(&category).display()))?;
    let device = burn::prelude::Device::flex();
    let config = sdfest::shape::VaeConfig::default();
    let state =
        sdfest::shape::load_vae_safetensors(&weights, &config, &device)?.to_state_dict(&config)?;
    let nominal =
        sdfest::shape::registry::paper_category(&category).map_or(0.055, |c| c.extent_mean_m / 2.0);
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
    Ok(())
}

/// `TrainCommand::Prototypes`: the category's configured VAE encodes the dataset; the file goes beside
/// the weights as `prototypes.json` and is named in `category.toml`.
fn prototypes(args: PrototypesArgs) -> Result<()> {
    let PrototypesArgs {
        category,
        models,
        dataset,
        count,
    } = args;
    let registry = sdfest::shape::registry::ModelRegistry::new(&models);
    let config = registry.config(&category)?;
    let dir = registry.dir(&category);
    let weights = dir.join(&config.vae);
    let bytes =
        std::fs::read(&weights).with_context(|| format!("cannot read {}", weights.display()))?;
    let device = burn::prelude::Device::flex();
    let vae_config = sdfest::shape::VaeConfig {
        latent_size: config.latent_size,
        ..sdfest::shape::VaeConfig::default()
    };
    let state = sdfest::shape::load_vae_safetensors(&weights, &vae_config, &device)?
        .to_state_dict(&vae_config)?;
    let dataset = dataset.unwrap_or_else(|| PathBuf::from("data/shapes").join(&category));
    let ds = sdfest::synth::dataset::ShapeDataset::open(&dataset)?;
    let bar = progress_bar(0, "shapes encoded");
    let chosen = sdfest::train::prototypes::choose_prototypes(
        &state,
        &bytes,
        &weights.display().to_string(),
        &ds,
        &dataset.display().to_string(),
        count,
        &|done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
    )?;
    bar.finish_and_clear();
    let relative = std::path::Path::new(&config.vae).with_file_name("prototypes.json");
    let out = dir.join(&relative);
    sdfest::train::prototypes::write_prototypes(&out, &chosen)?;
    let toml =
        sdfest::train::install::install_prototypes(&dir, &config, &relative.display().to_string())?;
    println!(
        "{category}: {} of {} training shapes of {} kept as latent prototypes (covering radius {:.2}) -> {}, named in {}",
        chosen.latents.len(),
        chosen.encoded_shapes,
        dataset.display(),
        chosen.covering_radius,
        out.display(),
        toml.display()
    );
    Ok(())
}

pub fn print_init_quality(category: &str, q: &sdfest::train::init::InitQuality) {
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

/// The training dataset of `train vae`: `dataset` as it is when it has a manifest, else converted from
/// `meshes` (every 10th held out), else generated from the category's procedural family.
fn prepare_dataset(
    category: &str,
    dataset: &std::path::Path,
    meshes: Option<&std::path::Path>,
    shapes: usize,
    seed: u64,
) -> Result<()> {
    if let Some(dir) = meshes
        && !dataset.join("manifest.json").is_file()
    {
        let files = sdfest::synth::dataset::collect_mesh_files(&[dir.to_path_buf()])?;
        if files.is_empty() {
            bail!(
                "no mesh files (.obj, .stl, .ply, .gltf, .glb) under {}",
                dir.display()
            );
        }
        let bar = progress_bar(files.len() as u64, "meshes");
        let manifest = sdfest::synth::dataset::generate_from_meshes(
            category,
            &files,
            10,
            64,
            dataset,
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
        let family = parse_family(category).with_context(|| {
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
            false,
            dataset,
            &|d, _| bar.set_position(d as u64),
        )?;
        bar.finish_and_clear();
        println!(
            "generated {shapes} + {held_out} held-out {category} shapes -> {}",
            dataset.display()
        );
    }
    Ok(())
}

/// The held-out figures of a just-trained network (`eval_views` views from `seed`), printed and written
/// to `out/quality.json`.
fn held_out_figures(
    category: &str,
    model: &sdfest::map::CategoryModel,
    views: &sdfest::train::init_views::ViewConfig,
    weights: &std::path::Path,
    eval_views: usize,
    seed: u64,
    out: &std::path::Path,
) -> Result<()> {
    let trained = sdfest::train::init::load_init_weights(weights)?;
    let q = sdfest::train::init::evaluate_init(
        &trained,
        &model.decoder,
        views,
        model.config.symmetry,
        eval_views,
        seed,
        sdfest::init::network_init::INFERENCE_SUBSETS,
    )?;
    print_init_quality(category, &q);
    let path = out.join("quality.json");
    std::fs::write(&path, serde_json::to_string_pretty(&q)?)?;
    println!("  held-out figures -> {}", path.display());
    Ok(())
}

/// `TrainCommand::Objectness`.
fn objectness(args: ObjectnessArgs) -> Result<()> {
    use sdfest::train::objectness::{ObjectnessPhase, ObjectnessTrainConfig, train_objectness};
    let config = ObjectnessTrainConfig {
        scenes: args.scenes,
        eval_scenes: args.eval_scenes,
        iterations: args.iterations,
        seed: args.seed,
        none_share: args.none_share,
        shapes: if args.broadened {
            sdfest::synth::scene::ShapeSource::Broadened
        } else {
            sdfest::synth::scene::ShapeSource::Procedural
        },
        ..ObjectnessTrainConfig::new(args.out.clone())
    };
    let bars = [
        progress_bar(args.scenes, "scenes"),
        progress_bar(args.eval_scenes, "held out"),
        progress_bar(args.iterations, "iterations"),
    ];
    let summary = train_objectness(&config, args.resume, &|phase, done, _| {
        let bar = &bars[match phase {
            ObjectnessPhase::TrainingScenes => 0,
            ObjectnessPhase::HeldOutScenes => 1,
            ObjectnessPhase::Training => 2,
        }];
        bar.set_position(done);
    })?;
    for b in &bars {
        b.finish_and_clear();
    }
    let q = &summary.quality;
    let mut text = format!(
        "trained the objectness classifier to iteration {} ({:.0} s): held-out accuracy {:.3}, object precision {:.3}, recall {:.3}\n",
        summary.iteration, summary.seconds, q.accuracy, q.object_precision, q.object_recall
    );
    text += &format!(
        "training clusters per class: {:?} ({:?})\nheld-out confusion (rows true, columns predicted):\n",
        q.training_counts, q.classes
    );
    for (name, row) in q.classes.iter().zip(&q.confusion) {
        text += &format!("  {name:>7} {row:?}\n");
    }
    text += &format!(
        "wrote {} and {}\n",
        summary.weights.display(),
        args.out
            .join(sdfest::train::objectness::QUALITY_FILE)
            .display()
    );
    emit(&text)
}

/// `TrainCommand::EvalObjectness`.
fn eval_objectness(args: EvalObjectnessArgs) -> Result<()> {
    use sdfest::train::objectness::{class_counts, confusion, read_clusters, summarize};
    let mut net = sdfest::classify::Objectness::load(&args.weights)?;
    let clusters = read_clusters(&args.clusters)?;
    let matrix = confusion(&mut net, &clusters, args.seed)?;
    let q = summarize(matrix, class_counts(&clusters), 0);
    let mut text = format!(
        "{} on {} clusters of {}: accuracy {:.3}, object precision {:.3}, recall {:.3}\nconfusion (rows true, columns predicted):\n",
        args.weights.display(),
        clusters.len(),
        args.clusters.display(),
        q.accuracy,
        q.object_precision,
        q.object_recall
    );
    for (name, row) in q.classes.iter().zip(&q.confusion) {
        text += &format!("  {name:>7} {row:?}\n");
    }
    emit(&text)
}
