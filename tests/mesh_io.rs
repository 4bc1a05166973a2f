//! Mesh file reading and writing: the hand-made cube fixtures of every format, write→read round trips, each
//! kind of bad input, and truncated or byte-flipped versions of every fixture (which must never panic).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use sdfest::mesh::TriangleMesh;
use sdfest::mesh::io::{
    LoadReport, MeshFormat, MeshIoError, load_mesh, load_mesh_with_report, parse_mesh, write_obj,
    write_stl_binary,
};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/meshes")
        .join(name)
}

fn load(name: &str) -> (TriangleMesh, LoadReport) {
    load_mesh_with_report(&fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn assert_bounds(mesh: &TriangleMesh, lo: [f64; 3], hi: [f64; 3]) {
    let (min, max) = mesh.bounds().unwrap();
    assert!(
        (min - Point3::from(lo)).norm() < 1e-6,
        "min {min:?}, expected {lo:?}"
    );
    assert!(
        (max - Point3::from(hi)).norm() < 1e-6,
        "max {max:?}, expected {hi:?}"
    );
}

/// Checks the unit cube: counts, volume 1 (positive, so the triangles face outward), area 6.
fn assert_cube(mesh: &TriangleMesh, vertices: usize) {
    assert_eq!(mesh.vertices.len(), vertices);
    assert_eq!(mesh.triangles.len(), 12);
    assert!(
        (mesh.volume() - 1.0).abs() < 1e-6,
        "volume {}",
        mesh.volume()
    );
    assert!((mesh.area() - 6.0).abs() < 1e-6, "area {}", mesh.area());
}

/// Normals point away from the cube centre (each is a face or corner direction).
fn assert_outward_normals(mesh: &TriangleMesh) {
    assert_eq!(mesh.normals.len(), mesh.vertices.len());
    let (lo, hi) = mesh.bounds().unwrap();
    let centre = nalgebra::center(&lo, &hi);
    for (v, n) in mesh.vertices.iter().zip(&mesh.normals) {
        assert!((n.norm() - 1.0).abs() < 1e-6);
        assert!(n.dot(&(v - centre)) > 0.4, "normal {n:?} at {v:?}");
    }
}

fn write(dir: &Path, name: &str, content: &[u8]) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, content).unwrap();
    path
}

fn load_err(dir: &Path, name: &str, content: &[u8]) -> MeshIoError {
    let path = write(dir, name, content);
    match load_mesh(&path) {
        Ok(m) => panic!("{name} loaded: {} triangles", m.triangles.len()),
        Err(e) => {
            let text = e.to_string();
            assert!(text.contains(name), "error does not name the file: {text}");
            e
        }
    }
}

#[test]
fn obj_cube_with_quads_and_negative_indices() {
    let (mesh, report) = load("cube.obj");
    assert_cube(&mesh, 8);
    assert_bounds(&mesh, [0.0; 3], [1.0; 3]);
    assert_eq!(report.format, MeshFormat::Obj);
    assert_eq!(report.triangulated_polygons, 6);
    assert_eq!(report.skipped_primitives, 1, "the 'l' statement");
    assert_eq!(report.unknown_statements, 0);
    assert_eq!(report.dropped_degenerate, 0);
    assert!(
        mesh.normals.is_empty(),
        "OBJ normals are per corner and not read"
    );
    // The continued line `v 1 1 \` + `1` is vertex 7.
    assert_eq!(mesh.vertices[6], Point3::new(1.0, 1.0, 1.0));
}

#[test]
fn stl_ascii_and_binary_cubes_are_indexed() {
    for name in ["cube_ascii.stl", "cube_binary.stl"] {
        let (mesh, report) = load(name);
        assert_cube(&mesh, 8);
        assert_bounds(&mesh, [0.0; 3], [1.0; 3]);
        assert_eq!(report.merged_vertices, 36 - 8, "{name}");
    }
    // The binary fixture's header starts with "solid", as many exporters write.
    let bytes = std::fs::read(fixture("cube_binary.stl")).unwrap();
    assert!(bytes.starts_with(b"solid"));
}

