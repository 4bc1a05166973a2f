//! Training of the objectness classifier ([`crate::classify`]) on what the embedded detector finds in
//! synthetic clutter scenes: objects of the six categories among distractors
//! ([`crate::synth::distractors`]) on a table, rendered with the sensor model. Each frame goes through
//! [`detect_on_support`] as at map time, and each cluster is labelled by the renderer's exact labels under
//! it: the category of the object that covers at least [`MIN_LABEL_SHARE`] of its pixels, else "none"
//! (distractors, table edges, merged clusters).
//!
//! Held out: the evaluation clusters come from scenes of other seeds ([`EVAL_SEED_OFFSET`]); the
//! confusion matrix on them is written to `quality.json`.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::vae::{TrainError, io_err, open_log, write_checkpoint_dir};
use crate::classify::{CLASSES, NONE_CLASS, Objectness, draw_points, support_frame};
use crate::geometry::PinholeCamera;
use crate::init::model::{load_point_net_weights, save_init_weights};
use crate::init::network::InitNetConfig;
use crate::optim::Adam;
use crate::segment::{DetectorSettings, detect_on_support};
use crate::synth::ShapeFamily;
use crate::synth::dataset::shape_seed;
use crate::synth::scene::{Scene, SceneSpec};

/// A cluster is an object's when that object covers at least this share of its pixels.
pub const MIN_LABEL_SHARE: f64 = 0.7;
/// Scene seeds of the held-out clusters start here (training scenes use `seed + 0, 1, …`).
pub const EVAL_SEED_OFFSET: u64 = 1_000_000;
/// Points kept per cluster (a random subset; training draws its sets from them).
const STORED_POINTS: usize = 1024;
/// Checkpoint folder inside the run folder.
const CHECKPOINT_DIR: &str = "checkpoint";
/// Log file inside the run folder.
const LOG_FILE: &str = "log.jsonl";
/// Cached clusters inside the run folder.
const DATASET_FILE: &str = "clusters.bin";
/// Held-out quality inside the run folder.
pub const QUALITY_FILE: &str = "quality.json";
/// Uniform jitter of the training points (±), metres.
const POINT_JITTER_M: f32 = 0.002;
/// Uniform scale jitter of a training set (±).
const SCALE_JITTER: f32 = 0.05;

/// Settings of a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectnessTrainConfig {
    /// Run folder: clusters, checkpoints, log, quality and the final weights.
    pub out: PathBuf,
    /// Training scenes.
    pub scenes: u64,
    /// Held-out scenes.
    pub eval_scenes: u64,
    /// Frames per scene.
    pub frames: usize,
    /// Objects per scene.
    pub objects: usize,
    /// Distractors per scene.
    pub distractors: usize,
    /// Iterations to reach (a resumed run continues to this count).
    pub iterations: u64,
    /// Sets per batch (classes drawn uniformly).
    pub batch_size: usize,
    /// Points per set.
    pub points: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Seed of scenes, batches and initial weights.
    pub seed: u64,
    /// Checkpoint interval, iterations.
    pub checkpoint_every: u64,
    /// Log interval, iterations.
    pub log_every: u64,
    /// Architecture (its `cells` is the class count).
    pub network: InitNetConfig,
    /// Share of each batch drawn from the "none" class (the rest uniformly over the categories); `None`
    /// draws all seven classes uniformly.
    #[serde(default)]
    pub none_share: Option<f64>,
    /// Where the scenes' object shapes come from (the classic held-out shapes, or the broadened
    /// families).
    #[serde(default)]
    pub shapes: crate::synth::scene::ShapeSource,
}

