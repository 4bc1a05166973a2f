//! The objectness classifier: clusters of clutter scenes are labelled from the renderer's exact labels,
//! a short training run checkpoints, resumes to the same weights as an uninterrupted run and writes a
//! loadable model with its held-out confusion matrix; the category-agnostic detection counts of the
//! evaluation.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use sdfest::classify::{CLASSES, NONE_CLASS, OBJECTNESS_WEIGHTS, Objectness};
use sdfest::train::objectness::{
    ObjectnessTrainConfig, QUALITY_FILE, class_counts, scene_clusters, train_objectness,
};

fn tiny(out: std::path::PathBuf) -> ObjectnessTrainConfig {
    ObjectnessTrainConfig {
        scenes: 2,
        eval_scenes: 1,
        frames: 2,
        iterations: 6,
        batch_size: 4,
        points: 64,
        checkpoint_every: 3,
        log_every: 3,
        ..ObjectnessTrainConfig::new(out)
    }
}

#[test]
fn clutter_clusters_hold_objects_and_none() {
    let config = tiny(std::env::temp_dir());
    let clusters = scene_clusters(&config, 1).unwrap();
    let counts = class_counts(&clusters);
    assert!(counts[NONE_CLASS] > 0, "{counts:?}");
    assert!(counts[..NONE_CLASS].iter().sum::<usize>() > 0, "{counts:?}");
    // Support frame: centred on the centroid.
    for c in &clusters {
        let n = c.points.len() as f32;
        let mean_y = c.points.iter().map(|p| p[1]).sum::<f32>() / n;
        assert!(mean_y.abs() < 1e-3, "{mean_y}");
    }
}

#[test]
fn training_checkpoints_resumes_and_writes_a_loadable_model() {
    let tmp = tempfile::tempdir().unwrap();
    let whole = tiny(tmp.path().join("whole"));
    let a = train_objectness(&whole, false, &|_, _, _| {}).unwrap();
    assert_eq!(a.iteration, 6);
    let mut net = Objectness::load(&whole.out.join(OBJECTNESS_WEIGHTS)).unwrap();
    assert_eq!(net.points(), 64);
    let quality: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(whole.out.join(QUALITY_FILE)).unwrap())
            .unwrap();
    assert_eq!(
        quality["confusion"].as_array().unwrap().len(),
        CLASSES.len()
    );
    // Stopped at 3, resumed to 6: the same weights as the run that went through.
    let split = tiny(tmp.path().join("split"));
    train_objectness(
        &ObjectnessTrainConfig {
            iterations: 3,
            ..split.clone()
        },
        false,
        &|_, _, _| {},
    )
    .unwrap();
    train_objectness(&split, true, &|_, _, _| {}).unwrap();
    let read = |p: &std::path::Path, f: &str| std::fs::read(p.join(f)).unwrap();
    assert!(
        read(&whole.out, "clusters.bin") == read(&split.out, "clusters.bin"),
        "the same scenes give the same clusters"
    );
    // The tensors, not the file bytes: the metadata's key order in the header varies.
    let weights = |p: &std::path::Path| {
        sdfest::init::model::load_point_net_weights(&p.join(OBJECTNESS_WEIGHTS))
            .unwrap()
            .net
            .to_state_dict()
            .entries
            .into_iter()
            .map(|e| (e.key, e.values))
            .collect::<Vec<_>>()
    };
    assert!(
        weights(&whole.out) == weights(&split.out),
        "a resumed run ends with the weights of the run that went through"
    );
    let p = net
        .classify_views(&[vec![[0.0, 0.0, 0.0], [0.01, 0.02, 0.0]], Vec::new()], 0)
        .unwrap();
    assert!(p[1].is_none());
    let sum: f64 = p[0].unwrap().iter().sum();
    assert!((sum - 1.0).abs() < 1e-9);
}

/// `sdfest map` of a shipped sample with extra arguments; its scene.json.
fn map_sample(sample: &str, extra: &[&str]) -> serde_json::Value {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_sdfest"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["map", sample])
        .args(extra)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(out.join("scene.json")).unwrap()).unwrap()
}

#[test]
fn the_shipped_classifier_maps_no_furniture_in_the_living_room() {
    let scene = map_sample("sequences/livingroom_5frames", &[]);
    assert_eq!(scene["objects"].as_array().unwrap().len(), 0, "{scene}");
    let skipped = scene["skipped"].as_array().unwrap();
    assert!(!skipped.is_empty());
    let judged_none = skipped
        .iter()
        .filter(|s| s["reason"].as_str().unwrap().starts_with("not an object"))
        .count();
    assert!(judged_none >= skipped.len() / 2, "{skipped:?}");
    for s in skipped {
        let p = s["class_probabilities"].as_object().unwrap();
        assert_eq!(p.len(), CLASSES.len());
        let sum: f64 = p.values().map(|v| v.as_f64().unwrap()).sum();
        assert!((sum - 1.0).abs() < 1e-6);
        assert!(s["centroid_m"].as_array().is_some());
    }
}

#[test]
fn the_tum_desk_frame_maps_at_most_one_object() {
    // The frame's one object of our categories is a dark bottle; everything else on and around the desk
    // (chairs, a globe, a dice, books, a bag) is clutter. Issue #17's bar is at most one false positive;
    // the bottle is not found now, so this asks at most one object of any kind.
    let scene = map_sample("sequences/tum_desk_frame", &["--far-field", "3"]);
    let objects = scene["objects"].as_array().unwrap();
    assert!(objects.len() <= 1, "{objects:?}");
}
