//! VAE training smoke test: a tiny procedural dataset, `sdfest train vae --iterations 50` end to end, then a
//! resume that continues where the checkpoint left off.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use sdfest::synth::ShapeFamily;
use sdfest::synth::dataset::generate_procedural;

#[test]
fn train_vae_runs_checkpoints_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let dataset = tmp.path().join("cans");
    generate_procedural(ShapeFamily::Can, 16, 1, 3, 64, false, &dataset, &|_, _| {}).unwrap();
    let models = tmp.path().join("models");
    let run = |iterations: &str, resume: bool| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_sdfest"));
        cmd.args([
            "train",
            "vae",
            "--category",
            "can",
            "--iterations",
            iterations,
            "--checkpoint-every",
            "25",
        ])
        .arg("--dataset")
        .arg(&dataset)
        .arg("--models")
        .arg(&models);
        if resume {
            cmd.arg("--resume");
        }
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let first = run("50", false);
    assert!(first.contains("iteration 50 (50 this run)"), "{first}");
    let log = std::fs::read_to_string(models.join("can/vae_training/log.jsonl")).unwrap();
    let totals: Vec<f64> = log
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["total"]
                .as_f64()
                .unwrap()
        })
        .collect();
    assert_eq!(totals.len(), 5);
    assert!(totals[4] < 0.5 * totals[0], "loss must fall: {totals:?}");
    assert!(
        models.join("can/vae.safetensors").is_file() && models.join("can/category.toml").is_file()
    );
    let second = run("60", true);
    assert!(second.contains("iteration 60 (10 this run)"), "{second}");
    let log = std::fs::read_to_string(models.join("can/vae_training/log.jsonl")).unwrap();
    let iterations: Vec<u64> = log
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["iteration"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(
        iterations,
        vec![10, 20, 30, 40, 50, 60],
        "each iteration logged once"
    );
    // The shipped weights load back as a model.
    let config = sdfest::shape::registry::ModelRegistry::new(&models)
        .config("can")
        .unwrap();
    assert_eq!(config.symmetry, sdfest::shape::registry::Symmetry::Y);
}

#[test]
fn vae_quality_separates_the_right_category_from_a_wrong_one() {
    let tmp = tempfile::tempdir().unwrap();
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mug");
    let weights = sdfest::shape::registry::latest_vae_weights(&models)
        .expect("mug VAE weights in the repository");
    let config = sdfest::shape::VaeConfig::default();
    let state =
        sdfest::shape::load_vae_safetensors(&weights, &config, &burn::prelude::Device::flex())
            .unwrap()
            .to_state_dict(&config)
            .unwrap();
    let quality = |family: ShapeFamily| {
        let dir = tmp.path().join(family.name());
        generate_procedural(family, 0, 2, 0, 64, false, &dir, &|_, _| {}).unwrap();
        let ds = sdfest::synth::dataset::ShapeDataset::open(&dir).unwrap();
        sdfest::train::quality::vae_quality(&state, &ds, 0.055, 2).unwrap()
    };
    let mugs = quality(ShapeFamily::Mug);
    let bottles = quality(ShapeFamily::Bottle);
    assert_eq!(mugs.shapes.len(), 2);
    assert!(
        mugs.mean_fscore_1cm > 0.9,
        "mug VAE on held-out mugs: {mugs:?}"
    );
    // At 5 mm: the installed mug VAE also knows cups without a handle, plain cylinders that come within a
    // centimetre of a bottle's body (F@1cm 0.80), but not within 5 mm of its shoulder and neck.
    assert!(
        bottles.mean_fscore_5mm < mugs.mean_fscore_5mm - 0.3,
        "a mug VAE must not fit bottles as well: mugs {mugs:?}, bottles {bottles:?}"
    );
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let tmp = tempfile::tempdir().unwrap();
    let dataset = tmp.path().join("cans");
    generate_procedural(ShapeFamily::Can, 16, 1, 5, 64, false, &dataset, &|_, _| {}).unwrap();
    let run = |name: &str, seed: u64| {
        let config = sdfest::train::vae::VaeTrainConfig {
            dataset: dataset.clone(),
            out: tmp.path().join(name),
            iterations: 20,
            log_every: 10,
            checkpoint_every: 20,
            seed,
            ..Default::default()
        };
        let summary = sdfest::train::vae::train_vae(&config, false, &|_, _| {}).unwrap();
        summary.last.unwrap().total
    };
    let (a, b, c) = (run("a", 7), run("b", 7), run("c", 8));
    assert_eq!(a, b, "same seed, same losses");
    assert_ne!(a, c, "another seed, other initial weights and batches");
}