impl ObjectnessTrainConfig {
    /// Defaults for a run into `out`.
    pub fn new(out: PathBuf) -> Self {
        Self {
            out,
            scenes: 240,
            eval_scenes: 40,
            frames: 6,
            objects: 4,
            distractors: 6,
            iterations: 6000,
            batch_size: 32,
            points: 256,
            learning_rate: 1e-3,
            seed: 0,
            checkpoint_every: 500,
            log_every: 50,
            network: InitNetConfig {
                backbone: vec![64, 64, 128, 256],
                head: vec![128, 64],
                cells: CLASSES.len(),
                ..InitNetConfig::default()
            },
            none_share: None,
            shapes: crate::synth::scene::ShapeSource::Procedural,
        }
    }
}

/// One labelled cluster: its class and its points in the support frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Cluster {
    /// Class index ([`CLASSES`]).
    pub class: u8,
    /// Points, support frame, metres.
    pub points: Vec<[f32; 3]>,
}

/// The camera of scene `seed`: 640×480 or 320×240 (both sensor resolutions the tool meets).
fn scene_camera(seed: u64) -> PinholeCamera {
    if seed.is_multiple_of(2) {
        PinholeCamera::new(640, 480, 525.0, 525.0, 319.5, 239.5)
    } else {
        PinholeCamera::new(320, 240, 262.5, 262.5, 159.5, 119.5)
    }
}

/// The labelled clusters of one clutter scene.
pub fn scene_clusters(
    config: &ObjectnessTrainConfig,
    seed: u64,
) -> Result<Vec<Cluster>, TrainError> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(seed, 0x0B7E));
    let spec = SceneSpec {
        categories: ShapeFamily::ALL.to_vec(),
        objects: config.objects,
        distractors: config.distractors,
        table_size_m: crate::synth::scene::CLUTTER_TABLE_M,
        seed,
        frames: config.frames,
        orbit_radius_m: rng.random_range(0.6..1.1),
        orbit_height_m: rng.random_range(0.3..0.7),
        camera: scene_camera(seed),
        shapes: config.shapes,
        ..SceneSpec::default()
    };
    let scene = match Scene::generate(&spec) {
        Ok(s) => s,
        // A crowded draw that does not fit on the table is skipped: other seeds fill the set.
        Err(crate::synth::scene::SceneError::CannotPlace { .. }) => return Ok(Vec::new()),
        Err(e) => {
            return Err(TrainError::Setting {
                name: "scene",
                reason: format!("clutter scene {seed}: {e}"),
            });
        }
    };
    let objects = scene.objects.len();
    let mut out = Vec::new();
    for k in 0..spec.frames {
        let (mut frame, exact) = scene.render_frame_labelled(k);
        frame.masks = None;
        // A frame without a support plane gives the pipeline nothing either.
        let Ok(found) = detect_on_support(&frame, &DetectorSettings::default()) else {
            continue;
        };
        let Some(plane) = found.support_plane else {
            continue;
        };
        // One pass over the image: each detection's points and the exact labels under them (slot 0:
        // background and distractors, which count as "none").
        let slot: HashMap<u16, usize> = found
            .detections
            .iter()
            .enumerate()
            .map(|(k, d)| (d.label, k))
            .collect();
        let mut counts = vec![vec![0usize; objects + 1]; found.detections.len()];
        let mut clusters = vec![Vec::new(); found.detections.len()];
        for v in 0..frame.depth.height {
            for u in 0..frame.depth.width {
                let (Some(&k), z) = (slot.get(&found.labels.get(u, v)), frame.depth.get(u, v))
                else {
                    continue;
                };
                if z <= 0.0 {
                    continue;
                }
                let l = exact.get(u, v) as usize;
                counts[k][if l <= objects { l } else { 0 }] += 1;
                clusters[k].push(frame.camera.backproject(
                    f64::from(u),
                    f64::from(v),
                    f64::from(z),
                ));
            }
        }
        for (counts, mut points) in counts.into_iter().zip(clusters) {
            let total: usize = counts.iter().sum();
            if total == 0 {
                continue;
            }
            let (best, n) = counts
                .iter()
                .enumerate()
                .skip(1)
                .max_by_key(|(_, n)| **n)
                .map_or((0, 0), |(i, n)| (i, *n));
            let class = if best > 0 && n as f64 >= MIN_LABEL_SHARE * total as f64 {
                let name = scene.objects[best - 1].family.name();
                CLASSES
                    .iter()
                    .position(|c| *c == name)
                    .unwrap_or(NONE_CLASS)
            } else {
                NONE_CLASS
            };
            if points.len() > STORED_POINTS {
                let keep = rand::seq::index::sample(&mut rng, points.len(), STORED_POINTS);
                points = keep.into_iter().map(|i| points[i]).collect();
            }
            if let Some(points) = support_frame(&points, &plane.normal) {
                out.push(Cluster {
                    class: class as u8,
                    points,
                });
            }
        }
    }
    Ok(out)
}

