//! Frame-named rigid and similarity transforms on nalgebra.
//!
//! Naming: a transform `a_from_b` maps coordinates in frame `b` to frame `a` (`p_a = a_from_b * p_b`).
//! Quaternions are [`UnitQuaternion`] in code and `[x, y, z, w]` in files (glTF, TUM and ROS order).

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion,
    Vector3,
};

/// How far from 1 the norm of a quaternion read from a file may be. Files round unit quaternions to a few
/// digits, which this accepts (and normalizes); a norm of 0, 2 or 1e-6 is a wrong column or a corrupt file.
pub const UNIT_QUATERNION_TOLERANCE: f64 = 0.1;

/// Accepted object scales (half the side of the SDF cube) in files that are read back, metres: from
/// 0.1 mm to 1 km. Anything outside is a corrupt or hand-edited file, not an object.
pub const SCALE_RANGE_M: std::ops::RangeInclusive<f64> = 1e-4..=1e3;

/// A unit quaternion from `[x, y, z, w]` components (normalized here). `None` when a component is not
/// finite or the norm is not within [`UNIT_QUATERNION_TOLERANCE`] of 1.
pub fn quaternion_from_xyzw(xyzw: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(xyzw[3], xyzw[0], xyzw[1], xyzw[2]);
    let n = q.norm();
    if !n.is_finite() || (n - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
        return None;
    }
    Some(UnitQuaternion::new_normalize(q))
}

/// `[x, y, z, w]` components of a unit quaternion.
pub fn quaternion_to_xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w]
}

/// A rigid transform from a translation (metres) and an `[x, y, z, w]` quaternion. `None` when the
/// translation is not finite or the quaternion not (nearly) unit ([`quaternion_from_xyzw`]).
pub fn isometry_from_xyzw(translation: [f64; 3], xyzw: [f64; 4]) -> Option<Isometry3<f64>> {
    if translation.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let q = quaternion_from_xyzw(xyzw)?;
    Some(Isometry3::from_parts(
        Translation3::new(translation[0], translation[1], translation[2]),
        q,
    ))
}

/// Interpolates two rigid transforms: linear in translation, spherical (slerp) in rotation. `t` in [0, 1].
pub fn interpolate_isometry(a: &Isometry3<f64>, b: &Isometry3<f64>, t: f64) -> Isometry3<f64> {
    let translation = a.translation.vector.lerp(&b.translation.vector, t);
    // slerp fails only for antipodal rotations; fall back to the nearer endpoint then.
    let rotation = a
        .rotation
        .try_slerp(&b.rotation, t, 1e-12)
        .unwrap_or(if t < 0.5 { a.rotation } else { b.rotation });
    Isometry3::from_parts(Translation3::from(translation), rotation)
}

/// A similarity transform `p_a = s · R · p_b + t` (uniform scale `s`, dimensionless).
///
/// Objects are placed with `world_from_object`, where the object frame is the normalized SDF frame and `s`
/// is the SDF scale (half the side of the grid cube, metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Rotation and translation (metres).
    pub isometry: Isometry3<f64>,
    /// Uniform scale factor.
    pub scale: f64,
}

impl Similarity {
    /// A similarity from its parts.
    pub fn new(isometry: Isometry3<f64>, scale: f64) -> Self {
        Self { isometry, scale }
    }

    /// Maps a point from the source frame to the target frame.
    pub fn transform_point(&self, p: &Point3<f64>) -> Point3<f64> {
        self.isometry * Point3::from(p.coords * self.scale)
    }

    /// Maps a point from the target frame back to the source frame.
    pub fn inverse_transform_point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.isometry.inverse_transform_point(p).coords / self.scale)
    }

    /// Maps a direction (rotation and scale, no translation).
    pub fn transform_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.isometry.rotation * (v * self.scale)
    }

    /// Composes a rigid transform on the left: `(target_from_a) ∘ self`.
    pub fn premultiply(&self, target_from_a: &Isometry3<f64>) -> Similarity {
        Similarity {
            isometry: target_from_a * self.isometry,
            scale: self.scale,
        }
    }
}

/// Largest deviation of a rotation block from orthonormality (‖RᵀR − I‖∞) that [`isometry_from_matrix`]
/// accepts (matrices written with 6 to 8 significant digits).
pub const ROTATION_TOLERANCE: f64 = 1e-4;

/// A rigid transform from a homogeneous 4×4 matrix (the bottom row is not read); fails unless every entry is
/// finite and the rotation block is a proper rotation.
pub fn isometry_from_matrix(m: &Matrix4<f64>) -> Result<Isometry3<f64>, String> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err("the matrix has a non-finite entry".into());
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > ROTATION_TOLERANCE || r.determinant() <= 0.0 {
        return Err(format!(
            "rotation block is not a rotation (‖RᵀR − I‖ = {err:.2e}, det = {:.4})",
            r.determinant()
        ));
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        rotation,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xyzw_round_trip() {
        let q = quaternion_from_xyzw([0.1, 0.2, 0.3, 0.9]).unwrap();
        let xyzw = quaternion_to_xyzw(&q);
        let n = (0.01f64 + 0.04 + 0.09 + 0.81).sqrt();
        assert!((xyzw[0] - 0.1 / n).abs() < 1e-12 && (xyzw[3] - 0.9 / n).abs() < 1e-12);
        assert!(quaternion_from_xyzw([0.0; 4]).is_none());
        assert!(quaternion_from_xyzw([f64::NAN, 0.0, 0.0, 1.0]).is_none());
    }

    #[test]
    fn similarity_inverse() {
        let iso = isometry_from_xyzw([0.1, -0.2, 0.3], [0.1, 0.2, 0.3, 0.9]).unwrap();
        let s = Similarity::new(iso, 0.07);
        let p = Point3::new(0.3, -0.5, 0.9);
        let back = s.inverse_transform_point(&s.transform_point(&p));
        assert!((back - p).norm() < 1e-12);
    }

    #[test]
    fn interpolation_endpoints() {
        let a = isometry_from_xyzw([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).unwrap();
        let b = isometry_from_xyzw(
            [1.0, 2.0, 3.0],
            [
                0.0,
                0.0,
                std::f64::consts::FRAC_1_SQRT_2,
                std::f64::consts::FRAC_1_SQRT_2,
            ],
        )
        .unwrap();
        let m = interpolate_isometry(&a, &b, 0.5);
        assert!((m.translation.vector - Vector3::new(0.5, 1.0, 1.5)).norm() < 1e-12);
        assert!((m.rotation.angle() - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    }

    #[test]
    fn quaternions_far_from_unit_norm_are_rejected() {
        assert!(quaternion_from_xyzw([0.0, 0.0, 0.0, 0.0]).is_none());
        assert!(quaternion_from_xyzw([0.0, 0.0, 0.0, 2.0]).is_none());
        assert!(quaternion_from_xyzw([0.0, 0.0, 0.0, 1e-6]).is_none());
        assert!(quaternion_from_xyzw([0.0, 0.0, f64::NAN, 1.0]).is_none());
        // Rounded unit quaternions (files keep a few digits) are accepted and normalized.
        let q = quaternion_from_xyzw([0.0, 0.0, 0.70, 0.71]).unwrap();
        assert!((q.angle() - std::f64::consts::FRAC_PI_2).abs() < 0.02);
    }
}
