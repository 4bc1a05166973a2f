//! `sdfest train init`: trains the initialization network of one category (method §3.5) on synthetic views
//! drawn on the fly from the category's VAE ([`super::init_views`]): Adam lr 1e-3, batch 32, loss
//! `1·MSE(latent) + 1000·MSE(position) + 1000·MSE(scale) + 5·CE(orientation)`, every point set of a batch
//! subsampled without replacement to `min(smallest set, max_points)`. Checkpoints, a JSON-lines log and
//! `--resume`; deterministic for a seed (each view draws from its own seeded RNG). The weights are written
//! in PyTorch layout with PyTorch keys (`save_state_dict_safetensors`) and the architecture in the file's
//! metadata, so a file describes itself.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::prelude::Device;
use rand::SeedableRng;
use rand::seq::index::sample;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::init_views::{SyntheticView, ViewConfig, generate_view};
use super::vae::{TrainError, io_err, open_log, write_checkpoint_dir};
use crate::geometry::So3Grid;
use crate::geometry::so3_grid::geodesic_angle;
use crate::init::fast_net::{FastInitNet, InitLossTerms, InitTargets};
use crate::init::network::{InitNet, InitNetConfig};
use crate::init::network_init::predict_subsets;
use crate::optim::Adam;
use crate::shape::LATENT_SIZE;
use crate::shape::checkpoint::read_pytorch_state_dict;
use crate::shape::registry::{CategoryConfig, Symmetry};
use crate::shape::{FastDecoder, StateDict};
use crate::synth::dataset::{HELD_OUT_OFFSET, shape_seed};

pub use super::DEFAULT_CHECKPOINT_EVERY;
pub use crate::init::model::{INIT_WEIGHTS, META_CONFIG, META_POINTS};
const CHECKPOINT_DIR: &str = "checkpoint";
const LOG_FILE: &str = "log.jsonl";

/// Settings of one training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InitTrainConfig {
    /// Category (the VAE's folder name).
    pub category: String,
    /// Run folder (checkpoints, log, final weights).
    pub out: PathBuf,
    /// Total iterations (a resumed run continues to this count).
    pub iterations: u64,
    /// Sets per batch (method: 32).
    pub batch_size: usize,
    /// Most points per set (method: 2500).
    pub max_points: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Seed of every random draw.
    pub seed: u64,
    /// Log every this many iterations.
    pub log_every: u64,
    /// Checkpoint every this many iterations.
    pub checkpoint_every: u64,
    /// Architecture.
    pub network: InitNetConfig,
    /// Weights to start from (fine-tuning): an original SDFEst `.pt` state dict or our `.safetensors`.
    pub init: Option<PathBuf>,
    /// Curriculum: the first this many iterations draw views without mask noise, outliers and blur (not
    /// in the original; 0 = augmented from the start).
    #[serde(default)]
    pub clean_iterations: u64,
}

impl InitTrainConfig {
    /// Defaults for a category's run folder.
    pub fn new(category: &str, out: PathBuf) -> Self {
        Self {
            category: category.to_string(),
            out,
            iterations: 500_000,
            batch_size: 32,
            max_points: 2500,
            learning_rate: 1e-3,
            seed: 0,
            log_every: 50,
            checkpoint_every: DEFAULT_CHECKPOINT_EVERY,
            network: InitNetConfig::default(),
            init: None,
            clean_iterations: 0,
        }
    }
}

/// One log line.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct InitLogLine {
    /// Iteration.
    pub iteration: u64,
    /// Loss terms of this iteration's batch.
    pub loss: InitLossTerms,
    /// Points per set in this batch.
    pub points: usize,
    /// Adam learning rate of this iteration.
    #[serde(default)]
    pub learning_rate: f64,
    /// Seconds since this (resumed) run started.
    pub seconds: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct CheckpointState {
    iteration: u64,
    config: InitTrainConfig,
    adam_lr: f64,
    adam_step: u64,
}

