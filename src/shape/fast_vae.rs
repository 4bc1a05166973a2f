//! A hand-written f32 CPU training step for the SDFEst VAE (method §1.1–1.3): the loss of a batch and its
//! gradients with respect to every encoder and decoder weight, without burn's autodiff.
//!
//! - Encoder: the three stride-2 convs run on *phase-split* rows (even z values, then odd ones), so that
//!   each tap is a contiguous vector load and the stride-1 conv kernel serves them; their input gradients
//!   are full correlations of the zero-dilated output gradient with the flipped kernel; their weight
//!   gradients use the shared weight-gradient kernel.
//! - Decoder: [`FastDecoder`] forward and backward, including its weight gradients (the final 1×1 conv
//!   commutes with the last resize, see there).
//! - The loss is method §1.3: sums (not means) over the voxels and points of the batch, accumulated in f64.
//! - Samples run in parallel with rayon (and the kernels inside a sample are parallel over x slabs, which
//!   pays when the batch is smaller than the thread count). Each sample keeps its own gradient buffers;
//!   they are reduced in sample order, so results do not depend on the thread count. The fc weight
//!   gradients are formed once per batch as sums of outer products of the per-sample vectors.

use crate::shape::LATENT_SIZE;
use multiversion::multiversion;
use nalgebra::Point3;
use rayon::prelude::*;

use super::checkpoint::{StateDict, StateEntry, vae_keys};
use super::fast_decoder::{
    DecoderGrads, DecoderTape, FAST_RESOLUTION, FastDecoder, FastDecoderError,
};
use super::grid::{GridError, SdfGrid};
use super::kernels::{
    Conv, ConvJob, ConvKernel, RowOut, RowTaps, Vol, WGradJob, axpy, conv_backward, dot,
    nonzero_rows,
};
use super::vae::VaeConfig;

/// Weight of `L2_small` in the total loss (method §1.3).
pub const L2_SMALL_WEIGHT: f64 = 10.0;
/// Weight of `L2_large` in the total loss.
pub const L2_LARGE_WEIGHT: f64 = 1.0;
/// Weight of the surface-point term `L_pc` in the total loss.
pub const PC_WEIGHT: f64 = 1.0;
/// Voxels whose target |SDF| is below this (normalized units) belong to `L2_small`, the others to
/// `L2_large` (method §1.3, δ = 0.1).
pub const SMALL_SDF_THRESHOLD: f32 = 0.1;

/// Channels of the encoder volumes: input, after conv 0, 1, 2.
const E_CH: [usize; 4] = [1, 4, 8, 16];
/// Sides of the encoder volumes (64 → 31 → 15 → 7).
const E_N: [usize; 4] = [64, 31, 15, 7];
/// Vector width (z lanes) of each encoder conv's output rows.
const E_LANES: [usize; 3] = [32, 16, 8];
/// Length of the flattened encoder features, 16·7³.
const FEATURES: usize = 16 * 7 * 7 * 7;
/// Index of the first decoder entry in the [`vae_keys`] order.
const DECODER_ENTRY: usize = 10;

/// Start of the odd values in a phase-split row read by a conv with `lanes`-wide output rows.
const fn split_h(lanes: usize) -> usize {
    lanes + 1
}

/// Row stride of a phase-split row read by a conv with `lanes`-wide output rows.
const fn split_rs(lanes: usize) -> usize {
    2 * lanes + 1
}

