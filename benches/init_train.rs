//! Initialization-network training-step timings (criterion): forward (training batch norm), the method §3.5
//! loss and the gradients of every weight for one batch, by the hand-written passes ([`FastInitNet`]) and
//! by burn autodiff (burn-flex) on the same weights and points; plus drawing one batch of method §3.4
//! synthetic views from the shipped mug VAE. `cargo bench --bench init_train`.
//!
//! Configurations: the widths the shipped models train with (backbone 64,64,64,64,512, head 256,128,128,
//! 256 points per set) and the SDFEst widths (128,128,128,128,1024 / 512,256,128) at the same points.
//! Batch 32. No optimizer step is timed (Adam is the same for both).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)] // benches stop at the line that failed; criterion generates `main`

use std::time::Duration;

use burn::prelude::Device;
use burn::tensor::{Tensor, TensorData};
use criterion::{Criterion, criterion_group, criterion_main};
use sdfest::geometry::So3Grid;
use sdfest::init::fast_net::{FastInitNet, InitTargets, deterministic_init_state_dict};
use sdfest::init::network::{InitNet, InitNetConfig};

const BATCH: usize = 32;
const POINTS: usize = 256;

fn configs() -> Vec<(&'static str, InitNetConfig)> {
    vec![
        (
            "shipped",
            InitNetConfig {
                backbone: vec![64, 64, 64, 64, 512],
                head: vec![256, 128, 128],
                ..InitNetConfig::default()
            },
        ),
        ("sdfest", InitNetConfig::default()),
    ]
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("init_train");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(6));
    let points: Vec<f32> = (0..BATCH * POINTS * 3)
        .map(|i| ((i as f32 * 0.754_877_7).fract() - 0.5) * 0.1)
        .collect();
    let targets = InitTargets {
        latent: vec![0.1; BATCH * 8],
        position: vec![0.01; BATCH * 3],
        scale: vec![0.05; BATCH],
        cell: (0..BATCH).map(|i| i * 17).collect(),
    };
    for (name, config) in configs() {
        let dict = deterministic_init_state_dict(&config);
        let mut fast = FastInitNet::from_state_dict(&config, &dict).unwrap();
        group.bench_function(format!("fast_step_{name}"), |b| {
            b.iter(|| {
                let (out, tape) = fast.forward(&points, BATCH, POINTS, true).unwrap();
                let (_, d) = fast.loss(&out, &targets).unwrap();
                fast.backward(&tape.unwrap(), &d)
            })
        });
        let ad = Device::flex().autodiff();
        let net = InitNet::from_state_dict(&config, &dict, &ad).unwrap();
        let g: Vec<f32> = (0..BATCH * config.outputs())
            .map(|i| (i as f32 * 0.5698).fract() - 0.5)
            .collect();
        group.bench_function(format!("burn_autodiff_step_{name}"), |b| {
            b.iter(|| {
                let x = Tensor::<3>::from_data(
                    TensorData::new(points.clone(), [BATCH, POINTS, 3]),
                    &ad,
                );
                let o = net.forward(x);
                let all = Tensor::cat(vec![o.latent, o.position, o.scale, o.logits], 1);
                let gt = Tensor::<2>::from_data(
                    TensorData::new(g.clone(), [BATCH, config.outputs()]),
                    &ad,
                );
                (all * gt).sum().backward()
            })
        });
    }
    let registry =
        sdfest::shape::registry::ModelRegistry::new(concat!(env!("CARGO_MANIFEST_DIR"), "/models"));
    let model = sdfest::map::models::CategoryModel::load(&registry, "mug").unwrap();
    let views = sdfest::train::init::category_views(&model.config);
    let grid = So3Grid::new(1).unwrap();
    let mut it = 0;
    group.bench_function("draw_32_views_mug", |b| {
        b.iter(|| {
            it += 1;
            sdfest::train::init::draw_views(&model.decoder, &views, &grid, 0, it, BATCH).unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
