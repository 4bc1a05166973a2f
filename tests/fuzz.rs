//! Seeded mutation fuzzing of every input parser (#14, #18): MCAP, rosbag2 bags (SQLite and split MCAP), the
//! sdfest folder, TUM RGB-D, Redwood, the
//! mesh formats (OBJ, STL, PLY, glTF, GLB), `scene.json` and `groundtruth.json`.
//!
//! Each parser gets [`INPUTS`] damaged inputs per run (byte flips, truncations, deleted, repeated and
//! inserted ranges; for text files also numbers replaced by extremes and lines dropped, repeated or swapped),
//! derived from a valid seed file with a fixed seed, so a failure reproduces. Every input is read completely
//! (all frames decoded) on a worker thread: a panic, or a read that takes longer than [`TIME_PER_INPUT`],
//! fails the test with the mutation that caused it. An abort (e.g. an allocation failure) fails the test
//! binary. `SDFEST_FUZZ_INPUTS=N` runs more inputs per parser; deeper, coverage-guided runs are the
//! `cargo fuzz` targets under `fuzz/` (see `fuzz/README.md`).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sdfest::io::{ColorImage, DepthImage, LabelImage, ReadOptions, Sequence};

/// Damaged inputs per parser and run (the issue's floor: 500).
const INPUTS: usize = 500;
/// Longest time one input may take to be read completely; far above the milliseconds a small input takes
/// on 2 cores, so only a hang (or a runaway allocation loop) reaches it.
const TIME_PER_INPUT: Duration = Duration::from_secs(20);
/// Replacements for a number in a text file: zero, negatives, extremes, overflow, non-numbers.
const EXTREMES: [&str; 12] = [
    "0",
    "-1",
    "1e308",
    "-1e308",
    "1e-320",
    "NaN",
    "inf",
    "4294967296",
    "18446744073709551616",
    "-0",
    "",
    "x",
];

fn inputs() -> usize {
    std::env::var("SDFEST_FUZZ_INPUTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(INPUTS)
}

/// One damaging edit; `text` also allows the token- and line-level edits.
fn mutate(bytes: &[u8], text: bool, rng: &mut ChaCha8Rng) -> (Vec<u8>, String) {
    let mut b = bytes.to_vec();
    let n = b.len().max(1);
    let kinds = if text { 8 } else { 5 };
    match rng.random_range(0..kinds) {
        0 => {
            let flips = rng.random_range(1..=4);
            for _ in 0..flips {
                if !b.is_empty() {
                    let i = rng.random_range(0..b.len());
                    b[i] ^= rng.random_range(1..=255u8);
                }
            }
            (b, format!("{flips} byte flips"))
        }
        1 => {
            let cut = rng.random_range(0..n);
            b.truncate(cut);
            (b, format!("truncated at {cut}"))
        }
        2 => {
            let a = rng.random_range(0..n);
            let e = (a + rng.random_range(1..64)).min(b.len());
            b.drain(a.min(b.len())..e);
            (b, format!("bytes {a}..{e} deleted"))
        }
        3 => {
            let a = rng.random_range(0..n);
            let e = (a + rng.random_range(1..256)).min(b.len());
            let copy = b[a.min(b.len())..e].to_vec();
            let at = rng.random_range(0..=b.len());
            b.splice(at..at, copy);
            (b, format!("bytes {a}..{e} repeated at {at}"))
        }
        4 => {
            let at = rng.random_range(0..=b.len());
            let k = rng.random_range(1..32);
            let junk: Vec<u8> = (0..k).map(|_| rng.random()).collect();
            b.splice(at..at, junk);
            (b, format!("{k} random bytes inserted at {at}"))
        }
        5 => {
            let s = String::from_utf8_lossy(bytes).into_owned();
            let numbers: Vec<(usize, usize)> = number_spans(&s);
            if numbers.is_empty() {
                return (b, "unchanged (no number)".into());
            }
            let (a, e) = numbers[rng.random_range(0..numbers.len())];
            let with = EXTREMES[rng.random_range(0..EXTREMES.len())];
            let out = format!("{}{with}{}", &s[..a], &s[e..]);
            (
                out.into_bytes(),
                format!("number '{}' -> '{with}'", &s[a..e]),
            )
        }
        kind => {
            let s = String::from_utf8_lossy(bytes).into_owned();
            let mut lines: Vec<&str> = s.lines().collect();
            if lines.is_empty() {
                return (b, "unchanged (no line)".into());
            }
            let i = rng.random_range(0..lines.len());
            let what = match kind {
                6 => {
                    lines.remove(i);
                    format!("line {} removed", i + 1)
                }
                _ => {
                    let j = rng.random_range(0..lines.len());
                    if rng.random_bool(0.5) {
                        lines.insert(j, lines[i]);
                        format!("line {} repeated at {}", i + 1, j + 1)
                    } else {
                        lines.swap(i, j);
                        format!("lines {} and {} swapped", i + 1, j + 1)
                    }
                }
            };
            ((lines.join("\n") + "\n").into_bytes(), what)
        }
    }
}

/// Byte ranges of the numbers in `s`.
fn number_spans(s: &str) -> Vec<(usize, usize)> {
    let bytes = s.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i].is_ascii_digit()
            || (bytes[i] == b'-' && bytes.get(i + 1).is_some_and(u8::is_ascii_digit))
        {
            let start = i;
            i += 1;
            while i < bytes.len() && (bytes[i].is_ascii_digit() || b".eE+-".contains(&bytes[i])) {
                i += 1;
            }
            out.push((start, i));
        } else {
            i += 1;
        }
    }
    out
}

