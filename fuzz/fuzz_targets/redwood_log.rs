//! Any bytes as a Redwood / Open3D `.log` trajectory.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(dir) = tempfile::tempdir() else {
        return;
    };
    let path = dir.path().join("trajectory.log");
    if std::fs::write(&path, data).is_ok() {
        let _ = sdfest::io::redwood::read_log(&path);
    }
});
