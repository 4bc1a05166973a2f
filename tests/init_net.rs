//! The initialization network (method §3): the §3.6 conformance vectors for both implementations (burn module
//! and the hand-written training passes), the parameter count, and the hand-written backward pass against
//! burn autodiff.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use burn::prelude::Device;
use burn::tensor::{Tensor, TensorData};
use sdfest::init::fast_net::{FastInitNet, deterministic_init_state_dict, init_net_keys};
use sdfest::init::network::{InitNet, InitNetConfig};
use sdfest::shape::{StateDict, StateEntry};

const POINTS: [[f32; 3]; 5] = [
    [0.01, 0.02, -0.03],
    [-0.02, 0.01, 0.0],
    [0.03, -0.01, 0.02],
    [0.0, 0.0, 0.01],
    [-0.015, -0.025, 0.005],
];
const LATENT: [f64; 8] = [
    -1.82951017,
    2.05820228,
    -1.04569755,
    1.09428563,
    -0.12237176,
    -0.18579119,
    0.77419203,
    -1.4484041,
];
const POSITION: [f64; 3] = [1.51158454, -2.35161549, 1.98685705];
const SCALE: f64 = -2.65431864;
const LOGITS6: [f64; 6] = [
    2.11848112,
    -2.29171851,
    1.85242525,
    -1.38875021,
    1.18717378,
    -0.20889753,
];
const ARGMAX: usize = 465;
const MAX_LOGIT: f64 = 2.678355937791525;
/// f32 evaluation of a float64 reference through 10 layers.
const TOL: f64 = 2e-4;

fn close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() < TOL * (1.0 + y.abs()),
            "{what}[{i}]: {x} vs {y}"
        );
    }
}

fn check_outputs(latent: &[f64], position: &[f64], scale: f64, logits: &[f64]) {
    close(latent, &LATENT, "latent");
    close(position, &POSITION, "position");
    close(&[scale], &[SCALE], "scale");
    close(&logits[..6], &LOGITS6, "logits");
    let (arg, max) = logits
        .iter()
        .enumerate()
        .fold((0, f64::NEG_INFINITY), |(ai, am), (i, &v)| {
            if v > am { (i, v) } else { (ai, am) }
        });
    assert_eq!(arg, ARGMAX);
    assert!((max - MAX_LOGIT).abs() < TOL * 3.0, "max logit {max}");
}

#[test]
fn parameter_count_matches_sdfest() {
    let config = InitNetConfig::default();
    let net =
        FastInitNet::from_state_dict(&config, &deterministic_init_state_dict(&config)).unwrap();
    assert_eq!(net.num_params(), 1_132_108);
    let burn = InitNet::new(&config, &Device::flex()).unwrap();
    assert_eq!(
        burn::module::Module::num_params(&burn),
        1_132_108 + 2 * (4 * 128 + 1024 + 512 + 256 + 128)
    );
}

#[test]
fn spec_vectors_hand_written() {
    let config = InitNetConfig::default();
    let mut net =
        FastInitNet::from_state_dict(&config, &deterministic_init_state_dict(&config)).unwrap();
    let pts: Vec<f32> = POINTS.iter().flatten().copied().collect();
    let (out, tape) = net.forward(&pts, 1, 5, false).unwrap();
    assert!(tape.is_none());
    let f = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    check_outputs(
        &f(out.latent(0)),
        &f(out.position(0)),
        out.scale(0) as f64,
        &f(out.logits(0)),
    );
}

#[test]
fn spec_vectors_burn_module() {
    let config = InitNetConfig::default();
    let device = Device::flex();
    let net = InitNet::from_state_dict(&config, &deterministic_init_state_dict(&config), &device)
        .unwrap();
    let pts: Vec<f32> = POINTS.iter().flatten().copied().collect();
    let p = net.predict(&pts, &device).unwrap();
    check_outputs(&p.latent, &p.position, p.scale, &p.logits);
}

fn small_config() -> InitNetConfig {
    InitNetConfig {
        backbone: vec![6, 6, 6, 6, 10],
        head: vec![9, 7],
        dense: true,
        residual: true,
        cells: 13,
    }
}

/// Values in [-0.5, 0.5) from a golden-ratio sequence, running variances in [0.5, 1.5).
fn varied_state_dict(config: &InitNetConfig) -> StateDict {
    let mut t = 0.0f64;
    let entries = init_net_keys(config)
        .into_iter()
        .filter(|(k, _, _)| !k.ends_with("num_batches_tracked"))
        .map(|(key, shape, _)| {
            let n: usize = shape.iter().product();
            let values = (0..n)
                .map(|_| {
                    t += 0.618_033_988_749;
                    let v = t.fract() - 0.5;
                    (if key.ends_with("running_var") {
                        1.0 + v
                    } else {
                        v
                    }) as f32
                })
                .collect();
            StateEntry { key, shape, values }
        })
        .collect();
    StateDict { entries }
}

