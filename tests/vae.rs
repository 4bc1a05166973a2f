//! The SDFEst VAE against method §3.6: deterministic weights, PyTorch checkpoints, our own weight files,
//! and the hand-written fast decoder against the burn reference.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use burn::module::Module;
use burn::prelude::Device;
use burn::tensor::{Tensor, TensorData};
use sdfest::shape::checkpoint::deterministic_state_dict;
use sdfest::shape::{
    CheckpointError, SdfDecoder, SdfGrid, SdfVae, VaeConfig, load_decoder_safetensors,
    load_pytorch_decoder, load_pytorch_vae, load_vae_safetensors, save_safetensors,
};

const DETERMINISTIC_VAE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/reference/checkpoints/deterministic_vae.pt"
);
const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures");

/// method §3.6 decoder input.
const Z: [f32; 8] = [-0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3];

fn device() -> Device {
    Device::flex()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1.0)
}

/// method §3.6 decoder vectors (float64 reference values; float32 tolerances).
fn check_spec_decoder(grid: &SdfGrid) {
    let voxels = [
        ([0, 0, 0], 6.291334882656232),
        ([10, 20, 30], 3.245238720431308),
        ([32, 32, 32], 1.3931354939628688),
        ([63, 63, 63], 1.8641303328401444),
        ([5, 40, 17], 1.4395240568367418),
        ([63, 0, 31], 3.6566970882951866),
    ];
    for ([x, y, z], v) in voxels {
        let got = grid.at(x, y, z) as f64;
        assert!(
            close(got, v, 2e-6),
            "sdf[{x},{y},{z}] = {got}, reference {v}"
        );
    }
    let vals = grid.values();
    let sum: f64 = vals.iter().map(|&v| v as f64).sum();
    let min = vals.iter().copied().fold(f32::INFINITY, f32::min) as f64;
    let max = vals.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    assert!((sum - 560292.5786310112).abs() < 0.5, "sum {sum}");
    assert!(close(sum / vals.len() as f64, 2.1373465676536987, 1e-6));
    assert!(close(min, 0.47651329245623175, 2e-6), "min {min}");
    assert!(close(max, 6.291334882656232, 2e-6), "max {max}");
}

/// Max relative difference `|a−b| / max(|b|, 1)` over all voxels is at most `rel`.
fn assert_grids_close(a: &SdfGrid, b: &SdfGrid, rel: f32) {
    assert_eq!(a.resolution(), b.resolution());
    let worst = a
        .values()
        .iter()
        .zip(b.values())
        .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
        .fold(0.0f32, f32::max);
    assert!(worst <= rel, "grids differ by {worst} (relative)");
}

/// All parameters of a VAE in state-dict order, burn layout.
fn params(vae: &SdfVae) -> Vec<Vec<f32>> {
    let mut out = Vec::new();
    for c in &vae.encoder.features {
        out.push(c.weight.val().into_data().try_to_vec::<f32>().unwrap());
        out.push(
            c.bias
                .as_ref()
                .unwrap()
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
        );
    }
    for l in [&vae.encoder.linear_means, &vae.encoder.linear_log_var]
        .into_iter()
        .chain(&vae.decoder.fc_layers)
    {
        out.push(l.weight.val().into_data().try_to_vec::<f32>().unwrap());
        out.push(
            l.bias
                .as_ref()
                .unwrap()
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
        );
    }
    for c in &vae.decoder.conv_layers {
        out.push(c.weight.val().into_data().try_to_vec::<f32>().unwrap());
        out.push(
            c.bias
                .as_ref()
                .unwrap()
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
        );
    }
    out
}

#[test]
fn deterministic_decoder_matches_spec() {
    let dec = SdfDecoder::deterministic(&VaeConfig::default(), &device()).unwrap();
    let grid = dec.decode(&Z, &device()).unwrap();
    check_spec_decoder(&grid);
}

/// method §3.6 encoder input: the sphere SDF `|p| − 0.5` on `linspace(-1,1,64)³`.
fn sphere() -> Tensor<5> {
    let g = SdfGrid::from_fn(64, |p| p.coords.norm() - 0.5);
    Tensor::from_data(
        TensorData::new(g.values().to_vec(), [1, 1, 64, 64, 64]),
        &device(),
    )
}

