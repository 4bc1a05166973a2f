//! MCAP reading against a fixture written by the official Python `mcap` + `mcap-ros2-support` packages
//! (tests/fixtures/make_ros2_fixture.py), and a round trip through our writer.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use sdfest::geometry::PinholeCamera;
use sdfest::io::mcap::{DepthEncoding, McapSource, McapWriter, McapWriterOptions};
use sdfest::io::{
    ColorImage, DepthImage, Frame, FrameSource, Instance, InstanceMasks, LabelImage, McapTopics,
    MissingPose, ReadOptions, Sequence,
};
use serde_json::Value;

mod common;

fn fixture() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ros2_small.mcap"
    ))
}

fn expected() -> Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ros2_small_expected.json"
    ))
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

fn options(topics: McapTopics) -> ReadOptions {
    ReadOptions {
        missing_pose: MissingPose::Keep,
        topics,
        ..Default::default()
    }
}

fn pose_of(v: &Value) -> Isometry3<f64> {
    let t: Vec<f64> = v["translation"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let q: Vec<f64> = v["rotation_xyzw"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    sdfest::geometry::isometry_from_xyzw([t[0], t[1], t[2]], [q[0], q[1], q[2], q[3]]).unwrap()
}

fn assert_pose_close(a: &Isometry3<f64>, b: &Isometry3<f64>, tol: f64, what: &str) {
    let dt = (a.translation.vector - b.translation.vector).norm();
    let dr = a.rotation.angle_to(&b.rotation);
    assert!(
        dt < tol && dr < tol,
        "{what}: translation off by {dt}, rotation by {dr} rad"
    );
}

fn samples(v: &Value) -> Vec<(u32, u32, &Value)> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s[0].as_u64().unwrap() as u32,
                s[1].as_u64().unwrap() as u32,
                &s[2],
            )
        })
        .collect()
}

#[test]
fn decodes_python_fixture_exactly() {
    let exp = expected();
    let src = McapSource::open(&fixture(), &options(McapTopics::default())).unwrap();
    let frames = exp["frames"].as_array().unwrap();
    assert_eq!(src.len(), frames.len());
    for (i, ef) in frames.iter().enumerate() {
        let meta = src.meta(i);
        assert_eq!(
            meta.has_pose,
            ef["has_pose"].as_bool().unwrap(),
            "frame {i}"
        );
        let f = src.load(i).unwrap();
        f.check().unwrap();
        let stamp_ns = ef["stamp_ns"].as_i64().unwrap();
        assert_eq!(f.timestamp, stamp_ns as f64 / 1e9);
        assert_eq!(meta.timestamp, f.timestamp);

        let cam = &ef["camera"];
        let expected_cam = PinholeCamera::new(
            cam["width"].as_u64().unwrap() as u32,
            cam["height"].as_u64().unwrap() as u32,
            cam["fx"].as_f64().unwrap(),
            cam["fy"].as_f64().unwrap(),
            cam["cx"].as_f64().unwrap(),
            cam["cy"].as_f64().unwrap(),
        );
        assert_eq!(f.camera, expected_cam, "frame {i}");

        for (u, v, mm) in samples(&ef["depth_mm_samples"]) {
            let want = (mm.as_u64().unwrap() as f64 / 1000.0) as f32;
            assert_eq!(f.depth.get(u, v), want, "frame {i} depth at ({u}, {v})");
        }
        match ef["color_samples"].as_array() {
            Some(_) => {
                let color = f.color.as_ref().expect("color");
                for (u, v, rgb) in samples(&ef["color_samples"]) {
                    let want: Vec<u8> = rgb
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|c| c.as_u64().unwrap() as u8)
                        .collect();
                    assert_eq!(
                        color.get(u, v).to_vec(),
                        want,
                        "frame {i} color at ({u}, {v})"
                    );
                }
            }
            None => assert!(
                f.color.is_none(),
                "frame {i}: the color is 30 ms away and must not match"
            ),
        }
        match ef["mask_samples"].as_array() {
            Some(_) => {
                let masks = f.masks.as_ref().expect("masks");
                for (u, v, l) in samples(&ef["mask_samples"]) {
                    assert_eq!(
                        masks.labels.get(u, v) as u64,
                        l.as_u64().unwrap(),
                        "frame {i} label at ({u}, {v})"
                    );
                }
                let want: Vec<Instance> = ef["instances"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| Instance {
                        label: x["label"].as_u64().unwrap() as u16,
                        category: x["category"].as_str().unwrap().into(),
                        score: x["score"].as_f64().unwrap() as f32,
                        track_id: None,
                    })
                    .collect();
                assert_eq!(masks.instances, want, "frame {i}");
            }
            None => assert!(f.masks.is_none(), "frame {i}"),
        }
        match (&f.world_from_camera, ef["world_from_camera"].is_null()) {
            (Some(p), false) => assert_pose_close(
                p,
                &pose_of(&ef["world_from_camera"]),
                1e-9,
                &format!("frame {i}"),
            ),
            (None, true) => {}
            (got, _) => panic!(
                "frame {i}: pose {got:?} but expected {}",
                ef["world_from_camera"]
            ),
        }
    }
}

