//! `sdfest train vae`: trains the SDF VAE of one category on an SDF dataset (method §1.3): Adam lr 1e-3,
//! batch 16, loss `10·L2_small + 1·L2_large + 1·L_pc + w·KLD` (sums, δ = 0.1; the KLD weight is 0 during
//! the first 1000 iterations and 3 after; L_pc evaluates the reconstruction at surface points rendered
//! from the target under a random rotation). Checkpoints, a JSON-lines log and `--resume`; deterministic
//! for a seed (every iteration draws from its own seeded RNG, so a resumed run continues identically).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::prelude::Device;
use nalgebra::{Point3, Translation3};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::geometry::so3_grid::random_uniform_quaternion;
use crate::geometry::{PinholeCamera, Similarity};
use crate::optim::Adam;
use crate::render::render_depth;
use crate::shape::fast_vae::{FastVae, VaeLossTerms, VaeSample};
use crate::shape::{
    SdfGrid, SdfVae, StateDict, VaeConfig, load_pytorch_vae, load_vae_safetensors, save_safetensors,
};
use crate::synth::dataset::{ShapeDataset, Split, shape_seed};

/// Distance of the target from the camera in the surface-point render, normalized units (method §1.3).
const PC_RENDER_DISTANCE: f64 = 5.0;
/// Relative hit threshold of the surface-point render (method §1.3).
const PC_RENDER_THRESHOLD: f64 = 0.01;
/// From this iteration on, every checkpoint checks that the decoded mean shape still has a surface.
const COLLAPSE_CHECK_AFTER: u64 = 1000;
/// File names inside a run folder.
const CHECKPOINT_DIR: &str = "checkpoint";
const LOG_FILE: &str = "log.jsonl";
/// Final weights file name.
pub const VAE_WEIGHTS: &str = "vae.safetensors";

/// Errors of VAE training.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// File system error.
    #[error("cannot {action} {}: {cause}", path.display())]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// Underlying error.
        cause: std::io::Error,
    },
    /// The dataset cannot be used.
    #[error(transparent)]
    Dataset(#[from] crate::synth::dataset::DatasetError),
    /// Weights cannot be read or written.
    #[error(transparent)]
    Checkpoint(#[from] crate::shape::CheckpointError),
    /// An initialization-network weights file is unusable.
    #[error(transparent)]
    InitWeights(#[from] crate::init::model::InitWeightsError),
    /// The loss or gradient computation failed.
    #[error("iteration {iteration}: {reason}")]
    Step {
        /// Iteration.
        iteration: u64,
        /// Why.
        reason: String,
    },
    /// A checkpoint does not belong to this run.
    #[error("{}: {reason}", path.display())]
    BadCheckpoint {
        /// The checkpoint.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The decoder output became constant (dead ReLUs), from which training does not recover.
    #[error(
        "training collapsed at iteration {iteration}: the decoder output is constant (dead ReLUs); \
         delete the run folder and restart with another --seed"
    )]
    Collapsed {
        /// Iteration of the check.
        iteration: u64,
    },
    /// Invalid settings.
    #[error("invalid setting {name}: {reason}")]
    Setting {
        /// The setting.
        name: &'static str,
        /// Why.
        reason: String,
    },
}

pub(crate) fn io_err<'a>(
    action: &'static str,
    path: &'a Path,
) -> impl FnOnce(std::io::Error) -> TrainError + 'a {
    move |cause| TrainError::Io {
        action,
        path: path.to_path_buf(),
        cause,
    }
}

/// Settings of a VAE training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VaeTrainConfig {
    /// SDF dataset folder (`sdfest synth shapes` or `sdfest sdf`).
    pub dataset: PathBuf,
    /// Run folder: checkpoints, log and the final `vae.safetensors`.
    pub out: PathBuf,
    /// Iterations to reach (a resumed run continues to this count).
    pub iterations: u64,
    /// Samples per batch.
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Seed.
    pub seed: u64,
    /// Checkpoint interval, iterations.
    pub checkpoint_every: u64,
    /// Log interval, iterations.
    pub log_every: u64,
    /// Iterations with KLD weight 0 (a step, not a ramp).
    pub warm_up_iterations: u64,
    /// KLD weight after the warm-up.
    pub kld_weight: f32,
    /// Weights to start from: a PyTorch SDFEst checkpoint (`.pt`) or our `.safetensors` (fine-tuning).
    pub init: Option<PathBuf>,
}

