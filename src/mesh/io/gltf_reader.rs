//! glTF 2.0: `.gltf` (JSON with external or `data:` buffers) and `.glb`. Every triangle primitive of every
//! mesh reachable from the default scene (else the first scene, else every root node) is placed by its node's
//! world transform and concatenated; a document without nodes contributes its meshes untransformed.
//! Coordinates stay in the file's frame (glTF: metres, +Y up).

use std::path::{Path, PathBuf};

use ::gltf::accessor::{DataType, Dimensions};
use ::gltf::buffer::Source;
use ::gltf::mesh::Mode;
use ::gltf::{Accessor, Document, Gltf, Node};
use nalgebra::{Matrix3, Matrix4, Point3, Vector3};

use super::base64;
use super::{LoadReport, MAX_VERTICES, MeshIoError, RawMesh};

/// GLB: magic, version, total length (u32 each), then chunks with an 8-byte header.
const GLB_HEADER_LEN: usize = 12;

/// Parses glTF JSON or GLB content; `path` is also where relative buffer URIs are resolved.
pub(super) fn parse(
    bytes: &[u8],
    path: &Path,
    report: &mut LoadReport,
) -> Result<RawMesh, MeshIoError> {
    let gltf_error = |reason: String| MeshIoError::Gltf {
        path: path.to_path_buf(),
        reason,
    };
    let content = if bytes.starts_with(b"glTF") {
        glb_extent(bytes, path)?
    } else {
        bytes
    };
    let (document, blob) = open_document(content, path)?;
    let buffers = load_buffers(&document, blob, path)?;

    let mut mesh = RawMesh::default();
    let mut all_normals = true;
    let mut visited = vec![false; document.nodes().len()];
    let mut stack: Vec<(Node, Matrix4<f64>)> = root_nodes(&document)
        .into_iter()
        .map(|n| (n, Matrix4::identity()))
        .collect();
    // Reverse so that nodes are visited in file order (the result does not depend on it, the indices do).
    stack.reverse();
    while let Some((node, world_from_parent)) = stack.pop() {
        let seen = visited
            .get_mut(node.index())
            .ok_or_else(|| gltf_error(format!("node {} does not exist", node.index())))?;
        if *seen {
            return Err(gltf_error(format!(
                "node {} appears twice in the node hierarchy (it must be a tree)",
                node.index()
            )));
        }
        *seen = true;
        let world_from_node = world_from_parent * node_matrix(&node);
        if let Some(node_mesh) = node.mesh() {
            for primitive in node_mesh.primitives() {
                let at = format!(
                    "mesh {} ('{}') primitive {} of node {}",
                    node_mesh.index(),
                    node_mesh.name().unwrap_or_default(),
                    primitive.index(),
                    node.index()
                );
                let had_normals = append_primitive(
                    &primitive,
                    &world_from_node,
                    &buffers,
                    &at,
                    path,
                    report,
                    &mut mesh,
                )?;
                all_normals &= had_normals;
            }
        }
        let mut children: Vec<_> = node.children().map(|c| (c, world_from_node)).collect();
        children.reverse();
        stack.extend(children);
    }
    // A document without nodes is a mesh library: take its meshes untransformed.
    if document.nodes().len() == 0 {
        for node_mesh in document.meshes() {
            for primitive in node_mesh.primitives() {
                let at = format!(
                    "mesh {} ('{}') primitive {}",
                    node_mesh.index(),
                    node_mesh.name().unwrap_or_default(),
                    primitive.index()
                );
                all_normals &= append_primitive(
                    &primitive,
                    &Matrix4::identity(),
                    &buffers,
                    &at,
                    path,
                    report,
                    &mut mesh,
                )?;
            }
        }
    }
    if !all_normals {
        mesh.normals.clear();
    }
    Ok(mesh)
}

/// Most validation messages listed in an error.
const MAX_LISTED_PROBLEMS: usize = 5;