#[test]
fn decodes_32fc1_variant_and_explicit_fixed_frame() {
    let exp = expected();
    let topics = McapTopics {
        depth: exp["depth_topic_32"].as_str().unwrap().into(),
        fixed_frame: Some("odom".into()),
        ..Default::default()
    };
    let src = McapSource::open(&fixture(), &options(topics)).unwrap();
    for (i, ef) in exp["frames"].as_array().unwrap().iter().enumerate() {
        let f = src.load(i).unwrap();
        for (u, v, d) in samples(&ef["depth_float_samples"]) {
            assert_eq!(
                f.depth.get(u, v),
                d.as_f64().unwrap() as f32,
                "frame {i} float depth at ({u}, {v})"
            );
        }
        if let Some(p) = &f.world_from_camera {
            assert_pose_close(
                p,
                &pose_of(&ef["odom_from_camera"]),
                1e-9,
                &format!("frame {i} in odom"),
            );
        } else {
            assert!(ef["odom_from_camera"].is_null());
        }
    }
}

#[test]
fn describe_lists_every_topic() {
    let src = McapSource::open(&fixture(), &options(McapTopics::default())).unwrap();
    let text = src.describe().join("\n");
    for needle in [
        "topic /camera/depth/image_rect_raw: sensor_msgs/msg/Image, 4 messages, 16UC1 64x48 [depth]",
        "topic /camera/depth/image_float: sensor_msgs/msg/Image, 4 messages, 32FC1 64x48",
        "topic /camera/color/image_raw: sensor_msgs/msg/Image, 5 messages, bgr8 64x48 [color]",
        "topic /camera/depth/camera_info: sensor_msgs/msg/CameraInfo, 2 messages",
        "topic /camera/instances/image: sensor_msgs/msg/Image, 2 messages, mono16 64x48",
        "topic /camera/instances/detections: vision_msgs/msg/Detection2DArray, 2 messages",
        "topic /tf: tf2_msgs/msg/TFMessage, 12 messages",
        "topic /tf_static: tf2_msgs/msg/TFMessage, 1 messages",
        "tf tree rooted at 'map'",
        "fixed frame: map (root of the tf tree)",
        "4 frames from '/camera/depth/image_rect_raw'",
    ] {
        assert!(text.contains(needle), "missing '{needle}' in:\n{text}");
    }
}

fn synthetic_frame(index: usize, width: u32, height: u32, pose: bool) -> Frame {
    let n = (width * height) as usize;
    let depth: Vec<f32> = (0..n)
        .map(|p| {
            let mm = if p % 11 == 0 {
                0
            } else {
                400 + (p * 37 + index * 101) % 3000
            };
            (mm as f64 / 1000.0) as f32
        })
        .collect();
    let color: Vec<u8> = (0..n * 3)
        .map(|k| ((k * 31 + index * 7) % 256) as u8)
        .collect();
    let labels: Vec<u16> = (0..n)
        .map(|p| {
            let (u, v) = (p as u32 % width, p as u32 / width);
            if u < width / 3 && v < height / 2 {
                2
            } else if u > width / 2 && v > height / 3 {
                300 + index as u16
            } else {
                0
            }
        })
        .collect();
    let q = UnitQuaternion::from_euler_angles(0.1 * index as f64, -0.3, 0.7 + 0.2 * index as f64);
    Frame {
        index,
        timestamp: 12.5 + 0.1 * index as f64,
        depth: DepthImage {
            width,
            height,
            data: depth,
        },
        color: Some(ColorImage {
            width,
            height,
            data: color,
        }),
        // Principal point inside the image (readers reject it elsewhere), off the centre to catch swaps.
        camera: PinholeCamera::new(
            width,
            height,
            30.0 + index as f64,
            31.0,
            0.45 * width as f64,
            0.55 * height as f64,
        ),
        world_from_camera: pose
            .then(|| Isometry3::from_parts(Translation3::new(0.3 * index as f64, -1.0, 0.25), q)),
        masks: Some(InstanceMasks {
            labels: LabelImage {
                width,
                height,
                data: labels,
            },
            instances: vec![
                Instance {
                    label: 2,
                    category: "mug".into(),
                    score: 0.875,
                    track_id: None,
                },
                Instance {
                    label: 300 + index as u16,
                    category: "laptop".into(),
                    score: 1.0,
                    track_id: None,
                },
            ],
        }),
    }
}

