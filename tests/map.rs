//! The mapping pipeline end to end: synthetic tabletop scenes (recording masks, and the embedded detector
//! without them) against their ground truth, the shipped sample, and bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use common::models_with;

use std::path::{Path, PathBuf};

use sdfest::eval::scene::evaluate_scene;
use sdfest::geometry::PinholeCamera;
use sdfest::io::{ReadOptions, Sequence};
use sdfest::map::{MapError, MapSettings, NoProgress, map_sequence};
use sdfest::records::groundtruth::GroundTruth;
use sdfest::shape::registry::ModelRegistry;
use sdfest::synth::ShapeFamily;
use sdfest::synth::scene::{Scene, SceneSpec};

/// Position and orientation bars of the issue (orientation symmetry-aware).
const MAX_POSITION_M: f64 = 0.02;
const MAX_ORIENTATION_DEG: f64 = 10.0;

fn models() -> ModelRegistry {
    ModelRegistry::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

fn mug_scene(dir: &Path, seed: u64) -> PathBuf {
    let spec = SceneSpec {
        categories: vec![ShapeFamily::Mug],
        objects: 2,
        frames: 16,
        seed,
        camera: PinholeCamera::new(320, 240, 262.5, 262.5, 159.5, 119.5),
        ..SceneSpec::default()
    };
    let scene = Scene::generate(&spec).unwrap();
    let folder = dir.join("scene");
    scene.write(Some(&folder), None, &|_, _| {}).unwrap();
    folder
}

/// Maps `folder`, writes the result beside it and checks every ground-truth object against the bars;
/// returns the evaluation, with the free-space figures of the recording.
fn map_and_check(
    folder: &Path,
    out: &Path,
    registry: &ModelRegistry,
    settings: &MapSettings,
) -> sdfest::eval::scene::SceneEvaluation {
    let seq = Sequence::open(folder, &ReadOptions::default()).unwrap();
    let result = map_sequence(&seq, registry, settings, &NoProgress).unwrap();
    let out = out.to_path_buf();
    std::fs::create_dir_all(&out).unwrap();
    let (scene, _) = sdfest::export::write_map(&out, &result, Some(&seq), "test").unwrap();
    let gt = GroundTruth::read(&folder.join("groundtruth.json")).unwrap();
    let mut eval = evaluate_scene(&scene, &out, &gt, folder, 2000, 0);
    let (free_space, warnings) =
        sdfest::eval::free_space::free_space_violations(&scene, out.as_path(), &seq).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    eval.free_space = free_space;
    eprintln!("{}", eval.to_markdown());
    assert!(eval.missed.is_empty(), "missed {:?}", eval.missed);
    assert!(
        eval.false_positives.is_empty(),
        "false positives {:?}",
        eval.false_positives
    );
    for m in &eval.matched {
        assert!(
            m.position_error_m <= MAX_POSITION_M && m.orientation_error_deg <= MAX_ORIENTATION_DEG,
            "{} {}: {:.1} mm, {:.1}°",
            m.category,
            m.gt_id,
            m.position_error_m * 1e3,
            m.orientation_error_deg
        );
    }
    // Every object reports its residuals per view, and the scene file reads back.
    for o in &scene.objects {
        assert!(!o.residuals.is_empty() && o.score > 0.5, "{o:?}");
    }
    let back = sdfest::export::SceneFile::read(&out.join("scene.json")).unwrap();
    assert_eq!(back, scene);
    eval
}

#[test]
fn maps_mugs_from_recorded_masks() {
    let tmp = tempfile::tempdir().unwrap();
    let folder = mug_scene(tmp.path(), 3);
    let (_models, registry) = models_with(&["mug"]);
    map_and_check(
        &folder,
        &tmp.path().join("map"),
        &registry,
        &MapSettings::default(),
    );
}

#[test]
fn maps_mugs_with_the_embedded_detector() {
    let tmp = tempfile::tempdir().unwrap();
    let folder = mug_scene(tmp.path(), 3);
    // Without masks the support-plane detector must find the objects.
    std::fs::remove_dir_all(folder.join("masks")).unwrap();
    let _ = std::fs::remove_file(folder.join("detections.jsonl"));
    let (_models, registry) = models_with(&["mug"]);
    map_and_check(
        &folder,
        &tmp.path().join("map"),
        &registry,
        &MapSettings::default(),
    );
}

#[test]
fn maps_the_shipped_sample() {
    // Every object of sequences/tabletop with its category, within 1 cm and 5° (symmetry-aware) and 10 %
    // of its size (largest extent), resting on the table (the support terms: the can used to come out 26 % too large and
    // 14 mm low), and no fitted surface more than 1 cm inside the free space the recording saw.
    let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop");
    let tmp = tempfile::tempdir().unwrap();
    let eval = map_and_check(
        &folder,
        &tmp.path().join("map"),
        &models(),
        &MapSettings::default(),
    );
    for m in &eval.matched {
        assert!(
            m.position_error_m <= 0.01
                && m.orientation_error_deg <= 5.0
                && (m.scale_ratio - 1.0).abs() <= 0.1,
            "{} {}: {:.1} mm, {:.1}°, scale ratio {:.3}",
            m.category,
            m.gt_id,
            m.position_error_m * 1e3,
            m.orientation_error_deg,
            m.scale_ratio
        );
    }
    assert_eq!(eval.free_space.len(), 4);
    for r in &eval.free_space {
        assert!(r.within_tolerance(), "{r:?}");
    }
    let scene =
        sdfest::export::SceneFile::read(&tmp.path().join("map").join("scene.json")).unwrap();
    for o in &scene.objects {
        let gap = o
            .support_gap_m
            .expect("every sample object rests on the table");
        assert!(gap.abs() <= 0.01, "{} gap {gap} m", o.category);
    }
}

#[test]
fn a_recording_without_poses_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let folder = mug_scene(tmp.path(), 7);
    let poses = folder.join("poses.txt");
    let text = std::fs::read_to_string(&poses).unwrap();
    // Keep the frame numbers, drop the poses: the folder reader then has frames without a pose.
    let stripped: String = text
        .lines()
        .filter(|l| l.starts_with('#'))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&poses, stripped).unwrap();
    let opened = Sequence::open(
        &folder,
        &ReadOptions {
            missing_pose: sdfest::io::MissingPose::Keep,
            ..ReadOptions::default()
        },
    );
    // Either the reader refuses the folder, or the pipeline does; both must name the problem.
    match opened {
        Err(e) => assert!(e.to_string().contains("pose"), "{e}"),
        Ok(seq) => {
            let e =
                map_sequence(&seq, &models(), &MapSettings::default(), &NoProgress).unwrap_err();
            assert!(matches!(e, MapError::NoPoses { .. }), "{e}");
            assert!(e.to_string().contains("camera pose"), "{e}");
        }
    }
}

