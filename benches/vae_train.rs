//! VAE training-step timings (criterion): the method §1.3 loss of a batch of 16 and its gradients with respect
//! to every weight, by [`FastVae`] (each conv kernel) and by burn autodiff (burn-flex) on the same batch.
//! `cargo bench --bench vae_train`. No optimizer step is timed (the trainer's Adam is the same for both).
//!
//! Weights: the method §3.6 deterministic VAE, and (fast only) a PyTorch-default-like random init. Batch:
//! 16 ellipsoid SDFs of different sizes and centres, fixed noise, 2500 surface points each (about what
//! the method §1.3 render gives).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)] // benches stop at the line that failed; criterion generates `main`

use std::time::Duration;

use burn::prelude::Device;
use burn::tensor::{Int, Tensor, TensorData};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use sdfest::shape::checkpoint::deterministic_state_dict;
use sdfest::shape::fast_vae::{L2_SMALL_WEIGHT, SMALL_SDF_THRESHOLD};
use sdfest::shape::{ConvKernel, FastVae, SdfGrid, SdfVae, StateDict, VaeConfig, VaeSample};

const BATCH: usize = 16;
const POINTS: usize = 2500;
const KLD_WEIGHT: f32 = 3.0;

struct Sample {
    target: SdfGrid,
    eps: [f32; 8],
    points: Vec<[f32; 3]>,
}

fn batch() -> Vec<Sample> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    (0..BATCH)
        .map(|i| {
            let r = 0.3 + 0.03 * i as f64;
            let cx = 0.01 * i as f64;
            let target = SdfGrid::from_fn(64, |p| {
                ((p.x - cx).powi(2) + 1.5 * p.y * p.y + p.z * p.z).sqrt() - r
            });
            let eps = std::array::from_fn(|k| ((i * 8 + k) as f32 * 0.37).sin());
            let points = (0..POINTS)
                .map(|_| {
                    let d: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-3);
                    let c = [cx, 0.0, 0.0];
                    std::array::from_fn(|a| (c[a] + (r + 0.045) * d[a] / len) as f32)
                })
                .collect();
            Sample {
                target,
                eps,
                points,
            }
        })
        .collect()
}

/// `U(−1/√fan_in, 1/√fan_in)` for every weight and bias (PyTorch's default init).
fn random_init() -> StateDict {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let mut dict = deterministic_state_dict(&VaeConfig::default()).unwrap();
    let mut fan_in = 1;
    for e in &mut dict.entries {
        if e.key.ends_with(".weight") {
            fan_in = e.shape[1..].iter().product::<usize>();
        }
        let b = 1.0 / (fan_in as f32).sqrt();
        for v in &mut e.values {
            *v = rng.random_range(-b..b);
        }
    }
    dict
}

fn fast_benches(c: &mut Criterion) {
    let data = batch();
    let samples: Vec<VaeSample<'_>> = data
        .iter()
        .map(|s| VaeSample {
            target: &s.target,
            eps: s.eps,
            surface_points: &s.points,
        })
        .collect();
    let spec = FastVae::from_state_dict(&deterministic_state_dict(&VaeConfig::default()).unwrap())
        .unwrap();
    let random = FastVae::from_state_dict(&random_init()).unwrap();

    let mut group = c.benchmark_group("vae_train");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(8));
    for (name, kernel) in [
        ("fast_b16", ConvKernel::Auto),
        ("fast_b16_avx2", ConvKernel::Avx2),
        ("fast_b16_portable", ConvKernel::Portable),
    ] {
        let vae = spec.clone().with_kernel(kernel);
        group.bench_function(name, |b| {
            b.iter(|| vae.loss_and_gradients(&samples, KLD_WEIGHT).unwrap())
        });
    }
    group.bench_function("fast_b16_random_init", |b| {
        b.iter(|| random.loss_and_gradients(&samples, KLD_WEIGHT).unwrap())
    });
    group.bench_function("fast_b16_state_dict_round_trip", |b| {
        b.iter(|| FastVae::from_state_dict(&spec.to_state_dict()).unwrap())
    });
    group.finish();
}

/// The same loss (L_pc as a gather of the 8 corners) and all gradients by burn autodiff.
fn burn_benches(c: &mut Criterion) {
    let data = batch();
    let ad = Device::flex().autodiff();
    let vae = SdfVae::deterministic(&VaeConfig::default(), &ad).unwrap();
    let vox = 64 * 64 * 64;
    let mut t = Vec::with_capacity(BATCH * vox);
    let mut eps = Vec::new();
    let mut idx = vec![0i64; BATCH * POINTS * 8];
    let mut wts = vec![0.0f32; BATCH * POINTS * 8];
    for (bi, s) in data.iter().enumerate() {
        t.extend_from_slice(s.target.values());
        eps.extend_from_slice(&s.eps);
        for (pi, p) in s.points.iter().enumerate() {
            let q = nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            if let Some(smp) = s.target.sample_inside(&q) {
                for k in 0..8 {
                    idx[(bi * POINTS + pi) * 8 + k] = smp.corners[k] as i64;
                    wts[(bi * POINTS + pi) * 8 + k] = smp.weights[k] as f32;
                }
            }
        }
    }
    let weight: Vec<f32> = t
        .iter()
        .map(|v| {
            if v.abs() < SMALL_SDF_THRESHOLD {
                L2_SMALL_WEIGHT as f32
            } else {
                1.0
            }
        })
        .collect();
    let target = Tensor::<5>::from_data(TensorData::new(t, [BATCH, 1, 64, 64, 64]), &ad);
    let weight = Tensor::<5>::from_data(TensorData::new(weight, [BATCH, 1, 64, 64, 64]), &ad);
    let eps = Tensor::<2>::from_data(TensorData::new(eps, [BATCH, 8]), &ad);
    let idx = Tensor::<2, Int>::from_data(TensorData::new(idx, [BATCH, POINTS * 8]), &ad);
    let wts = Tensor::<2>::from_data(TensorData::new(wts, [BATCH, POINTS * 8]), &ad);

    let mut group = c.benchmark_group("vae_train");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(20));
    group.bench_function("burn_autodiff_b16", |b| {
        b.iter(|| {
            let out = vae.forward_with_noise(target.clone(), eps.clone());
            let e = out.reconstruction.clone() - target.clone();
            let l2 = (weight.clone() * e.clone() * e).sum();
            let flat: Tensor<2> = out.reconstruction.reshape([BATCH, vox]);
            let vals: Tensor<3> =
                (flat.gather(1, idx.clone()) * wts.clone()).reshape([BATCH, POINTS, 8]);
            let vals = vals.sum_dim(2);
            let pc = (vals.clone() * vals).sum();
            let kld =
                (out.log_var.clone().add_scalar(1.0) - out.mean.powi_scalar(2) - out.log_var.exp())
                    .sum()
                    .mul_scalar(-0.5);
            let loss = l2 + pc + kld.mul_scalar(KLD_WEIGHT);
            loss.backward()
        })
    });
    group.finish();
}

criterion_group!(benches, fast_benches, burn_benches);
criterion_main!(benches);
