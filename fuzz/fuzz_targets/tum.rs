//! Any bytes as a TUM RGB-D index (the first byte picks depth.txt, rgb.txt or groundtruth.txt).
#![no_main]

use libfuzzer_sys::fuzz_target;
use sdfest::geometry::PinholeCamera;
use sdfest::io::{DepthImage, ReadOptions, Sequence};

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else {
        return;
    };
    let Ok(dir) = tempfile::tempdir() else {
        return;
    };
    let root = dir.path();
    if std::fs::create_dir_all(root.join("depth")).is_err() {
        return;
    }
    let depth = DepthImage {
        width: 4,
        height: 3,
        data: vec![0.5; 12],
    };
    if depth
        .write_png(&root.join("depth/1.0.png"), 5000.0)
        .is_err()
    {
        return;
    }
    let files = [
        ("depth.txt", "1.0 depth/1.0.png\n"),
        ("rgb.txt", ""),
        (
            "groundtruth.txt",
            "0.99 0 0 0 0 0 0 1\n1.01 0 0 0 0 0 0 1\n",
        ),
    ];
    let target = usize::from(pick) % files.len();
    for (k, (name, valid)) in files.iter().enumerate() {
        let content = if k == target { bytes } else { valid.as_bytes() };
        if std::fs::write(root.join(name), content).is_err() {
            return;
        }
    }
    let options = ReadOptions {
        camera: Some(PinholeCamera::new(4, 3, 4.0, 4.0, 1.5, 1.0)),
        ..Default::default()
    };
    if let Ok(seq) = Sequence::open(root, &options) {
        for frame in seq.frames() {
            let _ = frame;
        }
    }
});