#[test]
fn an_empty_table_finds_no_object() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = SceneSpec {
        categories: vec![ShapeFamily::Mug],
        objects: 1,
        frames: 4,
        camera: PinholeCamera::new(160, 120, 131.25, 131.25, 79.5, 59.5),
        ..SceneSpec::default()
    };
    let folder = tmp.path().join("empty");
    Scene::generate(&spec)
        .unwrap()
        .write(Some(&folder), None, &|_, _| {})
        .unwrap();
    // Erase the one object from the depth (its mask pixels become invalid): only the table remains.
    let camera: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(folder.join("camera.json")).unwrap())
            .unwrap();
    let units = camera["depth_scale"].as_f64().unwrap();
    for k in 0..spec.frames {
        let name = format!("{k:06}.png");
        let mask = sdfest::io::LabelImage::read_png(&folder.join("masks").join(&name)).unwrap();
        let path = folder.join("depth").join(&name);
        let mut depth = sdfest::io::DepthImage::read_png(&path, units).unwrap();
        for (d, l) in depth.data.iter_mut().zip(&mask.data) {
            if *l != 0 {
                *d = 0.0;
            }
        }
        depth.write_png(&path, units).unwrap();
    }
    std::fs::remove_dir_all(folder.join("masks")).unwrap();
    let _ = std::fs::remove_file(folder.join("detections.jsonl"));
    let seq = Sequence::open(&folder, &ReadOptions::default()).unwrap();
    let e = map_sequence(&seq, &models(), &MapSettings::default(), &NoProgress).unwrap_err();
    assert!(matches!(e, MapError::NoObjects { .. }), "{e}");
}

