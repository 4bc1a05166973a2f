//! The aspect stretch of a decoded SDF grid: one more shape variable, the log ratio of an object's height
//! (its normalized +y) to its width (x and z), for shapes that the VAE's latent space does not reach (a bottle
//! slimmer than every training bottle, a bowl flatter than every training bowl).
//!
//! The stretch never moves surface out of the cube: a taller aspect (`log_aspect > 0`, `ρ = e^a`) squeezes x
//! and z by `1/ρ`, a flatter one squeezes y by `ρ`. The values are divided by the squeeze factor so that the
//! field stays a lower bound of the distance (the renderer's sphere tracing relies on that):
//!
//! - `a ≥ 0`: `G'(x, y, z) = G(ρx, y, ρz) / ρ`;
//! - `a < 0`: `G'(x, y, z) = ρ · G(x, y/ρ, z)`.
//!
//! Both branches shrink the object as a whole as well (the width by `1/ρ`, or the height by `ρ`): the fit's
//! scale variable takes that back (see [`crate::fit::optimize`]), so that the width is `s·e^(−a/2)` and the
//! height `s·e^(a/2)` for a geometric-mean scale `s`, smooth across `a = 0`.
//!
//! Each branch is a separable trilinear resampling (bilinear in x–z, or linear in y), so a stretch costs two
//! passes over the grid, not a decode.

use rayon::prelude::*;

use super::SdfGrid;

/// Largest |log aspect| the fit may reach: a height 1.5× (or 1/1.5×) the width that the latent gives.
pub const MAX_LOG_ASPECT: f64 = 0.405;

/// One axis of the resampling: for every output vertex, the source cell (clamped to the grid, as
/// [`SdfGrid::sample_extrapolated`] clamps it) and the fraction in it (not clamped: linear extrapolation).
struct AxisMap {
    base: Vec<usize>,
    frac: Vec<f64>,
}

impl AxisMap {
    /// The source positions `factor · u` of the vertices `u = −1 + i·h`. At `factor = 1` every source is a
    /// vertex; its cell is then the one on the outward side (away from the centre), the side that either
    /// branch's source moves into as `|a|` grows, so that the derivatives at `a = 0` are the one-sided ones.
    fn new(r: usize, factor: f64) -> Self {
        let h = 2.0 / (r as f64 - 1.0);
        let centre = (r as f64 - 1.0) / 2.0;
        let (base, frac) = (0..r)
            .map(|i| {
                let (t, b) = if factor == 1.0 {
                    let outward = if (i as f64) < centre {
                        i.saturating_sub(1)
                    } else {
                        i
                    };
                    (i as f64, outward)
                } else {
                    let t = (factor * (-1.0 + i as f64 * h) + 1.0) / h;
                    (t, t.floor().max(0.0) as usize)
                };
                let b = b.min(r - 2);
                (b, t - b as f64)
            })
            .unzip();
        Self { base, frac }
    }

    fn cell(&self, i: usize) -> (usize, f64) {
        (self.base[i], self.frac[i])
    }
}

/// Normalized coordinate of vertex `i` of a grid of resolution `r`.
#[inline]
fn coordinate(r: usize, i: usize) -> f64 {
    -1.0 + i as f64 * 2.0 / (r as f64 - 1.0)
}

/// The bilinear sample of `grid` in the x–z plane of row `j` at cells `x` and `z`: value and its
/// derivatives along x and z (normalized units).
#[inline]
fn sample_xz(grid: &SdfGrid, (bi, fi): (usize, f64), j: usize, (bk, fk): (usize, f64)) -> [f64; 3] {
    let (r, g) = (grid.resolution(), grid.values());
    let v = |x: usize, z: usize| g[((bi + x) * r + j) * r + bk + z] as f64;
    let (v00, v01, v10, v11) = (v(0, 0), v(0, 1), v(1, 0), v(1, 1));
    let h = grid.spacing();
    [
        (1.0 - fi) * ((1.0 - fk) * v00 + fk * v01) + fi * ((1.0 - fk) * v10 + fk * v11),
        ((1.0 - fk) * (v10 - v00) + fk * (v11 - v01)) / h,
        ((1.0 - fi) * (v01 - v00) + fi * (v11 - v10)) / h,
    ]
}

/// The linear sample of `grid` along y at column (`i`, `k`) and cell `y`: value and its derivative along y.
#[inline]
fn sample_y(grid: &SdfGrid, i: usize, (bj, fj): (usize, f64), k: usize) -> [f64; 2] {
    let (r, g) = (grid.resolution(), grid.values());
    let v0 = g[(i * r + bj) * r + k] as f64;
    let v1 = g[(i * r + bj + 1) * r + k] as f64;
    [(1.0 - fj) * v0 + fj * v1, (v1 - v0) / grid.spacing()]
}

