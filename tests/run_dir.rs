//! The run folder: outputs never overlap inputs, `--force` replaces only earlier run folders, and folders left
//! by interrupted runs are recovered or reported instead of blocking later runs.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use sdfest::export::{RUN_MARKER, RunDir, RunDirError};
use std::path::Path;

fn recording(dir: &Path) {
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    std::fs::write(dir.join("poses.txt"), "0 0 0 0 0 0 0 1\n").unwrap();
}

#[test]
fn out_equal_to_inside_or_containing_the_input_is_refused_and_the_input_kept() {
    let tmp = tempfile::tempdir().unwrap();
    let parent = tmp.path().join("p");
    let input = parent.join("seq");
    recording(&input);
    std::fs::write(parent.join("other.txt"), "keep me").unwrap();
    for (out, relation) in [
        (input.clone(), "is"),
        (input.join("run"), "lies inside"),
        (parent.clone(), "contains"),
        (input.join("depth/../.."), "contains"),
    ] {
        let e = RunDir::create(&out, true, &[&input]).unwrap_err();
        match &e {
            RunDirError::OverlapsInput { relation: r, .. } => assert_eq!(*r, relation, "{e}"),
            other => panic!("{} gave {other}", out.display()),
        }
        assert!(e.to_string().contains("--out"), "{e}");
    }
    // Through a symbolic link too.
    let link = tmp.path().join("link");
    std::os::unix::fs::symlink(&input, &link).unwrap();
    assert!(matches!(
        RunDir::create(&link, true, &[&input]),
        Err(RunDirError::OverlapsInput { .. })
    ));
    assert!(input.join("poses.txt").is_file());
    assert!(parent.join("other.txt").is_file());
    // Nothing was staged beside them.
    assert_eq!(std::fs::read_dir(&parent).unwrap().count(), 2);
}

#[test]
fn force_replaces_only_a_folder_with_the_run_marker() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("precious.txt"), "x").unwrap();
    let e = RunDir::create(&out, true, &[]).unwrap_err();
    assert!(matches!(e, RunDirError::NotARunFolder { .. }), "{e}");
    assert!(e.to_string().contains("--force"), "{e}");
    assert!(out.join("precious.txt").is_file());
    // A file is not a run folder either.
    let file = tmp.path().join("file");
    std::fs::write(&file, "x").unwrap();
    assert!(matches!(
        RunDir::create(&file, true, &[]),
        Err(RunDirError::NotARunFolder { .. })
    ));

    // A run folder is replaced, and the new one carries the marker again.
    let run = tmp.path().join("run2");
    let first = RunDir::create(&run, false, &[]).unwrap();
    std::fs::write(first.path().join("a.txt"), "1").unwrap();
    first.commit().unwrap();
    assert!(run.join(RUN_MARKER).is_file());
    assert!(matches!(
        RunDir::create(&run, false, &[]),
        Err(RunDirError::Exists { .. })
    ));
    let second = RunDir::create(&run, true, &[]).unwrap();
    std::fs::write(second.path().join("b.txt"), "2").unwrap();
    second.commit().unwrap();
    assert!(run.join("b.txt").is_file() && !run.join("a.txt").exists());
    assert!(run.join(RUN_MARKER).is_file());
    // No staging or aside folders remain.
    let names: Vec<String> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
}

#[test]
fn the_current_folder_and_a_dangling_link_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let cwd = std::env::current_dir().unwrap();
    // `--out .` resolves to the current folder, which is no run folder.
    assert!(matches!(
        RunDir::create(&cwd.join("."), true, &[]),
        Err(RunDirError::NotARunFolder { .. })
    ));
    let link = tmp.path().join("dangling");
    std::os::unix::fs::symlink(tmp.path().join("nowhere"), &link).unwrap();
    let e = RunDir::create(&link, true, &[]).unwrap_err();
    assert!(matches!(e, RunDirError::DanglingLink { .. }), "{e}");
}

#[test]
fn an_interrupted_commit_is_recovered_not_blocking() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    // Interrupted between "move the old run aside" and "rename the new one in": the old one is restored.
    let aside = tmp.path().join(".run.old-4242");
    std::fs::create_dir(&aside).unwrap();
    std::fs::write(aside.join(RUN_MARKER), "{}").unwrap();
    std::fs::write(aside.join("scene.json"), "{}").unwrap();
    let dir = RunDir::create(&run, false, &[]).err();
    // The destination exists again (restored), so without --force it is an error naming --force.
    assert!(matches!(dir, Some(RunDirError::Exists { .. })), "{dir:?}");
    assert!(run.join("scene.json").is_file() && !aside.exists());

    // Interrupted after the rename, before the clean-up: the leftover is removed and --force works.
    std::fs::create_dir(&aside).unwrap();
    std::fs::write(aside.join(RUN_MARKER), "{}").unwrap();
    let dir = RunDir::create(&run, true, &[]).unwrap();
    assert!(!aside.exists());
    assert_eq!(dir.notes().len(), 1, "{:?}", dir.notes());
    dir.commit().unwrap();

    // An earlier version's `.run.old` is left alone and reported, and no longer blocks --force.
    let legacy = tmp.path().join(".run.old");
    std::fs::create_dir(&legacy).unwrap();
    std::fs::write(legacy.join("x"), "x").unwrap();
    let dir = RunDir::create(&run, true, &[]).unwrap();
    assert!(dir.notes().iter().any(|n| n.contains(".run.old")));
    dir.commit().unwrap();
    assert!(legacy.join("x").is_file());

    // An unmarked folder under the new aside name is reported, not deleted.
    let odd = tmp.path().join(".run.old-7");
    std::fs::create_dir(&odd).unwrap();
    let e = RunDir::create(&run, true, &[]).unwrap_err();
    assert!(matches!(e, RunDirError::StaleAside { .. }), "{e}");
    assert!(odd.is_dir());
}

#[test]
fn an_uncommitted_run_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    {
        let dir = RunDir::create(&run, false, &[]).unwrap();
        std::fs::write(dir.path().join("half.txt"), "x").unwrap();
    }
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}
