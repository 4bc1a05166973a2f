//! Regression tests of #14: what used to be accepted silently (or crashed, or said the wrong thing) is now a
//! clear error naming the file, field or flag, or a counted warning in the run summary and `scene.json`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use common::sdfest;

use std::path::Path;

use nalgebra::{Point3, Vector3};
use sdfest::io::{ReadOptions, Sequence, SequenceError};

fn open(path: &Path) -> Result<Sequence, SequenceError> {
    Sequence::open(path, &ReadOptions::default())
}

fn set_json(path: &Path, key: &str, value: serde_json::Value) {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v[key] = value;
    std::fs::write(path, v.to_string()).unwrap();
}

#[test]
fn implausible_intrinsics_name_the_field_not_a_debug_dump() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = common::copy_sample(tmp.path());
    let camera = seq.join("camera.json");
    let good = std::fs::read_to_string(&camera).unwrap();
    for (key, value, field) in [
        ("fx", serde_json::json!(1e300), "fx"),
        ("fx", serde_json::json!(1e-300), "fx"),
        ("fx", serde_json::json!(0.0), "fx"),
        ("cx", serde_json::json!(1e6), "cx"),
        ("cy", serde_json::json!(-20.0), "cy"),
        ("depth_scale", serde_json::json!(0.0), "depth_scale"),
        ("depth_scale", serde_json::json!(1e12), "depth_scale"),
    ] {
        std::fs::write(&camera, &good).unwrap();
        set_json(&camera, key, value.clone());
        let e = open(&seq).unwrap_err().to_string();
        assert!(
            e.contains("camera.json") && e.contains(&format!("{field} = ")),
            "{key} = {value}: {e}"
        );
        assert!(!e.contains("CameraFile {"), "{e}");
    }
    // The command-line override is held to the same limits.
    let o = sdfest()
        .args([
            "inspect",
            "sequences/tabletop",
            "--intrinsics",
            "1e300,1,2,3,64,48",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--intrinsics") && err.contains("fx = "),
        "{err}"
    );
}

#[test]
fn detections_are_unique_and_need_their_masks() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = common::copy_sample(tmp.path());
    let path = seq.join("detections.jsonl");
    let good = std::fs::read_to_string(&path).unwrap();
    let first = good.lines().next().unwrap().to_string();
    let mut line: serde_json::Value = serde_json::from_str(&first).unwrap();
    // One label twice, with two categories.
    let mut twice = line["instances"][0].clone();
    twice["category"] = "bowl".into();
    line["instances"].as_array_mut().unwrap().push(twice);
    std::fs::write(
        &path,
        format!(
            "{line}\n{}",
            good.lines().skip(1).collect::<Vec<_>>().join("\n")
        ),
    )
    .unwrap();
    let e = open(&seq).unwrap_err().to_string();
    assert!(
        e.contains("detections.jsonl:1") && e.contains("listed twice"),
        "{e}"
    );
    // One frame twice.
    std::fs::write(&path, format!("{good}{first}\n")).unwrap();
    let e = open(&seq).unwrap_err().to_string();
    assert!(
        e.contains("detections.jsonl") && e.contains("listed twice"),
        "{e}"
    );
    // Detections without their masks: an error, not a silent switch to the embedded detector.
    std::fs::write(&path, &good).unwrap();
    std::fs::remove_dir_all(seq.join("masks")).unwrap();
    std::fs::create_dir(seq.join("masks")).unwrap();
    let e = open(&seq).unwrap_err();
    assert!(matches!(e, SequenceError::Missing { .. }), "{e}");
    assert!(e.to_string().contains("mask"), "{e}");
}

