//! The size distribution of the procedural families, for the category priors in `models/*/category.toml`:
//! `cargo run --release --example category_extents [SHAPES]`. Per family, classic and broadened (the
//! datasets the installed VAEs learned), the mean and standard deviation of the "extent" the priors use:
//! the cube side that holds the shape at the training normalization, i.e. its largest bounding-box side
//! over [`NORMALIZED_EXTENT`], metres. Our own generators only (never the evaluation set).
use sdfest::synth::ShapeFamily;
use sdfest::synth::dataset::{broadened_shape, procedural_shape};
use sdfest::synth::mesh_sdf::NORMALIZED_EXTENT;

/// Seed of the drawn shapes (any seed draws from the same distribution).
const SEED: u64 = 0;

fn extent(mesh: &sdfest::mesh::TriangleMesh) -> f64 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for v in &mesh.vertices {
        for a in 0..3 {
            lo[a] = lo[a].min(v[a]);
            hi[a] = hi[a].max(v[a]);
        }
    }
    (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max) / NORMALIZED_EXTENT
}

fn main() {
    let shapes: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    println!("| family | dataset | shapes | extent mean (m) | extent std (m) | min | max |");
    println!("|---|---|---|---|---|---|---|");
    for family in ShapeFamily::ALL {
        for (name, broadened) in [("classic", false), ("broadened", true)] {
            let e: Vec<f64> = (0..shapes)
                .map(|i| {
                    let mesh = if broadened {
                        broadened_shape(family, SEED, i)
                    } else {
                        procedural_shape(family, SEED, i)
                    };
                    extent(&mesh)
                })
                .collect();
            let n = e.len() as f64;
            let mean = e.iter().sum::<f64>() / n;
            let std = (e.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
            let min = e.iter().copied().fold(f64::INFINITY, f64::min);
            let max = e.iter().copied().fold(0.0, f64::max);
            println!(
                "| {family:?} | {name} | {shapes} | {mean:.3} | {std:.3} | {min:.3} | {max:.3} |"
            );
        }
    }
}
