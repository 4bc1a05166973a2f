//! Exact ray culling: a box in the object frame outside of which no sphere-tracing step can hit.
//!
//! The hit test is `s · SDF(x) < threshold · t`, and `t < T` (the largest distance from the camera to the
//! cube). Let `ε = threshold · T / s`. Any point whose trilinear cell has all 8 corner values ≥ ε cannot hit
//! (trilinear interpolation inside a cell is a convex combination of the corners). Those cells lie outside the
//! box spanned by the vertices with value < ε, grown by one cell. So a ray that misses that box is a miss,
//! and a ray can stop tracing where it leaves the box: both only drop steps that could never hit, so hits,
//! their `t` and their step counts are exactly those of the full loop.

use crate::shape::SdfGrid;

/// Relative and absolute slack on `ε` against rounding in the trilinear value and `value · s`.
const EPS_RELATIVE_SLACK: f64 = 1e-9;
const EPS_ABSOLUTE_SLACK: f64 = 1e-12;
/// Extra growth of the box (normalized units) against rounding in the ray/box arithmetic.
const BOX_SLACK: f64 = 1e-7;
/// A box side at the grid border (normalized units): beyond every point of the cube.
const OPEN_BOUND: f64 = 2.0;

/// Minimum grid value of every x, y and z slice of vertices.
pub(crate) struct SliceMinima {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl SliceMinima {
    /// One pass over the grid. Element-wise minima over whole rows (vectorizable): `per_y[iy][iz]` is the
    /// minimum over x, `per_x[iz]` the running minimum over the rows of one x slice.
    pub fn new(grid: &SdfGrid) -> Self {
        let r = grid.resolution();
        let mut per_y = vec![f32::INFINITY; r * r];
        let mut x = vec![f32::INFINITY; r];
        let mut per_x = vec![f32::INFINITY; r];
        for (slice, x_min) in grid.values().chunks_exact(r * r).zip(x.iter_mut()) {
            per_x.fill(f32::INFINITY);
            for (row, acc_y) in slice.chunks_exact(r).zip(per_y.chunks_exact_mut(r)) {
                for ((&v, my), mx) in row.iter().zip(acc_y.iter_mut()).zip(per_x.iter_mut()) {
                    // Plain comparisons (not f32::min) so that the loop vectorizes; values are finite.
                    *my = if v < *my { v } else { *my };
                    *mx = if v < *mx { v } else { *mx };
                }
            }
            *x_min = per_x.iter().fold(f32::INFINITY, |m, &v| m.min(v));
        }
        let y = per_y
            .chunks_exact(r)
            .map(|row| row.iter().fold(f32::INFINITY, |m, &v| m.min(v)))
            .collect();
        let mut z = vec![f32::INFINITY; r];
        for row in per_y.chunks_exact(r) {
            for (m, &v) in z.iter_mut().zip(row) {
                *m = m.min(v);
            }
        }
        Self { x, y, z }
    }

    /// The culling box (normalized object coordinates, `[lo, hi]` per axis) for hits with metric SDF below
    /// `threshold · max_t` at scale `scale`, or `None` when no vertex is low enough for any hit.
    pub fn surface_box(&self, threshold: f64, max_t: f64, scale: f64) -> Option<[[f64; 2]; 3]> {
        let eps = threshold * max_t / scale;
        let eps = eps * (1.0 + EPS_RELATIVE_SLACK) + EPS_ABSOLUTE_SLACK;
        let mut bounds = [[0.0; 2]; 3];
        for (b, minima) in bounds.iter_mut().zip([&self.x, &self.y, &self.z]) {
            let r = minima.len();
            let first = minima.iter().position(|&m| (m as f64) < eps)?;
            let last = minima.iter().rposition(|&m| (m as f64) < eps)?;
            let spacing = 2.0 / (r as f64 - 1.0);
            // Grown by one cell: cells with a corner inside the low range. At the grid border the box stays
            // open (well past the cube), since clamped border cells also serve points just outside it.
            let lo = if first == 0 {
                -OPEN_BOUND
            } else {
                -1.0 + (first - 1) as f64 * spacing
            };
            let hi = if last + 1 >= r {
                OPEN_BOUND
            } else {
                -1.0 + (last + 1) as f64 * spacing
            };
            *b = [lo - BOX_SLACK, hi + BOX_SLACK];
        }
        Some(bounds)
    }
}
