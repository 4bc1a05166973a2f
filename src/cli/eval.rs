//! `sdfest eval`: a map against its ground truth, or the multi-view and sequence protocols.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use super::args::*;
use super::{emit, parse_family, parse_pair, progress_bar};

pub fn parse_ablations(text: &str) -> Result<Vec<sdfest::eval::protocol::Ablation>> {
    use sdfest::eval::protocol::Ablation;
    if text == "all" {
        return Ok(Ablation::ALL.to_vec());
    }
    text.split(',')
        .map(|a| {
            serde_json::from_value(serde_json::Value::String(a.trim().to_string())).map_err(|_| {
                anyhow::anyhow!(
                    "unknown ablation '{a}': standard, best_view, depth_only, sdf_only, init_only, no_shape_opt, mean_shape, all (the paper's); no_free_space, no_support, no_upright, no_scene_terms, reference_schedule, no_objectness, pull_outside, ignore_outside, exact_decoder, free_scale, no_prototypes, no_prototype_halving, all_pixels, no_void, no_gap_score, no_top_score, no_aspect (ours)"
                )
            })
        })
        .collect()
}

pub fn write_plots(
    out: &std::path::Path,
    evaluations: &[&sdfest::eval::scene::SceneEvaluation],
) -> Result<()> {
    for (stem, svg) in sdfest::eval::plots::sweep_plots(evaluations) {
        let path = out.join(format!("{stem}.svg"));
        sdfest::io::write_atomically(&path, |tmp| std::fs::write(tmp, &svg))?;
    }
    Ok(())
}

pub fn write_metrics(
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

/// `sdfest eval`: a map against its ground truth, or a protocol (`--protocol multiview|sequence`).
pub fn run_eval(args: EvalArgs) -> Result<()> {
    let registry = sdfest::shape::registry::ModelRegistry::new(&args.models);
    let ablations = parse_ablations(&args.ablation)?;
    match args.protocol.as_deref() {
        Some("multiview") => multiview_protocol(args, &registry, &ablations),
        Some(_) => sequence_protocol(args, &registry, &ablations),
        None => scene_against_truth(args, &registry),
    }
}

/// `--protocol multiview`: method §8 on held-out shapes (Table IV; Table V with the ablations).
fn multiview_protocol(
    args: EvalArgs,
    registry: &sdfest::shape::registry::ModelRegistry,
    ablations: &[sdfest::eval::protocol::Ablation],
) -> Result<()> {
    use sdfest::eval::protocol;
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from(format!("outputs/eval_multiview_{}", args.category)));
    let total = (args.shapes * args.views.len() * ablations.len()) as u64;
    let bar = progress_bar(total, "views");
    let mut markdown = String::new();
    let mut all = Vec::new();
    for a in ablations {
        let settings = a.apply(sdfest::map::MapSettings {
            initializer: args.initializer.into(),
            ..protocol::multiview_settings()
        });
        let rows = protocol::multiview(
            &args.category,
            args.shapes,
            &args.views,
            &settings,
            registry,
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

/// `--protocol sequence`: map + eval over synthetic tabletop sequences.
fn sequence_protocol(
    args: EvalArgs,
    registry: &sdfest::shape::registry::ModelRegistry,
    ablations: &[sdfest::eval::protocol::Ablation],
) -> Result<()> {
    use sdfest::eval::protocol;
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from("outputs/eval_sequence"));
    let categories: Vec<sdfest::synth::ShapeFamily> = if args.scene_categories.is_empty() {
        protocol::trained_families(registry)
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
    let mut proto = protocol::SequenceProtocol::new(
        args.seed,
        args.scenes,
        categories,
        args.frames,
        args.points,
    );
    if args.eval_shapes {
        proto.scene.shapes = sdfest::synth::scene::ShapeSource::Evaluation;
    } else if args.broadened_shapes {
        proto.scene.shapes = sdfest::synth::scene::ShapeSource::Broadened;
    }
    proto.no_masks = args.no_masks;
    let mut proto = proto.with_distractors(args.distractors);
    if let Some(size) = &args.size {
        let (w, h) = parse_pair(size, "--size")?;
        if w.fract() != 0.0 || h.fract() != 0.0 || w < 1.0 || h < 1.0 {
            bail!("--size '{size}': whole pixels expected");
        }
        // The protocol camera's field of view at another resolution.
        let f = protocol::SequenceProtocol::camera().fx * w / 320.0;
        proto.scene.camera = sdfest::geometry::PinholeCamera::new(
            w as u32,
            h as u32,
            f,
            f,
            w / 2.0 - 0.5,
            h / 2.0 - 0.5,
        );
    }
    let bar = progress_bar(args.scenes * ablations.len() as u64, "scenes");
    let mut markdown = String::new();
    let mut all = Vec::new();
    for a in ablations {
        let settings = a.apply(sdfest::map::MapSettings {
            initializer: args.initializer.into(),
            ..sdfest::map::MapSettings::default()
        });
        let proto = protocol::SequenceProtocol {
            keep: args.keep.as_ref().map(|k| {
                k.join(serde_json::to_value(a).map_or_else(
                    |_| "ablation".to_string(),
                    |v| v.as_str().unwrap_or("ablation").to_string(),
                ))
            }),
            ..proto.clone()
        };
        let results = protocol::sequences(&proto, &settings, registry, &|| bar.inc(1))?;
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

/// PRED (a scene.json or its run folder) against GT (a groundtruth.json or its folder).
fn scene_against_truth(
    args: EvalArgs,
    registry: &sdfest::shape::registry::ModelRegistry,
) -> Result<()> {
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
    let mut evaluation = sdfest::eval::scene::evaluate_scene(
        &scene,
        &dir_of(&scene_path),
        &truth,
        &dir_of(&gt_path),
        args.points,
        args.seed,
    );
    // The free-space figures need the recording: named, the ground truth's sequence folder, or the
    // scene's own source.
    let recording = args.recording.clone().or_else(|| {
        [gt.clone(), PathBuf::from(&scene.source)]
            .into_iter()
            .find(|p| p.is_dir() && sdfest::io::Sequence::open(p, &Default::default()).is_ok())
    });
    match &recording {
        Some(path) => {
            let sequence = sdfest::io::Sequence::open(path, &Default::default())?;
            let (free_space, warnings) = sdfest::eval::free_space::free_space_violations(
                &scene,
                dir_of(&scene_path).as_path(),
                &sequence,
            )?;
            evaluation.free_space = free_space;
            evaluation.warnings.extend(warnings);
        }
        None => evaluation
            .warnings
            .push("no recording found (--recording): free-space figures skipped".into()),
    }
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
