//! Readers and writers of the folder, TUM RGB-D, Redwood and single-pair formats, on the real samples shipped under `sequences/`
//! and on small generated sequences, including bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use sdfest::geometry::PinholeCamera;
use sdfest::io::folder::FolderWriter;
use sdfest::io::{
    ColorImage, DepthImage, Frame, Instance, InstanceMasks, LabelImage, MissingPose, ReadOptions,
    Sequence, SequenceError, SequenceFormat,
};

/// One of the real samples shipped under `sequences/` (see `sequences/README.md` for their origin).
fn sample(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("sequences")
        .join(rel)
}

fn raw_png_u16(path: &Path, u: u32, v: u32) -> u16 {
    match image::open(path).unwrap() {
        image::DynamicImage::ImageLuma16(g) => g.get_pixel(u, v).0[0],
        other => panic!("not 16-bit: {:?}", other.color()),
    }
}

fn test_frame(w: u32, h: u32, k: usize, with_pose: bool) -> Frame {
    let mut depth = DepthImage::zeros(w, h);
    let mut labels = LabelImage {
        width: w,
        height: h,
        data: vec![0; (w * h) as usize],
    };
    let mut color = ColorImage {
        width: w,
        height: h,
        data: vec![0; (w * h * 3) as usize],
    };
    for v in 0..h {
        for u in 0..w {
            let i = (v * w + u) as usize;
            // Millimetre-exact values so the 16-bit round trip is exact.
            depth.data[i] = if (u + v) % 7 == 0 {
                0.0
            } else {
                (500 + u + 3 * v + k as u32) as f32 / 1000.0
            };
            labels.data[i] = if u < w / 2 { 1 } else { 2 };
            color.data[3 * i] = (u * 4) as u8;
            color.data[3 * i + 1] = (v * 4) as u8;
            color.data[3 * i + 2] = k as u8;
        }
    }
    let pose = Isometry3::from_parts(
        Translation3::new(0.1 * k as f64, -0.2, 1.5),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.1 * k as f64),
    );
    Frame {
        index: k,
        timestamp: k as f64 / 30.0,
        depth,
        color: Some(color),
        camera: PinholeCamera::new(w, h, 50.0, 51.0, w as f64 / 2.0 - 0.5, h as f64 / 2.0 - 0.5),
        world_from_camera: with_pose.then_some(pose),
        masks: Some(InstanceMasks {
            labels,
            instances: vec![
                Instance {
                    label: 1,
                    category: "mug".into(),
                    score: 0.9,
                    track_id: None,
                },
                Instance {
                    label: 2,
                    category: "bowl".into(),
                    score: 0.75,
                    track_id: None,
                },
            ],
        }),
    }
}

fn write_folder(dir: &Path, frames: &[Frame]) -> PathBuf {
    let dest = dir.join("seq");
    let mut w = FolderWriter::create(&dest, &frames[0].camera, 1000.0).unwrap();
    for f in frames {
        w.write_frame(f).unwrap();
    }
    w.finish().unwrap()
}

#[test]
fn folder_round_trip_is_exact() {
    let tmp = tempfile::tempdir().unwrap();
    let frames: Vec<Frame> = (0..3).map(|k| test_frame(32, 24, k, true)).collect();
    let dest = write_folder(tmp.path(), &frames);
    let seq = Sequence::open(&dest, &ReadOptions::default()).unwrap();
    assert_eq!(seq.info().format, SequenceFormat::Folder);
    assert_eq!(seq.len(), 3);
    for (k, orig) in frames.iter().enumerate() {
        let f = seq.frame(k).unwrap();
        assert_eq!(f.depth, orig.depth);
        assert_eq!(f.color, orig.color);
        assert_eq!(f.camera, orig.camera);
        let m = f.masks.as_ref().unwrap();
        assert_eq!(m.labels, orig.masks.as_ref().unwrap().labels);
        assert_eq!(m.instances, orig.masks.as_ref().unwrap().instances);
        let (a, b) = (
            f.world_from_camera.unwrap(),
            orig.world_from_camera.unwrap(),
        );
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-9);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-9);
        assert!((f.timestamp - k as f64 / 30.0).abs() < 1e-12);
    }
    // No staging folder is left behind.
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, vec![std::ffi::OsString::from("seq")]);
}

#[test]
fn folder_writer_leaves_nothing_when_dropped() {
    let tmp = tempfile::tempdir().unwrap();
    let f = test_frame(8, 6, 0, true);
    let mut w = FolderWriter::create(&tmp.path().join("seq"), &f.camera, 1000.0).unwrap();
    w.write_frame(&f).unwrap();
    drop(w);
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}

