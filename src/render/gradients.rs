//! Gradients of a scalar loss with respect to an object's similarity pose and its SDF grid, and the shared
//! chain rule from per-sample SDF derivatives to the pose parameters.

use nalgebra::{Matrix3, UnitQuaternion, Vector3, Vector4};

/// Gradient of a scalar loss with respect to a `target_from_object` similarity (rotation `q`, translation
/// `p`, scale `s`), in the target frame (the camera frame for the renderer and the losses).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseGradient {
    /// `dL/dp`, loss units per metre, target frame.
    pub position: Vector3<f64>,
    /// `dL/dq` for the quaternion as the 4-vector `[x, y, z, w]` (the order of `Quaternion::coords`), taken at
    /// `|q| = 1` and orthogonal to `q` (the derivative of `L(R(q/|q|))`, method §4.2). For an unnormalized
    /// optimizer variable `q̃` with `q = q̃/|q̃|` the gradient is this divided by `|q̃|`.
    pub orientation: Vector4<f64>,
    /// `dL/ds`, loss units per metre of scale (half the side of the SDF cube).
    pub scale: f64,
}

impl PoseGradient {
    /// `self + weight · other`, in place.
    pub fn add_scaled(&mut self, other: &PoseGradient, weight: f64) {
        self.position += other.position * weight;
        self.orientation += other.orientation * weight;
        self.scale += other.scale * weight;
    }

    /// `dL/d(1/s)` from `dL/ds` at scale `s` (the reference renderer's parameter, method §4.2):
    /// `ds/d(1/s) = −s²`.
    pub fn inv_scale(&self, scale: f64) -> f64 {
        -self.scale * scale * scale
    }
}

/// Gradients of a scalar loss with respect to the pose of an object and its SDF values.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectGradients {
    /// Gradient with respect to `camera_from_object` (camera frame, OpenCV optical).
    pub pose: PoseGradient,
    /// `dL/dsdf` for every grid vertex, `[x][y][z]` C order (R³ values), loss units per normalized SDF unit.
    pub sdf: Vec<f32>,
}

/// Rotation matrix from a unit quaternion with the method §4.1 formula (assumes unit norm).
#[inline]
pub(crate) fn rotation_matrix(q: &UnitQuaternion<f64>) -> Matrix3<f64> {
    let (x, y, z, w) = (q.i, q.j, q.k, q.w);
    Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// Accumulates the pose derivatives of samples `s · SDF(o/s)` with `o = Rᵀ v`, `v = x − p` (camera frame
/// vector from the object origin to the sample point `x`), each weighted by the loss derivative `g` of that
/// sample. Per sample: `∂/∂o = ∇SDF(n)` with `n = o/s`, `∂/∂s = SDF(n) − ∇SDF(n)·n`.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct PoseAccumulator {
    /// `Σ g ∇SDF(n)`, object frame.
    grad_object: Vector3<f64>,
    /// `Σ g ∇SDF(n) vᵀ` = `dL/d(Rᵀ)`.
    grad_rotation_t: Matrix3<f64>,
    /// `Σ g (SDF(n) − ∇SDF(n)·n)`.
    grad_scale: f64,
}

impl PoseAccumulator {
    /// Adds one sample: loss derivative `g` with respect to the sample's metric value, SDF `value`
    /// (normalized units), `grad_n` = gradient of the SDF w.r.t. the normalized object point `n`, and the
    /// camera-frame vector `v = x − p`.
    #[inline(always)]
    pub fn add(&mut self, g: f64, value: f64, grad_n: [f64; 3], n: [f64; 3], v: [f64; 3]) {
        let gn = Vector3::new(g * grad_n[0], g * grad_n[1], g * grad_n[2]);
        self.grad_object += gn;
        self.grad_rotation_t += gn * Vector3::new(v[0], v[1], v[2]).transpose();
        self.grad_scale += g * value - (gn[0] * n[0] + gn[1] * n[1] + gn[2] * n[2]);
    }

    /// Sums two partial accumulations.
    pub fn merge(mut self, other: &PoseAccumulator) -> Self {
        self.grad_object += other.grad_object;
        self.grad_rotation_t += other.grad_rotation_t;
        self.grad_scale += other.grad_scale;
        self
    }

    /// The pose gradient at rotation `q` (rotation matrix `r` from [`rotation_matrix`]).
    pub fn finish(&self, q: &UnitQuaternion<f64>, r: &Matrix3<f64>) -> PoseGradient {
        // o = Rᵀ(x − p) ⇒ dL/dp = −R Σ g∇SDF.
        let position = -(r * self.grad_object);
        // dL/dR = (dL/dRᵀ)ᵀ, contracted with dR/dq of the method §4.1 polynomial, then projected onto the
        // tangent space of the unit sphere (equivalent to differentiating R(q/|q|) at |q| = 1).
        let n = self.grad_rotation_t.transpose();
        let (x, y, z, w) = (q.i, q.j, q.k, q.w);
        let contract = |d: [[f64; 3]; 3]| -> f64 {
            let mut s = 0.0;
            for (a, row) in d.iter().enumerate() {
                for (b, v) in row.iter().enumerate() {
                    s += n[(a, b)] * v;
                }
            }
            2.0 * s
        };
        let gx = contract([[0.0, y, z], [y, -2.0 * x, -w], [z, w, -2.0 * x]]);
        let gy = contract([[-2.0 * y, x, w], [x, 0.0, z], [-w, z, -2.0 * y]]);
        let gz = contract([[-2.0 * z, -w, x], [w, -2.0 * z, y], [x, y, 0.0]]);
        let gw = contract([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]);
        let g = Vector4::new(gx, gy, gz, gw);
        let qv = q.coords;
        let orientation = g - qv * g.dot(&qv);
        PoseGradient {
            position,
            orientation,
            scale: self.grad_scale,
        }
    }
}
