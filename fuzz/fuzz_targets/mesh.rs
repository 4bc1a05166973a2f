//! Any bytes as each mesh format (the first byte picks the format), parsed in memory as if the file lay
//! in an empty folder (so a glTF's relative buffer URIs find nothing).
#![no_main]

use libfuzzer_sys::fuzz_target;
use sdfest::mesh::io::{MeshFormat, parse_mesh};

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else {
        return;
    };
    let (format, name) = match pick % 5 {
        0 => (MeshFormat::Obj, "m.obj"),
        1 => (MeshFormat::Stl, "m.stl"),
        2 => (MeshFormat::Ply, "m.ply"),
        3 => (MeshFormat::Gltf, "m.gltf"),
        _ => (MeshFormat::Glb, "m.glb"),
    };
    let dir = std::env::temp_dir().join("sdfest-fuzz-empty");
    let _ = parse_mesh(bytes, format, &dir.join(name));
});