#[test]
fn frames_without_pose_are_skipped_counted_or_rejected() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = vec![
        test_frame(8, 6, 0, true),
        test_frame(8, 6, 1, false),
        test_frame(8, 6, 2, true),
    ];
    let dest = write_folder(tmp.path(), &frames);
    let seq = Sequence::open(&dest, &ReadOptions::default()).unwrap();
    assert_eq!(
        (
            seq.len(),
            seq.info().skipped_without_pose,
            seq.info().raw_frame_count
        ),
        (2, 1, 3)
    );
    assert!((seq.frame(1).unwrap().timestamp - 2.0 / 30.0).abs() < 1e-12);
    let strict = ReadOptions {
        missing_pose: MissingPose::Error,
        ..Default::default()
    };
    match Sequence::open(&dest, &strict) {
        Err(SequenceError::BadFrame {
            frame: 1, reason, ..
        }) => assert!(reason.contains("no camera pose")),
        other => panic!("expected BadFrame, got {other:?}"),
    }
    let keep = ReadOptions {
        missing_pose: MissingPose::Keep,
        ..Default::default()
    };
    let seq = Sequence::open(&dest, &keep).unwrap();
    assert!(seq.frame(1).unwrap().world_from_camera.is_none());
}

#[test]
fn folder_bad_inputs_name_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let dest = write_folder(tmp.path(), &[test_frame(8, 6, 0, true)]);
    let poses = dest.join("poses.txt");
    let good = std::fs::read_to_string(&poses).unwrap();

    std::fs::write(&poses, format!("{good}1 0.0 0.0 zero 0 0 0 1\n")).unwrap();
    let e = Sequence::open(&dest, &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, SequenceError::BadLine { line: 3, .. }), "{e}");
    assert!(
        e.to_string().contains("poses.txt:3") && e.to_string().contains("'zero'"),
        "{e}"
    );

    std::fs::write(&poses, format!("{good}1 0 0 0 0 0 0 0\n")).unwrap();
    let e = Sequence::open(&dest, &ReadOptions::default()).unwrap_err();
    assert!(
        e.to_string().contains("quaternion is not of unit norm"),
        "{e}"
    );

    std::fs::write(&poses, &good).unwrap();
    std::fs::write(dest.join("camera.json"), r#"{"width": 8, "height": 6}"#).unwrap();
    let e = Sequence::open(&dest, &ReadOptions::default()).unwrap_err();
    assert!(
        e.to_string().contains("camera.json") && e.to_string().contains("invalid JSON"),
        "{e}"
    );
}

#[test]
fn mask_of_other_size_than_depth_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let dest = write_folder(tmp.path(), &[test_frame(8, 6, 0, true)]);
    let small = LabelImage {
        width: 4,
        height: 3,
        data: vec![1; 12],
    };
    small.write_png(&dest.join("masks/000000.png")).unwrap();
    let seq = Sequence::open(&dest, &ReadOptions::default()).unwrap();
    let e = seq.frame(0).unwrap_err();
    assert!(
        e.to_string().contains("mask is 4x3 but depth is 8x6"),
        "{e}"
    );
}

#[test]
fn depth_that_is_not_16_bit_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let dest = write_folder(tmp.path(), &[test_frame(8, 6, 0, true)]);
    image::RgbImage::new(8, 6)
        .save(dest.join("depth/000000.png"))
        .unwrap();
    let seq = Sequence::open(&dest, &ReadOptions::default()).unwrap();
    let e = seq.frame(0).unwrap_err();
    assert!(
        e.to_string().contains("000000.png") && e.to_string().contains("16-bit"),
        "{e}"
    );
}

#[test]
fn unknown_layouts_and_missing_paths_are_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let e = Sequence::open(tmp.path(), &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, SequenceError::UnknownFormat { .. }), "{e}");
    let e = Sequence::open(tmp.path().join("nope"), &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, SequenceError::Io { .. }), "{e}");
    let not_mcap = tmp.path().join("x.mcap");
    std::fs::write(&not_mcap, b"hello").unwrap();
    let e = Sequence::open(&not_mcap, &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, SequenceError::UnknownFormat { .. }), "{e}");
}

#[test]
fn redwood_livingroom_sample() {
    let root = sample("livingroom_5frames");
    let seq = Sequence::open(&root, &ReadOptions::default()).unwrap();
    assert_eq!(seq.info().format, SequenceFormat::Redwood);
    assert_eq!(seq.len(), 5);
    let f = seq.frame(0).unwrap();
    assert_eq!(
        f.camera,
        PinholeCamera::new(640, 480, 525.0, 525.0, 319.5, 239.5)
    );
    let raw = raw_png_u16(&root.join("depth/00000.png"), 320, 240);
    assert_eq!(f.depth.get(320, 240), (raw as f64 / 1000.0) as f32);
    assert!(f.color.is_some());
    let t = f.world_from_camera.unwrap().translation.vector;
    assert!(
        (t - Vector3::new(-0.31057997014702826, 0.5730122438481298, 2.1264800183565487)).norm()
            < 1e-12
    );
    let r = f.world_from_camera.unwrap().rotation.to_rotation_matrix();
    assert!(
        (r[(0, 0)] - -0.2739592186924325).abs() < 1e-6
            && (r[(1, 1)] - -0.9997426093226981).abs() < 1e-6
    );
}

