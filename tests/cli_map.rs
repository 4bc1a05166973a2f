//! `sdfest map` and `sdfest eval` from the command line: outputs appear only when complete, and bad input
//! is a clear message and a failing exit code.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use common::sdfest;

use std::process::Command;

#[test]
fn a_missing_input_fails_without_leaving_an_output_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let o = sdfest()
        .args(["map", "does/not/exist", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("does/not/exist"), "{err}");
    assert!(!out.exists(), "no partial output");
    // Nor a staging folder beside it.
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}

#[test]
fn an_existing_output_is_kept_unless_forced() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    std::fs::create_dir_all(&out).unwrap();
    let o = sdfest()
        .args(["map", "sequences/tabletop", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
}

#[test]
fn eval_names_a_bad_scene_file() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("scene.json");
    std::fs::write(&bad, "{\"schema\": \"something else\"}").unwrap();
    let o = sdfest()
        .arg("eval")
        .arg(&bad)
        .arg("sequences/tabletop")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("scene.json"), "{err}");
}

/// Regression (#14): `--out` equal to the input, or containing it, with `--force` deleted the recording.
#[test]
fn force_never_deletes_the_input_or_its_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = common::copy_sample(tmp.path());
    std::fs::write(tmp.path().join("notes.txt"), "keep").unwrap();
    let files = std::fs::read_dir(seq.join("depth")).unwrap().count();
    for out in [seq.clone(), tmp.path().to_path_buf(), seq.join("out")] {
        let o = sdfest()
            .arg("map")
            .arg(&seq)
            .arg("--out")
            .arg(&out)
            .arg("--force")
            .output()
            .unwrap();
        assert!(!o.status.success(), "--out {} was accepted", out.display());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("--out") && err.contains("overlap"), "{err}");
        // Refused before any work: no stage ran.
        assert!(!err.contains("mapped"), "{err}");
    }
    assert_eq!(std::fs::read_dir(seq.join("depth")).unwrap().count(), files);
    assert!(tmp.path().join("notes.txt").is_file());
    assert!(seq.join("poses.txt").is_file());
    // `--out .` from inside an unrelated folder: not a run folder, so --force refuses it.
    let other = tmp.path().join("elsewhere");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("mine.txt"), "keep").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_sdfest"))
        .current_dir(&other)
        .arg("map")
        .arg(&seq)
        .args(["--out", ".", "--force"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--force replaces only"), "{err}");
    assert!(other.join("mine.txt").is_file());
}
