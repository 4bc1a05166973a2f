//! Evaluation timings (criterion): surface sampling, all point metrics and the diameter at the multi-view
//! evaluation size (20k × 20k points, method §8). `cargo bench --bench eval_metrics`.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)] // benches stop at the line that failed; criterion generates `main`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use sdfest::eval::metrics::{DistanceScale, PointMetrics, diameter};
use sdfest::eval::sample_surface;
use sdfest::eval::sampling::MULTIVIEW_SAMPLE_COUNT;
use sdfest::synth::ShapeFamily;

fn eval_benches(c: &mut Criterion) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let gt_mesh = ShapeFamily::Mug.generate(&mut rng);
    let rec_mesh = ShapeFamily::Mug.generate(&mut rng);
    let n = MULTIVIEW_SAMPLE_COUNT;
    let gt = sample_surface(&gt_mesh, n, 0).unwrap();
    let rec = sample_surface(&rec_mesh, n, 0).unwrap();

    c.bench_function("sample_surface 20k (mug)", |b| {
        b.iter(|| sample_surface(black_box(&gt_mesh), n, 1).unwrap())
    });
    c.bench_function("PointMetrics 20k x 20k (metric, 1 cm)", |b| {
        b.iter(|| {
            PointMetrics::compute(
                black_box(&gt),
                black_box(&rec),
                &[0.01],
                DistanceScale::Metric,
            )
            .unwrap()
        })
    });
    c.bench_function("PointMetrics 20k x 20k (normalized)", |b| {
        b.iter(|| {
            PointMetrics::compute(
                black_box(&gt),
                black_box(&rec),
                &[0.01],
                DistanceScale::GtDiameter,
            )
            .unwrap()
        })
    });
    c.bench_function("diameter 20k (mug)", |b| {
        b.iter(|| diameter(black_box(&gt)).unwrap())
    });
}

criterion_group!(benches, eval_benches);
criterion_main!(benches);
