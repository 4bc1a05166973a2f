//! The vertex-sampled SDF grid (method §0): resolution R, vertex `i` at normalized coordinate
//! `-1 + i·2/(R-1)`, values stored `[x][y][z]` in C order, in normalized units (metric distance =
//! value × scale, where scale is half the side of the grid cube in metres).

use nalgebra::{Point3, Vector3};

/// Errors building an SDF grid.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridError {
    /// The value count is not R³ for any supported R.
    #[error("SDF grid has {len} values, which is not R³ for a resolution R ≥ 2")]
    NotCubic {
        /// Number of values given.
        len: usize,
    },
    /// A value is NaN or infinite.
    #[error("SDF grid value at [{ix}][{iy}][{iz}] is not finite ({value})")]
    NotFinite {
        /// x index.
        ix: usize,
        /// y index.
        iy: usize,
        /// z index.
        iz: usize,
        /// The value.
        value: f32,
    },
    /// A model requires a specific resolution.
    #[error("SDF grid resolution {found} where {expected} is required")]
    WrongResolution {
        /// Required resolution.
        expected: usize,
        /// Found resolution.
        found: usize,
    },
}

/// A cubic, vertex-sampled signed distance field on `[-1, 1]³` (normalized object frame).
#[derive(Clone, PartialEq)]
pub struct SdfGrid {
    resolution: usize,
    values: Vec<f32>,
}

impl std::fmt::Debug for SdfGrid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The values are too many to print; a summary identifies the grid.
        let (lo, hi) = self
            .values
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        f.debug_struct("SdfGrid")
            .field("resolution", &self.resolution)
            .field("min", &lo)
            .field("max", &hi)
            .finish()
    }
}

/// A trilinear sample: the value and the 8 corner indices and weights that produced it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrilinearSample {
    /// Interpolated value, normalized units.
    pub value: f64,
    /// Flat indices of the corners, in the order 000, 001, 010, 011, 100, 101, 110, 111 (x, y, z offsets).
    pub corners: [usize; 8],
    /// Weights of the corners (sum 1; may leave [0, 1] when extrapolating).
    pub weights: [f64; 8],
    /// Fractional cell coordinates (x, y, z) in cell units.
    pub frac: Vector3<f64>,
}

impl SdfGrid {
    /// A grid from `R³` values in `[x][y][z]` C order. Rejects non-cubic sizes and non-finite values.
    pub fn new(values: Vec<f32>) -> Result<Self, GridError> {
        let r = (values.len() as f64).cbrt().round() as usize;
        if r < 2 || r * r * r != values.len() {
            return Err(GridError::NotCubic { len: values.len() });
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(GridError::NotFinite {
                ix: i / (r * r),
                iy: (i / r) % r,
                iz: i % r,
                value: values[i],
            });
        }
        Ok(Self {
            resolution: r,
            values,
        })
    }

    /// A grid of resolution `r` from `r³` values that the caller made finite (a resampling of a grid).
    pub(crate) fn from_values_unchecked(r: usize, values: Vec<f32>) -> Self {
        debug_assert_eq!(values.len(), r * r * r);
        Self {
            resolution: r,
            values,
        }
    }

    /// A grid of resolution `r` from a function of the normalized vertex position.
    pub fn from_fn(r: usize, f: impl Fn(Point3<f64>) -> f64) -> Self {
        let step = 2.0 / (r as f64 - 1.0);
        let mut values = Vec::with_capacity(r * r * r);
        for ix in 0..r {
            for iy in 0..r {
                for iz in 0..r {
                    let p = Point3::new(
                        -1.0 + ix as f64 * step,
                        -1.0 + iy as f64 * step,
                        -1.0 + iz as f64 * step,
                    );
                    values.push(f(p) as f32);
                }
            }
        }
        Self {
            resolution: r,
            values,
        }
    }

    /// Resolution R (vertices per axis).
    pub fn resolution(&self) -> usize {
        self.resolution
    }

    /// Vertex spacing in normalized units, `2/(R-1)`.
    pub fn spacing(&self) -> f64 {
        2.0 / (self.resolution as f64 - 1.0)
    }

    /// All values, `[x][y][z]` C order.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// Mutable values, `[x][y][z]` C order.
    pub fn values_mut(&mut self) -> &mut [f32] {
        &mut self.values
    }

    /// Flat index of vertex (ix, iy, iz).
    #[inline]
    pub fn index(&self, ix: usize, iy: usize, iz: usize) -> usize {
        (ix * self.resolution + iy) * self.resolution + iz
    }