/// Errors of the fast VAE.
#[derive(Debug, thiserror::Error)]
pub enum FastVaeError {
    /// A state-dict entry is missing, has the wrong shape or holds non-finite values.
    #[error("state dict entry `{key}`: {message}")]
    StateDict {
        /// The PyTorch key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The batch holds no sample.
    #[error("the training batch is empty")]
    EmptyBatch,
    /// A target SDF has the wrong resolution.
    #[error("sample {sample}: target SDF: {cause}")]
    Target {
        /// Index in the batch.
        sample: usize,
        /// Cause.
        cause: GridError,
    },
    /// The reparameterization noise holds NaN or infinity.
    #[error("sample {sample}: reparameterization noise eps[{index}] is not finite ({value})")]
    NonFiniteNoise {
        /// Index in the batch.
        sample: usize,
        /// Latent index.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A surface point holds NaN or infinity.
    #[error("sample {sample}: surface point {index} is not finite ({point:?})")]
    NonFinitePoint {
        /// Index in the batch.
        sample: usize,
        /// Point index.
        index: usize,
        /// The point.
        point: [f32; 3],
    },
    /// The KLD weight is NaN or infinite.
    #[error("the KLD weight is not finite ({0})")]
    NonFiniteKldWeight(f32),
    /// The encoder produced non-finite latent statistics (diverged weights).
    #[error("sample {sample}: the encoder's {what} is not finite (diverged weights?)")]
    NonFiniteEncoding {
        /// Index in the batch.
        sample: usize,
        /// `"mean"` or `"log variance"`.
        what: &'static str,
    },
    /// The decoder failed (non-finite latent or output).
    #[error("sample {sample}: decoder: {cause}")]
    Decoder {
        /// Index in the batch.
        sample: usize,
        /// Cause.
        cause: FastDecoderError,
    },
}

/// One training sample.
#[derive(Debug, Clone, Copy)]
pub struct VaeSample<'a> {
    /// The target SDF, 64³, normalized units.
    pub target: &'a SdfGrid,
    /// Standard-normal reparameterization noise: `z = mean + exp(0.5·log_var)·eps`.
    pub eps: [f32; LATENT_SIZE],
    /// Surface points in normalized object coordinates where the reconstruction should be 0 (the
    /// `L_pc` term; points outside the grid contribute nothing, method §5.3).
    pub surface_points: &'a [[f32; 3]],
}

/// The method §1.3 loss terms of a batch, each a sum over the batch.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VaeLossTerms {
    /// `Σ (recon − target)²` over voxels with `|target| < 0.1`.
    pub l2_small: f64,
    /// `Σ (recon − target)²` over voxels with `|target| ≥ 0.1`.
    pub l2_large: f64,
    /// `Σ recon(p)²` over the surface points (trilinear, 0 outside the grid).
    pub pc: f64,
    /// `−0.5 Σ (1 + log_var − mean² − exp(log_var))`.
    pub kld: f64,
    /// `10·l2_small + l2_large + pc + kld_weight·kld`.
    pub total: f64,
}

impl VaeLossTerms {
    fn add(&mut self, o: &VaeLossTerms) {
        self.l2_small += o.l2_small;
        self.l2_large += o.l2_large;
        self.pc += o.pc;
        self.kld += o.kld;
    }
}

/// The encoder weights, packed for the kernels.
#[derive(Debug, Clone)]
struct FastEncoder {
    conv: [Conv; 3],
    /// `linear_means` / `linear_log_var` weights in PyTorch layout `(8, 5488)`, and biases.
    wm: Vec<f32>,
    bm: Vec<f32>,
    wl: Vec<f32>,
    bl: Vec<f32>,
}

/// The SDFEst VAE as hand-written f32 CPU kernels for training: [`FastVae::loss_and_gradients`].
#[derive(Debug, Clone)]
pub struct FastVae {
    /// The weights as given, in [`vae_keys`] order (what [`FastVae::to_state_dict`] returns).
    params: StateDict,
    encoder: FastEncoder,
    decoder: FastDecoder,
    kernel: ConvKernel,
}

/// What the encoder's backward pass needs.
struct EncoderTape {
    x: Vol,
    nz_x: Vec<bool>,
    a0: Vol,
    nz_a0: Vec<bool>,
    a1: Vol,
    nz_a1: Vec<bool>,
    feat: Vec<f32>,
}

/// The forward pass of one sample.
struct SampleForward {
    enc: EncoderTape,
    mean: [f32; LATENT_SIZE],
    log_var: [f32; LATENT_SIZE],
    eps: [f32; LATENT_SIZE],
    dec: DecoderTape,
    terms: VaeLossTerms,
    /// ∂ total / ∂ reconstruction, 64³.
    grad_recon: Vec<f32>,
}

/// The gradients of one sample.
struct SampleGrads {
    terms: VaeLossTerms,
    enc_w: [Vec<f32>; 3],
    enc_b: [Vec<f32>; 3],
    feat: Vec<f32>,
    g_mean: [f32; LATENT_SIZE],
    g_log_var: [f32; LATENT_SIZE],
    dec: DecoderGrads,
    fc_in: [Vec<f32>; 3],
}

