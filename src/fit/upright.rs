//! The upright term (our addition, method §5.6): an object resting on a support stands on it, so its
//! canonical +y stays along the support's normal during the fit, not only at the initialization.

use nalgebra::{Vector3, Vector4};

/// Default weight of the upright term. The data terms are sums over up to 8 views, in metres: at this
/// weight `weight · (1 − cos α)` costs what 0.2 mm more depth error in each of 8 views costs at a 5°
/// tilt, and 60 mm in each view lying on the side. Real tilts of a few degrees stay cheap, and a fit
/// cannot tip an object over to explain a shape its model lacks (a short wide tin fitted as a standard can
/// on its side; with 0.05 it still tipped over).
pub const DEFAULT_UPRIGHT_WEIGHT: f64 = 0.5;

/// `weight · (1 − (R(q)·ŷ)·up)` for the orientation quaternion `q` (`[x, y, z, w]`, unit) and the unit `up`
/// (world frame), and its gradient with respect to `q`, orthogonal to `q` (as the renderer's pose gradient:
/// the derivative of the loss of `R(q/|q|)` at `|q| = 1`).
pub fn upright_loss(q: &Vector4<f64>, up: &Vector3<f64>, weight: f64) -> (f64, Vector4<f64>) {
    let (x, y, z, w) = (q[0], q[1], q[2], q[3]);
    // Second column of the rotation matrix of a unit quaternion: the object's +y in the world.
    let axis = Vector3::new(
        2.0 * (x * y - w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z + w * x),
    );
    let (n0, n1, n2) = (up.x, up.y, up.z);
    let d_cos = Vector4::new(
        2.0 * y * n0 - 4.0 * x * n1 + 2.0 * w * n2,
        2.0 * x * n0 + 2.0 * z * n2,
        -2.0 * w * n0 - 4.0 * z * n1 + 2.0 * y * n2,
        -2.0 * z * n0 + 2.0 * x * n2,
    );
    let grad = -weight * d_cos;
    // Along q the loss of R(q/|q|) does not change.
    let grad = grad - q * q.dot(&grad);
    (weight * (1.0 - axis.dot(up)), grad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Quaternion, UnitQuaternion};

    fn loss_of(q: &Vector4<f64>, up: &Vector3<f64>) -> f64 {
        let r = UnitQuaternion::new_normalize(Quaternion::from(*q));
        0.05 * (1.0 - (r * Vector3::y()).dot(up))
    }

    #[test]
    fn the_upright_loss_and_its_gradient_match_finite_differences() {
        let up = Vector3::new(0.1, 0.2, 0.97).normalize();
        for (axis, angle) in [
            (Vector3::x_axis(), 0.3),
            (Vector3::z_axis(), 1.4),
            (Vector3::y_axis(), 2.0),
        ] {
            let r = UnitQuaternion::from_axis_angle(&axis, angle)
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -1.2);
            let q = r.into_inner().coords;
            let (loss, grad) = upright_loss(&q, &up, 0.05);
            assert!((loss - loss_of(&q, &up)).abs() < 1e-12);
            let h = 1e-6;
            for k in 0..4 {
                let mut plus = q;
                plus[k] += h;
                let mut minus = q;
                minus[k] -= h;
                let numeric = (loss_of(&plus, &up) - loss_of(&minus, &up)) / (2.0 * h);
                assert!(
                    (numeric - grad[k]).abs() < 1e-7,
                    "component {k}: {numeric} vs {}",
                    grad[k]
                );
            }
        }
        // Standing exactly: no loss, no gradient.
        let standing = UnitQuaternion::rotation_between(&Vector3::y(), &up).unwrap();
        let (loss, grad) = upright_loss(&standing.into_inner().coords, &up, 0.05);
        assert!(loss.abs() < 1e-12 && grad.norm() < 1e-12);
    }
}
