//! Any bytes as an MCAP recording: opened and every frame decoded, as `sdfest inspect` does.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sdfest::io::{ReadOptions, Sequence};

fuzz_target!(|data: &[u8]| {
    let Ok(dir) = tempfile::tempdir() else {
        return;
    };
    let path = dir.path().join("rec.mcap");
    if std::fs::write(&path, data).is_err() {
        return;
    }
    if let Ok(seq) = Sequence::open(&path, &ReadOptions::default()) {
        for frame in seq.frames() {
            let _ = frame;
        }
    }
});