#[test]
fn ply_cubes_in_all_three_encodings() {
    let (mesh, report) = load("cube_ascii.ply");
    assert_cube(&mesh, 8);
    assert_bounds(&mesh, [0.0; 3], [1.0; 3]);
    assert_eq!(report.triangulated_polygons, 6);
    assert!(!report.has_normals);
    for name in ["cube_binary_le.ply", "cube_binary_be.ply"] {
        let (mesh, report) = load(name);
        assert_cube(&mesh, 8);
        assert_bounds(&mesh, [0.0; 3], [1.0; 3]);
        assert!(report.has_normals, "{name}");
        assert_outward_normals(&mesh);
    }
}

#[test]
fn gltf_external_buffer_with_node_hierarchy() {
    // Child rotated 90° about z under a parent translated by (10, 20, 30): x ∈ [-1, 0] + 10.
    let (mesh, report) = load("cube_node.gltf");
    assert_cube(&mesh, 8);
    assert_bounds(&mesh, [9.0, 20.0, 30.0], [10.0, 21.0, 31.0]);
    assert_eq!(report.format, MeshFormat::Gltf);
    assert!(mesh.normals.is_empty());
}

#[test]
fn gltf_data_uri_with_mirroring_node_keeps_outward_faces() {
    let (mesh, _) = load("cube_embedded.gltf");
    assert_cube(&mesh, 8);
    assert_bounds(&mesh, [-1.0, 0.0, 0.0], [0.0, 1.0, 1.0]);
}

#[test]
fn glb_with_matrix_and_normals() {
    // Rotation 90° about x, then z + 5: y ∈ [-1, 0], z ∈ [5, 6].
    let (mesh, report) = load("cube.glb");
    assert_cube(&mesh, 24);
    assert_bounds(&mesh, [0.0, -1.0, 5.0], [1.0, 0.0, 6.0]);
    assert_eq!(report.format, MeshFormat::Glb);
    assert!(report.has_normals);
    assert_outward_normals(&mesh);
}

#[test]
fn gltf_strips_fans_lines_and_instancing() {
    let (mesh, report) = load("strip_fan.gltf");
    // Strip (2) + fan (2) + the strip mesh again on the second node (2); the line primitive is skipped.
    assert_eq!(mesh.triangles.len(), 6);
    assert_eq!(mesh.vertices.len(), 12);
    assert_eq!(report.skipped_primitives, 1);
    assert!((mesh.area() - 3.0).abs() < 1e-9);
    assert_bounds(&mesh, [0.0, 0.0, 0.0], [3.0, 3.0, 0.0]);
    for t in &mesh.triangles {
        let [a, b, c] = mesh.corners(t).unwrap();
        assert!(
            (b - a).cross(&(c - a)).z > 0.0,
            "strip/fan triangle flipped"
        );
    }
}

#[test]
fn extension_is_case_insensitive() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("CUBE.OBJ");
    std::fs::copy(fixture("cube.obj"), &path).unwrap();
    assert_cube(&load_mesh(&path).unwrap(), 8);
    let path = dir.path().join("cube.Stl");
    std::fs::copy(fixture("cube_binary.stl"), &path).unwrap();
    assert_cube(&load_mesh(&path).unwrap(), 8);
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn obj_round_trip_is_exact_with_and_without_normals() {
    let dir = tempfile::tempdir().unwrap();
    let mut shape = sdfest::synth::primitives::rounded_box(Vector3::new(0.3, 0.2, 0.1), 0.05, 3);
    shape.vertices[0].x = 0.1 + 0.2; // not representable in short decimal: must survive exactly
    shape.compute_normals();
    let path = dir.path().join("shape.obj");
    write_obj(&path, &shape).unwrap();
    let back = load_mesh(&path).unwrap();
    assert_eq!(back.vertices, shape.vertices);
    assert_eq!(back.triangles, shape.triangles);
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(
        text.lines().filter(|l| l.starts_with("vn ")).count(),
        shape.vertices.len()
    );
    assert!(text.contains("//"), "faces reference the normals");

    shape.normals.clear();
    write_obj(&path, &shape).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(!text.contains("vn "));
    assert_eq!(load_mesh(&path).unwrap().triangles, shape.triangles);
    assert_eq!(
        files_in(dir.path()),
        ["shape.obj"],
        "temporary file left behind"
    );
}

