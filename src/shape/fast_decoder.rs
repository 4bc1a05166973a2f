//! A hand-written CPU kernel for the SDFEst decoder (method §1.2) at its fixed layer sizes: forward pass and
//! vector-Jacobian product with respect to the latent, for latent-shape optimisation.
//!
//! It computes exactly what [`SdfDecoder::forward`] computes, in f32, reordered for speed:
//! - the final 1×1 conv (4→1 channels) commutes with the last trilinear resize (the resize is linear per
//!   channel and its weights sum to 1, so the bias passes through), so it runs on 30³ before the 30→64
//!   resize, which then moves one channel instead of four;
//! - each resize is separable (x, then y, then z) and computed per output x slab;
//! - the 3×3×3 convs are direct convolutions vectorised along z, with all output channels of a row held in
//!   registers, and skip input rows that are entirely zero (ReLU output, or zero gradient rows);
//! - the backward convs are the same kernel with flipped, transposed weights on zero-padded gradients;
//! - work is split over x slabs with rayon; the inner loops are compiled for AVX-512/AVX2+FMA and picked
//!   at run time (the kernels are shared with [`FastVae`](super::FastVae), in `kernels.rs`).
//!
//! `FastDecoder::backward_with_weights` also returns the gradients of every decoder weight, for the
//! fast VAE training step.
//!
//! Volumes are stored `(x, channel, y, z)` with a padded z row stride, so that an x slab is contiguous
//! (one rayon task) and a row can be read as a fixed-width vector.

use super::checkpoint::StateDict;
use super::grid::SdfGrid;
pub use super::kernels::ConvKernel;
use super::kernels::{
    Conv, RowTaps, TAPS, Vol, WGradJob, axpy, conv_backward, conv_forward, conv_tangent, conv1x1,
    dense_linear, dense_relu, dense_transpose, dot_f64, mask_pad, nonzero_rows, relu_mask, resize,
    resize_transpose, sum_f64,
};
use super::vae::{ResizeTap, SdfDecoder, resize_taps};

use super::vae::LATENT_SIZE;
/// Output resolution.
pub const FAST_RESOLUTION: usize = 64;
/// Number of output voxels, 64³.
pub const FAST_VOXELS: usize = FAST_RESOLUTION * FAST_RESOLUTION * FAST_RESOLUTION;

const FC: [usize; 4] = [LATENT_SIZE, 20, 50, 8192];
// (channels in, channels out, input side) of conv0..conv2; conv3 is 4→1, 1×1.
const C0: (usize, usize, usize) = (16, 16, 8);
const C1: (usize, usize, usize) = (16, 8, 16);
const C2: (usize, usize, usize) = (8, 4, 32);
/// Vector widths (z lanes) of each conv's output rows: the output side rounded up to 8.
const W0: usize = 8;
const W1: usize = 16;
const W2: usize = 32;

/// Errors of the fast decoder.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FastDecoderError {
    /// The burn decoder does not have the SDFEst layer sizes.
    #[error("decoder parameter `{name}` has {found} values where the fast kernel needs {expected}")]
    Architecture {
        /// Parameter.
        name: String,
        /// Values needed.
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// A parameter could not be read back from its device.
    #[error("reading decoder parameter `{name}` failed: {message}")]
    Readback {
        /// Parameter.
        name: String,
        /// Cause.
        message: String,
    },
    /// The latent holds NaN or infinity.
    #[error("latent value {index} is not finite ({value})")]
    NonFiniteLatent {
        /// Index.
        index: usize,
        /// Value.
        value: f32,
    },
    /// The output gradient does not have 64³ values.
    #[error("SDF gradient has {found} values where {FAST_VOXELS} (64³) are required")]
    GradientLength {
        /// Given length.
        found: usize,
    },
    /// The decoded grid is not finite (weights or latent too large).
    #[error("decoded SDF is invalid: {0}")]
    Output(String),
    /// A state dict lacks a decoder key.
    #[error("state dict has no key `{key}` (the SDFEst decoder needs it, method §1.2)")]
    MissingKey {
        /// The PyTorch key.
        key: String,
    },
}

