//! `sdfest map`: map a recording into a run folder and print what was found.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use indicatif::ProgressBar;
use sdfest::batch::{BatchReport, Digest, Manifest, RunOutcome, Shard, Status};

use super::args::*;
use super::{emit, progress_bar};
use sdfest::io::MissingPose;

/// Progress bars of the mapping stages.
pub struct MapBars {
    pub bar: std::sync::Mutex<Option<ProgressBar>>,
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

pub fn run_map(args: MapArgs) -> Result<()> {
    if let Some(manifest) = &args.manifest {
        return run_batch(&args, manifest);
    }
    let Some(input) = args.input.clone() else {
        bail!("give a recording to map, or --manifest FILE");
    };
    let out = match &args.out {
        Some(o) => o.clone(),
        None => PathBuf::from("outputs").join(stem_of(&input, "map")),
    };
    let mapped = map_one(&args, &settings(&args)?, &input, &out, args.force, None)?;
    emit(&mapped.text)
}

fn stem_of(path: &Path, default: &str) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| default.into())
}

/// The mapping settings the options ask for (checked before any work).
fn settings(args: &MapArgs) -> Result<sdfest::map::MapSettings> {
    use sdfest::map::MapSettings;
    if !(args.far_field > 0.0 && args.far_field.is_finite()) {
        bail!(
            "--far-field must be a positive distance in metres, got {}",
            args.far_field
        );
    }
    if args.coco.is_some() && !(0.0..=1.0).contains(&args.coco_min_score) {
        bail!(
            "--coco-min-score must lie in [0, 1], got {}",
            args.coco_min_score
        );
    }
    let defaults = MapSettings::command_line().with_far_field(args.far_field);
    Ok(MapSettings {
        tracker: sdfest::track::TrackerSettings {
            labels_are_track_ids: args.consistent_labels,
            ..defaults.tracker
        },
        max_views: args.views,
        init_view: args.init_view.into(),
        initializer: args.initializer.into(),
        upright: if args.upright {
            sdfest::map::UprightPrior::Always
        } else if args.no_upright {
            sdfest::map::UprightPrior::Off
        } else {
            sdfest::map::UprightPrior::Resting
        },
        category: args.category.clone(),
        hypotheses: args.hypotheses,
        schedule: args.schedule.into(),
        frame_stride: args.stride,
        objectness: !args.no_objectness,
        prototypes: !args.no_prototypes,
        prototype_halving: !args.no_prototype_halving,
        void_free_space: !args.no_void,
        fit: sdfest::fit::optimize::FitSettings {
            iterations: args.iterations,
            shape_optimization: !args.no_shape_optimization,
            lr_aspect: if args.no_aspect {
                0.0
            } else {
                sdfest::fit::optimize::DEFAULT_LR_ASPECT
            },
            free_space_weight: args.free_space_weight,
            support_weight: args.support_weight,
            upright_weight: args.upright_weight,
            contact_weight: args.support_weight * sdfest::fit::optimize::CONTACT_SHARE_OF_SUPPORT,
            ..defaults.fit
        },
        ..defaults
    })
}

/// One recording mapped into its run folder.
struct Mapped {
    /// The run summary.
    text: String,
    /// The scene as written.
    scene: sdfest::export::SceneFile,
    /// Where it was written.
    dest: PathBuf,
    /// Seconds it took.
    seconds: f64,
}