/// What a finished run did.
#[derive(Debug, Clone)]
pub struct InitTrainSummary {
    /// Last iteration.
    pub iteration: u64,
    /// Iterations this call ran.
    pub iterations_run: u64,
    /// Wall time of this call, seconds.
    pub seconds: f64,
    /// Last log line.
    pub last: Option<InitLogLine>,
    /// Final weights.
    pub weights: PathBuf,
}

fn step_err(iteration: u64) -> impl Fn(String) -> TrainError {
    move |reason| TrainError::Step { iteration, reason }
}

fn setup_err(what: &'static str) -> impl Fn(String) -> TrainError {
    move |reason| TrainError::Setting { name: what, reason }
}

pub use crate::init::model::{InitModel, load_init_weights, save_init_weights};

fn initial_weights(config: &InitTrainConfig) -> Result<FastInitNet, TrainError> {
    let wrong = |path: &Path, e: String| TrainError::BadCheckpoint {
        path: path.to_path_buf(),
        reason: e,
    };
    match &config.init {
        Some(p) if p.extension().is_some_and(|e| e == "pt" || e == "pth") => {
            let dict = read_pytorch_state_dict(p)?;
            FastInitNet::from_state_dict(&config.network, &dict)
                .map_err(|e| wrong(p, e.to_string()))
        }
        Some(p) => {
            let model = load_init_weights(p)?;
            if model.net.config() != &config.network {
                return Err(wrong(
                    p,
                    format!(
                        "architecture {:?} differs from the requested {:?}",
                        model.net.config(),
                        config.network
                    ),
                ));
            }
            Ok(model.net)
        }
        None => random_init_net(&config.network, config.seed),
    }
}

/// A network of this architecture with burn's default initializers (Kaiming-uniform Linear, as
/// PyTorch), seeded.
pub(crate) fn random_init_net(
    network: &InitNetConfig,
    seed: u64,
) -> Result<FastInitNet, TrainError> {
    let device = Device::flex();
    device.seed(seed);
    let net = InitNet::new(network, &device).map_err(|e| TrainError::Setting {
        name: "network",
        reason: e.to_string(),
    })?;
    let dict = burn_state_dict(&net)?;
    FastInitNet::from_state_dict(network, &dict)
        .map_err(|e| setup_err("initial weights")(e.to_string()))
}

/// The burn module's weights as a PyTorch-layout state dict.
fn burn_state_dict(net: &InitNet) -> Result<StateDict, TrainError> {
    use crate::shape::StateEntry;
    let read = |t: burn::tensor::Tensor<1>| -> Result<Vec<f32>, TrainError> {
        t.into_data()
            .try_into_vec::<f32>()
            .map_err(|e| setup_err("initial weights")(format!("{e:?}")))
    };
    let mut entries = Vec::new();
    let linear = |l: &burn::nn::Linear, prefix: String| -> Result<Vec<StateEntry>, TrainError> {
        let [d_in, d_out] = l.weight.dims();
        let w = l.weight.val().transpose().reshape([d_in * d_out]);
        let b = l
            .bias
            .as_ref()
            .map(|b| b.val())
            .ok_or_else(|| setup_err("initial weights")(format!("{prefix} has no bias")))?;
        Ok(vec![
            StateEntry {
                key: format!("{prefix}.weight"),
                shape: vec![d_out, d_in],
                values: read(w)?,
            },
            StateEntry {
                key: format!("{prefix}.bias"),
                shape: vec![d_out],
                values: read(b)?,
            },
        ])
    };
    for (i, l) in net.backbone.linear_layers.iter().enumerate() {
        entries.extend(linear(l, format!("_backbone._linear_layers.{i}"))?);
    }
    for (i, l) in net.head.linear_layers.iter().enumerate() {
        entries.extend(linear(l, format!("_head._linear_layers.{i}"))?);
    }
    entries.extend(linear(&net.head.final_layer, "_head._final_layer".into())?);
    // Batch norms start at PyTorch's defaults: γ = 1, β = 0, running mean 0, running variance 1.
    let bn_prefixes = net
        .backbone
        .bn_layers
        .iter()
        .enumerate()
        .map(|(i, b)| (format!("_backbone._bn_layers.{i}"), b.weight.dims()[0]))
        .chain(
            net.head
                .bn_layers
                .iter()
                .enumerate()
                .map(|(i, b)| (format!("_head._bn_layers.{i}"), b.weight.dims()[0])),
        );
    for (prefix, c) in bn_prefixes {
        for (name, v) in [
            ("weight", 1.0),
            ("bias", 0.0),
            ("running_mean", 0.0),
            ("running_var", 1.0),
        ] {
            entries.push(StateEntry {
                key: format!("{prefix}.{name}"),
                shape: vec![c],
                values: vec![v; c],
            });
        }
    }
    Ok(StateDict { entries })
}

