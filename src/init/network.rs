//! The SDFEst initialization network (method §3.1–3.2) as burn modules: a PointNet-like backbone over the
//! view's centred points (OpenGL camera frame) and a head that predicts the latent shape, the position
//! relative to the centroid, the scale and one logit per SO(3) grid cell.
//!
//! Batch norm follows PyTorch's `BatchNorm1d` exactly (eps 1e-5, momentum 0.1, running variance updated with
//! the *unbiased* batch variance), which burn's `BatchNorm` does not (it keeps the biased one). Training
//! statistics are used on an autodiff device, the running statistics otherwise ([`Module::valid`] turns a
//! trained network into an inference one).
//!
//! Widths are a configuration ([`InitNetConfig`]): the default is the SDFEst architecture (1,132,108
//! parameters at G = 576); the shipped models use narrower widths because they are trained on 2 CPU cores
//! (see each model card).

use burn::module::{Module, Param, RunningState};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::Device;
use burn::tensor::activation::relu;
use burn::tensor::{Tensor, TensorData};

use crate::shape::StateDict;

/// PyTorch `BatchNorm1d` epsilon.
pub const BN_EPSILON: f64 = 1e-5;
/// PyTorch `BatchNorm1d` momentum of the running statistics.
pub const BN_MOMENTUM: f64 = 0.1;
use crate::shape::LATENT_SIZE;
/// Outputs before the orientation logits: latent (8), position (3), scale (1).
pub const NON_ORIENTATION_OUTPUTS: usize = LATENT_SIZE + 4;

/// Errors of the network configuration and inputs.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InitNetError {
    /// A width list is empty or holds a zero.
    #[error("initialization network {what} widths {widths:?} must be non-empty and positive")]
    Widths {
        /// Backbone or head.
        what: &'static str,
        /// The widths given.
        widths: Vec<usize>,
    },
    /// No orientation cells.
    #[error("initialization network needs at least one orientation cell")]
    NoCells,
    /// A point set is empty or not a multiple of 3 values.
    #[error("point set with {0} values: it must hold at least one point of 3 coordinates")]
    Points(usize),
    /// A tensor could not be read back.
    #[error("reading a tensor back from the device failed: {0}")]
    Readback(String),
    /// A state dict does not fit the configuration.
    #[error("initialization network weights do not fit the architecture: {0}")]
    StateDict(String),
    /// Training targets do not fit the batch or the grid.
    #[error("training targets do not match the batch size or the orientation grid")]
    Targets,
    /// Inference was asked for on an autodiff device.
    #[error(
        "inference needs a plain device: on an autodiff device batch norm uses the batch's statistics"
    )]
    TrainingDevice,
    /// A training batch of one set.
    #[error("a training batch needs at least 2 sets (batch norm over the batch)")]
    TrainingBatch,
}

/// Architecture of the initialization network.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct InitNetConfig {
    /// Output widths of the backbone's per-point layers; the last is the global feature size.
    pub backbone: Vec<usize>,
    /// Widths of the head's hidden layers.
    pub head: Vec<usize>,
    /// Concatenate each hidden point feature with its max over the points (method §3.1 `dense`).
    pub dense: bool,
    /// Add the previous layer's output where the shapes match (method §3.1 `residual`).
    pub residual: bool,
    /// Number of SO(3) grid cells (orientation logits), 576 for grid resolution 1.
    pub cells: usize,
}

impl Default for InitNetConfig {
    /// The SDFEst architecture (method §3.1–3.2) at G = 576.
    fn default() -> Self {
        Self {
            backbone: vec![128, 128, 128, 128, 1024],
            head: vec![512, 256, 128],
            dense: true,
            residual: true,
            cells: 576,
        }
    }
}

impl InitNetConfig {
    /// Checks the widths and the cell count.
    pub fn validate(&self) -> Result<(), InitNetError> {
        for (what, widths) in [("backbone", &self.backbone), ("head", &self.head)] {
            if widths.is_empty() || widths.contains(&0) {
                return Err(InitNetError::Widths {
                    what,
                    widths: widths.clone(),
                });
            }
        }
        if self.cells == 0 {
            return Err(InitNetError::NoCells);
        }
        Ok(())
    }

