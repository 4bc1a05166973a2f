//! A hand-written f32 CPU forward and backward pass of the initialization network (method §3.1–3.2, §3.5), for
//! training on few cores: the per-point layers are single-threaded matrix products (`matrixmultiply`) and
//! the batch-norm, max-pool and ReLU passes plain loops. Measured against burn autodiff (burn-flex) on the
//! same batch of 32 × 256 points (`cargo bench --bench init_train`, BENCHMARKS.md): 131 vs 300 ms per step
//! at the shipped widths, 339 vs 811 ms at the SDFEst widths (2.3–2.4× faster).
//!
//! Weights are held in PyTorch layout (Linear `(out, in)`, C order) in the state-dict order of
//! [`init_net_keys`], so that a [`StateDict`] moves between this, the burn module
//! [`InitNet`](super::network::InitNet) and SafeTensors / PyTorch files. Tested against burn autodiff
//! (outputs and every gradient) and against the method §3.6 vectors.

use super::network::{BN_EPSILON, BN_MOMENTUM, InitNetConfig, InitNetError};
use crate::shape::{LATENT_SIZE, StateDict, StateEntry};

/// Weight of the latent MSE in the training loss (method §3.5).
pub const LATENT_WEIGHT: f64 = 1.0;
/// Weight of the position MSE.
pub const POSITION_WEIGHT: f64 = 1000.0;
/// Weight of the scale MSE.
pub const SCALE_WEIGHT: f64 = 1000.0;
/// Weight of the orientation cross-entropy.
pub const ORIENTATION_WEIGHT: f64 = 5.0;

/// What a state-dict entry of the network is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyKind {
    /// A trained weight or bias.
    Trainable,
    /// A batch-norm running mean.
    RunningMean,
    /// A batch-norm running variance.
    RunningVar,
    /// PyTorch's `num_batches_tracked` (int64 scalar; not held here).
    BatchesTracked,
}

/// The PyTorch state-dict keys, shapes and kinds of `SDFPoseNet` with this configuration, in state-dict order
/// (method §3.2).
pub fn init_net_keys(config: &InitNetConfig) -> Vec<(String, Vec<usize>, KeyKind)> {
    let mut keys = Vec::new();
    let inputs = config.backbone_inputs();
    let push_linear = |keys: &mut Vec<_>, prefix: String, d_in: usize, d_out: usize| {
        keys.push((
            format!("{prefix}.weight"),
            vec![d_out, d_in],
            KeyKind::Trainable,
        ));
        keys.push((format!("{prefix}.bias"), vec![d_out], KeyKind::Trainable));
    };
    let push_bn = |keys: &mut Vec<_>, prefix: String, c: usize| {
        keys.push((format!("{prefix}.weight"), vec![c], KeyKind::Trainable));
        keys.push((format!("{prefix}.bias"), vec![c], KeyKind::Trainable));
        keys.push((
            format!("{prefix}.running_mean"),
            vec![c],
            KeyKind::RunningMean,
        ));
        keys.push((
            format!("{prefix}.running_var"),
            vec![c],
            KeyKind::RunningVar,
        ));
        keys.push((
            format!("{prefix}.num_batches_tracked"),
            vec![],
            KeyKind::BatchesTracked,
        ));
    };
    for (i, (&d_in, &d_out)) in inputs.iter().zip(&config.backbone).enumerate() {
        push_linear(
            &mut keys,
            format!("_backbone._linear_layers.{i}"),
            d_in,
            d_out,
        );
    }
    for (i, &c) in config.backbone.iter().enumerate() {
        push_bn(&mut keys, format!("_backbone._bn_layers.{i}"), c);
    }
    let mut d_in = config.backbone.last().copied().unwrap_or(1);
    for (i, &w) in config.head.iter().enumerate() {
        push_linear(&mut keys, format!("_head._linear_layers.{i}"), d_in, w);
        d_in = w;
    }
    for (i, &c) in config.head.iter().enumerate() {
        push_bn(&mut keys, format!("_head._bn_layers.{i}"), c);
    }
    push_linear(
        &mut keys,
        "_head._final_layer".to_string(),
        d_in,
        config.outputs(),
    );
    keys
}

