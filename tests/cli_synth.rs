//! The `sdf` and `synth multiview` commands end to end.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use common::sdfest;

#[test]
fn sdf_converts_user_meshes_and_reports_bad_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let meshes = tmp.path().join("meshes");
    std::fs::create_dir_all(&meshes).unwrap();
    std::fs::copy(
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/meshes/cube.obj"
        ),
        meshes.join("a.obj"),
    )
    .unwrap();
    std::fs::write(meshes.join("broken.obj"), "v 0 0 0\nf 1 2 3\n").unwrap();
    let out = tmp.path().join("dataset");
    let run = sdfest()
        .args([
            "sdf",
            "--category",
            "box",
            "--held-out-every",
            "0",
            "--resolution",
            "32",
            "--out",
        ])
        .arg(&out)
        .arg(&meshes)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("1 of 2 meshes converted") && stdout.contains("broken.obj"),
        "{stdout}"
    );
    let ds = sdfest::synth::dataset::ShapeDataset::open(&out).unwrap();
    assert_eq!(ds.manifest.shapes.len(), 1);
    assert_eq!(ds.manifest.rejected.len(), 1);
    assert_eq!(ds.load(&ds.manifest.shapes[0]).unwrap().resolution(), 32);
    // An empty set is an error.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let run = sdfest()
        .args(["sdf", "--category", "box", "--out"])
        .arg(tmp.path().join("d2"))
        .arg(&empty)
        .output()
        .unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("no mesh files"));
}

#[test]
fn multiview_protocol_writes_sequences_with_ground_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("mv");
    let run = sdfest()
        .args([
            "synth",
            "multiview",
            "--category",
            "mug",
            "--shapes",
            "1",
            "--views",
            "1,3",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let seq = sdfest::io::Sequence::open(out.join("1000000_3v"), &Default::default()).unwrap();
    assert_eq!(seq.len(), 3);
    let gt =
        sdfest::records::groundtruth::GroundTruth::read(&out.join("1000000_3v/groundtruth.json"))
            .unwrap();
    assert_eq!(gt.objects[0].category, "mug");
    assert!(out.join("1000000_1v/meshes/001.obj").is_file());
}

#[test]
fn scenes_draw_broadened_shapes_on_request() {
    // The same scene seed with the classic and the broadened families: the same layout, other meshes, and
    // the ground truth says which. Both flags together are refused.
    let tmp = tempfile::tempdir().unwrap();
    let mesh_bytes = |flag: Option<&str>, name: &str| {
        let out = tmp.path().join(name);
        let mut c = sdfest();
        c.args([
            "synth", "scene", "--seed", "11", "--frames", "2", "--size", "64,48",
        ]);
        c.args(flag).arg("--out").arg(&out);
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let gt: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("groundtruth.json")).unwrap())
                .unwrap();
        let mut files: Vec<Vec<u8>> = gt["objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| std::fs::read(out.join(o["mesh"].as_str().unwrap())).unwrap())
            .collect();
        files.sort();
        (files, gt["generator"].to_string())
    };
    let (classic, classic_gen) = mesh_bytes(None, "classic");
    let (broadened, broadened_gen) = mesh_bytes(Some("--broadened-shapes"), "broadened");
    assert_eq!(classic.len(), broadened.len());
    assert_ne!(classic, broadened);
    assert!(broadened_gen.contains("broadened"), "{broadened_gen}");
    assert!(!classic_gen.contains("broadened"), "{classic_gen}");
    let o = sdfest()
        .args([
            "synth",
            "scene",
            "--eval-shapes",
            "--broadened-shapes",
            "--out",
        ])
        .arg(tmp.path().join("both"))
        .output()
        .unwrap();
    assert!(!o.status.success());
}