    /// Input width of each backbone layer: 3, then the previous width (doubled where dense).
    pub fn backbone_inputs(&self) -> Vec<usize> {
        let last = self.backbone.len() - 1;
        let mut inputs = vec![3];
        for &w in &self.backbone[..last] {
            inputs.push(if self.dense { 2 * w } else { w });
        }
        inputs
    }

    /// Width of the final layer: latent, position, scale and the logits.
    pub fn outputs(&self) -> usize {
        NON_ORIENTATION_OUTPUTS + self.cells
    }
}

/// PyTorch-compatible batch norm over the channel axis 1 of a `(N, C)` tensor.
#[derive(Module, Debug)]
pub struct TorchBatchNorm {
    /// Scale γ (PyTorch `weight`).
    pub weight: Param<Tensor<1>>,
    /// Shift β (PyTorch `bias`).
    pub bias: Param<Tensor<1>>,
    /// Running mean.
    pub running_mean: RunningState<Tensor<1>>,
    /// Running (unbiased) variance.
    pub running_var: RunningState<Tensor<1>>,
}

impl TorchBatchNorm {
    fn new(channels: usize, device: &Device) -> Self {
        Self {
            weight: Param::from_tensor(Tensor::ones([channels], device)),
            bias: Param::from_tensor(Tensor::zeros([channels], device)),
            running_mean: RunningState::new(Tensor::zeros([channels], device)),
            running_var: RunningState::new(Tensor::ones([channels], device)),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let device = x.device();
        if !device.is_autodiff() {
            return burn::tensor::module::batch_norm(
                x,
                self.weight.val(),
                self.bias.val(),
                self.running_mean.value().to_device(&device),
                self.running_var.value().to_device(&device),
                BN_EPSILON,
            );
        }
        let n = x.dims()[0];
        let result = burn::tensor::module::batch_norm_train(
            x,
            self.weight.val(),
            self.bias.val(),
            BN_EPSILON,
        );
        let unbiased = if n > 1 {
            n as f64 / (n - 1) as f64
        } else {
            1.0
        };
        let mean = self.running_mean.value_sync().to_device(&device);
        let var = self.running_var.value_sync().to_device(&device);
        let mean = mean
            .mul_scalar(1.0 - BN_MOMENTUM)
            .add(result.mean.detach().mul_scalar(BN_MOMENTUM));
        let var = var
            .mul_scalar(1.0 - BN_MOMENTUM)
            .add(result.variance.detach().mul_scalar(BN_MOMENTUM * unbiased));
        self.running_mean.update(mean.detach());
        self.running_var.update(var.detach());
        result.output
    }
}

/// The PointNet backbone (method §3.1): per-point Linear + BN + ReLU layers with dense max-pool
/// concatenation and residuals, then a max over the points.
#[derive(Module, Debug)]
pub struct PointNet {
    /// Per-point linear layers.
    pub linear_layers: Vec<Linear>,
    /// Their batch norms (over all points of all sets).
    pub bn_layers: Vec<TorchBatchNorm>,
    dense: bool,
    residual: bool,
}

impl PointNet {
    /// `points`: `(B, M, 3)` → global feature `(B, C_last)`.
    pub fn forward(&self, points: Tensor<3>) -> Tensor<2> {
        let [b, m, _] = points.dims();
        let last = self.linear_layers.len() - 1;
        let mut prev = points;
        for (i, (linear, bn)) in self.linear_layers.iter().zip(&self.bn_layers).enumerate() {
            let c_in = prev.dims()[2];
            let x = linear.forward(prev.clone().reshape([b * m, c_in]));
            let c = x.dims()[1];
            let x = relu(bn.forward(x)).reshape([b, m, c]);
            let mut out = if self.dense && i != last {
                let pooled = x.clone().max_dim(1).expand([b, m, c]);
                Tensor::cat(vec![x, pooled], 2)
            } else {
                x
            };
            if self.residual && prev.dims() == out.dims() {
                out = prev + out;
            }
            prev = out;
        }
        let c = prev.dims()[2];
        prev.max_dim(1).reshape([b, c])
    }
}

/// The head (method §3.2): Linear + BN + ReLU layers and the final layer without activation.
#[derive(Module, Debug)]
pub struct PoseHead {
    /// Hidden linear layers.
    pub linear_layers: Vec<Linear>,
    /// Their batch norms (over the batch).
    pub bn_layers: Vec<TorchBatchNorm>,
    /// `hidden → 8 + 4 + G`.
    pub final_layer: Linear,
}

impl PoseHead {
    /// `(B, C)` → `(B, 8 + 4 + G)`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let mut x = x;
        for (linear, bn) in self.linear_layers.iter().zip(&self.bn_layers) {
            x = relu(bn.forward(linear.forward(x)));
        }
        self.final_layer.forward(x)
    }
}