/// The state dict with every entry set by the deterministic rule of method §3.6 (`num_batches_tracked`
/// counts for the entry index but is not stored).
pub fn deterministic_init_state_dict(config: &InitNetConfig) -> StateDict {
    use crate::shape::checkpoint::{
        DETERMINISTIC_AMPLITUDE, DETERMINISTIC_ELEMENT_FREQ, DETERMINISTIC_ENTRY_PHASE,
    };
    let entries = init_net_keys(config)
        .into_iter()
        .enumerate()
        .filter(|(_, (_, _, kind))| *kind != KeyKind::BatchesTracked)
        .map(|(k, (key, shape, kind))| {
            let n: usize = shape.iter().product();
            let values = (0..n)
                .map(|j| {
                    let s = (DETERMINISTIC_ELEMENT_FREQ * j as f64
                        + DETERMINISTIC_ENTRY_PHASE * k as f64)
                        .sin();
                    (match kind {
                        KeyKind::RunningVar => 1.0 + 0.5 * s * s,
                        _ => DETERMINISTIC_AMPLITUDE * s,
                    }) as f32
                })
                .collect();
            StateEntry { key, shape, values }
        })
        .collect();
    StateDict { entries }
}

/// One Linear + BatchNorm (+ ReLU) layer, PyTorch layout.
#[derive(Debug, Clone, PartialEq)]
struct Layer {
    d_in: usize,
    d_out: usize,
    /// `(d_out, d_in)`.
    w: Vec<f32>,
    b: Vec<f32>,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    running_mean: Vec<f32>,
    running_var: Vec<f32>,
}

/// Gradients of one layer.
#[derive(Debug, Clone, Default)]
struct LayerGrads {
    w: Vec<f32>,
    b: Vec<f32>,
    gamma: Vec<f32>,
    beta: Vec<f32>,
}

/// The network's weights for the hand-written passes.
#[derive(Debug, Clone, PartialEq)]
pub struct FastInitNet {
    config: InitNetConfig,
    backbone: Vec<Layer>,
    head: Vec<Layer>,
    final_w: Vec<f32>,
    final_b: Vec<f32>,
}

/// Gradients of every trainable tensor, in [`FastInitNet::params_mut`] order.
#[derive(Debug, Clone)]
pub struct InitNetGrads {
    /// One flat gradient per trainable tensor.
    pub tensors: Vec<Vec<f32>>,
}

/// Training targets of a batch, network frame (OpenGL camera, relative to each set's centroid).
#[derive(Debug, Clone)]
pub struct InitTargets {
    /// `(B, 8)` latents.
    pub latent: Vec<f32>,
    /// `(B, 3)` positions, metres.
    pub position: Vec<f32>,
    /// `(B)` scales, metres.
    pub scale: Vec<f32>,
    /// `(B)` grid cell indices.
    pub cell: Vec<usize>,
}

/// Loss terms of a batch (method §3.5, each a mean over its elements, unweighted).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InitLossTerms {
    /// MSE of the latent.
    pub latent: f64,
    /// MSE of the position, m².
    pub position: f64,
    /// MSE of the scale, m².
    pub scale: f64,
    /// Cross-entropy of the orientation logits.
    pub orientation: f64,
    /// Weighted total.
    pub total: f64,
}

/// Outputs of a batch, `(B, 12 + G)` rows: latent, position, scale, logits.
#[derive(Debug, Clone)]
pub struct FastOutputs {
    /// Batch size.
    pub batch: usize,
    /// Row width (12 + G).
    pub width: usize,
    /// Row-major values.
    pub values: Vec<f32>,
}

impl FastOutputs {
    /// Latent of sample `i`.
    pub fn latent(&self, i: usize) -> &[f32] {
        &self.values[i * self.width..i * self.width + LATENT_SIZE]
    }
    /// Position of sample `i` (metres, relative to the centroid, OpenGL axes).
    pub fn position(&self, i: usize) -> &[f32] {
        &self.values[i * self.width + LATENT_SIZE..i * self.width + LATENT_SIZE + 3]
    }
    /// Scale of sample `i`, metres.
    pub fn scale(&self, i: usize) -> f32 {
        self.values[i * self.width + LATENT_SIZE + 3]
    }
    /// Orientation logits of sample `i`.
    pub fn logits(&self, i: usize) -> &[f32] {
        &self.values[i * self.width + LATENT_SIZE + 4..(i + 1) * self.width]
    }
}