/// The grid of `grid`'s shape at `log_aspect` (a copy when it is 0; [`stretched`] takes the grid instead).
pub fn stretch(grid: &SdfGrid, log_aspect: f64) -> SdfGrid {
    let r = grid.resolution();
    let mut out = vec![0.0f32; r * r * r];
    let rho = log_aspect.exp();
    if log_aspect > 0.0 {
        let map = AxisMap::new(r, rho);
        out.par_chunks_mut(r * r).enumerate().for_each(|(i, slab)| {
            for j in 0..r {
                for k in 0..r {
                    let [value, _, _] = sample_xz(grid, map.cell(i), j, map.cell(k));
                    slab[j * r + k] = (value / rho) as f32;
                }
            }
        });
    } else if log_aspect < 0.0 {
        let map = AxisMap::new(r, 1.0 / rho);
        out.par_chunks_mut(r * r).enumerate().for_each(|(i, slab)| {
            for j in 0..r {
                for k in 0..r {
                    let [value, _] = sample_y(grid, i, map.cell(j), k);
                    slab[j * r + k] = (rho * value) as f32;
                }
            }
        });
    } else {
        out.copy_from_slice(grid.values());
    }
    SdfGrid::from_values_unchecked(r, out)
}

/// `grid` at `log_aspect`: itself at 0, else [`stretch`]ed.
pub fn stretched(grid: SdfGrid, log_aspect: f64) -> SdfGrid {
    if log_aspect == 0.0 {
        grid
    } else {
        stretch(&grid, log_aspect)
    }
}

/// Back-propagates through [`stretch`]`(grid, log_aspect)`: `grad` holds `dL/dG'` per vertex of the
/// stretched grid and is replaced by `dL/dG` of `grid` (unchanged at `a = 0`, where the stretch is the
/// identity). Returns `dL/da` at a fixed cube; at `a = 0`, where the branches meet, the mean of the two
/// one-sided derivatives.
pub fn backward(grid: &SdfGrid, log_aspect: f64, grad: &mut Vec<f32>) -> f64 {
    if log_aspect > 0.0 {
        let (source, da) = taller_backward(grid, log_aspect, grad, true);
        *grad = source.unwrap_or_default();
        da
    } else if log_aspect < 0.0 {
        let (source, da) = flatter_backward(grid, log_aspect, grad, true);
        *grad = source.unwrap_or_default();
        da
    } else {
        let (_, up) = taller_backward(grid, 0.0, grad, false);
        let (_, down) = flatter_backward(grid, 0.0, grad, false);
        0.5 * (up + down)
    }
}

/// The `a ≥ 0` branch of [`backward`]: `dL/da`, and with `with_source` the source grid's gradient.
fn taller_backward(
    grid: &SdfGrid,
    log_aspect: f64,
    grad_out: &[f32],
    with_source: bool,
) -> (Option<Vec<f32>>, f64) {
    let r = grid.resolution();
    let rho = log_aspect.exp();
    let c = 1.0 / rho;
    let map = AxisMap::new(r, rho);
    // Pass 1, per output x slab: dL/da, and the z-transposed gradient S[i][j][k'] = Σ_k c·wz(k, k')·g'.
    let (slabs, da): (Vec<Vec<f64>>, Vec<f64>) = (0..r)
        .into_par_iter()
        .map(|i| {
            let ui = coordinate(r, i);
            let mut s = if with_source {
                vec![0.0f64; r * r]
            } else {
                Vec::new()
            };
            let mut da = 0.0;
            for j in 0..r {
                for k in 0..r {
                    let go = grad_out[(i * r + j) * r + k] as f64;
                    if go == 0.0 {
                        continue;
                    }
                    let [value, dx, dz] = sample_xz(grid, map.cell(i), j, map.cell(k));
                    // d/da [G(ρx, y, ρz)/ρ] = −G/ρ + x·∂G/∂x + z·∂G/∂z (the source x is ρx).
                    da += go * (-c * value + ui * dx + coordinate(r, k) * dz);
                    if with_source {
                        let (bk, fk) = map.cell(k);
                        s[j * r + bk] += go * c * (1.0 - fk);
                        s[j * r + bk + 1] += go * c * fk;
                    }
                }
            }
            (s, da)
        })
        .unzip();
    let da = da.iter().sum();
    if !with_source {
        return (None, da);
    }
    // Pass 2, per source x slab p: gather the output slabs whose cell starts at p or p − 1.
    let mut source = vec![0.0f32; r * r * r];
    source
        .par_chunks_mut(r * r)
        .enumerate()
        .for_each(|(p, out)| {
            for (i, s) in slabs.iter().enumerate() {
                let (bi, fi) = map.cell(i);
                let w = if bi == p {
                    1.0 - fi
                } else if bi + 1 == p {
                    fi
                } else {
                    continue;
                };
                for (o, v) in out.iter_mut().zip(s) {
                    *o += (w * v) as f32;
                }
            }
        });
    (Some(source), da)
}