/// The initialization network (`SDFPoseNet` of method §3).
#[derive(Module, Debug)]
pub struct InitNet {
    /// Point backbone.
    pub backbone: PointNet,
    /// Prediction head.
    pub head: PoseHead,
}

/// Raw outputs for a batch, in the network's frame (OpenGL camera, relative to each set's centroid).
#[derive(Debug, Clone)]
pub struct InitNetOutput {
    /// `(B, 8)` latent shapes.
    pub latent: Tensor<2>,
    /// `(B, 3)` positions relative to the centroid, metres, OpenGL camera axes.
    pub position: Tensor<2>,
    /// `(B, 1)` scales (half the SDF cube side), metres; unconstrained.
    pub scale: Tensor<2>,
    /// `(B, G)` orientation logits (softmax at inference only).
    pub logits: Tensor<2>,
}

fn linear(d_in: usize, d_out: usize, device: &Device) -> Linear {
    LinearConfig::new(d_in, d_out).init(device)
}

impl InitNet {
    /// A network with burn's default (Kaiming-uniform) initialization.
    pub fn new(config: &InitNetConfig, device: &Device) -> Result<Self, InitNetError> {
        config.validate()?;
        let inputs = config.backbone_inputs();
        let backbone = PointNet {
            linear_layers: inputs
                .iter()
                .zip(&config.backbone)
                .map(|(&i, &o)| linear(i, o, device))
                .collect(),
            bn_layers: config
                .backbone
                .iter()
                .map(|&c| TorchBatchNorm::new(c, device))
                .collect(),
            dense: config.dense,
            residual: config.residual,
        };
        let mut d_in = *config.backbone.last().unwrap_or(&1);
        let mut linear_layers = Vec::new();
        for &w in &config.head {
            linear_layers.push(linear(d_in, w, device));
            d_in = w;
        }
        let head = PoseHead {
            linear_layers,
            bn_layers: config
                .head
                .iter()
                .map(|&c| TorchBatchNorm::new(c, device))
                .collect(),
            final_layer: linear(d_in, config.outputs(), device),
        };
        Ok(Self { backbone, head })
    }