/// Reads `path` as a recording: opens it and decodes every frame, as `inspect` does.
fn read_recording(path: &Path) -> Result<usize, String> {
    let seq = Sequence::open(path, &ReadOptions::default()).map_err(|e| e.to_string())?;
    let _ = seq.source().describe();
    let _ = seq.warnings();
    let mut ok = 0;
    for f in seq.frames() {
        if f.is_ok() {
            ok += 1;
        }
    }
    Ok(ok)
}

/// Tally of one parser's run.
#[derive(Default, Debug)]
struct Tally {
    inputs: usize,
    accepted: usize,
    rejected: usize,
}

/// Runs `read` on a worker thread with the [`TIME_PER_INPUT`] limit; a panic or a time-out fails the test
/// naming `what`.
fn guarded<T: Send + 'static>(what: &str, read: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    let worker = std::thread::spawn(move || {
        let _ = tx.send(read());
    });
    match rx.recv_timeout(TIME_PER_INPUT) {
        Ok(v) => {
            let _ = worker.join();
            v
        }
        Err(mpsc::RecvTimeoutError::Timeout) => {
            panic!("hang: {what} took longer than {TIME_PER_INPUT:?}")
        }
        Err(mpsc::RecvTimeoutError::Disconnected) => panic!("panic while reading {what}"),
    }
}

/// Fuzzes the file `target` inside the folder `seed_dir` (copied per input); `read` reads the copy.
fn fuzz_file_in(
    name: &str,
    seed_dir: &Path,
    targets: &[&str],
    seed: u64,
    read: fn(&Path) -> Result<usize, String>,
) -> Tally {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let originals: Vec<(String, Vec<u8>)> = targets
        .iter()
        .map(|t| (t.to_string(), std::fs::read(seed_dir.join(t)).unwrap()))
        .collect();
    let work = tempfile::tempdir().unwrap();
    let copy = work.path().join(seed_dir.file_name().unwrap());
    common::copy_tree(seed_dir, &copy);
    assert!(read(&copy).is_ok(), "{name}: the undamaged seed must read");
    let mut tally = Tally::default();
    for k in 0..inputs() {
        let (target, original) = &originals[rng.random_range(0..originals.len())];
        let text = ![".png", ".mcap", ".db3"]
            .iter()
            .any(|e| target.ends_with(e));
        let (damaged, how) = mutate(original, text, &mut rng);
        std::fs::write(copy.join(target), &damaged).unwrap();
        let path = copy.clone();
        let what = format!("{name} input {k} (seed {seed}): {target}: {how}");
        match guarded(&what, move || read(&path)) {
            Ok(_) => tally.accepted += 1,
            Err(e) => {
                tally.rejected += 1;
                assert!(!e.is_empty(), "{what}: empty error message");
            }
        }
        tally.inputs += 1;
        std::fs::write(copy.join(target), original).unwrap();
    }
    eprintln!("{name}: {tally:?}");
    assert!(tally.inputs >= inputs());
    tally
}