impl Default for VaeTrainConfig {
    fn default() -> Self {
        Self {
            dataset: PathBuf::new(),
            out: PathBuf::new(),
            iterations: 100_000,
            batch_size: 16,
            learning_rate: 1e-3,
            seed: 0,
            checkpoint_every: super::DEFAULT_CHECKPOINT_EVERY,
            log_every: 10,
            warm_up_iterations: 1000,
            kld_weight: 3.0,
            init: None,
        }
    }
}

/// One line of `log.jsonl`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LogLine {
    /// Iteration (1-based, after the step).
    pub iteration: u64,
    /// Loss terms of the batch (sums).
    pub l2_small: f64,
    /// Squared error where |target| ≥ δ.
    pub l2_large: f64,
    /// Surface-point term.
    pub pc: f64,
    /// KL divergence.
    pub kld: f64,
    /// Weighted total.
    pub total: f64,
    /// Wall time since the run (or resume) started, seconds.
    pub seconds: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct CheckpointState {
    iteration: u64,
    config: VaeTrainConfig,
    adam_lr: f64,
    adam_step: u64,
}

/// What a finished (or stopped) run did.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// Iteration reached.
    pub iteration: u64,
    /// Iterations run in this call.
    pub iterations_run: u64,
    /// Wall time of this call, seconds.
    pub seconds: f64,
    /// Last logged losses.
    pub last: Option<LogLine>,
    /// Final weights file.
    pub weights: PathBuf,
}

/// The camera of the surface-point render: 640×480, fx = fy = 320, centred (method §1.3).
pub fn pc_render_camera() -> PinholeCamera {
    PinholeCamera::new(640, 480, 320.0, 320.0, 319.5, 239.5)
}

/// Surface points of `sdf` in normalized object coordinates: rendered at 5 units in front of the camera
/// under `rotation`, with scale 1 and the relative threshold 0.01, back-projected, moved to the object frame.
pub fn surface_points(sdf: &SdfGrid, rotation: nalgebra::UnitQuaternion<f64>) -> Vec<[f32; 3]> {
    let camera = pc_render_camera();
    let camera_from_object = Similarity::new(
        nalgebra::Isometry3::from_parts(Translation3::new(0.0, 0.0, PC_RENDER_DISTANCE), rotation),
        1.0,
    );
    let Ok(rendering) = render_depth(sdf, &camera, &camera_from_object, PC_RENDER_THRESHOLD) else {
        return Vec::new();
    };
    let w = camera.width;
    rendering
        .depth
        .data
        .iter()
        .enumerate()
        .filter(|(_, d)| **d > 0.0)
        .map(|(i, &d)| {
            let p = camera.backproject((i as u32 % w) as f64, (i as u32 / w) as f64, d as f64);
            let o = camera_from_object.inverse_transform_point(&Point3::from(p.coords));
            [o.x as f32, o.y as f32, o.z as f32]
        })
        .collect()
}

/// The training indices of iteration `it` (1-based): epochs are seeded permutations of the training set,
/// batches are consecutive slices (drop-last).
fn batch_indices(n: usize, batch: usize, seed: u64, it: u64) -> Vec<usize> {
    let per_epoch = (n / batch).max(1) as u64;
    let epoch = (it - 1) / per_epoch;
    let k = ((it - 1) % per_epoch) as usize;
    let mut perm: Vec<usize> = (0..n).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(seed ^ 0xE90C, epoch));
    for i in (1..n).rev() {
        perm.swap(i, rng.random_range(0..=i));
    }
    perm.into_iter()
        .cycle()
        .skip(k * batch)
        .take(batch)
        .collect()
}

fn standard_normal(rng: &mut impl Rng) -> f32 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

fn initial_weights(
    config: &VaeTrainConfig,
    vae_config: &VaeConfig,
    device: &Device,
) -> Result<StateDict, TrainError> {
    let vae = match &config.init {
        Some(p) if p.extension().is_some_and(|e| e == "pt" || e == "pth") => {
            load_pytorch_vae(p, vae_config, device)?
        }
        Some(p) => load_vae_safetensors(p, vae_config, device)?,
        None => {
            // burn's initializers draw from the device RNG: seed it so a run is reproducible from its seed.
            device.seed(config.seed);
            SdfVae::new(vae_config, device).map_err(crate::shape::CheckpointError::from)?
        }
    };
    Ok(vae.to_state_dict(vae_config)?)
}

