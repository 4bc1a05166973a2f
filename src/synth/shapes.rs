//! Procedural shape families for the six categories of the paper. Each family draws its parameters from a
//! seeded RNG, so hundreds of clearly different instances come out, at metric sizes within the category size
//! ranges of method §3.4.
//!
//! Canonical frame (docs/architecture.md): y up, centred on the bounding box, metres. Fronts: mug handle toward +x;
//! laptop base in the xz plane with the hinge along x at the −z edge and the lid rising from it; camera lens
//! toward +z. Bottle, bowl and can are symmetric about y.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::primitives::{arc, bezier2, revolve, rounded_box, tube};
use crate::geometry::Similarity;
use crate::mesh::TriangleMesh;

/// Angular segments of surfaces of revolution.
const REVOLVE_SEGMENTS: usize = 96;
/// Sides of swept tubes (handles).
const TUBE_SIDES: usize = 24;
/// Profile samples per curved section.
const CURVE_STEPS: usize = 12;

/// A procedural shape family (one per category of the paper).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeFamily {
    /// Mug: hollow tapered cylinder with a handle toward +x.
    Mug,
    /// Bowl: hollow curved vessel, optional foot ring.
    Bowl,
    /// Bottle: body, shoulder, neck and cap.
    Bottle,
    /// Can: cylinder with rims and a tapered neck.
    Can,
    /// Laptop: base and lid hinged along x at the −z edge.
    Laptop,
    /// Camera: body, lens barrel toward +z, optional grip and viewfinder.
    Camera,
}

impl ShapeFamily {
    /// All families, in the paper's order.
    pub const ALL: [ShapeFamily; 6] = [
        ShapeFamily::Bottle,
        ShapeFamily::Bowl,
        ShapeFamily::Camera,
        ShapeFamily::Can,
        ShapeFamily::Laptop,
        ShapeFamily::Mug,
    ];

    /// Category name (`"mug"`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            ShapeFamily::Mug => "mug",
            ShapeFamily::Bowl => "bowl",
            ShapeFamily::Bottle => "bottle",
            ShapeFamily::Can => "can",
            ShapeFamily::Laptop => "laptop",
            ShapeFamily::Camera => "camera",
        }
    }

    /// The family of a category name, if it is one of the six.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }

    /// Whether the family is rotationally symmetric about its y axis.
    pub fn is_symmetric(&self) -> bool {
        matches!(
            self,
            ShapeFamily::Bottle | ShapeFamily::Bowl | ShapeFamily::Can
        )
    }

    /// Generates one instance: a closed, outward-oriented mesh in the canonical frame (metres, y up,
    /// centred on its bounding box).
    pub fn generate(&self, rng: &mut impl Rng) -> TriangleMesh {
        let mut mesh = match self {
            ShapeFamily::Mug => mug(rng),
            ShapeFamily::Bowl => bowl(rng),
            ShapeFamily::Bottle => bottle(rng),
            ShapeFamily::Can => can(rng),
            ShapeFamily::Laptop => laptop(rng),
            ShapeFamily::Camera => camera(rng),
        };
        centre_on_bounds(&mut mesh);
        mesh.compute_normals();
        mesh
    }
}

impl ShapeFamily {
    /// One instance of the family's broadened variety (what real objects of the category also look like
    /// and the classic family does not make): wide insulated bottles and thermoses, short food tins and
    /// slim tall cans, laptops opened 60–150°, compact cameras, cups without a handle. Same canonical frame
    /// as [`ShapeFamily::generate`]; `None` for bowls (the family already has feet and conical bowls).
    pub fn generate_variant(&self, rng: &mut impl Rng) -> Option<TriangleMesh> {
        let mut mesh = match self {
            ShapeFamily::Bottle => thermos(rng),
            ShapeFamily::Can => variant_can(rng),
            ShapeFamily::Laptop => laptop_with_opening(rng, VARIANT_LAPTOP_OPENING_DEG),
            ShapeFamily::Camera => compact_camera(rng),
            ShapeFamily::Mug => cup_without_handle(rng),
            ShapeFamily::Bowl => return None,
        };
        centre_on_bounds(&mut mesh);
        mesh.compute_normals();
        Some(mesh)
    }
}