/// Tiny 16×12 images of a frame: depth with a hole, color, and a mask with labels 1 and 2.
fn tiny_images(k: u32) -> (DepthImage, ColorImage, LabelImage) {
    let (w, h) = (16u32, 12u32);
    let depth = DepthImage {
        width: w,
        height: h,
        data: (0..w * h)
            .map(|p| {
                if p % 13 == 0 {
                    0.0
                } else {
                    0.6 + 0.001 * (p + k) as f32
                }
            })
            .collect(),
    };
    let color = ColorImage {
        width: w,
        height: h,
        data: (0..w * h * 3).map(|p| (p * 7 + k) as u8).collect(),
    };
    let labels = LabelImage {
        width: w,
        height: h,
        data: (0..w * h)
            .map(|p| match (p % w, p / w) {
                (u, _) if u < 5 => 1,
                (u, v) if u > 9 && v > 5 => 2,
                _ => 0,
            })
            .collect(),
    };
    (depth, color, labels)
}

const CAMERA_JSON: &str = r#"{"width": 16, "height": 12, "fx": 14.0, "fy": 14.5, "cx": 7.5, "cy": 5.5, "depth_scale": 1000.0}"#;

fn folder_seed(root: &Path) {
    for sub in ["depth", "rgb", "masks"] {
        std::fs::create_dir_all(root.join(sub)).unwrap();
    }
    std::fs::write(root.join("camera.json"), CAMERA_JSON).unwrap();
    let mut poses = String::from("# frame tx ty tz qx qy qz qw\n");
    let mut detections = String::new();
    for k in 0..3u32 {
        let (d, c, l) = tiny_images(k);
        let name = format!("{k:06}.png");
        d.write_png(&root.join("depth").join(&name), 1000.0)
            .unwrap();
        c.write_png(&root.join("rgb").join(&name)).unwrap();
        l.write_png(&root.join("masks").join(&name)).unwrap();
        poses += &format!("{k} {:.3} 0.1 -0.2 0 0 0.0998 0.995\n", 0.05 * k as f64);
        detections += &format!(
            "{{\"frame\": {k}, \"instances\": [{{\"label\": 1, \"category\": \"mug\", \"score\": 0.9}}, {{\"label\": 2, \"category\": \"bowl\", \"score\": 0.8}}]}}\n"
        );
    }
    std::fs::write(root.join("poses.txt"), poses).unwrap();
    std::fs::write(root.join("detections.jsonl"), detections).unwrap();
}