/// Row and column strides of a matrix operand.
type Strides = (usize, usize);

/// `c (m×n) = a (m×k) · b (k×n)` with the operands read through their strides; the asserts bound every
/// index the strides reach.
fn sgemm(m: usize, k: usize, n: usize, a: (&[f32], Strides), b: (&[f32], Strides), c: &mut [f32]) {
    let reach = |(rs, cs): Strides, rows: usize, cols: usize| (rows - 1) * rs + (cols - 1) * cs + 1;
    if m == 0 || k == 0 || n == 0 {
        c.iter_mut().take(m * n).for_each(|v| *v = 0.0);
        return;
    }
    assert!(a.0.len() >= reach(a.1, m, k) && b.0.len() >= reach(b.1, k, n) && c.len() >= m * n);
    // SAFETY: the assert bounds every index the strides reach.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.0.as_ptr(),
            a.1.0 as isize,
            a.1.1 as isize,
            b.0.as_ptr(),
            b.1.0 as isize,
            b.1.1 as isize,
            0.0,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// `c (m×n) = a (m×k) · bᵀ` with `b` stored `(n, k)`: a linear layer's forward.
fn matmul_bt(a: &[f32], b: &[f32], c: &mut [f32], m: usize, k: usize, n: usize) {
    sgemm(m, k, n, (a, (k, 1)), (b, (1, k)), c);
}

/// `c (m×n) = a (m×k) · b (k×n)`: the input gradient of a linear layer.
fn matmul(a: &[f32], b: &[f32], c: &mut [f32], m: usize, k: usize, n: usize) {
    sgemm(m, k, n, (a, (k, 1)), (b, (n, 1)), c);
}

/// `c (m×n) = aᵀ · b` with `a` stored `(k, m)` and `b` `(k, n)`: a linear layer's weight gradient.
fn matmul_at(a: &[f32], b: &[f32], c: &mut [f32], m: usize, k: usize, n: usize) {
    sgemm(m, k, n, (a, (1, m)), (b, (n, 1)), c);
}

/// What the backward pass needs of one layer.
struct LayerTape {
    /// Layer input `(N, d_in)`.
    input: Vec<f32>,
    /// Normalized pre-activations `(N, C)`.
    xhat: Vec<f32>,
    /// ReLU output `(N, C)`.
    act: Vec<f32>,
    /// `1/√(var + eps)` per channel (batch statistics).
    inv_std: Vec<f32>,
    /// Per set and channel, the row of the max (dense concat), `(B, C)`.
    argmax: Vec<u32>,
    /// Whether the layer output had the dense half.
    dense: bool,
    /// Whether the layer's input was added to its output.
    residual: bool,
}

/// Max over the `m` rows of each of `b` sets of a `(b·m, c)` matrix: values `(b, c)` and the row of each.
fn max_over_points(x: &[f32], b: usize, m: usize, c: usize) -> (Vec<f32>, Vec<u32>) {
    let mut values = vec![f32::NEG_INFINITY; b * c];
    let mut rows = vec![0u32; b * c];
    for s in 0..b {
        let vals = &mut values[s * c..(s + 1) * c];
        let idx = &mut rows[s * c..(s + 1) * c];
        for r in 0..m {
            let row = &x[(s * m + r) * c..(s * m + r + 1) * c];
            for ch in 0..c {
                if row[ch] > vals[ch] {
                    vals[ch] = row[ch];
                    idx[ch] = r as u32;
                }
            }
        }
    }
    (values, rows)
}

impl Layer {
    fn new(d_in: usize, d_out: usize) -> Self {
        Self {
            d_in,
            d_out,
            w: vec![0.0; d_in * d_out],
            b: vec![0.0; d_out],
            gamma: vec![1.0; d_out],
            beta: vec![0.0; d_out],
            running_mean: vec![0.0; d_out],
            running_var: vec![1.0; d_out],
        }
    }

    /// Linear + BN + ReLU over `n` rows. With `train`, batch statistics are used and the running ones
    /// updated (unbiased variance, as PyTorch). Returns (ReLU output, x̂, 1/σ).
    fn forward(&mut self, x: &[f32], n: usize, train: bool) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let c = self.d_out;
        let mut z = vec![0.0f32; n * c];
        matmul_bt(x, &self.w, &mut z, n, self.d_in, c);
        let (mean, inv_std): (Vec<f32>, Vec<f32>) = if train {
            let mut sum = vec![0.0f64; c];
            for row in z.chunks_exact(c) {
                for (s, (&v, &b)) in sum.iter_mut().zip(row.iter().zip(&self.b)) {
                    *s += (v + b) as f64;
                }
            }
            let mean: Vec<f64> = sum.iter().map(|s| s / n as f64).collect();
            let mut sq = vec![0.0f64; c];
            for row in z.chunks_exact(c) {
                for ch in 0..c {
                    let d = (row[ch] + self.b[ch]) as f64 - mean[ch];
                    sq[ch] += d * d;
                }
            }
            let var: Vec<f64> = sq.iter().map(|s| s / n as f64).collect();
            let unbiased = if n > 1 {
                n as f64 / (n - 1) as f64
            } else {
                1.0
            };
            for ch in 0..c {
                self.running_mean[ch] = ((1.0 - BN_MOMENTUM) * self.running_mean[ch] as f64
                    + BN_MOMENTUM * mean[ch]) as f32;
                self.running_var[ch] = ((1.0 - BN_MOMENTUM) * self.running_var[ch] as f64
                    + BN_MOMENTUM * var[ch] * unbiased)
                    as f32;
            }
            (
                mean.iter()
                    .zip(&self.b)
                    .map(|(&m, &b)| (m - b as f64) as f32)
                    .collect(),
                var.iter()
                    .map(|&v| (1.0 / (v + BN_EPSILON).sqrt()) as f32)
                    .collect(),
            )
        } else {
            (
                self.running_mean
                    .iter()
                    .zip(&self.b)
                    .map(|(&m, &b)| m - b)
                    .collect(),
                self.running_var
                    .iter()
                    .map(|&v| (1.0 / (v as f64 + BN_EPSILON).sqrt()) as f32)
                    .collect(),
            )
        };
        // z holds x·Wᵀ without the bias; `mean` above is shifted by the bias accordingly.
        let mut act = z;
        let mut xhat = vec![0.0f32; n * c];
        for (a_row, h_row) in act.chunks_exact_mut(c).zip(xhat.chunks_exact_mut(c)) {
            for ch in 0..c {
                let h = (a_row[ch] - mean[ch]) * inv_std[ch];
                h_row[ch] = h;
                a_row[ch] = (self.gamma[ch] * h + self.beta[ch]).max(0.0);
            }
        }
        (act, xhat, inv_std)
    }

    /// Backward of Linear + BN (training statistics) + ReLU: from the gradient of the ReLU output `d_act`
    /// to the layer's gradients and, if asked, the input gradient.
    fn backward(
        &self,
        tape: &LayerTape,
        mut d_act: Vec<f32>,
        n: usize,
        want_input: bool,
    ) -> (LayerGrads, Option<Vec<f32>>) {
        let c = self.d_out;
        let mut d_gamma = vec![0.0f64; c];
        let mut d_beta = vec![0.0f64; c];
        for ((d_row, a_row), h_row) in d_act
            .chunks_exact_mut(c)
            .zip(tape.act.chunks_exact(c))
            .zip(tape.xhat.chunks_exact(c))
        {
            for ch in 0..c {
                if a_row[ch] <= 0.0 {
                    d_row[ch] = 0.0;
                }
                d_gamma[ch] += (d_row[ch] * h_row[ch]) as f64;
                d_beta[ch] += d_row[ch] as f64;
            }
        }
        // dZ = γ/σ · (dY − mean(dY) − x̂ · mean(dY · x̂)).
        let mean_dy: Vec<f32> = d_beta.iter().map(|&s| (s / n as f64) as f32).collect();
        let mean_dyh: Vec<f32> = d_gamma.iter().map(|&s| (s / n as f64) as f32).collect();
        let k: Vec<f32> = (0..c).map(|ch| self.gamma[ch] * tape.inv_std[ch]).collect();
        let mut d_z = d_act;
        let mut d_b = vec![0.0f64; c];
        for (d_row, h_row) in d_z.chunks_exact_mut(c).zip(tape.xhat.chunks_exact(c)) {
            for ch in 0..c {
                let v = k[ch] * (d_row[ch] - mean_dy[ch] - h_row[ch] * mean_dyh[ch]);
                d_row[ch] = v;
                d_b[ch] += v as f64;
            }
        }
        let mut d_w = vec![0.0f32; c * self.d_in];
        matmul_at(&d_z, &tape.input, &mut d_w, c, n, self.d_in);
        let d_input = want_input.then(|| {
            let mut dx = vec![0.0f32; n * self.d_in];
            matmul(&d_z, &self.w, &mut dx, n, c, self.d_in);
            dx
        });
        let grads = LayerGrads {
            w: d_w,
            b: d_b.iter().map(|&v| v as f32).collect(),
            gamma: d_gamma.iter().map(|&v| v as f32).collect(),
            beta: d_beta.iter().map(|&v| v as f32).collect(),
        };
        (grads, d_input)
    }
}