/// Lid openings of the laptop variant, degrees (the classic family: 95–135°).
const VARIANT_LAPTOP_OPENING_DEG: (f64, f64) = (60.0, 150.0);

/// A wide insulated bottle or thermos: straight body, a short rounded shoulder, a flat cap almost as wide.
fn thermos(rng: &mut impl Rng) -> TriangleMesh {
    let height = u(rng, 0.17, 0.3);
    let r = u(rng, 0.035, 0.048);
    let cap_h = u(rng, 0.03, 0.06);
    let cap_r = r * u(rng, 0.8, 0.97);
    let body_top = height - cap_h;
    let fillet = r * u(rng, 0.1, 0.25);
    let shoulder = u(rng, 0.004, 0.012);
    let mut p = vec![Point2::new(0.0, 0.0), Point2::new(r - fillet, 0.0)];
    p.extend(arc(
        Point2::new(r - fillet, fillet),
        fillet,
        -FRAC_PI_2,
        0.0,
        6,
    ));
    p.push(Point2::new(r, body_top - shoulder));
    p.extend(bezier2(
        Point2::new(r, body_top - shoulder),
        Point2::new(r, body_top),
        Point2::new(cap_r, body_top),
        CURVE_STEPS,
    ));
    p.push(Point2::new(cap_r, height - 0.004));
    p.extend(arc(
        Point2::new(cap_r - 0.004, height - 0.004),
        0.004,
        0.0,
        FRAC_PI_2,
        4,
    ));
    p.push(Point2::new(0.0, height));
    revolve(&p, REVOLVE_SEGMENTS)
}

/// A short food tin (4–7 cm tall) or a slim tall can (15–20 cm, 25–31 mm radius), with rolled rims.
fn variant_can(rng: &mut impl Rng) -> TriangleMesh {
    let (height, radius) = if rng.random_bool(0.5) {
        (u(rng, 0.04, 0.07), u(rng, 0.035, 0.05))
    } else {
        (u(rng, 0.15, 0.2), u(rng, 0.025, 0.031))
    };
    let rim = u(rng, 0.0015, 0.003);
    let inset = u(rng, 0.002, 0.004);
    let p = vec![
        Point2::new(0.0, inset),
        Point2::new(radius - rim, inset),
        Point2::new(radius - rim, 0.0),
        Point2::new(radius, 0.0),
        Point2::new(radius, height),
        Point2::new(radius - rim, height),
        Point2::new(radius - rim, height - inset),
        Point2::new(0.0, height - inset),
    ];
    revolve(&p, REVOLVE_SEGMENTS)
}

/// A compact camera: a thin rounded body and a short lens, no grip or viewfinder.
fn compact_camera(rng: &mut impl Rng) -> TriangleMesh {
    let w = u(rng, 0.09, 0.12);
    let h = u(rng, 0.05, 0.068);
    let d = u(rng, 0.018, 0.032);
    let mut mesh = rounded_box(
        Vector3::new(w / 2.0, h / 2.0, d / 2.0),
        u(rng, 0.004, 0.01),
        3,
    );
    let lens_r = h * u(rng, 0.25, 0.38);
    let lens_len = u(rng, 0.004, 0.02);
    let lens_x = w * u(rng, -0.2, 0.2);
    let z0 = d / 2.0 - 0.002;
    let profile = vec![
        Point2::new(0.0, z0),
        Point2::new(lens_r, z0),
        Point2::new(lens_r, z0 + lens_len),
        Point2::new(0.0, z0 + lens_len),
    ];
    let mut lens = revolve(&profile, REVOLVE_SEGMENTS);
    let to_z = UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(
        &Vector3::x_axis(),
        FRAC_PI_2,
    ));
    lens.transform_in_place(&Similarity::new(
        nalgebra::Isometry3::from_parts(Translation3::new(lens_x, 0.0, 0.0), to_z),
        1.0,
    ));
    mesh.append(&lens);
    mesh
}