#[test]
fn stl_round_trip_merges_back_to_the_indexed_mesh() {
    let dir = tempfile::tempdir().unwrap();
    let (cube, _) = load("cube.obj");
    let path = dir.path().join("cube.stl");
    write_stl_binary(&path, &cube).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(bytes.len(), 84 + 50 * 12);
    assert!(!bytes.starts_with(b"solid"));
    let (back, report) = load_mesh_with_report(&path).unwrap();
    assert_cube(&back, 8);
    assert_eq!(report.merged_vertices, 28);
    // Same triangles by position (STL vertex order is by first use).
    let corners = |m: &TriangleMesh| {
        let mut all: Vec<[[i64; 3]; 3]> = m
            .triangles
            .iter()
            .map(|t| {
                m.corners(t)
                    .unwrap()
                    .map(|p| [p.x, p.y, p.z].map(|c| (c * 1e6).round() as i64))
            })
            .collect();
        all.sort();
        all
    };
    assert_eq!(corners(&back), corners(&cube));
    assert_eq!(files_in(dir.path()), ["cube.stl"]);

    // A larger mesh: f32 precision is the only loss.
    let shape = sdfest::synth::primitives::rounded_box(Vector3::new(0.3, 0.2, 0.1), 0.05, 3);
    write_stl_binary(&path, &shape).unwrap();
    let back = load_mesh(&path).unwrap();
    assert_eq!(back.triangles.len(), shape.triangles.len());
    assert!((back.volume() - shape.volume()).abs() < 1e-6 * shape.volume().abs());
}

#[test]
fn writers_reject_invalid_meshes_without_creating_files() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = TriangleMesh {
        vertices: vec![Point3::origin(); 3],
        triangles: vec![[0, 1, 3]],
        normals: Vec::new(),
    };
    for name in ["bad.obj", "bad.stl"] {
        let path = dir.path().join(name);
        let result = if name.ends_with("obj") {
            write_obj(&path, &mesh)
        } else {
            write_stl_binary(&path, &mesh)
        };
        assert!(
            matches!(result, Err(MeshIoError::InvalidMesh { .. })),
            "{result:?}"
        );
    }
    let mut nan = load("cube.obj").0;
    nan.vertices[3].y = f64::NAN;
    let result = write_obj(&dir.path().join("nan.obj"), &nan);
    assert!(
        matches!(result, Err(MeshIoError::InvalidMesh { ref reason, .. }) if reason.contains("vertex 3"))
    );
    assert!(files_in(dir.path()).is_empty());
    let missing_dir = dir.path().join("no/such/dir/cube.obj");
    let (cube, _) = load("cube.obj");
    assert!(matches!(
        write_obj(&missing_dir, &cube),
        Err(MeshIoError::Write(_))
    ));
}

#[test]
fn unreadable_file_and_unknown_extension() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.obj");
    assert!(matches!(load_mesh(&missing), Err(MeshIoError::Io { .. })));
    let e = load_err(dir.path(), "cube.xyz", b"v 0 0 0");
    assert!(matches!(e, MeshIoError::UnknownExtension { ref extension, .. } if extension == "xyz"));
    let e = load_err(dir.path(), "noextension", b"v 0 0 0");
    assert!(matches!(e, MeshIoError::UnknownExtension { .. }));
    // A directory is unreadable as a file.
    let sub = dir.path().join("folder.ply");
    std::fs::create_dir(&sub).unwrap();
    assert!(matches!(load_mesh(&sub), Err(MeshIoError::Io { .. })));
}

#[test]
fn empty_meshes_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    for (name, content) in [
        ("empty.obj", &b""[..]),
        ("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\np 1 2 3\n"),
        ("empty.ply", b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"),
        ("cloud.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n"),
        ("empty.stl", &[0u8; 84][..]),
    ] {
        let e = load_err(dir.path(), name, content);
        assert!(matches!(e, MeshIoError::Empty { .. }), "{name}: {e}");
    }
}

#[test]
fn degenerate_triangles_are_dropped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(
        dir.path(),
        "degenerate.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 1 2\nf 1 2 3\nf 2 3 3\nf 1 2\n",
    );
    let (mesh, report) = load_mesh_with_report(&path).unwrap();
    assert_eq!(mesh.triangles, vec![[0, 1, 2]]);
    assert_eq!(report.dropped_degenerate, 3);

    // An STL triangle with two coinciding corners merges to a repeated index.
    let mut stl = vec![b' '; 80];
    stl.extend_from_slice(&2u32.to_le_bytes());
    for tri in [
        [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
    ] {
        stl.extend_from_slice(&[0u8; 12]);
        for c in tri.iter().flatten() {
            stl.extend_from_slice(&c.to_le_bytes());
        }
        stl.extend_from_slice(&[0u8; 2]);
    }
    let path = write(dir.path(), "degenerate.stl", &stl);
    let (mesh, report) = load_mesh_with_report(&path).unwrap();
    assert_eq!(mesh.triangles.len(), 1);
    assert_eq!(report.dropped_degenerate, 1);

    let e = load_err(
        dir.path(),
        "all_degenerate.obj",
        b"v 0 0 0\nv 1 0 0\nf 1 2 2\n",
    );
    assert!(e.to_string().contains("1 degenerate"), "{e}");
}