impl FastVae {
    /// The VAE from a full-VAE PyTorch-layout state dict (every key of [`vae_keys`], method §1.2, with its
    /// shape; values finite). Extra keys are ignored. This copies and repacks every weight (about 3 ms),
    /// which is what a trainer does after each optimizer step.
    pub fn from_state_dict(dict: &StateDict) -> Result<Self, FastVaeError> {
        let keys = vae_keys(&VaeConfig::default());
        let mut entries = Vec::with_capacity(keys.len());
        for (key, shape) in keys {
            let bad = |message: String| FastVaeError::StateDict {
                key: key.clone(),
                message,
            };
            let e = dict.get(&key).ok_or_else(|| bad("missing".into()))?;
            let n: usize = shape.iter().product();
            if e.shape != shape || e.values.len() != n {
                return Err(bad(format!(
                    "shape {:?} with {} values where {shape:?} is required",
                    e.shape,
                    e.values.len()
                )));
            }
            if let Some(i) = e.values.iter().position(|v| !v.is_finite()) {
                return Err(bad(format!("value {i} is not finite ({})", e.values[i])));
            }
            entries.push(e.clone());
        }
        let params = StateDict { entries };
        let v = |i: usize| params.entries[i].values.as_slice();
        let encoder = FastEncoder {
            conv: [
                Conv::new(E_CH[0], E_CH[1], v(0), v(1)),
                Conv::new(E_CH[1], E_CH[2], v(2), v(3)),
                Conv::new(E_CH[2], E_CH[3], v(4), v(5)),
            ],
            wm: v(6).to_vec(),
            bm: v(7).to_vec(),
            wl: v(8).to_vec(),
            bl: v(9).to_vec(),
        };
        let decoder = FastDecoder::from_state_dict(&params, "decoder.").map_err(|e| {
            FastVaeError::StateDict {
                key: "decoder.*".into(),
                message: e.to_string(),
            }
        })?;
        Ok(Self {
            params,
            encoder,
            decoder,
            kernel: ConvKernel::Auto,
        })
    }

    /// The weights as a PyTorch-layout state dict, exactly the [`vae_keys`] order (what
    /// `SdfVae::from_state_dict` and the original checkpoints use).
    pub fn to_state_dict(&self) -> StateDict {
        self.params.clone()
    }

    /// The same VAE restricted to `kernel` (for tests and comparisons; results agree to rounding).
    pub fn with_kernel(mut self, kernel: ConvKernel) -> Self {
        self.kernel = kernel;
        self.decoder = self.decoder.with_kernel(kernel);
        self
    }

    /// The decoder part.
    pub fn decoder(&self) -> &FastDecoder {
        &self.decoder
    }

    /// Latent means and log variances of a 64³ SDF (normalized units).
    pub fn encode(
        &self,
        target: &SdfGrid,
    ) -> Result<([f32; LATENT_SIZE], [f32; LATENT_SIZE]), FastVaeError> {
        target
            .require_resolution(FAST_RESOLUTION)
            .map_err(|cause| FastVaeError::Target { sample: 0, cause })?;
        let (_, mean, log_var) = self.encoder_forward(target.values());
        Ok((mean, log_var))
    }