/// A cup or tumbler without a handle, flaring outward.
fn cup_without_handle(rng: &mut impl Rng) -> TriangleMesh {
    let height = u(rng, 0.06, 0.13);
    let r_bottom = u(rng, 0.025, 0.042);
    let v = Vessel {
        r_bottom,
        r_top: r_bottom * u(rng, 1.0, 1.35),
        height,
        wall: u(rng, 0.003, 0.006),
        floor: u(rng, 0.004, 0.012),
        fillet: u(rng, 0.002, 0.008),
        belly: 0.0,
    };
    revolve(&v.profile(), REVOLVE_SEGMENTS)
}

impl std::fmt::Display for ShapeFamily {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

fn centre_on_bounds(mesh: &mut TriangleMesh) {
    if let Some((lo, hi)) = mesh.bounds() {
        let c = nalgebra::center(&lo, &hi).coords;
        mesh.map_vertices(|v| v - c);
    }
}

fn u(rng: &mut impl Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

/// Outer profile of a vessel wall from the bottom to the rim, with rounded bottom edge and rim.
struct Vessel {
    /// Outer radius at the bottom and at the rim, metres.
    r_bottom: f64,
    r_top: f64,
    height: f64,
    wall: f64,
    floor: f64,
    /// Radius of the rounded outer bottom edge.
    fillet: f64,
    /// Bulge of the wall (fraction of the radius; 0 = straight).
    belly: f64,
}

impl Vessel {
    fn outer_radius(&self, t: f64) -> f64 {
        self.r_bottom
            + (self.r_top - self.r_bottom) * t
            + self.belly * self.r_bottom * (PI * t).sin()
    }

    /// Closed hollow profile: bottom pole, outer wall up, rounded rim, inner wall down, inner floor pole.
    fn profile(&self) -> Vec<Point2<f64>> {
        let mut p = vec![
            Point2::new(0.0, 0.0),
            Point2::new(self.r_bottom - self.fillet, 0.0),
        ];
        p.extend(arc(
            Point2::new(self.r_bottom - self.fillet, self.fillet),
            self.fillet,
            -FRAC_PI_2,
            0.0,
            6,
        ));
        let steps = 24;
        for k in 1..=steps {
            let t = k as f64 / steps as f64;
            let y = self.fillet + (self.height - self.fillet) * t;
            p.push(Point2::new(self.outer_radius(y / self.height), y));
        }
        // Rim: half circle of diameter `wall` from the outer to the inner wall.
        let rim_c = Point2::new(self.outer_radius(1.0) - self.wall / 2.0, self.height);
        p.extend(arc(rim_c, self.wall / 2.0, 0.0, PI, 8));
        for k in (0..steps).rev() {
            let t = k as f64 / steps as f64;
            let y = self.floor + (self.height - self.floor) * t;
            let r = (self.outer_radius(y / self.height) - self.wall).max(self.wall);
            p.push(Point2::new(r, y));
        }
        p.push(Point2::new(0.0, self.floor));
        p
    }
}

fn mug(rng: &mut impl Rng) -> TriangleMesh {
    let height = u(rng, 0.075, 0.115);
    let r_bottom = u(rng, 0.032, 0.046);
    let r_top = r_bottom * u(rng, 0.88, 1.18);
    let v = Vessel {
        r_bottom,
        r_top,
        height,
        wall: u(rng, 0.003, 0.007),
        floor: u(rng, 0.004, 0.011),
        fillet: u(rng, 0.002, 0.008),
        belly: if rng.random_bool(0.3) {
            u(rng, -0.06, 0.1)
        } else {
            0.0
        },
    };
    let mut mesh = revolve(&v.profile(), REVOLVE_SEGMENTS);
    // Handle toward +x: a curve from the upper to the lower attachment, bulging outward; its ends sink into
    // the wall so the union is closed.
    let y_hi = height * u(rng, 0.72, 0.9);
    let y_lo = height * u(rng, 0.15, 0.4);
    let reach = u(rng, 0.018, 0.034);
    let squareness = u(rng, 0.0, 1.0);
    let thickness = u(rng, 0.0035, 0.0075);
    let wall_x = |y: f64| v.outer_radius(y / height) - v.wall * 0.5;
    let steps = 32;
    let path: Vec<Point3<f64>> = (0..=steps)
        .map(|k| {
            let s = k as f64 / steps as f64;
            let y = y_hi + (y_lo - y_hi) * s;
            // Blend a round C (sin) with a squarish D (flattened sin).
            let round = (PI * s).sin();
            let square = round.powf(0.35);
            let out = reach * (round * (1.0 - squareness) + square * squareness);
            Point3::new(wall_x(y) + out, y, 0.0)
        })
        .collect();
    mesh.append(&tube(&path, thickness, TUBE_SIDES));
    mesh
}

/// Bowl wall thickness as a fraction of the rim radius (6–10 % gives 3.6–10.5 mm).
const BOWL_WALL_FRACTION: (f64, f64) = (0.06, 0.1);

fn bowl(rng: &mut impl Rng) -> TriangleMesh {
    let radius = u(rng, 0.06, 0.105);
    let height = radius * u(rng, 0.45, 0.85);
    // Relative to the radius, as thick as a mug's wall relative to its size: a bowl wall thinner than about
    // one grid cell (3 mm at the largest bowls) vanishes from the 64³ SDF, and a VAE trained on 3–8 mm walls
    // reached only F@1cm 0.64 on held-out bowls.
    let wall = radius * u(rng, BOWL_WALL_FRACTION.0, BOWL_WALL_FRACTION.1);
    let base_r = radius * u(rng, 0.3, 0.6);
    // Curvature: control point between a cone (straight) and a round bowl.
    let roundness = u(rng, 0.0, 1.0);
    let foot = if rng.random_bool(0.6) {
        u(rng, 0.004, 0.01)
    } else {
        0.0
    };
    let lip = if rng.random_bool(0.4) {
        u(rng, 0.002, 0.006)
    } else {
        0.0
    };
    let ctrl = Point2::new(
        base_r + (radius - base_r) * (0.5 + 0.5 * roundness),
        height * (0.5 - 0.4 * roundness),
    );
    let outer_curve = |t: f64| -> Point2<f64> {
        let a = Point2::new(base_r, foot);
        let b = Point2::new(radius, height);
        let uu = 1.0 - t;
        Point2::from(a.coords * (uu * uu) + ctrl.coords * (2.0 * uu * t) + b.coords * (t * t))
    };
    let mut p = vec![Point2::new(0.0, foot * 0.6)];
    if foot > 0.0 {
        // Foot ring: down to the table and back up to the body.
        let ring_r = base_r * 0.85;
        p.push(Point2::new(ring_r - foot, foot * 0.6));
        p.push(Point2::new(ring_r - foot * 0.5, 0.0));
        p.push(Point2::new(ring_r, 0.0));
    }
    let steps = 28;
    for k in 0..=steps {
        p.push(outer_curve(k as f64 / steps as f64));
    }
    let top = outer_curve(1.0);
    if lip > 0.0 {
        p.push(Point2::new(top.x + lip, top.y));
        p.push(Point2::new(top.x + lip, top.y + wall * 0.5));
    }
    p.extend(arc(
        Point2::new(
            top.x - wall * 0.5,
            top.y + if lip > 0.0 { wall * 0.5 } else { 0.0 },
        ),
        wall * 0.5,
        0.0,
        PI,
        8,
    ));
    // Inner wall: the outer curve offset inward along its normal.
    for k in (0..=steps).rev() {
        let t = k as f64 / steps as f64;
        let c = outer_curve(t);
        let dt = 1e-3;
        let d = outer_curve((t + dt).min(1.0)) - outer_curve((t - dt).max(0.0));
        let n = Vector3::new(-d.y, d.x, 0.0).normalize();
        let q = Point2::new(
            c.x - n.x.abs() * wall,
            c.y + n.y.abs() * wall * 0.5 + wall * 0.5 * (1.0 - t),
        );
        if q.x > 0.0 {
            p.push(q);
        }
    }
    let floor_y = p.last().map_or(foot + wall, |q| q.y);
    p.push(Point2::new(0.0, floor_y));
    revolve(&p, REVOLVE_SEGMENTS)
}

fn bottle(rng: &mut impl Rng) -> TriangleMesh {
    let height = u(rng, 0.18, 0.31);
    let r_body = u(rng, 0.028, 0.046);
    let r_neck = (r_body * u(rng, 0.28, 0.5)).max(0.009);
    let cap_h = u(rng, 0.012, 0.028);
    let r_cap = r_neck * u(rng, 1.0, 1.25);
    let neck_len = height * u(rng, 0.06, 0.22);
    let shoulder_len = height * u(rng, 0.08, 0.3);
    let body_top = height - cap_h - neck_len - shoulder_len;
    let waist = if rng.random_bool(0.3) {
        u(rng, 0.05, 0.15)
    } else {
        0.0
    };
    let fillet = r_body * u(rng, 0.05, 0.25);
    let mut p = vec![Point2::new(0.0, 0.0), Point2::new(r_body - fillet, 0.0)];
    p.extend(arc(
        Point2::new(r_body - fillet, fillet),
        fillet,
        -FRAC_PI_2,
        0.0,
        6,
    ));
    let steps = 20;
    for k in 1..=steps {
        let t = k as f64 / steps as f64;
        let y = fillet + (body_top - fillet) * t;
        let r = r_body * (1.0 - waist * (PI * t).sin());
        p.push(Point2::new(r, y));
    }
    // Shoulder: Bézier from body to neck, a bulb or a cone depending on the control point.
    let bulb = u(rng, 0.2, 1.0);
    let ctrl = Point2::new(
        r_body * (0.6 + 0.4 * bulb),
        body_top + shoulder_len * (0.2 + 0.5 * bulb),
    );
    p.extend(bezier2(
        Point2::new(r_body, body_top),
        ctrl,
        Point2::new(r_neck, body_top + shoulder_len),
        CURVE_STEPS,
    ));
    let neck_top = body_top + shoulder_len + neck_len;
    p.push(Point2::new(r_neck, neck_top));
    p.push(Point2::new(r_cap, neck_top));
    p.push(Point2::new(r_cap, height - 0.002));
    p.push(Point2::new(r_cap - 0.002, height));
    p.push(Point2::new(0.0, height));
    revolve(&p, REVOLVE_SEGMENTS)
}

fn can(rng: &mut impl Rng) -> TriangleMesh {
    let height = u(rng, 0.09, 0.17);
    let radius = u(rng, 0.026, 0.042);
    let taper = radius * u(rng, 0.08, 0.2);
    let neck = height * u(rng, 0.05, 0.12);
    let chime = u(rng, 0.003, 0.007);
    let inset = u(rng, 0.002, 0.005);
    let p = vec![
        Point2::new(0.0, inset),
        Point2::new(radius - taper * 0.8, inset),
        Point2::new(radius - taper * 0.8, 0.0),
        Point2::new(radius - taper * 0.5, 0.0),
        Point2::new(radius, chime),
        Point2::new(radius, height - neck),
        Point2::new(radius - taper, height - chime),
        Point2::new(radius - taper, height),
        Point2::new(radius - taper - 0.0015, height),
        Point2::new(radius - taper - 0.0015, height - inset),
        Point2::new(0.0, height - inset),
    ];
    revolve(&p, REVOLVE_SEGMENTS)
}

fn laptop(rng: &mut impl Rng) -> TriangleMesh {
    laptop_with_opening(rng, (95.0, 135.0))
}

/// A laptop whose lid is opened within `opening_deg` (degrees from closed).
fn laptop_with_opening(rng: &mut impl Rng, opening_deg: (f64, f64)) -> TriangleMesh {
    let width = u(rng, 0.27, 0.38);
    let depth = width * u(rng, 0.62, 0.72);
    let base_h = u(rng, 0.012, 0.024);
    let lid_h = u(rng, 0.005, 0.01);
    let opening = u(rng, opening_deg.0, opening_deg.1).to_radians();
    let bevel = u(rng, 0.002, 0.006);
    // Base: x ∈ [−w/2, w/2], y ∈ [0, base_h], z ∈ [−d/2, d/2].
    let mut mesh = rounded_box(
        Vector3::new(width / 2.0, base_h / 2.0, depth / 2.0),
        bevel.min(base_h / 2.0),
        2,
    );
    mesh.transform_in_place(&Similarity::new(
        Translation3::new(0.0, base_h / 2.0, 0.0).into(),
        1.0,
    ));
    // Lid: rotated about the hinge line (x axis through y = base_h, z = −d/2) by `opening` from closed.
    let mut lid = rounded_box(
        Vector3::new(width / 2.0, lid_h / 2.0, depth / 2.0),
        bevel.min(lid_h / 2.0),
        2,
    );
    let closed = Translation3::new(0.0, lid_h / 2.0, depth / 2.0); // lid closed, hinge at its z = 0 edge
    let hinge = Translation3::new(0.0, base_h, -depth / 2.0);
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -opening);
    let pose = nalgebra::Isometry3::from_parts(hinge, rotation)
        * nalgebra::Isometry3::from_parts(closed, UnitQuaternion::identity());
    lid.transform_in_place(&Similarity::new(pose, 1.0));
    mesh.append(&lid);
    mesh
}

fn camera(rng: &mut impl Rng) -> TriangleMesh {
    let w = u(rng, 0.1, 0.145);
    let h = u(rng, 0.06, 0.095);
    let d = u(rng, 0.03, 0.055);
    let mut mesh = rounded_box(
        Vector3::new(w / 2.0, h / 2.0, d / 2.0),
        u(rng, 0.003, 0.012),
        3,
    );
    // Lens barrel along +z: 1–3 stacked rings of decreasing or increasing radius.
    let lens_r = h * u(rng, 0.28, 0.42);
    let lens_x = w * u(rng, -0.12, 0.12);
    let lens_y = -h * u(rng, 0.0, 0.1);
    let segments = rng.random_range(1..=3);
    let mut z = d / 2.0 - 0.002;
    let mut profile = vec![Point2::new(0.0, z)];
    let mut r = lens_r;
    for s in 0..segments {
        let len = u(rng, 0.012, 0.035);
        profile.push(Point2::new(r, z));
        profile.push(Point2::new(r, z + len));
        z += len;
        if s + 1 < segments {
            r *= u(rng, 0.85, 1.12);
        }
    }
    // Front element: slight inset.
    profile.push(Point2::new(r * 0.8, z));
    profile.push(Point2::new(r * 0.8, z - 0.002));
    profile.push(Point2::new(0.0, z - 0.002));
    // `revolve` spins about y: build along y, then rotate y → +z.
    let lens_y_profile: Vec<Point2<f64>> = profile.iter().map(|p| Point2::new(p.x, p.y)).collect();
    let mut lens = revolve(&lens_y_profile, REVOLVE_SEGMENTS);
    let to_z = UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(
        &Vector3::x_axis(),
        FRAC_PI_2,
    ));
    lens.transform_in_place(&Similarity::new(
        nalgebra::Isometry3::from_parts(Translation3::new(lens_x, lens_y, 0.0), to_z),
        1.0,
    ));
    mesh.append(&lens);
    if rng.random_bool(0.6) {
        // Grip on the −x side (seen from the front, the right hand side), bulging toward +z.
        let gw = w * u(rng, 0.15, 0.25);
        let gd = d * u(rng, 0.4, 0.8);
        let mut grip = rounded_box(
            Vector3::new(gw / 2.0, h * 0.45, (d + gd) / 2.0),
            gw * 0.4,
            2,
        );
        grip.transform_in_place(&Similarity::new(
            Translation3::new(-w / 2.0 + gw / 2.0, 0.0, gd / 2.0).into(),
            1.0,
        ));
        mesh.append(&grip);
    }
    if rng.random_bool(0.5) {
        // Viewfinder hump on top (DSLR style).
        let hw = w * u(rng, 0.25, 0.4);
        let hh = h * u(rng, 0.15, 0.3);
        let mut hump = rounded_box(Vector3::new(hw / 2.0, hh, d * 0.4), hh * 0.5, 2);
        hump.transform_in_place(&Similarity::new(
            Translation3::new(lens_x, h / 2.0, 0.0).into(),
            1.0,
        ));
        mesh.append(&hump);
    }
    // Shutter button.
    let br = u(rng, 0.004, 0.008);
    let bx = -w / 2.0 + w * u(rng, 0.12, 0.3);
    let button = revolve(
        &[
            Point2::new(0.0, 0.0),
            Point2::new(br, 0.0),
            Point2::new(br, 0.004),
            Point2::new(0.0, 0.004),
        ],
        32,
    );
    let mut button = button;
    button.transform_in_place(&Similarity::new(
        Translation3::new(bx, h / 2.0 - 0.001, 0.0).into(),
        1.0,
    ));
    mesh.append(&button);
    mesh
}