/// Everything the backward pass needs of a training forward.
pub struct InitTape {
    batch: usize,
    points: usize,
    backbone: Vec<LayerTape>,
    global_argmax: Vec<u32>,
    head: Vec<LayerTape>,
    head_out: Vec<f32>,
}

impl FastInitNet {
    /// A network from a PyTorch-layout state dict (keys of [`init_net_keys`]; `num_batches_tracked`
    /// entries, if present, are ignored).
    pub fn from_state_dict(config: &InitNetConfig, dict: &StateDict) -> Result<Self, InitNetError> {
        config.validate()?;
        // Every entry is checked against the file before anything is allocated from the architecture (a
        // malformed file's widths must not size an allocation).
        let keys: Vec<_> = init_net_keys(config)
            .into_iter()
            .filter(|(_, _, kind)| *kind != KeyKind::BatchesTracked)
            .collect();
        let mut missing = Vec::new();
        for (key, shape, _) in &keys {
            let Some(e) = dict.get(key) else {
                missing.push(key.clone());
                continue;
            };
            let n = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
            if &e.shape != shape || n != Some(e.values.len()) {
                return Err(InitNetError::StateDict(format!(
                    "{key}: shape {:?} where {shape:?} is required",
                    e.shape
                )));
            }
        }
        if !missing.is_empty() {
            return Err(InitNetError::StateDict(format!(
                "missing entries: {}",
                missing.join(", ")
            )));
        }
        let mut net = Self::zeros(config);
        for (key, _, _) in &keys {
            if let Some(e) = dict.get(key) {
                *net.slot_mut(key)? = e.values.clone();
            }
        }
        Ok(net)
    }