/// Parses and validates the document (the `gltf` crate's API indexes freely once a document is valid).
fn open_document(content: &[u8], path: &Path) -> Result<(Document, Option<Vec<u8>>), MeshIoError> {
    use ::gltf::json::validation::{Error as Problem, Validate};
    let gltf_error = |reason: String| MeshIoError::Gltf {
        path: path.to_path_buf(),
        reason,
    };
    let Gltf { document, blob } =
        Gltf::from_slice_without_validation(content).map_err(|e| gltf_error(e.to_string()))?;
    let root = document.as_json();
    // gltf-json 1.4 indexes the POSITION accessor while validating, before checking that it exists.
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            if let Some(index) = primitive
                .attributes
                .values()
                .find(|i| i.value() >= root.accessors.len())
            {
                return Err(gltf_error(format!(
                    "meshes[{m}].primitives[{p}].attributes: accessor {} does not exist",
                    index.value()
                )));
            }
        }
    }
    let mut problems = Vec::new();
    root.validate(root, ::gltf::json::Path::new, &mut |at, problem| {
        let at = at();
        // The spec requires POSITION min/max, which this reader does not use; many exporters omit them.
        let bound = [".min", ".max"].iter().any(|b| at.as_str().ends_with(b));
        if problem == Problem::Missing && bound && at.as_str().contains("POSITION") {
            return;
        }
        problems.push(format!("{at}: {problem}"));
    });
    if !problems.is_empty() {
        let count = problems.len();
        problems.truncate(MAX_LISTED_PROBLEMS);
        return Err(gltf_error(format!(
            "invalid document ({count} problems): {}",
            problems.join("; ")
        )));
    }
    Ok((document, blob))
}

/// The part of a GLB file its header claims, checked against the file length.
fn glb_extent<'a>(bytes: &'a [u8], path: &Path) -> Result<&'a [u8], MeshIoError> {
    let len = bytes.len() as u64;
    let declared = bytes
        .get(8..GLB_HEADER_LEN)
        .and_then(|b| b.try_into().ok())
        .map(u32::from_le_bytes)
        .ok_or_else(|| MeshIoError::Truncated {
            path: path.to_path_buf(),
            what: "GLB header".into(),
            offset: 0,
            needed: GLB_HEADER_LEN as u64,
            len,
        })?;
    let declared = declared as usize;
    if declared < GLB_HEADER_LEN {
        return Err(MeshIoError::BadBinary {
            path: path.to_path_buf(),
            at: "GLB header at byte 8".into(),
            reason: format!("declared length {declared} is shorter than the header"),
        });
    }
    bytes.get(..declared).ok_or_else(|| MeshIoError::Truncated {
        path: path.to_path_buf(),
        what: "GLB file (length from its header)".into(),
        offset: 0,
        needed: declared as u64,
        len,
    })
}

/// The content of every buffer, by buffer index.
fn load_buffers(
    document: &Document,
    mut blob: Option<Vec<u8>>,
    path: &Path,
) -> Result<Vec<Vec<u8>>, MeshIoError> {
    let gltf_error = |reason: String| MeshIoError::Gltf {
        path: path.to_path_buf(),
        reason,
    };
    let mut buffers = Vec::new();
    for buffer in document.buffers() {
        let i = buffer.index();
        let (data, source) = match buffer.source() {
            Source::Bin => {
                let data = blob.take().ok_or_else(|| {
                    gltf_error(format!("buffer {i} refers to a missing GLB binary chunk"))
                })?;
                (data, String::from("the GLB binary chunk"))
            }
            Source::Uri(uri) => {
                if let Some(data_uri) = uri.strip_prefix("data:") {
                    let (_, encoded) = data_uri.split_once(";base64,").ok_or_else(|| {
                        gltf_error(format!("buffer {i}: only base64 data URIs are supported"))
                    })?;
                    let data = base64::decode(encoded).ok_or_else(|| {
                        gltf_error(format!("buffer {i}: invalid base64 in data URI"))
                    })?;
                    (data, String::from("a data URI"))
                } else {
                    let file = external_path(path, uri).ok_or_else(|| {
                        gltf_error(format!("buffer {i}: unsupported URI '{uri}'"))
                    })?;
                    let data = std::fs::read(&file).map_err(|e| {
                        gltf_error(format!("buffer {i}: cannot read {}: {e}", file.display()))
                    })?;
                    (data, format!("file {}", file.display()))
                }
            }
        };
        if data.len() < buffer.length() {
            return Err(MeshIoError::Truncated {
                path: path.to_path_buf(),
                what: format!("glTF buffer {i} (from {source})"),
                offset: 0,
                needed: buffer.length() as u64,
                len: data.len() as u64,
            });
        }
        buffers.push(data);
    }
    Ok(buffers)
}

/// The file a relative URI names, beside the glTF file; `None` for URIs with a scheme or bad escapes.
fn external_path(gltf_path: &Path, uri: &str) -> Option<PathBuf> {
    let before_slash = uri.split('/').next().unwrap_or_default();
    if before_slash.contains(':') {
        return None;
    }
    let relative = percent_decode(uri)?;
    Some(
        gltf_path
            .parent()
            .unwrap_or_else(|| Path::new(""))
            .join(relative),
    )
}