/// The learned initializer plumbing: a category without a network is skipped with a reason when the
/// network is required, and one with a network (tiny, untrained, deterministic weights here: the trained
/// ones are measured by `train eval-init` and the README protocol) seeds every object through it.
#[test]
fn the_learned_initializer_seeds_the_fit() {
    use sdfest::init::fast_net::{FastInitNet, deterministic_init_state_dict};
    use sdfest::init::network::InitNetConfig;
    let tmp = tempfile::tempdir().unwrap();
    let folder = mug_scene(tmp.path(), 2);
    let seq = Sequence::open(&folder, &ReadOptions::default()).unwrap();
    let (dir, registry) = models_with(&["mug"]);
    let toml_path = dir.path().join("mug/category.toml");
    let mut config: sdfest::shape::registry::CategoryConfig =
        toml::from_str(&std::fs::read_to_string(&toml_path).unwrap()).unwrap();
    config.init = None;
    std::fs::write(&toml_path, toml::to_string(&config).unwrap()).unwrap();
    let settings = MapSettings {
        initializer: sdfest::map::Initializer::Network,
        max_views: 3,
        ..MapSettings::default()
    };
    match map_sequence(&seq, &registry, &settings, &NoProgress) {
        Ok(r) => {
            assert!(r.objects.is_empty());
            assert!(
                r.skipped
                    .iter()
                    .all(|s| s.reason.contains("initialization network")),
                "{:?}",
                r.skipped
            );
        }
        Err(e) => assert!(e.to_string().contains("initialization network"), "{e}"),
    }

    let net_config = InitNetConfig {
        backbone: vec![8, 8, 8, 8, 16],
        head: vec![16],
        ..InitNetConfig::default()
    };
    let net =
        FastInitNet::from_state_dict(&net_config, &deterministic_init_state_dict(&net_config))
            .unwrap();
    sdfest::train::init::save_init_weights(&net, 64, &dir.path().join("mug/init.safetensors"))
        .unwrap();
    config.init = Some("init.safetensors".into());
    std::fs::write(&toml_path, toml::to_string(&config).unwrap()).unwrap();
    let r = map_sequence(&seq, &registry, &settings, &NoProgress).unwrap();
    assert!(!r.objects.is_empty(), "{:?}", r.skipped);
    for o in &r.objects {
        assert_eq!(o.fit.init.method, "network");
    }
}

/// Regression (#15): `seed_cells: 0` with one view indexed an empty list inside rayon (a panic); every
/// setting the pipeline indexes or divides by is now checked first and named in the error.
#[test]
fn settings_are_validated_before_any_work() {
    let seq = Sequence::open(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop"),
        &ReadOptions::default(),
    )
    .unwrap();
    let defaults = MapSettings::default();
    assert!(defaults.validate().is_ok());
    let cases: Vec<(MapSettings, &str)> = vec![
        (
            MapSettings {
                seed_cells: 0,
                max_views: 1,
                ..MapSettings::default()
            },
            "seed_cells",
        ),
        (
            MapSettings {
                hypotheses: 0,
                ..MapSettings::default()
            },
            "hypotheses",
        ),
        (
            MapSettings {
                min_inlier_fraction: f64::NAN,
                ..MapSettings::default()
            },
            "min_inlier_fraction",
        ),
        (
            MapSettings {
                fit: sdfest::fit::optimize::FitSettings {
                    lr_latent: -1.0,
                    ..defaults.fit
                },
                ..MapSettings::default()
            },
            "fit.lr_latent",
        ),
    ];
    for (settings, field) in cases {
        let e = map_sequence(&seq, &models(), &settings, &NoProgress).unwrap_err();
        assert!(matches!(e, MapError::Settings(_)), "{e}");
        assert!(e.to_string().contains(field), "{field}: {e}");
    }
}
