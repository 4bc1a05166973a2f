//! Cost and fidelity of the export's convex decomposition for other VHACD parameters, on meshes of a run
//! folder: `cargo run --release --example vhacd_cost -- RUN_DIR/objects`. Prints, per setting, the time per
//! mesh, how much the hulls' summed volume exceeds the mesh's, and the 99th percentile of how far the mesh's
//! vertices lie outside every hull (what the simulator's shape leaves out; the largest face-plane distance,
//! a lower bound of the distance), millimetres. A mesh where VHACD fell back to the convex hull is marked.
use sdfest::export::physics::{collision_shape_with, mass_properties, vhacd_parameters};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args()
        .nth(1)
        .ok_or("usage: vhacd_cost OBJECTS_DIR")?;
    let mut meshes = Vec::new();
    for entry in std::fs::read_dir(&dir)? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "obj") {
            meshes.push((path.clone(), sdfest::mesh::io::load_mesh(&path)?));
        }
    }
    meshes.sort_by(|a, b| a.0.cmp(&b.0));
    // The mesh's own convex hull and its voxels at VHACD's resolution, for comparison: their volume
    // excess says how convex the object is and how tight VHACD's pieces could be at best.
    let hull_volume = |mesh: &sdfest::mesh::TriangleMesh| {
        sdfest::export::physics::convex_hull(mesh)
            .and_then(|h| mass_properties(&h, 1.0))
            .map(|m| m.volume_m3)
    };
    println!("{}", excess_line("convex hull", &meshes, &hull_volume));
    println!(
        "{}",
        excess_line(
            "voxels (shipped)",
            &meshes,
            &sdfest::export::physics::voxelized_volume_m3
        )
    );
    let mut line = format!("{:>20}:", "shipped rule");
    for (path, mesh) in &meshes {
        let t = std::time::Instant::now();
        let shape = sdfest::export::physics::collision_shape(mesh);
        let s = t.elapsed().as_secs_f64();
        let name = stem(path);
        line += &match shape {
            Some(shape) => format!("  {name} {s:.3} s {}", shape.method),
            None => format!("  {name} (no collision shape)"),
        };
    }
    println!("{line}");
    let base = vhacd_parameters();
    for (label, resolution, plane, hull) in [
        (
            "shipped",
            base.resolution,
            base.plane_downsampling,
            base.convex_hull_downsampling,
        ),
        ("plane 8", base.resolution, 8, base.convex_hull_downsampling),
        (
            "plane 16",
            base.resolution,
            16,
            base.convex_hull_downsampling,
        ),
        ("hull 8", base.resolution, base.plane_downsampling, 8),
        (
            "resolution 48",
            48,
            base.plane_downsampling,
            base.convex_hull_downsampling,
        ),
    ] {
        let params = parry3d::transformation::vhacd::VHACDParameters {
            resolution,
            plane_downsampling: plane,
            convex_hull_downsampling: hull,
            ..base
        };
        let mut line = format!("{label:>20}:");
        for (path, mesh) in &meshes {
            let t = std::time::Instant::now();
            let Some(shape) = collision_shape_with(mesh, &params) else {
                line += "  (no collision shape)";
                continue;
            };
            let s = t.elapsed().as_secs_f64();
            let hulls: f64 = shape
                .pieces
                .iter()
                .filter_map(|p| mass_properties(p, 1.0))
                .map(|m| m.volume_m3)
                .sum();
            let volume = mass_properties(mesh, 1.0).map_or(f64::NAN, |m| m.volume_m3);
            let mut outside: Vec<f64> = mesh
                .vertices
                .iter()
                .step_by(7)
                .map(|v| {
                    shape
                        .pieces
                        .iter()
                        .map(|piece| outside_distance(piece, v))
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            outside.sort_by(f64::total_cmp);
            let p99 = outside
                .get(outside.len().saturating_sub(1) * 99 / 100)
                .map_or(0.0, |d| d.max(0.0) * 1e3);
            let name = stem(path);
            line += &format!(
                "  {name} {:.3} s {:+.0} % out {:.1} mm ({} pieces, {})",
                s,
                100.0 * (hulls / volume - 1.0),
                p99,
                shape.pieces.len(),
                shape.method
            );
        }
        println!("{line}");
    }
    Ok(())
}

/// How far `p` lies outside the convex, outward-oriented `piece` (≤ 0 inside), metres: the largest signed
/// distance to its face planes.
fn outside_distance(piece: &sdfest::mesh::TriangleMesh, p: &nalgebra::Point3<f64>) -> f64 {
    piece
        .triangles
        .iter()
        .filter_map(|t| {
            let [a, b, c] = t.map(|i| piece.vertices[i as usize]);
            let n = (b - a).cross(&(c - a)).try_normalize(1e-15)?;
            Some(n.dot(&(p - a)))
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

/// The file name of `path` without its extension.
fn stem(path: &std::path::Path) -> String {
    path.file_stem()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default()
}

/// One line of per-mesh times and volume excesses (%) of `volume` (m³) over each mesh's own volume.
fn excess_line(
    label: &str,
    meshes: &[(std::path::PathBuf, sdfest::mesh::TriangleMesh)],
    volume: &dyn Fn(&sdfest::mesh::TriangleMesh) -> Option<f64>,
) -> String {
    let mut line = format!("{label:>20}:");
    for (path, mesh) in meshes {
        let t = std::time::Instant::now();
        let v = volume(mesh);
        let s = t.elapsed().as_secs_f64();
        let excess = match (v, mass_properties(mesh, 1.0)) {
            (Some(v), Some(m)) => 100.0 * (v / m.volume_m3 - 1.0),
            _ => f64::NAN,
        };
        line += &format!("  {} {s:.3} s {excess:+.0} %", stem(path));
    }
    line
}
