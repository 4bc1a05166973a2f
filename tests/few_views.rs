//! Few views from far apart, the multi-view protocol's kind of input: one held-out object seen from 2 or 3
//! sides at 0.3 m. The views share no surface, so association must come from the projection of the track
//! into the next view (or from the recording's track ids), and the sequence must map to one object.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::path::Path;

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use sdfest::io::{MemorySource, MissingPose, Sequence};
use sdfest::map::{MapSettings, NoProgress, map_sequence};
use sdfest::shape::registry::ModelRegistry;
use sdfest::synth::ShapeFamily;
use sdfest::synth::dataset::{HELD_OUT_OFFSET, procedural_shape};
use sdfest::synth::multiview::{CAMERA_DISTANCE_M, render_views_from};

/// The object must come out within this of its true position (the origin), metres.
const MAX_POSITION_M: f64 = 0.02;

/// Cameras on a circle around the origin at `elevation_deg` above the horizon, evenly spaced in azimuth,
/// each looking at the origin (OpenCV optical: z forward, y down).
fn cameras_around(n: usize, elevation_deg: f64) -> Vec<Isometry3<f64>> {
    let up = Vector3::y();
    (0..n)
        .map(|k| {
            let azimuth = k as f64 * std::f64::consts::TAU / n as f64;
            let e = elevation_deg.to_radians();
            let eye = Point3::new(e.cos() * azimuth.sin(), e.sin(), e.cos() * azimuth.cos())
                * CAMERA_DISTANCE_M;
            let z = (-eye.coords).normalize();
            let x = z.cross(&up).normalize();
            let y = z.cross(&x);
            let rotation = Rotation3::from_basis_unchecked(&[x, y, z]);
            Isometry3::from_parts(
                Translation3::from(eye.coords),
                UnitQuaternion::from_rotation_matrix(&rotation),
            )
        })
        .collect()
}

fn map_views(family: ShapeFamily, category: &str, n: usize, with_ids: bool) -> Vec<[f64; 3]> {
    let mesh = procedural_shape(family, 0, HELD_OUT_OFFSET);
    let mut frames = render_views_from(&mesh, category, &cameras_around(n, 20.0)).unwrap();
    if with_ids {
        for f in &mut frames {
            for i in &mut f.masks.as_mut().unwrap().instances {
                i.track_id = Some(7);
            }
        }
    }
    let sequence = Sequence::from_source(
        Box::new(MemorySource::new("few views", frames)),
        MissingPose::Skip,
    )
    .unwrap();
    let registry = ModelRegistry::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("models"));
    let result = map_sequence(&sequence, &registry, &MapSettings::default(), &NoProgress).unwrap();
    result
        .objects
        .iter()
        .map(|o| {
            assert_eq!(o.category, category);
            let t = o.fit.state.world_from_object.isometry.translation.vector;
            [t.x, t.y, t.z]
        })
        .collect()
}

fn assert_one_object_at_origin(positions: &[[f64; 3]]) {
    assert_eq!(positions.len(), 1, "objects at {positions:?}");
    let p = Vector3::from(positions[0]);
    assert!(p.norm() < MAX_POSITION_M, "object at {p:?}");
}

#[test]
fn two_views_from_opposite_sides_map_to_one_object() {
    assert_one_object_at_origin(&map_views(ShapeFamily::Bottle, "bottle", 2, false));
}

#[test]
fn three_views_around_map_to_one_object() {
    assert_one_object_at_origin(&map_views(ShapeFamily::Mug, "mug", 3, false));
}

#[test]
fn recorded_track_ids_associate_without_geometry() {
    assert_one_object_at_origin(&map_views(ShapeFamily::Bottle, "bottle", 2, true));
}
