//! The discretized SO(3) grid of the initialization network (method §2): the base grid of Yershova et al.
//! (2010), HEALPix NESTED cells on S² for `(θ, φ)` times a uniform grid on S¹ for `ψ`, in Hopf coordinates.
//!
//! A cell's quaternion rotates points from the object (SDF) frame to the frame the network predicts in
//! (its camera frame). Cell `index = k·N_s2 + j`: ψ cell `k` is the slow index, HEALPix pixel `j` the fast one.
//! Also here: cell neighbourhoods, the orientation prior of method §5.2 and uniform random rotations.

use std::f64::consts::TAU;
use std::sync::OnceLock;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rayon::prelude::*;

use super::healpix::HealpixNest;

/// Largest supported grid resolution (`72·8^5 ≈ 2.4 M` cells).
pub const MAX_RESOLUTION: u32 = 5;

/// Default concentration κ of [`upright_prior`]: a cell tilted by 30° from upright keeps weight 0.34,
/// one tilted by 60° keeps 0.018, one lying on its side (90°) keeps 3·10⁻⁴. The grid spacing is ~30° at
/// resolution 1, so the prior favours the upright ring of cells without ruling out tilted ones.
pub const DEFAULT_UPRIGHT_KAPPA: f64 = 8.0;

/// Tolerance on `z = −1` for a HEALPix corner to be the south pole.
const SOUTH_POLE_TOLERANCE: f64 = 1e-12;

/// Errors building or querying the SO(3) grid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum So3GridError {
    /// The resolution is above [`MAX_RESOLUTION`].
    #[error("SO(3) grid resolution {resolution} is above the supported maximum {MAX_RESOLUTION}")]
    ResolutionTooLarge {
        /// The resolution asked for.
        resolution: u32,
    },
    /// A quaternion given as `[x, y, z, w]` has zero or non-finite norm.
    #[error("quaternion [x, y, z, w] = {xyzw:?} has zero or non-finite norm")]
    BadQuaternion {
        /// The components given.
        xyzw: [f64; 4],
    },
}

/// Errors of the orientation prior functions.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PriorError {
    /// A weight vector does not have one entry per grid cell.
    #[error("{what} has {found} entries where the grid has {expected} cells")]
    LengthMismatch {
        /// Which input ("probabilities", "prior", "train prior").
        what: &'static str,
        /// Number of grid cells.
        expected: usize,
        /// Number of entries given.
        found: usize,
    },
    /// A weight is negative, NaN or infinite.
    #[error("{what} entry {index} is {value}; weights must be finite and non-negative")]
    BadWeight {
        /// Which input.
        what: &'static str,
        /// The cell index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The training prior is zero for a cell, so the ratio `prior / train prior` is undefined there.
    #[error("train prior entry {index} is 0; the training prior must be positive on every cell")]
    ZeroTrainPrior {
        /// The cell index.
        index: usize,
    },
    /// The prior is zero wherever the probabilities are non-zero.
    #[error(
        "posterior × prior is zero on every cell; the prior rules out every orientation the network allows"
    )]
    AllZero,
    /// The up direction of [`upright_prior`] is zero or not finite.
    #[error("up direction {up:?} has zero or non-finite length")]
    BadUpDirection {
        /// The direction given.
        up: [f64; 3],
    },
    /// The concentration of [`upright_prior`] is negative or not finite.
    #[error("upright prior concentration κ = {kappa} must be finite and non-negative")]
    BadConcentration {
        /// The value given.
        kappa: f64,
    },
}

/// Nearest-neighbour geodesic spacing of the grid cell centres, radians: for each cell the angle to its
/// nearest other cell, summarized over all cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpacingStats {
    /// Smallest nearest-neighbour angle.
    pub min: f64,
    /// Largest nearest-neighbour angle.
    pub max: f64,
    /// Mean nearest-neighbour angle.
    pub mean: f64,
}

/// Cell neighbourhoods in compressed rows: the neighbours of cell `i` are `indices[offsets[i]..offsets[i+1]]`.
#[derive(Debug, Clone)]
struct Neighbourhoods {
    offsets: Vec<usize>,
    indices: Vec<usize>,
}

/// The SO(3) grid of method §2 at one resolution, with the cell quaternions precomputed.
#[derive(Debug, Clone)]
pub struct So3Grid {
    resolution: u32,
    healpix: HealpixNest,
    n_s1: usize,
    n_s2: usize,
    quaternions: Vec<UnitQuaternion<f64>>,
    /// Computed on first use, O(N).
    neighbourhoods: OnceLock<Neighbourhoods>,
    /// Computed on first use, O(N²).
    spacing: OnceLock<SpacingStats>,
}