fn check_spec_encoder(vae: &SdfVae) {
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
    let (m, lv) = vae.encoder.forward(sphere());
    let m = m.into_data().try_to_vec::<f32>().unwrap();
    let lv = lv.into_data().try_to_vec::<f32>().unwrap();
    for i in 0..8 {
        assert!(
            (m[i] as f64 - means[i]).abs() < 2e-5,
            "mean[{i}] = {}, reference {}",
            m[i],
            means[i]
        );
        assert!(
            (lv[i] as f64 - log_var[i]).abs() < 2e-5,
            "log_var[{i}] = {}, reference {}",
            lv[i],
            log_var[i]
        );
    }
}

#[test]
fn deterministic_encoder_matches_spec() {
    let vae = SdfVae::deterministic(&VaeConfig::default(), &device()).unwrap();
    check_spec_encoder(&vae);
}

#[test]
fn pytorch_checkpoint_reproduces_spec_vectors() {
    let vae = load_pytorch_vae(DETERMINISTIC_VAE, &VaeConfig::default(), &device()).unwrap();
    check_spec_encoder(&vae);
    check_spec_decoder(&vae.decoder.decode(&Z, &device()).unwrap());
}

#[test]
fn pytorch_checkpoint_equals_the_rust_weight_rule() {
    // Every parameter loaded through PytorchStore (with key remapping and Linear transposes) equals the
    // method §3.6 rule built in memory.
    let config = VaeConfig::default();
    let loaded = load_pytorch_vae(DETERMINISTIC_VAE, &config, &device()).unwrap();
    let built = SdfVae::deterministic(&config, &device()).unwrap();
    let (a, b) = (params(&loaded), params(&built));
    assert_eq!(a.len(), 24);
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(x.len(), y.len(), "param {i}");
        let max = x
            .iter()
            .zip(y)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0f32, f32::max);
        assert!(max <= 1e-7, "param {i} differs by {max}");
    }
    assert_eq!(loaded.num_params(), 522_567);
    assert_eq!(loaded.decoder.num_params(), 430_287);
}

#[test]
fn decoder_only_load_from_full_vae_file() {
    let dec = load_pytorch_decoder(DETERMINISTIC_VAE, &VaeConfig::default(), &device()).unwrap();
    check_spec_decoder(&dec.decode(&Z, &device()).unwrap());
}

#[test]
fn missing_key_is_a_clear_error() {
    let path = format!("{FIXTURES}/missing_key.pt");
    let err = load_pytorch_decoder(&path, &VaeConfig::default(), &device()).unwrap_err();
    assert!(
        matches!(&err, CheckpointError::MissingKey { key, .. } if key == "decoder._fc_layers.0.bias"),
        "{err}"
    );
    assert!(
        err.to_string().contains("decoder._fc_layers.0.bias")
            && err.to_string().contains("missing_key.pt")
    );
    // The full-VAE loader names the first missing encoder key.
    let err = load_pytorch_vae(&path, &VaeConfig::default(), &device()).unwrap_err();
    assert!(
        matches!(&err, CheckpointError::MissingKey { key, .. } if key == "encoder._features.0.weight"),
        "{err}"
    );
}

#[test]
fn wrong_shape_is_a_clear_error() {
    let path = format!("{FIXTURES}/wrong_shape.pt");
    let err = load_pytorch_decoder(&path, &VaeConfig::default(), &device()).unwrap_err();
    match &err {
        CheckpointError::WrongShape {
            key,
            expected,
            found,
            ..
        } => {
            assert_eq!(key, "decoder._fc_layers.0.weight");
            assert_eq!(expected, &vec![20, 8]);
            assert_eq!(found, &vec![20, 9]);
        }
        other => panic!("unexpected error {other}"),
    }
    assert!(err.to_string().contains("decoder._fc_layers.0.weight"));
}

