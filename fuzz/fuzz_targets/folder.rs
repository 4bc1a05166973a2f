//! Any bytes as one of the text files of an sdfest folder (the first byte picks camera.json, poses.txt or
//! detections.jsonl; the others stay valid), with one 4×3 frame and its mask.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sdfest::io::{DepthImage, LabelImage, ReadOptions, Sequence};

const CAMERA: &str = r#"{"width": 4, "height": 3, "fx": 4.0, "fy": 4.0, "cx": 1.5, "cy": 1.0, "depth_scale": 1000.0}"#;
const POSES: &str = "0 0 0 0 0 0 0 1\n";
const DETECTIONS: &str =
    r#"{"frame": 0, "instances": [{"label": 1, "category": "mug", "score": 1.0}]}"#;

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else {
        return;
    };
    let Ok(dir) = tempfile::tempdir() else {
        return;
    };
    let root = dir.path();
    for sub in ["depth", "masks"] {
        if std::fs::create_dir_all(root.join(sub)).is_err() {
            return;
        }
    }
    let depth = DepthImage {
        width: 4,
        height: 3,
        data: vec![0.5; 12],
    };
    let mask = LabelImage {
        width: 4,
        height: 3,
        data: vec![1; 12],
    };
    if depth
        .write_png(&root.join("depth/000000.png"), 1000.0)
        .is_err()
        || mask.write_png(&root.join("masks/000000.png")).is_err()
    {
        return;
    }
    let files = [
        ("camera.json", CAMERA.as_bytes()),
        ("poses.txt", POSES.as_bytes()),
        ("detections.jsonl", DETECTIONS.as_bytes()),
    ];
    let target = usize::from(pick) % files.len();
    for (k, (name, valid)) in files.iter().enumerate() {
        let content = if k == target { bytes } else { valid };
        if std::fs::write(root.join(name), content).is_err() {
            return;
        }
    }
    if let Ok(seq) = Sequence::open(root, &ReadOptions::default()) {
        for frame in seq.frames() {
            let _ = frame;
        }
    }
});