/// Draws the views of one batch (or of an evaluation set): view `i` of batch `iteration` from its own RNG.
pub fn draw_views(
    decoder: &FastDecoder,
    views: &ViewConfig,
    grid: &So3Grid,
    seed: u64,
    iteration: u64,
    count: usize,
) -> Result<Vec<SyntheticView>, TrainError> {
    (0..count)
        .into_par_iter()
        .map(|i| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(
                shape_seed(seed, iteration),
                i as u64,
            ));
            generate_view(decoder, views, grid, &mut rng)
                .map_err(|e| step_err(iteration)(e.to_string()))
        })
        .collect()
}

/// method §3.5 collate: every set subsampled without replacement to `min(smallest set, max_points)`.
/// Returns the `(B·M, 3)` points, M and the targets.
pub fn collate(
    views: &[SyntheticView],
    max_points: usize,
    seed: u64,
) -> (Vec<f32>, usize, InitTargets) {
    let m = views
        .iter()
        .map(|v| v.points.len())
        .min()
        .unwrap_or(0)
        .min(max_points);
    let mut points = Vec::with_capacity(views.len() * m * 3);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut targets = InitTargets {
        latent: Vec::with_capacity(views.len() * LATENT_SIZE),
        position: Vec::with_capacity(views.len() * 3),
        scale: Vec::with_capacity(views.len()),
        cell: Vec::with_capacity(views.len()),
    };
    for v in views {
        for i in sample(&mut rng, v.points.len(), m).into_iter() {
            points.extend_from_slice(&v.points[i]);
        }
        targets.latent.extend_from_slice(&v.latent);
        targets.position.extend_from_slice(&v.position);
        targets.scale.push(v.scale);
        targets.cell.push(v.cell);
    }
    (points, m, targets)
}

fn write_checkpoint(
    run: &Path,
    net: &FastInitNet,
    adam: &Adam,
    meta: &CheckpointState,
) -> Result<(), TrainError> {
    write_checkpoint_dir(run, CHECKPOINT_DIR, adam, meta, |weights| {
        Ok(save_init_weights(net, meta.config.max_points, weights)?)
    })
}

fn read_checkpoint(run: &Path) -> Result<(FastInitNet, Adam, CheckpointState), TrainError> {
    read_net_checkpoint(
        &run.join(CHECKPOINT_DIR),
        load_init_weights,
        |m: &CheckpointState| (m.adam_lr, m.adam_step),
    )
}

/// A PointNet run's checkpoint folder (`state.json`, `weights.safetensors`, `adam.bin`): the network
/// read by `load`, the optimizer at the learning rate and step `adam_of` reads from the state.
pub(crate) fn read_net_checkpoint<M: serde::de::DeserializeOwned>(
    dir: &Path,
    load: impl Fn(&Path) -> Result<crate::init::model::InitModel, crate::init::model::InitWeightsError>,
    adam_of: impl Fn(&M) -> (f64, u64),
) -> Result<(FastInitNet, Adam, M), TrainError> {
    let meta_path = dir.join("state.json");
    let text = std::fs::read_to_string(&meta_path).map_err(io_err("read", &meta_path))?;
    let meta: M = serde_json::from_str(&text).map_err(|e| TrainError::BadCheckpoint {
        path: meta_path.clone(),
        reason: e.to_string(),
    })?;
    let model = load(&dir.join("weights.safetensors"))?;
    let adam_path = dir.join("adam.bin");
    let bytes = std::fs::read(&adam_path).map_err(io_err("read", &adam_path))?;
    let (lr, step) = adam_of(&meta);
    let adam = Adam::from_bytes(lr, step, &model.net.param_sizes(), &bytes).ok_or_else(|| {
        TrainError::BadCheckpoint {
            path: adam_path.clone(),
            reason: "optimizer state does not match the model".into(),
        }
    })?;
    Ok((model.net, adam, meta))
}

