//! `sdfest train vae --meshes DIR` on a user's own meshes: bad meshes are reported and skipped, the model
//! lands in the models folder under its own category name, and an empty set is an error.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use common::sdfest;

use sdfest::synth::ShapeFamily;
use sdfest::synth::dataset::procedural_shape;

#[test]
fn trains_a_user_category_from_a_mesh_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let meshes = tmp.path().join("meshes");
    std::fs::create_dir_all(&meshes).unwrap();
    for i in 0..3 {
        let m = procedural_shape(ShapeFamily::Can, 7, i);
        sdfest::mesh::io::write_obj(&meshes.join(format!("cup{i}.obj")), &m).unwrap();
    }
    std::fs::write(meshes.join("broken.obj"), "v 0 0\nf 1 2 9\n").unwrap();
    let models = tmp.path().join("models");
    let o = sdfest()
        .args([
            "train",
            "vae",
            "--category",
            "cup",
            "--iterations",
            "3",
            "--batch-size",
            "2",
        ])
        .arg("--meshes")
        .arg(&meshes)
        .arg("--dataset")
        .arg(tmp.path().join("dataset"))
        .arg("--models")
        .arg(&models)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{out}\n{err}");
    assert!(
        out.contains("broken.obj"),
        "the bad mesh is reported: {out}"
    );
    assert!(models.join("cup/vae.safetensors").is_file());
    assert!(models.join("cup/category.toml").is_file());

    // An empty folder is an error, not an empty model.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = sdfest()
        .args(["train", "vae", "--category", "none", "--iterations", "3"])
        .arg("--meshes")
        .arg(&empty)
        .arg("--dataset")
        .arg(tmp.path().join("dataset2"))
        .arg("--models")
        .arg(&models)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no mesh files"));
}

#[test]
fn an_unknown_category_lists_the_available_ones() {
    let o = sdfest()
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["map", "sequences/tabletop", "--category", "teapot", "--out"])
        .arg(tempfile::tempdir().unwrap().path().join("run"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("teapot") && err.contains("available"), "{err}");
}

fn train_init(out: &std::path::Path, iterations: u32, resume: bool) -> std::process::Output {
    let mut cmd = sdfest();
    cmd.args([
        "train",
        "init",
        "--category",
        "mug",
        "--iterations",
        &iterations.to_string(),
        "--batch-size",
        "4",
        "--points",
        "64",
        "--backbone",
        "8,8,8,8,16",
        "--head",
        "16,16",
        "--checkpoint-every",
        "10",
        "--eval-views",
        "20",
        "--models",
    ])
    .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/models"))
    .arg("--out")
    .arg(out);
    if resume {
        cmd.arg("--resume");
    }
    cmd.output().unwrap()
}

/// The initialization network trains end to end on views drawn from the shipped mug VAE (tiny widths),
/// resumes from its checkpoint exactly where a straight run would be, leaves the shipped model alone when
/// `--out` is elsewhere, and reports its held-out figures.
#[test]
fn init_network_smoke_train_resume_and_eval() {
    let tmp = tempfile::tempdir().unwrap();
    let straight = tmp.path().join("straight");
    let o = train_init(&straight, 50, false);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(out.contains("to iteration 50"), "{out}");
    assert!(out.contains("not installed"), "{out}");
    assert!(out.contains("held-out synthetic views"), "{out}");
    assert!(straight.join("quality.json").is_file());

    let resumed = tmp.path().join("resumed");
    let o = train_init(&resumed, 30, false);
    assert!(o.status.success());
    let o = train_init(&resumed, 50, true);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}");
    assert!(out.contains("(20 this run)"), "{out}");
    let load = |p: std::path::PathBuf| {
        sdfest::train::init::load_init_weights(&p)
            .unwrap()
            .net
            .to_state_dict()
    };
    let (a, b) = (
        load(straight.join("init.safetensors")),
        load(resumed.join("init.safetensors")),
    );
    for (x, y) in a.entries.iter().zip(&b.entries) {
        assert!(
            x == y,
            "{}: a resumed run must end with the same weights as a straight one",
            x.key
        );
    }
    let log = std::fs::read_to_string(resumed.join("log.jsonl")).unwrap();
    let its: Vec<u64> = log
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["iteration"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert!(
        its.windows(2).all(|w| w[0] < w[1]) && its.last() == Some(&50),
        "{its:?}"
    );

    let o = sdfest()
        .args([
            "train",
            "eval-init",
            "--category",
            "mug",
            "--views",
            "10",
            "--weights",
        ])
        .arg(straight.join("init.safetensors"))
        .arg("--models")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/models"))
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(out.contains("median position error"), "{out}");

    // A weights file that is not an init network is a clear error naming it.
    let o = sdfest()
        .args(["train", "eval-init", "--category", "mug", "--weights"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models/mug/vae.safetensors"
        ))
        .arg("--models")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/models"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("vae.safetensors"), "{err}");
}

/// Fine-tuning starts from an original SDFEst initialization checkpoint (`--init FILE.pt`).
#[test]
fn init_network_fine_tunes_from_an_original_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let o = sdfest()
        .args([
            "train",
            "init",
            "--category",
            "mug",
            "--iterations",
            "2",
            "--batch-size",
            "2",
            "--points",
            "32",
            "--eval-views",
            "0",
            "--init",
        ])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/reference/checkpoints/deterministic_init.pt"
        ))
        .arg("--models")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/models"))
        .arg("--out")
        .arg(tmp.path().join("ft"))
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let model =
        sdfest::train::init::load_init_weights(&tmp.path().join("ft/init.safetensors")).unwrap();
    assert_eq!(model.net.num_params(), 1_132_108);
}