fn assert_same_frame(a: &Frame, b: &Frame) {
    assert_eq!(a.timestamp, b.timestamp);
    assert_eq!(a.depth, b.depth, "depth must be bit-exact");
    assert_eq!(a.color, b.color);
    assert_eq!(a.camera, b.camera);
    assert_eq!(a.masks, b.masks);
    assert_pose_close(
        a.world_from_camera.as_ref().unwrap(),
        b.world_from_camera.as_ref().unwrap(),
        1e-9,
        "pose",
    );
}

fn round_trip(dir: &Path, encoding: DepthEncoding) {
    let path = dir.join(format!("rt_{encoding:?}.mcap"));
    let topics = McapTopics::default();
    let frames: Vec<Frame> = (0..3).map(|i| synthetic_frame(i, 32, 24, true)).collect();
    let mut w = McapWriter::create(
        &path,
        &topics,
        McapWriterOptions {
            depth_encoding: encoding,
            chunk_bytes: 8 << 10,
        },
    )
    .unwrap();
    for f in &frames {
        w.write_frame(f, "camera_color_optical_frame").unwrap();
    }
    w.finish().unwrap();

    let seq = Sequence::open(&path, &ReadOptions::default()).unwrap();
    assert_eq!(seq.info().frame_count, 3);
    assert_eq!(seq.info().skipped_without_pose, 0);
    for (i, f) in frames.iter().enumerate() {
        assert_same_frame(f, &seq.frame(i).unwrap());
    }
    // Random access in any order gives the same frames.
    assert_same_frame(&frames[2], &seq.frame(2).unwrap());
    assert_same_frame(&frames[0], &seq.frame(0).unwrap());
    let text = seq.source().describe().join("\n");
    assert!(
        text.contains("fixed frame: world (root of the tf tree)"),
        "{text}"
    );
}

#[test]
fn writer_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    round_trip(dir.path(), DepthEncoding::Millimetres16);
    round_trip(dir.path(), DepthEncoding::Metres32);
}

#[test]
fn written_schemas_carry_full_definitions() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.mcap");
    let mut w =
        McapWriter::create(&path, &McapTopics::default(), McapWriterOptions::default()).unwrap();
    w.write_frame(&synthetic_frame(0, 8, 6, true), "cam")
        .unwrap();
    w.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut names: Vec<&str> = summary.schemas.values().map(|s| s.name.as_str()).collect();
    names.sort();
    assert_eq!(
        names,
        [
            "sensor_msgs/msg/CameraInfo",
            "sensor_msgs/msg/Image",
            "tf2_msgs/msg/TFMessage",
            "vision_msgs/msg/Detection2DArray"
        ]
    );
    for s in summary.schemas.values() {
        assert_eq!(s.encoding, "ros2msg");
        let text = std::str::from_utf8(&s.data).unwrap();
        assert!(text.contains("\n================================================================================\nMSG: std_msgs/msg/Header\n"), "{text}");
    }
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd")
    );
    for c in summary.channels.values() {
        assert_eq!(c.message_encoding, "cdr");
    }
}

#[test]
fn unfinished_writer_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("partial.mcap");
    {
        let mut w = McapWriter::create(&path, &McapTopics::default(), McapWriterOptions::default())
            .unwrap();
        w.write_frame(&synthetic_frame(0, 8, 6, true), "cam")
            .unwrap();
        // A bad frame is an error, and the writer is then dropped without finish.
        let mut bad = synthetic_frame(1, 8, 6, true);
        bad.camera.width = 9;
        assert!(matches!(
            w.write_frame(&bad, "cam"),
            Err(sdfest::io::SequenceError::BadFrame { .. })
        ));
    }
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "no file, no temporary left"
    );
}

#[test]
fn unindexed_and_unchunked_copies_read_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let reference = McapSource::open(&fixture(), &options(McapTopics::default())).unwrap();
    for chunked in [true, false] {
        let path = dir.path().join(format!("copy_{chunked}.mcap"));
        std::fs::write(&path, common::rewrite(&common::fixture_bytes(), chunked)).unwrap();
        let copy = McapSource::open(&path, &options(McapTopics::default())).unwrap();
        assert_eq!(copy.len(), reference.len());
        for i in (0..copy.len()).rev() {
            let (a, b) = (reference.load(i).unwrap(), copy.load(i).unwrap());
            assert_eq!(
                (a.timestamp, &a.depth, &a.color, &a.camera, &a.masks),
                (b.timestamp, &b.depth, &b.color, &b.camera, &b.masks)
            );
            assert_eq!(a.world_from_camera, b.world_from_camera);
        }
    }
}
