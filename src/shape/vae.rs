//! The SDFEst shape VAE (method §1.1–1.2) as burn modules: [`SdfEncoder`], [`SdfDecoder`], [`SdfVae`].
//!
//! Tensor layout follows PyTorch: SDF volumes are `(B, 1, R, R, R)` with axes `(x, y, z)` (the
//! [`SdfGrid`] C order), latents are `(B, N)`. Burn 0.22 tensors carry no backend
//! type: the [`Device`] a tensor lives on picks the backend at run time (`Device::flex()` on the CPU,
//! `Device::flex().autodiff()` for training), so this code runs unchanged on a GPU device once burn's
//! feature for it is enabled.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv3d, Conv3dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::Device;
use burn::tensor::activation::relu;
use burn::tensor::{Distribution, Tensor, TensorData};

use super::grid::SdfGrid;

/// The latent size of every SDFEst shape model: the one constant for it in the crate (the fast decoder,
/// the fit, the initialization network and the records all use this).
pub const LATENT_SIZE: usize = 8;
/// The SDF resolution of every released SDFEst model (and the only one the architecture supports).
pub const SDFEST_RESOLUTION: usize = 64;
/// Widths of the decoder's fully connected layers after the latent (method §1.2).
pub const DECODER_FC_SIZES: [usize; 3] = [20, 50, 8192];
/// Channels of the decoder's first volume, `(16, 8, 8, 8)` from the last fc layer.
pub const DECODER_START_CHANNELS: usize = 16;
/// Side of the decoder's first volume.
pub const DECODER_START_SIZE: usize = 8;
/// Output channels of the decoder's four conv layers.
pub const DECODER_CONV_CHANNELS: [usize; 4] = [16, 8, 4, 1];
/// Kernel sizes of the decoder's four conv layers.
pub const DECODER_CONV_KERNELS: [usize; 4] = [3, 3, 3, 1];
/// Spatial size each decoder conv layer expects at its input (the volume is resized to it first).
pub const DECODER_CONV_IN_SIZES: [usize; 4] = [8, 16, 32, 64];
/// Output channels of the encoder's three stride-2 conv layers.
pub const ENCODER_CONV_CHANNELS: [usize; 3] = [4, 8, 16];
/// Spatial side of the encoder's last feature volume at resolution 64 (64 → 31 → 15 → 7).
pub const ENCODER_FEATURE_SIZE: usize = 7;

/// Errors of the VAE configuration and of its inputs.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum VaeError {
    /// The latent size is zero.
    #[error("VAE latent size must be at least 1, got {0}")]
    ZeroLatent(usize),
    /// The resolution is not the one the architecture supports.
    #[error(
        "VAE resolution {found} is not supported: the SDFEst architecture (fc 8192 = 16·8³, conv sizes \
         8/16/32/64) only works at {SDFEST_RESOLUTION}"
    )]
    UnsupportedResolution {
        /// Resolution asked for.
        found: usize,
    },
    /// A latent vector has the wrong length.
    #[error("latent has {found} values where the model expects {expected}")]
    LatentLength {
        /// Model latent size.
        expected: usize,
        /// Given length.
        found: usize,
    },
    /// An input tensor has the wrong shape.
    #[error("{what} has shape {found:?} where {expected:?} is required")]
    Shape {
        /// Which input.
        what: &'static str,
        /// Required shape.
        expected: Vec<usize>,
        /// Given shape.
        found: Vec<usize>,
    },
    /// A tensor could not be read back from the device.
    #[error("reading a tensor back from the device failed: {0}")]
    Readback(String),
}

/// Hyperparameters of the shape VAE. [`VaeConfig::default`] is the SDFEst configuration (latent 8, 64³).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct VaeConfig {
    /// Latent size N.
    pub latent_size: usize,
    /// SDF grid resolution R (vertices per axis).
    pub resolution: usize,
}

impl Default for VaeConfig {
    fn default() -> Self {
        Self {
            latent_size: LATENT_SIZE,
            resolution: SDFEST_RESOLUTION,
        }
    }
}

