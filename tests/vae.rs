//! The SDFEst VAE against SPEC §3.6: deterministic weights, PyTorch checkpoints, our own weight files,
//! and the hand-written fast decoder against the burn reference.

use burn::prelude::Device;
use burn::tensor::{Tensor, TensorData};
use sdfest::shape::checkpoint::deterministic_state_dict;
use sdfest::shape::{
    CheckpointError, SdfDecoder, SdfGrid, SdfVae, VaeConfig, load_decoder_safetensors, load_pytorch_decoder,
    load_pytorch_vae, load_vae_safetensors, save_safetensors,
};

const DETERMINISTIC_VAE: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/reference/checkpoints/deterministic_vae.pt");
const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures");

/// SPEC §3.6 decoder input.
const Z: [f32; 8] = [-0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3];

fn device() -> Device {
    Device::flex()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1.0)
}

/// SPEC §3.6 decoder vectors (float64 reference values; float32 tolerances).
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
        assert!(close(got, v, 2e-6), "sdf[{x},{y},{z}] = {got}, SPEC {v}");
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

#[test]
fn deterministic_decoder_matches_spec() {
    let dec = SdfDecoder::deterministic(&VaeConfig::default(), &device()).unwrap();
    let grid = dec.decode(&Z, &device()).unwrap();
    check_spec_decoder(&grid);
}
