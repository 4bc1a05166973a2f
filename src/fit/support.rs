//! Support contact (our addition to method §5.2): an object resting on a known support plane may not cross
//! it, and its lowest point should touch it. The fit never sees an object's underside, so without this
//! term a shape can grow into the table (the sample's can: centre 14 mm low, scale 1.26) or float above it.
//!
//! Both terms sample the metric distance `s · (SDF − level)` to the object's surface on a square grid of
//! points on the plane under the object's cube, and on layers below it: every sample with a negative value
//! lies inside the object and below the table (penetration, a hinge), and the smallest value on the plane
//! itself is the gap between the object's lowest point and the table (contact, pulled to 0). The surface
//! is the level set of the exported mesh (`level`, e.g. iso 0.02 of method §5.4), so that the mesh a
//! simulator gets is the one that rests on the table.

use nalgebra::{Point3, Vector3};

use super::losses::accumulate_sdf_samples;
use crate::geometry::Similarity;
use crate::render::PoseGradient;
use crate::segment::Plane;
use crate::shape::SdfGrid;

/// Samples per side of the square grid on the plane (the grid spans the cube's circumscribed circle).
pub const SUPPORT_SAMPLES_PER_SIDE: usize = 24;
/// Layers of samples: the plane itself and the layers below it, one grid spacing apart.
pub const SUPPORT_LAYERS: usize = 3;

/// The support terms of one object at one state.
#[derive(Debug, Clone, PartialEq)]
pub struct SupportLoss {
    /// Mean depth below the plane of the samples inside the object, metres (0 when none is).
    pub penetration_m: f64,
    /// Smallest metric SDF on the plane: the gap from the object's lowest point to the plane (negative
    /// when the object crosses it), metres; `None` when no sample falls inside the grid.
    pub gap_m: Option<f64>,
    /// Gradient of `penetration_weight · penetration + contact_weight · |gap|` with respect to
    /// `world_from_object` (world frame).
    pub pose: PoseGradient,
}

/// How far above the plane the contact term still looks for the object's lowest point, in cube sides
/// (2 × scale): beyond it the object is too far off the plane to be pulled onto it.
pub const MAX_LIFT_CUBE_SIDES: f64 = 1.0;

/// Height above `plane` of the lowest corner of the cube of `world_from_object` (half side `scale`),
/// metres (negative: the cube reaches below the plane).
pub fn cube_bottom_height(plane: &Plane, world_from_object: &Similarity) -> f64 {
    let mut lowest = f64::INFINITY;
    for corner in 0..8 {
        let unit = Point3::new(
            if corner & 1 == 0 { -1.0 } else { 1.0 },
            if corner & 2 == 0 { -1.0 } else { 1.0 },
            if corner & 4 == 0 { -1.0 } else { 1.0 },
        );
        lowest = lowest.min(plane.distance(&world_from_object.transform_point(&unit)));
    }
    lowest
}

/// Sample points on the plane lifted by `lift` metres along its normal (first `SUPPORT_SAMPLES_PER_SIDE²`)
/// and on the layers below it, world frame, under the cube of `world_from_object` (half side `scale`).
pub fn support_samples(
    plane: &Plane,
    world_from_object: &Similarity,
    lift: f64,
) -> Vec<Point3<f64>> {
    let n = plane.normal;
    let centre = Point3::from(world_from_object.isometry.translation.vector);
    let foot = centre - n * (plane.distance(&centre) - lift);
    // Any unit vector not parallel to n gives the in-plane basis.
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = n.cross(&helper).normalize();
    let e2 = n.cross(&e1);
    let half = 3f64.sqrt() * world_from_object.scale;
    let spacing = 2.0 * half / SUPPORT_SAMPLES_PER_SIDE as f64;
    let mut points =
        Vec::with_capacity(SUPPORT_SAMPLES_PER_SIDE * SUPPORT_SAMPLES_PER_SIDE * SUPPORT_LAYERS);
    for layer in 0..SUPPORT_LAYERS {
        let down = -(layer as f64) * spacing;
        for i in 0..SUPPORT_SAMPLES_PER_SIDE {
            for j in 0..SUPPORT_SAMPLES_PER_SIDE {
                let a = -half + (i as f64 + 0.5) * spacing;
                let b = -half + (j as f64 + 0.5) * spacing;
                points.push(foot + e1 * a + e2 * b + n * down);
            }
        }
    }
    points
}

/// The support samples of one state and the metric distance `s · (SDF − level)` at each (`None`
/// outside the cube), with the lift of their grid above the plane, metres.
struct SupportSamples {
    points: Vec<Point3<f64>>,
    metric: Vec<Option<f64>>,
    lift: f64,
}

