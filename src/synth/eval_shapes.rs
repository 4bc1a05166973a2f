//! The evaluation shapes: objects of our six categories built by a different construction than the
//! training families of [`super::shapes`], and never trained on (the training datasets come from
//! [`super::dataset::procedural_shape`] only).
//!
//! The training families revolve profiles and join rounded boxes into polygon meshes. These are analytic
//! signed distance fields instead (rounded cylinders, cones, tori, boxes, capsules; smooth unions, shells
//! and cuts), meshed by marching cubes at 2.5 mm or finer. They also cover variety the families do not
//! have, which is what real objects of these categories show:
//!
//! - bottle: wide insulated bottles and thermoses with a flat cap, sports bottles, long-necked bottles;
//! - mug: cups and tumblers without a handle, espresso cups, large mugs with a ring handle;
//! - can: short (tuna) to tall slim (energy drink) cans, with rim grooves;
//! - bowl: hemispherical and conical bowls, with and without a foot ring, shallow to deep;
//! - laptop: lids opened 60–150°, thin and thick bases;
//! - camera: compact (thin, small lens), SLR-like (hump, grip, long lens), action cameras (a cube).
//!
//! Canonical frames follow the training families (y up; mug handle toward +x; laptop hinge along x at the
//! −z edge of the base; camera lens toward +z), and each mesh is centred on its bounding box, so that poses
//! compare with what the models predict.

use nalgebra::{Rotation3, Vector2, Vector3};
use rand::{Rng, SeedableRng};

use super::ShapeFamily;
use crate::mesh::TriangleMesh;
use crate::shape::SdfGrid;

/// Shapes per category in the evaluation set.
pub const EVAL_SHAPES_PER_CATEGORY: usize = 12;
/// Grid vertices per side when meshing a shape (cells of at most 2.5 mm for objects up to 0.32 m).
const MESH_RESOLUTION: usize = 128;
/// Margin of the meshing cube around the shape's nominal half extent, fraction.
const MESH_MARGIN: f64 = 0.08;
/// Seed stream of the evaluation shapes (disjoint from the training shapes' by construction: another
/// generator altogether).
const EVAL_SEED: u64 = 0x5EED_E7A1;

/// Evaluation shape `index` (0..[`EVAL_SHAPES_PER_CATEGORY`], wrapping) of `family`: a closed mesh in
/// metres, canonical frame, centred on its bounding box. `None` only if meshing fails (it does not for
/// these constructions; tested).
pub fn eval_shape(family: ShapeFamily, index: usize) -> Option<TriangleMesh> {
    let index = index % EVAL_SHAPES_PER_CATEGORY;
    let mut rng =
        rand_chacha::ChaCha8Rng::seed_from_u64(EVAL_SEED ^ ((family as u64) << 32) ^ index as u64);
    let shape = match family {
        ShapeFamily::Bottle => bottle(index, &mut rng),
        ShapeFamily::Mug => mug(index, &mut rng),
        ShapeFamily::Can => can(index, &mut rng),
        ShapeFamily::Bowl => bowl(index, &mut rng),
        ShapeFamily::Laptop => laptop(index, &mut rng),
        ShapeFamily::Camera => camera(index, &mut rng),
    };
    mesh_sdf(&shape)
}

/// Whether evaluation shape `index` of `family` is rotationally symmetric about its y axis although its
/// category is not: the cups without a handle, whose orientation about the axis nothing determines.
pub fn eval_shape_symmetric_about_y(family: ShapeFamily, index: usize) -> bool {
    family == ShapeFamily::Mug && !mug_has_handle(index % EVAL_SHAPES_PER_CATEGORY)
}

/// Every third evaluation mug is a cup without a handle.
fn mug_has_handle(index: usize) -> bool {
    !index.is_multiple_of(3)
}

/// A signed distance function of a point in the object frame, metres.
type DistanceFn = Box<dyn Fn(&Vector3<f64>) -> f64 + Send + Sync>;

/// An analytic SDF (metres) with the half extent of a cube centred on `centre` that contains it.
struct Shape {
    sdf: DistanceFn,
    centre: Vector3<f64>,
    half: f64,
}