/// The decoder's intermediate values that the backward pass needs (ReLU masks, and the conv and fc
/// inputs for the weight gradients), from [`FastDecoder::forward_with_tape`].
#[derive(Debug, Clone)]
pub struct DecoderTape {
    z: [f32; LATENT_SIZE],
    /// The 30³ field before the last resize.
    s: Vol,
    h: [Vec<f32>; 3],
    /// Conv inputs (the fc output viewed as a volume, and the two resized volumes) with their
    /// nonzero-row flags.
    v0: Vol,
    r1: Vol,
    r2: Vol,
    nz: [Vec<bool>; 3],
    a1: Vol,
    a2: Vol,
    a3: Vol,
}

impl DecoderTape {
    /// The inputs of fc0, fc1, fc2: the latent and the first two ReLU outputs.
    pub(crate) fn fc_inputs(&self) -> [&[f32]; 3] {
        [&self.z, &self.h[0], &self.h[1]]
    }
}

/// The decoder's first-order expansion at one latent, from [`FastDecoder::linearize`]: the field before
/// the last (linear) resize and its derivative along each latent axis, 30³ values each.
#[derive(Debug, Clone)]
pub struct LinearizedDecoder {
    z0: [f32; LATENT_SIZE],
    s0: Vol,
    ds: [Vec<f32>; LATENT_SIZE],
}

impl LinearizedDecoder {
    /// The latent it was linearized at.
    pub fn latent(&self) -> &[f32; LATENT_SIZE] {
        &self.z0
    }
}

/// Gradients of one decoder pass with respect to the latent and every weight, from
/// [`FastDecoder::backward_with_weights`].
#[derive(Debug, Clone)]
pub(crate) struct DecoderGrads {
    /// With respect to the latent.
    pub latent: [f32; LATENT_SIZE],
    /// With respect to the pre-activation outputs of fc0, fc1, fc2 (ReLU-masked): the bias gradients,
    /// and with the fc inputs ([`DecoderTape::fc_inputs`]) the weight gradients as outer products.
    pub fc_out: [Vec<f32>; 3],
    /// conv0..conv3 weight gradients, PyTorch layout `(co, ci, k, k, k)`.
    pub conv_w: [Vec<f32>; 4],
    /// conv0..conv3 bias gradients.
    pub conv_b: [Vec<f32>; 4],
}

/// The SDFEst decoder as a hand-written f32 CPU kernel, built from a burn [`SdfDecoder`]'s weights or a
/// PyTorch-layout [`StateDict`].
#[derive(Debug, Clone)]
pub struct FastDecoder {
    /// fc weights in burn layout `(in, out)` row-major, and biases.
    fc_w: [Vec<f32>; 3],
    fc_b: [Vec<f32>; 3],
    conv: [Conv; 3],
    w3: [f32; 4],
    b3: f32,
    taps: [Vec<ResizeTap>; 3],
    kernel: ConvKernel,
}

/// (channels in, channels out, kernel values) of conv0..conv3.
const CONV_SHAPES: [(usize, usize, usize); 4] = [
    (C0.0, C0.1, TAPS),
    (C1.0, C1.1, TAPS),
    (C2.0, C2.1, TAPS),
    (4, 1, 1),
];

fn read_param(
    name: &str,
    t: burn::tensor::Tensor<1>,
    expected: usize,
) -> Result<Vec<f32>, FastDecoderError> {
    let v = t
        .into_data()
        .try_into_vec::<f32>()
        .map_err(|e| FastDecoderError::Readback {
            name: name.to_string(),
            message: format!("{e:?}"),
        })?;
    if v.len() != expected {
        return Err(FastDecoderError::Architecture {
            name: name.to_string(),
            expected,
            found: v.len(),
        });
    }
    Ok(v)
}

