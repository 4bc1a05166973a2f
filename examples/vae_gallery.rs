//! Renders shapes decoded by a category's VAE (the mean latent and random latents from the prior) to
//! `docs/<category>_vae.png`: `cargo run --release --example vae_gallery -- mug`
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use sdfest::geometry::PinholeCamera;
use sdfest::synth::raycast::RayScene;

const CELL: u32 = 160;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let category = std::env::args().nth(1).unwrap_or_else(|| "mug".into());
    let dir = std::path::Path::new("models").join(&category);
    let weights = sdfest::shape::registry::latest_vae_weights(&dir).ok_or("no VAE weights")?;
    let vae = sdfest::shape::load_vae_safetensors(
        &weights,
        &sdfest::shape::VaeConfig::default(),
        &burn::prelude::Device::flex(),
    )?;
    let decoder = sdfest::shape::FastDecoder::from_decoder(&vae.decoder)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut latents = vec![[0.0f32; 8]];
    for _ in 0..5 {
        latents.push(std::array::from_fn(|_| {
            let (u1, u2): (f64, f64) = (
                rand::Rng::random_range(&mut rng, 1e-9..1.0),
                rand::Rng::random(&mut rng),
            );
            ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
        }));
    }
    let mut img = image::RgbImage::from_pixel(
        CELL * latents.len() as u32,
        CELL,
        image::Rgb([255, 255, 255]),
    );
    let cam = PinholeCamera::new(
        CELL,
        CELL,
        200.0,
        200.0,
        CELL as f64 / 2.0 - 0.5,
        CELL as f64 / 2.0 - 0.5,
    );
    for (k, z) in latents.iter().enumerate() {
        let sdf = decoder.forward(z)?;
        let mesh = sdfest::mesh::extract_surface(&sdf, 0.0, 1.0)?;
        let mut scene = RayScene::new();
        scene.add(&mesh, 1, [0.8, 0.5, 0.3])?;
        let eye = Point3::new(1.6, 1.4, 2.2);
        let zf = (Point3::origin() - eye).normalize();
        let x = zf.cross(&Vector3::y()).normalize();
        let y = zf.cross(&x);
        let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, zf]));
        let pose = Isometry3::from_parts(
            Translation3::from(eye.coords),
            UnitQuaternion::from_rotation_matrix(&r),
        );
        let light = (pose.rotation * Vector3::new(0.3, -0.5, -1.0)).normalize();
        for (i, h) in scene.render(&cam, &pose).iter().enumerate() {
            if let Some(h) = h {
                let s = 0.25 + 0.75 * h.normal.dot(&light).max(0.0);
                img.put_pixel(
                    k as u32 * CELL + i as u32 % CELL,
                    i as u32 / CELL,
                    image::Rgb([(200.0 * s) as u8, (140.0 * s) as u8, (90.0 * s) as u8]),
                );
            }
        }
    }
    let out = format!("docs/{category}_vae.png");
    img.save(&out)?;
    println!(
        "wrote {out} (mean latent first, then 5 samples from the prior; weights {})",
        weights.display()
    );
    Ok(())
}