#[test]
fn mcap_recordings() {
    // With CRCs nearly every flip is caught by a checksum; without them the damage reaches the record,
    // CDR and image decoders.
    let original = common::fixture_bytes();
    for (name, bytes, seed) in [
        ("mcap (CRCs)", original.clone(), 1),
        (
            "mcap (chunked, no CRCs)",
            common::rewrite(&original, true),
            11,
        ),
        (
            "mcap (no chunks, no summary)",
            common::rewrite(&original, false),
            12,
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("mcap");
        std::fs::create_dir_all(&root).unwrap();
        std::fs::write(root.join("rec.mcap"), bytes).unwrap();
        fuzz_file_in(name, &root, &["rec.mcap"], seed, |p| {
            read_recording(&p.join("rec.mcap"))
        });
    }
}

/// Reads a rosbag2 bag folder with its Odometry topic as the pose source, decoding every frame.
fn read_bag_with_odometry(path: &Path) -> Result<usize, String> {
    let options = ReadOptions {
        topics: sdfest::io::McapTopics {
            pose: Some("/odom".into()),
            ..Default::default()
        },
        ..ReadOptions::default()
    };
    let seq = Sequence::open(path, &options).map_err(|e| e.to_string())?;
    let _ = seq.source().describe();
    Ok(seq.frames().filter(Result::is_ok).count())
}

#[test]
fn rosbag_folders() {
    // SQLite storage has no checksums: damage reaches the CDR, JPEG, PNG and compressedDepth decoders.
    // The MCAP bag is read with CRCs (as written), so most of its damage stops at a checksum; its
    // metadata.yaml and split layout are what that run exercises.
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbag");
    fuzz_file_in(
        "rosbag2 SQLite",
        &fixtures.join("sqlite_bag"),
        &["metadata.yaml", "sqlite_bag.db3"],
        21,
        read_recording,
    );
    fuzz_file_in(
        "rosbag2 split MCAP",
        &fixtures.join("mcap_split_bag"),
        &[
            "metadata.yaml",
            "mcap_split_bag_0.mcap",
            "mcap_split_bag_1.mcap",
        ],
        22,
        read_bag_with_odometry,
    );
}

#[test]
fn sdfest_folders() {
    let dir = tempfile::tempdir().unwrap();
    let seed = dir.path().join("folder");
    folder_seed(&seed);
    fuzz_file_in(
        "folder",
        &seed,
        &[
            "camera.json",
            "poses.txt",
            "detections.jsonl",
            "depth/000001.png",
            "rgb/000001.png",
            "masks/000001.png",
        ],
        2,
        read_recording,
    );
}

#[test]
fn tum_folders() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("tum");
    std::fs::create_dir_all(root.join("depth")).unwrap();
    std::fs::create_dir_all(root.join("rgb")).unwrap();
    let (mut depth_txt, mut rgb_txt, mut gt) = (
        String::from("# depth maps\n"),
        String::from("# color images\n"),
        String::from("# timestamp tx ty tz qx qy qz qw\n"),
    );
    for k in 0..3u32 {
        let (d, c, _) = tiny_images(k);
        let t = 1305031102.0 + 0.033 * k as f64;
        d.write_png(&root.join(format!("depth/{t:.6}.png")), 5000.0)
            .unwrap();
        c.write_png(&root.join(format!("rgb/{t:.6}.png"))).unwrap();
        depth_txt += &format!("{t:.6} depth/{t:.6}.png\n");
        rgb_txt += &format!("{:.6} rgb/{t:.6}.png\n", t + 0.004);
        gt += &format!("{:.4} 1.3 0.6 1.6 0.65 0.61 -0.29 -0.33\n", t - 0.01);
        gt += &format!("{:.4} 1.3 0.6 1.6 0.65 0.61 -0.29 -0.33\n", t + 0.01);
    }
    std::fs::write(root.join("depth.txt"), depth_txt).unwrap();
    std::fs::write(root.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(root.join("groundtruth.txt"), gt).unwrap();
    std::fs::write(root.join("camera.json"), CAMERA_JSON).unwrap();
    fuzz_file_in(
        "tum",
        &root,
        &["depth.txt", "rgb.txt", "groundtruth.txt", "camera.json"],
        3,
        read_recording,
    );
}

#[test]
fn redwood_folders() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("redwood");
    std::fs::create_dir_all(root.join("depth")).unwrap();
    std::fs::create_dir_all(root.join("color")).unwrap();
    let (mut matches, mut log) = (String::new(), String::new());
    for k in 0..3u32 {
        let (d, c, _) = tiny_images(k);
        d.write_png(&root.join(format!("depth/{k:06}.png")), 1000.0)
            .unwrap();
        c.write_png(&root.join(format!("color/{k:06}.png")))
            .unwrap();
        matches += &format!("depth/{k:06}.png color/{k:06}.png\n");
        log += &format!(
            "{k} {k} 3\n1 0 0 {:.2}\n0 1 0 0.5\n0 0 1 -0.25\n0 0 0 1\n",
            0.1 * k as f64
        );
    }
    std::fs::write(root.join("rgbd.match"), matches).unwrap();
    std::fs::write(root.join("trajectory.log"), log).unwrap();
    std::fs::write(
        root.join("camera_intrinsic.json"),
        r#"{"width": 16, "height": 12, "intrinsic_matrix": [14.0, 0, 0, 0, 14.5, 0, 7.5, 5.5, 1]}"#,
    )
    .unwrap();
    fuzz_file_in(
        "redwood",
        &root,
        &["rgbd.match", "trajectory.log", "camera_intrinsic.json"],
        4,
        read_recording,
    );
}

#[test]
fn mesh_files() {
    use sdfest::mesh::io::{MeshFormat, parse_mesh};
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/meshes");
    // Self-contained files only: an external glTF buffer would be read from the fixture folder.
    let seeds: Vec<PathBuf> = [
        "cube.obj",
        "cube_ascii.stl",
        "cube_binary.stl",
        "cube_ascii.ply",
        "cube_binary_le.ply",
        "cube_binary_be.ply",
        "cube_embedded.gltf",
        "cube.glb",
    ]
    .iter()
    .map(|n| fixtures.join(n))
    .collect();
    let empty = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for seed in &seeds {
        let bytes = std::fs::read(seed).unwrap();
        let format = MeshFormat::from_path(seed).unwrap();
        let text = !matches!(format, MeshFormat::Glb) && !seed.to_string_lossy().contains("binary");
        let mut tally = Tally::default();
        for k in 0..inputs() {
            let (damaged, how) = mutate(&bytes, text, &mut rng);
            // Parsed as if it lay in an empty folder: relative buffer URIs find nothing.
            let path = empty.path().join(seed.file_name().unwrap());
            let what = format!("{} input {k}: {how}", seed.display());
            match guarded(&what, move || {
                parse_mesh(&damaged, format, &path).map(|_| ())
            }) {
                Ok(()) => tally.accepted += 1,
                Err(_) => tally.rejected += 1,
            }
            tally.inputs += 1;
        }
        eprintln!("{}: {tally:?}", seed.display());
    }
}