#[test]
fn index_out_of_range_names_the_line_or_face() {
    let dir = tempfile::tempdir().unwrap();
    let e = load_err(
        dir.path(),
        "range.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2 4\n",
    );
    assert!(
        matches!(e, MeshIoError::IndexOutOfRange { ref at, index: 4, vertex_count: 3, .. } if at == "line 5"),
        "{e}"
    );
    let e = load_err(
        dir.path(),
        "relative.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n",
    );
    assert!(
        matches!(e, MeshIoError::IndexOutOfRange { index: -4, .. }),
        "{e}"
    );
    let e = load_err(
        dir.path(),
        "zero.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n",
    );
    assert!(matches!(e, MeshIoError::BadLine { line: 4, .. }), "{e}");
    // Forward references are allowed when the vertex comes later.
    let path = write(
        dir.path(),
        "forward.obj",
        b"f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n",
    );
    assert_eq!(load_mesh(&path).unwrap().triangles.len(), 1);

    let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 3\n";
    let e = load_err(dir.path(), "range.ply", ply.as_bytes());
    assert!(
        matches!(e, MeshIoError::IndexOutOfRange { ref at, index: 3, .. } if at == "face 1 at line 14"),
        "{e}"
    );
    let e = load_err(
        dir.path(),
        "negative.ply",
        ply.replace("3 0 1 3", "3 0 1 -1").as_bytes(),
    );
    assert!(
        matches!(e, MeshIoError::IndexOutOfRange { index: -1, .. }),
        "{e}"
    );
}

#[test]
fn non_finite_coordinates_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let e = load_err(
        dir.path(),
        "nan.obj",
        b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
    );
    assert!(
        matches!(e, MeshIoError::NonFinite { vertex: 1, ref at, .. } if at == "line 2"),
        "{e}"
    );
    let ascii = std::fs::read_to_string(fixture("cube_ascii.stl")).unwrap();
    let e = load_err(
        dir.path(),
        "inf.stl",
        ascii
            .replacen("vertex 1 1 0", "vertex 1 inf 0", 1)
            .as_bytes(),
    );
    assert!(matches!(e, MeshIoError::NonFinite { .. }), "{e}");
    let mut binary = std::fs::read(fixture("cube_binary.stl")).unwrap();
    binary[84 + 12 + 4..84 + 12 + 8].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = load_err(dir.path(), "nan.stl", &binary);
    assert!(
        matches!(e, MeshIoError::NonFinite { ref at, .. } if at.contains("triangle 0")),
        "{e}"
    );
    let ply = std::fs::read_to_string(fixture("cube_ascii.ply")).unwrap();
    let e = load_err(
        dir.path(),
        "nan.ply",
        ply.replacen("1 1 1 200", "1 NaN 1 200", 1).as_bytes(),
    );
    assert!(matches!(e, MeshIoError::NonFinite { vertex: 6, .. }), "{e}");
}

