//! A hand-written CPU kernel for the SDFEst decoder (SPEC §1.2) at its fixed layer sizes: forward pass and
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
//!   at run time (`multiversion`).
//!
//! Volumes are stored `(x, channel, y, z)` with a padded z row stride, so that an x slab is contiguous
//! (one rayon task) and a row can be read as a fixed-width vector.

use multiversion::multiversion;
use rayon::prelude::*;

use super::grid::SdfGrid;
use super::vae::{ResizeTap, SdfDecoder, resize_taps};

/// Latent size the kernel is specialised to.
pub const FAST_LATENT: usize = 8;
/// Output resolution.
pub const FAST_RESOLUTION: usize = 64;
/// Number of output voxels, 64³.
pub const FAST_VOXELS: usize = FAST_RESOLUTION * FAST_RESOLUTION * FAST_RESOLUTION;

const FC: [usize; 4] = [FAST_LATENT, 20, 50, 8192];
// (channels in, channels out, input side) of conv0..conv2; conv3 is 4→1, 1×1.
const C0: (usize, usize, usize) = (16, 16, 8);
const C1: (usize, usize, usize) = (16, 8, 16);
const C2: (usize, usize, usize) = (8, 4, 32);
const TAPS: usize = 27;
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
}

/// A volume stored `(x, channel, y, z)`, z rows of stride `rs ≥ n` (the tail of each row is zero).
#[derive(Debug, Clone)]
struct Vol {
    c: usize,
    n: usize,
    rs: usize,
    data: Vec<f32>,
}

impl Vol {
    fn zeros(c: usize, n: usize, rs: usize) -> Self {
        Self {
            c,
            n,
            rs,
            data: vec![0.0; n * c * n * rs],
        }
    }
    #[inline]
    fn slab_len(&self) -> usize {
        self.c * self.n * self.rs
    }
    #[inline]
    fn idx(&self, x: usize, c: usize, y: usize, z: usize) -> usize {
        ((x * self.c + c) * self.n + y) * self.rs + z
    }
}

/// One 3×3×3 conv layer, weights packed for the kernel.
#[derive(Debug, Clone)]
struct Conv {
    ci: usize,
    co: usize,
    /// Forward: `[ci][tap][co]`.
    fwd: Vec<f32>,
    /// Backward (flipped, transposed): `[co][tap][ci]`.
    bwd: Vec<f32>,
    bias: Vec<f32>,
}

impl Conv {
    /// From PyTorch-layout weights `(co, ci, 3, 3, 3)`.
    fn new(ci: usize, co: usize, w: &[f32], bias: Vec<f32>) -> Self {
        let mut fwd = vec![0.0; ci * TAPS * co];
        let mut bwd = vec![0.0; co * TAPS * ci];
        for o in 0..co {
            for i in 0..ci {
                for t in 0..TAPS {
                    let v = w[(o * ci + i) * TAPS + t];
                    fwd[(i * TAPS + t) * co + o] = v;
                    bwd[(o * TAPS + (TAPS - 1 - t)) * ci + i] = v;
                }
            }
        }
        Self {
            ci,
            co,
            fwd,
            bwd,
            bias,
        }
    }
}

/// The decoder's intermediate values that the backward pass needs (ReLU masks), from
/// [`FastDecoder::forward_with_tape`].
#[derive(Debug, Clone)]
pub struct DecoderTape {
    h: [Vec<f32>; 3],
    a1: Vol,
    a2: Vol,
    a3: Vol,
}

/// Which conv kernel the fast decoder may use. [`ConvKernel::Auto`] picks the widest the CPU supports;
/// the others exist so that every code path can be tested on one machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ConvKernel {
    /// AVX-512 where available, else AVX2+FMA, else portable.
    #[default]
    Auto,
    /// AVX2+FMA where available, else portable.
    Avx2,
    /// Plain Rust loops.
    Portable,
}