/// Decodes `%XX` escapes of a URI path.
fn percent_decode(uri: &str) -> Option<String> {
    let bytes = uri.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while let Some(&b) = bytes.get(i) {
        if b == b'%' {
            let hex = bytes.get(i + 1..i + 3)?;
            let hex = std::str::from_utf8(hex).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// The nodes to start from: the default scene's, else the first scene's, else every node that is no child.
fn root_nodes(document: &Document) -> Vec<Node<'_>> {
    if let Some(scene) = document
        .default_scene()
        .or_else(|| document.scenes().next())
    {
        return scene.nodes().collect();
    }
    let mut is_child = vec![false; document.nodes().len()];
    for node in document.nodes() {
        for child in node.children() {
            if let Some(flag) = is_child.get_mut(child.index()) {
                *flag = true;
            }
        }
    }
    document
        .nodes()
        .filter(|n| !is_child.get(n.index()).copied().unwrap_or(true))
        .collect()
}

/// The node's local transform (parent from node).
fn node_matrix(node: &Node) -> Matrix4<f64> {
    // glTF matrices are column-major: m[column][row].
    let m = node.transform().matrix();
    Matrix4::from_fn(|r, c| {
        m.get(c)
            .and_then(|col| col.get(r))
            .map_or(0.0, |&v| f64::from(v))
    })
}

/// Appends one primitive in world coordinates; returns whether it had usable normals.
fn append_primitive(
    primitive: &::gltf::Primitive,
    world_from_node: &Matrix4<f64>,
    buffers: &[Vec<u8>],
    at: &str,
    path: &Path,
    report: &mut LoadReport,
    mesh: &mut RawMesh,
) -> Result<bool, MeshIoError> {
    let gltf_error = |reason: String| MeshIoError::Gltf {
        path: path.to_path_buf(),
        reason: format!("{at}: {reason}"),
    };
    let mode = primitive.mode();
    if !matches!(
        mode,
        Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
    ) {
        report.skipped_primitives += 1;
        return Ok(true);
    }
    let positions_accessor = primitive
        .get(&::gltf::Semantic::Positions)
        .ok_or_else(|| gltf_error("no POSITION attribute".into()))?;
    check_accessor(
        &positions_accessor,
        buffers,
        &[DataType::F32],
        Dimensions::Vec3,
    )
    .map_err(|e| {
        gltf_error(format!(
            "POSITION accessor {}: {e}",
            positions_accessor.index()
        ))
    })?;
    let reader = primitive.reader(|b| buffers.get(b.index()).map(Vec::as_slice));
    let positions: Vec<[f32; 3]> = reader
        .read_positions()
        .ok_or_else(|| gltf_error("POSITION data cannot be read".into()))?
        .collect();
    let count = positions.len();
    let base = mesh.vertices.len();
    if base.saturating_add(count) > MAX_VERTICES {
        return Err(gltf_error("more vertices than u32 indices address".into()));
    }

    let linear = world_from_node.fixed_view::<3, 3>(0, 0).into_owned();
    let translation = world_from_node.fixed_view::<3, 1>(0, 3).into_owned();
    for (i, p) in positions.iter().enumerate() {
        let local = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let world = linear * local + translation;
        if !world.iter().all(|c| c.is_finite()) {
            return Err(MeshIoError::NonFinite {
                path: path.to_path_buf(),
                at: format!("{at}, POSITION element {i}"),
                vertex: base + i,
            });
        }
        mesh.vertices.push(Point3::from(world));
    }

    let had_normals = append_normals(reader_normals(primitive, buffers, count), &linear, mesh);

    let indices: Vec<u32> = match primitive.indices() {
        Some(accessor) => {
            check_accessor(
                &accessor,
                buffers,
                &[DataType::U8, DataType::U16, DataType::U32],
                Dimensions::Scalar,
            )
            .map_err(|e| gltf_error(format!("indices accessor {}: {e}", accessor.index())))?;
            reader
                .read_indices()
                .ok_or_else(|| gltf_error("index data cannot be read".into()))?
                .into_u32()
                .collect()
        }
        None => (0..count as u32).collect(),
    };
    if let Some((k, &index)) = indices
        .iter()
        .enumerate()
        .find(|&(_, &i)| i as usize >= count)
    {
        return Err(MeshIoError::IndexOutOfRange {
            path: path.to_path_buf(),
            at: format!("{at}, index element {k}"),
            index: i64::from(index),
            vertex_count: count,
        });
    }
    // A mirroring transform turns counter-clockwise triangles clockwise; swap to keep them outward.
    let mirrored = linear.determinant() < 0.0;
    let base = base as u32;
    let mut push = |a: u32, b: u32, c: u32| {
        let (b, c) = if mirrored { (c, b) } else { (b, c) };
        mesh.push_triangle([base + a, base + b, base + c], report);
    };
    match mode {
        Mode::TriangleStrip => {
            for (i, w) in indices.windows(3).enumerate() {
                if let [a, b, c] = *w {
                    // Every other strip triangle is reversed so all share the first one's orientation.
                    if i % 2 == 0 {
                        push(a, b, c)
                    } else {
                        push(a, c, b)
                    }
                }
            }
        }
        Mode::TriangleFan => {
            if let Some((&first, rest)) = indices.split_first() {
                for w in rest.windows(2) {
                    if let [b, c] = *w {
                        push(first, b, c);
                    }
                }
            }
        }
        _ => {
            for t in indices.chunks_exact(3) {
                if let [a, b, c] = *t {
                    push(a, b, c);
                }
            }
        }
    }
    Ok(had_normals)
}

/// The primitive's NORMAL data when present and well-formed with one normal per position.
fn reader_normals(
    primitive: &::gltf::Primitive,
    buffers: &[Vec<u8>],
    count: usize,
) -> Option<Vec<[f32; 3]>> {
    let accessor = primitive.get(&::gltf::Semantic::Normals)?;
    check_accessor(&accessor, buffers, &[DataType::F32], Dimensions::Vec3).ok()?;
    let reader = primitive.reader(|b| buffers.get(b.index()).map(Vec::as_slice));
    let normals: Vec<[f32; 3]> = reader.read_normals()?.collect();
    (normals.len() == count).then_some(normals)
}

/// Appends normals rotated into the world frame (by the inverse transpose of the linear part); returns
/// whether there were any.
fn append_normals(
    normals: Option<Vec<[f32; 3]>>,
    linear: &Matrix3<f64>,
    mesh: &mut RawMesh,
) -> bool {
    let (Some(normals), Some(inverse)) = (normals, linear.try_inverse()) else {
        return false;
    };
    let normal_matrix = inverse.transpose();
    mesh.normals.extend(normals.iter().map(|n| {
        let n = normal_matrix * Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2]));
        n.try_normalize(f64::MIN_POSITIVE)
            .unwrap_or_else(Vector3::zeros)
    }));
    true
}

