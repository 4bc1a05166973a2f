//! Joint multi-view fit (method §5.2) on views rendered from the decoder's own shape: from a perturbed start,
//! the optimization must reduce the loss and move the pose and scale toward the truth.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::path::Path;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use sdfest::fit::optimize::{FitSettings, FitState, FitView, fit_object};
use sdfest::geometry::{PinholeCamera, Similarity};
use sdfest::render::render_depth;
use sdfest::shape::{FastDecoder, VaeConfig, load_vae_safetensors};

/// The mug VAE of this repository (the training checkpoint, or the shipped weights once trained).
fn mug_decoder() -> FastDecoder {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/mug");
    let path =
        sdfest::shape::registry::latest_vae_weights(&root).expect("models/mug has VAE weights");
    let vae =
        load_vae_safetensors(&path, &VaeConfig::default(), &burn::prelude::Device::flex()).unwrap();
    FastDecoder::from_decoder(&vae.decoder).unwrap()
}

fn look_at(eye: Point3<f64>, target: Point3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Views (320×240) of `sdf` placed at `truth`, rendered from cameras at the `angles` (radians) of a circle
/// of (radius, height) metres about the world z axis, each looking at `target`.
fn orbit_views(
    sdf: &sdfest::shape::SdfGrid,
    truth: &Similarity,
    angles: &[f64],
    target: Point3<f64>,
    (radius, height): (f64, f64),
) -> Vec<FitView> {
    let camera = PinholeCamera::new(320, 240, 262.5, 262.5, 159.5, 119.5);
    angles
        .iter()
        .map(|a| {
            let world_from_camera = look_at(
                Point3::new(radius * a.cos(), radius * a.sin(), height),
                target,
            );
            let camera_from_object = truth.premultiply(&world_from_camera.inverse());
            let depth = render_depth(sdf, &camera, &camera_from_object, 0.005)
                .unwrap()
                .depth;
            assert!(depth.valid_count() > 300, "the object must be visible");
            FitView::new(camera, &world_from_camera, depth)
        })
        .collect()
}

#[test]
fn multi_view_fit_recovers_a_perturbed_pose() {
    let decoder = mug_decoder();
    let latent = [0.0f32; 8];
    let sdf = decoder.forward(&latent).unwrap();
    let truth = Similarity::new(
        Isometry3::from_parts(
            Translation3::new(0.05, -0.02, 0.06),
            UnitQuaternion::from_euler_angles(1.4, 0.1, 0.7),
        ),
        0.07,
    );
    let views = orbit_views(
        &sdf,
        &truth,
        &[0.0, 1.2, 2.4],
        Point3::new(0.05, -0.02, 0.06),
        (0.5, 0.35),
    );
    let start = Similarity::new(
        Isometry3::from_parts(
            Translation3::from(
                truth.isometry.translation.vector + Vector3::new(0.012, -0.008, 0.006),
            ),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 5f64.to_radians())
                * truth.isometry.rotation,
        ),
        truth.scale * 1.06,
    );
    let initial = FitState::new(start, latent);
    let settings = FitSettings {
        iterations: 60,
        shape_optimization: false,
        ..Default::default()
    };
    let result = fit_object(&decoder, &views, &initial, &settings).unwrap();
    let err =
        |s: &Similarity| (s.isometry.translation.vector - truth.isometry.translation.vector).norm();
    let (e0, e1) = (err(&start), err(&result.state.world_from_object));
    assert!(e1 < 0.5 * e0, "position error {e0:.4} -> {e1:.4} m");
    let (s0, s1) = (
        (start.scale - truth.scale).abs(),
        (result.state.world_from_object.scale - truth.scale).abs(),
    );
    assert!(s1 < 0.5 * s0, "scale error {s0:.4} -> {s1:.4} m");
    let first = result.losses[0];
    let last = *result.losses.last().unwrap();
    assert!(last < 0.5 * first, "loss {first} -> {last}");
    for r in &result.residuals {
        assert!(r.inlier_fraction.unwrap() > 0.8, "{r:?}");
    }
    // With shape optimization on, the latent moves and the loss still goes down.
    let settings = FitSettings {
        iterations: 20,
        ..Default::default()
    };
    let result = fit_object(&decoder, &views, &initial, &settings).unwrap();
    assert!(result.losses.last().unwrap() < &result.losses[0]);
    assert!(result.state.latent.iter().any(|z| *z != 0.0));
    // The schedule's pose-only round: the latent stays while the pose moves, then moves again, with the
    // same optimizer.
    let mut optimizer =
        sdfest::fit::optimize::Optimizer::new(&decoder, &views, &initial, &settings).unwrap();
    optimizer.set_shape_optimization(false).unwrap();
    for _ in 0..5 {
        optimizer.step().unwrap();
    }
    let posed = optimizer.state();
    assert_eq!(posed.latent, latent);
    assert!(err(&posed.world_from_object) < err(&start));
    optimizer.set_shape_optimization(true).unwrap();
    for _ in 0..5 {
        optimizer.step().unwrap();
    }
    assert!(optimizer.state().latent.iter().any(|z| *z != 0.0));
    assert_eq!(optimizer.iterations(), 10);
}

