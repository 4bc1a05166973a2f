//! `sdfest map` and `sdfest eval` from the command line: outputs appear only when complete, and bad input
//! is a clear message and a failing exit code.

use std::process::Command;

fn sdfest() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_sdfest"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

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
