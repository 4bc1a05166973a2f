//! Map a recording, write the usual run folder, and evaluate the map against a ground truth, as a script
//! would drive the library (no CLI):
//!
//! ```sh
//! cargo run --release --example map_and_eval                      # the shipped sample
//! cargo run --release --example map_and_eval -- SEQ GROUNDTRUTH.json OUT_DIR
//! ```

use std::path::{Path, PathBuf};

use sdfest::eval::scene::evaluate_scene_with;
use sdfest::export::RunDir;
use sdfest::export::scene_file::object_meshes;
use sdfest::io::{ReadOptions, Sequence};
use sdfest::map::{MapSettings, Mapper, NoProgress};
use sdfest::records::GroundTruth;
use sdfest::shape::registry::ModelRegistry;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut args = std::env::args_os().skip(1).map(PathBuf::from);
    let input = args
        .next()
        .unwrap_or_else(|| root.join("sequences/tabletop"));
    let truth_path = args
        .next()
        .unwrap_or_else(|| input.join("groundtruth.json"));
    let out = args
        .next()
        .unwrap_or_else(|| root.join("outputs/example_map_and_eval"));

    // 1. Load the category models once (a batch would reuse `mapper` for every recording).
    let mapper = Mapper::new(
        &ModelRegistry::new(root.join("models")),
        MapSettings::default(),
    )?;
    let categories: Vec<&str> = mapper.categories().collect();
    println!("models: {}", categories.join(", "));

    // 2. Map: detections, tracks, initialization, joint fit; objects in the recording's world frame.
    let sequence = Sequence::open(&input, &ReadOptions::default())?;
    let result = mapper.map(&sequence, &NoProgress)?;
    for o in &result.objects {
        let t = o.fit.state.world_from_object.isometry.translation.vector;
        println!(
            "{:<8} at ({:+.3}, {:+.3}, {:+.3}) m, scale {:.3} m",
            o.category, t.x, t.y, t.z, o.fit.state.world_from_object.scale
        );
    }

    // 3. Write the run folder (replacing an earlier run of this example), atomically.
    let run = RunDir::create(&out, true, &[input.as_path()])?;
    let (scene, report) = sdfest::export::write_map(
        run.path(),
        &result,
        Some(&sequence),
        &input.display().to_string(),
    )?;
    let written = run.commit()?;
    println!(
        "wrote {} files to {}",
        report.files.len(),
        written.display()
    );

    // 4. Evaluate in memory (the meshes of the result, not the files) against the ground truth.
    let truth = GroundTruth::read(&truth_path)?;
    let truth_dir = truth_path.parent().unwrap_or(Path::new("."));
    let evaluation = evaluate_scene_with(
        &scene,
        &object_meshes(&result),
        &truth,
        truth_dir,
        10_000,
        0,
    );
    print!("{}", evaluation.to_markdown());
    Ok(())
}