/// The SDFEst decoder as a hand-written f32 CPU kernel, built from a burn [`SdfDecoder`]'s weights.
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
            let (ci, co, k) = match i {
                0 => (C0.0, C0.1, TAPS),
                1 => (C1.0, C1.1, TAPS),
                2 => (C2.0, C2.1, TAPS),
                _ => (4, 1, 1),
            };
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
        let (w3, b3) = (&convs[3].0, convs[3].1[0]);
        Ok(Self {
            fc_w,
            fc_b,
            conv: [
                Conv::new(C0.0, C0.1, &convs[0].0, convs[0].1.clone()),
                Conv::new(C1.0, C1.1, &convs[1].0, convs[1].1.clone()),
                Conv::new(C2.0, C2.1, &convs[2].0, convs[2].1.clone()),
            ],
            w3: [w3[0], w3[1], w3[2], w3[3]],
            b3,
            taps: [resize_taps(6, 16), resize_taps(14, 32), resize_taps(30, 64)],
            kernel: ConvKernel::Auto,
        })
    }

    /// The same decoder restricted to `kernel` (for tests and comparisons; results agree to rounding).
    pub fn with_kernel(mut self, kernel: ConvKernel) -> Self {
        self.kernel = kernel;
        self
    }

    /// Decodes a latent into the 64³ SDF grid (normalized units).
    pub fn forward(&self, latent: &[f32; FAST_LATENT]) -> Result<SdfGrid, FastDecoderError> {
        self.forward_with_tape(latent).map(|(g, _)| g)
    }

    /// Decodes a latent and keeps what [`backward`](Self::backward) needs, so that one optimisation
    /// iteration decodes once and back-propagates once.
    pub fn forward_with_tape(
        &self,
        latent: &[f32; FAST_LATENT],
    ) -> Result<(SdfGrid, DecoderTape), FastDecoderError> {
        if let Some((index, &value)) = latent.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(FastDecoderError::NonFiniteLatent { index, value });
        }
        // fc layers, ReLU after each (the last included).
        let h0 = dense_relu(latent, &self.fc_w[0], &self.fc_b[0]);
        let h1 = dense_relu(&h0, &self.fc_w[1], &self.fc_b[1]);
        let h2 = dense_relu(&h1, &self.fc_w[2], &self.fc_b[2]);
        // View (16, 8, 8, 8) C order → (x, c, y, z) with row stride W0 + 2.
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
        let a1 = conv_forward::<8, 1, 8, 0>(self.kernel, &v0, &self.conv[0], n0 - 2);
        let r1 = resize(&a1, 16, W1 + 2, &self.taps[0]);
        let a2 = conv_forward::<4, 2, 8, 1>(self.kernel, &r1, &self.conv[1], 14);
        let r2 = resize(&a2, 32, W2 + 2, &self.taps[1]);
        let a3 = conv_forward::<2, 4, 4, 2>(self.kernel, &r2, &self.conv[2], 30);
        let s = conv1x1(&a3, &self.w3, self.b3);
        let out = resize(&s, FAST_RESOLUTION, FAST_RESOLUTION, &self.taps[2]);
        let grid = SdfGrid::new(out.data).map_err(|e| FastDecoderError::Output(e.to_string()))?;
        Ok((
            grid,
            DecoderTape {
                h: [h0, h1, h2],
                a1,
                a2,
                a3,
            },
        ))
    }

    /// Vector-Jacobian product: `(∂ sdf / ∂ latent)ᵀ · grad_sdf` for the pass recorded in `tape`, where
    /// `grad_sdf` is the gradient of a loss with respect to the 64³ output (C order `[x][y][z]`).
    pub fn backward(
        &self,
        tape: &DecoderTape,
        grad_sdf: &[f32],
    ) -> Result<[f32; FAST_LATENT], FastDecoderError> {
        if grad_sdf.len() != FAST_VOXELS {
            return Err(FastDecoderError::GradientLength {
                found: grad_sdf.len(),
            });
        }
        let n = FAST_RESOLUTION;
        // Through the 30→64 resize and the 1×1 conv, then conv2's ReLU; padded by 2 for the full conv.
        let g_s = resize_transpose(grad_sdf, (1, n, n), 30, &self.taps[2]);
        let g_p3 = mask_pad(&g_s, &tape.a3, Some(&self.w3), W2 + 2);
        let g_r2 = conv_backward::<2, 4, 8, 2>(self.kernel, &g_p3, &self.conv[2], 32);
        let g_a2 = resize_transpose(&g_r2.data, (g_r2.c, g_r2.n, g_r2.rs), 14, &self.taps[1]);
        let g_p2 = mask_pad(&g_a2, &tape.a2, None, W1 + 2);
        let g_r1 = conv_backward::<4, 2, 16, 1>(self.kernel, &g_p2, &self.conv[1], 16);
        let g_a1 = resize_transpose(&g_r1.data, (g_r1.c, g_r1.n, g_r1.rs), 6, &self.taps[0]);
        let g_p1 = mask_pad(&g_a1, &tape.a1, None, W0 + 2);
        let g_v0 = conv_backward::<8, 1, 8, 0>(self.kernel, &g_p1, &self.conv[0], 8);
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
        let mut out = [0.0f32; FAST_LATENT];
        out.copy_from_slice(&g_z);
        Ok(out)
    }

    /// Vector-Jacobian product at `latent` (decodes once, then back-propagates `grad_sdf`).
    pub fn vjp(
        &self,
        latent: &[f32; FAST_LATENT],
        grad_sdf: &[f32],
    ) -> Result<[f32; FAST_LATENT], FastDecoderError> {
        let (_, tape) = self.forward_with_tape(latent)?;
        self.backward(&tape, grad_sdf)
    }
}