impl So3Grid {
    /// The grid of resolution `resolution`: `72·8^resolution` cells (72, 576 for the default resolution 1,
    /// 4608 for 2). Each resolution is built independently; a finer grid does not subdivide a coarser one.
    pub fn new(resolution: u32) -> Result<Self, So3GridError> {
        if resolution > MAX_RESOLUTION {
            return Err(So3GridError::ResolutionTooLarge { resolution });
        }
        let healpix = HealpixNest::from_order(resolution)
            .map_err(|_| So3GridError::ResolutionTooLarge { resolution })?;
        let n_s1 = 6usize << resolution;
        let n_s2 = healpix.npix() as usize;
        let mut pixels = Vec::with_capacity(n_s2);
        for j in 0..healpix.npix() {
            // j < npix, so pix2ang cannot fail.
            pixels.push(healpix.pix2ang(j).unwrap_or((0.0, 0.0)));
        }
        let mut quaternions = Vec::with_capacity(n_s1 * n_s2);
        for k in 0..n_s1 {
            let psi = psi_centre(k, n_s1);
            for &(theta, phi) in &pixels {
                quaternions.push(quaternion_from_hopf(psi, theta, phi));
            }
        }
        Ok(Self {
            resolution,
            healpix,
            n_s1,
            n_s2,
            quaternions,
            neighbourhoods: OnceLock::new(),
            spacing: OnceLock::new(),
        })
    }

    /// The resolution this grid was built with.
    pub fn resolution(&self) -> u32 {
        self.resolution
    }

    /// Number of cells, `72·8^resolution`.
    pub fn len(&self) -> usize {
        self.quaternions.len()
    }

    /// Always false: every grid has at least 72 cells.
    pub fn is_empty(&self) -> bool {
        self.quaternions.is_empty()
    }

    /// Number of ψ (S¹) cells, `6·2^resolution`.
    pub fn s1_len(&self) -> usize {
        self.n_s1
    }

    /// Number of HEALPix (S²) cells, `12·4^resolution`.
    pub fn s2_len(&self) -> usize {
        self.n_s2
    }

    /// Centre of ψ cell `k`, radians: `k·2π/n1 + π/n1`.
    pub fn psi(&self, k: usize) -> f64 {
        psi_centre(k, self.n_s1)
    }

    /// All cell quaternions (object → network frame), by cell index.
    pub fn quaternions(&self) -> &[UnitQuaternion<f64>] {
        &self.quaternions
    }

    /// The centre rotation of cell `index` (method §2 "g"), object → network frame.
    ///
    /// # Panics
    /// If `index >= self.len()` (like slice indexing; use [`Self::quaternions`] with `get` otherwise).
    pub fn quaternion(&self, index: usize) -> UnitQuaternion<f64> {
        self.quaternions[index]
    }

    /// The centre rotation of cell `index` as `[x, y, z, w]`, with `x ≥ 0` (as the reference stores it).
    ///
    /// # Panics
    /// If `index >= self.len()`.
    pub fn quaternion_xyzw(&self, index: usize) -> [f64; 4] {
        let q = &self.quaternions[index];
        [q.i, q.j, q.k, q.w]
    }

    /// The cell containing rotation `q` in Hopf coordinates (method §2 "h"). `q` and `−q` give the same cell.
    /// This is the containing cell, not always the cell with the geodesically nearest centre (method §9.14).
    /// A quaternion with non-finite components gives an unspecified but valid cell.
    pub fn index_of(&self, q: &UnitQuaternion<f64>) -> usize {
        let (psi, theta, phi) = hopf_coordinates(q);
        let k = py_floor_div(psi, TAU / self.n_s1 as f64);
        // psi < 2π, but the division can round up to n1; NaN casts to 0.
        let k = (k.max(0.0) as usize).min(self.n_s1 - 1);
        let j = self.healpix.ang2pix(theta, phi) as usize;
        k * self.n_s2 + j
    }

    /// [`Self::index_of`] for an `[x, y, z, w]` quaternion (normalized here).
    pub fn index_of_xyzw(&self, xyzw: [f64; 4]) -> Result<usize, So3GridError> {
        let q = Quaternion::new(xyzw[3], xyzw[0], xyzw[1], xyzw[2]);
        let norm = q.norm();
        if !norm.is_finite() || norm == 0.0 {
            return Err(So3GridError::BadQuaternion { xyzw });
        }
        Ok(self.index_of(&UnitQuaternion::new_unchecked(q / norm)))
    }