/// Maps `input` into the run folder `out`; with `record` (a batch's digest), the run folder gets its
/// [`sdfest::batch::RUN_RECORD`] before it is committed, so that only a complete folder has one.
fn map_one(
    args: &MapArgs,
    settings: &sdfest::map::MapSettings,
    input: &Path,
    out: &Path,
    force: bool,
    record: Option<&str>,
) -> Result<Mapped> {
    let started = std::time::Instant::now();
    let mut options = args.input_args.read_options()?;
    // Frames without a pose are skipped by the pipeline (a lone unposed frame defines the world).
    if options.missing_pose == MissingPose::Skip {
        options.missing_pose = MissingPose::Keep;
    }
    // Checked before any work: a run that would overwrite its input or a non-run folder stops here.
    let run_dir = sdfest::export::RunDir::create(out, force, &[input, &args.models])?;
    // The reader's errors name the file, topic or frame.
    let sequence = match &args.coco {
        None => sdfest::io::Sequence::open(input, &options)?,
        Some(coco) => {
            let categories = match &args.category_map {
                Some(path) => sdfest::io::coco::CategoryMap::read(path)?,
                None => sdfest::io::coco::CategoryMap::default(),
            };
            let detections =
                sdfest::io::coco::CocoDetections::read(coco, &categories, args.coco_min_score)?;
            let source = detections.attach(sdfest::io::open_source(input, &options)?)?;
            sdfest::io::Sequence::from_source(source, options.missing_pose)?
        }
    };
    let registry = sdfest::shape::registry::ModelRegistry::new(&args.models);
    let bars = MapBars {
        bar: std::sync::Mutex::new(None),
    };
    let result = sdfest::map::map_sequence(&sequence, &registry, settings, &bars)?;
    let bar = progress_bar(0, "export");
    bar.tick();
    // The summary is printed from the scene file as written (objects whose mesh could not be exported are
    // listed as skipped there, and its warnings hold the pipeline's and the export's).
    let (scene, report) = sdfest::export::write_map_with(
        run_dir.path(),
        &result,
        Some(&sequence),
        &input.display().to_string(),
        &sdfest::export::ExportOptions {
            foxglove: !args.no_mcap,
        },
    )?;
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    if let Some(digest) = record {
        outcome(input, out, digest, Status::Mapped, &scene, seconds)
            .write_record(run_dir.path())?;
    }
    let notes = run_dir.notes().to_vec();
    let dest = run_dir.commit()?;
    let text = summary(
        input,
        &scene,
        result.tracks,
        &notes,
        &dest,
        report.files.len(),
        seconds,
    );
    Ok(Mapped {
        text,
        scene,
        dest,
        seconds,
    })
}

fn outcome(
    input: &Path,
    out: &Path,
    digest: &str,
    status: Status,
    scene: &sdfest::export::SceneFile,
    seconds: f64,
) -> RunOutcome {
    RunOutcome {
        input: input.to_path_buf(),
        out: out.to_path_buf(),
        digest: digest.to_owned(),
        status,
        objects: scene.objects.len(),
        categories: scene.objects.iter().map(|o| o.category.clone()).collect(),
        frames: scene.frames,
        seconds,
        warnings: scene.warnings.clone(),
        error: None,
    }
}

/// The digest of what a run folder depends on: the tool's version, the settings, the options that read
/// the recording and what is written (`--no-mcap`), and the files of the recording, of `--coco` and of
/// the models (names relative to each, sizes, modification times).
fn digest_of(args: &MapArgs, settings: &sdfest::map::MapSettings, input: &Path) -> Result<String> {
    let mut d = Digest::default();
    d.add(env!("CARGO_PKG_VERSION").as_bytes());
    d.add(format!("{settings:?}").as_bytes());
    d.add(format!("{:?}", args.input_args.read_options()?).as_bytes());
    d.add(
        format!(
            "coco {} map {} min score {} mcap {}",
            args.coco.is_some(),
            args.category_map.is_some(),
            args.coco_min_score,
            !args.no_mcap
        )
        .as_bytes(),
    );
    // Not the path's spelling (a manifest read as /shared/scans.txt or as scans.txt names the same
    // recordings): the files under it.
    d.add_tree(input)?;
    for extra in [args.coco.as_deref(), args.category_map.as_deref()]
        .into_iter()
        .flatten()
    {
        d.add_tree(extra)?;
    }
    d.add_tree(&args.models)?;
    Ok(d.hex())
}

