//! Generates a few instances of every procedural family, converts them to 64³ SDFs, and prints the time per
//! mesh. `cargo run --release --example shape_gallery [COUNT]`
use rand::SeedableRng;
use sdfest::synth::ShapeFamily;
use sdfest::synth::mesh_sdf::mesh_to_sdf;

fn main() {
    let count: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    for family in ShapeFamily::ALL {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut total = 0.0;
        let mut tris = 0;
        for _ in 0..count {
            let mesh = family.generate(&mut rng);
            tris += mesh.triangles.len();
            let t = std::time::Instant::now();
            match mesh_to_sdf(&mesh, 64) {
                Ok(_) => {}
                Err(e) => println!("{family}: {e}"),
            }
            total += t.elapsed().as_secs_f64();
        }
        println!(
            "{family}: {:.3} s per mesh (64³), {} triangles on average",
            total / count as f64,
            tris / count
        );
    }
}
