//! `sdfest synth` (procedural datasets, tabletop scenes, the multi-view protocol) and `sdfest sdf` (your own
//! meshes as an SDF dataset).

use anyhow::{Context, Result, bail};

use super::args::*;
use super::{parse_family, parse_pair, progress_bar};
use sdfest::geometry::PinholeCamera;

/// Runs one `sdfest synth` command.
pub fn run(command: SynthCommand) -> Result<()> {
    match command {
        SynthCommand::Shapes(args) => shapes(args),
        SynthCommand::Scene(args) => scene(args),
        SynthCommand::Multiview(args) => multiview(args),
    }
}

/// `SynthCommand::Shapes`.
fn shapes(args: ShapesArgs) -> Result<()> {
    let ShapesArgs {
        category,
        train,
        held_out,
        seed,
        resolution,
        broadened,
        out,
    } = args;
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
        broadened,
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
    Ok(())
}

/// `SynthCommand::Scene`.
fn scene(args: SceneArgs) -> Result<()> {
    let SceneArgs {
        out,
        mcap,
        objects,
        categories,
        frames,
        seed,
        table,
        unconstrained,
        mask_noise,
        distractors,
        exact_depth,
        eval_shapes,
        broadened_shapes,
        size,
        orbit_radius,
        orbit_height,
        arc,
        intrinsics,
    } = args;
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
            None => PinholeCamera::new(w as u32, h as u32, f, f, w / 2.0 - 0.5, h / 2.0 - 0.5),
        },
        sensor: if exact_depth {
            sdfest::synth::sensor::SensorModel::exact()
        } else {
            Default::default()
        },
        mask_noise,
        distractors,
        shapes: if eval_shapes {
            sdfest::synth::scene::ShapeSource::Evaluation
        } else if broadened_shapes {
            sdfest::synth::scene::ShapeSource::Broadened
        } else {
            sdfest::synth::scene::ShapeSource::Procedural
        },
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
    Ok(())
}

/// `SynthCommand::Multiview`.
fn multiview(args: MultiviewArgs) -> Result<()> {
    let MultiviewArgs {
        category,
        shapes,
        views,
        seed,
        out,
    } = args;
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
    Ok(())
}

/// Runs `sdfest sdf`.
pub fn run_sdf(args: SdfArgs) -> Result<()> {
    let SdfArgs {
        meshes,
        category,
        held_out_every,
        resolution,
        out,
    } = args;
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
    Ok(())
}