#[test]
fn index_files_naming_missing_files_fail_at_open() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("tum");
    std::fs::create_dir_all(root.join("depth")).unwrap();
    sdfest::io::DepthImage::zeros(8, 6)
        .write_png(&root.join("depth/1.png"), 5000.0)
        .unwrap();
    std::fs::write(root.join("rgb.txt"), "").unwrap();
    std::fs::write(
        root.join("depth.txt"),
        "# depth\n1.0 depth/1.png\n2.0 depth/2.png\n",
    )
    .unwrap();
    let options = ReadOptions {
        camera: Some(sdfest::geometry::PinholeCamera::new(
            8, 6, 8.0, 8.0, 3.5, 2.5,
        )),
        ..Default::default()
    };
    let e = Sequence::open(&root, &options).unwrap_err().to_string();
    assert!(
        e.contains("depth.txt:3") && e.contains("depth/2.png"),
        "{e}"
    );

    // Redwood: rgbd.match naming a missing file, and a .log whose bottom row is not [0 0 0 1].
    let red = tmp.path().join("redwood");
    std::fs::create_dir_all(red.join("depth")).unwrap();
    sdfest::io::DepthImage::zeros(8, 6)
        .write_png(&red.join("depth/0.png"), 1000.0)
        .unwrap();
    std::fs::write(red.join("rgbd.match"), "depth/0.png\ndepth/1.png\n").unwrap();
    let e = Sequence::open(&red, &options).unwrap_err().to_string();
    assert!(
        e.contains("rgbd.match:2") && e.contains("depth/1.png"),
        "{e}"
    );
    std::fs::write(red.join("rgbd.match"), "depth/0.png\n").unwrap();
    std::fs::write(
        red.join("trajectory.log"),
        "0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n1 1 1 1\n",
    )
    .unwrap();
    let e = Sequence::open(&red, &options).unwrap_err().to_string();
    assert!(
        e.contains("trajectory.log:5") && e.contains("bottom row"),
        "{e}"
    );
}

#[test]
fn mcap_frames_need_distinct_stamps() {
    use sdfest::io::mcap::{McapWriter, McapWriterOptions};
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("zero.mcap");
    let source = open(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/sequences/tabletop"
    )))
    .unwrap();
    let mut w = McapWriter::create(
        &path,
        &sdfest::io::McapTopics::default(),
        McapWriterOptions::default(),
    )
    .unwrap();
    for i in 0..3 {
        let mut f = source.frame(i).unwrap();
        // A recorder without a clock: every stamp 0.
        f.timestamp = 0.0;
        w.write_frame(&f, "camera").unwrap();
    }
    w.finish().unwrap();
    let e = open(&path).unwrap_err().to_string();
    assert!(e.contains("share the header stamp"), "{e}");
}

#[test]
fn meshes_without_inside_and_bad_sdf_flags_are_refused() {
    use sdfest::mesh::TriangleMesh;
    use sdfest::synth::mesh_sdf::{MAX_SDF_RESOLUTION, MeshSdfError, mesh_to_sdf};
    let triangle = TriangleMesh {
        vertices: vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ],
        triangles: vec![[0, 1, 2]],
        normals: Vec::new(),
    };
    let square = TriangleMesh {
        vertices: vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.0, 1.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        normals: Vec::new(),
    };
    for mesh in [&triangle, &square] {
        let e = mesh_to_sdf(mesh, 16).unwrap_err();
        assert!(matches!(e, MeshSdfError::NoInside { .. }), "{e}");
    }
    // Faces all wound inward: the magnitude of the winding number still finds the inside.
    let mut inverted = sdfest::synth::primitives::rounded_box(Vector3::new(0.3, 0.2, 0.1), 0.02, 3);
    for t in &mut inverted.triangles {
        t.swap(1, 2);
    }
    let (grid, _) = mesh_to_sdf(&inverted, 16).unwrap();
    assert!(grid.at(8, 8, 8) < 0.0, "the centre is inside");
    assert!(matches!(
        mesh_to_sdf(&inverted, MAX_SDF_RESOLUTION + 1),
        Err(MeshSdfError::Resolution(_))
    ));

    // CLI: huge resolution and an empty category fail at once and leave nothing.
    let tmp = tempfile::tempdir().unwrap();
    let mesh = tmp.path().join("box.obj");
    sdfest::mesh::io::write_obj(&mesh, &inverted).unwrap();
    for (flags, expect) in [
        (
            vec!["--category", "mine", "--resolution", "100000"],
            "--resolution",
        ),
        (vec!["--category", ""], "--category"),
        (vec!["--category", "a/b"], "--category"),
    ] {
        let out = tmp.path().join("data");
        let o = sdfest()
            .arg("sdf")
            .arg(&mesh)
            .args(&flags)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{flags:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(expect), "{flags:?}: {err}");
        assert!(!out.exists());
        let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
        assert_eq!(left.len(), 1, "only the mesh remains: {left:?}");
    }
}

