//! Damaged and inconsistent MCAP recordings: each gives the right error kind, naming the file and topic,
//! and nothing panics.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use sdfest::io::mcap::messages::{
    CameraInfoMsg, Detection2D, Detection2DArrayMsg, Header, ImageMsg, ObjectHypothesisWithPose,
    TfMessage, Time, TransformStampedMsg,
};
use sdfest::io::mcap::{McapSource, schemas};
use sdfest::io::{FrameSource, McapTopics, MissingPose, ReadOptions, Sequence, SequenceError};

mod common;
use common::{fixture_bytes, rewrite};

fn open(path: &Path) -> Result<McapSource, SequenceError> {
    McapSource::open(path, &ReadOptions::default())
}

/// Writes messages `(topic, schema name, CDR payload, log time ns)` as a ROS 2 MCAP.
fn write_raw(path: &Path, messages: &[(&str, &str, Vec<u8>, u64)]) {
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(std::io::BufWriter::new(
            std::fs::File::create(path).unwrap(),
        ))
        .unwrap();
    for (seq, (topic, schema, data, t)) in messages.iter().enumerate() {
        let def = schemas::definition(schema).unwrap_or_default();
        let schema_id = w.add_schema(schema, "ros2msg", def.as_bytes()).unwrap();
        let channel = w
            .add_channel(schema_id, topic, "cdr", &BTreeMap::new())
            .unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: seq as u32,
            log_time: *t,
            publish_time: *t,
        };
        w.write_to_known_channel(&header, data).unwrap();
    }
    w.finish().unwrap();
}

const OPTICAL: &str = "camera_optical";

fn header(ns: u64) -> Header {
    Header {
        stamp: Time::from_nanos(ns as i64).unwrap(),
        frame_id: OPTICAL.into(),
    }
}

fn image(ns: u64, width: u32, height: u32, encoding: &str, step: u32, data_len: usize) -> Vec<u8> {
    ImageMsg {
        header: header(ns),
        height,
        width,
        encoding: encoding.into(),
        is_bigendian: 0,
        step,
        data: Cow::Owned(vec![7u8; data_len]),
    }
    .to_cdr()
    .unwrap()
}

fn depth16(ns: u64, width: u32, height: u32) -> Vec<u8> {
    image(
        ns,
        width,
        height,
        "16UC1",
        width * 2,
        (width * height * 2) as usize,
    )
}

fn camera_info(ns: u64, width: u32, height: u32) -> Vec<u8> {
    CameraInfoMsg {
        header: header(ns),
        width,
        height,
        k: [20.0, 0.0, 7.5, 0.0, 20.0, 5.5, 0.0, 0.0, 1.0],
        ..Default::default()
    }
    .to_cdr()
    .unwrap()
}

fn tf(ns: u64, static_: bool) -> (&'static str, &'static str, Vec<u8>, u64) {
    let msg = TfMessage {
        transforms: vec![TransformStampedMsg {
            header: Header {
                stamp: Time::from_nanos(ns as i64).unwrap(),
                frame_id: "world".into(),
            },
            child_frame_id: OPTICAL.into(),
            translation: [1.0, 2.0, 3.0],
            rotation: [0.0, 0.0, 0.0, 1.0],
        }],
    };
    (
        if static_ { "/tf_static" } else { "/tf" },
        schemas::TF_MESSAGE,
        msg.to_cdr().unwrap(),
        ns,
    )
}

struct Case {
    _dir: tempfile::TempDir,
    path: PathBuf,
}

fn case(messages: &[(&str, &str, Vec<u8>, u64)]) -> Case {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("case.mcap");
    write_raw(&path, messages);
    Case { _dir: dir, path }
}

fn topics() -> McapTopics {
    McapTopics::default()
}

fn assert_names(err: &SequenceError, path: &Path, needles: &[&str]) {
    let text = err.to_string();
    assert!(
        text.contains(&path.display().to_string()),
        "error does not name the file: {text}"
    );
    for n in needles {
        assert!(text.contains(n), "error does not mention '{n}': {text}");
    }
}