#[test]
fn malformed_numbers_name_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let e = load_err(
        dir.path(),
        "number.obj",
        b"# comment\nv 0 0 0\nv 1 0 0,5\nv 0 1 0\nf 1 2 3\n",
    );
    assert!(matches!(e, MeshIoError::BadLine { line: 3, .. }), "{e}");
    assert!(e.to_string().contains("'0,5'"), "{e}");
    let e = load_err(
        dir.path(),
        "index.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 three\n",
    );
    assert!(matches!(e, MeshIoError::BadLine { line: 4, .. }), "{e}");
    let e = load_err(dir.path(), "short.obj", b"v 0 0\n");
    assert!(matches!(e, MeshIoError::BadLine { line: 1, .. }), "{e}");

    let ascii = std::fs::read_to_string(fixture("cube_ascii.stl")).unwrap();
    let e = load_err(
        dir.path(),
        "number.stl",
        ascii
            .replacen("vertex 1 1 0", "vertex 1 1.0.0 0", 1)
            .as_bytes(),
    );
    let line = ascii
        .lines()
        .position(|l| l.contains("vertex 1 1 0"))
        .unwrap()
        + 1;
    assert!(
        matches!(e, MeshIoError::BadLine { line: l, .. } if l == line),
        "{e}"
    );

    let ply = std::fs::read_to_string(fixture("cube_ascii.ply")).unwrap();
    let e = load_err(
        dir.path(),
        "number.ply",
        ply.replacen("7 4 0 3 2 1", "7 4 0 3 2.5 1", 1).as_bytes(),
    );
    let line = ply
        .lines()
        .position(|l| l.starts_with("7 4 0 3 2 1"))
        .unwrap()
        + 1;
    assert!(
        matches!(e, MeshIoError::BadLine { line: l, .. } if l == line),
        "{e}"
    );
    let e = load_err(
        dir.path(),
        "header.ply",
        ply.replacen("element vertex 8", "element vertex eight", 1)
            .as_bytes(),
    );
    assert!(matches!(e, MeshIoError::BadLine { line: 5, .. }), "{e}");
    let e = load_err(
        dir.path(),
        "type.ply",
        ply.replacen("property float x", "property float128 x", 1)
            .as_bytes(),
    );
    assert!(matches!(e, MeshIoError::BadLine { line: 6, .. }), "{e}");
}

#[test]
fn truncated_binary_files() {
    let dir = tempfile::tempdir().unwrap();
    let stl = std::fs::read(fixture("cube_binary.stl")).unwrap();
    let e = load_err(dir.path(), "cut.stl", &stl[..stl.len() - 10]);
    assert!(
        matches!(e, MeshIoError::Truncated { ref what, .. } if what.contains("triangle 11")),
        "{e}"
    );
    let e = load_err(dir.path(), "header.stl", &[0u8; 50]);
    assert!(matches!(e, MeshIoError::Truncated { .. }), "{e}");

    let ply = std::fs::read(fixture("cube_binary_le.ply")).unwrap();
    let e = load_err(dir.path(), "cut.ply", &ply[..ply.len() - 7]);
    assert!(
        matches!(e, MeshIoError::Truncated { ref what, .. } if what.contains("face 5")),
        "{e}"
    );

    let glb = std::fs::read(fixture("cube.glb")).unwrap();
    let e = load_err(dir.path(), "cut.glb", &glb[..glb.len() - 100]);
    assert!(matches!(e, MeshIoError::Truncated { .. }), "{e}");

    // An external buffer shorter than declared, or missing.
    let gltf = std::fs::read(fixture("cube_node.gltf")).unwrap();
    let bin = std::fs::read(fixture("cube node.bin")).unwrap();
    write(dir.path(), "cube node.bin", &bin[..bin.len() - 4]);
    let e = load_err(dir.path(), "cube_node.gltf", &gltf);
    assert!(
        matches!(e, MeshIoError::Truncated { ref what, .. } if what.contains("cube node.bin")),
        "{e}"
    );
    std::fs::remove_file(dir.path().join("cube node.bin")).unwrap();
    let e = load_err(dir.path(), "cube_node.gltf", &gltf);
    assert!(
        matches!(e, MeshIoError::Gltf { ref reason, .. } if reason.contains("cube node.bin")),
        "{e}"
    );
}

