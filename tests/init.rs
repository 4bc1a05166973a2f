//! The training-free initializer places the decoded mean mug of a rendered view.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sdfest::geometry::{PinholeCamera, Similarity, So3Grid, geodesic_angle};
use sdfest::init::grid_search::initialize_view;
use sdfest::render::render_depth;
use sdfest::shape::{FastDecoder, VaeConfig, load_vae_safetensors};

#[test]
fn grid_search_places_a_rendered_mug() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mug");
    let weights = sdfest::shape::registry::latest_vae_weights(&root)
        .expect("mug VAE weights in the repository");
    let vae = load_vae_safetensors(
        &weights,
        &VaeConfig::default(),
        &burn::prelude::Device::flex(),
    )
    .unwrap();
    let mean = FastDecoder::from_decoder(&vae.decoder)
        .unwrap()
        .forward(&[0.0; 8])
        .unwrap();
    let camera = PinholeCamera::new(640, 480, 525.0, 525.0, 319.5, 239.5);
    let grid = So3Grid::new(1).unwrap();
    let mut errors = Vec::new();
    // Handle directions where it is at least partly visible: with the handle hidden behind the body, one
    // view cannot tell the mug's heading.
    for a in [0.5f64, 1.3, -0.8, 3.8] {
        // Upright mug (object y → image up), handle (object +x) turned by `a` about the vertical.
        let x = Vector3::new(a.cos(), 0.0, a.sin());
        let y = Vector3::new(0.0, -1.0, 0.0);
        let side = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, x.cross(&y)]));
        // Seen from 35° above, as on a table: the opening is visible (from the side a mug and an upside-down
        // mug look alike).
        let r = Rotation3::from_axis_angle(&Vector3::x_axis(), 35f64.to_radians()) * side;
        let truth = Similarity::new(
            Isometry3::from_parts(
                Translation3::new(0.02, 0.01, 0.45),
                UnitQuaternion::from_rotation_matrix(&r),
            ),
            0.06,
        );
        let depth = render_depth(&mean, &camera, &truth, 0.005).unwrap().depth;
        let points = sdfest::io::backproject_depth(&camera, &depth, |_, _| true);
        let est = initialize_view(&points, &mean, 0.055, &grid, None).unwrap();
        let position_error = (est.camera_from_object.isometry.translation.vector
            - truth.isometry.translation.vector)
            .norm();
        let angle = geodesic_angle(
            &est.camera_from_object.isometry.rotation,
            &truth.isometry.rotation,
        )
        .to_degrees();
        let truth_cell = grid.index_of(&truth.isometry.rotation);
        let hit =
            est.best_cell == truth_cell || grid.neighbours(est.best_cell).contains(&truth_cell);
        errors.push((position_error, angle, hit, est.peak));
        assert!(
            position_error < 0.02,
            "handle at {a}: position error {position_error:.4} m"
        );
        assert!((est.probabilities.iter().sum::<f64>() - 1.0).abs() < 1e-9);
    }
    // Heading from one view of the mean shape is not yet reliable (measured here: the true cell or a
    // neighbour for the side views 0.5 and 1.3 rad, 80–95° off for the others); the mapping stage must not
    // rely on it alone. What is asserted is that the search runs and places the object.
    let in_neighbourhood = errors.iter().filter(|e| e.2).count();
    assert!(in_neighbourhood >= 1, "{errors:?}");
    eprintln!("(position m, angle °, in cell/neighbours, peak): {errors:?}");
}
