//! The exported scene of a mapped synthetic mug scene: glTF that the `gltf` reader accepts with the
//! expected nodes, collision pieces and extras, simulator sidecars with positive masses, and overlays.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use common::models_with;

use sdfest::geometry::PinholeCamera;
use sdfest::io::{ReadOptions, Sequence};
use sdfest::map::{MapSettings, NoProgress, map_sequence};
use sdfest::synth::ShapeFamily;
use sdfest::synth::scene::{Scene, SceneSpec};

#[test]
fn exports_a_scene_for_viewers_and_simulators() {
    let tmp = tempfile::tempdir().unwrap();
    let (_models, registry) = models_with(&["mug"]);
    let spec = SceneSpec {
        categories: vec![ShapeFamily::Mug],
        objects: 2,
        frames: 10,
        seed: 3,
        camera: PinholeCamera::new(320, 240, 262.5, 262.5, 159.5, 119.5),
        ..SceneSpec::default()
    };
    let folder = tmp.path().join("scene");
    Scene::generate(&spec)
        .unwrap()
        .write(Some(&folder), None, &|_, _| {})
        .unwrap();
    let seq = Sequence::open(&folder, &ReadOptions::default()).unwrap();
    let result = map_sequence(&seq, &registry, &MapSettings::default(), &NoProgress).unwrap();
    let out = tmp.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let (scene, report) = sdfest::export::write_map(&out, &result, Some(&seq), "test").unwrap();
    assert_eq!(scene.objects.len(), 2, "{:?}", report.warnings);
    assert!(scene.support_plane.is_some());

    // scene.mcap: protobuf messages on the Foxglove topics (decoded by the official classes in CI,
    // tests/clients/check_foxglove.py), one scene update, and per used frame one message on each
    // per-frame topic.
    let bytes = std::fs::read(out.join("scene.mcap")).unwrap();
    let mut per_topic: std::collections::BTreeMap<String, (String, usize)> = Default::default();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(
            (
                schema.encoding.as_str(),
                m.channel.message_encoding.as_str()
            ),
            ("protobuf", "protobuf")
        );
        let e = per_topic
            .entry(m.channel.topic.clone())
            .or_insert((schema.name.clone(), 0));
        e.1 += 1;
    }
    assert_eq!(
        per_topic["/sdfest/objects"],
        ("foxglove.SceneUpdate".into(), 1)
    );
    let frames = per_topic["/tf"].1;
    assert!(frames >= 1);
    for (topic, schema) in [
        ("/tf", "foxglove.FrameTransforms"),
        ("/sdfest/points", "foxglove.PointCloud"),
        ("/sdfest/color", "foxglove.CompressedImage"),
        ("/sdfest/calibration", "foxglove.CameraCalibration"),
    ] {
        assert_eq!(per_topic[topic], (schema.to_string(), frames), "{topic}");
    }
    assert!(report.files.iter().any(|f| f == "scene.mcap"));

    let glb = std::fs::read(out.join("scene.glb")).unwrap();
    let gltf = gltf::Gltf::from_slice(&glb).expect("a valid GLB");
    let names: Vec<String> = gltf
        .nodes()
        .filter_map(|n| n.name().map(String::from))
        .collect();
    assert!(names.contains(&"scene".to_string()));
    assert!(names.contains(&"support_plane-colonly".to_string()));
    for o in &scene.objects {
        let name = format!("{}_{}", o.category, o.track_id);
        let node = gltf
            .nodes()
            .find(|n| n.name() == Some(name.as_str()))
            .unwrap_or_else(|| panic!("node {name}"));
        let extras = node.extras().as_ref().expect("extras").get();
        assert!(extras.contains("\"category\":\"mug\""), "{extras}");
        let kids: Vec<String> = node
            .children()
            .filter_map(|c| c.name().map(String::from))
            .collect();
        assert!(kids.contains(&format!("{name}-visual")));
        assert!(kids.iter().any(|k| k.ends_with("-convcolonly")), "{kids:?}");
        // The visual mesh has normals and observed vertex colors.
        let visual = node
            .children()
            .find(|c| c.name() == Some(format!("{name}-visual").as_str()))
            .unwrap();
        let prim = visual.mesh().unwrap().primitives().next().unwrap();
        assert!(prim.get(&gltf::Semantic::Normals).is_some());
        assert!(prim.get(&gltf::Semantic::Colors(0)).is_some());
        // Sidecars.
        let urdf = std::fs::read_to_string(out.join(format!("urdf/{name}.urdf"))).unwrap();
        let mass: f64 = urdf
            .split("<mass value=\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .and_then(|v| v.parse().ok())
            .unwrap();
        // A ceramic mug of about 10 cm as a solid: a few hundred grams.
        assert!(mass > 0.05 && mass < 2.0, "mass {mass} kg");
    }
    let mjcf = std::fs::read_to_string(out.join("scene.xml")).unwrap();
    assert_eq!(mjcf.matches("<freejoint/>").count(), 2);
    assert!(out.join("scene.urdf").is_file());
    let overlays = std::fs::read_dir(out.join("overlays")).unwrap().count();
    assert!(overlays >= 3, "{overlays} overlays");
}