/// `sdfest map --manifest`: each recording of the (shard of the) manifest into its run folder; a failure
/// is recorded and the next recording goes on; the summary is written at the end.
fn run_batch(args: &MapArgs, manifest_path: &Path) -> Result<()> {
    let started = std::time::Instant::now();
    let manifest = Manifest::read(manifest_path)?;
    let shard = args.shard.as_deref().map(Shard::parse).transpose()?;
    let settings = settings(args)?;
    let root = match &args.out {
        Some(o) => o.clone(),
        None => PathBuf::from("outputs").join(stem_of(manifest_path, "batch")),
    };
    std::fs::create_dir_all(&root)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", root.display()))?;
    let entries = manifest.shard(shard);
    let total = entries.len();
    let mut runs = Vec::with_capacity(total);
    for (k, entry) in entries.into_iter().enumerate() {
        let out = root.join(&entry.name);
        let failed = |error: String| RunOutcome {
            input: entry.input.clone(),
            out: out.clone(),
            digest: String::new(),
            status: Status::Failed,
            objects: 0,
            categories: Vec::new(),
            frames: 0,
            seconds: 0.0,
            warnings: Vec::new(),
            error: Some(error),
        };
        let digest = match digest_of(args, &settings, &entry.input) {
            Ok(d) => d,
            Err(e) => {
                eprintln!("[{}/{total}] {}: failed: {e:#}", k + 1, entry.name);
                runs.push(failed(format!("{e:#}")));
                continue;
            }
        };
        let done = RunOutcome::recorded(&out)
            .filter(|r| !args.force && r.digest == digest && r.status == Status::Mapped);
        if let Some(mut r) = done {
            eprintln!(
                "[{}/{total}] {}: skipped (complete for this input and these settings)",
                k + 1,
                entry.name
            );
            r.status = Status::Skipped;
            runs.push(r);
            continue;
        }
        // A run folder of other input or settings is replaced (RunDir touches only run folders).
        let replace = args.force || out.exists();
        match map_one(args, &settings, &entry.input, &out, replace, Some(&digest)) {
            Ok(m) => {
                eprintln!(
                    "[{}/{total}] {}: {} objects in {:.1} s -> {}",
                    k + 1,
                    entry.name,
                    m.scene.objects.len(),
                    m.seconds,
                    m.dest.display()
                );
                runs.push(outcome(
                    &entry.input,
                    &out,
                    &digest,
                    Status::Mapped,
                    &m.scene,
                    m.seconds,
                ));
            }
            Err(e) => {
                eprintln!("[{}/{total}] {}: failed: {e:#}", k + 1, entry.name);
                runs.push(failed(format!("{e:#}")));
            }
        }
    }
    let report = BatchReport {
        manifest: manifest_path.to_path_buf(),
        shard: shard.map(|s| (s.index, s.count)),
        runs,
        seconds: started.elapsed().as_secs_f64(),
    };
    let suffix = shard.map(|s| s.suffix()).unwrap_or_default();
    let [json, md] = report.write(&root, &suffix)?;
    let (mapped, skipped, failed) = report.counts();
    emit(&format!(
        "batch {}: {} recordings: {mapped} mapped, {skipped} skipped, {failed} failed ({:.1} s)\nwrote {} and {}\n",
        manifest_path.display(),
        report.runs.len(),
        report.seconds,
        json.display(),
        md.display()
    ))?;
    if failed > 0 {
        bail!(
            "{failed} of {} recordings failed: see {}",
            report.runs.len(),
            md.display()
        );
    }
    Ok(())
}

/// The run summary: what was found, skipped and warned about, the time per stage, and where it was written.
fn summary(
    input: &Path,
    scene: &sdfest::export::SceneFile,
    tracks: usize,
    notes: &[String],
    dest: &std::path::Path,
    files: usize,
    total_s: f64,
) -> String {
    let mut text = String::new();
    text += &format!(
        "mapped {} ({} frames, {} tracks): {} objects\n",
        input.display(),
        scene.frames,
        tracks,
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
    for n in notes {
        text += &format!("  note: {n}\n");
    }
    let t = &scene.timings;
    text += &format!(
        "time: detect {:.2} s, track {:.2} s, init {:.2} s, fit {:.2} s, export {:.2} s (total {:.2} s)\n",
        t.detect_s, t.track_s, t.init_s, t.fit_s, t.export_s, total_s
    );
    text += &format!(
        "wrote {} ({} files: scene.json, scene.glb, scene.mcap, scene.xml, scene.urdf, objects/, collision/, urdf/, overlays/)\n",
        dest.display(),
        files
    );
    text
}