    /// The method §1.3 loss of a batch (no gradients), e.g. for validation.
    pub fn loss(
        &self,
        batch: &[VaeSample<'_>],
        kld_weight: f32,
    ) -> Result<VaeLossTerms, FastVaeError> {
        validate(batch, kld_weight)?;
        let terms = batch
            .par_iter()
            .enumerate()
            .map(|(i, s)| self.forward_sample(i, s, kld_weight).map(|f| f.terms))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(total(&terms, kld_weight))
    }

    /// The method §1.3 loss of a batch and its gradients with respect to every weight, as a state dict
    /// with the keys and shapes of [`to_state_dict`](Self::to_state_dict) (PyTorch layout).
    ///
    /// `kld_weight` multiplies the KLD term (method: 0 during the warm-up, 3 after).
    pub fn loss_and_gradients(
        &self,
        batch: &[VaeSample<'_>],
        kld_weight: f32,
    ) -> Result<(VaeLossTerms, StateDict), FastVaeError> {
        validate(batch, kld_weight)?;
        let grads = batch
            .par_iter()
            .enumerate()
            .map(|(i, s)| {
                let f = self.forward_sample(i, s, kld_weight)?;
                self.backward_sample(i, f, kld_weight)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let terms: Vec<VaeLossTerms> = grads.iter().map(|g| g.terms).collect();
        Ok((total(&terms, kld_weight), self.reduce(&grads)))
    }

    fn encoder_forward(
        &self,
        target: &[f32],
    ) -> (EncoderTape, [f32; LATENT_SIZE], [f32; LATENT_SIZE]) {
        let enc = &self.encoder;
        let k = self.kernel;
        let x = split_input(target);
        let nz_x = nonzero_rows(&x);
        let split_out = |l: usize| RowOut {
            rs: split_rs(E_LANES[l + 1]),
            split: Some(split_h(E_LANES[l + 1])),
        };
        let a0 = enc_conv(k, &enc.conv[0], 0, &x, &nz_x, split_out(0)).run::<2, 4, 4, 2>();
        let nz_a0 = nonzero_rows(&a0);
        let a1 = enc_conv(k, &enc.conv[1], 1, &a0, &nz_a0, split_out(1)).run::<4, 2, 8, 1>();
        let nz_a1 = nonzero_rows(&a1);
        let dense = RowOut {
            rs: E_N[3],
            split: None,
        };
        let a2 = enc_conv(k, &enc.conv[2], 2, &a1, &nz_a1, dense).run::<8, 1, 8, 0>();
        // Flatten C order (channel, x, y, z).
        let n = E_N[3];
        let mut feat = vec![0.0f32; FEATURES];
        for (c, fc) in feat.chunks_exact_mut(n * n * n).enumerate() {
            for (x, fx) in fc.chunks_exact_mut(n * n).enumerate() {
                for (y, fy) in fx.chunks_exact_mut(n).enumerate() {
                    fy.copy_from_slice(&a2.data[a2.idx(x, c, y, 0)..][..n]);
                }
            }
        }
        let head = |w: &[f32], b: &[f32]| -> [f32; LATENT_SIZE] {
            std::array::from_fn(|o| dot(&w[o * FEATURES..(o + 1) * FEATURES], &feat) + b[o])
        };
        let mean = head(&enc.wm, &enc.bm);
        let log_var = head(&enc.wl, &enc.bl);
        (
            EncoderTape {
                x,
                nz_x,
                a0,
                nz_a0,
                a1,
                nz_a1,
                feat,
            },
            mean,
            log_var,
        )
    }

    fn forward_sample(
        &self,
        sample: usize,
        s: &VaeSample<'_>,
        kld_weight: f32,
    ) -> Result<SampleForward, FastVaeError> {
        let (enc, mean, log_var) = self.encoder_forward(s.target.values());
        if mean.iter().any(|v| !v.is_finite()) {
            return Err(FastVaeError::NonFiniteEncoding {
                sample,
                what: "mean",
            });
        }
        if log_var.iter().any(|v| !v.is_finite()) {
            return Err(FastVaeError::NonFiniteEncoding {
                sample,
                what: "log variance",
            });
        }
        let z: [f32; LATENT_SIZE] =
            std::array::from_fn(|i| mean[i] + (0.5 * log_var[i]).exp() * s.eps[i]);
        let (recon, dec) = self
            .decoder
            .forward_with_tape(&z)
            .map_err(|cause| FastVaeError::Decoder { sample, cause })?;
        let mut grad_recon = Vec::new();
        let (l2_small, l2_large) = grid_loss(recon.values(), s.target.values(), &mut grad_recon);
        let pc = point_loss(&recon, s.surface_points, &mut grad_recon);
        let kld = mean
            .iter()
            .zip(&log_var)
            .map(|(&m, &lv)| {
                let (m, lv) = (m as f64, lv as f64);
                -0.5 * (1.0 + lv - m * m - lv.exp())
            })
            .sum();
        let mut terms = VaeLossTerms {
            l2_small,
            l2_large,
            pc,
            kld,
            total: 0.0,
        };
        terms.total = total(&[terms], kld_weight).total;
        Ok(SampleForward {
            enc,
            mean,
            log_var,
            eps: s.eps,
            dec,
            terms,
            grad_recon,
        })
    }

    fn backward_sample(
        &self,
        sample: usize,
        f: SampleForward,
        kld_weight: f32,
    ) -> Result<SampleGrads, FastVaeError> {
        let dec = self
            .decoder
            .backward_with_weights(&f.dec, &f.grad_recon)
            .map_err(|cause| FastVaeError::Decoder { sample, cause })?;
        // Through the reparameterization and the KLD.
        let mut g_mean = [0.0f32; LATENT_SIZE];
        let mut g_log_var = [0.0f32; LATENT_SIZE];
        for i in 0..LATENT_SIZE {
            let (m, lv, gz) = (f.mean[i], f.log_var[i], dec.latent[i]);
            let sigma = (0.5 * lv).exp();
            g_mean[i] = gz + kld_weight * m;
            g_log_var[i] = gz * f.eps[i] * 0.5 * sigma + kld_weight * 0.5 * (lv.exp() - 1.0);
        }
        let (enc_w, enc_b) = self.encoder_backward(&f.enc, &g_mean, &g_log_var);
        let fc_in = f.dec.fc_inputs().map(|v| v.to_vec());
        Ok(SampleGrads {
            terms: f.terms,
            enc_w,
            enc_b,
            feat: f.enc.feat,
            g_mean,
            g_log_var,
            dec,
            fc_in,
        })
    }

    /// Weight and bias gradients of the three encoder convs.
    fn encoder_backward(
        &self,
        t: &EncoderTape,
        g_mean: &[f32; LATENT_SIZE],
        g_log_var: &[f32; LATENT_SIZE],
    ) -> ([Vec<f32>; 3], [Vec<f32>; 3]) {
        let enc = &self.encoder;
        let k = self.kernel;
        // Feature gradient through both heads, masked by the last ReLU, into (x, c, y, z) rows of 8.
        let mut df = vec![0.0f32; FEATURES];
        for o in 0..LATENT_SIZE {
            axpy(
                &mut df,
                g_mean[o],
                &enc.wm[o * FEATURES..(o + 1) * FEATURES],
            );
            axpy(
                &mut df,
                g_log_var[o],
                &enc.wl[o * FEATURES..(o + 1) * FEATURES],
            );
        }
        let n = E_N[3];
        let mut g2 = Vol::zeros(E_CH[3], n, E_LANES[2]);
        for (c, (dc, fc)) in df
            .chunks_exact(n * n * n)
            .zip(t.feat.chunks_exact(n * n * n))
            .enumerate()
        {
            for x in 0..n {
                for y in 0..n {
                    let src = (x * n + y) * n;
                    let j = g2.idx(x, c, y, 0);
                    for ((g, &d), &f) in g2.data[j..j + n]
                        .iter_mut()
                        .zip(&dc[src..src + n])
                        .zip(&fc[src..src + n])
                    {
                        *g = if f > 0.0 { d } else { 0.0 };
                    }
                }
            }
        }
        let nz_g2 = nonzero_rows(&g2);
        let (w2, b2) = enc_wgrad(k, 2, &t.a1, &t.nz_a1, &g2, &nz_g2).run::<4, 1, 4, 0>();
        // conv 2's input gradient, masked by conv 1's ReLU.
        let (d2, nz_d2) = dilate_pad(&g2, &nz_g2, E_N[2] + 3);
        let mut g1 = conv_backward::<4, 2, 8, 1>(k, &d2, &nz_d2, &enc.conv[2], E_N[2], E_LANES[1]);
        mask_split(&mut g1, &t.a1, split_h(E_LANES[2]));
        let nz_g1 = nonzero_rows(&g1);
        let (w1, b1) = enc_wgrad(k, 1, &t.a0, &t.nz_a0, &g1, &nz_g1).run::<2, 2, 4, 1>();
        // conv 1's input gradient, masked by conv 0's ReLU.
        let (d1, nz_d1) = dilate_pad(&g1, &nz_g1, E_N[1] + 3);
        let mut g0 = conv_backward::<2, 4, 4, 2>(k, &d1, &nz_d1, &enc.conv[1], E_N[1], E_LANES[0]);
        mask_split(&mut g0, &t.a0, split_h(E_LANES[1]));
        let nz_g0 = nonzero_rows(&g0);
        let (w0, b0) = enc_wgrad(k, 0, &t.x, &t.nz_x, &g0, &nz_g0).run::<1, 4, 4, 2>();
        ([w0, w1, w2], [b0, b1, b2])
    }

    /// Sums the per-sample gradients (in sample order) into a state dict in [`vae_keys`] order.
    fn reduce(&self, grads: &[SampleGrads]) -> StateDict {
        let mut out: Vec<StateEntry> = self
            .params
            .entries
            .iter()
            .map(|e| StateEntry {
                key: e.key.clone(),
                shape: e.shape.clone(),
                values: Vec::new(),
            })
            .collect();
        let sum = |f: &dyn Fn(&SampleGrads) -> &[f32], n: usize| -> Vec<f32> {
            let mut acc = vec![0.0f64; n];
            for g in grads {
                for (a, &v) in acc.iter_mut().zip(f(g)) {
                    *a += v as f64;
                }
            }
            acc.into_iter().map(|v| v as f32).collect()
        };
        let len = |i: usize| self.params.entries[i].values.len();
        // Encoder convs.
        for l in 0..3 {
            out[2 * l].values = sum(&|g| &g.enc_w[l], len(2 * l));
            out[2 * l + 1].values = sum(&|g| &g.enc_b[l], len(2 * l + 1));
        }
        // Encoder heads: Σ_b g_b ⊗ feat_b.
        let feats: Vec<&[f32]> = grads.iter().map(|g| g.feat.as_slice()).collect();
        let gm: Vec<&[f32]> = grads.iter().map(|g| &g.g_mean[..]).collect();
        let gl: Vec<&[f32]> = grads.iter().map(|g| &g.g_log_var[..]).collect();
        out[6].values = outer_sum(&gm, &feats, LATENT_SIZE, FEATURES);
        out[7].values = sum(&|g| &g.g_mean, LATENT_SIZE);
        out[8].values = outer_sum(&gl, &feats, LATENT_SIZE, FEATURES);
        out[9].values = sum(&|g| &g.g_log_var, LATENT_SIZE);
        // Decoder fc layers: Σ_b g_out_b ⊗ input_b, PyTorch layout (out, in).
        for l in 0..3 {
            let gs: Vec<&[f32]> = grads.iter().map(|g| g.dec.fc_out[l].as_slice()).collect();
            let xs: Vec<&[f32]> = grads.iter().map(|g| g.fc_in[l].as_slice()).collect();
            let (rows, cols) = match self.params.entries[DECODER_ENTRY + 2 * l].shape[..] {
                [r, c] => (r, c),
                _ => (0, 0),
            };
            out[DECODER_ENTRY + 2 * l].values = outer_sum(&gs, &xs, rows, cols);
            out[DECODER_ENTRY + 2 * l + 1].values = sum(&|g| &g.dec.fc_out[l], rows);
        }
        // Decoder convs.
        for l in 0..4 {
            let i = DECODER_ENTRY + 6 + 2 * l;
            out[i].values = sum(&|g| &g.dec.conv_w[l], len(i));
            out[i + 1].values = sum(&|g| &g.dec.conv_b[l], len(i + 1));
        }
        StateDict { entries: out }
    }
}

/// The forward job of encoder conv `l` (stride 2 on phase-split rows, ReLU).
fn enc_conv<'a>(
    kernel: ConvKernel,
    conv: &'a Conv,
    l: usize,
    input: &'a Vol,
    nz: &'a [bool],
    out: RowOut,
) -> ConvJob<'a> {
    ConvJob {
        input,
        nz,
        w: &conv.fwd,
        co_total: conv.co,
        bias: Some(&conv.bias),
        relu: true,
        kernel,
        n_out: E_N[l + 1],
        taps: RowTaps::split(split_h(E_LANES[l])),
        out,
    }
}

/// The weight-gradient job of encoder conv `l` (output gradient unpadded, rows in z order).
fn enc_wgrad<'a>(
    kernel: ConvKernel,
    l: usize,
    input: &'a Vol,
    nz_in: &'a [bool],
    grad: &'a Vol,
    nz_g: &'a [bool],
) -> WGradJob<'a> {
    WGradJob {
        input,
        nz_in,
        grad,
        nz_g,
        pad: 0,
        n_out: E_N[l + 1],
        taps: RowTaps::split(split_h(E_LANES[l])),
        kernel,
    }
}

