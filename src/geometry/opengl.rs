//! Conversion between the OpenCV optical camera frame used in every public type and the OpenGL camera frame
//! (x right, y up, z backward) in which the original SDFEst networks and renderer were trained.
//!
//! `p_cv = (x, -y, -z)` of `p_gl`, and `q_cv = (1,0,0,0) ⊗ q_gl` (180° about x, on the left; method §0).

use nalgebra::{Isometry3, Point3, Quaternion, UnitQuaternion, Vector3};

/// The rotation `camera_cv_from_camera_gl` (180° about x). It is its own inverse.
pub fn cv_from_gl_rotation() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0))
}

/// A point in the OpenGL camera frame expressed in the OpenCV optical frame (and vice versa).
#[inline]
pub fn flip_point(p: &Point3<f64>) -> Point3<f64> {
    Point3::new(p.x, -p.y, -p.z)
}

/// A vector in the OpenGL camera frame expressed in the OpenCV optical frame (and vice versa).
#[inline]
pub fn flip_vector(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// `camera_cv_from_object` from `camera_gl_from_object` (and vice versa: the flip is an involution).
pub fn flip_pose(camera_from_object: &Isometry3<f64>) -> Isometry3<f64> {
    let flip = Isometry3::from_parts(nalgebra::Translation3::identity(), cv_from_gl_rotation());
    flip * camera_from_object
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flip_matches_spec_formulas() {
        let q_gl = UnitQuaternion::from_quaternion(Quaternion::new(0.9, 0.1, 0.2, 0.3));
        let gl_from_obj =
            Isometry3::from_parts(nalgebra::Translation3::new(0.02, -0.01, -0.6), q_gl);
        let cv_from_obj = flip_pose(&gl_from_obj);
        let p_obj = Point3::new(0.1, 0.2, -0.05);
        let p_gl = gl_from_obj * p_obj;
        let p_cv = cv_from_obj * p_obj;
        assert!((flip_point(&p_gl) - p_cv).norm() < 1e-12);
        // q_cv = (1,0,0,0) ⊗ q_gl in xyzw, i.e. w=0,x=1 quaternion on the left.
        let expected = Quaternion::new(0.0, 1.0, 0.0, 0.0) * q_gl.into_inner();
        assert!((cv_from_obj.rotation.into_inner() - expected).norm() < 1e-12);
        assert!(
            (flip_pose(&cv_from_obj).to_homogeneous() - gl_from_obj.to_homogeneous()).norm()
                < 1e-12
        );
    }
}