    /// The neighbours of cell `index`: every other cell whose (closed) region in SO(3) touches the region of
    /// `index`, ascending. Symmetric: `a ∈ N(b) ⇔ b ∈ N(a)`; `index` itself is not included.
    ///
    /// Cells are products `P_j × [ψ_k ± Δψ/2]` in Hopf coordinates, so two cells touch when their HEALPix pixels
    /// share a corner (or are equal) and their ψ cells are equal or adjacent (cyclically): 26 neighbours for most
    /// cells, 23 where the pixel has 7 neighbours. The Hopf map folds at θ = π (the 180° rotations about axes in
    /// the y-z plane), where the rotation depends only on `φ + ψ/2`: every cell of a pixel touching the south pole
    /// contains more than half of that circle of rotations, so all those `4·n1` cells touch each other
    /// (they are thin, twisted cells whose points can lie ~90° from the cell centre).
    ///
    /// With this definition "the true cell is the top-1 cell or one of its neighbours" counts exactly the
    /// predictions whose region borders the true region: a label that any small rotation could flip.
    /// The first call computes all neighbourhoods.
    ///
    /// # Panics
    /// If `index >= self.len()`.
    pub fn neighbours(&self, index: usize) -> &[usize] {
        let n = self
            .neighbourhoods
            .get_or_init(|| compute_neighbourhoods(&self.healpix, self.n_s1));
        &n.indices[n.offsets[index]..n.offsets[index + 1]]
    }

    /// Nearest-neighbour geodesic spacing of the cell centres (radians). Resolution 1: min 27.84°,
    /// max 30.00°, mean 29.26°. The first call costs O(N²) (~10 ms at resolution 2).
    pub fn spacing(&self) -> SpacingStats {
        *self
            .spacing
            .get_or_init(|| compute_spacing(&self.quaternions))
    }
}

/// Centre of ψ cell `k` of `n1`, radians (cryodrgn `grid_s1`: `k·dt + dt/2`, `dt = 2π/n1`).
fn psi_centre(k: usize, n1: usize) -> f64 {
    let dt = TAU / n1 as f64;
    k as f64 * dt + dt / 2.0
}

/// The rotation with Hopf coordinates `(ψ, θ, φ)` (method §2 "g"), sign chosen so that `x ≥ 0`.
fn quaternion_from_hopf(psi: f64, theta: f64, phi: f64) -> UnitQuaternion<f64> {
    let (st, ct) = (theta / 2.0).sin_cos();
    let x = ct * (psi / 2.0).sin();
    let y = st * (phi + psi / 2.0).cos();
    let z = st * (phi + psi / 2.0).sin();
    let w = ct * (psi / 2.0).cos();
    let q = if x < 0.0 {
        Quaternion::new(-w, -x, -y, -z)
    } else {
        Quaternion::new(w, x, y, z)
    };
    // The components have unit norm by construction (up to rounding, which the reference keeps too).
    UnitQuaternion::new_unchecked(q)
}

/// Hopf coordinates `(ψ, θ, φ)` of a rotation, radians, with ψ and φ wrapped into `[0, 2π)` and θ in `[0, π]`.
/// At θ = π (x = w = 0) φ is `atan2(0, 0) = 0`, as in the reference.
pub fn hopf_coordinates(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    let (x, y, z, w) = (q.i, q.j, q.k, q.w);
    let psi = wrap_two_pi(2.0 * x.atan2(w));
    let theta = 2.0 * (y * y + z * z).sqrt().atan2((w * w + x * x).sqrt());
    let phi = wrap_two_pi((z * w - x * y).atan2(y * w + x * z));
    (psi, theta, phi)
}

/// Wraps an angle from `(−4π, 4π)` into `[0, 2π)` the way the reference does (repeated ±2π), so that values
/// that round to 2π after adding it end at 0.
fn wrap_two_pi(mut a: f64) -> f64 {
    // Inputs come from atan2, so each loop runs at most twice; the bound guards against infinities.
    for _ in 0..4 {
        if a < 0.0 {
            a += TAU;
        }
    }
    for _ in 0..4 {
        if a >= TAU {
            a -= TAU;
        }
    }
    a
}

