//! Distractors: things that stand on a table and belong to none of the six categories — boxes, books,
//! cylinders too large or too small for a can or a bottle, thin panels, furniture legs and random
//! compositions of these. Clutter scenes (`synth scene --distractors N`) place them among the objects, so that
//! an objectness classifier has a "none" class to learn and the no-mask evaluation has false positives to
//! avoid.
//!
//! Meshes are in the object frame of the procedural shapes: y up, resting on y = 0, metres.

use nalgebra::{Point2, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::primitives::{revolve, rounded_box};
use crate::mesh::TriangleMesh;

/// Segments of a distractor cylinder's circumference.
const CYLINDER_SEGMENTS: usize = 24;
/// Edge radius of distractor boxes, metres.
const BOX_EDGE_RADIUS_M: f64 = 0.003;

/// What a distractor is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistractorKind {
    /// A box of 6–30 cm sides (packaging, a tissue box, a speaker).
    Box,
    /// A book lying flat.
    Book,
    /// A cylinder wider and taller than any can or bottle (a vase, a bin, a lamp base).
    LargeCylinder,
    /// A cylinder smaller than any can (a marker cap, a battery, a cork).
    SmallCylinder,
    /// A thin upright panel (a picture frame, a monitor, a plane fragment).
    Panel,
    /// A vertical pole (a chair or table leg, a lamp stand).
    Leg,
    /// Two or three of the above pieces joined.
    Composite,
}

impl DistractorKind {
    /// Every kind, in the order scenes cycle through them.
    pub const ALL: [DistractorKind; 7] = [
        DistractorKind::Box,
        DistractorKind::Book,
        DistractorKind::LargeCylinder,
        DistractorKind::SmallCylinder,
        DistractorKind::Panel,
        DistractorKind::Leg,
        DistractorKind::Composite,
    ];

    /// Lower-case name, as in `groundtruth.json`.
    pub fn name(&self) -> &'static str {
        match self {
            DistractorKind::Box => "box",
            DistractorKind::Book => "book",
            DistractorKind::LargeCylinder => "large_cylinder",
            DistractorKind::SmallCylinder => "small_cylinder",
            DistractorKind::Panel => "panel",
            DistractorKind::Leg => "leg",
            DistractorKind::Composite => "composite",
        }
    }
}

/// A solid cylinder of `radius` and `height` standing on y = 0.
fn cylinder(radius: f64, height: f64) -> TriangleMesh {
    revolve(
        &[
            Point2::new(0.0, 0.0),
            Point2::new(radius, 0.0),
            Point2::new(radius, height),
            Point2::new(0.0, height),
        ],
        CYLINDER_SEGMENTS,
    )
}

/// A box of half extents `half` standing on y = 0.
fn standing_box(half: Vector3<f64>) -> TriangleMesh {
    let r = BOX_EDGE_RADIUS_M.min(half.min() * 0.5);
    let mut m = rounded_box(half, r, 1);
    // The rounded box's lowest vertex, not -half.y, is what rests on the table.
    let lowest = m.vertices.iter().map(|v| v.y).fold(f64::INFINITY, f64::min);
    m.map_vertices(|v| v - Vector3::new(0.0, lowest, 0.0));
    m
}

fn append(into: &mut TriangleMesh, part: TriangleMesh, offset: Vector3<f64>) {
    let base = into.vertices.len() as u32;
    into.vertices
        .extend(part.vertices.iter().map(|v| v + offset));
    into.normals.extend(part.normals);
    into.triangles.extend(
        part.triangles
            .iter()
            .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
    );
}

/// One piece of a composite: a box or cylinder of 3–15 cm.
fn piece(rng: &mut impl Rng) -> TriangleMesh {
    if rng.random_bool(0.5) {
        standing_box(Vector3::new(
            rng.random_range(0.015..0.075),
            rng.random_range(0.015..0.075),
            rng.random_range(0.015..0.075),
        ))
    } else {
        cylinder(rng.random_range(0.01..0.06), rng.random_range(0.03..0.15))
    }
}

/// A random distractor of `kind` (object frame: y up, resting on y = 0, metres).
pub fn distractor_mesh(kind: DistractorKind, rng: &mut impl Rng) -> TriangleMesh {
    match kind {
        DistractorKind::Box => {
            // One side at least 15 cm, so that it is no camera-sized box.
            let mut half: Vector3<f64> = Vector3::new(
                rng.random_range(0.03..0.12),
                rng.random_range(0.03..0.12),
                rng.random_range(0.03..0.12),
            );
            let long = rng.random_range(0..3);
            half[long] = half[long].max(rng.random_range(0.075f64..0.15));
            standing_box(half)
        }
        DistractorKind::Book => standing_box(Vector3::new(
            rng.random_range(0.06..0.12),
            rng.random_range(0.008..0.025),
            rng.random_range(0.09..0.15),
        )),
        DistractorKind::LargeCylinder => {
            cylinder(rng.random_range(0.08..0.12), rng.random_range(0.25..0.45))
        }
        DistractorKind::SmallCylinder => cylinder(
            rng.random_range(0.006..0.016),
            rng.random_range(0.015..0.06),
        ),
        DistractorKind::Panel => standing_box(Vector3::new(
            rng.random_range(0.08..0.18),
            rng.random_range(0.08..0.2),
            rng.random_range(0.003..0.012),
        )),
        DistractorKind::Leg => cylinder(rng.random_range(0.01..0.025), rng.random_range(0.3..0.5)),
        DistractorKind::Composite => {
            let mut mesh = piece(rng);
            for _ in 0..rng.random_range(1..=2) {
                let (lo, hi) = mesh
                    .bounds()
                    .unwrap_or((nalgebra::Point3::origin(), nalgebra::Point3::origin()));
                // Beside or on top of what is there, touching it.
                let offset = if rng.random_bool(0.5) {
                    Vector3::new(
                        hi.x * rng.random_range(0.5..1.0),
                        0.0,
                        rng.random_range(lo.z..hi.z),
                    )
                } else {
                    Vector3::new(rng.random_range(lo.x..hi.x) * 0.5, hi.y, 0.0)
                };
                append(&mut mesh, piece(rng), offset);
            }
            mesh
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn every_kind_rests_on_the_table_within_its_size_range() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for kind in DistractorKind::ALL {
            for _ in 0..20 {
                let m = distractor_mesh(kind, &mut rng);
                let (lo, hi) = m.bounds().unwrap();
                assert!(lo.y.abs() < 1e-9, "{kind:?} rests on y = 0: {}", lo.y);
                let e = hi - lo;
                assert!(e.max() < 0.95 && e.min() > 0.005, "{kind:?}: {e:?}");
                match kind {
                    DistractorKind::LargeCylinder => assert!(e.x >= 0.16 && e.y >= 0.25),
                    DistractorKind::SmallCylinder => assert!(e.x <= 0.033 && e.y <= 0.06),
                    DistractorKind::Box => assert!(e.max() >= 0.15),
                    _ => {}
                }
            }
        }
    }
}
