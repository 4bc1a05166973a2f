//! Renderer and loss timings for one view: 640×480, a mug-sized object (scale 0.07 m) at 0.5 m, 64³ SDF.
//!
//! `CARGO_TARGET_DIR=/work/main/target cargo bench --bench render -- --quick`
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)] // benches stop at the line that failed; criterion generates `main`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use sdfest::fit::{depth_loss, sdf_loss};
use sdfest::geometry::{PinholeCamera, Similarity};
use sdfest::io::backproject_depth;
use sdfest::render::{RenderOptions, render_depth};
use sdfest::shape::SdfGrid;

const THRESHOLD: f64 = 0.005;

struct Scene {
    sdf: SdfGrid,
    camera: PinholeCamera,
    pose: Similarity,
    observed: sdfest::io::DepthImage,
    points: Vec<Point3<f64>>,
}

fn scene() -> Scene {
    // A slightly bumpy sphere filling most of the cube, like a decoded shape.
    let sdf = SdfGrid::from_fn(64, |p| {
        p.coords.norm() - 0.65 - 0.03 * (5.0 * p.x).sin() * (5.0 * p.y).sin()
    });
    let camera = PinholeCamera::new(640, 480, 525.0, 525.0, 319.5, 239.5);
    let q = UnitQuaternion::from_euler_angles(0.4, -0.3, 0.2);
    let pose = Similarity::new(
        Isometry3::from_parts(Translation3::new(0.03, -0.02, 0.5), q),
        0.07,
    );
    // The "observation": the same shape 5 mm off.
    let mut observed_pose = pose;
    observed_pose.isometry.translation.vector.x += 0.005;
    let observed = render_depth(&sdf, &camera, &observed_pose, THRESHOLD)
        .unwrap()
        .depth;
    let points = backproject_depth(&camera, &observed, |_, _| true);
    Scene {
        sdf,
        camera,
        pose,
        observed,
        points,
    }
}

fn bench(c: &mut Criterion) {
    let s = scene();
    let rendering = render_depth(&s.sdf, &s.camera, &s.pose, THRESHOLD).unwrap();
    let steps: u64 = rendering.hits().iter().map(|h| h.steps as u64).sum();
    eprintln!(
        "scene: traced {} pixels, {} SDF evaluations, {} hits ({:.1} steps per hit), {} observed points",
        rendering.traced.map_or(0, |b| b.pixel_count()),
        rendering.sdf_evaluations,
        rendering.hits().len(),
        steps as f64 / rendering.hits().len() as f64,
        s.points.len()
    );
    let options = RenderOptions::default();
    c.bench_function("render forward", |b| {
        b.iter(|| render_depth(black_box(&s.sdf), &s.camera, &s.pose, THRESHOLD).unwrap())
    });
    c.bench_function("render forward + depth loss + backward", |b| {
        b.iter(|| {
            let r = render_depth(black_box(&s.sdf), &s.camera, &s.pose, THRESHOLD).unwrap();
            let loss = depth_loss(&r, &s.observed).unwrap();
            r.backward(&s.sdf, &s.camera, &s.pose, &loss.grad_depth, &options)
                .unwrap()
        })
    });
    let mut buffer = vec![0.0f32; s.sdf.values().len()];
    c.bench_function(
        "render forward + depth loss + accumulate_backward (reused buffer)",
        |b| {
            b.iter(|| {
                let r = render_depth(black_box(&s.sdf), &s.camera, &s.pose, THRESHOLD).unwrap();
                let loss = depth_loss(&r, &s.observed).unwrap();
                r.accumulate_backward(
                    &s.sdf,
                    &s.camera,
                    &s.pose,
                    &loss.grad_depth,
                    &options,
                    &mut buffer,
                )
                .unwrap()
            })
        },
    );
    let loss = depth_loss(&rendering, &s.observed).unwrap();
    c.bench_function("render backward only", |b| {
        b.iter(|| {
            rendering
                .backward(
                    &s.sdf,
                    &s.camera,
                    &s.pose,
                    black_box(&loss.grad_depth),
                    &options,
                )
                .unwrap()
        })
    });
    c.bench_function("depth loss", |b| {
        b.iter(|| depth_loss(black_box(&rendering), &s.observed).unwrap())
    });
    c.bench_function("sdf loss with gradients", |b| {
        b.iter(|| sdf_loss(black_box(&s.sdf), &s.points, &s.pose).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