#[test]
fn unreadable_file_is_an_error() {
    let err = load_pytorch_vae(
        format!("{FIXTURES}/does_not_exist.pt"),
        &VaeConfig::default(),
        &device(),
    )
    .unwrap_err();
    assert!(matches!(err, CheckpointError::Read { .. }), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.pt");
    std::fs::write(&junk, b"not a checkpoint").unwrap();
    let err = load_pytorch_vae(&junk, &VaeConfig::default(), &device()).unwrap_err();
    assert!(err.to_string().contains("junk.pt"), "{err}");
}

#[test]
fn safetensors_round_trip() {
    let config = VaeConfig::default();
    let vae = SdfVae::deterministic(&config, &device()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("vae.safetensors");
    save_safetensors(&vae, &path).unwrap();
    let back = load_vae_safetensors(&path, &config, &device()).unwrap();
    assert_eq!(params(&back), params(&vae));
    check_spec_encoder(&back);
    let a = vae.decoder.decode(&Z, &device()).unwrap();
    let b = back.decoder.decode(&Z, &device()).unwrap();
    assert_grids_close(&a, &b, 1e-5);

    let dpath = dir.path().join("decoder.safetensors");
    save_safetensors(&vae.decoder, &dpath).unwrap();
    let dec = load_decoder_safetensors(&dpath, &config, &device()).unwrap();
    assert_grids_close(&dec.decode(&Z, &device()).unwrap(), &a, 1e-5);
    // A decoder file is not a VAE file: the encoder tensors are missing.
    assert!(load_vae_safetensors(&dpath, &config, &device()).is_err());
}

#[test]
fn deterministic_state_dict_has_spec_layout() {
    let sd = deterministic_state_dict(&VaeConfig::default()).unwrap();
    assert_eq!(sd.entries.len(), 24);
    assert_eq!(sd.entries[0].key, "encoder._features.0.weight");
    assert_eq!(sd.entries[10].key, "decoder._fc_layers.0.weight");
    assert_eq!(sd.entries[10].shape, vec![20, 8]);
    let total: usize = sd.entries.iter().map(|e| e.values.len()).sum();
    assert_eq!(total, 522_567);
    // k = 10, j = 1: 0.3·sin(0.37 + 9).
    assert!((sd.entries[10].values[1] as f64 - 0.3 * (0.37f64 + 9.0).sin()).abs() < 1e-7);
}

// ---------------------------------------------------------------------------------------------------------
// Fast decoder against the burn reference.

use rand::{Rng, SeedableRng};
use sdfest::shape::{ConvKernel, FastDecoder};

fn random_vec(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

/// Latent gradient of `Σ sdf ⊙ g` by burn autodiff.
fn burn_vjp(dec: &SdfDecoder, z: &[f32; 8], g: &[f32]) -> Vec<f32> {
    let ad = Device::flex().autodiff();
    let dec = dec.clone().to_device(&ad);
    let zt = Tensor::<2>::from_data(TensorData::new(z.to_vec(), [1, 8]), &ad).require_grad();
    let out = dec.forward(zt.clone());
    let gt = Tensor::<5>::from_data(TensorData::new(g.to_vec(), [1, 1, 64, 64, 64]), &ad);
    let grads = (out * gt).sum().backward();
    zt.grad(&grads)
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap()
}

fn check_fast_against_burn(dec: &SdfDecoder, z: &[f32; 8], seed: u64) {
    for kernel in [ConvKernel::Auto, ConvKernel::Avx2, ConvKernel::Portable] {
        check_fast_kernel(dec, z, seed, kernel);
    }
}

fn check_fast_kernel(dec: &SdfDecoder, z: &[f32; 8], seed: u64, kernel: ConvKernel) {
    let fast = FastDecoder::from_decoder(dec).unwrap().with_kernel(kernel);
    let reference = dec.decode(z, &device()).unwrap();
    let (grid, tape) = fast.forward_with_tape(z).unwrap();
    assert_grids_close(&grid, &reference, 1e-5);
    assert_eq!(fast.forward(z).unwrap(), grid);

    let g = random_vec(64 * 64 * 64, seed, 1.0);
    let want = burn_vjp(dec, z, &g);
    let got = fast.backward(&tape, &g).unwrap();
    assert_eq!(fast.vjp(z, &g).unwrap(), got);
    assert_vjp_close(&got, &want, &format!("{kernel:?} against burn"));
}

/// Every latent gradient component within 1e-4 of the largest reference component.
fn assert_vjp_close(got: &[f32], want: &[f32], what: &str) {
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.0);
    for i in 0..8 {
        assert!(
            (got[i] - want[i]).abs() <= 1e-4 * scale,
            "{what}: vjp[{i}] = {}, reference {} (scale {scale})",
            got[i],
            want[i]
        );
    }
}

#[test]
fn fast_decoder_matches_burn_on_spec_weights() {
    let dec = SdfDecoder::deterministic(&VaeConfig::default(), &device()).unwrap();
    check_fast_against_burn(&dec, &Z, 1);
    let z: [f32; 8] = random_vec(8, 2, 2.0).try_into().unwrap();
    check_fast_against_burn(&dec, &z, 3);
}

#[test]
fn fast_decoder_matches_burn_on_random_weights() {
    // burn's default initialisation gives many inactive ReLUs, exercising the sparse paths.
    let d = device();
    d.seed(7);
    let dec = SdfDecoder::new(&VaeConfig::default(), &d).unwrap();
    for seed in [4, 5] {
        let z: [f32; 8] = random_vec(8, seed, 1.5).try_into().unwrap();
        check_fast_against_burn(&dec, &z, seed + 10);
    }
}

#[test]
fn fast_decoder_rejects_bad_input() {
    let dec = SdfDecoder::deterministic(&VaeConfig::default(), &device()).unwrap();
    let fast = FastDecoder::from_decoder(&dec).unwrap();
    let mut z = Z;
    z[3] = f32::NAN;
    assert!(fast.forward(&z).is_err());
    let (_, tape) = fast.forward_with_tape(&Z).unwrap();
    assert!(fast.backward(&tape, &[0.0; 10]).is_err());
}

#[test]
fn state_dict_round_trips_through_the_burn_module() {
    let config = sdfest::shape::VaeConfig::default();
    let device = burn::prelude::Device::flex();
    let dict = sdfest::shape::checkpoint::deterministic_state_dict(&config).unwrap();
    let vae = sdfest::shape::SdfVae::from_state_dict(&dict, &config, &device).unwrap();
    assert_eq!(vae.to_state_dict(&config).unwrap(), dict);
}

/// The linearized decoder is exact at its latent, has the exact decoder's latent gradient there, and
/// follows the decoder to first order nearby (burn's random weights: many ReLU boundaries).
#[test]
fn linearized_decoder_is_the_first_order_expansion() {
    let d = device();
    d.seed(11);
    for dec in [
        SdfDecoder::deterministic(&VaeConfig::default(), &d).unwrap(),
        SdfDecoder::new(&VaeConfig::default(), &d).unwrap(),
    ] {
        let fast = FastDecoder::from_decoder(&dec).unwrap();
        let z0: [f32; 8] = random_vec(8, 21, 1.5).try_into().unwrap();
        let (grid, lin) = fast.linearize(&z0).unwrap();
        assert_eq!(lin.latent(), &z0);
        assert_eq!(grid, fast.forward(&z0).unwrap());
        assert_eq!(fast.decode_linearized(&lin, &z0).unwrap(), grid);

        let g = random_vec(64 * 64 * 64, 22, 1.0);
        let (_, tape) = fast.forward_with_tape(&z0).unwrap();
        let want = fast.backward(&tape, &g).unwrap();
        let got = fast.backward_linearized(&lin, &g).unwrap();
        assert_vjp_close(&got, &want, "linearized against exact");

        // A small step: the expansion's error is a small share of the change it predicts (a wrong
        // Jacobian would miss by about the whole change; the rest is ReLU boundaries and f32 rounding).
        let step = random_vec(8, 23, 1e-4);
        let mut z = z0;
        for (v, s) in z.iter_mut().zip(&step) {
            *v += s;
        }
        let exact = fast.forward(&z).unwrap();
        let approx = fast.decode_linearized(&lin, &z).unwrap();
        let (mut change, mut error) = (0.0f32, 0.0f32);
        for ((e, a), b) in exact
            .values()
            .iter()
            .zip(approx.values())
            .zip(grid.values())
        {
            change = change.max((e - b).abs());
            error = error.max((e - a).abs());
        }
        assert!(change > 0.0);
        assert!(
            error <= 0.1 * change + 1e-6,
            "error {error} against a change of {change}"
        );
    }
}
