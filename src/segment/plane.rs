//! Support-plane fitting by RANSAC with a least-squares refinement on the inliers.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};

/// A plane `normal · x = offset` (unit normal, metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// Offset along the normal, metres.
    pub offset: f64,
}

impl Plane {
    /// Signed distance of `p` from the plane (positive on the normal's side), metres.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }

    /// The plane with its normal flipped.
    pub fn flipped(&self) -> Plane {
        Plane {
            normal: -self.normal,
            offset: -self.offset,
        }
    }

    /// Least-squares plane through points (smallest-eigenvalue direction of the covariance).
    pub fn fit(points: &[Point3<f64>]) -> Option<Plane> {
        if points.len() < 3 {
            return None;
        }
        let c = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len() as f64;
        let mut cov = Matrix3::zeros();
        for p in points {
            let d = p.coords - c;
            cov += d * d.transpose();
        }
        let eig = SymmetricEigen::new(cov);
        let i = eig.eigenvalues.imin();
        let n = eig
            .eigenvectors
            .column(i)
            .into_owned()
            .try_normalize(1e-12)?;
        Some(Plane {
            normal: n,
            offset: n.dot(&c),
        })
    }
}

/// RANSAC settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacSettings {
    /// Inlier distance, metres.
    pub inlier_distance: f64,
    /// Hypotheses tried.
    pub iterations: usize,
    /// Seed.
    pub seed: u64,
}

impl Default for RansacSettings {
    fn default() -> Self {
        Self {
            inlier_distance: 0.015,
            iterations: 300,
            seed: 0,
        }
    }
}

/// The plane with the most inliers (refined by least squares on them) and its inlier flags; `None` for
/// fewer than 3 points. Hypotheses that `accept` rejects (e.g. planes not facing the camera) are skipped.
pub fn ransac_plane(
    points: &[Point3<f64>],
    settings: &RansacSettings,
    accept: impl Fn(&Plane) -> bool,
) -> Option<(Plane, Vec<bool>)> {
    if points.len() < 3 {
        return None;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(settings.seed);
    let mut best: Option<(Plane, usize)> = None;
    for _ in 0..settings.iterations {
        let (a, b, c) = (
            points[rng.random_range(0..points.len())],
            points[rng.random_range(0..points.len())],
            points[rng.random_range(0..points.len())],
        );
        let Some(n) = (b - a).cross(&(c - a)).try_normalize(1e-12) else {
            continue;
        };
        let plane = Plane {
            normal: n,
            offset: n.dot(&a.coords),
        };
        if !accept(&plane) {
            continue;
        }
        let count = points
            .iter()
            .filter(|p| plane.distance(p).abs() < settings.inlier_distance)
            .count();
        if best.is_none_or(|(_, c)| count > c) {
            best = Some((plane, count));
        }
    }
    let (plane, _) = best?;
    let inliers: Vec<Point3<f64>> = points
        .iter()
        .filter(|p| plane.distance(p).abs() < settings.inlier_distance)
        .copied()
        .collect();
    let mut refined = Plane::fit(&inliers).unwrap_or(plane);
    if refined.normal.dot(&plane.normal) < 0.0 {
        refined = refined.flipped();
    }
    let flags = points
        .iter()
        .map(|p| refined.distance(p).abs() < settings.inlier_distance)
        .collect();
    Some((refined, flags))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_dominant_plane_among_clutter() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut pts = Vec::new();
        for _ in 0..2000 {
            let (x, y) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            pts.push(Point3::new(
                x,
                y,
                0.5 + 0.1 * x - 0.2 * y + rng.random_range(-0.003..0.003),
            ));
        }
        for _ in 0..600 {
            pts.push(Point3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ));
        }
        let (plane, flags) = ransac_plane(&pts, &RansacSettings::default(), |_| true).unwrap();
        let expected = Vector3::new(-0.1, 0.2, 1.0).normalize();
        assert!(
            plane.normal.dot(&expected).abs() > 0.999,
            "{:?}",
            plane.normal
        );
        assert!(flags[..2000].iter().filter(|f| **f).count() > 1950);
    }
}