impl VaeConfig {
    /// Checks that the architecture can be built with this configuration.
    pub fn validate(&self) -> Result<(), VaeError> {
        if self.latent_size == 0 {
            return Err(VaeError::ZeroLatent(self.latent_size));
        }
        if self.resolution != SDFEST_RESOLUTION {
            return Err(VaeError::UnsupportedResolution {
                found: self.resolution,
            });
        }
        Ok(())
    }

    /// Length of the flattened encoder features, `16·7³ = 5488` at resolution 64.
    pub fn encoder_feature_len(&self) -> usize {
        ENCODER_CONV_CHANNELS[2] * ENCODER_FEATURE_SIZE.pow(3)
    }
}

/// One output sample of a 1-D linear resize: `out = (1-λ)·x[i0] + λ·x[i1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResizeTap {
    /// First source index.
    pub i0: usize,
    /// Second source index (`min(i0+1, in-1)`).
    pub i1: usize,
    /// Weight of `i1`.
    pub lambda: f32,
}

/// The taps of PyTorch's `interpolate(mode="trilinear", align_corners=False)` along one axis (method §1.2):
/// `src = max(0, (d+0.5)·in/out − 0.5)`, `i0 = floor(src)`, `i1 = min(i0+1, in−1)`, `λ = src − i0`.
pub fn resize_taps(n_in: usize, n_out: usize) -> Vec<ResizeTap> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|d| {
            let src = ((d as f64 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (src.floor() as usize).min(n_in.saturating_sub(1));
            let i1 = (i0 + 1).min(n_in.saturating_sub(1));
            ResizeTap {
                i0,
                i1,
                lambda: (src - i0 as f64) as f32,
            }
        })
        .collect()
}

/// The `(n_out, n_in)` interpolation matrix of [`resize_taps`], row-major.
pub fn resize_matrix(n_in: usize, n_out: usize) -> Vec<f32> {
    let mut m = vec![0.0f32; n_out * n_in];
    for (d, t) in resize_taps(n_in, n_out).iter().enumerate() {
        m[d * n_in + t.i0] += 1.0 - t.lambda;
        m[d * n_in + t.i1] += t.lambda;
    }
    m
}

/// Separable trilinear resize (align_corners=False) of a `(B, C, D, H, W)` tensor to `(B, C, n, n, n)`,
/// as three matmuls with interpolation matrices so that autodiff differentiates it (burn's
/// `interpolate` is 2-D only).
pub fn trilinear_resize(x: Tensor<5>, n: usize) -> Tensor<5> {
    let [b, c, d, h, w] = x.dims();
    let device = x.device();
    let matrix = |n_in: usize| {
        Tensor::<2>::from_data(TensorData::new(resize_matrix(n_in, n), [n, n_in]), &device)
    };
    // W (z) axis: rows of length w times the transposed matrix.
    let x = x.reshape([b * c * d * h, w]).matmul(matrix(w).transpose());
    // H (y) axis: the matrix from the left, broadcast over (b, c, d).
    let x = matrix(h)
        .unsqueeze::<3>()
        .matmul(x.reshape([b * c * d, h, n]));
    // D (x) axis: the matrix from the left, broadcast over (b, c).
    let x = matrix(d)
        .unsqueeze::<3>()
        .matmul(x.reshape([b * c, d, n * n]));
    x.reshape([b, c, n, n, n])
}

/// Encoder (method §1.1): three stride-2, unpadded 3×3×3 convs with ReLU, flatten, and two linear heads.
#[derive(Module, Debug)]
pub struct SdfEncoder {
    /// `_features.{0,2,4}` in the PyTorch state dict (1→4→8→16 channels).
    pub features: Vec<Conv3d>,
    /// Linear head for the latent means, 5488 → N.
    pub linear_means: Linear,
    /// Linear head for the latent log variances, 5488 → N.
    pub linear_log_var: Linear,
}