    fn zeros(config: &InitNetConfig) -> Self {
        let inputs = config.backbone_inputs();
        let backbone = inputs
            .iter()
            .zip(&config.backbone)
            .map(|(&i, &o)| Layer::new(i, o))
            .collect();
        let mut d_in = config.backbone.last().copied().unwrap_or(1);
        let mut head = Vec::new();
        for &w in &config.head {
            head.push(Layer::new(d_in, w));
            d_in = w;
        }
        Self {
            config: config.clone(),
            backbone,
            head,
            final_w: vec![0.0; config.outputs() * d_in],
            final_b: vec![0.0; config.outputs()],
        }
    }

    /// The tensor a state-dict key names.
    fn slot_mut(&mut self, key: &str) -> Result<&mut Vec<f32>, InitNetError> {
        let bad = || InitNetError::StateDict(format!("unknown key {key}"));
        if let Some(rest) = key.strip_prefix("_head._final_layer.") {
            return match rest {
                "weight" => Ok(&mut self.final_w),
                "bias" => Ok(&mut self.final_b),
                _ => Err(bad()),
            };
        }
        let (layers, rest) = if let Some(r) = key.strip_prefix("_backbone.") {
            (&mut self.backbone, r)
        } else if let Some(r) = key.strip_prefix("_head.") {
            (&mut self.head, r)
        } else {
            return Err(bad());
        };
        let (is_linear, rest) = if let Some(r) = rest.strip_prefix("_linear_layers.") {
            (true, r)
        } else if let Some(r) = rest.strip_prefix("_bn_layers.") {
            (false, r)
        } else {
            return Err(bad());
        };
        let (index, field) = rest.split_once('.').ok_or_else(bad)?;
        let layer = index
            .parse::<usize>()
            .ok()
            .and_then(|i| layers.get_mut(i))
            .ok_or_else(bad)?;
        match (is_linear, field) {
            (true, "weight") => Ok(&mut layer.w),
            (true, "bias") => Ok(&mut layer.b),
            (false, "weight") => Ok(&mut layer.gamma),
            (false, "bias") => Ok(&mut layer.beta),
            (false, "running_mean") => Ok(&mut layer.running_mean),
            (false, "running_var") => Ok(&mut layer.running_var),
            _ => Err(bad()),
        }
    }