/// Python's float floor division `a // b` (CPython `float_floor_div`: from the exact `fmod` remainder, so a
/// quotient that is an integer up to rounding is not floored below it).
fn py_floor_div(a: f64, b: f64) -> f64 {
    let rem = a % b;
    let mut div = (a - rem) / b;
    if rem != 0.0 && ((b < 0.0) != (rem < 0.0)) {
        div -= 1.0;
    }
    if div == 0.0 {
        return 0.0_f64.copysign(a / b);
    }
    let mut floor = div.floor();
    if div - floor > 0.5 {
        floor += 1.0;
    }
    floor
}

/// Geodesic angle between two rotations, radians in `[0, π]`: the angle of the rotation `a⁻¹·b`. Invariant
/// to the sign of either quaternion.
pub fn geodesic_angle(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let r = a.inverse() * b;
    2.0 * r.vector().norm().atan2(r.w.abs())
}

fn compute_spacing(quaternions: &[UnitQuaternion<f64>]) -> SpacingStats {
    let n = quaternions.len();
    if n < 2 {
        return SpacingStats {
            min: 0.0,
            max: 0.0,
            mean: 0.0,
        };
    }
    let coords: Vec<[f64; 4]> = quaternions.iter().map(|q| [q.i, q.j, q.k, q.w]).collect();
    // |a·b| = cos(angle/2): the largest absolute dot product is the nearest rotation.
    let nearest: Vec<f64> = coords
        .par_iter()
        .enumerate()
        .map(|(i, a)| {
            let mut best = 0.0f64;
            for (j, b) in coords.iter().enumerate() {
                if j != i {
                    best = best.max((a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]).abs());
                }
            }
            2.0 * best.min(1.0).acos()
        })
        .collect();
    SpacingStats {
        min: nearest.iter().copied().fold(f64::INFINITY, f64::min),
        max: nearest.iter().copied().fold(0.0, f64::max),
        mean: nearest.iter().sum::<f64>() / n as f64,
    }
}

fn compute_neighbourhoods(healpix: &HealpixNest, n_s1: usize) -> Neighbourhoods {
    let n_s2 = healpix.npix() as usize;
    let pixel_adjacency = healpix.adjacency();
    // Pixels with a corner at the south pole (θ = π).
    let south: Vec<usize> = (0..n_s2)
        .filter(|&j| {
            healpix
                .corners(j as u64)
                .is_ok_and(|cs| cs.iter().any(|c| c[2] <= -1.0 + SOUTH_POLE_TOLERANCE))
        })
        .collect();
    let mut offsets = Vec::with_capacity(n_s1 * n_s2 + 1);
    offsets.push(0);
    let mut indices = Vec::new();
    let mut list = Vec::new();
    for k in 0..n_s1 {
        for j in 0..n_s2 {
            list.clear();
            let others = pixel_adjacency.get(j).map_or(&[][..], Vec::as_slice);
            for jp in std::iter::once(j as u64).chain(others.iter().copied()) {
                for dk in [n_s1 - 1, 0, 1] {
                    list.push((k + dk) % n_s1 * n_s2 + jp as usize);
                }
            }
            if south.contains(&j) {
                for kk in 0..n_s1 {
                    list.extend(south.iter().map(|&js| kk * n_s2 + js));
                }
            }
            let me = k * n_s2 + j;
            list.retain(|&c| c != me);
            list.sort_unstable();
            list.dedup();
            indices.extend_from_slice(&list);
            offsets.push(indices.len());
        }
    }
    Neighbourhoods { offsets, indices }
}

/// Numerically stable softmax: `exp(l_i − max l) / Σ exp(l_j − max l)`. Empty input gives an empty vector;
/// a NaN logit makes every output NaN.
pub fn softmax(logits: &[f64]) -> Vec<f64> {
    let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let exps: Vec<f64> = logits.iter().map(|&l| (l - max).exp()).collect();
    let sum: f64 = exps.iter().sum();
    exps.into_iter().map(|e| e / sum).collect()
}

/// Applies an orientation prior to the network's per-cell probabilities (method §5.2):
/// `p_i · prior_i / train_prior_i`, L1-normalized. `train_prior` is the orientation distribution the network
/// was trained with (uniform when `None`, then this is `p · prior` normalized). Priors need not be normalized.
pub fn apply_prior(
    probabilities: &[f64],
    prior: &[f64],
    train_prior: Option<&[f64]>,
) -> Result<Vec<f64>, PriorError> {
    let n = probabilities.len();
    check_weights("probabilities", probabilities, n)?;
    check_weights("prior", prior, n)?;
    let mut out: Vec<f64> = probabilities
        .iter()
        .zip(prior)
        .map(|(p, w)| p * w)
        .collect();
    if let Some(train) = train_prior {
        check_weights("train prior", train, n)?;
        for (i, (o, t)) in out.iter_mut().zip(train).enumerate() {
            if *t == 0.0 {
                return Err(PriorError::ZeroTrainPrior { index: i });
            }
            *o /= t;
        }
    }
    let sum: f64 = out.iter().sum();
    if !(sum > 0.0 && sum.is_finite()) {
        return Err(PriorError::AllZero);
    }
    out.iter_mut().for_each(|o| *o /= sum);
    Ok(out)
}