impl FastDecoder {
    /// Copies the weights of a burn decoder with the SDFEst architecture (latent 8, 64³).
    pub fn from_decoder(decoder: &SdfDecoder) -> Result<Self, FastDecoderError> {
        let arch = |name: &str, expected: usize, found: usize| FastDecoderError::Architecture {
            name: name.to_string(),
            expected,
            found,
        };
        if decoder.fc_layers.len() != 3 {
            return Err(arch("fc_layers", 3, decoder.fc_layers.len()));
        }
        if decoder.conv_layers.len() != 4 {
            return Err(arch("conv_layers", 4, decoder.conv_layers.len()));
        }
        let mut fc_w: [Vec<f32>; 3] = Default::default();
        let mut fc_b: [Vec<f32>; 3] = Default::default();
        for (i, fc) in decoder.fc_layers.iter().enumerate() {
            let name = format!("fc_layers.{i}");
            fc_w[i] = read_param(
                &format!("{name}.weight"),
                fc.weight.val().flatten(0, 1),
                FC[i] * FC[i + 1],
            )?;
            let b = fc
                .bias
                .as_ref()
                .ok_or_else(|| arch(&format!("{name}.bias"), FC[i + 1], 0))?;
            fc_b[i] = read_param(&format!("{name}.bias"), b.val(), FC[i + 1])?;
        }
        let mut convs = Vec::with_capacity(4);
        for (i, conv) in decoder.conv_layers.iter().enumerate() {
            let (ci, co, k) = CONV_SHAPES[i];
            let name = format!("conv_layers.{i}");
            let w = read_param(
                &format!("{name}.weight"),
                conv.weight.val().flatten(0, 4),
                co * ci * k,
            )?;
            let b = conv
                .bias
                .as_ref()
                .ok_or_else(|| arch(&format!("{name}.bias"), co, 0))?;
            let b = read_param(&format!("{name}.bias"), b.val(), co)?;
            convs.push((w, b));
        }
        Ok(Self::from_parts(fc_w, fc_b, &convs))
    }

    /// Copies the decoder weights of a PyTorch-layout state dict: the method §1.2 keys after `prefix`
    /// (`"decoder."` for a full-VAE dict, `""` for a decoder dict).
    pub fn from_state_dict(dict: &StateDict, prefix: &str) -> Result<Self, FastDecoderError> {
        let get = |key: String, expected: usize| -> Result<&[f32], FastDecoderError> {
            let e = dict
                .get(&key)
                .ok_or_else(|| FastDecoderError::MissingKey { key: key.clone() })?;
            if e.values.len() != expected || e.shape.iter().product::<usize>() != expected {
                return Err(FastDecoderError::Architecture {
                    name: key,
                    expected,
                    found: e.values.len(),
                });
            }
            Ok(&e.values)
        };
        let mut fc_w: [Vec<f32>; 3] = Default::default();
        let mut fc_b: [Vec<f32>; 3] = Default::default();
        for i in 0..3 {
            let (n_in, n_out) = (FC[i], FC[i + 1]);
            // PyTorch (out, in) → (in, out).
            let w = get(format!("{prefix}_fc_layers.{i}.weight"), n_in * n_out)?;
            let mut t = vec![0.0f32; n_in * n_out];
            for (o, row) in w.chunks_exact(n_in).enumerate() {
                for (k, &v) in row.iter().enumerate() {
                    t[k * n_out + o] = v;
                }
            }
            fc_w[i] = t;
            fc_b[i] = get(format!("{prefix}_fc_layers.{i}.bias"), n_out)?.to_vec();
        }
        let mut convs = Vec::with_capacity(4);
        for (i, &(ci, co, k)) in CONV_SHAPES.iter().enumerate() {
            let w = get(format!("{prefix}_conv_layers.{i}.weight"), co * ci * k)?;
            let b = get(format!("{prefix}_conv_layers.{i}.bias"), co)?;
            convs.push((w.to_vec(), b.to_vec()));
        }
        Ok(Self::from_parts(fc_w, fc_b, &convs))
    }

