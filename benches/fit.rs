//! One full optimization iteration of method §5.2 (decode + latent VJP + render + depth and SDF losses +
//! backward + Adam) for 1 and 10 views: 640×480, a mug-sized object (scale 0.07 m) at 0.5 m, with the mug
//! VAE of this repository; and the same iteration with our free-space term (a background 0.3 m behind the
//! object everywhere outside its mask) and the support terms (a plane just under it), measured in the same
//! run; and the plain iteration with the aspect variable held (method §5.9), for the aspect's cost.
//! `cargo bench --bench fit`
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)] // benches stop at the line that failed; criterion generates `main`
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use sdfest::fit::optimize::{FitSettings, FitState, FitView, Optimizer};
use sdfest::geometry::{PinholeCamera, Similarity};
use sdfest::render::render_depth;
use sdfest::shape::{FastDecoder, VaeConfig, load_vae_safetensors};

fn decoder() -> FastDecoder {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mug");
    let path =
        sdfest::shape::registry::latest_vae_weights(&root).expect("models/mug has VAE weights");
    let vae = load_vae_safetensors(&path, &VaeConfig::default(), &burn::prelude::Device::flex())
        .expect("weights load");
    FastDecoder::from_decoder(&vae.decoder).expect("mug decoder")
}

fn views(decoder: &FastDecoder, n: usize, object: &Similarity) -> Vec<FitView> {
    let sdf = decoder.forward(&[0.0; 8]).expect("decode");
    let camera = PinholeCamera::new(640, 480, 525.0, 525.0, 319.5, 239.5);
    (0..n)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / n as f64;
            let eye = Point3::new(0.5 * a.cos(), 0.5 * a.sin(), 0.1);
            let z = (Point3::origin() - eye).normalize();
            let x = z.cross(&Vector3::z()).normalize();
            let y = z.cross(&x);
            let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[
                x, y, z,
            ]));
            let world_from_camera = Isometry3::from_parts(
                Translation3::from(eye.coords),
                UnitQuaternion::from_rotation_matrix(&r),
            );
            let depth = render_depth(
                &sdf,
                &camera,
                &object.premultiply(&world_from_camera.inverse()),
                0.005,
            )
            .expect("render")
            .depth;
            FitView::new(camera, &world_from_camera, depth)
        })
        .collect()
}

/// The views with a free-space depth: a background `BACKGROUND_BEHIND_M` behind the object wherever the
/// object's depth is missing.
fn with_free_space(views: &[FitView]) -> Vec<FitView> {
    views
        .iter()
        .map(|v| {
            let mut free = v.depth.clone();
            for d in &mut free.data {
                *d = if *d > 0.0 {
                    0.0
                } else {
                    (0.5 + BACKGROUND_BEHIND_M) as f32
                };
            }
            v.clone().with_free_space(free)
        })
        .collect()
}

/// Distance of the free-space background behind the object, metres.
const BACKGROUND_BEHIND_M: f64 = 0.3;

fn bench(c: &mut Criterion) {
    let decoder = decoder();
    let truth = Similarity::new(
        Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_euler_angles(1.5, 0.0, 0.4),
        ),
        0.07,
    );
    let start = Similarity::new(
        Isometry3::from_parts(
            Translation3::new(0.005, -0.004, 0.003),
            UnitQuaternion::from_euler_angles(1.45, 0.05, 0.4),
        ),
        0.073,
    );
    let mut group = c.benchmark_group("fit_iteration");
    for n in [1usize, 10] {
        let views = views(&decoder, n, &truth);
        let initial = FitState::new(start, [0.05; 8]);
        let settings = FitSettings::default();
        group.bench_function(format!("{n}_views"), |b| {
            let mut optimizer =
                Optimizer::new(&decoder, &views, &initial, &settings).expect("optimizer");
            b.iter(|| optimizer.step().expect("step"))
        });
        // The same iteration with the aspect held (as before session 15), for its cost.
        let held = FitSettings {
            lr_aspect: 0.0,
            ..settings
        };
        group.bench_function(format!("{n}_views_aspect_held"), |b| {
            let mut optimizer =
                Optimizer::new(&decoder, &views, &initial, &held).expect("optimizer");
            b.iter(|| optimizer.step().expect("step"))
        });
        let free_views = with_free_space(&views);
        // World z is up here (the cameras orbit about it); the plane touches the mug's lowest point.
        let table = sdfest::segment::Plane {
            normal: Vector3::z(),
            offset: -0.06,
        };
        group.bench_function(format!("{n}_views_free_space_support"), |b| {
            let mut optimizer = Optimizer::new(&decoder, &free_views, &initial, &settings)
                .expect("optimizer")
                .with_support(table);
            b.iter(|| optimizer.step().expect("step"))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