fn validate(batch: &[VaeSample<'_>], kld_weight: f32) -> Result<(), FastVaeError> {
    if batch.is_empty() {
        return Err(FastVaeError::EmptyBatch);
    }
    if !kld_weight.is_finite() {
        return Err(FastVaeError::NonFiniteKldWeight(kld_weight));
    }
    for (sample, s) in batch.iter().enumerate() {
        s.target
            .require_resolution(FAST_RESOLUTION)
            .map_err(|cause| FastVaeError::Target { sample, cause })?;
        if let Some((index, &value)) = s.eps.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(FastVaeError::NonFiniteNoise {
                sample,
                index,
                value,
            });
        }
        if let Some((index, &point)) = s
            .surface_points
            .iter()
            .enumerate()
            .find(|(_, p)| p.iter().any(|v| !v.is_finite()))
        {
            return Err(FastVaeError::NonFinitePoint {
                sample,
                index,
                point,
            });
        }
    }
    Ok(())
}

/// The batch sums of the per-sample terms and the weighted total.
fn total(terms: &[VaeLossTerms], kld_weight: f32) -> VaeLossTerms {
    let mut t = VaeLossTerms::default();
    for s in terms {
        t.add(s);
    }
    t.total = L2_SMALL_WEIGHT * t.l2_small
        + L2_LARGE_WEIGHT * t.l2_large
        + PC_WEIGHT * t.pc
        + kld_weight as f64 * t.kld;
    t
}

