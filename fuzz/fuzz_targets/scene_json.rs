//! Any bytes as a `scene.json` and as a `groundtruth.json` (what `sdfest eval` reads).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(dir) = tempfile::tempdir() else {
        return;
    };
    let path = dir.path().join("scene.json");
    if std::fs::write(&path, data).is_ok() {
        let _ = sdfest::export::SceneFile::read(&path);
        let _ = sdfest::records::GroundTruth::read(&path);
    }
});