fn check_weights(what: &'static str, weights: &[f64], expected: usize) -> Result<(), PriorError> {
    if weights.len() != expected {
        return Err(PriorError::LengthMismatch {
            what,
            expected,
            found: weights.len(),
        });
    }
    match weights.iter().position(|w| !(w.is_finite() && *w >= 0.0)) {
        Some(index) => Err(PriorError::BadWeight {
            what,
            index,
            value: weights[index],
        }),
        None => Ok(()),
    }
}

/// An "upright" orientation prior over the grid cells: weight `exp(κ·(cos α − 1))` per cell, where α is the
/// angle between the cell's object y axis (`R·e_y`, the up axis of the canonical object frame) and `up`.
/// `up` is a direction in the frame the grid rotations map into (the network's camera frame). Weights lie in
/// `(0, 1]` (1 for exactly upright cells); κ = 0 gives a uniform prior, see [`DEFAULT_UPRIGHT_KAPPA`].
pub fn upright_prior(
    grid: &So3Grid,
    up: &Vector3<f64>,
    kappa: f64,
) -> Result<Vec<f64>, PriorError> {
    let norm = up.norm();
    if !norm.is_finite() || norm == 0.0 {
        return Err(PriorError::BadUpDirection {
            up: [up.x, up.y, up.z],
        });
    }
    if !(kappa.is_finite() && kappa >= 0.0) {
        return Err(PriorError::BadConcentration { kappa });
    }
    let up = up / norm;
    Ok(grid
        .quaternions()
        .iter()
        .map(|q| {
            let cos_angle = (q * Vector3::y()).dot(&up).clamp(-1.0, 1.0);
            (kappa * (cos_angle - 1.0)).exp()
        })
        .collect())
}

/// The uniformly distributed rotation of Shoemake (1992) from three uniforms in `[0, 1)` (method §1.3):
/// `(x, y, z, w) = (√(1−u1) sin 2πu2, √(1−u1) cos 2πu2, √u1 sin 2πu3, √u1 cos 2πu3)`.
pub fn uniform_quaternion_from_uniforms(u1: f64, u2: f64, u3: f64) -> UnitQuaternion<f64> {
    let a = (1.0 - u1).max(0.0).sqrt();
    let b = u1.max(0.0).sqrt();
    let (s2, c2) = (TAU * u2).sin_cos();
    let (s3, c3) = (TAU * u3).sin_cos();
    UnitQuaternion::new_normalize(Quaternion::new(b * c3, a * s2, a * c2, b * s3))
}

/// A uniformly distributed random rotation (Shoemake), drawing `u1, u2, u3` in that order from `rng`.
pub fn random_uniform_quaternion(rng: &mut impl rand::Rng) -> UnitQuaternion<f64> {
    let u1: f64 = rng.random();
    let u2: f64 = rng.random();
    let u3: f64 = rng.random();
    uniform_quaternion_from_uniforms(u1, u2, u3)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn python_floor_division() {
        assert_eq!(py_floor_div(7.0, 2.0), 3.0);
        assert_eq!(py_floor_div(-7.0, 2.0), -4.0);
        assert_eq!(py_floor_div(0.0, 2.0), 0.0);
        // π // (π/6) is 6 in Python although π / (π/6) may round either way.
        assert_eq!(py_floor_div(PI, TAU / 12.0), 6.0);
    }

    #[test]
    fn wrapping_rounds_to_zero() {
        assert_eq!(wrap_two_pi(-1e-20), 0.0);
        assert_eq!(wrap_two_pi(TAU), 0.0);
        assert!((wrap_two_pi(-1.0) - (TAU - 1.0)).abs() < 1e-15);
    }

    #[test]
    fn softmax_is_stable() {
        let p = softmax(&[1000.0, 1000.0, 0.0]);
        assert!((p[0] - 0.5).abs() < 1e-12 && (p[1] - 0.5).abs() < 1e-12 && p[2] < 1e-300);
        assert!(softmax(&[]).is_empty());
    }
}