/// `relu(xᵀ W + b)` with `W` row-major `(in, out)`.
fn dense_relu(x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
    let n_out = b.len();
    let mut out = b.to_vec();
    for (k, &xk) in x.iter().enumerate() {
        if xk != 0.0 {
            axpy(&mut out, xk, &w[k * n_out..(k + 1) * n_out]);
        }
    }
    for v in &mut out {
        *v = v.max(0.0);
    }
    out
}

/// `W g` with `W` row-major `(n_in, out)`: the input gradient of a dense layer.
fn dense_transpose(g: &[f32], w: &[f32], n_in: usize) -> Vec<f32> {
    let n_out = g.len();
    (0..n_in)
        .map(|k| dot(&w[k * n_out..(k + 1) * n_out], g))
        .collect()
}

fn relu_mask(g: &mut [f32], act: &[f32]) {
    for (g, &a) in g.iter_mut().zip(act) {
        if a <= 0.0 {
            *g = 0.0;
        }
    }
}

#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = x.mul_add(a, *y);
    }
}

#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    // Independent lanes so the reduction vectorises without reassociating one accumulator.
    const L: usize = 16;
    let mut acc = [0.0f32; L];
    let (ac, bc) = (a.chunks_exact(L), b.chunks_exact(L));
    let tail: f32 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ac.zip(bc) {
        for l in 0..L {
            acc[l] = x[l].mul_add(y[l], acc[l]);
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Per input row `(x, c, y)`: whether any value is nonzero (rows of zeros are skipped by the convs).
fn nonzero_rows(v: &Vol) -> Vec<bool> {
    v.data
        .chunks_exact(v.rs)
        .map(|row| row.iter().any(|&x| x != 0.0))
        .collect()
}

/// Valid 3×3×3 conv + bias + ReLU: `(ci, n)` → `(co, n_out = n − 2)`, output rows of stride `n_out`,
/// computed in blocks of `CB` output channels with `NV` vectors of 8 lanes per row.
fn conv_forward<const CB: usize, const NV: usize, const CBZ: usize, const NZ: usize>(
    kernel: ConvKernel,
    input: &Vol,
    conv: &Conv,
    n_out: usize,
) -> Vol {
    let mut out = Vol::zeros(conv.co, n_out, n_out);
    let nz = nonzero_rows(input);
    let slab = out.slab_len();
    let job = SlabJob {
        input,
        nz: &nz,
        w: &conv.fwd,
        c_in: conv.ci,
        co_total: conv.co,
        bias: Some(&conv.bias),
        relu: true,
        kernel,
        n_out,
    };
    out.data
        .par_chunks_mut(slab)
        .enumerate()
        .for_each(|(x, dst)| job.run_slab::<CB, NV, CBZ, NZ>(x, dst));
    out
}

/// Input gradient of a 3×3×3 valid conv: the full correlation of the (2-padded) output gradient with the
/// flipped kernel. `grad` is `(co, n_out + 4)` padded; result `(ci, n_in = n_out + 2)`.
fn conv_backward<const CB: usize, const NV: usize, const CBZ: usize, const NZ: usize>(
    kernel: ConvKernel,
    grad: &Vol,
    conv: &Conv,
    n_in: usize,
) -> Vol {
    let mut out = Vol::zeros(conv.ci, n_in, n_in);
    let nz = nonzero_rows(grad);
    let slab = out.slab_len();
    let job = SlabJob {
        input: grad,
        nz: &nz,
        w: &conv.bwd,
        c_in: conv.co,
        co_total: conv.ci,
        bias: None,
        relu: false,
        kernel,
        n_out: n_in,
    };
    out.data
        .par_chunks_mut(slab)
        .enumerate()
        .for_each(|(x, dst)| job.run_slab::<CB, NV, CBZ, NZ>(x, dst));
    out
}

/// One valid 3×3×3 conv over a padded `(x, c_in, y, z)` volume. `w` is packed `[c_in][tap][co_total]`;
/// each output x slab is `(co_total, n_out, n_out)`.
struct SlabJob<'a> {
    input: &'a Vol,
    nz: &'a [bool],
    w: &'a [f32],
    c_in: usize,
    co_total: usize,
    bias: Option<&'a [f32]>,
    relu: bool,
    kernel: ConvKernel,
    n_out: usize,
}

impl SlabJob<'_> {
    /// Output slab `x`, all output channels: in blocks of `CBZ` channels with `NZ` 16-lane vectors per row
    /// where AVX-512 is available (`NZ > 0`), else in blocks of `CB` channels with `NV` 8-lane vectors.
    fn run_slab<const CB: usize, const NV: usize, const CBZ: usize, const NZ: usize>(
        &self,
        x: usize,
        dst: &mut [f32],
    ) {
        let lanes = 8 * NV;
        let shape_ok = self.input.rs >= lanes + 2
            && lanes >= self.n_out
            && (NZ == 0 || 16 * NZ == lanes)
            && self.co_total.is_multiple_of(CB)
            && (NZ == 0 || self.co_total.is_multiple_of(CBZ))
            && self.w.len() >= self.c_in * TAPS * self.co_total
            && dst.len() >= self.co_total * self.n_out * self.n_out
            && (x + 3) * self.input.slab_len() <= self.input.data.len()
            && self.n_out + 2 <= self.input.n;
        if !shape_ok {
            return;
        }
        #[cfg(target_arch = "x86_64")]
        {
            if NZ > 0 && self.kernel == ConvKernel::Auto && std::is_x86_feature_detected!("avx512f")
            {
                for co0 in (0..self.co_total).step_by(CBZ) {
                    // SAFETY: the CPU supports AVX-512F (checked just above).
                    unsafe { self.run_avx512::<CBZ, NZ>(x, co0, dst) };
                }
                return;
            }
            if self.kernel != ConvKernel::Portable
                && std::is_x86_feature_detected!("avx2")
                && std::is_x86_feature_detected!("fma")
            {
                for co0 in (0..self.co_total).step_by(CB) {
                    // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                    unsafe { self.run_avx2::<CB, NV>(x, co0, dst) };
                }
                return;
            }
        }
        for co0 in (0..self.co_total).step_by(CB) {
            self.run_portable::<CB, NV>(x, co0, dst);
        }
    }

    /// AVX2 + FMA: `CB × NV` accumulators held in registers for one output row.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn run_avx2<const CB: usize, const NV: usize>(&self, x: usize, co0: usize, dst: &mut [f32]) {
        use std::arch::x86_64::*;
        let (n, rs, c_in, n_out) = (self.input.n, self.input.rs, self.c_in, self.n_out);
        let data = &self.input.data;
        let mut tmp = [0.0f32; 64];
        for y in 0..n_out {
            let mut acc = [[_mm256_setzero_ps(); NV]; CB];
            if let Some(b) = self.bias {
                for (co, a) in acc.iter_mut().enumerate() {
                    *a = [_mm256_set1_ps(b[co0 + co]); NV];
                }
            }
            for ci in 0..c_in {
                for dx in 0..3 {
                    for dy in 0..3 {
                        let row = ((x + dx) * c_in + ci) * n + y + dy;
                        if !self.nz[row] {
                            continue;
                        }
                        let r = &data[row * rs..(row + 1) * rs];
                        for dz in 0..3 {
                            let mut v = [_mm256_setzero_ps(); NV];
                            for (k, v) in v.iter_mut().enumerate() {
                                // SAFETY: `r` has `rs ≥ 8·NV + 2` values (checked in `run_slab`), so the 8 values
                                // from `dz + 8k ≤ 2 + 8(NV−1)` are inside it.
                                *v = unsafe { _mm256_loadu_ps(r.as_ptr().add(dz + 8 * k)) };
                            }
                            let wb = (ci * TAPS + (dx * 3 + dy) * 3 + dz) * self.co_total + co0;
                            let wr = &self.w[wb..wb + CB];
                            for (a, &wc) in acc.iter_mut().zip(wr) {
                                let wv = _mm256_set1_ps(wc);
                                for (a, &v) in a.iter_mut().zip(&v) {
                                    *a = _mm256_fmadd_ps(v, wv, *a);
                                }
                            }
                        }
                    }
                }
            }
            for (co, a) in acc.iter().enumerate() {
                for (k, a) in a.iter().enumerate() {
                    // SAFETY: `tmp` has 64 ≥ 8·NV values (NV ≤ 8 for every layer here; checked below).
                    if 8 * k + 8 <= tmp.len() {
                        unsafe { _mm256_storeu_ps(tmp.as_mut_ptr().add(8 * k), *a) };
                    }
                }
                let d = &mut dst[((co0 + co) * n_out + y) * n_out..][..n_out];
                store_row(d, &tmp[..n_out], self.relu);
            }
        }
    }

    /// AVX-512: `CB × NV` accumulators of 16 lanes held in registers for one output row.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn run_avx512<const CB: usize, const NV: usize>(&self, x: usize, co0: usize, dst: &mut [f32]) {
        use std::arch::x86_64::*;
        let (n, rs, c_in, n_out) = (self.input.n, self.input.rs, self.c_in, self.n_out);
        let data = &self.input.data;
        let mut tmp = [0.0f32; 64];
        for y in 0..n_out {
            let mut acc = [[_mm512_setzero_ps(); NV]; CB];
            if let Some(b) = self.bias {
                for (co, a) in acc.iter_mut().enumerate() {
                    *a = [_mm512_set1_ps(b[co0 + co]); NV];
                }
            }
            for ci in 0..c_in {
                for dx in 0..3 {
                    for dy in 0..3 {
                        let row = ((x + dx) * c_in + ci) * n + y + dy;
                        if !self.nz[row] {
                            continue;
                        }
                        let r = &data[row * rs..(row + 1) * rs];
                        for dz in 0..3 {
                            let mut v = [_mm512_setzero_ps(); NV];
                            for (k, v) in v.iter_mut().enumerate() {
                                // SAFETY: `r` has `rs ≥ 16·NV + 2` values (checked in `run_slab`), so the 16
                                // values from `dz + 16k ≤ 2 + 16(NV−1)` are inside it.
                                *v = unsafe { _mm512_loadu_ps(r.as_ptr().add(dz + 16 * k)) };
                            }
                            let wb = (ci * TAPS + (dx * 3 + dy) * 3 + dz) * self.co_total + co0;
                            let wr = &self.w[wb..wb + CB];
                            for (a, &wc) in acc.iter_mut().zip(wr) {
                                let wv = _mm512_set1_ps(wc);
                                for (a, &v) in a.iter_mut().zip(&v) {
                                    *a = _mm512_fmadd_ps(v, wv, *a);
                                }
                            }
                        }
                    }
                }
            }
            for (co, a) in acc.iter().enumerate() {
                for (k, a) in a.iter().enumerate() {
                    // SAFETY: 16 values from `16k` fit in `tmp` (checked by the condition).
                    if 16 * k + 16 <= tmp.len() {
                        unsafe { _mm512_storeu_ps(tmp.as_mut_ptr().add(16 * k), *a) };
                    }
                }
                let d = &mut dst[((co0 + co) * n_out + y) * n_out..][..n_out];
                store_row(d, &tmp[..n_out], self.relu);
            }
        }
    }

    /// Portable fallback with the same loop order.
    fn run_portable<const CB: usize, const NV: usize>(
        &self,
        x: usize,
        co0: usize,
        dst: &mut [f32],
    ) {
        let (n, rs, c_in, n_out) = (self.input.n, self.input.rs, self.c_in, self.n_out);
        let lanes = 8 * NV;
        let mut acc = vec![0.0f32; CB * lanes];
        for y in 0..n_out {
            for (co, a) in acc.chunks_exact_mut(lanes).enumerate() {
                a.fill(self.bias.map_or(0.0, |b| b[co0 + co]));
            }
            for ci in 0..c_in {
                for dx in 0..3 {
                    for dy in 0..3 {
                        let row = ((x + dx) * c_in + ci) * n + y + dy;
                        if !self.nz[row] {
                            continue;
                        }
                        let r = &self.input.data[row * rs..(row + 1) * rs];
                        for dz in 0..3 {
                            let v = &r[dz..dz + lanes];
                            let wb = (ci * TAPS + (dx * 3 + dy) * 3 + dz) * self.co_total + co0;
                            for (a, &wc) in acc.chunks_exact_mut(lanes).zip(&self.w[wb..wb + CB]) {
                                for (a, &v) in a.iter_mut().zip(v) {
                                    *a += v * wc;
                                }
                            }
                        }
                    }
                }
            }
            for (co, a) in acc.chunks_exact(lanes).enumerate() {
                let d = &mut dst[((co0 + co) * n_out + y) * n_out..][..n_out];
                store_row(d, &a[..n_out], self.relu);
            }
        }
    }
}