fn save_weights(
    state: &StateDict,
    vae_config: &VaeConfig,
    device: &Device,
    path: &Path,
) -> Result<(), TrainError> {
    let vae = SdfVae::from_state_dict(state, vae_config, device)?;
    let tmp = path.with_extension("partial.safetensors");
    save_safetensors(&vae, &tmp)?;
    std::fs::rename(&tmp, path).map_err(io_err("rename into", path))
}

fn write_checkpoint(
    run: &Path,
    state: &StateDict,
    adam: &Adam,
    meta: &CheckpointState,
    vae_config: &VaeConfig,
    device: &Device,
) -> Result<(), TrainError> {
    write_checkpoint_dir(run, CHECKPOINT_DIR, adam, meta, |weights| {
        save_weights(state, vae_config, device, weights)
    })
}

/// Writes a checkpoint folder `run/<name>`: the weights (by `save`, to `weights.safetensors`), the Adam
/// state (`adam.bin`) and `meta` (`state.json`), staged under `<name>.partial` and swapped in whole.
pub(crate) fn write_checkpoint_dir(
    run: &Path,
    name: &str,
    adam: &Adam,
    meta: &impl Serialize,
    save: impl FnOnce(&Path) -> Result<(), TrainError>,
) -> Result<(), TrainError> {
    let final_dir = run.join(name);
    let staging = run.join(format!("{name}.partial"));
    if staging.exists() {
        std::fs::remove_dir_all(&staging).map_err(io_err("remove", &staging))?;
    }
    std::fs::create_dir_all(&staging).map_err(io_err("create", &staging))?;
    save(&staging.join("weights.safetensors"))?;
    let adam_path = staging.join("adam.bin");
    std::fs::write(&adam_path, adam.to_bytes()).map_err(io_err("write", &adam_path))?;
    let meta_path = staging.join("state.json");
    let json = serde_json::to_string_pretty(meta).map_err(|e| TrainError::BadCheckpoint {
        path: meta_path.clone(),
        reason: e.to_string(),
    })?;
    std::fs::write(&meta_path, json).map_err(io_err("write", &meta_path))?;
    replace_dir(&staging, &final_dir)
}

fn read_checkpoint(
    run: &Path,
    vae_config: &VaeConfig,
    device: &Device,
) -> Result<(StateDict, Adam, CheckpointState), TrainError> {
    let dir = run.join(CHECKPOINT_DIR);
    let meta_path = dir.join("state.json");
    let text = std::fs::read_to_string(&meta_path).map_err(io_err("read", &meta_path))?;
    let meta: CheckpointState =
        serde_json::from_str(&text).map_err(|e| TrainError::BadCheckpoint {
            path: meta_path.clone(),
            reason: e.to_string(),
        })?;
    let vae = load_vae_safetensors(dir.join("weights.safetensors"), vae_config, device)?;
    let state = vae.to_state_dict(vae_config)?;
    let adam_path = dir.join("adam.bin");
    let bytes = std::fs::read(&adam_path).map_err(io_err("read", &adam_path))?;
    let sizes: Vec<usize> = state.entries.iter().map(|e| e.values.len()).collect();
    let adam = Adam::from_bytes(meta.adam_lr, meta.adam_step, &sizes, &bytes).ok_or_else(|| {
        TrainError::BadCheckpoint {
            path: adam_path.clone(),
            reason: "optimizer state does not match the model".into(),
        }
    })?;
    Ok((state, adam, meta))
}

/// Whether the decoded mean latent has both signs (a surface).
fn is_alive(model: &FastVae, target: &SdfGrid) -> Result<bool, TrainError> {
    let step_err = |e: String| TrainError::Step {
        iteration: 0,
        reason: e,
    };
    // The reconstruction of a training shape, not the decoded latent 0: before the KL term pulls the
    // codes to the prior, latent 0 can lie where every ReLU is off without anything being wrong.
    let (mean, _) = model.encode(target).map_err(|e| step_err(e.to_string()))?;
    let sdf = model
        .decoder()
        .forward(&mean)
        .map_err(|e| step_err(e.to_string()))?;
    let (lo, hi) = sdf
        .values()
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    // A collapsed decoder (dead ReLUs) outputs one value everywhere whatever its input.
    Ok(hi - lo > COLLAPSE_SPREAD)
}

