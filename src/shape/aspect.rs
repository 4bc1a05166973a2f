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
    /// The source positions `factor · u` of the vertices `u = −1 + i·h`.
    fn new(r: usize, factor: f64) -> Self {
        let h = 2.0 / (r as f64 - 1.0);
        let (base, frac) = (0..r)
            .map(|i| {
                let t = (factor * (-1.0 + i as f64 * h) + 1.0) / h;
                let b = (t.floor().max(0.0) as usize).min(r - 2);
                (b, t - b as f64)
            })
            .unzip();
        Self { base, frac }
    }
}

/// Normalized coordinate of vertex `i` of a grid of resolution `r`.
#[inline]
fn coordinate(r: usize, i: usize) -> f64 {
    -1.0 + i as f64 * 2.0 / (r as f64 - 1.0)
}

/// The grid of `grid`'s shape at `log_aspect` (a copy when it is 0).
pub fn stretch(grid: &SdfGrid, log_aspect: f64) -> SdfGrid {
    let r = grid.resolution();
    let g = grid.values();
    let mut out = vec![0.0f32; g.len()];
    let rho = log_aspect.exp();
    if log_aspect > 0.0 {
        let map = AxisMap::new(r, rho);
        let c = 1.0 / rho;
        out.par_chunks_mut(r * r).enumerate().for_each(|(i, slab)| {
            let (bi, fi) = (map.base[i], map.frac[i]);
            for j in 0..r {
                for k in 0..r {
                    let (bk, fk) = (map.base[k], map.frac[k]);
                    let v = |x: usize, z: usize| g[((bi + x) * r + j) * r + bk + z] as f64;
                    let value = (1.0 - fi) * ((1.0 - fk) * v(0, 0) + fk * v(0, 1))
                        + fi * ((1.0 - fk) * v(1, 0) + fk * v(1, 1));
                    slab[j * r + k] = (c * value) as f32;
                }
            }
        });
    } else if log_aspect < 0.0 {
        let map = AxisMap::new(r, 1.0 / rho);
        out.par_chunks_mut(r * r).enumerate().for_each(|(i, slab)| {
            for j in 0..r {
                let (bj, fj) = (map.base[j], map.frac[j]);
                for k in 0..r {
                    let v = |y: usize| g[(i * r + bj + y) * r + k] as f64;
                    slab[j * r + k] = (rho * ((1.0 - fj) * v(0) + fj * v(1))) as f32;
                }
            }
        });
    } else {
        out.copy_from_slice(g);
    }
    SdfGrid::from_values_unchecked(r, out)
}

/// Back-propagates `grad_out` (`dL/dG'` per vertex of [`stretch`]`(grid, log_aspect)`) into `dL/dG` of the
/// source grid and `dL/da`, the derivative with respect to the log aspect at a fixed cube. At `a = 0`, where
/// the two branches meet, `dL/da` is the mean of the branches' derivatives taken with each vertex's cell on
/// its upper side (forward differences): a value between the two one-sided derivatives, not their exact
/// mean, which would need each vertex's outward cell.
pub fn stretch_backward(grid: &SdfGrid, log_aspect: f64, grad_out: &[f32]) -> (Vec<f32>, f64) {
    let r = grid.resolution();
    if log_aspect > 0.0 {
        taller_backward(grid, log_aspect, grad_out)
    } else if log_aspect < 0.0 {
        flatter_backward(grid, log_aspect, grad_out)
    } else {
        let (_, up) = taller_backward(grid, 0.0, grad_out);
        let (_, down) = flatter_backward(grid, 0.0, grad_out);
        debug_assert_eq!(grad_out.len(), r * r * r);
        (grad_out.to_vec(), 0.5 * (up + down))
    }
}