#[test]
fn valid_base_case_opens() {
    // The helpers themselves produce a readable recording, so the failures below are the injected ones.
    let t = topics();
    let c = case(&[
        tf(0, true),
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000),
        (
            &t.masks,
            schemas::IMAGE,
            image(1000, 16, 12, "mono16", 32, 16 * 12 * 2),
            1000,
        ),
    ]);
    let src = open(&c.path).unwrap();
    assert_eq!(src.len(), 1);
    let f = src.load(0).unwrap();
    assert!(f.world_from_camera.is_some() && f.masks.is_some());
}

#[test]
fn truncated_file_is_corrupt() {
    let bytes = fixture_bytes();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("half.mcap");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = open(&path).unwrap_err();
    assert!(matches!(err, SequenceError::CorruptMcap { .. }), "{err}");
    // Regression (#14): named as truncated, not "length exceeds limit".
    assert_names(&err, &path, &["corrupt MCAP", "truncated"]);
    assert!(!err.to_string().contains("exceeds limit"), "{err}");
    // Cut anywhere inside a record (here a chunk): still "truncated".
    for cut in [bytes.len() / 3, bytes.len() - 100, 100] {
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let err = open(&path).unwrap_err();
        assert!(err.to_string().contains("truncated"), "cut at {cut}: {err}");
    }
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    // Sequence::open detects the format from the magic and reports the same.
    let err = Sequence::open(&path, &ReadOptions::default()).unwrap_err();
    assert!(matches!(err, SequenceError::CorruptMcap { .. }), "{err}");
}

#[test]
fn corrupt_chunk_is_corrupt() {
    let mut bytes = fixture_bytes();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunk = &summary.chunk_indexes[1];
    let mid = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    for b in &mut bytes[mid..mid + 16] {
        *b ^= 0x5a;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad_chunk.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let err = open(&path).unwrap_err();
    assert!(matches!(err, SequenceError::CorruptMcap { .. }), "{err}");
    assert_names(
        &err,
        &path,
        &[&format!("chunk at byte {}", chunk.chunk_start_offset)],
    );
}

#[test]
fn unknown_schema_on_depth_topic() {
    let t = topics();
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (
            &t.depth,
            "sensor_msgs/msg/PointCloud2",
            vec![0, 1, 0, 0],
            1000,
        ),
    ]);
    let err = open(&c.path).unwrap_err();
    assert!(
        matches!(&err, SequenceError::Unsupported { topic, what: "schema", .. } if *topic == t.depth),
        "{err}"
    );
    assert_names(&err, &c.path, &[&t.depth, "sensor_msgs/msg/PointCloud2"]);
}

#[test]
fn damaged_compressed_depth_is_named() {
    // A CompressedImage on the depth topic is read (compressedDepth); one whose payload is cut off is a
    // bad message naming the topic, not a panic.
    let t = topics();
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (
            &t.depth,
            "sensor_msgs/msg/CompressedImage",
            vec![0, 1, 0, 0],
            1000,
        ),
    ]);
    let err = open(&c.path).unwrap_err();
    assert!(
        matches!(&err, SequenceError::BadMessage { topic, .. } if *topic == t.depth),
        "{err}"
    );
}

#[test]
fn unknown_image_encoding() {
    let t = topics();
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (
            &t.depth,
            schemas::IMAGE,
            image(1000, 16, 12, "yuv422", 32, 16 * 12 * 2),
            1000,
        ),
    ]);
    let err = open(&c.path).unwrap_err();
    assert!(
        matches!(&err, SequenceError::Unsupported { topic, what: "image encoding", found, .. } if *topic == t.depth && found == "yuv422"),
        "{err}"
    );
    assert_names(&err, &c.path, &[&t.depth, "yuv422"]);
    // A color encoding on the depth topic is as unknown there.
    let c = case(&[(
        &t.depth,
        schemas::IMAGE,
        image(1000, 16, 12, "rgb8", 48, 16 * 12 * 3),
        1000,
    )]);
    assert!(matches!(
        open(&c.path),
        Err(SequenceError::Unsupported {
            what: "image encoding",
            ..
        })
    ));
}