    /// The weights as a PyTorch-layout state dict (without `num_batches_tracked`).
    pub fn to_state_dict(&self) -> StateDict {
        let mut copy = self.clone();
        let entries = init_net_keys(&self.config)
            .into_iter()
            .filter(|(_, _, kind)| *kind != KeyKind::BatchesTracked)
            .filter_map(|(key, shape, _)| {
                let values = copy.slot_mut(&key).ok()?.clone();
                Some(StateEntry { key, shape, values })
            })
            .collect();
        StateDict { entries }
    }

    /// The architecture.
    pub fn config(&self) -> &InitNetConfig {
        &self.config
    }

    /// Every trainable tensor, in state-dict order (the order of [`InitNetGrads::tensors`]).
    pub fn params_mut(&mut self) -> Vec<&mut [f32]> {
        // PyTorch order per block: every linear layer's (weight, bias), then every batch norm's (γ, β).
        fn block<'a>(layers: &'a mut [Layer], out: &mut Vec<&'a mut [f32]>) {
            let (linear, norm): (Vec<_>, Vec<_>) = layers
                .iter_mut()
                .map(|l| ((&mut l.w, &mut l.b), (&mut l.gamma, &mut l.beta)))
                .unzip();
            for (a, b) in linear.into_iter().chain(norm) {
                out.push(a);
                out.push(b);
            }
        }
        let mut out: Vec<&mut [f32]> = Vec::new();
        block(&mut self.backbone, &mut out);
        block(&mut self.head, &mut out);
        out.push(&mut self.final_w);
        out.push(&mut self.final_b);
        out
    }

    /// Sizes of the trainable tensors.
    pub fn param_sizes(&self) -> Vec<usize> {
        self.clone().params_mut().iter().map(|p| p.len()).collect()
    }

    /// Number of parameters (trainable, as PyTorch counts them).
    pub fn num_params(&self) -> usize {
        self.param_sizes().iter().sum()
    }

    /// Forward pass of `batch` sets of `points` points each (`(B·M, 3)` row-major, centred, OpenGL
    /// camera frame). `train` uses batch statistics (and updates the running ones) and returns the tape.
    pub fn forward(
        &mut self,
        points: &[f32],
        batch: usize,
        n_points: usize,
        train: bool,
    ) -> Result<(FastOutputs, Option<InitTape>), InitNetError> {
        if batch == 0 || n_points == 0 || points.len() != batch * n_points * 3 {
            return Err(InitNetError::Points(points.len()));
        }
        if train && batch < 2 {
            return Err(InitNetError::TrainingBatch);
        }
        let n = batch * n_points;
        let last = self.backbone.len() - 1;
        let mut x = points.to_vec();
        let mut tapes = Vec::new();
        let (dense, residual) = (self.config.dense, self.config.residual);
        for (i, layer) in self.backbone.iter_mut().enumerate() {
            let (act, xhat, inv_std) = layer.forward(&x, n, train);
            let c = layer.d_out;
            let layer_dense = dense && i != last;
            let (mut out, argmax) = if layer_dense {
                let (pooled, argmax) = max_over_points(&act, batch, n_points, c);
                let mut out = vec![0.0f32; n * 2 * c];
                for (r, row) in out.chunks_exact_mut(2 * c).enumerate() {
                    row[..c].copy_from_slice(&act[r * c..(r + 1) * c]);
                    let s = r / n_points;
                    row[c..].copy_from_slice(&pooled[s * c..(s + 1) * c]);
                }
                (out, argmax)
            } else {
                (act.clone(), Vec::new())
            };
            let width = out.len() / n;
            let layer_residual = residual && width == x.len() / n;
            if layer_residual {
                for (o, &p) in out.iter_mut().zip(&x) {
                    *o += p;
                }
            }
            let input = std::mem::replace(&mut x, out);
            if train {
                tapes.push(LayerTape {
                    input,
                    xhat,
                    act,
                    inv_std,
                    argmax,
                    dense: layer_dense,
                    residual: layer_residual,
                });
            }
        }
        let c_last = x.len() / n;
        let (global, global_argmax) = max_over_points(&x, batch, n_points, c_last);
        let mut h = global;
        let mut head_tapes = Vec::new();
        for layer in self.head.iter_mut() {
            let (act, xhat, inv_std) = layer.forward(&h, batch, train);
            let input = std::mem::replace(&mut h, act.clone());
            if train {
                head_tapes.push(LayerTape {
                    input,
                    xhat,
                    act,
                    inv_std,
                    argmax: Vec::new(),
                    dense: false,
                    residual: false,
                });
            }
        }
        let width = self.config.outputs();
        let d_in = h.len() / batch;
        let mut values = vec![0.0f32; batch * width];
        matmul_bt(&h, &self.final_w, &mut values, batch, d_in, width);
        for row in values.chunks_exact_mut(width) {
            for (v, b) in row.iter_mut().zip(&self.final_b) {
                *v += b;
            }
        }
        let outputs = FastOutputs {
            batch,
            width,
            values,
        };
        let tape = train.then_some(InitTape {
            batch,
            points: n_points,
            backbone: tapes,
            global_argmax,
            head: head_tapes,
            head_out: h,
        });
        Ok((outputs, tape))
    }

    /// The method §3.5 loss of `outputs` against `targets` and its gradient with respect to the outputs.
    pub fn loss(
        &self,
        outputs: &FastOutputs,
        targets: &InitTargets,
    ) -> Result<(InitLossTerms, Vec<f32>), InitNetError> {
        let b = outputs.batch;
        let w = outputs.width;
        let g = self.config.cells;
        if targets.latent.len() != b * LATENT_SIZE
            || targets.position.len() != b * 3
            || targets.scale.len() != b
            || targets.cell.len() != b
            || targets.cell.iter().any(|&c| c >= g)
        {
            return Err(InitNetError::Targets);
        }
        let mut grad = vec![0.0f32; b * w];
        let mut terms = InitLossTerms::default();
        let lat_n = (b * LATENT_SIZE) as f64;
        let pos_n = (b * 3) as f64;
        for i in 0..b {
            let row = &mut grad[i * w..(i + 1) * w];
            for (j, (&p, &t)) in outputs
                .latent(i)
                .iter()
                .zip(&targets.latent[i * LATENT_SIZE..(i + 1) * LATENT_SIZE])
                .enumerate()
            {
                let d = (p - t) as f64;
                terms.latent += d * d / lat_n;
                row[j] = (LATENT_WEIGHT * 2.0 * d / lat_n) as f32;
            }
            for (j, (&p, &t)) in outputs
                .position(i)
                .iter()
                .zip(&targets.position[i * 3..(i + 1) * 3])
                .enumerate()
            {
                let d = (p - t) as f64;
                terms.position += d * d / pos_n;
                row[LATENT_SIZE + j] = (POSITION_WEIGHT * 2.0 * d / pos_n) as f32;
            }
            let d = (outputs.scale(i) - targets.scale[i]) as f64;
            terms.scale += d * d / b as f64;
            row[LATENT_SIZE + 3] = (SCALE_WEIGHT * 2.0 * d / b as f64) as f32;
            let logits = outputs.logits(i);
            let max = logits.iter().fold(f32::NEG_INFINITY, |a, &v| a.max(v)) as f64;
            let sum: f64 = logits.iter().map(|&v| (v as f64 - max).exp()).sum();
            let lse = max + sum.ln();
            terms.orientation += (lse - logits[targets.cell[i]] as f64) / b as f64;
            for (j, &l) in logits.iter().enumerate() {
                let p = (l as f64 - lse).exp();
                let t = if j == targets.cell[i] { 1.0 } else { 0.0 };
                row[LATENT_SIZE + 4 + j] = (ORIENTATION_WEIGHT * (p - t) / b as f64) as f32;
            }
        }
        terms.total = LATENT_WEIGHT * terms.latent
            + POSITION_WEIGHT * terms.position
            + SCALE_WEIGHT * terms.scale
            + ORIENTATION_WEIGHT * terms.orientation;
        Ok((terms, grad))
    }

    /// Gradients of every trainable tensor from the gradient of the outputs (`(B, 12 + G)`).
    pub fn backward(&self, tape: &InitTape, d_out: &[f32]) -> InitNetGrads {
        let b = tape.batch;
        let width = self.config.outputs();
        let d_in = tape.head_out.len() / b;
        let mut final_w = vec![0.0f32; width * d_in];
        matmul_at(d_out, &tape.head_out, &mut final_w, width, b, d_in);
        let mut final_b = vec![0.0f32; width];
        for row in d_out.chunks_exact(width) {
            for (g, &v) in final_b.iter_mut().zip(row) {
                *g += v;
            }
        }
        let mut d_h = vec![0.0f32; b * d_in];
        matmul(d_out, &self.final_w, &mut d_h, b, width, d_in);
        let mut head_grads = Vec::new();
        for (layer, lt) in self.head.iter().zip(&tape.head).rev() {
            let (g, dx) = layer.backward(lt, d_h, b, true);
            head_grads.push(g);
            d_h = dx.unwrap_or_default();
        }
        head_grads.reverse();
        // Through the global max: each (set, channel) sends its gradient to its argmax row.
        let m = tape.points;
        let n = b * m;
        let c_last = d_h.len() / b;
        let mut d_x = vec![0.0f32; n * c_last];
        for s in 0..b {
            for ch in 0..c_last {
                let r = tape.global_argmax[s * c_last + ch] as usize;
                d_x[(s * m + r) * c_last + ch] += d_h[s * c_last + ch];
            }
        }
        let mut backbone_grads = Vec::new();
        for (i, (layer, lt)) in self.backbone.iter().zip(&tape.backbone).enumerate().rev() {
            let c = layer.d_out;
            let width = d_x.len() / n;
            let d_act = if lt.dense {
                let mut d_act = vec![0.0f32; n * c];
                let mut pooled = vec![0.0f32; b * c];
                for (r, row) in d_x.chunks_exact(width).enumerate() {
                    d_act[r * c..(r + 1) * c].copy_from_slice(&row[..c]);
                    let s = r / m;
                    for (p, &v) in pooled[s * c..(s + 1) * c].iter_mut().zip(&row[c..]) {
                        *p += v;
                    }
                }
                for s in 0..b {
                    for ch in 0..c {
                        let r = lt.argmax[s * c + ch] as usize;
                        d_act[(s * m + r) * c + ch] += pooled[s * c + ch];
                    }
                }
                d_act
            } else {
                d_x.clone()
            };
            debug_assert_eq!(d_act.len(), n * c);
            let (g, dx) = layer.backward(lt, d_act, n, i > 0);
            backbone_grads.push(g);
            if let Some(mut dx) = dx {
                if lt.residual {
                    for (a, &v) in dx.iter_mut().zip(&d_x) {
                        *a += v;
                    }
                }
                d_x = dx;
            }
        }
        backbone_grads.reverse();
        let mut tensors = Vec::new();
        for g in &backbone_grads {
            tensors.push(g.w.clone());
            tensors.push(g.b.clone());
        }
        for g in backbone_grads {
            tensors.push(g.gamma);
            tensors.push(g.beta);
        }
        for g in &head_grads {
            tensors.push(g.w.clone());
            tensors.push(g.b.clone());
        }
        for g in head_grads {
            tensors.push(g.gamma);
            tensors.push(g.beta);
        }
        tensors.push(final_w);
        tensors.push(final_b);
        InitNetGrads { tensors }
    }
}