    /// Value at vertex (ix, iy, iz).
    #[inline]
    pub fn at(&self, ix: usize, iy: usize, iz: usize) -> f32 {
        self.values[self.index(ix, iy, iz)]
    }

    /// Fails unless the resolution is `expected`.
    pub fn require_resolution(&self, expected: usize) -> Result<(), GridError> {
        if self.resolution == expected {
            Ok(())
        } else {
            Err(GridError::WrongResolution {
                expected,
                found: self.resolution,
            })
        }
    }

    /// Trilinear sample at normalized point `p`, extrapolating linearly outside the grid: the base cell is
    /// clamped to the grid but the fraction is not (the renderer's convention, method §4.1 step 4).
    #[inline]
    pub fn sample_extrapolated(&self, p: &Point3<f64>) -> TrilinearSample {
        let last_cell = self.resolution as isize - 2;
        let inv_step = (self.resolution as f64 - 1.0) / 2.0;
        let mut base = [0usize; 3];
        let mut frac = Vector3::zeros();
        for a in 0..3 {
            let i0 = (((p[a] + 1.0) * inv_step).floor() as isize).clamp(0, last_cell);
            base[a] = i0 as usize;
            frac[a] = (p[a] - (i0 as f64 / inv_step - 1.0)) * inv_step;
        }
        self.sample_cell(base, frac)
    }

    /// Trilinear sample at normalized point `p`, or `None` when `p` lies outside the grid (the SDF-loss
    /// convention, method §5.3: such points contribute 0).
    #[inline]
    pub fn sample_inside(&self, p: &Point3<f64>) -> Option<TrilinearSample> {
        let last_cell = self.resolution as f64 - 2.0;
        let inv_step = (self.resolution as f64 - 1.0) / 2.0;
        let mut base = [0usize; 3];
        let mut frac = Vector3::zeros();
        for a in 0..3 {
            let c = ((p[a] + 1.0) * inv_step).floor();
            if !(0.0..=last_cell).contains(&c) {
                return None;
            }
            base[a] = c as usize;
            frac[a] = (p[a] + 1.0) * inv_step - c;
        }
        Some(self.sample_cell(base, frac))
    }

    #[inline]
    fn sample_cell(&self, base: [usize; 3], f: Vector3<f64>) -> TrilinearSample {
        let r = self.resolution;
        let i000 = (base[0] * r + base[1]) * r + base[2];
        let (dx, dy, dz) = (r * r, r, 1);
        let corners = [
            i000,
            i000 + dz,
            i000 + dy,
            i000 + dy + dz,
            i000 + dx,
            i000 + dx + dz,
            i000 + dx + dy,
            i000 + dx + dy + dz,
        ];
        let (gx, gy, gz) = (1.0 - f.x, 1.0 - f.y, 1.0 - f.z);
        let weights = [
            gx * gy * gz,
            gx * gy * f.z,
            gx * f.y * gz,
            gx * f.y * f.z,
            f.x * gy * gz,
            f.x * gy * f.z,
            f.x * f.y * gz,
            f.x * f.y * f.z,
        ];
        let mut value = 0.0;
        for k in 0..8 {
            value += weights[k] * self.values[corners[k]] as f64;
        }
        TrilinearSample {
            value,
            corners,
            weights,
            frac: f,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_function_is_reproduced_inside_and_extrapolated() {
        let g = SdfGrid::from_fn(16, |p| 0.3 * p.x - 0.2 * p.y + 0.1 * p.z + 0.05);
        let f = |p: &Point3<f64>| 0.3 * p.x - 0.2 * p.y + 0.1 * p.z + 0.05;
        for p in [
            Point3::new(0.1, -0.33, 0.7),
            Point3::new(-0.999, 0.999, 0.0),
        ] {
            assert!((g.sample_inside(&p).unwrap().value - f(&p)).abs() < 1e-6);
        }
        let outside = Point3::new(1.4, -1.2, 0.3);
        assert!(g.sample_inside(&outside).is_none());
        assert!((g.sample_extrapolated(&outside).value - f(&outside)).abs() < 1e-6);
    }

    #[test]
    fn rejects_bad_values() {
        assert_eq!(
            SdfGrid::new(vec![0.0; 10]),
            Err(GridError::NotCubic { len: 10 })
        );
        let mut v = vec![0.0; 27];
        v[5] = f32::NAN;
        assert!(matches!(
            SdfGrid::new(v),
            Err(GridError::NotFinite {
                ix: 0,
                iy: 1,
                iz: 2,
                ..
            })
        ));
    }
}
