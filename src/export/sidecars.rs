//! Scene files for simulators that do not read glTF: `scene.xml` (MJCF, MuJoCo) and URDF (PyBullet:
//! `scene.urdf` holds the static support box, `urdf/<name>.urdf` one free body per object whose link frame
//! is the world origin, with the object's pose in the origins of its inertial, visual and collision
//! elements, so loading it at the origin places it). Meshes are the OBJ files of the run folder.

use crate::markup::escape_xml;
use nalgebra::{Isometry3, Matrix3, UnitQuaternion, Vector3};

/// One object for the sidecars.
#[derive(Debug, Clone)]
pub struct SimObject {
    /// Name (`<category>_<track>`).
    pub name: String,
    /// Pose in the world.
    pub world_from_object: Isometry3<f64>,
    /// Visual OBJ, relative to the run folder.
    pub visual_obj: String,
    /// Convex-piece OBJs, relative to the run folder.
    pub hull_objs: Vec<String>,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass, object frame, metres.
    pub center_of_mass: [f64; 3],
    /// Inertia tensor about the centre of mass, object frame axes, kg·m².
    pub inertia: Matrix3<f64>,
}

/// The static support box: pose of its centre (z along the plane normal) and full size, metres.
#[derive(Debug, Clone, Copy)]
pub struct SimSupport {
    /// Pose of the box centre.
    pub world_from_box: Isometry3<f64>,
    /// Full size.
    pub size: [f64; 3],
}

/// URDF roll-pitch-yaw (R = Rz(yaw)·Ry(pitch)·Rx(roll)). At pitch ±90° (an object on its side) roll and
/// yaw are coupled: nalgebra switches to that case only when |r20| is exactly 1, so a rotation a rounding
/// error away got a noisy roll (12 mm misplacement seen in PyBullet); this takes the case within 1e-9.
fn rpy(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    let r = q.to_rotation_matrix();
    let m = r.matrix();
    let r20 = m[(2, 0)].clamp(-1.0, 1.0);
    let pitch = (-r20).asin();
    if 1.0 - r20.abs() < GIMBAL_TOLERANCE {
        (0.0, pitch, (-m[(0, 1)]).atan2(m[(1, 1)]))
    } else {
        (
            m[(2, 1)].atan2(m[(2, 2)]),
            pitch,
            m[(1, 0)].atan2(m[(0, 0)]),
        )
    }
}

/// How close to ±1 the matrix entry r20 must be for the pitch-±90° case of [`rpy`].
const GIMBAL_TOLERANCE: f64 = 1e-9;

fn origin(pose: &Isometry3<f64>) -> String {
    let t = pose.translation.vector;
    let (r, p, y) = rpy(&pose.rotation);
    format!(
        "<origin xyz=\"{:.6} {:.6} {:.6}\" rpy=\"{:.6} {:.6} {:.6}\"/>",
        t.x, t.y, t.z, r, p, y
    )
}

fn mjcf_quat(q: &UnitQuaternion<f64>) -> String {
    let c = q.coords;
    // MJCF quaternions are w x y z.
    format!("{:.6} {:.6} {:.6} {:.6}", c.w, c.x, c.y, c.z)
}

/// `urdf/<name>.urdf` for one object (mesh paths relative to the urdf folder).
pub fn object_urdf(o: &SimObject) -> String {
    let com = Isometry3::translation(
        o.center_of_mass[0],
        o.center_of_mass[1],
        o.center_of_mass[2],
    );
    let inertial_pose = o.world_from_object * com;
    let i = &o.inertia;
    let mut s = format!(
        "<?xml version=\"1.0\"?>\n<robot name=\"{name}\">\n  <link name=\"{name}\">\n    <inertial>\n      {}\n      <mass value=\"{:.6}\"/>\n      <inertia ixx=\"{:.9}\" ixy=\"{:.9}\" ixz=\"{:.9}\" iyy=\"{:.9}\" iyz=\"{:.9}\" izz=\"{:.9}\"/>\n    </inertial>\n",
        origin(&inertial_pose),
        o.mass_kg,
        i[(0, 0)],
        i[(0, 1)],
        i[(0, 2)],
        i[(1, 1)],
        i[(1, 2)],
        i[(2, 2)],
        name = escape_xml(&o.name)
    );
    s += &format!(
        "    <visual>\n      {}\n      <geometry><mesh filename=\"../{}\"/></geometry>\n    </visual>\n",
        origin(&o.world_from_object),
        escape_xml(&o.visual_obj)
    );
    for h in &o.hull_objs {
        s += &format!(
            "    <collision>\n      {}\n      <geometry><mesh filename=\"../{}\"/></geometry>\n    </collision>\n",
            origin(&o.world_from_object),
            escape_xml(h)
        );
    }
    s += "  </link>\n</robot>\n";
    s
}