/// `(L2_small, L2_large)` of one sample, and their gradient with respect to the reconstruction
/// written into `grad` (replacing its contents). The squares are summed in f32 over 16 lanes per block of 256 voxels, and the
/// block sums in f64 (vectorised; the f32 partial sums hold at most 16 terms each).
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn grid_loss(recon: &[f32], target: &[f32], grad: &mut Vec<f32>) -> (f64, f64) {
    const L: usize = 16;
    const BLOCK: usize = 256;
    // Appended block by block (the 64³ gradient is written once, not zeroed first).
    grad.clear();
    grad.reserve(recon.len());
    let mut block = [0.0f32; BLOCK];
    let (ws, wl) = (
        (2.0 * L2_SMALL_WEIGHT) as f32,
        (2.0 * L2_LARGE_WEIGHT) as f32,
    );
    let (mut small, mut large) = (0.0f64, 0.0f64);
    for (r, t) in recon.chunks(BLOCK).zip(target.chunks(BLOCK)) {
        let g = &mut block[..r.len().min(t.len())];
        let mut s = [0.0f32; L];
        let mut l = [0.0f32; L];
        let (rc, tc, gc) = (r.chunks_exact(L), t.chunks_exact(L), g.chunks_exact_mut(L));
        let (rr, tr) = (rc.remainder(), tc.remainder());
        let done = r.len() - rr.len();
        for ((r, t), g) in rc.zip(tc).zip(gc) {
            for k in 0..L {
                let e = r[k] - t[k];
                let is_small = t[k].abs() < SMALL_SDF_THRESHOLD;
                // Adding 0 rather than branching keeps the loop vectorisable.
                s[k] += if is_small { e * e } else { 0.0 };
                l[k] += if is_small { 0.0 } else { e * e };
                g[k] = e * if is_small { ws } else { wl };
            }
        }
        for ((&r, &t), g) in rr.iter().zip(tr).zip(g.iter_mut().skip(done)) {
            let e = r - t;
            if t.abs() < SMALL_SDF_THRESHOLD {
                s[0] += e * e;
                *g = e * ws;
            } else {
                l[0] += e * e;
                *g = e * wl;
            }
        }
        grad.extend_from_slice(g);
        small += s.iter().map(|&v| v as f64).sum::<f64>();
        large += l.iter().map(|&v| v as f64).sum::<f64>();
    }
    (small, large)
}