    /// A network from a PyTorch-layout state dict (the keys of
    /// [`init_net_keys`](super::fast_net::init_net_keys); `num_batches_tracked` is ignored).
    pub fn from_state_dict(
        config: &InitNetConfig,
        dict: &StateDict,
        device: &Device,
    ) -> Result<Self, InitNetError> {
        let mut net = Self::new(config, device)?;
        let get = |key: String, shape: Vec<usize>| -> Result<Vec<f32>, InitNetError> {
            let e = dict
                .get(&key)
                .ok_or_else(|| InitNetError::StateDict(format!("missing entry {key}")))?;
            if e.shape != shape {
                return Err(InitNetError::StateDict(format!(
                    "{key}: shape {:?} where {shape:?} is required",
                    e.shape
                )));
            }
            Ok(e.values.clone())
        };
        let t1 =
            |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v.clone(), [v.len()]), device);
        let set_linear = |l: &mut Linear, prefix: &str| -> Result<(), InitNetError> {
            let [d_in, d_out] = l.weight.dims();
            let w = get(format!("{prefix}.weight"), vec![d_out, d_in])?;
            let w = Tensor::<2>::from_data(TensorData::new(w, [d_out, d_in]), device).transpose();
            l.weight = Param::from_tensor(w);
            let b = get(format!("{prefix}.bias"), vec![d_out])?;
            l.bias = Some(Param::from_tensor(t1(b)));
            Ok(())
        };
        let set_bn = |bn: &mut TorchBatchNorm, prefix: &str| -> Result<(), InitNetError> {
            let [c] = bn.weight.dims();
            bn.weight = Param::from_tensor(t1(get(format!("{prefix}.weight"), vec![c])?));
            bn.bias = Param::from_tensor(t1(get(format!("{prefix}.bias"), vec![c])?));
            bn.running_mean =
                RunningState::new(t1(get(format!("{prefix}.running_mean"), vec![c])?));
            bn.running_var = RunningState::new(t1(get(format!("{prefix}.running_var"), vec![c])?));
            Ok(())
        };
        for (i, l) in net.backbone.linear_layers.iter_mut().enumerate() {
            set_linear(l, &format!("_backbone._linear_layers.{i}"))?;
        }
        for (i, bn) in net.backbone.bn_layers.iter_mut().enumerate() {
            set_bn(bn, &format!("_backbone._bn_layers.{i}"))?;
        }
        for (i, l) in net.head.linear_layers.iter_mut().enumerate() {
            set_linear(l, &format!("_head._linear_layers.{i}"))?;
        }
        for (i, bn) in net.head.bn_layers.iter_mut().enumerate() {
            set_bn(bn, &format!("_head._bn_layers.{i}"))?;
        }
        set_linear(&mut net.head.final_layer, "_head._final_layer")?;
        Ok(net)
    }

    /// `points`: `(B, M, 3)` centred point sets (OpenGL camera frame, metres).
    pub fn forward(&self, points: Tensor<3>) -> InitNetOutput {
        let out = self.head.forward(self.backbone.forward(points));
        let [b, n] = out.dims();
        InitNetOutput {
            latent: out.clone().slice([0..b, 0..LATENT_SIZE]),
            position: out.clone().slice([0..b, LATENT_SIZE..LATENT_SIZE + 3]),
            scale: out
                .clone()
                .slice([0..b, LATENT_SIZE + 3..NON_ORIENTATION_OUTPUTS]),
            logits: out.slice([0..b, NON_ORIENTATION_OUTPUTS..n]),
        }
    }

    /// One point set through the network in eval mode: `points` are `(x, y, z)` triples, centred, in the
    /// OpenGL camera frame. Returns (latent, position, scale, logits) as f64 vectors.
    pub fn predict(&self, points: &[f32], device: &Device) -> Result<RawPrediction, InitNetError> {
        if points.is_empty() || !points.len().is_multiple_of(3) {
            return Err(InitNetError::Points(points.len()));
        }
        if device.is_autodiff() {
            // Batch norm would use the statistics of this one set (and overwrite the running ones).
            return Err(InitNetError::TrainingDevice);
        }
        let m = points.len() / 3;
        let x = Tensor::<3>::from_data(TensorData::new(points.to_vec(), [1, m, 3]), device);
        let out = self.forward(x);
        let read = |t: Tensor<2>| -> Result<Vec<f64>, InitNetError> {
            t.into_data()
                .convert::<f64>()
                .try_into_vec::<f64>()
                .map_err(|e| InitNetError::Readback(format!("{e:?}")))
        };
        Ok(RawPrediction {
            latent: read(out.latent)?,
            position: read(out.position)?,
            scale: read(out.scale)?[0],
            logits: read(out.logits)?,
        })
    }
}

/// One view's raw network output (network frame: OpenGL camera, relative to the centroid).
#[derive(Debug, Clone, PartialEq)]
pub struct RawPrediction {
    /// Latent shape.
    pub latent: Vec<f64>,
    /// Position relative to the centroid, metres, OpenGL camera axes.
    pub position: Vec<f64>,
    /// Scale (half the SDF cube side), metres.
    pub scale: f64,
    /// Orientation logits, one per grid cell.
    pub logits: Vec<f64>,
}