/// [`stretch_backward`] of the `a ≥ 0` branch.
fn taller_backward(grid: &SdfGrid, log_aspect: f64, grad_out: &[f32]) -> (Vec<f32>, f64) {
    let r = grid.resolution();
    let g = grid.values();
    let h = grid.spacing();
    let rho = log_aspect.exp();
    let c = 1.0 / rho;
    let map = AxisMap::new(r, rho);
    // Pass 1, per output x slab: dL/da, and the z-transposed gradient S[i][j][k'] = Σ_k c·wz(k, k')·g'.
    let (slabs, da): (Vec<Vec<f64>>, Vec<f64>) = (0..r)
        .into_par_iter()
        .map(|i| {
            let (bi, fi) = (map.base[i], map.frac[i]);
            let ui = coordinate(r, i);
            let mut s = vec![0.0f64; r * r];
            let mut da = 0.0;
            for j in 0..r {
                for k in 0..r {
                    let go = grad_out[(i * r + j) * r + k] as f64;
                    if go == 0.0 {
                        continue;
                    }
                    let (bk, fk) = (map.base[k], map.frac[k]);
                    let v = |x: usize, z: usize| g[((bi + x) * r + j) * r + bk + z] as f64;
                    let (v00, v01, v10, v11) = (v(0, 0), v(0, 1), v(1, 0), v(1, 1));
                    let value = (1.0 - fi) * ((1.0 - fk) * v00 + fk * v01)
                        + fi * ((1.0 - fk) * v10 + fk * v11);
                    let dx = ((1.0 - fk) * (v10 - v00) + fk * (v11 - v01)) / h;
                    let dz = ((1.0 - fi) * (v01 - v00) + fi * (v11 - v10)) / h;
                    da += go * (-c * value + ui * dx + coordinate(r, k) * dz);
                    s[j * r + bk] += go * c * (1.0 - fk);
                    s[j * r + bk + 1] += go * c * fk;
                }
            }
            (s, da)
        })
        .unzip();
    // Pass 2, per source x slab p: gather the output slabs whose cell starts at p or p − 1.
    let mut grad = vec![0.0f32; g.len()];
    grad.par_chunks_mut(r * r).enumerate().for_each(|(p, out)| {
        for (i, s) in slabs.iter().enumerate() {
            let w = if map.base[i] == p {
                1.0 - map.frac[i]
            } else if map.base[i] + 1 == p {
                map.frac[i]
            } else {
                continue;
            };
            for (o, v) in out.iter_mut().zip(s) {
                *o += (w * v) as f32;
            }
        }
    });
    (grad, da.iter().sum())
}

/// [`stretch_backward`] of the `a ≤ 0` branch.
fn flatter_backward(grid: &SdfGrid, log_aspect: f64, grad_out: &[f32]) -> (Vec<f32>, f64) {
    let r = grid.resolution();
    let g = grid.values();
    let h = grid.spacing();
    let rho = log_aspect.exp();
    let map = AxisMap::new(r, 1.0 / rho);
    let mut grad = vec![0.0f32; g.len()];
    let da: f64 = grad
        .par_chunks_mut(r * r)
        .enumerate()
        .map(|(i, slab)| {
            let mut da = 0.0;
            for j in 0..r {
                let (bj, fj) = (map.base[j], map.frac[j]);
                let uj = coordinate(r, j);
                for k in 0..r {
                    let go = grad_out[(i * r + j) * r + k] as f64;
                    if go == 0.0 {
                        continue;
                    }
                    let v0 = g[(i * r + bj) * r + k] as f64;
                    let v1 = g[(i * r + bj + 1) * r + k] as f64;
                    let value = (1.0 - fj) * v0 + fj * v1;
                    // d/da [ρ·G(y/ρ)] = ρ·G − y·∂G/∂y (the source y is y/ρ).
                    da += go * (rho * value - uj * (v1 - v0) / h);
                    slab[bj * r + k] += (go * rho * (1.0 - fj)) as f32;
                    slab[(bj + 1) * r + k] += (go * rho * fj) as f32;
                }
            }
            da
        })
        .sum();
    (grad, da)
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
            let (grad, da) = stretch_backward(&g, a, &weights);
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
        // At a = 0 the derivative lies between the two one-sided ones.
        let (_, da) = stretch_backward(&g, 0.0, &weights);
        let eps = 1e-4;
        let right = (loss(&g, eps) - loss(&g, 0.0)) / eps;
        let left = (loss(&g, 0.0) - loss(&g, -eps)) / eps;
        assert!(
            da >= left.min(right) && da <= left.max(right),
            "{da} against {left} / {right}"
        );
    }
}
