//! The fast VAE training step (`FastVae`) against burn autodiff on the same method §1.3 loss, against an
//! independent f64 reference (loss terms and central finite differences), and on bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use burn::prelude::Device;
use burn::tensor::{Int, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use sdfest::shape::checkpoint::{deterministic_state_dict, vae_keys};
use sdfest::shape::fast_vae::{L2_SMALL_WEIGHT, SMALL_SDF_THRESHOLD};
use sdfest::shape::vae::resize_taps;
use sdfest::shape::{
    ConvKernel, FastDecoder, FastVae, FastVaeError, SdfGrid, SdfVae, StateDict, VaeConfig,
    VaeLossTerms, VaeSample,
};

const KERNELS: [ConvKernel; 3] = [ConvKernel::Auto, ConvKernel::Avx2, ConvKernel::Portable];

/// One owned training sample.
struct Sample {
    target: SdfGrid,
    eps: [f32; 8],
    points: Vec<[f32; 3]>,
}

impl Sample {
    fn view(&self) -> VaeSample<'_> {
        VaeSample {
            target: &self.target,
            eps: self.eps,
            surface_points: &self.points,
        }
    }
}

fn views(batch: &[Sample]) -> Vec<VaeSample<'_>> {
    batch.iter().map(Sample::view).collect()
}

/// Sphere-like targets of different radii and centres, noise, and points near (and a few outside)
/// the surface and outside the grid.
fn batch(n: usize, seed: u64) -> Vec<Sample> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let r = 0.35 + 0.1 * i as f64;
            let c = [0.05 * i as f64, -0.03, 0.02];
            let target = SdfGrid::from_fn(64, |p| {
                ((p.x - c[0]).powi(2) + 2.0 * (p.y - c[1]).powi(2) + (p.z - c[2]).powi(2)).sqrt()
                    - r
            });
            let eps = std::array::from_fn(|_| rng.random_range(-2.0f32..2.0));
            let mut points: Vec<[f32; 3]> = (0..400)
                .map(|_| {
                    let d: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-3);
                    let rr = r + 0.045;
                    std::array::from_fn(|a| (c[a] + rr * d[a] / len) as f32)
                })
                .collect();
            // Outside the grid (cell index < 0 or > 62): no contribution.
            points.push([1.2, 0.0, 0.0]);
            points.push([0.0, -1.01, 0.3]);
            points.push([0.999_999, 0.0, 0.0]);
            Sample {
                target,
                eps,
                points,
            }
        })
        .collect()
}

/// A PyTorch-default-like random state dict: `U(−1/√fan_in, 1/√fan_in)` for weights and biases, times
/// `gain`.
fn random_state_dict(seed: u64, gain: f32) -> StateDict {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut dict = deterministic_state_dict(&VaeConfig::default()).unwrap();
    let mut fan_in = 1;
    for e in &mut dict.entries {
        if e.key.ends_with(".weight") {
            fan_in = e.shape[1..].iter().product::<usize>();
        }
        let b = gain / (fan_in as f32).sqrt();
        for v in &mut e.values {
            *v = rng.random_range(-b..b);
        }
    }
    dict
}

// ---------------------------------------------------------------------------------------------------------
// burn autodiff reference.

