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

/// The grid of `grid`'s shape at `log_aspect` (a copy when it is 0; [`stretched`] takes the grid instead).
pub fn stretch(grid: &SdfGrid, log_aspect: f64) -> SdfGrid {
    let r = grid.resolution();
    let plane = r * r;
    let g = grid.values();
    let mut out = vec![0.0f32; g.len()];
    let rho = log_aspect.exp();
    if log_aspect > 0.0 {
        // Each output x slab interpolates two source slabs, and each row of them along z.
        let map = AxisMap::new(r, rho);
        let z: Vec<(usize, f32, f32)> = (0..r)
            .map(|k| {
                let (b, f) = map.cell(k);
                (b, (1.0 - f) as f32, f as f32)
            })
            .collect();
        out.par_chunks_mut(plane).enumerate().for_each(|(i, slab)| {
            let (bi, fi) = map.cell(i);
            let (w0, w1) = (((1.0 - fi) / rho) as f32, (fi / rho) as f32);
            let (s0, s1) = (&g[bi * plane..][..plane], &g[(bi + 1) * plane..][..plane]);
            for ((row, r0), r1) in slab
                .chunks_exact_mut(r)
                .zip(s0.chunks_exact(r))
                .zip(s1.chunks_exact(r))
            {
                for (o, &(bk, z0, z1)) in row.iter_mut().zip(&z) {
                    *o =
                        w0 * (z0 * r0[bk] + z1 * r0[bk + 1]) + w1 * (z0 * r1[bk] + z1 * r1[bk + 1]);
                }
            }
        });
    } else if log_aspect < 0.0 {
        // Each output row (along z) interpolates two source rows of the same x slab.
        let map = AxisMap::new(r, 1.0 / rho);
        out.par_chunks_mut(plane).enumerate().for_each(|(i, slab)| {
            let source = &g[i * plane..][..plane];
            for (j, row) in slab.chunks_exact_mut(r).enumerate() {
                let (bj, fj) = map.cell(j);
                let (w0, w1) = ((rho * (1.0 - fj)) as f32, (rho * fj) as f32);
                let (r0, r1) = (&source[bj * r..][..r], &source[(bj + 1) * r..][..r]);
                for ((o, v0), v1) in row.iter_mut().zip(r0).zip(r1) {
                    *o = w0 * v0 + w1 * v1;
                }
            }
        });
    } else {
        out.copy_from_slice(g);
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

/// The rows of `grad_out` (along z) of output x slab `i` that carry a gradient, with their index `j`.
fn gradient_rows(grad_out: &[f32], r: usize, i: usize) -> impl Iterator<Item = (usize, &[f32])> {
    grad_out[i * r * r..][..r * r]
        .chunks_exact(r)
        .enumerate()
        .filter(|(_, row)| row.iter().any(|v| *v != 0.0))
}

/// The `a ≥ 0` branch of [`backward`]: `dL/da`, and with `with_source` the source grid's gradient.
fn taller_backward(
    grid: &SdfGrid,
    log_aspect: f64,
    grad_out: &[f32],
    with_source: bool,
) -> (Option<Vec<f32>>, f64) {
    let r = grid.resolution();
    let plane = r * r;
    let g = grid.values();
    let h = grid.spacing();
    let rho = log_aspect.exp();
    let c = 1.0 / rho;
    let map = AxisMap::new(r, rho);
    // Pass 1, per output x slab: dL/da, and the z-transposed gradient S[i][j][k'] = Σ_k c·wz(k, k')·g'.
    let (slabs, da): (Vec<Vec<f32>>, Vec<f64>) = (0..r)
        .into_par_iter()
        .map(|i| {
            let (bi, fi) = map.cell(i);
            let ui = coordinate(r, i);
            let (s0, s1) = (&g[bi * plane..][..plane], &g[(bi + 1) * plane..][..plane]);
            let mut s = if with_source {
                vec![0.0f32; plane]
            } else {
                Vec::new()
            };
            let mut da = 0.0;
            for (j, row) in gradient_rows(grad_out, r, i) {
                let (r0, r1) = (&s0[j * r..][..r], &s1[j * r..][..r]);
                for (k, &go) in row.iter().enumerate().filter(|(_, go)| **go != 0.0) {
                    let go = go as f64;
                    let (bk, fk) = map.cell(k);
                    let (v00, v01) = (r0[bk] as f64, r0[bk + 1] as f64);
                    let (v10, v11) = (r1[bk] as f64, r1[bk + 1] as f64);
                    let value = (1.0 - fi) * ((1.0 - fk) * v00 + fk * v01)
                        + fi * ((1.0 - fk) * v10 + fk * v11);
                    let dx = ((1.0 - fk) * (v10 - v00) + fk * (v11 - v01)) / h;
                    let dz = ((1.0 - fi) * (v01 - v00) + fi * (v11 - v10)) / h;
                    // d/da [G(ρx, y, ρz)/ρ] = −G/ρ + x·∂G/∂x + z·∂G/∂z (the source x is ρx).
                    da += go * (-c * value + ui * dx + coordinate(r, k) * dz);
                    if with_source {
                        s[j * r + bk] += (go * c * (1.0 - fk)) as f32;
                        s[j * r + bk + 1] += (go * c * fk) as f32;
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
    let mut source = vec![0.0f32; g.len()];
    source
        .par_chunks_mut(plane)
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
                } as f32;
                for (o, v) in out.iter_mut().zip(s) {
                    *o += w * v;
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
    let plane = r * r;
    let g = grid.values();
    let h = grid.spacing();
    let rho = log_aspect.exp();
    let map = AxisMap::new(r, 1.0 / rho);
    // One output x slab reads and writes only its own source slab.
    let slab_backward = |i: usize, mut source: Option<&mut [f32]>| -> f64 {
        let s = &g[i * plane..][..plane];
        let mut da = 0.0;
        for (j, row) in gradient_rows(grad_out, r, i) {
            let (bj, fj) = map.cell(j);
            let uj = coordinate(r, j);
            let (r0, r1) = (&s[bj * r..][..r], &s[(bj + 1) * r..][..r]);
            // d/da [ρ·G(x, y/ρ, z)] = ρ·G − y·∂G/∂y (the source y is y/ρ).
            da += row
                .iter()
                .zip(r0.iter().zip(r1))
                .map(|(&go, (&v0, &v1))| {
                    let (v0, v1) = (v0 as f64, v1 as f64);
                    go as f64 * (rho * ((1.0 - fj) * v0 + fj * v1) - uj * (v1 - v0) / h)
                })
                .sum::<f64>();
            if let Some(out) = source.as_deref_mut() {
                let (w0, w1) = ((rho * (1.0 - fj)) as f32, (rho * fj) as f32);
                for (k, &go) in row.iter().enumerate() {
                    out[bj * r + k] += w0 * go;
                    out[(bj + 1) * r + k] += w1 * go;
                }
            }
        }
        da
    };
    if !with_source {
        let da = (0..r).into_par_iter().map(|i| slab_backward(i, None)).sum();
        return (None, da);
    }
    let mut source = vec![0.0f32; g.len()];
    let da = source
        .par_chunks_mut(plane)
        .enumerate()
        .map(|(i, out)| slab_backward(i, Some(out)))
        .sum();
    (Some(source), da)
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