    /// From fc weights in `(in, out)` layout and PyTorch-layout conv weights (lengths checked by the
    /// callers).
    fn from_parts(
        fc_w: [Vec<f32>; 3],
        fc_b: [Vec<f32>; 3],
        convs: &[(Vec<f32>, Vec<f32>)],
    ) -> Self {
        let conv = |i: usize| {
            let (ci, co, _) = CONV_SHAPES[i];
            convs.get(i).map_or_else(
                || Conv::new(ci, co, &[], &[]),
                |(w, b)| Conv::new(ci, co, w, b),
            )
        };
        let w3 = convs.get(3).map_or(&[][..], |c| &c.0[..]);
        let b3 = convs
            .get(3)
            .and_then(|c| c.1.first())
            .copied()
            .unwrap_or(0.0);
        let w3v = |k: usize| w3.get(k).copied().unwrap_or(0.0);
        Self {
            fc_w,
            fc_b,
            conv: [conv(0), conv(1), conv(2)],
            w3: [w3v(0), w3v(1), w3v(2), w3v(3)],
            b3,
            taps: [resize_taps(6, 16), resize_taps(14, 32), resize_taps(30, 64)],
            kernel: ConvKernel::Auto,
        }
    }

    /// The same decoder restricted to `kernel` (for tests and comparisons; results agree to rounding).
    pub fn with_kernel(mut self, kernel: ConvKernel) -> Self {
        self.kernel = kernel;
        self
    }

    /// Decodes a latent into the 64³ SDF grid (normalized units).
    pub fn forward(&self, latent: &[f32; LATENT_SIZE]) -> Result<SdfGrid, FastDecoderError> {
        self.forward_with_tape(latent).map(|(g, _)| g)
    }