/// The `a ≤ 0` branch of [`backward`]: `dL/da`, and with `with_source` the source grid's gradient.
fn flatter_backward(
    grid: &SdfGrid,
    log_aspect: f64,
    grad_out: &[f32],
    with_source: bool,
) -> (Option<Vec<f32>>, f64) {
    let r = grid.resolution();
    let rho = log_aspect.exp();
    let map = AxisMap::new(r, 1.0 / rho);
    let mut source = vec![0.0f32; if with_source { r * r * r } else { 0 }];
    let da_of = |i: usize, slab: &mut [f32]| {
        let mut da = 0.0;
        for j in 0..r {
            let (bj, fj) = map.cell(j);
            let uj = coordinate(r, j);
            for k in 0..r {
                let go = grad_out[(i * r + j) * r + k] as f64;
                if go == 0.0 {
                    continue;
                }
                let [value, dy] = sample_y(grid, i, (bj, fj), k);
                // d/da [ρ·G(x, y/ρ, z)] = ρ·G − y·∂G/∂y (the source y is y/ρ).
                da += go * (rho * value - uj * dy);
                if !slab.is_empty() {
                    slab[bj * r + k] += (go * rho * (1.0 - fj)) as f32;
                    slab[(bj + 1) * r + k] += (go * rho * fj) as f32;
                }
            }
        }
        da
    };
    let da: f64 = if with_source {
        source
            .par_chunks_mut(r * r)
            .enumerate()
            .map(|(i, slab)| da_of(i, slab))
            .sum()
    } else {
        (0..r).into_par_iter().map(|i| da_of(i, &mut [])).sum()
    };
    (with_source.then_some(source), da)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    /// A sphere of radius 0.5 off the centre (no symmetry that hides an axis mix-up).
    fn sphere() -> SdfGrid {
        SdfGrid::from_fn(20, |p| (p - Point3::new(0.1, -0.2, 0.05)).norm() - 0.5)
    }

    /// The height and width of the inside vertices' box, normalized units.
    fn extents(grid: &SdfGrid) -> (f64, f64) {
        let r = grid.resolution();
        let (mut y, mut x) = ((f64::MAX, f64::MIN), (f64::MAX, f64::MIN));
        for i in 0..r {
            for j in 0..r {
                for k in 0..r {
                    if grid.at(i, j, k) < 0.0 {
                        let (ui, uj) = (coordinate(r, i), coordinate(r, j));
                        x = (x.0.min(ui), x.1.max(ui));
                        y = (y.0.min(uj), y.1.max(uj));
                    }
                }
            }
        }
        (y.1 - y.0, x.1 - x.0)
    }

    #[test]
    fn zero_aspect_is_the_grid_itself() {
        let g = sphere();
        assert_eq!(stretch(&g, 0.0).values(), g.values());
    }

    #[test]
    fn a_taller_aspect_narrows_and_a_flatter_one_lowers() {
        let g = sphere();
        let (h0, w0) = extents(&g);
        let (h, w) = extents(&stretch(&g, 0.3));
        assert!(
            (h - h0).abs() < 0.12 && w < w0 * 0.85,
            "taller: {h0} {w0} → {h} {w}"
        );
        let (h, w) = extents(&stretch(&g, -0.3));
        assert!(
            (w - w0).abs() < 0.12 && h < h0 * 0.85,
            "flatter: {h0} {w0} → {h} {w}"
        );
    }

    /// `dL/dG` and `dL/da` of `L = Σ wᵥ G'ᵥ` against central differences.
    #[test]
    fn the_backward_pass_matches_finite_differences() {
        let g = sphere();
        let r = g.resolution();
        let weights: Vec<f32> = (0..r * r * r)
            .map(|v| ((v * 7919) % 13) as f32 / 13.0 - 0.4)
            .collect();
        let loss = |grid: &SdfGrid, a: f64| -> f64 {
            stretch(grid, a)
                .values()
                .iter()
                .zip(&weights)
                .map(|(v, w)| (*v as f64) * (*w as f64))
                .sum()
        };
        for a in [0.2, -0.25] {
            let mut grad = weights.clone();
            let da = backward(&g, a, &mut grad);
            let eps = 1e-4;
            let numeric = (loss(&g, a + eps) - loss(&g, a - eps)) / (2.0 * eps);
            assert!(
                (da - numeric).abs() <= 1e-3 * numeric.abs().max(1.0),
                "a = {a}: dL/da {da} against {numeric}"
            );
            for v in [0usize, 777, 4000, r * r * r / 2 + 3] {
                let mut plus = g.clone();
                plus.values_mut()[v] += 0.5;
                let numeric = (loss(&plus, a) - loss(&g, a)) / 0.5;
                assert!(
                    (grad[v] as f64 - numeric).abs() < 1e-4,
                    "a = {a}, vertex {v}: {} against {numeric}",
                    grad[v]
                );
            }
        }
        // At a = 0 the derivative is the mean of the two one-sided ones, and the gradient passes unchanged.
        let mut grad = weights.clone();
        let da = backward(&g, 0.0, &mut grad);
        assert_eq!(grad, weights);
        let eps = 1e-4;
        let right = (loss(&g, eps) - loss(&g, 0.0)) / eps;
        let left = (loss(&g, 0.0) - loss(&g, -eps)) / eps;
        assert!(
            (da - 0.5 * (left + right)).abs() <= 2e-3 * right.abs().max(1.0),
            "{da} against {left} / {right}"
        );
    }
}