/// `scene.urdf`: the static support box (load with a fixed base).
pub fn support_urdf(support: &SimSupport) -> String {
    let [x, y, z] = support.size;
    format!(
        "<?xml version=\"1.0\"?>\n<robot name=\"support_plane\">\n  <link name=\"support_plane\">\n    <inertial>\n      <origin xyz=\"0 0 0\"/>\n      <mass value=\"0\"/>\n      <inertia ixx=\"0\" ixy=\"0\" ixz=\"0\" iyy=\"0\" iyz=\"0\" izz=\"0\"/>\n    </inertial>\n    <visual>\n      {o}\n      <geometry><box size=\"{x:.4} {y:.4} {z:.4}\"/></geometry>\n    </visual>\n    <collision>\n      {o}\n      <geometry><box size=\"{x:.4} {y:.4} {z:.4}\"/></geometry>\n    </collision>\n  </link>\n</robot>\n",
        o = origin(&support.world_from_box)
    )
}

/// `scene.xml` (MJCF): the support box, and each object as a free body with its inertia and the convex
/// pieces as collision geoms (the visual mesh does not collide). Gravity points along −`up`.
pub fn scene_mjcf(
    objects: &[SimObject],
    support: Option<&SimSupport>,
    up: &Vector3<f64>,
) -> String {
    let g = -9.81 * up;
    let mut assets = String::new();
    let mut bodies = String::new();
    for o in objects {
        let n = escape_xml(&o.name);
        assets += &format!(
            "    <mesh name=\"{n}-visual\" file=\"{}\"/>\n",
            escape_xml(&o.visual_obj)
        );
        for (k, h) in o.hull_objs.iter().enumerate() {
            assets += &format!(
                "    <mesh name=\"{n}-hull{k}\" file=\"{}\"/>\n",
                escape_xml(h)
            );
        }
        let t = o.world_from_object.translation.vector;
        // Principal axes of the inertia for MJCF's diaginertia.
        let eig = o.inertia.symmetric_eigen();
        let mut axes = eig.eigenvectors;
        if axes.determinant() < 0.0 {
            axes.column_mut(2).neg_mut();
        }
        let axes_q = UnitQuaternion::from_matrix(&axes);
        let c = o.center_of_mass;
        bodies += &format!(
            "    <body name=\"{n}\" pos=\"{:.6} {:.6} {:.6}\" quat=\"{}\">\n      <freejoint/>\n      <inertial pos=\"{:.6} {:.6} {:.6}\" quat=\"{}\" mass=\"{:.6}\" diaginertia=\"{:.9} {:.9} {:.9}\"/>\n      <geom type=\"mesh\" mesh=\"{n}-visual\" contype=\"0\" conaffinity=\"0\" group=\"1\" rgba=\"0.8 0.8 0.8 1\"/>\n",
            t.x,
            t.y,
            t.z,
            mjcf_quat(&o.world_from_object.rotation),
            c[0],
            c[1],
            c[2],
            mjcf_quat(&axes_q),
            o.mass_kg,
            eig.eigenvalues[0].max(1e-12),
            eig.eigenvalues[1].max(1e-12),
            eig.eigenvalues[2].max(1e-12),
        );
        for k in 0..o.hull_objs.len() {
            bodies += &format!(
                "      <geom type=\"mesh\" mesh=\"{n}-hull{k}\" group=\"3\" friction=\"0.8 0.01 0.001\"/>\n"
            );
        }
        bodies += "    </body>\n";
    }
    let support_geom = support.map_or(String::new(), |s| {
        let t = s.world_from_box.translation.vector;
        let [x, y, z] = s.size.map(|v| v / 2.0);
        format!(
            "    <geom name=\"support_plane\" type=\"box\" pos=\"{:.6} {:.6} {:.6}\" quat=\"{}\" size=\"{x:.4} {y:.4} {z:.4}\" friction=\"0.8 0.01 0.001\"/>\n",
            t.x,
            t.y,
            t.z,
            mjcf_quat(&s.world_from_box.rotation)
        )
    });
    format!(
        "<mujoco model=\"sdfest\">\n  <compiler angle=\"radian\" balanceinertia=\"true\"/>\n  <option gravity=\"{:.4} {:.4} {:.4}\" timestep=\"0.002\"/>\n  <asset>\n{assets}  </asset>\n  <worldbody>\n{support_geom}{bodies}  </worldbody>\n</mujoco>\n",
        g.x, g.y, g.z
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn from_rpy(r: f64, p: f64, y: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_euler_angles(r, p, y)
    }

    #[test]
    fn rpy_round_trips_including_objects_on_their_side() {
        for (r, p, y) in [
            (0.3, -0.4, 2.0),
            (0.0, std::f64::consts::FRAC_PI_2, 0.7),
            (1.1, -std::f64::consts::FRAC_PI_2, -0.2),
        ] {
            let q = from_rpy(r, p, y);
            // A rounding error away from the exact singular case, as a fitted pose is.
            let q = UnitQuaternion::from_quaternion(q.into_inner() * (1.0 + 1e-15));
            let (a, b, c) = rpy(&q);
            let back = from_rpy(a, b, c);
            assert!(back.angle_to(&q) < 1e-6, "{r} {p} {y}: {a} {b} {c}");
        }
    }
}
