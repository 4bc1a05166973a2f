//! `sdfest train vae --meshes DIR` on a user's own meshes: bad meshes are reported and skipped, the model
//! lands in the models folder under its own category name, and an empty set is an error.

use std::process::Command;

use sdfest::synth::ShapeFamily;
use sdfest::synth::dataset::procedural_shape;

fn sdfest() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sdfest"))
}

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