#[test]
fn step_and_size_mismatch() {
    let t = topics();
    // step x height exceeds the data.
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (
            &t.depth,
            schemas::IMAGE,
            image(1000, 16, 12, "16UC1", 32, 32 * 12 - 1),
            1000,
        ),
    ]);
    let err = open(&c.path).unwrap_err();
    assert!(
        matches!(&err, SequenceError::BadMessage { topic, log_time_ns: 1000, .. } if *topic == t.depth),
        "{err}"
    );
    assert_names(&err, &c.path, &[&t.depth, "step 32 x height 12"]);
    // step shorter than a row.
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (
            &t.color,
            schemas::IMAGE,
            image(1000, 16, 12, "bgr8", 47, 47 * 12),
            1000,
        ),
        (&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000),
    ]);
    let err = open(&c.path).unwrap_err();
    assert!(
        matches!(&err, SequenceError::BadMessage { topic, .. } if *topic == t.color),
        "{err}"
    );
    assert_names(&err, &c.path, &[&t.color, "step 47"]);
}

#[test]
fn depth_and_mask_of_different_sizes() {
    let t = topics();
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000),
        (
            &t.masks,
            schemas::IMAGE,
            image(1000, 8, 12, "mono16", 16, 8 * 12 * 2),
            1000,
        ),
    ]);
    let err = open(&c.path).unwrap_err();
    assert!(
        matches!(err, SequenceError::BadFrame { frame: 0, .. }),
        "{err}"
    );
    assert_names(&err, &c.path, &[&t.masks, "8x12", "16x12"]);
    // Color and CameraInfo must match the depth size too.
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000),
        (
            &t.color,
            schemas::IMAGE,
            image(1010, 8, 6, "rgb8", 24, 24 * 6),
            1010,
        ),
    ]);
    let err = open(&c.path).unwrap_err();
    assert!(matches!(err, SequenceError::BadFrame { .. }), "{err}");
    assert_names(&err, &c.path, &[&t.color]);
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 640, 480),
            1000,
        ),
        (&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000),
    ]);
    let err = open(&c.path).unwrap_err();
    assert!(matches!(err, SequenceError::BadFrame { .. }), "{err}");
    assert_names(&err, &c.path, &[&t.camera_info, "640x480"]);
}

#[test]
fn missing_camera_info_and_depth() {
    let t = topics();
    let c = case(&[(&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000)]);
    let err = open(&c.path).unwrap_err();
    assert!(matches!(err, SequenceError::Missing { .. }), "{err}");
    assert_names(&err, &c.path, &[&t.camera_info, "CameraInfo"]);

    let c = case(&[(
        &t.camera_info,
        schemas::CAMERA_INFO,
        camera_info(1000, 16, 12),
        1000,
    )]);
    let err = open(&c.path).unwrap_err();
    assert!(matches!(err, SequenceError::Missing { .. }), "{err}");
    assert_names(&err, &c.path, &[&t.depth, &t.camera_info]);
}

#[test]
fn bad_detection_id_fails_the_frame() {
    let t = topics();
    let det = Detection2DArrayMsg {
        header: header(1000),
        detections: vec![Detection2D {
            header: header(1000),
            results: vec![ObjectHypothesisWithPose {
                class_id: "mug".into(),
                score: 0.5,
                ..Default::default()
            }],
            id: "mug-1".into(),
            ..Default::default()
        }],
    };
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000),
        (
            &t.masks,
            schemas::IMAGE,
            image(1000, 16, 12, "mono16", 32, 16 * 12 * 2),
            1000,
        ),
        (
            &t.detections,
            schemas::DETECTION_2D_ARRAY,
            det.to_cdr().unwrap(),
            1000,
        ),
    ]);
    let src = open(&c.path).unwrap();
    let err = src.load(0).unwrap_err();
    assert!(
        matches!(&err, SequenceError::BadMessage { topic, .. } if *topic == t.detections),
        "{err}"
    );
    assert_names(&err, &c.path, &[&t.detections, "mug-1"]);
}