#[inline]
fn store_row(d: &mut [f32], a: &[f32], relu: bool) {
    if relu {
        for (d, &v) in d.iter_mut().zip(a) {
            *d = v.max(0.0);
        }
    } else {
        d.copy_from_slice(a);
    }
}

/// The final 1×1 conv (4 → 1 channels) with bias.
fn conv1x1(a: &Vol, w: &[f32; 4], b: f32) -> Vol {
    let n = a.n;
    let mut out = Vol::zeros(1, n, n);
    out.data
        .par_chunks_mut(n * n)
        .enumerate()
        .for_each(|(x, dst)| {
            for (y, row) in dst.chunks_exact_mut(n).enumerate() {
                row.fill(b);
                for (c, &wc) in w.iter().enumerate() {
                    let src = &a.data[a.idx(x, c, y, 0)..][..n];
                    accumulate(row, src, wc);
                }
            }
        });
    out
}

/// Separable trilinear resize (align_corners=False) of a cubic volume to side `n_out`, row stride `rs_out`.
/// z and y are resized per input x slab (the smaller volume), then each output x slab blends two of those
/// slabs (contiguous, vectorised).
fn resize(input: &Vol, n_out: usize, rs_out: usize, taps: &[ResizeTap]) -> Vol {
    let (c, n, rs) = (input.c, input.n, input.rs);
    let slab = c * n_out * rs_out;
    let in_slab = input.slab_len();
    let mut yz = vec![0.0f32; n * slab];
    yz.par_chunks_mut(slab).enumerate().for_each(|(xi, dst)| {
        let src = &input.data[xi * in_slab..][..in_slab];
        // Along z: two taps per output, for every input row of the slab.
        let mut zr = vec![0.0f32; c * n * n_out];
        for (row, out) in src.chunks_exact(rs).zip(zr.chunks_exact_mut(n_out)) {
            for (d, tz) in out.iter_mut().zip(taps) {
                *d = (1.0 - tz.lambda) * row[tz.i0] + tz.lambda * row[tz.i1];
            }
        }
        // Along y: blend two rows.
        for ch in 0..c {
            for (yo, ty) in taps.iter().enumerate() {
                let r0 = &zr[(ch * n + ty.i0) * n_out..][..n_out];
                let r1 = &zr[(ch * n + ty.i1) * n_out..][..n_out];
                let d = &mut dst[(ch * n_out + yo) * rs_out..][..n_out];
                blend(d, r0, r1, ty.lambda);
            }
        }
    });
    let mut out = Vol::zeros(c, n_out, rs_out);
    out.data
        .par_chunks_mut(slab)
        .zip(taps)
        .for_each(|(dst, t)| {
            blend(
                dst,
                &yz[t.i0 * slab..][..slab],
                &yz[t.i1 * slab..][..slab],
                t.lambda,
            );
        });
    out
}