/// Checks an accessor so that the `gltf` crate's reader cannot fail or panic on it: component type and shape
/// as the reader expects, at least one element, strides no smaller than an element, and every byte range
/// (including sparse index and value ranges) inside its buffer view and buffer.
fn check_accessor(
    accessor: &Accessor,
    buffers: &[Vec<u8>],
    types: &[DataType],
    dimensions: Dimensions,
) -> Result<(), String> {
    if !types.contains(&accessor.data_type()) || accessor.dimensions() != dimensions {
        return Err(format!(
            "type {:?} {:?}, expected {dimensions:?} of {types:?}",
            accessor.dimensions(),
            accessor.data_type()
        ));
    }
    if accessor.normalized() && accessor.data_type() == DataType::F32 {
        return Err("normalized float accessor".into());
    }
    let count = accessor.count();
    if count == 0 {
        return Err("no elements".into());
    }
    let element = accessor.size();
    let view_range =
        |view: ::gltf::buffer::View, offset: usize, n: usize, elem: usize| -> Result<(), String> {
            let stride = view.stride().unwrap_or(elem);
            if stride < elem {
                return Err(format!(
                    "byte stride {stride} is smaller than an element ({elem} bytes)"
                ));
            }
            let buffer_len = buffers.get(view.buffer().index()).map_or(0, Vec::len);
            let view_end = view.offset().checked_add(view.length());
            if view_end.is_none_or(|end| end > buffer_len) {
                return Err(format!(
                    "buffer view {} (bytes {}+{}) exceeds buffer {} of {buffer_len} bytes",
                    view.index(),
                    view.offset(),
                    view.length(),
                    view.buffer().index()
                ));
            }
            let end = n
                .checked_sub(1)
                .and_then(|k| k.checked_mul(stride))
                .and_then(|b| b.checked_add(elem))
                .and_then(|b| b.checked_add(offset));
            if end.is_none_or(|end| end > view.length()) {
                return Err(format!(
                    "{n} elements from byte {offset} exceed buffer view {} of {} bytes",
                    view.index(),
                    view.length()
                ));
            }
            Ok(())
        };
    match accessor.sparse() {
        None => {
            let view = accessor
                .view()
                .ok_or("no buffer view (compressed or zero-filled data is not supported)")?;
            view_range(view, accessor.offset(), count, element)?;
        }
        Some(sparse) => {
            if let Some(view) = accessor.view() {
                view_range(view, accessor.offset(), count, element)?;
            }
            let n = sparse.count();
            if n == 0 || n > count {
                return Err(format!("sparse count {n} for {count} elements"));
            }
            let indices = sparse.indices();
            view_range(
                indices.view(),
                indices.offset(),
                n,
                indices.index_type().size(),
            )?;
            let values = sparse.values();
            view_range(values.view(), values.offset(), n, element)?;
        }
    }
    Ok(())
}