#[test]
fn frames_without_pose_follow_the_policy() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fixture.mcap");
    std::fs::write(&path, fixture_bytes()).unwrap();
    let skip = Sequence::open(
        &path,
        &ReadOptions {
            missing_pose: MissingPose::Skip,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(
        (
            skip.info().raw_frame_count,
            skip.info().frame_count,
            skip.info().skipped_without_pose
        ),
        (4, 3, 1)
    );
    assert!(
        skip.frames()
            .all(|f| f.unwrap().world_from_camera.is_some())
    );

    let err = Sequence::open(
        &path,
        &ReadOptions {
            missing_pose: MissingPose::Error,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(
        matches!(err, SequenceError::BadFrame { frame: 3, .. }),
        "{err}"
    );
    assert_names(&err, &path, &["no camera pose"]);

    // Without any /tf no frame has a pose; an unknown fixed frame is an error naming it.
    let t = topics();
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000),
    ]);
    let seq = Sequence::open(&c.path, &ReadOptions::default()).unwrap();
    assert_eq!(
        (seq.info().frame_count, seq.info().skipped_without_pose),
        (0, 1)
    );
    let topics = McapTopics {
        fixed_frame: Some("earth".into()),
        ..Default::default()
    };
    let err = Sequence::open(
        &path,
        &ReadOptions {
            topics,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(matches!(err, SequenceError::Missing { .. }), "{err}");
    assert_names(&err, &path, &["'earth'", "/tf"]);
}

/// Damages `original` `trials` times (byte flips, sometimes a truncation) and reads each result fully.
/// Returns how many opened and how many failed.
fn damage(original: &[u8], trials: usize, seed: u64) -> (usize, usize) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("damaged.mcap");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut opened, mut failed) = (0, 0);
    for trial in 0..trials {
        let mut bytes = original.to_vec();
        if trial % 8 == 7 {
            let cut = rng.random_range(0..bytes.len());
            bytes.truncate(cut);
        } else {
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..bytes.len());
                bytes[i] ^= rng.random_range(1..=255u8);
            }
        }
        std::fs::write(&path, &bytes).unwrap();
        match open(&path) {
            Ok(src) => {
                opened += 1;
                let _ = src.describe();
                for i in 0..src.len() {
                    let _ = src.load(i);
                }
            }
            Err(e) => {
                failed += 1;
                assert!(e.to_string().contains(&path.display().to_string()), "{e}");
            }
        }
    }
    (opened, failed)
}

#[test]
fn random_damage_never_panics() {
    let original = fixture_bytes();
    // The fixture has chunk and summary CRCs: every flip is detected (as an error, never a panic).
    let (opened, failed) = damage(&original, 200, 7);
    assert_eq!(opened + failed, 200);
    // Without CRCs and compression, flips reach the CDR payloads and the pixel data; some files still
    // open (flipped pixels), others fail in the container or in a message, and none panics.
    for (chunked, seed) in [(true, 11), (false, 13)] {
        let (opened, failed) = damage(&rewrite(&original, chunked), 150, seed);
        assert!(
            opened > 0 && failed > 0,
            "chunked {chunked}: opened {opened}, failed {failed}"
        );
    }
}

#[test]
fn unsupported_lens_distortion_is_an_error_not_ignored() {
    // A distortion model this reader cannot undistort, with non-zero coefficients, must not be read as a
    // pinhole: the error names the camera info topic and the model.
    let t = topics();
    let mut info = CameraInfoMsg::from_cdr(&camera_info(1000, 16, 12)).unwrap();
    info.distortion_model = "kannala_brandt".into();
    info.d = vec![0.1, 0.02, 0.0, 0.0];
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            info.to_cdr().unwrap(),
            1000,
        ),
        (&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000),
    ]);
    let err = open(&c.path).unwrap_err();
    assert_names(&err, &c.path, &[&t.camera_info, "kannala_brandt"]);
    // On the color CameraInfo, which only registration would use, the same lens is no error while depth
    // and color are one camera.
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            camera_info(1000, 16, 12),
            1000,
        ),
        (
            &t.color_camera_info,
            schemas::CAMERA_INFO,
            info.to_cdr().unwrap(),
            1000,
        ),
        (&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000),
    ]);
    assert!(open(&c.path).is_ok());
    // The same model with all coefficients zero is a pinhole.
    info.d = vec![0.0; 4];
    let c = case(&[
        (
            &t.camera_info,
            schemas::CAMERA_INFO,
            info.to_cdr().unwrap(),
            1000,
        ),
        (&t.depth, schemas::IMAGE, depth16(1000, 16, 12), 1000),
    ]);
    assert!(open(&c.path).is_ok());
}
