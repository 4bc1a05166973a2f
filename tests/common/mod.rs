//! Helpers shared by the integration tests (each test binary uses some of them).
#![allow(dead_code)]

/// The Python-written fixture recording.
pub fn fixture_bytes() -> Vec<u8> {
    std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ros2_small.mcap"
    ))
    .unwrap()
}

/// The same messages re-written with other container options (no CRCs; `chunked` picks uncompressed
/// chunks or messages outside chunks without any summary or index).
pub fn rewrite(bytes: &[u8], chunked: bool) -> Vec<u8> {
    let options = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(None)
        .use_chunks(chunked)
        .chunk_size(Some(8 << 10))
        .emit_summary_records(chunked)
        .emit_message_indexes(chunked)
        .emit_summary_offsets(chunked)
        .calculate_chunk_crcs(false)
        .calculate_data_section_crc(false)
        .calculate_summary_section_crc(false);
    let mut w = options.create(std::io::Cursor::new(Vec::new())).unwrap();
    for m in mcap::MessageStream::new(bytes).unwrap() {
        w.write(&m.unwrap()).unwrap();
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

/// Copies the folder `from` to `to` (created), recursively.
pub fn copy_tree(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

/// A copy of the shipped sample folder (`sequences/tabletop`) as `dir/seq`, for tests that damage it.
pub fn copy_sample(dir: &std::path::Path) -> std::path::PathBuf {
    let seq = dir.join("seq");
    copy_tree(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop"),
        &seq,
    );
    seq
}

/// The `sdfest` binary of this build, run from the crate root.
pub fn sdfest() -> std::process::Command {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_sdfest"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// The reference test SDF of method §4.3: the union of two spheres on `linspace(-1, 1, 64)³`.
pub fn spec_sdf() -> sdfest::shape::SdfGrid {
    sdfest::shape::SdfGrid::from_fn(64, |p| {
        let a = (p - nalgebra::Point3::new(0.2, 0.0, 0.0)).norm() - 0.4;
        let b = (p - nalgebra::Point3::new(-0.3, 0.2, 0.1)).norm() - 0.3;
        a.min(b)
    })
}

/// Three orthonormal tangent directions of the unit sphere at `q` (as xyzw 4-vectors): `q ⊗ (e_i, 0)`.
pub fn tangents(q: &nalgebra::UnitQuaternion<f64>) -> [nalgebra::Vector4<f64>; 3] {
    let e = |x, y, z| (q.into_inner() * nalgebra::Quaternion::new(0.0, x, y, z)).coords;
    [e(1.0, 0.0, 0.0), e(0.0, 1.0, 0.0), e(0.0, 0.0, 1.0)]
}

/// A registry with only the given categories (the others may still be training in `models/`).
pub fn models_with(
    categories: &[&str],
) -> (tempfile::TempDir, sdfest::shape::registry::ModelRegistry) {
    let dir = tempfile::tempdir().unwrap();
    for c in categories {
        let from = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models")
            .join(c);
        std::fs::create_dir_all(dir.path().join(c)).unwrap();
        // The model files (category.toml, weights), not the training folders.
        for e in std::fs::read_dir(&from).unwrap() {
            let p = e.unwrap().path();
            if p.is_file() {
                std::fs::copy(&p, dir.path().join(c).join(p.file_name().unwrap())).unwrap();
            }
        }
        // Files that category.toml names inside a training folder (an installed fine-tune, its prototypes).
        let config = sdfest::shape::registry::ModelRegistry::new(from.parent().unwrap())
            .config(c)
            .unwrap();
        for named in std::iter::once(config.vae)
            .chain(config.init)
            .chain(config.prototypes)
        {
            let to = dir.path().join(c).join(&named);
            if !to.is_file() {
                std::fs::create_dir_all(to.parent().unwrap()).unwrap();
                std::fs::copy(from.join(&named), &to).unwrap();
            }
        }
    }
    let reg = sdfest::shape::registry::ModelRegistry::new(dir.path());
    (dir, reg)
}