impl SdfEncoder {
    /// A randomly initialised encoder (burn's default initialisers).
    pub fn new(config: &VaeConfig, device: &Device) -> Result<Self, VaeError> {
        config.validate()?;
        let mut features = Vec::with_capacity(ENCODER_CONV_CHANNELS.len());
        let mut c_in = 1;
        for &c_out in &ENCODER_CONV_CHANNELS {
            features.push(
                Conv3dConfig::new([c_in, c_out], [3, 3, 3])
                    .with_stride([2, 2, 2])
                    .init(device),
            );
            c_in = c_out;
        }
        let n = config.encoder_feature_len();
        Ok(Self {
            features,
            linear_means: LinearConfig::new(n, config.latent_size).init(device),
            linear_log_var: LinearConfig::new(n, config.latent_size).init(device),
        })
    }

    /// Latent means and log variances `(B, N)` of SDF volumes `(B, 1, 64, 64, 64)`.
    pub fn forward(&self, sdf: Tensor<5>) -> (Tensor<2>, Tensor<2>) {
        let mut x = sdf;
        for conv in &self.features {
            x = relu(conv.forward(x));
        }
        let x: Tensor<2> = x.flatten(1, 4);
        (
            self.linear_means.forward(x.clone()),
            self.linear_log_var.forward(x),
        )
    }
}

/// Decoder (method §1.2): fc 8→20→50→8192 (ReLU after each, the last included), view `(B,16,8,8,8)`,
/// then conv0..conv3 with trilinear resizes 6→16, 14→32, 30→64 before conv1..conv3.
#[derive(Module, Debug)]
pub struct SdfDecoder {
    /// `_fc_layers.{0,1,2}` in the PyTorch state dict.
    pub fc_layers: Vec<Linear>,
    /// `_conv_layers.{0,1,2,3}` in the PyTorch state dict.
    pub conv_layers: Vec<Conv3d>,
}

impl SdfDecoder {
    /// A randomly initialised decoder (burn's default initialisers).
    pub fn new(config: &VaeConfig, device: &Device) -> Result<Self, VaeError> {
        config.validate()?;
        let mut fc_layers = Vec::with_capacity(DECODER_FC_SIZES.len());
        let mut n_in = config.latent_size;
        for &n_out in &DECODER_FC_SIZES {
            fc_layers.push(LinearConfig::new(n_in, n_out).init(device));
            n_in = n_out;
        }
        let mut conv_layers = Vec::with_capacity(DECODER_CONV_CHANNELS.len());
        let mut c_in = DECODER_START_CHANNELS;
        for (&c_out, &k) in DECODER_CONV_CHANNELS.iter().zip(&DECODER_CONV_KERNELS) {
            conv_layers.push(Conv3dConfig::new([c_in, c_out], [k, k, k]).init(device));
            c_in = c_out;
        }
        Ok(Self {
            fc_layers,
            conv_layers,
        })
    }

    /// Latent size N this decoder takes.
    pub fn latent_size(&self) -> usize {
        self.fc_layers
            .first()
            .map(|l| l.weight.dims()[0])
            .unwrap_or(0)
    }

    /// SDF volumes `(B, 1, 64, 64, 64)` in normalized units from latents `(B, N)`.
    pub fn forward(&self, latent: Tensor<2>) -> Tensor<5> {
        let [b, _] = latent.dims();
        let mut x = latent;
        for fc in &self.fc_layers {
            x = relu(fc.forward(x));
        }
        let s = DECODER_START_SIZE;
        let mut v: Tensor<5> = x.reshape([b, DECODER_START_CHANNELS, s, s, s]);
        let last = self.conv_layers.len().saturating_sub(1);
        for (i, conv) in self.conv_layers.iter().enumerate() {
            let in_size = DECODER_CONV_IN_SIZES
                .get(i)
                .copied()
                .unwrap_or(SDFEST_RESOLUTION);
            if v.dims()[2] != in_size {
                v = trilinear_resize(v, in_size);
            }
            v = conv.forward(v);
            if i != last {
                v = relu(v);
            }
        }
        v
    }

