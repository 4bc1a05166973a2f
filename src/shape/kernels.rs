//! Shared f32 CPU kernels of [`FastDecoder`](super::FastDecoder) and [`FastVae`](super::FastVae).
//!
//! Volumes ([`Vol`]) are stored `(x, channel, y, z)` with a padded z row stride, so that an x slab is
//! contiguous (one rayon task) and a z row can be read as fixed-width vectors. Convolutions are direct
//! 3×3×3 convolutions vectorised along z with all output channels of a block held in registers:
//! - [`ConvJob`]: forward conv (and, with flipped transposed weights on a zero-padded gradient, the input
//!   gradient), stride 1 or 2; for stride 2 the input rows are stored *phase split* (even z values, then
//!   odd ones, see [`RowTaps::split`]) so that every tap is again a contiguous vector load;
//! - [`WGradJob`]: the weight and bias gradients, `Σ_p g[co, p] · in[ci, s·p + tap]`, with the output
//!   gradient rows and the shifted input rows as vectors and the per-tap partial sums in registers.
//!
//! Rows that are entirely zero (ReLU output, masked gradients) are skipped. The inner loops are written
//! once, generic over [`Simd`], and instantiated for AVX-512, AVX2+FMA and plain Rust; the widest one the
//! CPU supports (and the caller's [`ConvKernel`] allows) is picked at run time.

use multiversion::multiversion;
use rayon::prelude::*;

use super::vae::ResizeTap;

/// Taps of a 3×3×3 kernel.
pub(crate) const TAPS: usize = 27;
/// Widest output row (z lanes) the conv kernels handle.
const MAX_LANES: usize = 64;

/// Which conv kernel the fast decoder and the fast VAE may use. [`ConvKernel::Auto`] picks the widest
/// the CPU supports; the others exist so that every code path can be tested on one machine.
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

/// A volume stored `(x, channel, y, z)`, z rows of stride `rs` (the tail of each row is zero).
#[derive(Debug, Clone)]
pub(crate) struct Vol {
    pub c: usize,
    pub n: usize,
    pub rs: usize,
    pub data: Vec<f32>,
}

impl Vol {
    pub fn zeros(c: usize, n: usize, rs: usize) -> Self {
        Self {
            c,
            n,
            rs,
            data: vec![0.0; n * c * n * rs],
        }
    }
    #[inline]
    pub fn slab_len(&self) -> usize {
        self.c * self.n * self.rs
    }
    #[inline]
    pub fn idx(&self, x: usize, c: usize, y: usize, z: usize) -> usize {
        ((x * self.c + c) * self.n + y) * self.rs + z
    }
}