/// `L_pc` of one sample (trilinear values of the reconstruction at the points, 0 outside the grid,
/// method §5.3), its gradient added into `grad`.
fn point_loss(recon: &SdfGrid, points: &[[f32; 3]], grad: &mut [f32]) -> f64 {
    let mut pc = 0.0;
    for p in points {
        let q = Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        if let Some(s) = recon.sample_inside(&q) {
            pc += s.value * s.value;
            for (&c, &w) in s.corners.iter().zip(&s.weights) {
                if let Some(g) = grad.get_mut(c) {
                    *g += (PC_WEIGHT * 2.0 * s.value * w) as f32;
                }
            }
        }
    }
    pc
}

/// The 64³ target as phase-split rows for the first stride-2 conv.
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn split_input(target: &[f32]) -> Vol {
    const N: usize = E_N[0];
    const H: usize = split_h(E_LANES[0]);
    const RS: usize = split_rs(E_LANES[0]);
    // Appended row by row (written once, not zeroed first).
    let mut data = Vec::with_capacity(N * N * RS);
    let mut row = [0.0f32; RS];
    for src in target.chunks_exact(N) {
        // Fixed sizes so that the deinterleave compiles to shuffles.
        if let Ok(src) = <&[f32; N]>::try_from(src) {
            let (even, odd) = row.split_at_mut(H);
            for k in 0..N / 2 {
                even[k] = src[2 * k];
                odd[k] = src[2 * k + 1];
            }
        }
        data.extend_from_slice(&row);
    }
    data.resize(N * N * RS, 0.0);
    Vol {
        c: 1,
        n: N,
        rs: RS,
        data,
    }
}