/// Loss terms `(10·L2_small + L2_large, L_pc, KLD)` and the gradient of the total with respect to every
/// state-dict entry (PyTorch layout), by burn autodiff. `L_pc` is a gather of the 8 corners.
fn burn_step(dict: &StateDict, batch: &[Sample], kld_weight: f32) -> ([f64; 3], Vec<Vec<f32>>) {
    let ad = Device::flex().autodiff();
    let vae = SdfVae::from_state_dict(dict, &VaeConfig::default(), &ad).unwrap();
    let b = batch.len();
    let vox = 64 * 64 * 64;
    let mut t = Vec::with_capacity(b * vox);
    let mut eps = Vec::new();
    for s in batch {
        t.extend_from_slice(s.target.values());
        eps.extend_from_slice(&s.eps);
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
    let target = Tensor::<5>::from_data(TensorData::new(t, [b, 1, 64, 64, 64]), &ad);
    let weight = Tensor::<5>::from_data(TensorData::new(weight, [b, 1, 64, 64, 64]), &ad);
    let eps = Tensor::<2>::from_data(TensorData::new(eps, [b, 8]), &ad);
    let out = vae.forward_with_noise(target.clone(), eps);
    let e = out.reconstruction.clone() - target;
    let l2 = (weight * e.clone() * e).sum();
    // Corner indices and weights of every point (padded with weight 0).
    let m = batch.iter().map(|s| s.points.len()).max().unwrap();
    let mut idx = vec![0i64; b * m * 8];
    let mut wts = vec![0.0f32; b * m * 8];
    for (bi, s) in batch.iter().enumerate() {
        for (pi, p) in s.points.iter().enumerate() {
            let q = nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            if let Some(smp) = s.target.sample_inside(&q) {
                for k in 0..8 {
                    idx[(bi * m + pi) * 8 + k] = smp.corners[k] as i64;
                    wts[(bi * m + pi) * 8 + k] = smp.weights[k] as f32;
                }
            }
        }
    }
    let idx = Tensor::<2, Int>::from_data(TensorData::new(idx, [b, m * 8]), &ad);
    let wts = Tensor::<2>::from_data(TensorData::new(wts, [b, m * 8]), &ad);
    let flat: Tensor<2> = out.reconstruction.reshape([b, vox]);
    let vals: Tensor<3> = (flat.gather(1, idx) * wts).reshape([b, m, 8]);
    let vals = vals.sum_dim(2);
    let pc = (vals.clone() * vals).sum();
    let kld = (out.log_var.clone().add_scalar(1.0) - out.mean.powi_scalar(2) - out.log_var.exp())
        .sum()
        .mul_scalar(-0.5);
    let loss = l2.clone() + pc.clone() + kld.clone().mul_scalar(kld_weight);
    let grads = loss.backward();
    let scalar = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap()[0] as f64;
    let terms = [scalar(l2), scalar(pc), scalar(kld)];

    let v1 = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap();
    let mut g = Vec::new();
    let conv = |c: &burn::nn::conv::Conv3d, g: &mut Vec<Vec<f32>>| {
        let w = c.weight.val().grad(&grads).unwrap().flatten::<1>(0, 4);
        g.push(v1(w));
        g.push(v1(c.bias.as_ref().unwrap().val().grad(&grads).unwrap()));
    };
    let linear = |l: &burn::nn::Linear, g: &mut Vec<Vec<f32>>| {
        // burn (in, out) → PyTorch (out, in).
        let w = l
            .weight
            .val()
            .grad(&grads)
            .unwrap()
            .transpose()
            .flatten::<1>(0, 1);
        g.push(v1(w));
        g.push(v1(l.bias.as_ref().unwrap().val().grad(&grads).unwrap()));
    };
    for c in &vae.encoder.features {
        conv(c, &mut g);
    }
    linear(&vae.encoder.linear_means, &mut g);
    linear(&vae.encoder.linear_log_var, &mut g);
    for l in &vae.decoder.fc_layers {
        linear(l, &mut g);
    }
    for c in &vae.decoder.conv_layers {
        conv(c, &mut g);
    }
    (terms, g)
}

/// Max over entries of `max|fast − burn| / max|burn|`, asserting each is at most `tol`.
fn compare_grads(fast: &StateDict, burn: &[Vec<f32>], tol: f32, what: &str) -> f32 {
    assert_eq!(fast.entries.len(), burn.len());
    let mut worst = 0.0f32;
    for (e, b) in fast.entries.iter().zip(burn) {
        assert_eq!(e.values.len(), b.len(), "{}", e.key);
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let diff = e
            .values
            .iter()
            .zip(b)
            .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        let rel = if scale > 0.0 { diff / scale } else { diff };
        assert!(
            rel <= tol,
            "{what}: gradient of {} differs by {rel} of its max |grad| {scale}",
            e.key
        );
        worst = worst.max(rel);
    }
    worst
}

fn check_against_burn(dict: &StateDict, batch: &[Sample], kld_weight: f32, what: &str) {
    let (bt, bg) = burn_step(dict, batch, kld_weight);
    for kernel in KERNELS {
        let vae = FastVae::from_state_dict(dict).unwrap().with_kernel(kernel);
        let (terms, grads) = vae.loss_and_gradients(&views(batch), kld_weight).unwrap();
        let l2 = L2_SMALL_WEIGHT * terms.l2_small + terms.l2_large;
        // burn sums half a million f32 values in f32 (~1e-4 relative; this loss matches the f64
        // reference to 1e-5, see below), so the loss terms are compared loosely here.
        assert!(
            (l2 - bt[0]).abs() <= 1e-3 * bt[0].abs().max(1.0),
            "{l2} vs {}",
            bt[0]
        );
        assert!(
            (terms.pc - bt[1]).abs() <= 1e-4 * bt[1].abs().max(1.0),
            "{} vs {}",
            terms.pc,
            bt[1]
        );
        assert!(
            (terms.kld - bt[2]).abs() <= 1e-4 * bt[2].abs().max(1.0),
            "{} vs {}",
            terms.kld,
            bt[2]
        );
        let want_total = l2 + terms.pc + kld_weight as f64 * terms.kld;
        assert!((terms.total - want_total).abs() <= 1e-9 * want_total.abs());
        // The gradient dict has exactly the parameter keys and shapes.
        let params = vae.to_state_dict();
        for (g, p) in grads.entries.iter().zip(&params.entries) {
            assert_eq!((&g.key, &g.shape), (&p.key, &p.shape));
        }
        let worst = compare_grads(&grads, &bg, 1e-3, what);
        println!("{what} {kernel:?}: worst gradient error {worst:.2e} of max |grad|");
    }
}

#[test]
fn gradients_match_burn_autodiff_random_weights() {
    let dict = random_state_dict(7, 1.5);
    check_against_burn(&dict, &batch(2, 11), 3.0, "random weights");
}

#[test]
fn gradients_match_burn_autodiff_spec_weights_warm_up() {
    let dict = deterministic_state_dict(&VaeConfig::default()).unwrap();
    check_against_burn(&dict, &batch(2, 12), 0.0, "deterministic weights");
}

// ---------------------------------------------------------------------------------------------------------
// Independent f64 reference: direct loops in PyTorch order (resize, then the 1×1 conv).

struct Ref {
    w: Vec<Vec<f64>>,
}

/// `(ci, n, n, n)` → `(co, m, m, m)` valid 3³ (or 1³) conv with `stride`, optional ReLU.
#[allow(clippy::too_many_arguments)]
fn conv_ref(
    input: &[f64],
    ci: usize,
    n: usize,
    w: &[f64],
    b: &[f64],
    k: usize,
    stride: usize,
    relu: bool,
) -> (Vec<f64>, usize) {
    let co = b.len();
    let m = (n - k) / stride + 1;
    let mut out = vec![0.0; co * m * m * m];
    for o in 0..co {
        let dst = &mut out[o * m * m * m..(o + 1) * m * m * m];
        dst.fill(b[o]);
        for i in 0..ci {
            let src = &input[i * n * n * n..(i + 1) * n * n * n];
            for dx in 0..k {
                for dy in 0..k {
                    for dz in 0..k {
                        let wv = w[(((o * ci + i) * k + dx) * k + dy) * k + dz];
                        for x in 0..m {
                            for y in 0..m {
                                let s = ((x * stride + dx) * n + y * stride + dy) * n + dz;
                                let d = (x * m + y) * m;
                                for z in 0..m {
                                    dst[d + z] += wv * src[s + z * stride];
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    if relu {
        for v in &mut out {
            *v = v.max(0.0);
        }
    }
    (out, m)
}

/// Trilinear resize (align_corners=False) of `(c, n, n, n)` to side `m`.
fn resize_ref(input: &[f64], c: usize, n: usize, m: usize) -> Vec<f64> {
    let taps = resize_taps(n, m);
    let mut out = vec![0.0; c * m * m * m];
    for ch in 0..c {
        for (x, tx) in taps.iter().enumerate() {
            for (y, ty) in taps.iter().enumerate() {
                for (z, tz) in taps.iter().enumerate() {
                    let mut v = 0.0;
                    for (ix, wx) in [(tx.i0, 1.0 - tx.lambda), (tx.i1, tx.lambda)] {
                        for (iy, wy) in [(ty.i0, 1.0 - ty.lambda), (ty.i1, ty.lambda)] {
                            for (iz, wz) in [(tz.i0, 1.0 - tz.lambda), (tz.i1, tz.lambda)] {
                                v += wx as f64
                                    * wy as f64
                                    * wz as f64
                                    * input[((ch * n + ix) * n + iy) * n + iz];
                            }
                        }
                    }
                    out[((ch * m + x) * m + y) * m + z] = v;
                }
            }
        }
    }
    out
}

fn linear_ref(x: &[f64], w: &[f64], b: &[f64], relu: bool) -> Vec<f64> {
    b.iter()
        .enumerate()
        .map(|(o, &bo)| {
            let v = bo + (0..x.len()).map(|i| w[o * x.len() + i] * x[i]).sum::<f64>();
            if relu { v.max(0.0) } else { v }
        })
        .collect()
}

impl Ref {
    fn new(dict: &StateDict) -> Self {
        Self {
            w: dict
                .entries
                .iter()
                .map(|e| e.values.iter().map(|&v| v as f64).collect())
                .collect(),
        }
    }

    /// The loss terms of one sample.
    fn loss(&self, s: &Sample, kld_weight: f64) -> VaeLossTerms {
        let w = &self.w;
        let t: Vec<f64> = s.target.values().iter().map(|&v| v as f64).collect();
        let (a, n) = conv_ref(&t, 1, 64, &w[0], &w[1], 3, 2, true);
        let (a, n) = conv_ref(&a, 4, n, &w[2], &w[3], 3, 2, true);
        let (f, _) = conv_ref(&a, 8, n, &w[4], &w[5], 3, 2, true);
        let mean = linear_ref(&f, &w[6], &w[7], false);
        let log_var = linear_ref(&f, &w[8], &w[9], false);
        let z: Vec<f64> = (0..8)
            .map(|i| mean[i] + (0.5 * log_var[i]).exp() * s.eps[i] as f64)
            .collect();
        let h = linear_ref(&z, &w[10], &w[11], true);
        let h = linear_ref(&h, &w[12], &w[13], true);
        let v = linear_ref(&h, &w[14], &w[15], true);
        let (v, n) = conv_ref(&v, 16, 8, &w[16], &w[17], 3, 1, true);
        let v = resize_ref(&v, 16, n, 16);
        let (v, n) = conv_ref(&v, 16, 16, &w[18], &w[19], 3, 1, true);
        let v = resize_ref(&v, 8, n, 32);
        let (v, n) = conv_ref(&v, 8, 32, &w[20], &w[21], 3, 1, true);
        let v = resize_ref(&v, 4, n, 64);
        let (recon, _) = conv_ref(&v, 4, 64, &w[22], &w[23], 1, 1, false);
        let (mut small, mut large) = (0.0, 0.0);
        for (&r, &tv) in recon.iter().zip(s.target.values()) {
            let e = r - tv as f64;
            if tv.abs() < SMALL_SDF_THRESHOLD {
                small += e * e;
            } else {
                large += e * e;
            }
        }
        // L_pc with the method §5.3 convention, written out.
        let mut pc = 0.0;
        for p in &s.points {
            let mut base = [0usize; 3];
            let mut fr = [0.0f64; 3];
            let mut inside = true;
            for a in 0..3 {
                let u = (p[a] as f64 + 1.0) * 63.0 / 2.0;
                let c = u.floor();
                if !(0.0..=62.0).contains(&c) {
                    inside = false;
                    break;
                }
                base[a] = c as usize;
                fr[a] = u - c;
            }
            if !inside {
                continue;
            }
            let mut val = 0.0;
            for (dx, wx) in [(0, 1.0 - fr[0]), (1, fr[0])] {
                for (dy, wy) in [(0, 1.0 - fr[1]), (1, fr[1])] {
                    for (dz, wz) in [(0, 1.0 - fr[2]), (1, fr[2])] {
                        let i = ((base[0] + dx) * 64 + base[1] + dy) * 64 + base[2] + dz;
                        val += wx * wy * wz * recon[i];
                    }
                }
            }
            pc += val * val;
        }
        let kld = -0.5
            * (0..8)
                .map(|i| 1.0 + log_var[i] - mean[i] * mean[i] - log_var[i].exp())
                .sum::<f64>();
        VaeLossTerms {
            l2_small: small,
            l2_large: large,
            pc,
            kld,
            total: 10.0 * small + large + pc + kld_weight * kld,
        }
    }
}

#[test]
fn loss_terms_match_direct_f64_evaluation() {
    let dict = random_state_dict(3, 1.5);
    let b = batch(2, 5);
    let r = Ref::new(&dict);
    let mut want = VaeLossTerms::default();
    for s in &b {
        let t = r.loss(s, 3.0);
        want.l2_small += t.l2_small;
        want.l2_large += t.l2_large;
        want.pc += t.pc;
        want.kld += t.kld;
        want.total += t.total;
    }
    assert!(want.l2_small > 0.0 && want.l2_large > 0.0 && want.pc > 0.0);
    for kernel in KERNELS {
        let vae = FastVae::from_state_dict(&dict).unwrap().with_kernel(kernel);
        let got = vae.loss(&views(&b), 3.0).unwrap();
        let (lg, _) = vae.loss_and_gradients(&views(&b), 3.0).unwrap();
        assert_eq!(got, lg);
        for (name, g, w) in [
            ("l2_small", got.l2_small, want.l2_small),
            ("l2_large", got.l2_large, want.l2_large),
            ("pc", got.pc, want.pc),
            ("kld", got.kld, want.kld),
            ("total", got.total, want.total),
        ] {
            assert!(
                (g - w).abs() <= 1e-5 * w.abs().max(1e-3),
                "{kernel:?} {name}: {g} vs f64 {w}"
            );
        }
    }
}

#[test]
fn gradients_match_f64_finite_differences() {
    // A single sample with every term active; central differences of the f64 reference loss.
    let dict = random_state_dict(21, 1.5);
    let b = batch(1, 22);
    let kld_weight = 3.0;
    let vae = FastVae::from_state_dict(&dict).unwrap();
    let (_, grads) = vae.loss_and_gradients(&views(&b), kld_weight).unwrap();
    let mut r = Ref::new(&dict);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut worst = 0.0f64;
    for (k, g) in grads.entries.iter().enumerate() {
        let scale = g.values.iter().fold(0.0f32, |m, v| m.max(v.abs())) as f64;
        assert!(scale > 0.0, "{} has no gradient", g.key);
        // The largest-gradient weight and one random weight with a sizeable gradient.
        let argmax = (0..g.values.len())
            .max_by(|&a, &c| g.values[a].abs().total_cmp(&g.values[c].abs()))
            .unwrap();
        let mut picks = vec![argmax];
        for _ in 0..200 {
            let j = rng.random_range(0..g.values.len());
            if g.values[j].abs() as f64 > 0.1 * scale && j != argmax {
                picks.push(j);
                break;
            }
        }
        for j in picks {
            let w0 = r.w[k][j];
            // The loss has ReLU kinks everywhere (millions of pre-activations move with any weight),
            // so the step must be tiny; f64 keeps the rounding noise (~1e-16·L/h) far below 1e-3.
            let h = 1e-6;
            r.w[k][j] = w0 + h;
            let lp = r.loss(&b[0], kld_weight as f64).total;
            r.w[k][j] = w0 - h;
            let lm = r.loss(&b[0], kld_weight as f64).total;
            r.w[k][j] = w0;
            let fd = (lp - lm) / (2.0 * h);
            let err = (fd - g.values[j] as f64).abs() / scale;
            assert!(
                err <= 1e-3,
                "{}[{j}]: analytic {} vs finite difference {fd} (max |grad| {scale})",
                g.key,
                g.values[j]
            );
            worst = worst.max(err);
        }
    }
    println!("finite differences: worst error {worst:.2e} of the tensor's max |grad|");
}

// ---------------------------------------------------------------------------------------------------------
// Forward against the reference, round trip, bad input.

#[test]
fn encoder_and_decoder_match_spec_vectors() {
    let dict = deterministic_state_dict(&VaeConfig::default()).unwrap();
    let vae = FastVae::from_state_dict(&dict).unwrap();
    let sphere = SdfGrid::from_fn(64, |p| p.coords.norm() - 0.5);
    let means = [
        0.15280245,
        -0.32430039,
        -0.3455357,
        0.19936954,
        0.78466618,
        0.80657108,
        0.2299763,
        -0.37217907,
    ];
    let log_var = [
        -0.29767452,
        -0.03955412,
        0.49175306,
        0.64936414,
        0.16778255,
        -0.53818784,
        -0.80615117,
        -0.42629993,
    ];
    // f32 sums of 5488 large features (the reference weights are ±0.3): a few 1e-5 from the f64 values.
    for kernel in KERNELS {
        let (m, lv) = vae.clone().with_kernel(kernel).encode(&sphere).unwrap();
        for i in 0..8 {
            assert!(
                (m[i] as f64 - means[i]).abs() < 5e-5,
                "{kernel:?} mean[{i}] {}",
                m[i]
            );
            assert!(
                (lv[i] as f64 - log_var[i]).abs() < 5e-5,
                "{kernel:?} lv[{i}] {}",
                lv[i]
            );
        }
    }
    let z = [-0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3];
    let grid = FastDecoder::from_state_dict(&dict, "decoder.")
        .unwrap()
        .forward(&z)
        .unwrap();
    assert!((grid.at(10, 20, 30) as f64 - 3.245238720431308).abs() < 1e-5);
    assert!((grid.at(32, 32, 32) as f64 - 1.3931354939628688).abs() < 1e-5);
    let sum: f64 = grid.values().iter().map(|&v| v as f64).sum();
    assert!((sum - 560292.5786310112).abs() < 0.5, "{sum}");
}

#[test]
fn state_dict_round_trip_is_exact() {
    for dict in [
        deterministic_state_dict(&VaeConfig::default()).unwrap(),
        random_state_dict(5, 1.0),
    ] {
        let vae = FastVae::from_state_dict(&dict).unwrap();
        assert_eq!(vae.to_state_dict(), dict);
        let keys: Vec<_> = vae
            .to_state_dict()
            .entries
            .into_iter()
            .map(|e| (e.key, e.shape))
            .collect();
        assert_eq!(keys, vae_keys(&VaeConfig::default()));
        // The trainer saves through the burn VAE: the same weights come back.
        let burn = SdfVae::from_state_dict(&dict, &VaeConfig::default(), &Device::flex()).unwrap();
        let fast_dec = FastDecoder::from_decoder(&burn.decoder).unwrap();
        let z = [0.1, -0.2, 0.3, 0.0, 0.5, -0.1, 0.2, 0.05];
        assert_eq!(
            fast_dec.forward(&z).unwrap(),
            vae.decoder().forward(&z).unwrap()
        );
    }
}

#[test]
fn bad_input_is_an_error() {
    let dict = random_state_dict(9, 1.0);
    let vae = FastVae::from_state_dict(&dict).unwrap();
    let good = batch(1, 3);
    assert!(matches!(
        vae.loss_and_gradients(&[], 0.0),
        Err(FastVaeError::EmptyBatch)
    ));
    let small = SdfGrid::from_fn(32, |p| p.coords.norm() - 0.5);
    let mut s = good[0].view();
    s.target = &small;
    let err = vae
        .loss_and_gradients(&[good[0].view(), s], 0.0)
        .unwrap_err();
    assert!(
        matches!(err, FastVaeError::Target { sample: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("32"), "{err}");
    let mut s = good[0].view();
    s.eps[3] = f32::NAN;
    assert!(matches!(
        vae.loss_and_gradients(&[s], 0.0),
        Err(FastVaeError::NonFiniteNoise {
            sample: 0,
            index: 3,
            ..
        })
    ));
    let mut pts = good[0].points.clone();
    pts[7][1] = f32::INFINITY;
    let mut s = good[0].view();
    s.surface_points = &pts;
    assert!(matches!(
        vae.loss(&[s], 0.0),
        Err(FastVaeError::NonFinitePoint {
            sample: 0,
            index: 7,
            ..
        })
    ));
    assert!(matches!(
        vae.loss_and_gradients(&[good[0].view()], f32::NAN),
        Err(FastVaeError::NonFiniteKldWeight(_))
    ));
    assert!(vae.encode(&small).is_err());

    // State dicts: missing key, wrong shape, non-finite value.
    let mut d = dict.clone();
    d.entries.remove(12);
    let err = FastVae::from_state_dict(&d).unwrap_err();
    assert!(
        err.to_string().contains("decoder._fc_layers.1.weight"),
        "{err}"
    );
    let mut d = dict.clone();
    d.entries[2].shape = vec![8, 4, 27];
    assert!(matches!(
        FastVae::from_state_dict(&d),
        Err(FastVaeError::StateDict { key, .. }) if key == "encoder._features.2.weight"
    ));
    let mut d = dict.clone();
    d.entries[20].values[5] = f32::NAN;
    assert!(FastVae::from_state_dict(&d).is_err());

    // Diverged weights give an error, not a panic or a NaN loss.
    let mut d = dict.clone();
    for e in &mut d.entries {
        for v in &mut e.values {
            *v *= 1e12;
        }
    }
    let huge = FastVae::from_state_dict(&d).unwrap();
    assert!(huge.loss_and_gradients(&[good[0].view()], 3.0).is_err());
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let dict = random_state_dict(4, 1.5);
    let b = batch(3, 8);
    let vae = FastVae::from_state_dict(&dict).unwrap();
    let (t1, g1) = vae.loss_and_gradients(&views(&b), 3.0).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (t2, g2) = pool.install(|| vae.loss_and_gradients(&views(&b), 3.0).unwrap());
    assert_eq!(t1, t2);
    assert_eq!(g1, g2);
}