/// Runs (or resumes) training to `config.iterations` with the category's `decoder` and view settings.
/// `progress(iteration, last_log)` after each step.
pub fn train_init(
    config: &InitTrainConfig,
    decoder: &FastDecoder,
    views: &ViewConfig,
    resume: bool,
    progress: &dyn Fn(u64, Option<&InitLogLine>),
) -> Result<InitTrainSummary, TrainError> {
    let grid = check_settings(config, views)?;
    std::fs::create_dir_all(&config.out).map_err(io_err("create", &config.out))?;
    let (mut net, mut adam, start) =
        if resume && config.out.join(CHECKPOINT_DIR).join("state.json").is_file() {
            resume_run(config)?
        } else {
            let net = initial_weights(config)?;
            let adam = Adam::new(config.learning_rate, &net.param_sizes());
            (net, adam, 0)
        };
    let log_path = config.out.join(LOG_FILE);
    let mut log = open_log(&log_path, start)?;
    let started = Instant::now();
    let mut last = None;
    let mut it = start;
    while it < config.iterations {
        it += 1;
        let err = step_err(it);
        let clean = ViewConfig {
            mask_noise: false,
            blur_probability: 0.0,
            ..views.clone()
        };
        let views_now = if it <= config.clean_iterations {
            &clean
        } else {
            views
        };
        let batch = draw_views(
            decoder,
            views_now,
            &grid,
            config.seed,
            it,
            config.batch_size,
        )?;
        let (points, m, targets) = collate(
            &batch,
            config.max_points,
            shape_seed(config.seed ^ 0xC011, it),
        );
        let (outputs, tape) = net
            .forward(&points, batch.len(), m, true)
            .map_err(|e| err(e.to_string()))?;
        let (terms, d_out) = net
            .loss(&outputs, &targets)
            .map_err(|e| err(e.to_string()))?;
        if !terms.total.is_finite() {
            return Err(err(format!("loss is not finite ({terms:?})")));
        }
        let tape = tape.ok_or_else(|| err("no tape from a training forward".into()))?;
        let grads = net.backward(&tape, &d_out);
        let grad_refs: Vec<&[f32]> = grads.tensors.iter().map(|g| g.as_slice()).collect();
        adam.update(&mut net.params_mut(), &grad_refs)
            .map_err(|e| err(e.to_string()))?;
        if it % config.log_every == 0 || it == config.iterations {
            let line = InitLogLine {
                iteration: it,
                loss: terms,
                points: m,
                learning_rate: adam.lr,
                seconds: started.elapsed().as_secs_f64(),
            };
            let json = serde_json::to_string(&line).map_err(|e| err(e.to_string()))?;
            writeln!(log, "{json}").map_err(io_err("write", &log_path))?;
            last = Some(line);
        }
        if it % config.checkpoint_every == 0 || it == config.iterations {
            let meta = CheckpointState {
                iteration: it,
                config: config.clone(),
                adam_lr: adam.lr,
                adam_step: adam.step,
            };
            write_checkpoint(&config.out, &net, &adam, &meta)?;
        }
        progress(it, last.as_ref());
    }
    let weights = config.out.join(INIT_WEIGHTS);
    save_init_weights(&net, config.max_points, &weights)?;
    Ok(InitTrainSummary {
        iteration: it,
        iterations_run: it - start,
        seconds: started.elapsed().as_secs_f64(),
        last,
        weights,
    })
}