    /// Decodes one latent vector into an [`SdfGrid`] (64³, normalized units).
    pub fn decode(&self, latent: &[f32], device: &Device) -> Result<SdfGrid, VaeError> {
        let n = self.latent_size();
        if latent.len() != n {
            return Err(VaeError::LatentLength {
                expected: n,
                found: latent.len(),
            });
        }
        let z = Tensor::<2>::from_data(TensorData::new(latent.to_vec(), [1, n]), device);
        let values = self
            .forward(z)
            .into_data()
            .try_into_vec::<f32>()
            .map_err(|e| VaeError::Readback(format!("{e:?}")))?;
        SdfGrid::new(values).map_err(|e| VaeError::Readback(e.to_string()))
    }
}

/// The whole VAE: encoder, reparameterization `z = mean + exp(0.5·log_var)·eps`, decoder.
#[derive(Module, Debug)]
pub struct SdfVae {
    /// The encoder.
    pub encoder: SdfEncoder,
    /// The decoder.
    pub decoder: SdfDecoder,
}

/// What one VAE forward pass returns.
#[derive(Debug, Clone)]
pub struct VaeOutput {
    /// Reconstructed SDF volumes `(B, 1, 64, 64, 64)`.
    pub reconstruction: Tensor<5>,
    /// Latent means `(B, N)`.
    pub mean: Tensor<2>,
    /// Latent log variances `(B, N)`.
    pub log_var: Tensor<2>,
    /// The sampled latents `(B, N)`.
    pub latent: Tensor<2>,
}

impl SdfVae {
    /// A randomly initialised VAE (burn's default initialisers).
    pub fn new(config: &VaeConfig, device: &Device) -> Result<Self, VaeError> {
        Ok(Self {
            encoder: SdfEncoder::new(config, device)?,
            decoder: SdfDecoder::new(config, device)?,
        })
    }

    /// Encode, sample with the given standard-normal noise `eps (B, N)`, decode.
    pub fn forward_with_noise(&self, sdf: Tensor<5>, eps: Tensor<2>) -> VaeOutput {
        let (mean, log_var) = self.encoder.forward(sdf);
        let latent = mean.clone() + log_var.clone().mul_scalar(0.5).exp() * eps;
        let reconstruction = self.decoder.forward(latent.clone());
        VaeOutput {
            reconstruction,
            mean,
            log_var,
            latent,
        }
    }

    /// Encode, sample `eps ~ N(0, I)` on the input's device, decode.
    pub fn forward(&self, sdf: Tensor<5>) -> VaeOutput {
        let [b, ..] = sdf.dims();
        let n = self.decoder.latent_size();
        let eps = Tensor::<2>::random([b, n], Distribution::Normal(0.0, 1.0), &sdf.device());
        self.forward_with_noise(sdf, eps)
    }
}

/// Replaces a parameter's value by a new trainable parameter (used when weights come from a state dict).
pub(crate) fn set_param<const D: usize>(param: &mut Param<Tensor<D>>, value: Tensor<D>) {
    *param = Param::from_tensor(value);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resize_taps_match_spec_check() {
        let taps = resize_taps(6, 16);
        let src: Vec<f32> = taps.iter().map(|t| t.i0 as f32 + t.lambda).collect();
        assert_eq!(src[0], 0.0);
        assert!((src[1] - 0.0625).abs() < 1e-7);
        assert!((src[2] - 0.4375).abs() < 1e-7);
        assert!((src[3] - 0.8125).abs() < 1e-7);
        assert!((src[15] - 5.3125).abs() < 1e-7);
        assert_eq!(taps[15].i1, 5);
        let m = resize_matrix(14, 32);
        for row in m.chunks(14) {
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn config_is_validated() {
        assert!(VaeConfig::default().validate().is_ok());
        assert_eq!(
            VaeConfig {
                latent_size: 0,
                resolution: 64
            }
            .validate(),
            Err(VaeError::ZeroLatent(0))
        );
        assert!(matches!(
            VaeConfig {
                latent_size: 8,
                resolution: 32
            }
            .validate(),
            Err(VaeError::UnsupportedResolution { found: 32 })
        ));
    }
}
