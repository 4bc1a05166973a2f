//! Fast trilinear sampling of the vertex grid for the hot loops of the renderer and the losses.
//!
//! The cell location follows [`SdfGrid::sample_extrapolated`] (renderer, method §4.1 step 4) and
//! [`SdfGrid::sample_inside`] (SDF loss, method §5.3) bit for bit; the interpolation itself is a nested lerp
//! (z, then y, then x), which differs from the weighted corner sum only in the last bits.

use crate::shape::SdfGrid;

/// A located trilinear cell: the flat index of its corner 000 and the fractional coordinates in cell units
/// (in `[0, 1]` inside the grid, outside when extrapolating).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Cell {
    /// Flat index of corner (0, 0, 0), `[x][y][z]` C order.
    pub base: u32,
    /// Fractional coordinates (x, y, z) in cell units.
    pub frac: [f64; 3],
}

/// A borrowed view of a grid with the constants the sampling needs precomputed.
#[derive(Debug, Clone)]
pub(crate) struct GridView<'a> {
    values: &'a [f32],
    /// Flat index strides of x and y (z is 1).
    stride_x: usize,
    stride_y: usize,
    /// `(R - 1) / 2`: cell units per normalized unit.
    pub inv_step: f64,
    /// Index of the last cell, `R - 2`, as float.
    last_cell: f64,
    /// Normalized coordinate of vertex `i` as `SdfGrid::sample_extrapolated` computes it.
    origins: Vec<f64>,
}

impl<'a> GridView<'a> {
    /// A view of `grid` (R ≥ 2 is guaranteed by [`SdfGrid`]).
    pub fn new(grid: &'a SdfGrid) -> Self {
        let r = grid.resolution();
        let inv_step = (r as f64 - 1.0) / 2.0;
        let origins = (0..r.saturating_sub(1))
            .map(|i| i as f64 / inv_step - 1.0)
            .collect();
        Self {
            values: grid.values(),
            stride_x: r * r,
            stride_y: r,
            inv_step,
            last_cell: r as f64 - 2.0,
            origins,
        }
    }

    /// Flat offsets of the 8 corners from corner 000, in the order 000, 001, …, 111 (x, y, z offsets).
    pub fn corner_offsets(&self) -> [usize; 8] {
        let (dx, dy) = (self.stride_x, self.stride_y);
        [0, 1, dy, dy + 1, dx, dx + 1, dx + dy, dx + dy + 1]
    }

    /// The cell of normalized point `p` with linear extrapolation outside the grid: the cell index is
    /// clamped, the fraction is not (method §4.1 step 4).
    #[inline(always)]
    pub fn locate_extrapolated(&self, p: [f64; 3]) -> Cell {
        let mut base = 0usize;
        let mut frac = [0.0; 3];
        let strides = [self.stride_x, self.stride_y, 1];
        for a in 0..3 {
            let c = (p[a] + 1.0) * self.inv_step;
            // Clamping in float first makes truncation equal to floor-then-clamp (NaN becomes cell 0).
            let c = if c > 0.0 { c } else { 0.0 };
            // Via i64: one truncating conversion (c is in [0, R-2] here), cheaper than f64 -> usize.
            let i = (if c < self.last_cell {
                c
            } else {
                self.last_cell
            }) as i64 as usize;
            frac[a] = (p[a] - self.origins.get(i).copied().unwrap_or(-1.0)) * self.inv_step;
            base += i * strides[a];
        }
        Cell {
            base: base as u32,
            frac,
        }
    }

    /// The cell of normalized point `p`, or `None` outside the grid (`floor` of the cell coordinate below 0
    /// or above R − 2, method §5.3).
    #[inline(always)]
    pub fn locate_inside(&self, p: [f64; 3]) -> Option<Cell> {
        let mut base = 0usize;
        let mut frac = [0.0; 3];
        let strides = [self.stride_x, self.stride_y, 1];
        for a in 0..3 {
            let c = (p[a] + 1.0) * self.inv_step;
            // c in [0, R-1) ⇔ floor(c) in [0, R-2]; the negated form also rejects NaN.
            if !(c >= 0.0 && c < self.last_cell + 1.0) {
                return None;
            }
            let i = c as i64 as usize;
            frac[a] = c - i as f64;
            base += i * strides[a];
        }
        Some(Cell {
            base: base as u32,
            frac,
        })
    }

    /// The 8 corner values of `cell`, in corner order.
    #[inline(always)]
    fn corners(&self, cell: &Cell) -> [f64; 8] {
        let b = cell.base as usize;
        let (dx, dy) = (self.stride_x, self.stride_y);
        // One bounds check for the whole cell instead of eight (cells come from clamped indices).
        let v = &self.values[b..b + dx + dy + 2];
        [
            v[0] as f64,
            v[1] as f64,
            v[dy] as f64,
            v[dy + 1] as f64,
            v[dx] as f64,
            v[dx + 1] as f64,
            v[dx + dy] as f64,
            v[dx + dy + 1] as f64,
        ]
    }

    /// Trilinear value at `cell` (normalized SDF units).
    #[inline(always)]
    pub fn value(&self, cell: &Cell) -> f64 {
        let c = self.corners(cell);
        let [fx, fy, fz] = cell.frac;
        let c00 = c[0] + fz * (c[1] - c[0]);
        let c01 = c[2] + fz * (c[3] - c[2]);
        let c10 = c[4] + fz * (c[5] - c[4]);
        let c11 = c[6] + fz * (c[7] - c[6]);
        let c0 = c00 + fy * (c01 - c00);
        let c1 = c10 + fy * (c11 - c10);
        c0 + fx * (c1 - c0)
    }