/// Writes clusters as `[class u8][count u32][count × 3 f32]` little-endian records (to a temporary name,
/// then renamed).
fn write_clusters(path: &Path, clusters: &[Cluster]) -> Result<(), TrainError> {
    let mut bytes = Vec::new();
    for c in clusters {
        bytes.push(c.class);
        bytes.extend((c.points.len() as u32).to_le_bytes());
        for p in &c.points {
            for v in p {
                bytes.extend(v.to_le_bytes());
            }
        }
    }
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, bytes).map_err(io_err("write", &tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err("rename", path))
}

/// Reads a cluster file written by a training run (`clusters.bin`, `heldout_clusters.bin`).
pub fn read_clusters(path: &Path) -> Result<Vec<Cluster>, TrainError> {
    let bytes = std::fs::read(path).map_err(io_err("read", path))?;
    let bad = || TrainError::BadCheckpoint {
        path: path.to_path_buf(),
        reason: "truncated cluster file".into(),
    };
    let mut out = Vec::new();
    let mut at = 0usize;
    let f32_at = |at: usize| -> Option<f32> {
        Some(f32::from_le_bytes(bytes.get(at..at + 4)?.try_into().ok()?))
    };
    while at < bytes.len() {
        let class = bytes[at];
        let n = u32::from_le_bytes(
            bytes
                .get(at + 1..at + 5)
                .ok_or_else(bad)?
                .try_into()
                .map_err(|_| bad())?,
        ) as usize;
        at += 5;
        let mut points = Vec::with_capacity(n);
        for _ in 0..n {
            let p = [f32_at(at), f32_at(at + 4), f32_at(at + 8)];
            let [Some(x), Some(y), Some(z)] = p else {
                return Err(bad());
            };
            points.push([x, y, z]);
            at += 12;
        }
        if usize::from(class) >= CLASSES.len() {
            return Err(bad());
        }
        out.push(Cluster { class, points });
    }
    Ok(out)
}

/// The clusters of scenes `first..first + count`, cached in `path`.
fn clusters_of(
    config: &ObjectnessTrainConfig,
    first: u64,
    count: u64,
    path: &Path,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Vec<Cluster>, TrainError> {
    if path.is_file() {
        return read_clusters(path);
    }
    let done = std::sync::atomic::AtomicU64::new(0);
    let per_scene: Vec<Vec<Cluster>> = (first..first + count)
        .into_par_iter()
        .map(|seed| {
            let c = scene_clusters(config, seed);
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(n, count);
            c
        })
        .collect::<Result<_, _>>()?;
    let clusters: Vec<Cluster> = per_scene.into_iter().flatten().collect();
    write_clusters(path, &clusters)?;
    Ok(clusters)
}

/// Clusters per class.
pub fn class_counts(clusters: &[Cluster]) -> [usize; 7] {
    let mut n = [0; 7];
    for c in clusters {
        n[usize::from(c.class)] += 1;
    }
    n
}

/// One log line.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ObjectnessLogLine {
    /// Iteration.
    pub iteration: u64,
    /// Mean cross-entropy of the batch.
    pub loss: f64,
    /// Share of the batch classified right.
    pub accuracy: f64,
    /// Seconds since this (resumed) run started.
    pub seconds: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct CheckpointState {
    iteration: u64,
    config: ObjectnessTrainConfig,
    adam_lr: f64,
    adam_step: u64,
}

/// Held-out quality: the confusion matrix (rows true class, columns predicted) and its summaries.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ObjectnessQuality {
    /// Class names, the order of rows and columns.
    pub classes: Vec<String>,
    /// Held-out clusters per true class and predicted class.
    pub confusion: Vec<Vec<usize>>,
    /// Share classified right.
    pub accuracy: f64,
    /// Of the clusters predicted as an object, the share that are that object.
    pub object_precision: f64,
    /// Of the object clusters, the share predicted as their category.
    pub object_recall: f64,
    /// Training clusters per class.
    pub training_counts: Vec<usize>,
    /// Iterations trained.
    pub iterations: u64,
}