/// The free-space hinge counts only rendered surface in front of an observed farther surface: not where
/// the depth is unknown, not behind an occluder, not within the margin; and its gradient shrinks a fit that
/// is too large.
#[test]
fn free_space_term_penalizes_surface_where_the_camera_saw_through() {
    use sdfest::fit::losses::{VOID_DEPTH_M, VOID_EXCESS_M};
    use sdfest::fit::{FREE_SPACE_MARGIN_M, free_space_loss};
    use sdfest::io::DepthImage;
    let decoder = mug_decoder();
    let sdf = decoder.forward(&[0.0f32; 8]).unwrap();
    let camera = PinholeCamera::new(160, 120, 131.25, 131.25, 79.5, 59.5);
    let world_from_camera = look_at(Point3::new(0.5, 0.0, 0.2), Point3::origin());
    let truth = Similarity::new(
        Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_euler_angles(1.5, 0.0, 0.3),
        ),
        0.07,
    );
    let camera_from_object = |s: &Similarity| s.premultiply(&world_from_camera.inverse());
    let observed = render_depth(&sdf, &camera, &camera_from_object(&truth), 0.005)
        .unwrap()
        .depth;
    // Free space: a background 0.3 m behind the object wherever the object is not observed.
    let background = |d: f32| if d > 0.0 { 0.0 } else { 0.85 };
    let free = DepthImage {
        data: observed.data.iter().map(|&d| background(d)).collect(),
        ..observed.clone()
    };
    let too_large = Similarity::new(truth.isometry, truth.scale * 1.2);
    let cfo = camera_from_object(&too_large);
    let rendering = render_depth(&sdf, &camera, &cfo, 0.005).unwrap();
    let n = observed.valid_count();
    let loss = free_space_loss(&rendering, &free, n, FREE_SPACE_MARGIN_M).unwrap();
    assert!(loss.violations > 20, "{} violations", loss.violations);
    assert!(loss.loss > 0.0);
    // Its gradient says: smaller.
    let grads = rendering
        .backward(&sdf, &camera, &cfo, &loss.grad_depth, &Default::default())
        .unwrap();
    assert!(grads.pose.scale > 0.0, "dL/ds = {}", grads.pose.scale);

    // The free-space depth with its background replaced by `fill`.
    let background_at = |fill: f32| DepthImage {
        data: free
            .data
            .iter()
            .map(|&d| if d > 0.0 { fill } else { 0.0 })
            .collect(),
        ..free.clone()
    };
    // Unknown depth, an occluder in front, or a surface within the margin: nothing.
    for fill in [0.0f32, 0.1] {
        let l = free_space_loss(&rendering, &background_at(fill), n, FREE_SPACE_MARGIN_M).unwrap();
        assert_eq!(l.violations, 0, "fill {fill}");
        assert!(l.grad_depth.iter().all(|g| *g == 0.0));
    }
    let near = DepthImage {
        data: rendering
            .depth
            .data
            .iter()
            .map(|&d| {
                if d > 0.0 {
                    d + 0.5 * FREE_SPACE_MARGIN_M as f32
                } else {
                    0.0
                }
            })
            .collect(),
        ..free.clone()
    };
    let l = free_space_loss(&rendering, &near, n, FREE_SPACE_MARGIN_M).unwrap();
    assert_eq!(l.violations, 0);
    // A void background (nothing came back, no instance there) is free however far: the same
    // violations, each adding the fixed excess, with the same gradient.
    let l = free_space_loss(
        &rendering,
        &background_at(VOID_DEPTH_M),
        n,
        FREE_SPACE_MARGIN_M,
    )
    .unwrap();
    assert_eq!(l.violations, loss.violations);
    assert!((l.loss - l.violations as f64 * VOID_EXCESS_M / n as f64).abs() < 1e-12);
    assert_eq!(l.grad_depth, loss.grad_depth);
    // The true pose has none at all.
    let at_truth = render_depth(&sdf, &camera, &camera_from_object(&truth), 0.005).unwrap();
    let l = free_space_loss(&at_truth, &free, n, FREE_SPACE_MARGIN_M).unwrap();
    assert!(
        l.violations * 20 < loss.violations,
        "{} at the truth",
        l.violations
    );
}

/// A shape taller than the latent's (the mug stretched by a log aspect of 0.15): the fit with the aspect
/// free moves it toward the truth (the latent alone, with the aspect held, explains these views about as
/// well: 0.0102 against 0.0113 m of summed residuals when measured, so that is not asserted).
#[test]
fn a_shape_taller_than_the_latent_is_fitted_by_its_aspect() {
    let decoder = mug_decoder();
    let latent = [0.0f32; 8];
    let true_aspect = 0.15;
    let sdf = sdfest::shape::aspect::stretch(&decoder.forward(&latent).unwrap(), true_aspect);
    let truth = Similarity::new(
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.06),
            UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.3),
        ),
        0.07,
    );
    let views = orbit_views(
        &sdf,
        &truth,
        &[0.0, 2.1, 4.2],
        Point3::new(0.0, 0.0, 0.06),
        (0.45, 0.3),
    );
    // The cube of the stretched truth is e^(a/2) larger than its geometric-mean scale: start at that mean.
    let start = Similarity::new(truth.isometry, truth.scale * (-0.5 * true_aspect).exp());
    let initial = FitState::new(start, latent);
    let fit = |lr_aspect: f64| {
        let settings = FitSettings {
            iterations: 60,
            lr_aspect,
            ..Default::default()
        };
        fit_object(&decoder, &views, &initial, &settings).unwrap()
    };
    let (free, held) = (fit(sdfest::fit::optimize::DEFAULT_LR_ASPECT), fit(0.0));
    assert_eq!(held.state.log_aspect, 0.0);
    assert!(
        free.state.log_aspect > 0.4 * true_aspect,
        "log aspect {} (truth {true_aspect})",
        free.state.log_aspect
    );
    assert!(
        free.losses.last().unwrap() < &free.losses[0],
        "loss {} -> {}",
        free.losses[0],
        free.losses.last().unwrap()
    );
}