#[test]
fn a_symlink_loop_is_walked_once() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("meshes");
    std::fs::create_dir(&dir).unwrap();
    let mesh = sdfest::synth::primitives::rounded_box(Vector3::new(0.3, 0.2, 0.1), 0.02, 3);
    sdfest::mesh::io::write_obj(&dir.join("box.obj"), &mesh).unwrap();
    std::os::unix::fs::symlink(&dir, dir.join("again")).unwrap();
    let files = sdfest::synth::dataset::collect_mesh_files(std::slice::from_ref(&dir)).unwrap();
    assert_eq!(files.len(), 1, "{files:?}");

    // An input that is a symbolic-link loop says so, once.
    let a = tmp.path().join("a");
    let b = tmp.path().join("b");
    std::os::unix::fs::symlink(&b, &a).unwrap();
    std::os::unix::fs::symlink(&a, &b).unwrap();
    let e = open(&a).unwrap_err().to_string();
    assert!(e.contains("symbolic links"), "{e}");
    assert!(!e.to_lowercase().contains("no such file"), "{e}");
}

#[test]
fn os_causes_are_printed_once_and_flags_by_name() {
    let o = sdfest().args(["map", "does/not/exist"]).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
    assert_eq!(err.matches("does/not/exist").count(), 1, "{err}");

    // --require-poses: the message says what the flag does, not library wording.
    let tmp = tempfile::tempdir().unwrap();
    let seq = common::copy_sample(tmp.path());
    let poses = seq.join("poses.txt");
    let text = std::fs::read_to_string(&poses).unwrap();
    let without_frame_0: Vec<&str> = text.lines().filter(|l| !l.starts_with("0 ")).collect();
    std::fs::write(&poses, without_frame_0.join("\n") + "\n").unwrap();
    let o = sdfest()
        .arg("inspect")
        .arg(&seq)
        .arg("--require-poses")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--require-poses"), "{err}");
}