/// One 3×3×3 conv layer, weights packed for the kernels.
#[derive(Debug, Clone)]
pub(crate) struct Conv {
    pub ci: usize,
    pub co: usize,
    /// Forward: `[ci][tap][co]`.
    pub fwd: Vec<f32>,
    /// Backward (flipped, transposed): `[co][tap][ci]`.
    pub bwd: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Conv {
    /// From PyTorch-layout weights `(co, ci, 3, 3, 3)` (the caller checks the lengths).
    pub fn new(ci: usize, co: usize, w: &[f32], bias: &[f32]) -> Self {
        let mut fwd = vec![0.0; ci * TAPS * co];
        let mut bwd = vec![0.0; co * TAPS * ci];
        for o in 0..co {
            for i in 0..ci {
                for t in 0..TAPS {
                    let v = w.get((o * ci + i) * TAPS + t).copied().unwrap_or(0.0);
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
            bias: bias.to_vec(),
        }
    }
}

/// How a conv reads its input rows: spatial stride and the z offset within a row of each of the three
/// z taps.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowTaps {
    pub stride: usize,
    pub dz: [usize; 3],
}

impl RowTaps {
    /// Stride 1, rows stored in z order.
    pub const DENSE: RowTaps = RowTaps {
        stride: 1,
        dz: [0, 1, 2],
    };

    /// Stride 2 on phase-split rows: even z values at `[0, h)`, odd ones at `[h, …)`, so that input
    /// `2z + dz` is even `z`, odd `z`, even `z + 1` for `dz = 0, 1, 2`.
    pub const fn split(h: usize) -> RowTaps {
        RowTaps {
            stride: 2,
            dz: [0, h, 1],
        }
    }

    fn max_dz(&self) -> usize {
        self.dz.iter().copied().max().unwrap_or(0)
    }
}

/// How a conv stores its output rows: row stride, and optionally phase split with odd values from `h`
/// (the layout the next stride-2 conv reads).
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowOut {
    pub rs: usize,
    pub split: Option<usize>,
}

// ---------------------------------------------------------------------------------------------------------
// Vector abstraction.

/// A fixed-width f32 vector type the kernels are instantiated with.
///
/// # Safety
/// The methods use CPU features that the implementing type stands for: call them only from code that
/// runs after checking those features (the kernel entry points below do), with pointers valid for `L`
/// values.
pub(crate) unsafe trait Simd {
    type V: Copy;
    /// Lanes.
    const L: usize;
    unsafe fn zero() -> Self::V;
    unsafe fn splat(x: f32) -> Self::V;
    unsafe fn load(p: *const f32) -> Self::V;
    unsafe fn store(p: *mut f32, v: Self::V);
    /// `a·b + c`.
    unsafe fn fma(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    unsafe fn add(a: Self::V, b: Self::V) -> Self::V;
}

/// Plain Rust, 8 lanes (the compiler vectorises it for the baseline target).
pub(crate) struct Portable;

// SAFETY: needs no CPU feature.
unsafe impl Simd for Portable {
    type V = [f32; 8];
    const L: usize = 8;
    #[inline(always)]
    unsafe fn zero() -> Self::V {
        [0.0; 8]
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> Self::V {
        [x; 8]
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self::V {
        // SAFETY: the caller guarantees 8 readable values.
        unsafe { p.cast::<[f32; 8]>().read_unaligned() }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Self::V) {
        // SAFETY: the caller guarantees 8 writable values.
        unsafe { p.cast::<[f32; 8]>().write_unaligned(v) }
    }
    #[inline(always)]
    unsafe fn fma(a: Self::V, b: Self::V, c: Self::V) -> Self::V {
        // Not `mul_add`: without hardware FMA that is a library call per lane.
        std::array::from_fn(|i| a[i] * b[i] + c[i])
    }
    #[inline(always)]
    unsafe fn add(a: Self::V, b: Self::V) -> Self::V {
        std::array::from_fn(|i| a[i] + b[i])
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::Simd;
    use std::arch::x86_64::*;

    /// AVX2 + FMA, 8 lanes.
    pub(crate) struct Avx2;
    /// AVX-512F, 16 lanes.
    pub(crate) struct Avx512;

    // SAFETY: only instantiated inside `#[target_feature(enable = "avx2,fma")]` functions that run
    // after the features were detected.
    unsafe impl Simd for Avx2 {
        type V = __m256;
        const L: usize = 8;
        #[inline(always)]
        unsafe fn zero() -> __m256 {
            // SAFETY: callers run with AVX2 and FMA enabled (the impl's contract); a pointer is valid for 8 values (the method's contract).
            unsafe { _mm256_setzero_ps() }
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> __m256 {
            // SAFETY: callers run with AVX2 and FMA enabled (the impl's contract); a pointer is valid for 8 values (the method's contract).
            unsafe { _mm256_set1_ps(x) }
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> __m256 {
            // SAFETY: callers run with AVX2 and FMA enabled (the impl's contract); a pointer is valid for 8 values (the method's contract).
            unsafe { _mm256_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: __m256) {
            // SAFETY: callers run with AVX2 and FMA enabled (the impl's contract); a pointer is valid for 8 values (the method's contract).
            unsafe { _mm256_storeu_ps(p, v) }
        }
        #[inline(always)]
        unsafe fn fma(a: __m256, b: __m256, c: __m256) -> __m256 {
            // SAFETY: callers run with AVX2 and FMA enabled (the impl's contract); a pointer is valid for 8 values (the method's contract).
            unsafe { _mm256_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        unsafe fn add(a: __m256, b: __m256) -> __m256 {
            // SAFETY: callers run with AVX2 and FMA enabled (the impl's contract); a pointer is valid for 8 values (the method's contract).
            unsafe { _mm256_add_ps(a, b) }
        }
    }

    // SAFETY: only instantiated inside `#[target_feature(enable = "avx512f")]` functions that run after
    // the feature was detected.
    unsafe impl Simd for Avx512 {
        type V = __m512;
        const L: usize = 16;
        #[inline(always)]
        unsafe fn zero() -> __m512 {
            // SAFETY: callers run with AVX-512F enabled (the impl's contract); a pointer is valid for 16 values (the method's contract).
            unsafe { _mm512_setzero_ps() }
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> __m512 {
            // SAFETY: callers run with AVX-512F enabled (the impl's contract); a pointer is valid for 16 values (the method's contract).
            unsafe { _mm512_set1_ps(x) }
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> __m512 {
            // SAFETY: callers run with AVX-512F enabled (the impl's contract); a pointer is valid for 16 values (the method's contract).
            unsafe { _mm512_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: __m512) {
            // SAFETY: callers run with AVX-512F enabled (the impl's contract); a pointer is valid for 16 values (the method's contract).
            unsafe { _mm512_storeu_ps(p, v) }
        }
        #[inline(always)]
        unsafe fn fma(a: __m512, b: __m512, c: __m512) -> __m512 {
            // SAFETY: callers run with AVX-512F enabled (the impl's contract); a pointer is valid for 16 values (the method's contract).
            unsafe { _mm512_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        unsafe fn add(a: __m512, b: __m512) -> __m512 {
            // SAFETY: callers run with AVX-512F enabled (the impl's contract); a pointer is valid for 16 values (the method's contract).
            unsafe { _mm512_add_ps(a, b) }
        }
    }
}

/// Which instruction set a kernel call runs with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Isa {
    Avx512,
    Avx2,
    Portable,
}

/// The widest instruction set `kernel` allows on this CPU; AVX-512 only where the layer has a 16-lane
/// configuration (`wide`).
fn isa(kernel: ConvKernel, wide: bool) -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if wide && kernel == ConvKernel::Auto && std::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if kernel != ConvKernel::Portable
            && std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma")
        {
            return Isa::Avx2;
        }
    }
    let _ = (kernel, wide);
    Isa::Portable
}

// ---------------------------------------------------------------------------------------------------------
// Forward / input-gradient conv.

/// Per row of `v` (`(x, c, y)` order): whether any value is nonzero (rows of zeros are skipped).
/// Each row is scanned without an early exit (vectorised; rows are short).
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
pub(crate) fn nonzero_rows(v: &Vol) -> Vec<bool> {
    v.data
        .chunks_exact(v.rs.max(1))
        .map(|row| row.iter().fold(false, |any, &x| any | (x != 0.0)))
        .collect()
}

/// One valid 3×3×3 conv over a `(x, c_in, y, z)` volume. `w` is packed `[c_in][tap][co_total]`; the
/// output is `(co_total, n_out)` with rows stored as `out` says.
pub(crate) struct ConvJob<'a> {
    pub input: &'a Vol,
    /// [`nonzero_rows`] of `input`.
    pub nz: &'a [bool],
    pub w: &'a [f32],
    pub co_total: usize,
    pub bias: Option<&'a [f32]>,
    pub relu: bool,
    pub kernel: ConvKernel,
    pub n_out: usize,
    pub taps: RowTaps,
    pub out: RowOut,
}

impl ConvJob<'_> {
    /// The output volume, x slabs in parallel: blocks of `CBZ` output channels with `NZ` 16-lane vectors
    /// per row where AVX-512 is available (`NZ > 0`), else blocks of `CB` channels with `NV` 8-lane vectors.
    pub fn run<const CB: usize, const NV: usize, const CBZ: usize, const NZ: usize>(&self) -> Vol {
        let mut out = Vol::zeros(self.co_total, self.n_out, self.out.rs);
        let slab = out.slab_len();
        let isa = isa(self.kernel, NZ > 0);
        out.data
            .par_chunks_mut(slab)
            .enumerate()
            .for_each(|(x, dst)| self.slab::<CB, NV, CBZ, NZ>(isa, x, dst));
        out
    }

    /// Whether every read and write of a `lanes`-wide, `cb`-channel-block kernel on slab `x` is in bounds.
    fn fits(&self, lanes: usize, cb: usize, x: usize, dst_len: usize) -> bool {
        let (inp, s, n_out) = (self.input, self.taps.stride, self.n_out);
        let out_len = match self.out.split {
            Some(h) => h + n_out / 2,
            None => n_out,
        };
        let rows = inp.data.len() / inp.rs.max(1);
        n_out > 0
            && lanes >= n_out
            && lanes <= MAX_LANES
            && cb > 0
            && self.co_total.is_multiple_of(cb)
            && inp.rs >= self.taps.max_dz() + lanes
            && self.w.len() >= inp.c * TAPS * self.co_total
            && self.bias.is_none_or(|b| b.len() >= self.co_total)
            && self.out.rs >= out_len
            && dst_len >= self.co_total * n_out * self.out.rs
            && (n_out - 1) * s + 3 <= inp.n
            && (x * s + 3) * inp.slab_len() <= inp.data.len()
            && self.nz.len() >= rows
    }

    fn slab<const CB: usize, const NV: usize, const CBZ: usize, const NZ: usize>(
        &self,
        isa: Isa,
        x: usize,
        dst: &mut [f32],
    ) {
        match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 if self.fits(16 * NZ, CBZ, x, dst.len()) => {
                for co0 in (0..self.co_total).step_by(CBZ) {
                    // SAFETY: AVX-512F was detected (`isa`) and the bounds were checked (`fits`).
                    unsafe { conv_rows_avx512::<CBZ, NZ>(self, x, co0, dst) };
                }
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 | Isa::Avx2 if self.fits(8 * NV, CB, x, dst.len()) => {
                for co0 in (0..self.co_total).step_by(CB) {
                    // SAFETY: AVX2 and FMA were detected (`isa`; AVX-512 implies both here) and the
                    // bounds were checked (`fits`).
                    unsafe { conv_rows_avx2::<CB, NV>(self, x, co0, dst) };
                }
            }
            _ if self.fits(8 * NV, CB, x, dst.len()) => {
                for co0 in (0..self.co_total).step_by(CB) {
                    // SAFETY: the portable vectors need no CPU feature; bounds checked (`fits`).
                    unsafe { conv_rows::<Portable, CB, NV>(self, x, co0, dst) };
                }
            }
            // Shapes that no configuration fits are a programming error of this module; the output
            // stays zero (tests cover every layer).
            _ => {}
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn conv_rows_avx512<const CB: usize, const NV: usize>(
    job: &ConvJob<'_>,
    x: usize,
    co0: usize,
    dst: &mut [f32],
) {
    // SAFETY: forwarded from the caller.
    unsafe { conv_rows::<x86::Avx512, CB, NV>(job, x, co0, dst) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn conv_rows_avx2<const CB: usize, const NV: usize>(
    job: &ConvJob<'_>,
    x: usize,
    co0: usize,
    dst: &mut [f32],
) {
    // SAFETY: forwarded from the caller.
    unsafe { conv_rows::<x86::Avx2, CB, NV>(job, x, co0, dst) }
}

/// Output slab `x`, channels `co0..co0+CB`: `CB × NV` accumulators held in registers for one output row.
///
/// # Safety
/// `job.fits(S::L·NV, CB, x, dst.len())` must hold and `S`'s CPU features must be available.
#[inline(always)]
unsafe fn conv_rows<S: Simd, const CB: usize, const NV: usize>(
    job: &ConvJob<'_>,
    x: usize,
    co0: usize,
    dst: &mut [f32],
) {
    let inp = job.input;
    let (n, rs, c_in, n_out, s) = (inp.n, inp.rs, inp.c, job.n_out, job.taps.stride);
    let dz = job.taps.dz;
    let data = inp.data.as_ptr();
    let mut tmp = [0.0f32; MAX_LANES];
    for y in 0..n_out {
        // SAFETY (all vector calls): `S`'s features are available (caller contract).
        // SAFETY: register-only vector op; `S`'s CPU features are available (this function's contract).
        let mut acc = [[unsafe { S::zero() }; NV]; CB];
        if let Some(b) = job.bias {
            for (co, a) in acc.iter_mut().enumerate() {
                // SAFETY: register-only vector op; `S`'s CPU features are available (this function's contract).
                *a = [unsafe { S::splat(b[co0 + co]) }; NV];
            }
        }
        for ci in 0..c_in {
            for dx in 0..3 {
                for dy in 0..3 {
                    let row = ((x * s + dx) * c_in + ci) * n + y * s + dy;
                    if !job.nz[row] {
                        continue;
                    }
                    for (tz, &off) in dz.iter().enumerate() {
                        // SAFETY: register-only vector op; `S`'s CPU features are available (this function's contract).
                        let mut v = [unsafe { S::zero() }; NV];
                        for (k, v) in v.iter_mut().enumerate() {
                            // SAFETY: `row` is a row of the input (`fits`: x·s + 2 < slabs, y·s + 2 < n)
                            // and `off + S::L·k + S::L ≤ max_dz + lanes ≤ rs`.
                            *v = unsafe { S::load(data.add(row * rs + off + S::L * k)) };
                        }
                        let wb = (ci * TAPS + (dx * 3 + dy) * 3 + tz) * job.co_total + co0;
                        let wr = &job.w[wb..wb + CB];
                        for (a, &wc) in acc.iter_mut().zip(wr) {
                            // SAFETY: register-only vector op; `S`'s CPU features are available (this function's contract).
                            let wv = unsafe { S::splat(wc) };
                            for (a, &v) in a.iter_mut().zip(&v) {
                                // SAFETY: register-only vector op; `S`'s CPU features are available (this function's contract).
                                *a = unsafe { S::fma(v, wv, *a) };
                            }
                        }
                    }
                }
            }
        }
        for (co, a) in acc.iter().enumerate() {
            for (k, a) in a.iter().enumerate() {
                // SAFETY: `S::L·(k + 1) ≤ lanes ≤ MAX_LANES` (`fits`).
                unsafe { S::store(tmp.as_mut_ptr().add(S::L * k), *a) };
            }
            let d = &mut dst[((co0 + co) * n_out + y) * job.out.rs..][..job.out.rs];
            store_row(d, &tmp[..n_out], job.relu, job.out.split);
        }
    }
}

#[inline]
fn store_row(d: &mut [f32], a: &[f32], relu: bool, split: Option<usize>) {
    let f = |v: f32| if relu { v.max(0.0) } else { v };
    match split {
        None => {
            for (d, &v) in d.iter_mut().zip(a) {
                *d = f(v);
            }
        }
        Some(h) => {
            for (z, &v) in a.iter().enumerate() {
                let i = if z % 2 == 0 { z / 2 } else { h + z / 2 };
                if let Some(d) = d.get_mut(i) {
                    *d = f(v);
                }
            }
        }
    }
}

/// Valid 3×3×3 stride-1 conv + bias + ReLU: `(ci, n)` → `(co, n_out = n − 2)` with rows of stride `n_out`.
pub(crate) fn conv_forward<const CB: usize, const NV: usize, const CBZ: usize, const NZ: usize>(
    kernel: ConvKernel,
    input: &Vol,
    nz: &[bool],
    conv: &Conv,
    n_out: usize,
) -> Vol {
    dense_conv::<CB, NV, CBZ, NZ>(kernel, input, nz, conv, n_out, true)
}

/// A valid 3×3×3 stride-1 conv with the forward weights: with bias and ReLU (`primal`), or neither (a
/// tangent).
fn dense_conv<const CB: usize, const NV: usize, const CBZ: usize, const NZ: usize>(
    kernel: ConvKernel,
    input: &Vol,
    nz: &[bool],
    conv: &Conv,
    n_out: usize,
    primal: bool,
) -> Vol {
    ConvJob {
        input,
        nz,
        w: &conv.fwd,
        co_total: conv.co,
        bias: primal.then_some(&conv.bias[..]),
        relu: primal,
        kernel,
        n_out,
        taps: RowTaps::DENSE,
        out: RowOut {
            rs: n_out,
            split: None,
        },
    }
    .run::<CB, NV, CBZ, NZ>()
}

/// The tangent of [`conv_forward`] (forward mode): the conv of the input tangent without bias, zeroed where
/// the primal output `act` (the ReLU's output, same layout) is not positive.
pub(crate) fn conv_tangent<const CB: usize, const NV: usize, const CBZ: usize, const NZ: usize>(
    kernel: ConvKernel,
    input: &Vol,
    conv: &Conv,
    n_out: usize,
    act: &Vol,
) -> Vol {
    let nz = nonzero_rows(input);
    let mut out = dense_conv::<CB, NV, CBZ, NZ>(kernel, input, &nz, conv, n_out, false);
    relu_mask(&mut out.data, &act.data);
    out
}

/// Input gradient of a 3×3×3 valid conv: the full correlation of the (2-padded, and for a stride-2
/// conv zero-dilated) output gradient with the flipped kernel. `grad` is `(co, n_in + 2)`; the result is
/// `(ci, n_in)` with rows of stride `rs` (zero tails).
pub(crate) fn conv_backward<const CB: usize, const NV: usize, const CBZ: usize, const NZ: usize>(
    kernel: ConvKernel,
    grad: &Vol,
    nz: &[bool],
    conv: &Conv,
    n_in: usize,
    rs: usize,
) -> Vol {
    ConvJob {
        input: grad,
        nz,
        w: &conv.bwd,
        co_total: conv.ci,
        bias: None,
        relu: false,
        kernel,
        n_out: n_in,
        taps: RowTaps::DENSE,
        out: RowOut { rs, split: None },
    }
    .run::<CB, NV, CBZ, NZ>()
}

// ---------------------------------------------------------------------------------------------------------
// Weight gradient.

/// Weight and bias gradient of a valid 3×3×3 conv: `dW[co][ci][tap] = Σ_p g[co, p] · in[ci, s·p + tap]`
/// and `db[co] = Σ_p g[co, p]` over the output positions `p`.
///
/// `grad` is `(co, ·)` with the value of output `(x, y, z)` at `(x + pad, co, y + pad, z + pad)` and zero
/// beyond `n_out` in each row up to the vector width (so the extra lanes add nothing).
pub(crate) struct WGradJob<'a> {
    pub input: &'a Vol,
    /// [`nonzero_rows`] of `input`.
    pub nz_in: &'a [bool],
    pub grad: &'a Vol,
    /// [`nonzero_rows`] of `grad`.
    pub nz_g: &'a [bool],
    pub pad: usize,
    pub n_out: usize,
    pub taps: RowTaps,
    pub kernel: ConvKernel,
}

impl WGradJob<'_> {
    /// `(dW, db)`, `dW` in PyTorch layout `(co, ci, 3, 3, 3)`. Blocks of `CBZ` output channels with `NZ`
    /// 16-lane vectors where AVX-512 is available (`NZ > 0`), else `CB` channels with `NV` 8-lane vectors.
    /// The x range is split into fixed chunks (in parallel), reduced in order.
    pub fn run<const CB: usize, const NV: usize, const CBZ: usize, const NZ: usize>(
        &self,
    ) -> (Vec<f32>, Vec<f32>) {
        let isa = isa(self.kernel, NZ > 0);
        let wide = isa == Isa::Avx512 && self.fits(16 * NZ, CBZ);
        let (lanes, cb) = if wide { (16 * NZ, CBZ) } else { (8 * NV, CB) };
        let (c_in, co) = (self.input.c, self.grad.c);
        let n_w = co * c_in * TAPS;
        let mut dw = vec![0.0f32; n_w];
        let db = self.bias_grad();
        if !self.fits(lanes, cb) {
            // A shape no configuration fits is a programming error of this module (tests cover every
            // layer); the gradient stays zero rather than reading out of bounds.
            return (dw, db);
        }
        // One task per input channel: each writes its own `dW[·][ci][·]`, so the result does not depend
        // on the thread count, and its per-lane partial sums (`co · 27 · lanes` values) stay in L1.
        let per_ci: Vec<Vec<f32>> = (0..c_in)
            .into_par_iter()
            .map(|ci| {
                let mut part = vec![0.0f32; co * TAPS * lanes];
                // SAFETY: the ISA was detected (`isa`) and the bounds checked (`fits`) for this
                // configuration; `ci < c_in` and the partial buffer has `co · 27 · lanes` values.
                match isa {
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: as above: the ISA was detected and the bounds checked (`fits`).
                    Isa::Avx512 if wide => unsafe { wgrad_avx512::<CBZ, NZ>(self, ci, &mut part) },
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: as above: the ISA was detected and the bounds checked (`fits`).
                    Isa::Avx512 | Isa::Avx2 => unsafe { wgrad_avx2::<CB, NV>(self, ci, &mut part) },
                    // SAFETY: as above: the ISA was detected and the bounds checked (`fits`).
                    _ => unsafe { wgrad_rows::<Portable, CB, NV>(self, ci, &mut part) },
                }
                part.chunks_exact(lanes).map(lane_sum).collect()
            })
            .collect();
        for (ci, sums) in per_ci.iter().enumerate() {
            for o in 0..co {
                let d = &mut dw[(o * c_in + ci) * TAPS..][..TAPS];
                d.copy_from_slice(&sums[o * TAPS..(o + 1) * TAPS]);
            }
        }
        (dw, db)
    }

    /// `Σ_p g[co, p]`: everything outside the outputs (padding, row tails) is zero, so each channel's
    /// contiguous `(y, z)` block of every x slab is summed whole.
    fn bias_grad(&self) -> Vec<f32> {
        let g = self.grad;
        let block = g.n * g.rs;
        (0..g.c)
            .map(|co| {
                (0..g.n)
                    .filter_map(|x| {
                        g.data
                            .get(g.idx(x, co, 0, 0)..)
                            .and_then(|d| d.get(..block))
                    })
                    .map(sum_f64)
                    .sum::<f64>() as f32
            })
            .collect()
    }

    fn fits(&self, lanes: usize, cb: usize) -> bool {
        let (inp, g, s, n_out) = (self.input, self.grad, self.taps.stride, self.n_out);
        n_out > 0
            && lanes >= n_out
            && n_out <= MAX_LANES
            && cb > 0
            && g.c.is_multiple_of(cb)
            && inp.rs >= self.taps.max_dz() + lanes
            && g.rs >= self.pad + lanes
            && (n_out - 1) * s + 3 <= inp.n
            && inp.data.len() >= inp.n * inp.slab_len()
            && n_out + self.pad <= g.n
            && g.data.len() >= g.n * g.slab_len()
            && self.nz_in.len() >= inp.n * inp.c * inp.n
            && self.nz_g.len() >= g.n * g.c * g.n
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn wgrad_avx512<const CB: usize, const NV: usize>(
    job: &WGradJob<'_>,
    ci: usize,
    part: &mut [f32],
) {
    // SAFETY: forwarded from the caller.
    unsafe { wgrad_rows::<x86::Avx512, CB, NV>(job, ci, part) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn wgrad_avx2<const CB: usize, const NV: usize>(
    job: &WGradJob<'_>,
    ci: usize,
    part: &mut [f32],
) {
    // SAFETY: forwarded from the caller.
    unsafe { wgrad_rows::<x86::Avx2, CB, NV>(job, ci, part) }
}

/// Partial weight-gradient sums of input channel `ci` into `part` (`[co][tap]` × lanes): per output
/// slab x, channel block and (dx, dy), the `CB × 3 × NV` per-tap accumulators stay in registers over the
/// output rows y.
///
/// # Safety
/// `job.fits(S::L·NV, CB)` must hold, `ci < input.c`, `part.len() ≥ co·27·S::L·NV`, and `S`'s CPU
/// features must be available.
#[inline(always)]
unsafe fn wgrad_rows<S: Simd, const CB: usize, const NV: usize>(
    job: &WGradJob<'_>,
    ci: usize,
    part: &mut [f32],
) {
    let (inp, g) = (job.input, job.grad);
    let (n_in, rs_in, c_in) = (inp.n, inp.rs, inp.c);
    let (co_total, pad, n_out, s) = (g.c, job.pad, job.n_out, job.taps.stride);
    let dz = job.taps.dz;
    let lanes = S::L * NV;
    let (ip, gp, pp) = (inp.data.as_ptr(), g.data.as_ptr(), part.as_mut_ptr());
    let g_row = |x: usize, co: usize, y: usize| ((x + pad) * co_total + co) * g.n + y + pad;
    for x in 0..n_out {
        for co0 in (0..co_total).step_by(CB) {
            let mut gnz = [false; MAX_LANES];
            for (y, f) in gnz.iter_mut().enumerate().take(n_out) {
                *f = (0..CB).any(|cb| job.nz_g[g_row(x, co0 + cb, y)]);
            }
            for dx in 0..3 {
                for dy in 0..3 {
                    // SAFETY (all vector calls): `S`'s features are available (caller contract).
                    // SAFETY: register-only vector op; `S`'s CPU features are available (this function's contract).
                    let mut acc = [[[unsafe { S::zero() }; NV]; 3]; CB];
                    let mut any = false;
                    for (y, &gy) in gnz.iter().enumerate().take(n_out) {
                        let in_row = ((x * s + dx) * c_in + ci) * n_in + y * s + dy;
                        if !gy || !job.nz_in[in_row] {
                            continue;
                        }
                        any = true;
                        for k in 0..NV {
                            // SAFETY: register-only vector op; `S`'s CPU features are available (this function's contract).
                            let mut gv = [unsafe { S::zero() }; CB];
                            for (cb, gv) in gv.iter_mut().enumerate() {
                                // SAFETY: `g_row` is a row of `grad` (`fits`: n_out + pad ≤ g.n) and
                                // `pad + lanes ≤ g.rs`.
                                *gv = unsafe {
                                    S::load(gp.add(g_row(x, co0 + cb, y) * g.rs + pad + S::L * k))
                                };
                            }
                            for (tz, &off) in dz.iter().enumerate() {
                                // SAFETY: `in_row` is a row of the input (`fits`) and
                                // `off + lanes ≤ max_dz + lanes ≤ rs_in`.
                                let v = unsafe { S::load(ip.add(in_row * rs_in + off + S::L * k)) };
                                for (a, &gv) in acc.iter_mut().zip(&gv) {
                                    // SAFETY: register-only vector op; `S`'s CPU features are available (this function's contract).
                                    a[tz][k] = unsafe { S::fma(gv, v, a[tz][k]) };
                                }
                            }
                        }
                    }
                    if !any {
                        continue;
                    }
                    for (cb, a) in acc.iter().enumerate() {
                        for (tz, a) in a.iter().enumerate() {
                            let tap = (dx * 3 + dy) * 3 + tz;
                            let base = ((co0 + cb) * TAPS + tap) * lanes;
                            for (k, &a) in a.iter().enumerate() {
                                // SAFETY: `base + lanes ≤ co·27·lanes ≤ part.len()`.
                                unsafe {
                                    let p = pp.add(base + S::L * k);
                                    S::store(p, S::add(S::load(p), a));
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------------------
// Resizes, 1×1 conv, masks.

/// The final 1×1 conv (4 → 1 channels) with bias.
pub(crate) fn conv1x1(a: &Vol, w: &[f32; 4], b: f32) -> Vol {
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
pub(crate) fn resize(input: &Vol, n_out: usize, rs_out: usize, taps: &[ResizeTap]) -> Vol {
    let (c, n) = (input.c, input.n);
    let slab = c * n_out * rs_out;
    let in_slab = input.slab_len();
    let mz = z_matrix(taps, n, z_lanes(n_out), false);
    let yz = written_slabs(n, slab, |xi, dst| {
        let src = &input.data[xi * in_slab..][..in_slab];
        let mut zr = vec![0.0f32; c * n * n_out];
        resize_slab(src, input, taps, &mz, n_out, rs_out, &mut zr, dst);
    });
    let data = written_slabs(n_out, slab, |xo, dst| {
        let t = taps[xo];
        blend(
            dst,
            &yz[t.i0 * slab..][..slab],
            &yz[t.i1 * slab..][..slab],
            t.lambda,
        );
    });
    Vol {
        c,
        n: n_out,
        rs: rs_out,
        data,
    }
}

/// `slabs · len` values, each slab written by `fill(index, slab)` (in parallel), without zeroing the
/// memory first: the large intermediate volumes are written whole, and zeroing them first would double
/// their memory traffic. `fill` writes through [`WriteOnce`], which only appends; whatever it leaves is
/// zeroed.
fn written_slabs(
    slabs: usize,
    len: usize,
    fill: impl Fn(usize, &mut WriteOnce<'_>) + Sync,
) -> Vec<f32> {
    let total = slabs * len;
    let mut v: Vec<f32> = Vec::with_capacity(total);
    v.spare_capacity_mut()[..total]
        .par_chunks_mut(len.max(1))
        .enumerate()
        .for_each(|(i, chunk)| {
            let mut w = WriteOnce { chunk, written: 0 };
            fill(i, &mut w);
            // Anything `fill` did not write is zeroed, so every element is initialised.
            for d in &mut w.chunk[w.written..] {
                d.write(0.0);
            }
        });
    // SAFETY: every element of the first `total` was initialised above: each chunk's prefix
    // `..written` by `WriteOnce`'s appends (each counts exactly the elements it wrote) and the rest by
    // the zero fill.
    unsafe { v.set_len(total) };
    v
}

/// A slab of uninitialised values, written front to back by appends.
pub(crate) struct WriteOnce<'a> {
    chunk: &'a mut [std::mem::MaybeUninit<f32>],
    written: usize,
}

impl WriteOnce<'_> {
    /// Appends `f(a[i], b[i])` for every `i` (as many as fit).
    #[inline(always)]
    fn extend_map2(&mut self, a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) {
        let rest = &mut self.chunk[self.written..];
        let n = rest.len().min(a.len()).min(b.len());
        for ((d, &x), &y) in rest[..n].iter_mut().zip(&a[..n]).zip(&b[..n]) {
            d.write(f(x, y));
        }
        self.written += n;
    }

    /// Appends `n` zeros (as many as fit).
    #[inline(always)]
    fn extend_zeros(&mut self, n: usize) {
        let rest = &mut self.chunk[self.written..];
        let n = n.min(rest.len());
        for d in &mut rest[..n] {
            d.write(0.0);
        }
        self.written += n;
    }
}

/// Lanes of a z-resize output row of `n` values: 16, 32 or 64 (the resizes here have at most 64).
fn z_lanes(n: usize) -> usize {
    match n {
        0..=16 => 16,
        17..=32 => 32,
        _ => 64,
    }
}

/// [`row_times_matrix`] with the lane count of [`z_lanes`]`(out.len())`.
#[inline(always)]
fn row_times_z(row: &[f32], m: &[f32], out: &mut [f32]) {
    match z_lanes(out.len()) {
        16 => row_times_matrix::<16>(row, m, out),
        32 => row_times_matrix::<32>(row, m, out),
        _ => row_times_matrix::<64>(row, m, out),
    }
}

/// The z interpolation matrix as rows of `lanes` values: `m[i][o]` (input i, output o) for the
/// forward resize, or `m[o][i]` (`transpose`), zero beyond the other side.
fn z_matrix(taps: &[ResizeTap], n_in: usize, lanes: usize, transpose: bool) -> Vec<f32> {
    let rows = if transpose { taps.len() } else { n_in };
    let mut m = vec![0.0f32; rows * lanes];
    for (o, t) in taps.iter().enumerate() {
        for (i, w) in [(t.i0, 1.0 - t.lambda), (t.i1, t.lambda)] {
            let (r, l) = if transpose { (o, i) } else { (i, o) };
            if l < lanes
                && let Some(v) = m.get_mut(r * lanes + l)
            {
                *v += w;
            }
        }
    }
    m
}

/// `Σ_k row[k] · m[k]` over the `lanes`-wide rows of `m` (a small dense matrix product, vectorised
/// along the output; the interpolation matrix has two nonzeros per column).
#[inline(always)]
fn row_times_matrix<const L: usize>(row: &[f32], m: &[f32], out: &mut [f32]) {
    let mut acc = [0.0f32; L];
    for (&g, mk) in row.iter().zip(m.chunks_exact(L)) {
        if let Ok(mk) = <&[f32; L]>::try_from(mk) {
            for (a, &w) in acc.iter_mut().zip(mk) {
                *a += g * w;
            }
        }
    }
    let n = out.len().min(L);
    out[..n].copy_from_slice(&acc[..n]);
}

/// z then y resize of one input x slab `src` of `shape` into `dst` (`(c, n_out)` rows of `rs_out`, zero
/// tails); `mz` is [`z_matrix`] and `zr` scratch for `c · n · n_out` values.
#[allow(clippy::too_many_arguments)]
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn resize_slab<'a>(
    src: &[f32],
    shape: &Vol,
    taps: &[ResizeTap],
    mz: &[f32],
    n_out: usize,
    rs_out: usize,
    zr: &mut [f32],
    dst: &mut WriteOnce<'a>,
) {
    let (n, rs) = (shape.n, shape.rs);
    // Along z, for every input row of the slab.
    for (row, out) in src.chunks_exact(rs).zip(zr.chunks_exact_mut(n_out)) {
        row_times_z(&row[..n], mz, out);
    }
    // Along y: blend two rows; zero row tails.
    for ch in 0..shape.c {
        for ty in taps {
            let r0 = &zr[(ch * n + ty.i0) * n_out..][..n_out];
            let r1 = &zr[(ch * n + ty.i1) * n_out..][..n_out];
            let (mu, la) = (1.0 - ty.lambda, ty.lambda);
            dst.extend_map2(r0, r1, |a, b| mu * a + la * b);
            dst.extend_zeros(rs_out - n_out);
        }
    }
}

/// `d = (1−λ)·a + λ·b`, every element of `d` written.
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn blend<'a>(d: &mut WriteOnce<'a>, a: &[f32], b: &[f32], lambda: f32) {
    let mu = 1.0 - lambda;
    d.extend_map2(a, b, |a, b| mu * a + lambda * b);
}

/// `d += w·a`.
#[inline(always)]
fn accumulate(d: &mut [f32], a: &[f32], w: f32) {
    for (d, &a) in d.iter_mut().zip(a) {
        *d += w * a;
    }
}

/// Transpose of [`resize`]: the gradient with respect to the side-`n_in` input, dense rows, from a
/// gradient volume `grad` laid out like a [`Vol`] with `(channels, side, row stride)` = `dims`. x first
/// (each input slab gathers the output slabs that read it, vectorised), then y and z on the smaller slabs.
pub(crate) fn resize_transpose(
    grad: &[f32],
    dims: (usize, usize, usize),
    n_in: usize,
    taps: &[ResizeTap],
) -> Vol {
    let (c, n_out, rs) = dims;
    let g_slab = c * n_out * rs;
    // For every input index, the outputs that read it and their weights (the same along x, y, z).
    let mut sources: Vec<Vec<(usize, f32)>> = vec![Vec::new(); n_in];
    for (xo, t) in taps.iter().enumerate() {
        sources[t.i0].push((xo, 1.0 - t.lambda));
        sources[t.i1].push((xo, t.lambda));
    }
    let mz = z_matrix(taps, n_in, z_lanes(n_in), true);
    let plane = c * n_in * n_in;
    let mut out = Vol::zeros(c, n_in, n_in);
    out.data
        .par_chunks_mut(plane)
        .zip(&sources)
        .for_each(|(dst, src)| {
            let mut gx = vec![0.0f32; g_slab];
            let mut gy = vec![0.0f32; n_in * rs];
            resize_transpose_slab(grad, dims, n_in, taps, &mz, src, &mut gx, &mut gy, dst);
        });
    out
}

/// One input x slab of [`resize_transpose`]: gather the output slabs `src` along x into `gx`, then per
/// channel scatter rows along y into `gy` and multiply by the transposed z matrix `mz` into `dst`.
#[allow(clippy::too_many_arguments)]
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn resize_transpose_slab(
    grad: &[f32],
    dims: (usize, usize, usize),
    n_in: usize,
    taps: &[ResizeTap],
    mz: &[f32],
    src: &[(usize, f32)],
    gx: &mut [f32],
    gy: &mut [f32],
    dst: &mut [f32],
) {
    let (c, n_out, rs) = dims;
    let g_slab = c * n_out * rs;
    // Along x.
    for &(xo, wgt) in src {
        accumulate(gx, &grad[xo * g_slab..][..g_slab], wgt);
    }
    for ch in 0..c {
        // Along y: each output row goes to two input rows.
        gy.fill(0.0);
        for (yo, ty) in taps.iter().enumerate() {
            let r = &gx[(ch * n_out + yo) * rs..][..rs];
            accumulate(&mut gy[ty.i0 * rs..][..rs], r, 1.0 - ty.lambda);
            accumulate(&mut gy[ty.i1 * rs..][..rs], r, ty.lambda);
        }
        // Along z.
        for (yi, r) in gy.chunks_exact(rs).enumerate() {
            let d = &mut dst[(ch * n_in + yi) * n_in..][..n_in];
            row_times_z(&r[..n_out], mz, d);
        }
    }
}

/// `grad ⊙ (act > 0)`, optionally broadcast from one channel with per-channel scales (the 1×1 conv),
/// zero-padded by 2 on every side with row stride `rs` (the input of a backward conv).
pub(crate) fn mask_pad(grad: &Vol, act: &Vol, scales: Option<&[f32; 4]>, rs: usize) -> Vol {
    let n = act.n;
    let mut out = Vol::zeros(act.c, n + 4, rs);
    let slab = out.slab_len();
    out.data
        .par_chunks_mut(slab)
        .enumerate()
        .skip(2)
        .take(n)
        .for_each(|(xp, dst)| mask_pad_slab(grad, act, scales, rs, xp - 2, dst));
    out
}

#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn mask_pad_slab(
    grad: &Vol,
    act: &Vol,
    scales: Option<&[f32; 4]>,
    rs: usize,
    x: usize,
    dst: &mut [f32],
) {
    let (c, n) = (act.c, act.n);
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
}

// ---------------------------------------------------------------------------------------------------------
// Dense helpers.

/// `relu(xᵀ W + b)` with `W` row-major `(in, out)`.
pub(crate) fn dense_relu(x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
    let mut out = b.to_vec();
    dense_accumulate(&mut out, x, w);
    for v in &mut out {
        *v = v.max(0.0);
    }
    out
}

/// `xᵀ W` with `W` row-major `(in, n_out)`: a dense layer without bias (also a tangent of one).
pub(crate) fn dense_linear(x: &[f32], w: &[f32], n_out: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; n_out];
    dense_accumulate(&mut out, x, w);
    out
}

/// `out += xᵀ W`, skipping zero inputs (ReLU outputs).
fn dense_accumulate(out: &mut [f32], x: &[f32], w: &[f32]) {
    let n_out = out.len();
    for (k, &xk) in x.iter().enumerate() {
        if xk != 0.0 {
            axpy(out, xk, &w[k * n_out..(k + 1) * n_out]);
        }
    }
}

/// `W g` with `W` row-major `(n_in, out)`: the input gradient of a dense layer.
pub(crate) fn dense_transpose(g: &[f32], w: &[f32], n_in: usize) -> Vec<f32> {
    let n_out = g.len();
    (0..n_in)
        .map(|k| dot(&w[k * n_out..(k + 1) * n_out], g))
        .collect()
}

/// Zeroes the gradient where the ReLU output `act` is not positive.
pub(crate) fn relu_mask(g: &mut [f32], act: &[f32]) {
    for (g, &a) in g.iter_mut().zip(act) {
        if a <= 0.0 {
            *g = 0.0;
        }
    }
}

/// `Σ a` in 8 independent lanes (vectorisable; rows here are at most a few dozen values).
#[inline]
pub(crate) fn lane_sum(a: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = a.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for (s, &v) in acc.iter_mut().zip(c) {
            *s += v;
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `Σ a·b` in f64 with 8 independent lanes.
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
pub(crate) fn dot_f64(a: &[f32], b: &[f32]) -> f64 {
    const L: usize = 8;
    let mut acc = [0.0f64; L];
    let (ac, bc) = (a.chunks_exact(L), b.chunks_exact(L));
    let tail: f64 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(&x, &y)| x as f64 * y as f64)
        .sum();
    for (x, y) in ac.zip(bc) {
        for l in 0..L {
            acc[l] += x[l] as f64 * y[l] as f64;
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// `Σ a` in f64 with 8 independent lanes.
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
pub(crate) fn sum_f64(a: &[f32]) -> f64 {
    const L: usize = 8;
    let mut acc = [0.0f64; L];
    let chunks = a.chunks_exact(L);
    let tail: f64 = chunks.remainder().iter().map(|&x| x as f64).sum();
    for x in chunks {
        for l in 0..L {
            acc[l] += x[l] as f64;
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// `y += a·x`.
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
pub(crate) fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = x.mul_add(a, *y);
    }
}

/// `Σ a·b`.
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma", "aarch64+neon"))]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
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