/// The confusion matrix of `net` on `clusters` (rows true, columns predicted).
pub fn confusion(
    net: &mut Objectness,
    clusters: &[Cluster],
    seed: u64,
) -> Result<Vec<Vec<usize>>, TrainError> {
    let mut m = vec![vec![0usize; CLASSES.len()]; CLASSES.len()];
    for (k, chunk) in clusters.chunks(64).enumerate() {
        let views: Vec<Vec<[f32; 3]>> = chunk.iter().map(|c| c.points.clone()).collect();
        let probs =
            net.classify_views(&views, seed ^ k as u64)
                .map_err(|e| TrainError::Setting {
                    name: "evaluation",
                    reason: e.to_string(),
                })?;
        for (c, p) in chunk.iter().zip(probs) {
            if let Some(p) = p {
                let predicted = (0..CLASSES.len())
                    .max_by(|&a, &b| p[a].total_cmp(&p[b]))
                    .unwrap_or(NONE_CLASS);
                m[usize::from(c.class)][predicted] += 1;
            }
        }
    }
    Ok(m)
}

/// The quality figures of a confusion matrix (rows true, columns predicted), with the training clusters
/// per class and the iterations they came from.
pub fn summarize(
    confusion: Vec<Vec<usize>>,
    training: [usize; 7],
    iterations: u64,
) -> ObjectnessQuality {
    let total: usize = confusion.iter().flatten().sum();
    let right: usize = (0..CLASSES.len()).map(|i| confusion[i][i]).sum();
    let predicted_object: usize = confusion
        .iter()
        .map(|row| row[..NONE_CLASS].iter().sum::<usize>())
        .sum();
    let right_object: usize = (0..NONE_CLASS).map(|i| confusion[i][i]).sum();
    let true_object: usize = confusion[..NONE_CLASS]
        .iter()
        .map(|row| row.iter().sum::<usize>())
        .sum();
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    ObjectnessQuality {
        classes: CLASSES.iter().map(|c| c.to_string()).collect(),
        accuracy: ratio(right, total),
        object_precision: ratio(right_object, predicted_object),
        object_recall: ratio(right_object, true_object),
        confusion,
        training_counts: training.to_vec(),
        iterations,
    }
}

/// Summary of a run.
#[derive(Debug, Clone)]
pub struct ObjectnessTrainSummary {
    /// Iteration reached.
    pub iteration: u64,
    /// Seconds of this run.
    pub seconds: f64,
    /// Held-out quality.
    pub quality: ObjectnessQuality,
    /// The weights written.
    pub weights: PathBuf,
}

/// Phases reported to the progress callback.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectnessPhase {
    /// Rendering and detecting training scenes.
    TrainingScenes,
    /// Rendering and detecting held-out scenes.
    HeldOutScenes,
    /// Training iterations.
    Training,
}