/// The gradient of a stride-2 conv's output, zero-dilated (value `(x, y, z)` at `2·(x, y, z) + 2`) and
/// padded by 2, with row stride `rs`: the input of the full correlation that gives the input gradient.
/// Also its nonzero-row flags, from those of `g` (`nz_g`).
fn dilate_pad(g: &Vol, nz_g: &[bool], rs: usize) -> (Vol, Vec<bool>) {
    let n = g.n;
    let mut d = Vol::zeros(g.c, 2 * n + 3, rs);
    let mut nz = vec![false; d.n * d.c * d.n];
    for x in 0..n {
        for c in 0..g.c {
            for y in 0..n {
                let row = (x * g.c + c) * n + y;
                if !nz_g.get(row).copied().unwrap_or(true) {
                    continue;
                }
                let src = &g.data[g.idx(x, c, y, 0)..][..n];
                let base = d.idx(2 + 2 * x, c, 2 + 2 * y, 2);
                for (z, &v) in src.iter().enumerate() {
                    d.data[base + 2 * z] = v;
                }
                nz[((2 + 2 * x) * d.c + c) * d.n + 2 + 2 * y] = true;
            }
        }
    }
    (d, nz)
}

/// Zeroes the gradient `g` (rows in z order) where the phase-split ReLU output `act` is not positive.
fn mask_split(g: &mut Vol, act: &Vol, h: usize) {
    let n = g.n;
    for x in 0..n {
        for c in 0..g.c {
            for y in 0..n {
                let gi = g.idx(x, c, y, 0);
                let ai = act.idx(x, c, y, 0);
                let (even, odd) = act.data[ai..ai + act.rs].split_at(h.min(act.rs));
                let row = &mut g.data[gi..gi + n];
                let mask = |gv: &mut f32, &a: &f32| {
                    if a <= 0.0 {
                        *gv = 0.0;
                    }
                };
                row.iter_mut()
                    .step_by(2)
                    .zip(even)
                    .for_each(|(g, a)| mask(g, a));
                row.iter_mut()
                    .skip(1)
                    .step_by(2)
                    .zip(odd)
                    .for_each(|(g, a)| mask(g, a));
            }
        }
    }
}

/// `Σ_b g_b ⊗ x_b` as a row-major `(rows, cols)` matrix, rows in parallel.
fn outer_sum(gs: &[&[f32]], xs: &[&[f32]], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; rows * cols];
    const ROWS_PER_TASK: usize = 64;
    out.par_chunks_mut(ROWS_PER_TASK * cols.max(1))
        .enumerate()
        .for_each(|(chunk, dst)| {
            for (r, row) in dst.chunks_exact_mut(cols.max(1)).enumerate() {
                let o = chunk * ROWS_PER_TASK + r;
                for (g, x) in gs.iter().zip(xs) {
                    let gv = g.get(o).copied().unwrap_or(0.0);
                    if gv != 0.0 {
                        for (d, &xv) in row.iter_mut().zip(x.iter()) {
                            *d += gv * xv;
                        }
                    }
                }
            }
        });
    out
}