/// Minimal base64 encoder for building glTF documents in tests.
fn b64(bytes: &[u8]) -> String {
    const A: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let n = chunk
            .iter()
            .enumerate()
            .fold(0u32, |acc, (i, &b)| acc | (u32::from(b) << (16 - 8 * i)));
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(A[((n >> (18 - 6 * i)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// A one-triangle glTF with the given index bytes, index component type and position byteStride.
fn triangle_gltf(
    indices: &[u8],
    component: u32,
    index_count: usize,
    stride: Option<usize>,
) -> String {
    let mut data = Vec::new();
    for p in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        for c in p {
            data.extend_from_slice(&c.to_le_bytes());
        }
    }
    let pos_len = data.len();
    data.extend_from_slice(indices);
    let stride = stride
        .map(|s| format!(",\"byteStride\":{s}"))
        .unwrap_or_default();
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],
        "buffers":[{{"uri":"data:application/octet-stream;base64,{}","byteLength":{}}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":{pos_len}{stride}}},
                       {{"buffer":0,"byteOffset":{pos_len},"byteLength":{}}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                     {{"bufferView":1,"componentType":{component},"count":{index_count},"type":"SCALAR"}}]}}"#,
        b64(&data),
        data.len(),
        indices.len()
    )
}

#[test]
fn gltf_bad_accessors_are_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let good = triangle_gltf(&[0, 1, 2, 0], 5121, 3, None);
    let path = write(dir.path(), "good.gltf", good.as_bytes());
    assert_eq!(load_mesh(&path).unwrap().triangles, vec![[0, 1, 2]]);

    let e = load_err(
        dir.path(),
        "range.gltf",
        triangle_gltf(&[0, 1, 7, 0], 5121, 3, None).as_bytes(),
    );
    assert!(
        matches!(
            e,
            MeshIoError::IndexOutOfRange {
                index: 7,
                vertex_count: 3,
                ..
            }
        ),
        "{e}"
    );
    // More indices than the view holds.
    let e = load_err(
        dir.path(),
        "count.gltf",
        triangle_gltf(&[0, 1, 2, 0], 5121, 6, None).as_bytes(),
    );
    assert!(matches!(e, MeshIoError::Gltf { .. }), "{e}");
    // A stride smaller than a VEC3 of f32 would make the gltf crate's reader panic.
    let e = load_err(
        dir.path(),
        "stride.gltf",
        triangle_gltf(&[0, 1, 2, 0], 5121, 3, Some(4)).as_bytes(),
    );
    assert!(
        matches!(e, MeshIoError::Gltf { ref reason, .. } if reason.contains("stride")),
        "{e}"
    );
    // Float indices are invalid glTF (and an `unreachable!` in the gltf crate's reader).
    let e = load_err(
        dir.path(),
        "float.gltf",
        triangle_gltf(&[0; 12], 5126, 3, None).as_bytes(),
    );
    assert!(matches!(e, MeshIoError::Gltf { .. }), "{e}");
    // Without nodes (a mesh library) the meshes load untransformed.
    let library = good.replace(r#""scenes":[{"nodes":[0]}],"nodes":[{"mesh":0}],"#, "");
    assert_ne!(library, good);
    let path = write(dir.path(), "library.gltf", library.as_bytes());
    assert_eq!(load_mesh(&path).unwrap().triangles, vec![[0, 1, 2]]);
    let e = load_err(dir.path(), "json.gltf", b"{\"asset\": ");
    assert!(matches!(e, MeshIoError::Gltf { .. }), "{e}");
    let e = load_err(
        dir.path(),
        "uri.gltf",
        good.replace("data:application/octet-stream;base64,", "data:text/plain,")
            .as_bytes(),
    );
    assert!(matches!(e, MeshIoError::Gltf { .. }), "{e}");
    let e = load_err(
        dir.path(),
        "http.gltf",
        good.replace(
            "data:application/octet-stream;base64,",
            "http://example.invalid/",
        )
        .as_bytes(),
    );
    assert!(
        matches!(e, MeshIoError::Gltf { ref reason, .. } if reason.contains("unsupported URI")),
        "{e}"
    );
}

#[test]
fn in_memory_parse_matches_file_load() {
    let path = fixture("cube_ascii.ply");
    let bytes = std::fs::read(&path).unwrap();
    let (mesh, _) = parse_mesh(&bytes, MeshFormat::Ply, &path).unwrap();
    assert_eq!(mesh, load_mesh(&path).unwrap());
    assert_eq!(
        MeshFormat::from_path(Path::new("a/b.GLB")).unwrap(),
        MeshFormat::Glb
    );
}

/// Every fixture, truncated at every length and with every byte flipped several ways, must load or fail
/// with an error, never panic (a panic fails this test).
#[test]
fn damaged_files_never_panic() {
    let names = [
        "cube.obj",
        "cube_ascii.stl",
        "cube_binary.stl",
        "cube_ascii.ply",
        "cube_binary_le.ply",
        "cube_binary_be.ply",
        "cube_node.gltf",
        "cube_embedded.gltf",
        "cube.glb",
        "strip_fan.gltf",
    ];
    let mut outcomes = [0usize; 2];
    let mut record =
        |r: Result<(TriangleMesh, LoadReport), MeshIoError>| outcomes[usize::from(r.is_ok())] += 1;
    for name in names {
        let path = fixture(name);
        let format = MeshFormat::from_path(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        for len in 0..bytes.len() {
            record(parse_mesh(&bytes[..len], format, &path));
        }
        let mut damaged = bytes.clone();
        for i in 0..bytes.len() {
            for replacement in [bytes[i] ^ 0xFF, bytes[i] ^ 0x01, b'9', b'-', b' ', b'\n', 0] {
                damaged[i] = replacement;
                record(parse_mesh(&damaged, format, &path));
            }
            damaged[i] = bytes[i];
        }
    }
    // Several bytes at once, at seeded random places.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for name in names {
        let path = fixture(name);
        let format = MeshFormat::from_path(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        for _ in 0..300 {
            let mut damaged = bytes.clone();
            for _ in 0..rng.random_range(2..8) {
                let i = rng.random_range(0..damaged.len());
                damaged[i] = rng.random();
            }
            record(parse_mesh(&damaged, format, &path));
        }
    }
    // The external buffer of the .gltf, damaged beside an intact document.
    let dir = tempfile::tempdir().unwrap();
    let gltf = write(
        dir.path(),
        "cube_node.gltf",
        &std::fs::read(fixture("cube_node.gltf")).unwrap(),
    );
    let bin = std::fs::read(fixture("cube node.bin")).unwrap();
    for i in 0..bin.len() {
        let mut damaged = bin.clone();
        damaged[i] ^= 0xFF;
        write(dir.path(), "cube node.bin", &damaged);
        record(load_mesh_with_report(&gltf));
        write(dir.path(), "cube node.bin", &bin[..i]);
        record(load_mesh_with_report(&gltf));
    }
    let [errors, successes] = outcomes;
    // Both outcomes occur: damage in comments or in values can leave a valid mesh.
    assert!(
        errors > 1000 && successes > 1000,
        "errors {errors}, successes {successes}"
    );
}

#[test]
fn ply_header_problems_name_the_header_line() {
    let dir = tempfile::tempdir().unwrap();
    let ply = std::fs::read_to_string(fixture("cube_ascii.ply")).unwrap();
    let e = load_err(
        dir.path(),
        "no_x.ply",
        ply.replacen("property float x", "property float u", 1)
            .as_bytes(),
    );
    assert!(
        matches!(e, MeshIoError::BadLine { line: 5, ref reason, .. } if reason.contains("'x'")),
        "{e}"
    );
    let e = load_err(
        dir.path(),
        "no_list.ply",
        ply.replacen("vertex_indices", "corners", 1).as_bytes(),
    );
    assert!(matches!(e, MeshIoError::BadLine { line: 12, .. }), "{e}");
    let e = load_err(
        dir.path(),
        "format.ply",
        ply.replacen("ascii", "binary_middle_endian", 1).as_bytes(),
    );
    assert!(matches!(e, MeshIoError::BadLine { line: 2, .. }), "{e}");
    let e = load_err(
        dir.path(),
        "magic.ply",
        ply.replacen("ply", "plx", 1).as_bytes(),
    );
    assert!(matches!(e, MeshIoError::BadLine { line: 1, .. }), "{e}");
    let e = load_err(
        dir.path(),
        "no_end.ply",
        ply.replacen("end_header", "comment", 1)
            .split("comment\n0 0 0")
            .next()
            .unwrap()
            .as_bytes(),
    );
    assert!(matches!(e, MeshIoError::Truncated { .. }), "{e}");
    // CRLF line ends and an element with a huge count but no properties are fine.
    let crlf = ply
        .replacen(
            "element edge 2",
            "element nothing 1000000000000\nelement edge 2",
            1,
        )
        .replace('\n', "\r\n");
    let path = write(dir.path(), "crlf.ply", crlf.as_bytes());
    assert_cube(&load_mesh(&path).unwrap(), 8);
}

#[test]
fn obj_unknown_statements_are_counted_not_fatal() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(
        dir.path(),
        "vendor.obj",
        b"v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nfrobnicate 7\r\nf 1 2 3 # trailing comment\r\n",
    );
    let (mesh, report) = load_mesh_with_report(&path).unwrap();
    assert_eq!(mesh.triangles.len(), 1);
    assert_eq!(report.unknown_statements, 1);
}