#[test]
fn scene_and_groundtruth_files() {
    let dir = tempfile::tempdir().unwrap();
    let seed = dir.path().join("files");
    std::fs::create_dir_all(&seed).unwrap();
    let gt = Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop/groundtruth.json");
    std::fs::copy(&gt, seed.join("groundtruth.json")).unwrap();
    let truth = sdfest::records::groundtruth::GroundTruth::read(&gt).unwrap();
    // A scene file with the ground truth's objects, as a map run would write it.
    let scene = sdfest::export::SceneFile {
        schema: sdfest::export::SCENE_SCHEMA.into(),
        version: sdfest::export::SCENE_VERSION,
        source: "sequences/tabletop".into(),
        frames: 20,
        up: Some([0.0, 0.0, 1.0]),
        support_plane: None,
        objects: truth
            .objects
            .iter()
            .map(|o| sdfest::export::SceneObject {
                track_id: o.id as usize,
                category: o.category.clone(),
                world_from_object: o.world_from_object,
                scale_m: o.scale,
                latent: vec![0.1; 8],
                log_aspect: 0.0,
                extents_m: o.extents,
                mesh: None,
                score: 0.9,
                normalized_residual: 0.1,
                category_residuals: vec![(o.category.clone(), 0.1)],
                class_probabilities: None,
                views_used: vec![0, 5, 10],
                residuals: Vec::new(),
                final_loss: 0.01,
                support_gap_m: None,
                init: sdfest::records::scene::InitRecord {
                    method: "grid".into(),
                    seed_frame: 0,
                    peak_probability: 0.2,
                    hypotheses: 4,
                    start_prototype: None,
                },
                timings: Default::default(),
            })
            .collect(),
        skipped: Vec::new(),
        warnings: vec!["1 of 20 frames have no camera pose".into()],
        timings: Default::default(),
    };
    std::fs::write(seed.join("scene.json"), scene.to_json()).unwrap();
    fuzz_file_in("scene.json", &seed, &["scene.json"], 6, |p| {
        sdfest::export::SceneFile::read(&p.join("scene.json"))
            .map(|s| s.objects.len())
            .map_err(|e| e.to_string())
    });
    fuzz_file_in("groundtruth.json", &seed, &["groundtruth.json"], 7, |p| {
        sdfest::records::groundtruth::GroundTruth::read(&p.join("groundtruth.json"))
            .map(|g| g.objects.len())
            .map_err(|e| e.to_string())
    });
}

/// A map run over a damaged recording either succeeds or leaves nothing: no output folder and no staging
/// or aside folder beside it.
#[test]
fn failed_map_runs_leave_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let seed = dir.path().join("folder");
    folder_seed(&seed);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let outputs = tempfile::tempdir().unwrap();
    let mut failed = 0;
    for k in 0..12 {
        let target = [
            "camera.json",
            "poses.txt",
            "detections.jsonl",
            "depth/000000.png",
        ][k % 4];
        let original = std::fs::read(seed.join(target)).unwrap();
        let (damaged, how) = mutate(&original, !target.ends_with(".png"), &mut rng);
        std::fs::write(seed.join(target), &damaged).unwrap();
        let out = outputs.path().join(format!("run{k}"));
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_sdfest"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .arg("map")
            .arg(&seed)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        std::fs::write(seed.join(target), &original).unwrap();
        let code = o.status.code();
        assert!(code.is_some(), "{target}: {how}: killed by a signal");
        if !o.status.success() {
            failed += 1;
            assert!(
                !out.exists(),
                "{target}: {how}: a failed run left {}",
                out.display()
            );
        }
        let hidden: Vec<_> = std::fs::read_dir(outputs.path())
            .unwrap()
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .collect();
        assert!(hidden.is_empty(), "{target}: {how}: left {hidden:?}");
    }
    // The seed itself has no object big enough to fit, so every run fails, and each cleanly.
    assert!(failed > 0);
}