/// [`SupportSamples`] of the object at `world_from_object`; `None` when it is too far above the plane.
fn sample_support(
    sdf: &SdfGrid,
    world_from_object: &Similarity,
    plane: &Plane,
    level: f64,
) -> Option<SupportSamples> {
    let s = world_from_object.scale;
    // A cube that ends above the plane has no sample on it: the contact then looks for the lowest point
    // on a layer just inside the cube's bottom and adds that layer's height (without this, a floating
    // object whose cube cleared the table was never pulled down, however far it floated).
    let cube_bottom = cube_bottom_height(plane, world_from_object);
    let spacing = 2.0 * 3f64.sqrt() * s / SUPPORT_SAMPLES_PER_SIDE as f64;
    let lift = if cube_bottom > 0.0 {
        cube_bottom + 0.5 * spacing
    } else {
        0.0
    };
    if lift > MAX_LIFT_CUBE_SIDES * 2.0 * s {
        return None;
    }
    let points = support_samples(plane, world_from_object, lift);
    // First the values (cheap: a few thousand trilinear lookups), to normalize the hinge and find the
    // lowest point.
    let metric: Vec<Option<f64>> = points
        .iter()
        .map(|p| {
            sdf.sample_inside(&world_from_object.inverse_transform_point(p))
                .map(|t| (t.value - level) * s)
        })
        .collect();
    Some(SupportSamples {
        points,
        metric,
        lift,
    })
}

/// The gap from the object's lowest point (its surface at `level`) to the plane, as [`support_loss`]
/// measures it, without the gradients, metres.
pub fn support_gap(
    sdf: &SdfGrid,
    world_from_object: &Similarity,
    plane: &Plane,
    level: f64,
) -> Option<f64> {
    let samples = sample_support(sdf, world_from_object, plane, level)?;
    let on_plane = SUPPORT_SAMPLES_PER_SIDE * SUPPORT_SAMPLES_PER_SIDE;
    samples.metric[..on_plane]
        .iter()
        .flatten()
        .copied()
        .min_by(f64::total_cmp)
        .map(|m| m + samples.lift)
}

/// The support terms and their gradient for the object's surface at `level` (normalized SDF units): the
/// hinge on samples inside the object is averaged over those samples (so its pull does not depend on how
/// many cross the plane), the contact term acts on the sample with the smallest value on the plane. Adds
/// `dL/dsdf` into `grad_sdf` (R³ values). The pose must be valid (the optimizer's is).
pub fn support_loss(
    sdf: &SdfGrid,
    world_from_object: &Similarity,
    plane: &Plane,
    level: f64,
    (penetration_weight, contact_weight): (f64, f64),
    grad_sdf: &mut [f32],
) -> SupportLoss {
    let Some(SupportSamples {
        points,
        metric,
        lift,
    }) = sample_support(sdf, world_from_object, plane, level)
    else {
        return SupportLoss {
            penetration_m: 0.0,
            gap_m: None,
            pose: PoseGradient::default(),
        };
    };
    let on_plane = SUPPORT_SAMPLES_PER_SIDE * SUPPORT_SAMPLES_PER_SIDE;
    // Samples on a lifted layer lie above the plane: inside the object there is no penetration.
    let penetrating = if lift > 0.0 {
        0
    } else {
        metric.iter().filter(|m| m.is_some_and(|m| m < 0.0)).count()
    };
    let lowest = metric[..on_plane]
        .iter()
        .enumerate()
        .filter_map(|(i, m)| m.map(|m| (i, m)))
        .min_by(|a, b| a.1.total_cmp(&b.1));
    let mut pose = PoseGradient::default();
    let mut penetration_m = 0.0;
    if penetrating > 0 && penetration_weight > 0.0 {
        let coef = penetration_weight / penetrating as f64;
        let inside: Vec<Point3<f64>> = points
            .iter()
            .zip(&metric)
            .filter(|(_, m)| m.is_some_and(|m| m < 0.0))
            .map(|(p, _)| *p)
            .collect();
        let samples = accumulate_sdf_samples(
            sdf,
            &inside,
            world_from_object,
            level,
            super::OutsidePoints::Ignored,
            |m| {
                if m < 0.0 { (-m, -coef) } else { (0.0, 0.0) }
            },
            grad_sdf,
        );
        penetration_m = samples.sum / penetrating as f64;
        pose.add_scaled(&samples.pose, 1.0);
    }
    if let Some((i, metric)) = lowest
        && contact_weight > 0.0
        && metric + lift != 0.0
    {
        let gap = metric + lift;
        let g = contact_weight * gap.signum();
        let samples = accumulate_sdf_samples(
            sdf,
            &points[i..=i],
            world_from_object,
            level,
            super::OutsidePoints::Ignored,
            |_| (0.0, g),
            grad_sdf,
        );
        pose.add_scaled(&samples.pose, 1.0);
    }
    SupportLoss {
        penetration_m,
        gap_m: lowest.map(|l| l.1 + lift),
        pose,
    }
}