#[test]
fn hand_written_gradients_match_burn_autodiff() {
    let config = small_config();
    let dict = varied_state_dict(&config);
    let (b, m) = (3, 7);
    let pts: Vec<f32> = (0..b * m * 3)
        .map(|i| ((i as f32 * 0.7548777).fract() - 0.5) * 0.1)
        .collect();
    let mut fast = FastInitNet::from_state_dict(&config, &dict).unwrap();
    let (out, tape) = fast.forward(&pts, b, m, true).unwrap();
    let width = out.width;
    let g: Vec<f32> = (0..b * width)
        .map(|i| (i as f32 * 0.5698403).fract() - 0.5)
        .collect();
    let grads = fast.backward(&tape.unwrap(), &g);

    let ad = Device::flex().autodiff();
    let net = InitNet::from_state_dict(&config, &dict, &ad).unwrap();
    let x = Tensor::<3>::from_data(TensorData::new(pts.clone(), [b, m, 3]), &ad);
    let o = net.forward(x);
    let all = Tensor::cat(vec![o.latent, o.position, o.scale, o.logits], 1);
    let burn_out: Vec<f32> = all.clone().into_data().try_into_vec().unwrap();
    for (a, c) in out.values.iter().zip(&burn_out) {
        assert!((a - c).abs() < 1e-4 * (1.0 + c.abs()), "output {a} vs {c}");
    }
    let gt = Tensor::<2>::from_data(TensorData::new(g.clone(), [b, width]), &ad);
    let bg = (all * gt).sum().backward();
    let read = |t: Tensor<1>| -> Vec<f32> { t.into_data().try_into_vec().unwrap() };
    let mut expected: Vec<Vec<f32>> = Vec::new();
    let linear = |l: &burn::nn::Linear, e: &mut Vec<Vec<f32>>| {
        let w = l.weight.val().grad(&bg).unwrap().transpose();
        let d = w.dims();
        e.push(read(w.reshape([d[0] * d[1]])));
        e.push(read(l.bias.as_ref().unwrap().val().grad(&bg).unwrap()));
    };
    let bn = |n: &sdfest::init::network::TorchBatchNorm, e: &mut Vec<Vec<f32>>| {
        e.push(read(n.weight.val().grad(&bg).unwrap()));
        e.push(read(n.bias.val().grad(&bg).unwrap()));
    };
    for l in &net.backbone.linear_layers {
        linear(l, &mut expected);
    }
    for n in &net.backbone.bn_layers {
        bn(n, &mut expected);
    }
    for l in &net.head.linear_layers {
        linear(l, &mut expected);
    }
    for n in &net.head.bn_layers {
        bn(n, &mut expected);
    }
    linear(&net.head.final_layer, &mut expected);
    assert_eq!(expected.len(), grads.tensors.len());
    for (k, (e, f)) in expected.iter().zip(&grads.tensors).enumerate() {
        assert_eq!(e.len(), f.len(), "tensor {k}");
        let scale = e.iter().fold(0.0f32, |a, &v| a.max(v.abs())).max(1e-2);
        for (i, (a, c)) in f.iter().zip(e).enumerate() {
            assert!(
                (a - c).abs() < 2e-3 * scale,
                "tensor {k} [{i}]: {a} vs burn {c}"
            );
        }
    }
}

#[test]
fn state_dict_round_trip_and_bad_input() {
    let config = small_config();
    let dict = varied_state_dict(&config);
    let mut fast = FastInitNet::from_state_dict(&config, &dict).unwrap();
    assert_eq!(fast.to_state_dict(), dict);
    let mut missing = dict.clone();
    missing.entries.remove(3);
    assert!(
        FastInitNet::from_state_dict(&config, &missing)
            .unwrap_err()
            .to_string()
            .contains("missing")
    );
    assert!(fast.forward(&[0.0; 5], 1, 2, false).is_err());
}

/// The original SDFEst init checkpoint format (`torch.save(SDFPoseNet.state_dict())`, with
/// `num_batches_tracked` int64 entries) loads into the hand-written network and reproduces method §3.6.
#[test]
fn original_pytorch_checkpoint_loads() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/reference/checkpoints/deterministic_init.pt"
    );
    let dict = sdfest::shape::checkpoint::read_pytorch_state_dict(path).unwrap();
    let config = InitNetConfig::default();
    let mut net = FastInitNet::from_state_dict(&config, &dict).unwrap();
    let pts: Vec<f32> = POINTS.iter().flatten().copied().collect();
    let (out, _) = net.forward(&pts, 1, 5, false).unwrap();
    let f = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    check_outputs(
        &f(out.latent(0)),
        &f(out.position(0)),
        out.scale(0) as f64,
        &f(out.logits(0)),
    );
    // A checkpoint of another architecture is rejected with the key that does not fit.
    let small = small_config();
    let err = FastInitNet::from_state_dict(&small, &dict)
        .unwrap_err()
        .to_string();
    assert!(err.contains("_backbone._linear_layers.0.weight"), "{err}");
}