#[test]
fn eval_rejects_absurd_scales_and_latents_of_the_wrong_size() {
    use sdfest::export::{SceneFile, SceneObject};
    use sdfest::records::scene::{InitRecord, ObjectTimings, StageTimings};
    let tmp = tempfile::tempdir().unwrap();
    let scene_path = tmp.path().join("scene.json");
    let object = SceneObject {
        track_id: 0,
        category: "mug".into(),
        world_from_object: sdfest::records::groundtruth::PoseRecord::from_isometry(
            &nalgebra::Isometry3::identity(),
        ),
        scale_m: 1e300,
        latent: vec![0.0; 8],
        log_aspect: 0.0,
        extents_m: [0.1; 3],
        mesh: None,
        score: 1.0,
        normalized_residual: 0.1,
        category_residuals: Vec::new(),
        class_probabilities: None,
        views_used: vec![0],
        residuals: Vec::new(),
        final_loss: 0.0,
        support_gap_m: None,
        init: InitRecord {
            method: "grid".into(),
            seed_frame: 0,
            peak_probability: 0.5,
            hypotheses: 1,
            start_prototype: None,
        },
        timings: ObjectTimings::default(),
    };
    let write = |o: SceneObject| {
        let scene = SceneFile {
            schema: sdfest::export::SCENE_SCHEMA.into(),
            version: sdfest::export::SCENE_VERSION,
            source: "test".into(),
            frames: 1,
            up: None,
            support_plane: None,
            objects: vec![o],
            skipped: Vec::new(),
            warnings: Vec::new(),
            timings: StageTimings::default(),
        };
        std::fs::write(&scene_path, scene.to_json()).unwrap();
    };
    let run = || {
        let o = sdfest()
            .arg("eval")
            .arg(&scene_path)
            .arg("sequences/tabletop")
            .arg("--out")
            .arg(tmp.path().join("m"))
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    write(object.clone());
    let (ok, err) = run();
    assert!(
        !ok && err.contains("scene.json") && err.contains("scale_m"),
        "{err}"
    );
    assert!(err.len() < 1000, "no 300-digit numbers: {err}");
    write(SceneObject {
        scale_m: 0.05,
        latent: vec![0.0; 7],
        ..object
    });
    let (ok, err) = run();
    assert!(!ok, "a 7-value latent was accepted");
    assert!(err.contains("latent") && err.contains('7'), "{err}");
}

#[test]
fn dropped_frames_and_detections_are_counted_in_the_summary_and_scene() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = common::copy_sample(tmp.path());
    // Frames 3 and 5 lose their pose, frame 7 its depth image; frame 0 names a label its mask lacks.
    let poses = seq.join("poses.txt");
    let kept: Vec<String> = std::fs::read_to_string(&poses)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with("3 ") && !l.starts_with("5 "))
        .map(str::to_string)
        .collect();
    std::fs::write(&poses, kept.join("\n") + "\n").unwrap();
    std::fs::remove_file(seq.join("depth/000007.png")).unwrap();
    let detections = seq.join("detections.jsonl");
    let text = std::fs::read_to_string(&detections).unwrap();
    let mut lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    lines[0]["instances"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({"label": 999, "category": "mug", "score": 1.0}));
    std::fs::write(
        &detections,
        lines
            .iter()
            .map(|l| l.to_string() + "\n")
            .collect::<String>(),
    )
    .unwrap();
    let out = tmp.path().join("run");
    let o = sdfest()
        .arg("map")
        .arg(&seq)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let scene = sdfest::export::SceneFile::read(&out.join("scene.json")).unwrap();
    let all = scene.warnings.join("\n");
    for expect in [
        "have no camera pose",
        "poses.txt lists 1 frame(s) without a depth",
        "label that does not occur",
    ] {
        assert!(all.contains(expect), "{expect}: {all}");
        assert!(stdout.contains(expect), "{expect}: {stdout}");
    }
    assert!(all.contains("frames 3, 5"), "{all}");
    assert!(all.contains("label 999"), "{all}");
}

#[test]
fn hostile_names_still_give_well_formed_xml_and_svg() {
    use sdfest::export::sidecars::{SimObject, object_urdf, scene_mjcf};
    let name = r#"m<u>g&"1'"#;
    let o = SimObject {
        name: name.into(),
        world_from_object: nalgebra::Isometry3::identity(),
        visual_obj: format!("objects/{name}.obj"),
        hull_objs: vec![format!("collision/{name}-0.obj")],
        mass_kg: 0.3,
        center_of_mass: [0.0; 3],
        inertia: nalgebra::Matrix3::identity() * 1e-4,
    };
    let urdf = object_urdf(&o);
    let doc = roxmltree::Document::parse(&urdf).unwrap();
    assert_eq!(doc.root_element().attribute("name"), Some(name));
    let mjcf = scene_mjcf(std::slice::from_ref(&o), None, &Vector3::z());
    let doc = roxmltree::Document::parse(&mjcf).unwrap();
    assert!(doc.descendants().any(|n| n.attribute("name") == Some(name)));
    let svg = sdfest::eval::plots::line_plot_svg(
        "<b>&title",
        "x & \"y\"",
        (0.0, 1.0),
        &[(name.to_string(), vec![(0.0, 0.0), (1.0, 1.0)])],
    );
    let doc = roxmltree::Document::parse(&svg).unwrap();
    assert!(doc.descendants().any(|n| n.text() == Some(name)));
    assert!(doc.descendants().any(|n| n.text() == Some("<b>&title")));
}