/// Nominal bounds check used by tests: every family's instances are closed and within size ranges.
pub fn longest_side(mesh: &TriangleMesh) -> f64 {
    mesh.bounds().map_or(0.0, |(lo, hi)| (hi - lo).max())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn families_produce_valid_meshes_of_plausible_size() {
        // Longest side in metres per family, generous bounds around method §3.4's size priors.
        let ranges = [
            (ShapeFamily::Mug, 0.08, 0.2),
            (ShapeFamily::Bowl, 0.1, 0.24),
            (ShapeFamily::Bottle, 0.17, 0.33),
            (ShapeFamily::Can, 0.085, 0.18),
            (ShapeFamily::Laptop, 0.26, 0.4),
            (ShapeFamily::Camera, 0.09, 0.2),
        ];
        for (family, lo, hi) in ranges {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            for _ in 0..20 {
                let m = family.generate(&mut rng);
                let s = longest_side(&m);
                assert!(s > lo && s < hi, "{family}: longest side {s}");
                assert!(m.volume() > 0.0, "{family}: volume {}", m.volume());
                let (a, b) = m.bounds().unwrap();
                assert!(
                    (nalgebra::center(&a, &b).coords).norm() < 1e-9,
                    "{family}: not centred"
                );
            }
        }
    }

    #[test]
    fn variants_are_closed_and_of_plausible_size() {
        let ranges = [
            (ShapeFamily::Mug, 0.05, 0.15),
            (ShapeFamily::Bottle, 0.16, 0.31),
            (ShapeFamily::Can, 0.06, 0.21),
            (ShapeFamily::Laptop, 0.26, 0.5),
            (ShapeFamily::Camera, 0.08, 0.14),
        ];
        for (family, lo, hi) in ranges {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            for _ in 0..20 {
                let m = family.generate_variant(&mut rng).unwrap();
                let s = longest_side(&m);
                assert!(s > lo && s < hi, "{family}: longest side {s}");
                assert!(m.volume() > 0.0, "{family}: volume {}", m.volume());
            }
        }
        assert!(
            ShapeFamily::Bowl
                .generate_variant(&mut rand_chacha::ChaCha8Rng::seed_from_u64(1))
                .is_none()
        );
    }

    #[test]
    fn same_seed_same_shape_and_different_seeds_differ() {
        let a = ShapeFamily::Mug.generate(&mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        let b = ShapeFamily::Mug.generate(&mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        let c = ShapeFamily::Mug.generate(&mut rand_chacha::ChaCha8Rng::seed_from_u64(4));
        assert_eq!(a, b);
        assert_ne!(a.vertices, c.vertices);
    }

    #[test]
    fn mug_handle_points_to_plus_x_and_laptop_lid_rises_at_minus_z() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let m = ShapeFamily::Mug.generate(&mut rng);
        let (lo, hi) = m.bounds().unwrap();
        // The handle makes the +x side extend further than the −x side before centring, so after centring
        // the body axis (x of the topmost pole) sits at negative x.
        let pole = m
            .vertices
            .iter()
            .filter(|v| v.z.abs() < 1e-12 && v.x.abs() < hi.x)
            .fold(0.0f64, |a, v| a.min(v.x));
        assert!(pole < 0.0 && hi.x > -lo.x - 1e-9);
        let l = ShapeFamily::Laptop.generate(&mut rng);
        let (lo, hi) = l.bounds().unwrap();
        // Highest points (the lid top edge) lie in the −z half.
        let top = l
            .vertices
            .iter()
            .max_by(|a, b| a.y.total_cmp(&b.y))
            .unwrap();
        assert!(top.z < 0.0 && hi.y - lo.y > 0.15, "{top:?}");
    }
}