/// Checks the run settings and returns the SO(3) grid whose cells the network's logits are.
fn check_settings(config: &InitTrainConfig, views: &ViewConfig) -> Result<So3Grid, TrainError> {
    if config.batch_size < 2 {
        return Err(TrainError::Setting {
            name: "batch_size",
            reason: "must be at least 2 (batch norm over the batch)".into(),
        });
    }
    if config.max_points == 0 || config.log_every == 0 || config.checkpoint_every == 0 {
        return Err(TrainError::Setting {
            name: "max_points / log_every / checkpoint_every",
            reason: "must be at least 1".into(),
        });
    }
    config.network.validate().map_err(|e| TrainError::Setting {
        name: "network",
        reason: e.to_string(),
    })?;
    views
        .validate()
        .map_err(|e| setup_err("view priors")(e.to_string()))?;
    let grid = So3Grid::new(1).map_err(|e| TrainError::Setting {
        name: "grid",
        reason: e.to_string(),
    })?;
    if grid.len() != config.network.cells {
        return Err(TrainError::Setting {
            name: "network.cells",
            reason: format!(
                "{} logits for a grid of {} cells",
                config.network.cells,
                grid.len()
            ),
        });
    }
    Ok(grid)
}

/// The network, optimizer and iteration of the run folder's checkpoint, after checking that it belongs to
/// the requested run (the iteration target, curriculum and learning rate may change on resume).
fn resume_run(config: &InitTrainConfig) -> Result<(FastInitNet, Adam, u64), TrainError> {
    let (net, adam, meta) = read_checkpoint(&config.out)?;
    if net.config() != &config.network {
        return Err(TrainError::BadCheckpoint {
            path: config.out.join(CHECKPOINT_DIR),
            reason: "the checkpoint's architecture differs from the requested one".into(),
        });
    }
    // The iteration target, the curriculum and the learning rate (a manual schedule) may change on
    // resume; what defines the run may not.
    let was = &meta.config;
    let differs = [
        ("batch size", was.batch_size != config.batch_size),
        ("points", was.max_points != config.max_points),
        ("seed", was.seed != config.seed),
        ("category", was.category != config.category),
    ];
    if let Some((what, _)) = differs.iter().find(|(_, d)| *d) {
        return Err(TrainError::BadCheckpoint {
            path: config.out.join(CHECKPOINT_DIR),
            reason: format!(
                "the run was started with another {what}; resume with the run's own settings \
                     (state.json) or start a new run folder"
            ),
        });
    }
    let mut adam = adam;
    adam.lr = config.learning_rate;
    Ok((net, adam, meta.iteration))
}

/// Held-out figures of an initialization network (§3.4-style synthetic views from a seed stream that
/// training never draws).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct InitQuality {
    /// Views evaluated.
    pub views: usize,
    /// Median |position error|, metres.
    pub median_position_error_m: f64,
    /// Median |scale error|, metres.
    pub median_scale_error_m: f64,
    /// Median |scale error| / true scale.
    pub median_relative_scale_error: f64,
    /// Fraction of views whose true cell is the top-1 cell.
    pub top1_cell: f64,
    /// Fraction of views whose top-1 cell is the true cell or one of its neighbours.
    pub top1_with_neighbours: f64,
    /// Median angle between the top-1 cell's rotation and the truth, degrees (about the symmetry axis
    /// ignored for symmetric categories).
    pub median_rotation_error_deg: f64,
    /// For symmetric categories: fraction of views whose top-1 cell puts the symmetry axis within the
    /// grid's neighbour radius of the true axis.
    pub symmetric_with_neighbours: Option<f64>,
    /// Median RMS latent error.
    pub median_latent_rms: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Angle between the object's y axis under two rotations, radians.
fn axis_angle_y(a: &nalgebra::UnitQuaternion<f64>, b: &nalgebra::UnitQuaternion<f64>) -> f64 {
    let ya = a * nalgebra::Vector3::y();
    let yb = b * nalgebra::Vector3::y();
    ya.dot(&yb).clamp(-1.0, 1.0).acos()
}

