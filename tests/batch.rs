//! `sdfest map --manifest` as a job array runs it: two shards together map every recording once, a failing
//! recording does not stop the others and fails its shard's exit status, and a rerun skips what is done.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests stop at the line that failed

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::sdfest;
use sdfest::batch::{BatchReport, RunOutcome, Status};

/// Every 6th frame of the sample: five frames keep each run short.
const STRIDE: &str = "6";

fn run_shard(manifest: &Path, out: &Path, shard: Option<&str>) -> (bool, String) {
    let mut cmd = sdfest();
    cmd.args(["map", "--manifest"])
        .arg(manifest)
        .arg("--out")
        .arg(out)
        .args(["--stride", STRIDE]);
    if let Some(s) = shard {
        cmd.args(["--shard", s]);
    }
    let o = cmd.output().unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn report(path: &Path) -> BatchReport {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn two_shards_cover_each_recording_once_and_a_rerun_skips_them() {
    let tmp = tempfile::tempdir().unwrap();
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop");
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop_bag");
    // Four recordings (the sample as a folder and as a bag, each under two names) and one that does
    // not exist, relative to the manifest's folder.
    std::fs::create_dir_all(tmp.path().join("scans")).unwrap();
    let manifest = tmp.path().join("scans/list.txt");
    std::fs::write(
        &manifest,
        format!(
            "# four scans and a broken line\n{s}\tr0\n{b}\tr1\n{s}\tr2\nmissing_scan\tbroken\n{b}\tr3\n",
            s = sample.display(),
            b = bag.display()
        ),
    )
    .unwrap();
    let out = tmp.path().join("out");
    let (ok0, err0) = run_shard(&manifest, &out, Some("0/2"));
    let (ok1, err1) = run_shard(&manifest, &out, Some("1/2"));
    // Positions 0, 2, 4 (r0, r2, r3) are shard 0; 1, 3 (r1, broken) are shard 1, which fails.
    assert!(ok0, "{err0}");
    assert!(!ok1, "the shard with the broken recording must fail");
    assert!(err1.contains("missing_scan"), "{err1}");
    let shards = [
        report(&out.join("batch_shard_0_of_2.json")),
        report(&out.join("batch_shard_1_of_2.json")),
    ];
    let mut seen: BTreeMap<String, Status> = BTreeMap::new();
    for r in shards.iter().flat_map(|s| &s.runs) {
        let name = r.out.file_name().unwrap().to_string_lossy().into_owned();
        assert!(seen.insert(name, r.status).is_none(), "mapped twice: {r:?}");
    }
    let expected: BTreeMap<String, Status> = [
        ("r0", Status::Mapped),
        ("r1", Status::Mapped),
        ("r2", Status::Mapped),
        ("r3", Status::Mapped),
        ("broken", Status::Failed),
    ]
    .into_iter()
    .map(|(n, s)| (n.to_owned(), s))
    .collect();
    assert_eq!(seen, expected);
    for name in ["r0", "r1", "r2", "r3"] {
        let record = RunOutcome::recorded(&out.join(name)).unwrap();
        assert_eq!(record.objects, 4, "{name}");
        assert!(out.join(name).join("scene.json").is_file());
    }
    assert!(
        !out.join("broken").exists(),
        "a failed run leaves no folder"
    );
    let md = std::fs::read_to_string(out.join("batch_shard_1_of_2.md")).unwrap();
    assert!(
        md.contains("**failed**") && md.contains("missing_scan"),
        "{md}"
    );

    // A rerun of everything skips the four complete run folders without touching them.
    let scene = out.join("r2/scene.json");
    let before = std::fs::metadata(&scene).unwrap().modified().unwrap();
    let (ok, _) = run_shard(&manifest, &out, None);
    assert!(!ok, "the broken recording still fails");
    let all = report(&out.join("batch.json"));
    let statuses: Vec<Status> = all.runs.iter().map(|r| r.status).collect();
    assert_eq!(
        statuses,
        [
            Status::Skipped,
            Status::Skipped,
            Status::Skipped,
            Status::Failed,
            Status::Skipped
        ]
    );
    assert_eq!(
        std::fs::metadata(&scene).unwrap().modified().unwrap(),
        before
    );
    // The summary of skipped runs still says what they found.
    assert!(
        all.runs
            .iter()
            .filter(|r| r.status == Status::Skipped)
            .all(|r| r.objects == 4)
    );

    // Other settings are other runs: a rerun with another stride maps again.
    let mut cmd = sdfest();
    let o = cmd
        .args(["map", "--manifest"])
        .arg(&manifest)
        .arg("--out")
        .arg(&out)
        .args(["--stride", "10", "--shard", "0/2"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let again = report(&out.join("batch_shard_0_of_2.json"));
    assert!(again.runs.iter().all(|r| r.status == Status::Mapped));
}

#[test]
fn bad_manifests_and_shards_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = tmp.path().join("list.txt");
    std::fs::write(&manifest, "a/scan\nb/scan\n").unwrap();
    let (ok, err) = run_shard(&manifest, &tmp.path().join("out"), None);
    assert!(!ok);
    assert!(err.contains("list.txt") && err.contains("line 2"), "{err}");
    std::fs::write(&manifest, "a/scan\n").unwrap();
    let (ok, err) = run_shard(&manifest, &tmp.path().join("out"), Some("2/2"));
    assert!(!ok);
    assert!(err.contains("--shard '2/2'"), "{err}");
    assert!(
        !tmp.path().join("out").exists(),
        "nothing is written before the checks"
    );
}

/// A manifest of the sample twice (names s0 and s1) in `dir`.
fn two_scan_manifest(dir: &Path) -> std::path::PathBuf {
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop");
    let manifest = dir.join("scans.txt");
    std::fs::write(
        &manifest,
        format!("{s}\ts0\n{s}\ts1\n", s = sample.display()),
    )
    .unwrap();
    manifest
}

#[test]
fn the_slurm_array_script_runs_one_shard_per_task() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = two_scan_manifest(tmp.path());
    let out = tmp.path().join("maps");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/batch/slurm_map_array.sh");
    // The second task of a stepped array (`--array=0-2:2`: task IDs 0 and 2) is shard 1 of 2.
    let o = std::process::Command::new("bash")
        .arg(&script)
        .arg(&manifest)
        .arg(&out)
        .args(["--stride", "10"])
        .env("SDFEST", env!("CARGO_BIN_EXE_sdfest"))
        .env("SLURM_ARRAY_TASK_ID", "2")
        .env("SLURM_ARRAY_TASK_MIN", "0")
        .env("SLURM_ARRAY_TASK_MAX", "2")
        .env("SLURM_ARRAY_TASK_STEP", "2")
        .env("SLURM_ARRAY_TASK_COUNT", "2")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = report(&out.join("batch_shard_1_of_2.json"));
    assert_eq!(r.runs.len(), 1);
    assert!(r.runs[0].out.ends_with("s1") && r.runs[0].status == Status::Mapped);
}

#[test]
fn the_kubernetes_indexed_job_maps_its_index() {
    // The Job's shard count must be its `completions`, and its command must run as written (paths moved
    // from the volume to a temporary folder).
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/batch/k8s_indexed_job.yaml");
    let text = std::fs::read_to_string(&path).unwrap();
    let job: serde_yaml_ng::Value = serde_yaml_ng::from_str(&text).unwrap();
    let spec = &job["spec"];
    assert_eq!(spec["completionMode"].as_str(), Some("Indexed"));
    let completions = spec["completions"].as_u64().unwrap();
    let container = &spec["template"]["spec"]["containers"][0];
    let command = container["args"][0].as_str().unwrap();
    assert!(
        command.contains(&format!("--shard \"$JOB_COMPLETION_INDEX/{completions}\"")),
        "{command}"
    );
    let tmp = tempfile::tempdir().unwrap();
    let manifest = two_scan_manifest(tmp.path());
    let out = tmp.path().join("maps");
    let command = command
        .replace("/data/scans.txt", &manifest.display().to_string())
        .replace("/data/maps", &out.display().to_string())
        + " --stride 10";
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_sdfest")).parent().unwrap();
    let o = std::process::Command::new("sh")
        .args(["-c", &command])
        .env(
            "PATH",
            format!(
                "{}:{}",
                bin_dir.display(),
                std::env::var("PATH").unwrap_or_default()
            ),
        )
        .env("JOB_COMPLETION_INDEX", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = report(&out.join(format!("batch_shard_1_of_{completions}.json")));
    // Index 1 of 4 over two entries: the second.
    assert_eq!(r.runs.len(), 1);
    assert!(r.runs[0].out.ends_with("s1"));
}