    /// Decodes a latent and keeps what [`backward`](Self::backward) needs, so that one optimisation
    /// iteration decodes once and back-propagates once.
    pub fn forward_with_tape(
        &self,
        latent: &[f32; LATENT_SIZE],
    ) -> Result<(SdfGrid, DecoderTape), FastDecoderError> {
        if let Some((index, &value)) = latent.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(FastDecoderError::NonFiniteLatent { index, value });
        }
        // fc layers, ReLU after each (the last included).
        let h0 = dense_relu(latent, &self.fc_w[0], &self.fc_b[0]);
        let h1 = dense_relu(&h0, &self.fc_w[1], &self.fc_b[1]);
        let h2 = dense_relu(&h1, &self.fc_w[2], &self.fc_b[2]);
        // View (16, 8, 8, 8) C order → (x, c, y, z) with row stride W0 + 2.
        let v0 = fc_volume(&h2);
        let nz0 = nonzero_rows(&v0);
        let a1 = conv_forward::<8, 1, 8, 0>(self.kernel, &v0, &nz0, &self.conv[0], C0.2 - 2);
        let r1 = resize(&a1, 16, W1 + 2, &self.taps[0]);
        let nz1 = nonzero_rows(&r1);
        let a2 = conv_forward::<4, 2, 8, 1>(self.kernel, &r1, &nz1, &self.conv[1], 14);
        let r2 = resize(&a2, 32, W2 + 2, &self.taps[1]);
        let nz2 = nonzero_rows(&r2);
        let a3 = conv_forward::<2, 4, 4, 2>(self.kernel, &r2, &nz2, &self.conv[2], 30);
        let s = conv1x1(&a3, &self.w3, self.b3);
        let grid = self.last_resize(&s)?;
        Ok((
            grid,
            DecoderTape {
                s,
                z: *latent,
                h: [h0, h1, h2],
                v0,
                r1,
                r2,
                nz: [nz0, nz1, nz2],
                a1,
                a2,
                a3,
            },
        ))
    }

    /// The 30³ field before the last resize, as the 64³ grid.
    fn last_resize(&self, s: &Vol) -> Result<SdfGrid, FastDecoderError> {
        let out = resize(s, FAST_RESOLUTION, FAST_RESOLUTION, &self.taps[2]);
        SdfGrid::new(out.data).map_err(|e| FastDecoderError::Output(e.to_string()))
    }

    /// Decodes `latent` and linearizes the decoder there: its exact grid, and a [`LinearizedDecoder`]
    /// that decodes nearby latents by the first-order expansion (one forward pass and one tangent pass
    /// per latent dimension, forward mode with the ReLU masks of this pass).
    pub fn linearize(
        &self,
        latent: &[f32; LATENT_SIZE],
    ) -> Result<(SdfGrid, LinearizedDecoder), FastDecoderError> {
        let (grid, tape) = self.forward_with_tape(latent)?;
        let k = self.kernel;
        let tangents: Vec<Vec<f32>> = (0..LATENT_SIZE)
            .map(|i| {
                // fc layers: the i-th row of fc0's weights, then linear maps masked by each ReLU.
                let n0 = FC[1];
                let mut t0 = self.fc_w[0][i * n0..(i + 1) * n0].to_vec();
                relu_mask(&mut t0, &tape.h[0]);
                let mut t1 = dense_linear(&t0, &self.fc_w[1], FC[2]);
                relu_mask(&mut t1, &tape.h[1]);
                let mut t2 = dense_linear(&t1, &self.fc_w[2], FC[3]);
                relu_mask(&mut t2, &tape.h[2]);
                let v0 = fc_volume(&t2);
                let a1 = conv_tangent::<8, 1, 8, 0>(k, &v0, &self.conv[0], C0.2 - 2, &tape.a1);
                let r1 = resize(&a1, 16, W1 + 2, &self.taps[0]);
                let a2 = conv_tangent::<4, 2, 8, 1>(k, &r1, &self.conv[1], 14, &tape.a2);
                let r2 = resize(&a2, 32, W2 + 2, &self.taps[1]);
                let a3 = conv_tangent::<2, 4, 4, 2>(k, &r2, &self.conv[2], 30, &tape.a3);
                conv1x1(&a3, &self.w3, 0.0).data
            })
            .collect();
        let mut ds: [Vec<f32>; LATENT_SIZE] = Default::default();
        for (d, t) in ds.iter_mut().zip(tangents) {
            *d = t;
        }
        Ok((
            grid,
            LinearizedDecoder {
                z0: *latent,
                s0: tape.s,
                ds,
            },
        ))
    }

    /// The grid of `latent` by the first-order expansion `lin` (exact at its own latent, and wherever the
    /// decoder's ReLU pattern is that of its latent: the decoder is piecewise linear in the latent).
    pub fn decode_linearized(
        &self,
        lin: &LinearizedDecoder,
        latent: &[f32; LATENT_SIZE],
    ) -> Result<SdfGrid, FastDecoderError> {
        if let Some((index, &value)) = latent.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(FastDecoderError::NonFiniteLatent { index, value });
        }
        let mut s = lin.s0.clone();
        for ((&z, &z0), d) in latent.iter().zip(&lin.z0).zip(&lin.ds) {
            let step = z - z0;
            if step != 0.0 {
                axpy(&mut s.data, step, d);
            }
        }
        self.last_resize(&s)
    }

    /// The vector-Jacobian product of the linearized decoder: `(∂ sdf / ∂ latent)ᵀ · grad_sdf` with the
    /// Jacobian at `lin`'s latent.
    pub fn backward_linearized(
        &self,
        lin: &LinearizedDecoder,
        grad_sdf: &[f32],
    ) -> Result<[f32; LATENT_SIZE], FastDecoderError> {
        if grad_sdf.len() != FAST_VOXELS {
            return Err(FastDecoderError::GradientLength {
                found: grad_sdf.len(),
            });
        }
        let n = FAST_RESOLUTION;
        let g_s = resize_transpose(grad_sdf, (1, n, n), 30, &self.taps[2]);
        let mut latent = [0.0f32; LATENT_SIZE];
        for (g, d) in latent.iter_mut().zip(&lin.ds) {
            *g = dot_f64(&g_s.data, d) as f32;
        }
        Ok(latent)
    }

    /// Vector-Jacobian product: `(∂ sdf / ∂ latent)ᵀ · grad_sdf` for the pass recorded in `tape`, where
    /// `grad_sdf` is the gradient of a loss with respect to the 64³ output (C order `[x][y][z]`).
    pub fn backward(
        &self,
        tape: &DecoderTape,
        grad_sdf: &[f32],
    ) -> Result<[f32; LATENT_SIZE], FastDecoderError> {
        self.backward_impl(tape, grad_sdf, false).map(|g| g.latent)
    }

    /// Like [`backward`](Self::backward), and also the gradients of every decoder weight.
    pub(crate) fn backward_with_weights(
        &self,
        tape: &DecoderTape,
        grad_sdf: &[f32],
    ) -> Result<DecoderGrads, FastDecoderError> {
        self.backward_impl(tape, grad_sdf, true)
    }

    fn backward_impl(
        &self,
        tape: &DecoderTape,
        grad_sdf: &[f32],
        weights: bool,
    ) -> Result<DecoderGrads, FastDecoderError> {
        if grad_sdf.len() != FAST_VOXELS {
            return Err(FastDecoderError::GradientLength {
                found: grad_sdf.len(),
            });
        }
        let n = FAST_RESOLUTION;
        let k = self.kernel;
        let mut conv_w: [Vec<f32>; 4] = Default::default();
        let mut conv_b: [Vec<f32>; 4] = Default::default();
        // Through the 30→64 resize. The 1×1 conv commutes with it, so its weight gradient is
        // ⟨resizeᵀ g, a3_c⟩ and its bias gradient Σ g = Σ resizeᵀ g (the resize weights sum to 1).
        let g_s = resize_transpose(grad_sdf, (1, n, n), 30, &self.taps[2]);
        if weights {
            let a3 = &tape.a3;
            let plane = a3.n * a3.rs;
            let mut w3 = [0.0f64; 4];
            for x in 0..a3.n {
                let gs = &g_s.data[x * plane..][..plane];
                for (c, w) in w3.iter_mut().enumerate() {
                    *w += dot_f64(&a3.data[a3.idx(x, c, 0, 0)..][..plane], gs);
                }
            }
            conv_w[3] = w3.iter().map(|&v| v as f32).collect();
            conv_b[3] = vec![sum_f64(grad_sdf) as f32];
        }
        // Then conv2's ReLU; padded by 2 for the full conv.
        let g_p3 = mask_pad(&g_s, &tape.a3, Some(&self.w3), W2 + 2);
        let nz_p3 = nonzero_rows(&g_p3);
        if weights {
            (conv_w[2], conv_b[2]) =
                wgrad(k, &tape.r2, &tape.nz[2], &g_p3, &nz_p3, 30).run::<1, 4, 4, 2>();
        }
        let g_r2 = conv_backward::<2, 4, 8, 2>(k, &g_p3, &nz_p3, &self.conv[2], 32, 32);
        let g_a2 = resize_transpose(&g_r2.data, (g_r2.c, g_r2.n, g_r2.rs), 14, &self.taps[1]);
        let g_p2 = mask_pad(&g_a2, &tape.a2, None, W1 + 2);
        let nz_p2 = nonzero_rows(&g_p2);
        if weights {
            (conv_w[1], conv_b[1]) =
                wgrad(k, &tape.r1, &tape.nz[1], &g_p2, &nz_p2, 14).run::<2, 2, 4, 1>();
        }
        let g_r1 = conv_backward::<4, 2, 16, 1>(k, &g_p2, &nz_p2, &self.conv[1], 16, 16);
        let g_a1 = resize_transpose(&g_r1.data, (g_r1.c, g_r1.n, g_r1.rs), 6, &self.taps[0]);
        let g_p1 = mask_pad(&g_a1, &tape.a1, None, W0 + 2);
        let nz_p1 = nonzero_rows(&g_p1);
        if weights {
            (conv_w[0], conv_b[0]) =
                wgrad(k, &tape.v0, &tape.nz[0], &g_p1, &nz_p1, 6).run::<4, 1, 4, 0>();
        }
        let g_v0 = conv_backward::<8, 1, 8, 0>(k, &g_p1, &nz_p1, &self.conv[0], 8, 8);
        // Back to the fc layout (16, 8, 8, 8) C order, masked by the last fc ReLU.
        let (c0, n0) = (C0.0, C0.2);
        let mut g_h2 = vec![0.0f32; FC[3]];
        for c in 0..c0 {
            for x in 0..n0 {
                for y in 0..n0 {
                    let dst = ((c * n0 + x) * n0 + y) * n0;
                    let src = g_v0.idx(x, c, y, 0);
                    g_h2[dst..dst + n0].copy_from_slice(&g_v0.data[src..src + n0]);
                }
            }
        }
        relu_mask(&mut g_h2, &tape.h[2]);
        let mut g_h1 = dense_transpose(&g_h2, &self.fc_w[2], FC[2]);
        relu_mask(&mut g_h1, &tape.h[1]);
        let mut g_h0 = dense_transpose(&g_h1, &self.fc_w[1], FC[1]);
        relu_mask(&mut g_h0, &tape.h[0]);
        let g_z = dense_transpose(&g_h0, &self.fc_w[0], FC[0]);
        let mut latent = [0.0f32; LATENT_SIZE];
        latent.copy_from_slice(&g_z);
        Ok(DecoderGrads {
            latent,
            fc_out: [g_h0, g_h1, g_h2],
            conv_w,
            conv_b,
        })
    }

    /// Vector-Jacobian product at `latent` (decodes once, then back-propagates `grad_sdf`).
    pub fn vjp(
        &self,
        latent: &[f32; LATENT_SIZE],
        grad_sdf: &[f32],
    ) -> Result<[f32; LATENT_SIZE], FastDecoderError> {
        let (_, tape) = self.forward_with_tape(latent)?;
        self.backward(&tape, grad_sdf)
    }
}

/// The weight-gradient job of a decoder conv: stride 1, gradient from [`mask_pad`] (padded by 2).
fn wgrad<'a>(
    kernel: ConvKernel,
    input: &'a Vol,
    nz_in: &'a [bool],
    grad: &'a Vol,
    nz_g: &'a [bool],
    n_out: usize,
) -> WGradJob<'a> {
    WGradJob {
        input,
        nz_in,
        grad,
        nz_g,
        pad: 2,
        n_out,
        taps: RowTaps::DENSE,
        kernel,
    }
}

/// The last fc layer's output `(16, 8, 8, 8)` (C order) as a volume `(x, c, y, z)` with row stride W0 + 2.
fn fc_volume(h2: &[f32]) -> Vol {
    let (c0, n0) = (C0.0, C0.2);
    let mut v0 = Vol::zeros(c0, n0, W0 + 2);
    for c in 0..c0 {
        for x in 0..n0 {
            for y in 0..n0 {
                let src = ((c * n0 + x) * n0 + y) * n0;
                let dst = v0.idx(x, c, y, 0);
                v0.data[dst..dst + n0].copy_from_slice(&h2[src..src + n0]);
            }
        }
    }
    v0
}