/// `d = (1−λ)·a + λ·b`.
#[inline]
fn blend(d: &mut [f32], a: &[f32], b: &[f32], lambda: f32) {
    let mu = 1.0 - lambda;
    for ((d, &a), &b) in d.iter_mut().zip(a).zip(b) {
        *d = mu * a + lambda * b;
    }
}

/// `d += w·a`.
#[inline]
fn accumulate(d: &mut [f32], a: &[f32], w: f32) {
    for (d, &a) in d.iter_mut().zip(a) {
        *d += w * a;
    }
}

/// Transpose of [`resize`]: the gradient with respect to the side-`n_in` input, dense rows, from a
/// gradient volume `grad` laid out like a [`Vol`] with `(channels, side, row stride)` = `dims`. x first
/// (each input slab gathers the output slabs that read it, vectorised), then y and z on the smaller slabs.
fn resize_transpose(
    grad: &[f32],
    dims: (usize, usize, usize),
    n_in: usize,
    taps: &[ResizeTap],
) -> Vol {
    let (c, n_out, rs) = dims;
    let g_slab = c * n_out * rs;
    let mut sources: Vec<Vec<(usize, f32)>> = vec![Vec::new(); n_in];
    for (xo, t) in taps.iter().enumerate() {
        sources[t.i0].push((xo, 1.0 - t.lambda));
        sources[t.i1].push((xo, t.lambda));
    }
    let plane = c * n_in * n_in;
    let mut out = Vol::zeros(c, n_in, n_in);
    out.data
        .par_chunks_mut(plane)
        .zip(&sources)
        .for_each(|(dst, src)| {
            // Along x.
            let mut gx = vec![0.0f32; g_slab];
            for &(xo, wgt) in src {
                accumulate(&mut gx, &grad[xo * g_slab..][..g_slab], wgt);
            }
            let mut gy = vec![0.0f32; n_in * rs];
            for ch in 0..c {
                // Along y: each output row goes to two input rows.
                gy.fill(0.0);
                for (yo, ty) in taps.iter().enumerate() {
                    let r = &gx[(ch * n_out + yo) * rs..][..rs];
                    accumulate(&mut gy[ty.i0 * rs..][..rs], r, 1.0 - ty.lambda);
                    accumulate(&mut gy[ty.i1 * rs..][..rs], r, ty.lambda);
                }
                // Along z: scatter each value to two inputs.
                for (yi, r) in gy.chunks_exact(rs).enumerate() {
                    let d = &mut dst[(ch * n_in + yi) * n_in..][..n_in];
                    for (&g, tz) in r.iter().zip(taps) {
                        d[tz.i0] += (1.0 - tz.lambda) * g;
                        d[tz.i1] += tz.lambda * g;
                    }
                }
            }
        });
    out
}