#[test]
fn single_tum_desk_frame() {
    let root = sample("tum_desk_frame");
    let seq = Sequence::open(&root, &ReadOptions::default()).unwrap();
    assert_eq!(seq.info().format, SequenceFormat::SinglePair);
    let f = seq.frame(0).unwrap();
    assert_eq!((f.depth.width, f.depth.height), (640, 480));
    assert_eq!(f.world_from_camera.unwrap(), Isometry3::identity());
    let raw = raw_png_u16(&root.join("depth.png"), 300, 200);
    assert_eq!(f.depth.get(300, 200), (raw as f64 / 5000.0) as f32);
    let overridden = ReadOptions {
        depth_units_per_metre: Some(1000.0),
        ..Default::default()
    };
    let f2 = Sequence::open(&root, &overridden)
        .unwrap()
        .frame(0)
        .unwrap();
    assert_eq!(f2.depth.get(300, 200), (raw as f64 / 1000.0) as f32);
}

/// A small TUM RGB-D folder (640×480, as the sensors' calibrations are for that size): depth at 10 Hz, color offset by 5 ms, ground truth at 100 Hz moving along x.
fn write_tum(dir: &Path) {
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    let mut depth_txt = String::from("# depth maps\n# timestamp filename\n");
    let mut rgb_txt = String::from("# color images\n");
    for k in 0..4 {
        let t = 100.0 + 0.1 * k as f64;
        let d = LabelImage {
            width: 640,
            height: 480,
            data: vec![5000 + k as u16; 640 * 480],
        };
        d.write_png(&dir.join(format!("depth/{t:.6}.png"))).unwrap();
        depth_txt += &format!("{t:.6} depth/{t:.6}.png\n");
        if k != 2 {
            let tc = t + 0.005;
            ColorImage {
                width: 640,
                height: 480,
                data: vec![k as u8; 640 * 480 * 3],
            }
            .write_png(&dir.join(format!("rgb/{tc:.6}.png")))
            .unwrap();
            rgb_txt += &format!("{tc:.6} rgb/{tc:.6}.png\n");
        }
    }
    let mut gt = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for k in 0..28 {
        let t = 100.0 + 0.011 * k as f64;
        gt += &format!("{t:.6} {} 0 0 0 0 0 1\n", t - 100.0);
    }
    std::fs::write(dir.join("depth.txt"), depth_txt).unwrap();
    std::fs::write(dir.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(dir.join("groundtruth.txt"), gt).unwrap();
}

#[test]
fn tum_association_and_interpolation() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("rgbd_dataset_freiburg1_test");
    write_tum(&root);
    let seq = Sequence::open(
        &root,
        &ReadOptions {
            missing_pose: MissingPose::Keep,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(seq.info().format, SequenceFormat::Tum);
    assert_eq!(seq.len(), 4);
    let f1 = seq.frame(1).unwrap();
    assert_eq!(
        f1.camera.fx, 517.3,
        "freiburg1 calibration from the folder name"
    );
    assert_eq!(f1.depth.get(0, 0), 5001.0 / 5000.0);
    assert_eq!(f1.color.as_ref().unwrap().data[0], 1);
    assert!(
        seq.frame(2).unwrap().color.is_none(),
        "no color within 20 ms"
    );
    // Ground truth x = t - 100, interpolated.
    assert!((f1.world_from_camera.unwrap().translation.x - 0.1).abs() < 1e-9);
    // t = 100.3 lies past the last sample (100.297) by 3 ms: nearest sample within tolerance.
    assert!(
        (seq.frame(3)
            .unwrap()
            .world_from_camera
            .unwrap()
            .translation
            .x
            - 0.297)
            .abs()
            < 1e-9
    );
}

#[test]
fn tum_malformed_line_names_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("tum");
    write_tum(&root);
    let gt = root.join("groundtruth.txt");
    let mut content = std::fs::read_to_string(&gt).unwrap();
    content += "100.5 1 2 3 0 0 0\n";
    std::fs::write(&gt, content).unwrap();
    let e = Sequence::open(&root, &ReadOptions::default()).unwrap_err();
    assert!(
        e.to_string().contains("groundtruth.txt:30")
            && e.to_string().contains("expected 8 numbers"),
        "{e}"
    );
    std::fs::write(root.join("depth.txt"), "1.0\n").unwrap();
    let e = Sequence::open(&root, &ReadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("depth.txt:1"), "{e}");
}

#[test]
fn inspect_command_reports_a_folder_sequence() {
    let tmp = tempfile::tempdir().unwrap();
    let dest = write_folder(
        tmp.path(),
        &[test_frame(16, 12, 0, true), test_frame(16, 12, 1, false)],
    );
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sdfest"))
        .args(["inspect", "--json"])
        .arg(&dest)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["format"], "folder");
    assert_eq!(v["frames"], 2);
    assert_eq!(v["frames_with_pose"], 1);
    assert_eq!(v["frames_with_masks"], 2);
    assert_eq!(v["categories"]["mug"], 2);
    assert_eq!(v["resolution"], serde_json::json!([16, 12]));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sdfest"))
        .args(["inspect"])
        .arg(tmp.path().join("missing"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing"));
}
