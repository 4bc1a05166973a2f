//! `sdfest map`: map a recording into a run folder and print what was found.

use std::path::PathBuf;

use anyhow::{Result, bail};
use indicatif::ProgressBar;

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
    use sdfest::map::MapSettings;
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
    let sequence = match &args.coco {
        None => sdfest::io::Sequence::open(&args.input, &options)?,
        Some(coco) => {
            if !(0.0..=1.0).contains(&args.coco_min_score) {
                bail!(
                    "--coco-min-score must lie in [0, 1], got {}",
                    args.coco_min_score
                );
            }
            let categories = match &args.category_map {
                Some(path) => sdfest::io::coco::CategoryMap::read(path)?,
                None => sdfest::io::coco::CategoryMap::default(),
            };
            let detections =
                sdfest::io::coco::CocoDetections::read(coco, &categories, args.coco_min_score)?;
            let source = detections.attach(sdfest::io::open_source(&args.input, &options)?)?;
            sdfest::io::Sequence::from_source(source, options.missing_pose)?
        }
    };
    let defaults = MapSettings::default();
    let settings = MapSettings {
        detector: sdfest::segment::DetectorSettings {
            far_field: args.far_field,
            ..defaults.detector
        },
        tracker: sdfest::track::TrackerSettings {
            far_field: args.far_field,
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
        category: args.category,
        hypotheses: args.hypotheses,
        schedule: args.schedule.into(),
        frame_stride: args.stride,
        objectness: !args.no_objectness,
        fit: sdfest::fit::optimize::FitSettings {
            iterations: args.iterations,
            shape_optimization: !args.no_shape_optimization,
            free_space_weight: args.free_space_weight,
            support_weight: args.support_weight,
            upright_weight: args.upright_weight,
            contact_weight: args.support_weight * sdfest::fit::optimize::CONTACT_SHARE_OF_SUPPORT,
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
    let text = summary(
        &args.input,
        &scene,
        result.tracks,
        &notes,
        &dest,
        report.files.len(),
        started.elapsed().as_secs_f64(),
    );
    emit(&text)
}

/// The run summary: what was found, skipped and warned about, the time per stage, and where it was written.
fn summary(
    input: &std::path::Path,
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
        "wrote {} ({} files: scene.json, scene.glb, scene.xml, scene.urdf, objects/, collision/, urdf/, overlays/)\n",
        dest.display(),
        files
    );
    text
}