/// Builds (or reads the cached) clusters, trains (or resumes) to `config.iterations`, evaluates on the
/// held-out clusters and writes `objectness.safetensors` and `quality.json` into the run folder.
/// `progress(phase, done, total)`.
pub fn train_objectness(
    config: &ObjectnessTrainConfig,
    resume: bool,
    progress: &(dyn Fn(ObjectnessPhase, u64, u64) + Sync),
) -> Result<ObjectnessTrainSummary, TrainError> {
    if config.network.cells != CLASSES.len() {
        return Err(TrainError::Setting {
            name: "network",
            reason: format!(
                "{} class logits, {} expected",
                config.network.cells,
                CLASSES.len()
            ),
        });
    }
    if config.batch_size < 2 || config.points == 0 || config.scenes == 0 || config.eval_scenes == 0
    {
        return Err(TrainError::Setting {
            name: "batch",
            reason: "batch of at least 2 sets, at least 1 point, 1 training and 1 held-out scene"
                .into(),
        });
    }
    std::fs::create_dir_all(&config.out).map_err(io_err("create", &config.out))?;
    let train = clusters_of(
        config,
        config.seed,
        config.scenes,
        &config.out.join(DATASET_FILE),
        &|d, n| progress(ObjectnessPhase::TrainingScenes, d, n),
    )?;
    let held_out = clusters_of(
        config,
        config.seed + EVAL_SEED_OFFSET,
        config.eval_scenes,
        &config.out.join(format!("heldout_{DATASET_FILE}")),
        &|d, n| progress(ObjectnessPhase::HeldOutScenes, d, n),
    )?;
    let counts = class_counts(&train);
    let by_class: Vec<Vec<usize>> = (0..CLASSES.len())
        .map(|c| {
            (0..train.len())
                .filter(|&i| usize::from(train[i].class) == c)
                .collect()
        })
        .collect();
    let present: Vec<usize> = (0..CLASSES.len())
        .filter(|&c| !by_class[c].is_empty())
        .collect();
    if present.len() < 2 {
        return Err(TrainError::Setting {
            name: "scenes",
            reason: format!(
                "the training scenes gave clusters of {} class(es) only",
                present.len()
            ),
        });
    }
    let objects: Vec<usize> = present
        .iter()
        .copied()
        .filter(|&c| c != NONE_CLASS)
        .collect();
    let checkpoint = config.out.join(CHECKPOINT_DIR);
    let (mut net, mut adam, start) = if resume && checkpoint.join("state.json").is_file() {
        let (net, adam, meta) = super::init::read_net_checkpoint(
            &checkpoint,
            load_point_net_weights,
            |m: &CheckpointState| (m.adam_lr, m.adam_step),
        )?;
        (net, adam, meta.iteration)
    } else {
        let net = super::init::random_init_net(&config.network, config.seed)?;
        let adam = Adam::new(config.learning_rate, &net.param_sizes());
        (net, adam, 0)
    };
    let log_path = config.out.join(LOG_FILE);
    let mut log = open_log(&log_path, start)?;
    let started = Instant::now();
    let outputs_per_set = config.network.outputs();
    let logit_offset = outputs_per_set - CLASSES.len();
    let mut it = start;
    let mut window = (0.0f64, 0usize, 0usize);
    while it < config.iterations {
        it += 1;
        let step_err = |reason: String| TrainError::Step {
            iteration: it,
            reason,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(config.seed ^ 0x0B7E, it));
        let mut points = Vec::with_capacity(config.batch_size * config.points * 3);
        let mut labels = Vec::with_capacity(config.batch_size);
        for _ in 0..config.batch_size {
            let class = match config.none_share {
                Some(share)
                    if !by_class[NONE_CLASS].is_empty()
                        && !objects.is_empty()
                        && rng.random_bool(share.clamp(0.0, 1.0)) =>
                {
                    NONE_CLASS
                }
                Some(_) if !objects.is_empty() => objects[rng.random_range(0..objects.len())],
                _ => present[rng.random_range(0..present.len())],
            };
            let members = &by_class[class];
            let cluster = &train[members[rng.random_range(0..members.len())]];
            let scale = 1.0 + rng.random_range(-SCALE_JITTER..SCALE_JITTER);
            let set = draw_points(&cluster.points, config.points, &mut rng);
            points.extend(
                set.into_iter()
                    .map(|v| v * scale + rng.random_range(-1.0f32..1.0) * POINT_JITTER_M),
            );
            labels.push(class);
        }
        let (outputs, tape) = net
            .forward(&points, config.batch_size, config.points, true)
            .map_err(|e| step_err(e.to_string()))?;
        let tape = tape.ok_or_else(|| step_err("no tape from a training forward".into()))?;
        // Cross-entropy on the class logits only; the pose outputs get no gradient.
        let mut d_out = vec![0.0f32; config.batch_size * outputs_per_set];
        let mut loss = 0.0f64;
        let mut right = 0usize;
        for (i, &class) in labels.iter().enumerate() {
            let p = crate::classify::softmax(outputs.logits(i));
            loss -= p[class].max(1e-12).ln();
            let predicted = (0..p.len())
                .max_by(|&a, &b| p[a].total_cmp(&p[b]))
                .unwrap_or(0);
            right += usize::from(predicted == class);
            for (c, pc) in p.iter().enumerate() {
                let target = if c == class { 1.0 } else { 0.0 };
                d_out[i * outputs_per_set + logit_offset + c] =
                    ((pc - target) / config.batch_size as f64) as f32;
            }
        }
        loss /= config.batch_size as f64;
        if !loss.is_finite() {
            return Err(step_err(format!("loss is not finite ({loss})")));
        }
        let grads = net.backward(&tape, &d_out);
        let grad_refs: Vec<&[f32]> = grads.tensors.iter().map(|g| g.as_slice()).collect();
        adam.update(&mut net.params_mut(), &grad_refs)
            .map_err(|e| step_err(e.to_string()))?;
        window.0 += loss;
        window.1 += right;
        window.2 += 1;
        if it % config.log_every == 0 || it == config.iterations {
            let line = ObjectnessLogLine {
                iteration: it,
                loss: window.0 / window.2 as f64,
                accuracy: window.1 as f64 / (window.2 * config.batch_size) as f64,
                seconds: started.elapsed().as_secs_f64(),
            };
            window = (0.0, 0, 0);
            let json = serde_json::to_string(&line).map_err(|e| step_err(e.to_string()))?;
            writeln!(log, "{json}").map_err(io_err("write", &log_path))?;
        }
        if it % config.checkpoint_every == 0 || it == config.iterations {
            let meta = CheckpointState {
                iteration: it,
                config: config.clone(),
                adam_lr: adam.lr,
                adam_step: adam.step,
            };
            write_checkpoint_dir(&config.out, CHECKPOINT_DIR, &adam, &meta, |weights| {
                Ok(save_init_weights(&net, config.points, weights)?)
            })?;
        }
        progress(ObjectnessPhase::Training, it, config.iterations);
    }
    let weights = config.out.join(crate::classify::OBJECTNESS_WEIGHTS);
    save_init_weights(&net, config.points, &weights)?;
    let mut classifier = Objectness::new(net, config.points);
    let matrix = confusion(&mut classifier, &held_out, config.seed ^ 0xE7A1)?;
    let quality = summarize(matrix, counts, it);
    let quality_path = config.out.join(QUALITY_FILE);
    let json = serde_json::to_string_pretty(&quality).map_err(|e| TrainError::Setting {
        name: "quality",
        reason: e.to_string(),
    })?;
    std::fs::write(&quality_path, json).map_err(io_err("write", &quality_path))?;
    Ok(ObjectnessTrainSummary {
        iteration: it,
        seconds: started.elapsed().as_secs_f64(),
        quality,
        weights,
    })
}