/// Spread (max − min, normalized units) of the decoded mean shape below which the decoder has collapsed.
const COLLAPSE_SPREAD: f32 = 1e-3;

/// Drops log lines past `iteration` (written after the checkpoint a resumed run restarts from), so the log
/// holds each iteration once.
fn truncate_log(path: &Path, iteration: u64) -> Result<(), TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|x| x.get("iteration").and_then(|i| i.as_u64()))
                .is_some_and(|i| i <= iteration)
        })
        .collect();
    if kept.len() != text.lines().count() {
        let body: String = kept.iter().map(|l| format!("{l}\n")).collect();
        std::fs::write(path, body).map_err(io_err("write", path))?;
    }
    Ok(())
}

/// Opens a run's JSON-lines log for appending, after dropping the lines past `iteration` (the checkpoint
/// a resumed run restarts from).
pub(crate) fn open_log(path: &Path, iteration: u64) -> Result<std::fs::File, TrainError> {
    truncate_log(path, iteration)?;
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io_err("open", path))
}

/// Moves a complete `staging` folder to `final_dir`; the old one is removed only after the new one is in
/// place, so an interrupted write leaves the previous checkpoint usable.
pub(crate) fn replace_dir(staging: &Path, final_dir: &Path) -> Result<(), TrainError> {
    let old = final_dir.with_extension("old");
    if final_dir.exists() {
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(io_err("remove", &old))?;
        }
        std::fs::rename(final_dir, &old).map_err(io_err("rename", final_dir))?;
    }
    std::fs::rename(staging, final_dir).map_err(io_err("rename into", final_dir))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io_err("remove", &old))?;
    }
    Ok(())
}

/// Runs (or resumes) VAE training to `config.iterations`. `progress(iteration, last_log)` after each step.
pub fn train_vae(
    config: &VaeTrainConfig,
    resume: bool,
    progress: &dyn Fn(u64, Option<&LogLine>),
) -> Result<TrainSummary, TrainError> {
    let (vae_config, targets) = training_targets(config)?;
    let device = Device::flex();
    std::fs::create_dir_all(&config.out).map_err(io_err("create", &config.out))?;
    let (mut state, mut adam, start_iteration) =
        if resume && config.out.join(CHECKPOINT_DIR).join("state.json").is_file() {
            let (state, adam, meta) = read_checkpoint(&config.out, &vae_config, &device)?;
            (state, adam, meta.iteration)
        } else {
            let state = initial_weights(config, &vae_config, &device)?;
            let sizes: Vec<usize> = state.entries.iter().map(|e| e.values.len()).collect();
            (state, Adam::new(config.learning_rate, &sizes), 0)
        };
    let log_path = config.out.join(LOG_FILE);
    let mut log = open_log(&log_path, start_iteration)?;
    let started = Instant::now();
    let mut last = None;
    let mut it = start_iteration;
    while it < config.iterations {
        it += 1;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(config.seed, it));
        let picks = batch_indices(targets.len(), config.batch_size, config.seed, it);
        let eps: Vec<[f32; crate::shape::LATENT_SIZE]> = picks
            .iter()
            .map(|_| std::array::from_fn(|_| standard_normal(&mut rng)))
            .collect();
        let rotations: Vec<_> = picks
            .iter()
            .map(|_| random_uniform_quaternion(&mut rng))
            .collect();
        let points: Vec<Vec<[f32; 3]>> = picks
            .par_iter()
            .zip(&rotations)
            .map(|(&i, q)| surface_points(&targets[i], *q))
            .collect();
        let batch: Vec<VaeSample> = picks
            .iter()
            .zip(&eps)
            .zip(&points)
            .map(|((&i, e), p)| VaeSample {
                target: &targets[i],
                eps: *e,
                surface_points: p,
            })
            .collect();
        let kld_weight = if it <= config.warm_up_iterations {
            0.0
        } else {
            config.kld_weight
        };
        let model = FastVae::from_state_dict(&state).map_err(|e| TrainError::Step {
            iteration: it,
            reason: e.to_string(),
        })?;
        let (terms, grads): (VaeLossTerms, StateDict) = model
            .loss_and_gradients(&batch, kld_weight)
            .map_err(|e| TrainError::Step {
                iteration: it,
                reason: e.to_string(),
            })?;
        let grad_refs: Vec<&[f32]> = grads.entries.iter().map(|e| e.values.as_slice()).collect();
        let mut param_refs: Vec<&mut [f32]> = state
            .entries
            .iter_mut()
            .map(|e| e.values.as_mut_slice())
            .collect();
        adam.update(&mut param_refs, &grad_refs)
            .map_err(|e| TrainError::Step {
                iteration: it,
                reason: e.to_string(),
            })?;
        if it % config.log_every == 0 || it == config.iterations {
            let line = LogLine {
                iteration: it,
                l2_small: terms.l2_small,
                l2_large: terms.l2_large,
                pc: terms.pc,
                kld: terms.kld,
                total: terms.total,
                seconds: started.elapsed().as_secs_f64(),
            };
            let json = serde_json::to_string(&line).map_err(|e| TrainError::Step {
                iteration: it,
                reason: e.to_string(),
            })?;
            writeln!(log, "{json}").map_err(io_err("write", &log_path))?;
            last = Some(line);
        }
        if it % config.checkpoint_every == 0 || it == config.iterations {
            if it >= COLLAPSE_CHECK_AFTER && !is_alive(&model, &targets[picks[0]])? {
                return Err(TrainError::Collapsed { iteration: it });
            }
            let meta = CheckpointState {
                iteration: it,
                config: config.clone(),
                adam_lr: adam.lr,
                adam_step: adam.step,
            };
            write_checkpoint(&config.out, &state, &adam, &meta, &vae_config, &device)?;
        }
        progress(it, last.as_ref());
    }
    let weights = config.out.join(VAE_WEIGHTS);
    save_weights(&state, &vae_config, &device, &weights)?;
    Ok(TrainSummary {
        iteration: it,
        iterations_run: it - start_iteration,
        seconds: started.elapsed().as_secs_f64(),
        last,
        weights,
    })
}

