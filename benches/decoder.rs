//! Decoder timings (criterion): the burn-flex reference and the hand-written [`FastDecoder`] (exact, and
//! linearized as the fit uses it), plus a batch-16
//! VAE training step on burn autodiff. `cargo bench --bench decoder`; the PyTorch baseline for the same
//! work is `benches/torch_decoder.py`. Weights: the method §3.6 deterministic VAE; latent: the method §3.6 z.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)] // benches stop at the line that failed; criterion generates `main`

use std::time::Duration;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::Device;
use burn::tensor::{Tensor, TensorData};
use criterion::{Criterion, criterion_group, criterion_main};
use sdfest::shape::{ConvKernel, FastDecoder, SdfDecoder, SdfGrid, SdfVae, VaeConfig};

const Z: [f32; 8] = [-0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3];
const BATCH: usize = 16;
/// method §1.3 loss weights and threshold.
const L2_SMALL_WEIGHT: f32 = 10.0;
const KLD_WEIGHT: f32 = 3.0;
const SMALL_THRESHOLD: f32 = 0.1;
const LEARNING_RATE: f64 = 1e-3;

/// A fixed output gradient (what a depth loss would send back), deterministic.
fn grad_sdf() -> Vec<f32> {
    (0..64 * 64 * 64)
        .map(|i| ((i as f32) * 0.618_034).fract() - 0.5)
        .collect()
}

fn decoder_benches(c: &mut Criterion) {
    let config = VaeConfig::default();
    let device = Device::flex();
    let decoder = SdfDecoder::deterministic(&config, &device).unwrap();
    let fast = FastDecoder::from_decoder(&decoder).unwrap();
    let g = grad_sdf();

    let mut group = c.benchmark_group("decoder");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4));

    group.bench_function("burn_forward", |b| {
        b.iter(|| decoder.decode(&Z, &device).unwrap())
    });

    let ad = Device::flex().autodiff();
    // Weights frozen: only the latent needs a gradient.
    let decoder_ad = decoder.clone().to_device(&ad).no_grad();
    let g_t = Tensor::<5>::from_data(TensorData::new(g.clone(), [1, 1, 64, 64, 64]), &ad);
    group.bench_function("burn_forward_backward_latent", |b| {
        b.iter(|| {
            let z = Tensor::<2>::from_data(TensorData::new(Z.to_vec(), [1, 8]), &ad).require_grad();
            let out = decoder_ad.forward(z.clone());
            let grads = (out * g_t.clone()).sum().backward();
            z.grad(&grads).unwrap().into_data()
        })
    });

    group.bench_function("fast_forward", |b| b.iter(|| fast.forward(&Z).unwrap()));
    group.bench_function("fast_forward_vjp", |b| {
        b.iter(|| {
            let (grid, tape) = fast.forward_with_tape(&Z).unwrap();
            (grid, fast.backward(&tape, &g).unwrap())
        })
    });
    // The fit's linearized decoder: one linearization (exact pass + 8 tangent passes) per 10 shape
    // iterations, and in between a decode and a latent VJP by the expansion.
    let (_, lin) = fast.linearize(&Z).unwrap();
    let mut z_near = Z;
    z_near[0] += 1e-2;
    group.bench_function("fast_linearize", |b| b.iter(|| fast.linearize(&Z).unwrap()));
    group.bench_function("fast_linearized_decode_vjp", |b| {
        b.iter(|| {
            let grid = fast.decode_linearized(&lin, &z_near).unwrap();
            (grid, fast.backward_linearized(&lin, &g).unwrap())
        })
    });
    let fast_avx2 = fast.clone().with_kernel(ConvKernel::Avx2);
    group.bench_function("fast_forward_vjp_avx2", |b| {
        b.iter(|| {
            let (grid, tape) = fast_avx2.forward_with_tape(&Z).unwrap();
            (grid, fast_avx2.backward(&tape, &g).unwrap())
        })
    });
    group.finish();
}

/// Batch-16 training targets: spheres of different radii and centres.
fn targets(device: &Device) -> Tensor<5> {
    let mut values = Vec::with_capacity(BATCH * 64 * 64 * 64);
    for i in 0..BATCH {
        let r = 0.3 + 0.03 * i as f64;
        let cx = 0.01 * i as f64;
        let g = SdfGrid::from_fn(64, |p| {
            ((p.x - cx).powi(2) + p.y * p.y + p.z * p.z).sqrt() - r
        });
        values.extend_from_slice(g.values());
    }
    Tensor::from_data(TensorData::new(values, [BATCH, 1, 64, 64, 64]), device)
}

fn training_benches(c: &mut Criterion) {
    let config = VaeConfig::default();
    let ad = Device::flex().autodiff();
    let target = targets(&ad);
    // 10 where |target| < 0.1 (L2_small), 1 elsewhere (L2_large).
    let weight = target
        .clone()
        .abs()
        .lower_elem(SMALL_THRESHOLD)
        .float()
        .mul_scalar(L2_SMALL_WEIGHT - 1.0)
        .add_scalar(1.0);
    let eps = Tensor::<2>::from_data(
        TensorData::new(
            (0..BATCH * 8)
                .map(|i| ((i as f32) * 0.37).sin())
                .collect::<Vec<f32>>(),
            [BATCH, 8],
        ),
        &ad,
    );
    let mut vae = Some(SdfVae::deterministic(&config, &ad).unwrap());
    let mut optim = AdamConfig::new().init();

    let mut group = c.benchmark_group("vae");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(15));
    group.bench_function("burn_train_step_b16", |b| {
        b.iter(|| {
            let model = vae.take().unwrap();
            let out = model.forward_with_noise(target.clone(), eps.clone());
            let e = out.reconstruction - target.clone();
            let recon = (weight.clone() * e.clone() * e).sum();
            let kld =
                (out.log_var.clone().add_scalar(1.0) - out.mean.powi_scalar(2) - out.log_var.exp())
                    .sum()
                    .mul_scalar(-0.5);
            let loss = recon + kld.mul_scalar(KLD_WEIGHT);
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            vae = Some(optim.step(LEARNING_RATE, model, grads));
        })
    });
    group.finish();
}

criterion_group!(benches, decoder_benches, training_benches);
criterion_main!(benches);