/// Height above `plane` of the highest grid vertex inside the object's surface at `level` (normalized
/// SDF units) plus half a vertex spacing, metres: the object's top to the grid's resolution; `None` when
/// no vertex is inside.
pub fn top_height(
    sdf: &SdfGrid,
    world_from_object: &Similarity,
    plane: &Plane,
    level: f64,
) -> Option<f64> {
    let r = sdf.resolution();
    let step = 2.0 / (r as f64 - 1.0);
    let values = sdf.values();
    let mut top: Option<f64> = None;
    for ix in 0..r {
        for iy in 0..r {
            for iz in 0..r {
                if (values[(ix * r + iy) * r + iz] as f64) > level {
                    continue;
                }
                let p = Point3::new(
                    -1.0 + ix as f64 * step,
                    -1.0 + iy as f64 * step,
                    -1.0 + iz as f64 * step,
                );
                let h = plane.distance(&world_from_object.transform_point(&p));
                top = Some(top.map_or(h, |t: f64| t.max(h)));
            }
        }
    }
    // The surface lies on average half a vertex spacing beyond the highest vertex inside it.
    top.map(|t| t + 0.5 * step * world_from_object.scale)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    /// A sphere of normalized radius 0.5 as a 16³ grid.
    fn sphere() -> SdfGrid {
        SdfGrid::from_fn(16, |p| p.coords.norm() - 0.5)
    }

    fn pose(height: f64) -> Similarity {
        Similarity::new(
            Isometry3::from_parts(
                Translation3::new(0.0, height, 0.0),
                UnitQuaternion::identity(),
            ),
            0.1,
        )
    }

    fn table() -> Plane {
        Plane {
            normal: Vector3::y(),
            offset: 0.0,
        }
    }

    #[test]
    fn sinking_object_is_pushed_up_and_floating_one_pulled_down() {
        let sdf = sphere();
        // Sphere radius 0.05 m: centred 0.03 m above the table it sinks 2 cm; at 0.08 m it floats 3 cm.
        let mut grad = vec![0.0f32; sdf.values().len()];
        let sunk = support_loss(&sdf, &pose(0.03), &table(), 0.0, (1.0, 1.0), &mut grad);
        assert!(sunk.penetration_m > 0.002, "{sunk:?}");
        let gap = sunk.gap_m.expect("samples inside");
        assert!((gap + 0.02).abs() < 0.004, "{gap}");
        // Moving up lowers the loss: dL/dy < 0.
        assert!(sunk.pose.position.y < 0.0, "{:?}", sunk.pose.position);
        assert!(grad.iter().any(|g| *g != 0.0));

        let gap = floating_gap(&sdf, 0.08);
        assert!((gap - 0.03).abs() < 0.004, "{gap}");
    }

    /// The gap of `sdf` centred `height` above the table, which must float: no penetration, pulled down.
    fn floating_gap(sdf: &SdfGrid, height: f64) -> f64 {
        let mut grad = vec![0.0f32; sdf.values().len()];
        let floating = support_loss(sdf, &pose(height), &table(), 0.0, (1.0, 1.0), &mut grad);
        assert_eq!(floating.penetration_m, 0.0);
        assert!(
            floating.pose.position.y > 0.0,
            "{:?}",
            floating.pose.position
        );
        floating.gap_m.expect("samples inside the cube")
    }

    #[test]
    fn an_object_whose_cube_clears_the_plane_is_still_pulled_down() {
        let sdf = sphere();
        // Cube half side 0.1 m centred 0.15 m up: its bottom is 5 cm above the table, the sphere's 10 cm.
        let gap = floating_gap(&sdf, 0.15);
        assert!((gap - 0.10).abs() < 0.005, "{gap}");
    }

    #[test]
    fn the_top_is_found_to_the_grid_resolution() {
        // Sphere radius 0.05 m centred 0.05 m up: its top is 0.10 m above the table.
        let sdf = SdfGrid::from_fn(32, |p| p.coords.norm() - 0.5);
        let top = top_height(&sdf, &pose(0.05), &table(), 0.0).expect("inside vertices");
        assert!((top - 0.10).abs() < 0.004, "{top}");
        let empty = SdfGrid::from_fn(8, |_| 1.0);
        assert_eq!(top_height(&empty, &pose(0.05), &table(), 0.0), None);
    }

    #[test]
    fn far_above_the_plane_nothing_is_sampled() {
        let sdf = sphere();
        let mut grad = vec![0.0f32; sdf.values().len()];
        let high = support_loss(&sdf, &pose(1.0), &table(), 0.0, (1.0, 1.0), &mut grad);
        assert_eq!(high.gap_m, None);
        assert_eq!(high.pose, PoseGradient::default());
        assert!(grad.iter().all(|g| *g == 0.0));
    }
}