/// The training split of the run's dataset, loaded, and the VAE configuration for its resolution; errors
/// when the dataset cannot hold one batch.
fn training_targets(config: &VaeTrainConfig) -> Result<(VaeConfig, Vec<SdfGrid>), TrainError> {
    if config.batch_size == 0 {
        return Err(TrainError::Setting {
            name: "batch_size",
            reason: "must be at least 1".into(),
        });
    }
    let dataset = ShapeDataset::open(&config.dataset)?;
    let vae_config = VaeConfig {
        resolution: dataset.manifest.resolution,
        ..VaeConfig::default()
    };
    vae_config.validate().map_err(|e| TrainError::Setting {
        name: "dataset resolution",
        reason: e.to_string(),
    })?;
    let entries = dataset.entries(Split::Train);
    if entries.len() < config.batch_size {
        return Err(TrainError::Setting {
            name: "dataset",
            reason: format!(
                "{} training shapes, fewer than one batch of {}",
                entries.len(),
                config.batch_size
            ),
        });
    }
    let targets: Vec<SdfGrid> = entries
        .iter()
        .map(|e| dataset.load(e))
        .collect::<Result<_, _>>()?;
    Ok((vae_config, targets))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collapse_check_sees_a_constant_decoder() {
        // Dead ReLUs after the last fc layer: zero the weights of the layer before the convs, so every
        // voxel sees the same input and the output is one constant.
        let mut dict =
            crate::shape::checkpoint::deterministic_state_dict(&VaeConfig::default()).unwrap();
        for e in &mut dict.entries {
            if e.key.starts_with("decoder._fc_layers.2.") {
                e.values.iter_mut().for_each(|v| *v = 0.0);
            }
        }
        let sphere = SdfGrid::from_fn(64, |p| p.coords.norm() - 0.5);
        assert!(!is_alive(&FastVae::from_state_dict(&dict).unwrap(), &sphere).unwrap());
        let mug = crate::shape::registry::latest_vae_weights(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mug"),
        )
        .unwrap();
        let vae = load_vae_safetensors(mug, &VaeConfig::default(), &Device::flex()).unwrap();
        let state = vae.to_state_dict(&VaeConfig::default()).unwrap();
        assert!(is_alive(&FastVae::from_state_dict(&state).unwrap(), &sphere).unwrap());
    }
}