fn mesh_sdf(shape: &Shape) -> Option<TriangleMesh> {
    let half = shape.half * (1.0 + MESH_MARGIN);
    let grid = SdfGrid::from_fn(MESH_RESOLUTION, |p| {
        (shape.sdf)(&(p.coords * half + shape.centre)) / half
    });
    // Unsnapped: the evaluation shapes stay the meshes every session has been scored on.
    let mut mesh = crate::mesh::extract_surface_snapped(&grid, 0.0, half, 0.0).ok()?;
    if mesh.triangles.is_empty() {
        return None;
    }
    let (lo, hi) = mesh.bounds()?;
    let c = nalgebra::center(&lo, &hi).coords;
    mesh.map_vertices(|v| v - c);
    Some(mesh)
}

fn u(rng: &mut impl Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

// --- SDF primitives (metres; standard closed forms) ---

/// Cylinder about y from y = 0 to y = h, radius r, edges rounded by e.
fn rounded_cylinder(p: &Vector3<f64>, r: f64, h: f64, e: f64) -> f64 {
    let q = Vector2::new(
        p.x.hypot(p.z) - (r - e),
        (p.y - h / 2.0).abs() - (h / 2.0 - e),
    );
    q.x.max(q.y).min(0.0) + Vector2::new(q.x.max(0.0), q.y.max(0.0)).norm() - e
}

/// Cone frustum about y from y = y0 (radius r0) to y = y1 (radius r1).
fn frustum(p: &Vector3<f64>, y0: f64, r0: f64, y1: f64, r1: f64) -> f64 {
    let h = (y1 - y0) / 2.0;
    let q = Vector2::new(p.x.hypot(p.z), p.y - (y0 + y1) / 2.0);
    let k1 = Vector2::new(r1, h);
    let k2 = Vector2::new(r1 - r0, 2.0 * h);
    let ca = Vector2::new(
        q.x - q.x.min(if q.y < 0.0 { r0 } else { r1 }),
        q.y.abs() - h,
    );
    let t = ((k1 - q).dot(&k2) / k2.norm_squared()).clamp(0.0, 1.0);
    let cb = q - k1 + k2 * t;
    let s = if cb.x < 0.0 && ca.y < 0.0 { -1.0 } else { 1.0 };
    s * ca.norm_squared().min(cb.norm_squared()).sqrt()
}

/// Torus in the xy plane centred at `c`: ring radius `big`, tube radius `small`.
fn torus_xy(p: &Vector3<f64>, c: &Vector3<f64>, big: f64, small: f64) -> f64 {
    let d = p - c;
    Vector2::new(d.x.hypot(d.y) - big, d.z).norm() - small
}

/// Torus about y (in the xz plane) at height y, ring radius `big`, tube radius `small`.
fn torus_y(p: &Vector3<f64>, y: f64, big: f64, small: f64) -> f64 {
    Vector2::new(p.x.hypot(p.z) - big, p.y - y).norm() - small
}

/// Box of half sides `b` centred at the origin, edges rounded by e.
fn rounded_box(p: &Vector3<f64>, b: &Vector3<f64>, e: f64) -> f64 {
    let q = p.abs() - b + Vector3::repeat(e);
    q.map(|v| v.max(0.0)).norm() + q.max().min(0.0) - e
}

/// Smooth union with blend radius k.
fn smin(a: f64, b: f64, k: f64) -> f64 {
    if k <= 0.0 {
        return a.min(b);
    }
    let h = (0.5 + 0.5 * (b - a) / k).clamp(0.0, 1.0);
    b * (1.0 - h) + a * h - k * h * (1.0 - h)
}

// --- Categories ---

fn bottle(index: usize, rng: &mut impl Rng) -> Shape {
    match index % 3 {
        // Wide insulated bottle / thermos: straight body, a flat cap almost as wide, no neck.
        0 => {
            let r = u(rng, 0.036, 0.048);
            let h = u(rng, 0.18, 0.3);
            let cap_h = u(rng, 0.03, 0.06);
            let cap_r = r * u(rng, 0.8, 0.97);
            let body_h = h - cap_h;
            Shape {
                sdf: Box::new(move |p| {
                    let body = rounded_cylinder(p, r, body_h, 0.006);
                    let cap = rounded_cylinder(
                        &(p - Vector3::new(0.0, body_h - 0.002, 0.0)),
                        cap_r,
                        cap_h + 0.002,
                        0.004,
                    );
                    smin(body, cap, 0.003)
                }),
                centre: Vector3::new(0.0, h / 2.0, 0.0),
                half: h.max(2.0 * r) / 2.0,
            }
        }
        // Sports bottle: body with a waist (a frustum pair), a wide spout cap.
        1 => {
            let r = u(rng, 0.032, 0.042);
            let h = u(rng, 0.2, 0.27);
            let waist = r * u(rng, 0.78, 0.9);
            let cap_h = u(rng, 0.03, 0.045);
            let body_h = h - cap_h;
            Shape {
                sdf: Box::new(move |p| {
                    let low = frustum(p, 0.0, r, body_h * 0.5, waist);
                    let high = frustum(p, body_h * 0.5, waist, body_h, r);
                    let body = smin(low, high, 0.01);
                    let cap = frustum(p, body_h - 0.002, r * 0.8, h, r * 0.35);
                    smin(body, cap, 0.004)
                }),
                centre: Vector3::new(0.0, h / 2.0, 0.0),
                half: h.max(2.0 * r) / 2.0,
            }
        }
        // Long-necked bottle: cylinder body, conical shoulder, long thin neck.
        _ => {
            let r = u(rng, 0.03, 0.042);
            let h = u(rng, 0.24, 0.32);
            let body_h = h * u(rng, 0.5, 0.62);
            let neck_r = u(rng, 0.011, 0.016);
            let shoulder = h * u(rng, 0.1, 0.18);
            Shape {
                sdf: Box::new(move |p| {
                    let body = rounded_cylinder(p, r, body_h, 0.005);
                    let sh = frustum(p, body_h - 0.001, r, body_h + shoulder, neck_r);
                    let neck = rounded_cylinder(p, neck_r, h, 0.002);
                    smin(smin(body, sh, 0.006), neck, 0.004)
                }),
                centre: Vector3::new(0.0, h / 2.0, 0.0),
                half: h.max(2.0 * r) / 2.0,
            }
        }
    }
}

/// A hollow vessel: a frustum from y = 0 (radius r0) to y = h (radius r1), walls `wall` thick, floor
/// `floor` thick, open at the top.
fn vessel(p: &Vector3<f64>, r0: f64, r1: f64, h: f64, wall: f64, floor: f64) -> f64 {
    let outer = frustum(p, 0.0, r0, h, r1);
    let inner = frustum(
        p,
        floor,
        r0 - wall,
        h + 0.05,
        r1 - wall + (r1 - r0) * 0.05 / h,
    );
    outer.max(-inner)
}

fn mug(index: usize, rng: &mut impl Rng) -> Shape {
    let handle = mug_has_handle(index);
    let espresso = index % 4 == 3;
    let (h, r0) = if espresso {
        (u(rng, 0.05, 0.065), u(rng, 0.026, 0.032))
    } else {
        (u(rng, 0.075, 0.12), u(rng, 0.03, 0.045))
    };
    // Handle-less cups and tumblers flare outward; mugs are straight or slightly tapered.
    let r1 = if handle {
        r0 * u(rng, 0.95, 1.12)
    } else {
        r0 * u(rng, 1.05, 1.3)
    };
    let wall = u(rng, 0.004, 0.006);
    let floor = u(rng, 0.005, 0.01);
    // A ring handle: a torus in the xy plane beside the wall at +x.
    let ring = h * u(rng, 0.22, 0.34);
    let tube = u(rng, 0.004, 0.007);
    let wall_x = (r0 + r1) / 2.0 - wall / 2.0;
    let centre_y = h * u(rng, 0.45, 0.6);
    let handle_c = Vector3::new(wall_x + ring * 0.55, centre_y, 0.0);
    let extent_x = if handle {
        wall_x + ring * 0.55 + ring + tube
    } else {
        r1
    };
    Shape {
        sdf: Box::new(move |p| {
            let cup = vessel(p, r0, r1, h, wall, floor);
            if !handle {
                return cup;
            }
            // Only the outer part of the ring: the rest would sit inside the cup.
            let t = torus_xy(p, &handle_c, ring, tube).max(wall_x - p.x);
            smin(cup, t, 0.002)
        }),
        centre: Vector3::new((extent_x - r1) / 2.0, h / 2.0, 0.0),
        half: (h / 2.0).max((extent_x + r1.max(r0)) / 2.0) + 0.005,
    }
}

fn can(index: usize, rng: &mut impl Rng) -> Shape {
    let (h, r) = match index % 3 {
        0 => (u(rng, 0.04, 0.06), u(rng, 0.04, 0.05)), // short, tuna or food tin
        1 => (u(rng, 0.15, 0.2), u(rng, 0.026, 0.031)), // tall slim (energy drink)
        _ => (u(rng, 0.1, 0.13), u(rng, 0.032, 0.04)), // standard
    };
    let groove = u(rng, 0.0012, 0.002);
    let taper = u(rng, 0.0, 0.006);
    Shape {
        sdf: Box::new(move |p| {
            let body = frustum(p, 0.0, r, h - 0.01, r);
            let top = frustum(p, h - 0.0105, r, h, r - taper);
            let shell = smin(body, top, 0.002);
            // Rim grooves near the bottom and the top.
            let g1 = torus_y(p, 0.008, r + groove * 0.3, groove);
            let g2 = torus_y(p, h - 0.014, r + groove * 0.3, groove);
            shell.max(-g1).max(-g2)
        }),
        centre: Vector3::new(0.0, h / 2.0, 0.0),
        half: h.max(2.0 * r) / 2.0,
    }
}

fn bowl(index: usize, rng: &mut impl Rng) -> Shape {
    let radius = u(rng, 0.06, 0.11);
    let foot = index.is_multiple_of(2);
    let foot_h = if foot { u(rng, 0.006, 0.012) } else { 0.0 };
    let wall = radius * u(rng, 0.07, 0.1);
    match index % 3 {
        // Hemispherical: a spherical shell cut at the rim height.
        0 | 1 => {
            let depth = radius * u(rng, 0.5, 0.95); // from shallow to a full half sphere
            // Sphere centre above the bottom so that the rim (radius `radius`) sits at `depth`.
            let sphere_r = (radius * radius + depth * depth) / (2.0 * depth);
            let c = Vector3::new(0.0, sphere_r + foot_h, 0.0);
            let rim_y = foot_h + depth;
            Shape {
                sdf: Box::new(move |p| {
                    let shell = ((p - c).norm() - sphere_r + wall / 2.0).abs() - wall / 2.0;
                    let cut = shell.max(p.y - rim_y);
                    if foot_h > 0.0 {
                        let ring = rounded_cylinder(p, radius * 0.45, foot_h + 0.004, 0.002);
                        smin(cut, ring, 0.002)
                    } else {
                        cut
                    }
                }),
                centre: Vector3::new(0.0, rim_y / 2.0, 0.0),
                half: radius + 0.005,
            }
        }
        // Conical (salad) bowl: a hollow frustum with a flat floor.
        _ => {
            let h = radius * u(rng, 0.45, 0.7);
            let base = radius * u(rng, 0.35, 0.55);
            Shape {
                sdf: Box::new(move |p| {
                    let q = p - Vector3::new(0.0, foot_h, 0.0);
                    let v = vessel(&q, base, radius, h, wall, wall);
                    if foot_h > 0.0 {
                        smin(
                            v,
                            rounded_cylinder(p, base * 0.8, foot_h + 0.004, 0.002),
                            0.002,
                        )
                    } else {
                        v
                    }
                }),
                centre: Vector3::new(0.0, (h + foot_h) / 2.0, 0.0),
                half: radius + 0.005,
            }
        }
    }
}

fn laptop(index: usize, rng: &mut impl Rng) -> Shape {
    let width = u(rng, 0.28, 0.36);
    let depth = width * u(rng, 0.63, 0.72);
    let base_h = if index.is_multiple_of(2) {
        u(rng, 0.01, 0.015)
    } else {
        u(rng, 0.018, 0.028)
    };
    let lid_h = u(rng, 0.005, 0.009);
    // Opened 60–150°, spread over the set.
    let opening = (60.0 + 90.0 * index as f64 / (EVAL_SHAPES_PER_CATEGORY - 1) as f64).to_radians();
    let hinge = Vector3::new(0.0, base_h, -depth / 2.0);
    // The lid's frame: closed it lies on the base (z from 0 to depth from the hinge); opened it turns about x.
    let to_lid = Rotation3::from_axis_angle(&Vector3::x_axis(), opening);
    let base_b = Vector3::new(width / 2.0, base_h / 2.0, depth / 2.0);
    let lid_b = Vector3::new(width / 2.0, lid_h / 2.0, depth / 2.0);
    // Bounds: the base, and the lid's far edge.
    let far = hinge
        + Rotation3::from_axis_angle(&Vector3::x_axis(), -opening) * Vector3::new(0.0, 0.0, depth);
    let lo = Vector3::new(-width / 2.0, 0.0, (-depth / 2.0).min(far.z) - lid_h);
    let hi = Vector3::new(
        width / 2.0,
        (base_h + lid_h).max(far.y + lid_h),
        depth / 2.0,
    );
    Shape {
        sdf: Box::new(move |p| {
            let base = rounded_box(&(p - Vector3::new(0.0, base_h / 2.0, 0.0)), &base_b, 0.003);
            // Into the lid frame: undo the opening about the hinge, then the closed offset.
            let q = to_lid * (p - hinge) - Vector3::new(0.0, lid_h / 2.0, depth / 2.0);
            let lid = rounded_box(&q, &lid_b, 0.002);
            base.min(lid)
        }),
        centre: (lo + hi) / 2.0,
        half: (hi - lo).max() / 2.0,
    }
}

fn camera(index: usize, rng: &mut impl Rng) -> Shape {
    match index % 3 {
        // Compact: thin body, small lens.
        0 => {
            let b = Vector3::new(
                u(rng, 0.048, 0.06),
                u(rng, 0.028, 0.036),
                u(rng, 0.01, 0.016),
            );
            let lens_r = b.y * u(rng, 0.5, 0.7);
            let lens_len = u(rng, 0.006, 0.02);
            let lx = b.x * u(rng, -0.2, 0.2);
            Shape {
                sdf: Box::new(move |p| {
                    let body = rounded_box(p, &b, 0.006);
                    // Along +z from the front face: the cylinder's axis (its y) is the object's z.
                    let q = Vector3::new(p.x - lx, p.z - b.z + 0.001, p.y);
                    let lens = rounded_cylinder(&q, lens_r, lens_len, 0.002);
                    body.min(lens)
                }),
                centre: Vector3::new(0.0, 0.0, lens_len / 2.0),
                half: b.x + 0.004,
            }
        }
        // SLR-like: body, top hump, grip at −x, long lens.
        1 => {
            let b = Vector3::new(u(rng, 0.06, 0.072), u(rng, 0.04, 0.05), u(rng, 0.03, 0.04));
            let lens_r = b.y * u(rng, 0.6, 0.8);
            let lens_len = u(rng, 0.04, 0.09);
            let hump = Vector3::new(b.x * 0.35, b.y * 0.3, b.z * 0.8);
            let grip = Vector3::new(b.x * 0.22, b.y * 0.95, b.z + u(rng, 0.01, 0.018));
            Shape {
                sdf: Box::new(move |p| {
                    let body = rounded_box(p, &b, 0.008);
                    let top = rounded_box(&(p - Vector3::new(0.0, b.y, 0.0)), &hump, 0.006);
                    let g = rounded_box(
                        &(p - Vector3::new(-b.x + grip.x, 0.0, grip.z - b.z)),
                        &grip,
                        0.01,
                    );
                    // Lens along +z from the front face: a cylinder about z.
                    let lens = rounded_cylinder(
                        &Vector3::new(p.x, p.z - b.z + 0.002, p.y + b.y * 0.05),
                        lens_r,
                        lens_len,
                        0.003,
                    );
                    smin(smin(body, top, 0.004), g, 0.004).min(lens)
                }),
                centre: Vector3::new(0.0, b.y * 0.15, lens_len / 2.0),
                half: (b.x + 0.004).max((2.0 * b.z + lens_len) / 2.0 + 0.01),
            }
        }
        // Action camera: a rounded cube with a lens on its front.
        _ => {
            let s = u(rng, 0.02, 0.03);
            let b = Vector3::new(s * u(rng, 1.1, 1.4), s, s * u(rng, 0.6, 0.8));
            let lens_r = s * u(rng, 0.45, 0.6);
            Shape {
                sdf: Box::new(move |p| {
                    let body = rounded_box(p, &b, 0.004);
                    let lens = rounded_cylinder(
                        &Vector3::new(p.x - b.x * 0.35, p.z - b.z + 0.001, p.y - b.y * 0.2),
                        lens_r,
                        0.012,
                        0.002,
                    );
                    body.min(lens)
                }),
                centre: Vector3::new(0.0, 0.0, 0.006),
                half: b.x + 0.006,
            }
        }
    }
}

/// The point at the middle of a shape's bounds, for tests.
#[cfg(test)]
fn bounds_centre(mesh: &TriangleMesh) -> Option<nalgebra::Point3<f64>> {
    mesh.bounds().map(|(lo, hi)| nalgebra::center(&lo, &hi))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_evaluation_shape_meshes_closed_at_a_plausible_size() {
        for family in ShapeFamily::ALL {
            for i in 0..EVAL_SHAPES_PER_CATEGORY {
                let mesh = eval_shape(family, i).unwrap_or_else(|| panic!("{family} {i}"));
                let (lo, hi) = mesh.bounds().expect("bounds");
                let side = (hi - lo).max();
                // A laptop opened 150° is half a metre long.
                assert!((0.04..0.5).contains(&side), "{family} {i}: {side} m");
                assert!(mesh.is_watertight(), "{family} {i} is not closed");
                let c = bounds_centre(&mesh).expect("centre");
                assert!(c.coords.norm() < 1e-9, "{family} {i} not centred");
            }
        }
    }

    #[test]
    fn cups_without_a_handle_are_the_symmetric_mugs() {
        for index in 0..EVAL_SHAPES_PER_CATEGORY {
            let mesh = eval_shape(ShapeFamily::Mug, index).expect("mug");
            let (lo, hi) = mesh.bounds().expect("bounds");
            let (x, z) = (hi.x - lo.x, hi.z - lo.z);
            // A handle makes the mug wider along x than along z; a cup's two extents agree to a cell.
            let round = (x - z).abs() < 0.004;
            assert_eq!(
                eval_shape_symmetric_about_y(ShapeFamily::Mug, index),
                round,
                "mug {index}: x {x:.3} m, z {z:.3} m"
            );
        }
        assert!(!eval_shape_symmetric_about_y(ShapeFamily::Laptop, 0));
    }

    #[test]
    fn mug_handles_point_to_plus_x_and_laptop_lids_rise_at_minus_z() {
        // Mug 1 has a handle: the mesh is wider along x than along z, and the cup's axis (the vertex at the
        // lowest y, on the floor's centre) lies at −x of the centre of the bounds.
        let mug = eval_shape(ShapeFamily::Mug, 1).expect("mug");
        let (lo, hi) = mug.bounds().expect("bounds");
        assert!(hi.x - lo.x > hi.z - lo.z + 0.01, "{lo:?} {hi:?}");
        let floor: Vec<f64> = mug
            .vertices
            .iter()
            .filter(|v| v.y < lo.y + 1e-3)
            .map(|v| v.x)
            .collect();
        let axis_x = floor.iter().sum::<f64>() / floor.len() as f64;
        assert!(axis_x < -0.005, "cup axis at x = {axis_x}");
        // Opened past 90° (indices 4..), a laptop's highest point lies behind its centre.
        for i in 4..EVAL_SHAPES_PER_CATEGORY {
            let laptop = eval_shape(ShapeFamily::Laptop, i).expect("laptop");
            let top = laptop
                .vertices
                .iter()
                .max_by(|a, b| a.y.total_cmp(&b.y))
                .expect("vertices");
            assert!(top.z < 0.0, "laptop {i}: top at {top:?}");
        }
    }
}