/// `grad ⊙ (act > 0)`, optionally broadcast from one channel with per-channel scales (the 1×1 conv),
/// zero-padded by 2 on every side with row stride `rs` (the input of a backward conv).
fn mask_pad(grad: &Vol, act: &Vol, scales: Option<&[f32; 4]>, rs: usize) -> Vol {
    let (c, n) = (act.c, act.n);
    let mut out = Vol::zeros(c, n + 4, rs);
    let slab = out.slab_len();
    out.data
        .par_chunks_mut(slab)
        .enumerate()
        .skip(2)
        .take(n)
        .for_each(|(xp, dst)| {
            let x = xp - 2;
            for ch in 0..c {
                let (gc, scale) = match scales {
                    Some(s) => (0, s[ch]),
                    None => (ch, 1.0),
                };
                for y in 0..n {
                    let g = &grad.data[grad.idx(x, gc, y, 0)..][..n];
                    let a = &act.data[act.idx(x, ch, y, 0)..][..n];
                    let d = &mut dst[(ch * (n + 4) + y + 2) * rs + 2..][..n];
                    for ((d, &g), &a) in d.iter_mut().zip(g).zip(a) {
                        *d = if a > 0.0 { scale * g } else { 0.0 };
                    }
                }
            }
        });
    out
}