/// Evaluates `model` on `count` held-out views of the category (seed stream `seed + HELD_OUT_OFFSET`),
/// each through [`predict_subsets`] (`subsets` random subsets of the training point count, outputs
/// averaged) in eval mode.
pub fn evaluate_init(
    model: &InitModel,
    decoder: &FastDecoder,
    views: &ViewConfig,
    symmetry: Symmetry,
    count: usize,
    seed: u64,
    subsets: usize,
) -> Result<InitQuality, TrainError> {
    let grid = So3Grid::new(1).map_err(|e| TrainError::Setting {
        name: "grid",
        reason: e.to_string(),
    })?;
    views
        .validate()
        .map_err(|e| setup_err("view priors")(e.to_string()))?;
    let held_out = seed.wrapping_add(HELD_OUT_OFFSET);
    let drawn = draw_views(decoder, views, &grid, held_out, 0, count)?;
    // Neighbour radius: the median over cells of the largest angle from a cell centre to one of its
    // neighbours (the maximum is dominated by the twisted south-pole cells, method §9.14).
    let radius = median(
        (0..grid.len())
            .map(|c| {
                let q = grid.quaternion(c);
                grid.neighbours(c)
                    .iter()
                    .map(|&n| geodesic_angle(&q, &grid.quaternion(n)))
                    .fold(0.0f64, f64::max)
            })
            .collect(),
    );
    let rows: Vec<ViewScore> = drawn
        .par_iter()
        .enumerate()
        .map(|(i, v)| {
            let out = predict_subsets(model, &v.points, subsets, shape_seed(held_out, i as u64))
                .map_err(|e| setup_err("evaluation")(e.to_string()))?;
            let dp: f64 = out
                .position
                .iter()
                .zip(&v.position)
                .map(|(a, b)| (a - *b as f64).powi(2))
                .sum::<f64>()
                .sqrt();
            let ds = (out.scale - v.scale as f64).abs();
            let best = out
                .probabilities
                .iter()
                .enumerate()
                .fold((0, f64::NEG_INFINITY), |(bi, bv), (i, &l)| {
                    if l > bv { (i, l) } else { (bi, bv) }
                })
                .0;
            let exact = best == v.cell;
            let near = exact || grid.neighbours(v.cell).contains(&best);
            let q_best = grid.quaternion(best);
            let (angle, sym_hit) = match symmetry {
                Symmetry::None => (geodesic_angle(&q_best, &v.rotation), near),
                Symmetry::Y => {
                    let a = axis_angle_y(&q_best, &v.rotation);
                    (a, a <= radius)
                }
            };
            let lat: f64 = out
                .latent
                .iter()
                .zip(&v.latent)
                .map(|(a, b)| ((a - b) as f64).powi(2))
                .sum::<f64>()
                / LATENT_SIZE as f64;
            Ok(ViewScore {
                position_m: dp,
                scale_m: ds,
                relative_scale: ds / v.scale as f64,
                exact,
                near,
                angle_deg: angle.to_degrees(),
                symmetric_near: sym_hit,
                latent_rms: lat.sqrt(),
            })
        })
        .collect::<Result<_, TrainError>>()?;
    let n = rows.len().max(1) as f64;
    let frac = |f: &dyn Fn(&ViewScore) -> bool| rows.iter().filter(|r| f(r)).count() as f64 / n;
    let med = |f: &dyn Fn(&ViewScore) -> f64| median(rows.iter().map(f).collect());
    Ok(InitQuality {
        views: rows.len(),
        median_position_error_m: med(&|r| r.position_m),
        median_scale_error_m: med(&|r| r.scale_m),
        median_relative_scale_error: med(&|r| r.relative_scale),
        top1_cell: frac(&|r| r.exact),
        top1_with_neighbours: frac(&|r| r.near),
        median_rotation_error_deg: med(&|r| r.angle_deg),
        symmetric_with_neighbours: (symmetry == Symmetry::Y).then(|| frac(&|r| r.symmetric_near)),
        median_latent_rms: med(&|r| r.latent_rms),
    })
}

/// Errors of one held-out view.
struct ViewScore {
    position_m: f64,
    scale_m: f64,
    relative_scale: f64,
    exact: bool,
    near: bool,
    angle_deg: f64,
    symmetric_near: bool,
    latent_rms: f64,
}

/// The category's view settings (method §3.4 priors from `category.toml`).
pub fn category_views(config: &CategoryConfig) -> ViewConfig {
    ViewConfig::for_category(config)
}
