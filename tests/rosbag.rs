//! rosbag2 bags against fixtures written by real ROS 2 writers from PyPI (`rosbags` for SQLite,
//! `mcap` + `mcap-ros2-support` for a split MCAP bag with lz4 chunks), by
//! tests/fixtures/rosbag/make_rosbag_fixtures.py: compressed color, compressedDepth (16UC1 PNG, 32FC1 PNG
//! and RVL), CameraInfo with plumb_bob distortion, /tf or an Odometry topic, masks + detections.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests stop at the line that failed

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use sdfest::geometry::isometry_from_xyzw;
use sdfest::io::{
    ColorImage, DepthImage, Frame, LabelImage, McapTopics, MissingPose, ReadOptions, Sequence,
    SequenceError, SequenceFormat,
};
use sdfest::map::{MapSettings, NoProgress, map_sequence};
use sdfest::shape::registry::ModelRegistry;
use serde_json::Value;

fn dir() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/rosbag"
    ))
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir().join("expected/expected.json")).unwrap())
        .unwrap()
}

fn options(topics: McapTopics) -> ReadOptions {
    ReadOptions {
        missing_pose: MissingPose::Keep,
        topics,
        ..Default::default()
    }
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The optical frame's pose the script recorded: `world_from_link(frame) * link_from_optical`.
fn expected_pose(bag: &str, frame: usize) -> Isometry3<f64> {
    let e = expected();
    let link = &e[bag]["world_from_link"][frame];
    let (t, q) = (floats(&link[0]), floats(&link[1]));
    let world_from_link = isometry_from_xyzw([t[0], t[1], t[2]], [q[0], q[1], q[2], q[3]]).unwrap();
    let t = floats(&e[bag]["link_from_optical_xyz"]);
    let q = floats(&e["link_from_optical_xyzw"]);
    world_from_link * isometry_from_xyzw([t[0], t[1], t[2]], [q[0], q[1], q[2], q[3]]).unwrap()
}

fn assert_pose(frame: &Frame, expected: &Isometry3<f64>, tol: f64) {
    let pose = frame.world_from_camera.expect("frame has a pose");
    let dt = (pose.translation.vector - expected.translation.vector).norm();
    let dr = pose.rotation.angle_to(&expected.rotation);
    assert!(
        dt < tol && dr < tol,
        "frame {}: pose off by {dt} m, {dr} rad",
        frame.index
    );
}

fn depth_mm(name: &str) -> DepthImage {
    DepthImage::read_png(&dir().join("expected").join(name), 1000.0).unwrap()
}

/// The 32FC1 original of a frame (metres, NaN invalid) as OpenCV undistorts it.
fn undistorted_depth_m(frame: usize) -> Vec<f32> {
    let bytes =
        std::fs::read(dir().join(format!("expected/undistorted_depth_m_{frame}.f32"))).unwrap();
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

fn labels(name: &str) -> LabelImage {
    LabelImage::read_png(&dir().join("expected").join(name)).unwrap()
}

fn color(name: &str) -> ColorImage {
    ColorImage::read(&dir().join("expected").join(name)).unwrap()
}

/// The share of pixels equal in both images.
fn agreement<T: PartialEq>(a: &[T], b: &[T]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).filter(|(x, y)| x == y).count() as f64 / a.len() as f64
}

/// The share of pixels of 32FC1 depth decoded from compressedDepth's inverse-depth quantization that
/// are within one quantization step (`d² / a`) of `original`, where NaN (and OpenCV's 0 outside the
/// image) must decode to 0.
fn quantized_agreement(decoded: &DepthImage, original: &[f32]) -> f64 {
    let a = expected()["quant_a"].as_f64().unwrap();
    let good = decoded
        .data
        .iter()
        .zip(original)
        .filter(|&(&got, &want)| {
            if want.is_nan() || want == 0.0 {
                return got == 0.0;
            }
            let step = (want as f64).powi(2) / a;
            ((got - want) as f64).abs() <= 1.01 * step + 1e-6
        })
        .count();
    good as f64 / original.len() as f64
}

#[test]
fn sqlite_bag_written_by_rosbags() {
    let seq = Sequence::open(dir().join("sqlite_bag"), &options(McapTopics::default())).unwrap();
    assert_eq!(seq.info().format, SequenceFormat::Rosbag2);
    assert_eq!(seq.len(), 3);
    let description = seq.source().describe().join("\n");
    for needle in [
        "rosbag2 bag folder (SQLite storage",
        "sqlite_bag.db3: SQLite",
        "/camera/depth/image_rect_raw/compressedDepth: sensor_msgs/msg/CompressedImage, 3 messages, 16UC1; compressedDepth png 32x24 [depth]",
        "/camera/color/image_raw/compressed: sensor_msgs/msg/CompressedImage, 3 messages, rgb8; jpeg compressed bgr8 32x24 [color]",
    ] {
        assert!(
            description.contains(needle),
            "no '{needle}' in:\n{description}"
        );
    }
    assert!(seq.warnings().is_empty(), "{:?}", seq.warnings());
    for k in 0..3 {
        let frame = seq.frame(k).unwrap();
        // 16UC1 PNG is lossless: after undistortion it is OpenCV's undistortion of the original, but for
        // pixels whose source lies half-way between two.
        let share = agreement(
            &frame.depth.data,
            &depth_mm(&format!("undistorted_depth_mm_{k}.png")).data,
        );
        eprintln!("sqlite frame {k}: depth agrees with OpenCV on {share:.4} of the pixels");
        assert!(
            share > 0.97,
            "frame {k}: depth agrees with OpenCV on {share}"
        );
        // JPEG at quality 95: close.
        let c = frame.color.as_ref().unwrap();
        let want = color(&format!("undistorted_color_{k}.png"));
        let errors: Vec<i32> = c
            .data
            .iter()
            .zip(&want.data)
            .map(|(&a, &b)| (a as i32 - b as i32).abs())
            .collect();
        let mean = errors.iter().sum::<i32>() as f64 / errors.len() as f64;
        eprintln!("sqlite frame {k}: JPEG color mean error {mean:.2}");
        assert!(mean < 4.0, "frame {k}: JPEG mean error {mean}");
        let masks = frame.masks.as_ref().unwrap();
        let share = agreement(
            &masks.labels.data,
            &labels(&format!("undistorted_labels_{k}.png")).data,
        );
        assert!(
            share > 0.97,
            "frame {k}: labels agree with OpenCV on {share}"
        );
        let cats: Vec<(u16, &str)> = masks
            .instances
            .iter()
            .map(|i| (i.label, i.category.as_str()))
            .collect();
        assert_eq!(cats, vec![(1, "mug"), (2, "bottle")]);
        assert_pose(&frame, &expected_pose("sqlite_bag", k), 1e-9);
    }
    // The 32FC1 topic of the same bag (PNG of quantized inverse depth), undistorted: OpenCV's
    // undistortion of the float original within a quantization step.
    let topics = McapTopics {
        depth: "/camera/depth32/image".into(),
        ..McapTopics::default()
    };
    let seq32 = Sequence::open(dir().join("sqlite_bag"), &options(topics)).unwrap();
    for k in 0..3 {
        let share = quantized_agreement(&seq32.frame(k).unwrap().depth, &undistorted_depth_m(k));
        eprintln!("sqlite frame {k}: 32FC1 within a quantization step on {share:.4} of the pixels");
        assert!(share > 0.97, "frame {k}: 32FC1 depth agrees on {share}");
    }
}

#[test]
fn bare_db3_file_opens() {
    let seq = Sequence::open(
        dir().join("sqlite_bag/sqlite_bag.db3"),
        &options(McapTopics::default()),
    )
    .unwrap();
    assert_eq!(seq.len(), 3);
    assert!(seq.source().describe()[0].contains("rosbag2 SQLite file"));
}

fn mcap_topics() -> McapTopics {
    McapTopics {
        pose: Some("/odom".into()),
        ..McapTopics::default()
    }
}

#[test]
fn split_mcap_bag_with_lz4_distortion_and_odometry() {
    let seq = Sequence::open(dir().join("mcap_split_bag"), &options(mcap_topics())).unwrap();
    assert_eq!(seq.len(), 3);
    let description = seq.source().describe().join("\n");
    for needle in [
        "rosbag2 bag folder (MCAP storage",
        "mcap_split_bag_0.mcap: MCAP",
        "mcap_split_bag_1.mcap: MCAP",
        "lens distortion: removed",
        "/odom: nav_msgs/msg/Odometry, 6 messages [camera poses]",
    ] {
        assert!(
            description.contains(needle),
            "no '{needle}' in:\n{description}"
        );
    }
    for k in 0..3 {
        let frame = seq.frame(k).unwrap();
        // Undistorted by nearest neighbour: against OpenCV's remap of the originals, pixel for pixel but
        // for rounding at the few pixels whose source lies half-way between two.
        let depth = depth_mm(&format!("undistorted_depth_mm_{k}.png"));
        let share = agreement(&frame.depth.data, &depth.data);
        eprintln!("frame {k}: depth agrees with OpenCV on {share:.4} of the pixels");
        assert!(
            share > 0.97,
            "frame {k}: depth agrees with OpenCV on {share}"
        );
        // The lens is strong enough that skipping the undistortion would fail the check above.
        let distorted = depth_mm(&format!("depth_mm_{k}.png"));
        let unchanged = agreement(&frame.depth.data, &distorted.data);
        assert!(
            unchanged < 0.8,
            "frame {k}: {unchanged} of the depth is unchanged"
        );
        let l = &frame.masks.as_ref().unwrap().labels;
        let share = agreement(
            &l.data,
            &labels(&format!("undistorted_labels_{k}.png")).data,
        );
        assert!(
            share > 0.97,
            "frame {k}: labels agree with OpenCV on {share}"
        );
        let c = frame.color.as_ref().unwrap();
        let share = agreement(&c.data, &color(&format!("undistorted_color_{k}.png")).data);
        assert!(
            share > 0.97,
            "frame {k}: color agrees with OpenCV on {share}"
        );
        // Odometry 20 ms before and 30 ms after each frame, on a constant-velocity, constant-yaw-rate
        // path: interpolation is exact.
        assert_pose(&frame, &expected_pose("mcap_split_bag", k), 1e-9);
    }
}

#[test]
fn split_mcap_bag_rvl_32fc1() {
    // The bag's 32FC1 topic is RVL-coded quantized inverse depth; undistorted, it is OpenCV's
    // undistortion of the float original within a quantization step.
    let topics = McapTopics {
        depth: "/camera/depth32/image".into(),
        ..mcap_topics()
    };
    let seq = Sequence::open(dir().join("mcap_split_bag"), &options(topics)).unwrap();
    for k in 0..3 {
        let share = quantized_agreement(&seq.frame(k).unwrap().depth, &undistorted_depth_m(k));
        eprintln!(
            "mcap frame {k}: RVL 32FC1 within a quantization step on {share:.4} of the pixels"
        );
        assert!(share > 0.97, "frame {k}: RVL 32FC1 depth agrees on {share}");
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
}

fn open_err(path: &Path, topics: McapTopics) -> SequenceError {
    Sequence::open(path, &options(topics)).unwrap_err()
}

#[test]
fn damaged_bags_name_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    // A storage file listed but missing.
    let bag = tmp.path().join("missing");
    copy_dir(&dir().join("mcap_split_bag"), &bag);
    std::fs::remove_file(bag.join("mcap_split_bag_1.mcap")).unwrap();
    let e = open_err(&bag, mcap_topics()).to_string();
    assert!(
        e.contains("metadata.yaml")
            && e.contains("mcap_split_bag_1.mcap")
            && e.contains("does not exist"),
        "{e}"
    );
    // A split file cut off: the error names that file.
    let bag = tmp.path().join("cut");
    copy_dir(&dir().join("mcap_split_bag"), &bag);
    let second = bag.join("mcap_split_bag_1.mcap");
    let bytes = std::fs::read(&second).unwrap();
    std::fs::write(&second, &bytes[..bytes.len() / 2]).unwrap();
    let e = open_err(&bag, mcap_topics()).to_string();
    assert!(
        e.contains("mcap_split_bag_1.mcap") && e.contains("truncated"),
        "{e}"
    );
    // A SQLite file cut off or overwritten: an error naming it, never a panic.
    let bag = tmp.path().join("sqlite");
    copy_dir(&dir().join("sqlite_bag"), &bag);
    let db = bag.join("sqlite_bag.db3");
    let bytes = std::fs::read(&db).unwrap();
    for cut in [16, 100, 4096, bytes.len() / 2] {
        std::fs::write(&db, &bytes[..cut]).unwrap();
        let e = open_err(&bag, McapTopics::default()).to_string();
        assert!(e.contains("sqlite_bag.db3"), "cut at {cut}: {e}");
    }
    // Any other cut either reads (SQLite ignores a partial last page) or is an error naming the file.
    for cut in (0..bytes.len()).step_by(997) {
        std::fs::write(&db, &bytes[..cut]).unwrap();
        let read = Sequence::open(&bag, &options(McapTopics::default()))
            .and_then(|seq| seq.frames().collect::<Result<Vec<_>, _>>());
        if let Err(e) = read {
            assert!(
                e.to_string().contains("sqlite_bag.db3"),
                "cut at {cut}: {e}"
            );
        }
    }
    let mut garbage = bytes.clone();
    for (i, b) in garbage.iter_mut().enumerate().skip(100) {
        *b = (i * 7919 % 251) as u8;
    }
    std::fs::write(&db, &garbage).unwrap();
    let e = open_err(&bag, McapTopics::default()).to_string();
    assert!(e.contains("sqlite_bag.db3"), "{e}");
    // A pose topic that is not in the bag.
    let topics = McapTopics {
        pose: Some("/slam/pose".into()),
        ..McapTopics::default()
    };
    let e = open_err(&dir().join("sqlite_bag"), topics).to_string();
    assert!(e.contains("/slam/pose"), "{e}");
}

#[test]
fn a_bag_with_fewer_messages_than_its_metadata_warns() {
    // The second split file dropped from metadata.yaml: the first still opens, and the counts the
    // metadata promises are reported as not found.
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("bag");
    copy_dir(&dir().join("mcap_split_bag"), &bag);
    let meta = std::fs::read_to_string(bag.join("metadata.yaml")).unwrap();
    std::fs::write(
        bag.join("metadata.yaml"),
        meta.replace("    - mcap_split_bag_1.mcap\n", ""),
    )
    .unwrap();
    let seq = Sequence::open(&bag, &options(mcap_topics())).unwrap();
    assert_eq!(seq.len(), 2);
    let warnings = seq.warnings().join("\n");
    assert!(
        warnings.contains("metadata.yaml lists 3 messages on /camera/depth/image_rect_raw/compressedDepth but the storage files hold 2"),
        "{warnings}"
    );
}

#[test]
fn the_shipped_sample_as_a_bag_maps_like_the_folder() {
    // sequences/tabletop_bag is sequences/tabletop converted by sequences/make_tabletop_bag.py (split
    // MCAP, lz4, image_transport topics, /tf + /tf_static): the same frames, so the same objects.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let folder = Sequence::open(root.join("sequences/tabletop"), &ReadOptions::default()).unwrap();
    let bag = Sequence::open(root.join("sequences/tabletop_bag"), &ReadOptions::default()).unwrap();
    assert_eq!(folder.len(), bag.len());
    for k in 0..folder.len() {
        let (a, b) = (folder.frame(k).unwrap(), bag.frame(k).unwrap());
        assert_eq!(a.depth.data, b.depth.data, "frame {k}: depth");
        assert_eq!(a.color, b.color, "frame {k}: color");
        assert_eq!(a.camera, b.camera, "frame {k}: camera");
        let (ma, mb) = (a.masks.as_ref().unwrap(), b.masks.as_ref().unwrap());
        assert_eq!(ma.labels.data, mb.labels.data, "frame {k}: labels");
        assert_pose(&b, &a.world_from_camera.unwrap(), 1e-9);
    }
    let models = ModelRegistry::new(root.join("models"));
    let settings = MapSettings::default();
    let from_folder = map_sequence(&folder, &models, &settings, &NoProgress).unwrap();
    let from_bag = map_sequence(&bag, &models, &settings, &NoProgress).unwrap();
    assert_eq!(from_folder.objects.len(), 4);
    assert_eq!(from_folder.objects.len(), from_bag.objects.len());
    for (a, b) in from_folder.objects.iter().zip(&from_bag.objects) {
        assert_eq!(a.category, b.category);
        let (pa, pb) = (
            &a.fit.state.world_from_object,
            &b.fit.state.world_from_object,
        );
        let dt = (pa.isometry.translation.vector - pb.isometry.translation.vector).norm();
        let dr = pa
            .isometry
            .rotation
            .angle_to(&pb.isometry.rotation)
            .to_degrees();
        assert!(
            dt <= 1e-3 && dr <= 0.5,
            "{}: {:.3} mm, {:.3}° apart",
            a.category,
            dt * 1e3,
            dr
        );
        assert!((pa.scale / pb.scale - 1.0).abs() < 1e-3, "{}", a.category);
    }
}

#[test]
fn depth_on_another_camera_is_registered_to_color() {
    // Depth 32x24 and color 40x30 are two cameras 2.5 cm apart looking at a plate before a wall; the
    // reader moves depth into the color camera, which becomes the frame's camera.
    let seq = Sequence::open(
        dir().join("registered_bag"),
        &options(McapTopics::default()),
    )
    .unwrap();
    let description = seq.source().describe().join("\n");
    assert!(
        description.contains("depth registered to the color camera (40x30"),
        "{description}"
    );
    let frame = seq.frame(0).unwrap();
    let e = expected();
    let k = floats(&e["registered_bag"]["color_k"]);
    assert_eq!(
        (
            frame.camera.width,
            frame.camera.height,
            frame.camera.fx,
            frame.camera.cx
        ),
        (40, 30, k[0], k[2])
    );
    assert_pose(&frame, &expected_pose("registered_bag", 0), 1e-9);
    let want = depth_mm("registered_depth_mm.png");
    let valid: Vec<(f32, f32)> = frame
        .depth
        .data
        .iter()
        .zip(&want.data)
        .filter(|(got, _)| **got > 0.0)
        .map(|(g, w)| (*g, *w))
        .collect();
    let coverage = valid.len() as f64 / want.data.len() as f64;
    // The depth camera sees less than the wider color view, and the wall beside the plate's edge is
    // hidden from it: those color pixels stay without depth.
    assert!(
        coverage > 0.6,
        "only {coverage} of the color pixels got depth"
    );
    let exact =
        valid.iter().filter(|(g, w)| (g - w).abs() < 1e-4).count() as f64 / valid.len() as f64;
    eprintln!(
        "registration: {coverage:.3} of the color pixels got depth, {exact:.4} of them exact"
    );
    assert!(
        exact > 0.97,
        "{exact} of the registered pixels match the scene"
    );
    // Masks come with color: the plate's pixels, where registered depth is the plate's.
    let labels = &frame.masks.as_ref().unwrap().labels;
    let plate: Vec<f32> = labels
        .data
        .iter()
        .zip(&frame.depth.data)
        .filter(|(l, d)| **l == 1 && **d > 0.0)
        .map(|(_, d)| *d)
        .collect();
    assert!(!plate.is_empty() && plate.iter().all(|d| (d - 0.9).abs() < 1e-4));
}

#[test]
fn a_damaged_message_is_named_by_file_topic_and_number() {
    // The second color message of the SQLite bag overwritten with a CDR header and nothing else.
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("bag");
    copy_dir(&dir().join("sqlite_bag"), &bag);
    let db = rusqlite::Connection::open(bag.join("sqlite_bag.db3")).unwrap();
    let changed = db
        .execute(
            "UPDATE messages SET data = x'00010000' WHERE id = (SELECT m.id FROM messages m JOIN topics t \
             ON m.topic_id = t.id WHERE t.name = '/camera/color/image_raw/compressed' ORDER BY m.id \
             LIMIT 1 OFFSET 1)",
            [],
        )
        .unwrap();
    assert_eq!(changed, 1);
    drop(db);
    let e = open_err(&bag, McapTopics::default());
    assert!(
        matches!(&e, SequenceError::BadMessage { index: 1, .. }),
        "{e}"
    );
    let text = e.to_string();
    assert!(
        text.contains("sqlite_bag.db3")
            && text.contains("/camera/color/image_raw/compressed")
            && text.contains("message #1"),
        "{text}"
    );
}