    /// Trilinear value at `cell` and its gradient with respect to the fractional cell coordinates.
    #[inline(always)]
    pub fn value_and_gradient(&self, cell: &Cell) -> (f64, [f64; 3]) {
        let c = self.corners(cell);
        let [fx, fy, fz] = cell.frac;
        let dz = [c[1] - c[0], c[3] - c[2], c[5] - c[4], c[7] - c[6]];
        let c00 = c[0] + fz * dz[0];
        let c01 = c[2] + fz * dz[1];
        let c10 = c[4] + fz * dz[2];
        let c11 = c[6] + fz * dz[3];
        let c0 = c00 + fy * (c01 - c00);
        let c1 = c10 + fy * (c11 - c10);
        let value = c0 + fx * (c1 - c0);
        let gx = c1 - c0;
        let gy = (c01 - c00) + fx * ((c11 - c10) - (c01 - c00));
        let dz0 = dz[0] + fy * (dz[1] - dz[0]);
        let dz1 = dz[2] + fy * (dz[3] - dz[2]);
        let gz = dz0 + fx * (dz1 - dz0);
        (value, [gx, gy, gz])
    }
}

/// Correct trilinear corner weights for fractions `f`, in corner order 000, 001, …, 111.
#[inline(always)]
pub(crate) fn corner_weights(f: [f64; 3]) -> [f64; 8] {
    let (gx, gy, gz) = (1.0 - f[0], 1.0 - f[1], 1.0 - f[2]);
    [
        gx * gy * gz,
        gx * gy * f[2],
        gx * f[1] * gz,
        gx * f[1] * f[2],
        f[0] * gy * gz,
        f[0] * gy * f[2],
        f[0] * f[1] * gz,
        f[0] * f[1] * f[2],
    ]
}

/// The corner weights the original CUDA backward kernel applies to the SDF gradient (method §4.2 table):
/// corners 000–100 receive the weight of the next corner, so 100 duplicates 101 and `(1−x)(1−y)(1−z)` is
/// never used.
#[inline(always)]
pub(crate) fn cuda_corner_weights(f: [f64; 3]) -> [f64; 8] {
    let w = corner_weights(f);
    [w[1], w[2], w[3], w[4], w[5], w[5], w[6], w[7]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn test_grid() -> SdfGrid {
        SdfGrid::from_fn(9, |p| {
            (p.x * 1.3).sin() + p.y * p.z - 0.2 * p.x * p.y + (p.z * 0.7).cos()
        })
    }

    #[test]
    fn matches_grid_sampling_in_both_conventions() {
        let grid = test_grid();
        let view = GridView::new(&grid);
        let points = [
            [0.13, -0.42, 0.77],
            [-0.999, 0.999, 0.0],
            [1.3, -1.2, 0.4],
            [-2.0, 0.1, 1.0],
            [1.0, 1.0, 1.0],
        ];
        for p in points {
            let reference = grid.sample_extrapolated(&Point3::from(p));
            let cell = view.locate_extrapolated(p);
            assert_eq!(cell.base as usize, reference.corners[0]);
            assert_eq!(
                cell.frac,
                [reference.frac.x, reference.frac.y, reference.frac.z]
            );
            assert!((view.value(&cell) - reference.value).abs() < 1e-12);
            match (grid.sample_inside(&Point3::from(p)), view.locate_inside(p)) {
                (None, None) => {}
                (Some(r), Some(c)) => {
                    assert_eq!(c.base as usize, r.corners[0]);
                    assert_eq!(c.frac, [r.frac.x, r.frac.y, r.frac.z]);
                }
                (r, c) => panic!("inside sampling disagrees at {p:?}: {r:?} vs {c:?}"),
            }
        }
        assert!(view.locate_inside([f64::NAN, 0.0, 0.0]).is_none());
    }

    #[test]
    fn gradient_matches_finite_differences_and_weights_sum_to_value() {
        let grid = test_grid();
        let view = GridView::new(&grid);
        let cell = view.locate_extrapolated([0.21, -0.37, 0.55]);
        let (value, grad) = view.value_and_gradient(&cell);
        let w = corner_weights(cell.frac);
        let offsets = view.corner_offsets();
        let weighted: f64 = (0..8)
            .map(|k| w[k] * grid.values()[cell.base as usize + offsets[k]] as f64)
            .sum();
        assert!((weighted - value).abs() < 1e-12);
        let h = 1e-6;
        for (a, &analytic) in grad.iter().enumerate() {
            let mut plus = cell;
            let mut minus = cell;
            plus.frac[a] += h;
            minus.frac[a] -= h;
            let fd = (view.value(&plus) - view.value(&minus)) / (2.0 * h);
            assert!(
                (fd - analytic).abs() < 1e-8,
                "axis {a}: fd {fd} analytic {analytic}"
            );
        }
        let cuda = cuda_corner_weights(cell.frac);
        assert_eq!(cuda[4], w[5]);
        assert_eq!(cuda[5], w[5]);
        assert_eq!(cuda[0], w[1]);
    }
}
