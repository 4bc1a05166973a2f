//! The fitting losses (method §5.2–5.3), their gradients (finite differences) and the multi-view chain rule.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use common::{spec_sdf, tangents};

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sdfest::fit::{
    INLIER_RELATIVE_DEPTH_ERROR, accumulate_sdf_loss, camera_from_object, depth_loss, inlier_count,
    pose_gradient_to_world, sdf_loss,
};
use sdfest::geometry::{PinholeCamera, Similarity};
use sdfest::io::DepthImage;
use sdfest::render::{PoseGradient, Rendering, render_depth};
use sdfest::shape::SdfGrid;

/// The method §4.3 test SDF (two spheres).
fn camera() -> PinholeCamera {
    PinholeCamera::new(640, 480, 320.0, 320.0, 319.5, 239.5)
}

/// A generic camera_from_object pose looking at the object from 0.6 m.
fn pose() -> Similarity {
    let q = UnitQuaternion::from_quaternion(Quaternion::new(0.3, 0.9, -0.2, 0.25));
    Similarity::new(
        Isometry3::from_parts(Translation3::new(0.02, 0.01, 0.6), q),
        0.1,
    )
}

fn render() -> Rendering {
    render_depth(&spec_sdf(), &camera(), &pose(), 0.005).unwrap()
}

#[test]
fn depth_loss_value_gradient_and_overlap() {
    let rendering = render();
    let hits = rendering.hits();
    assert!(hits.len() > 1000);
    let mut observed = DepthImage::zeros(640, 480);
    let mut expected_sum = 0.0;
    let mut expected_overlap = 0;
    for (i, h) in hits.iter().enumerate() {
        // Every third hit unobserved, the others off by ±(1..4) mm.
        if i % 3 == 0 {
            continue;
        }
        let offset = if i % 2 == 0 {
            0.001 * (i % 4 + 1) as f64
        } else {
            -0.002
        };
        let d = (h.depth + offset) as f32;
        observed.data[h.pixel as usize] = d;
        expected_sum += (h.depth - d as f64).abs();
        expected_overlap += 1;
    }
    // Observed pixels the rendering misses do not count.
    observed.data[0] = 1.0;
    let loss = depth_loss(&rendering, &observed).unwrap();
    assert_eq!(loss.overlap, expected_overlap);
    assert!((loss.loss - expected_sum / expected_overlap as f64).abs() < 1e-12);
    assert_eq!(loss.grad_depth.len(), hits.len());
    // Finite differences through the observation: dL/dD̂ = −dL/dD at each overlap pixel.
    for i in [1usize, 2, 4, 5, 3] {
        let mut plus = observed.clone();
        let mut minus = observed.clone();
        let pixel = hits[i].pixel as usize;
        let h = 1e-4f32;
        plus.data[pixel] += h;
        minus.data[pixel] -= h;
        let step = if observed.data[pixel] > 0.0 {
            (plus.data[pixel] - minus.data[pixel]) as f64
        } else {
            1.0
        };
        let fd = (depth_loss(&rendering, &plus).unwrap().loss
            - depth_loss(&rendering, &minus).unwrap().loss)
            / step;
        if observed.data[pixel] > 0.0 {
            assert!(
                (-fd - loss.grad_depth[i]).abs() < 1e-6 / expected_overlap as f64,
                "hit {i}: {fd}"
            );
            assert!((loss.grad_depth[i].abs() - 1.0 / expected_overlap as f64).abs() < 1e-15);
        } else {
            assert_eq!(loss.grad_depth[i], 0.0);
        }
    }
}

#[test]
fn depth_loss_without_overlap_is_zero_and_flagged() {
    let rendering = render();
    let loss = depth_loss(&rendering, &DepthImage::zeros(640, 480)).unwrap();
    assert_eq!((loss.loss, loss.overlap), (0.0, 0));
    assert!(loss.grad_depth.iter().all(|&g| g == 0.0));
    assert!(depth_loss(&rendering, &DepthImage::zeros(320, 240)).is_err());
}

#[test]
fn inlier_fraction_counts_relative_errors() {
    let rendering = render();
    let mut observed = DepthImage::zeros(640, 480);
    let hits = rendering.hits();
    for (i, h) in hits.iter().enumerate() {
        // Rendered = observed · (1 ± e): inlier when e < 3 %.
        let e = if i % 2 == 0 {
            0.5 * INLIER_RELATIVE_DEPTH_ERROR
        } else {
            2.0 * INLIER_RELATIVE_DEPTH_ERROR
        };
        observed.data[h.pixel as usize] = (h.depth / (1.0 + e)) as f32;
    }
    // Ten observed pixels where nothing is rendered are outliers.
    for p in 0..10 {
        observed.data[p] = 0.8;
    }
    let count = inlier_count(&rendering, &observed).unwrap();
    assert_eq!(count.valid, hits.len() + 10);
    assert_eq!(count.inliers, hits.len().div_ceil(2));
    let f = count.fraction().unwrap();
    assert!((f - hits.len().div_ceil(2) as f64 / (hits.len() + 10) as f64).abs() < 1e-12);
    assert_eq!(
        inlier_count(&rendering, &DepthImage::zeros(640, 480))
            .unwrap()
            .fraction(),
        None
    );
}

/// Observed points near the surface (rendered hit points moved by up to ±1 cm), plus points outside the cube.
fn observed_points(rendering: &Rendering, camera: &PinholeCamera) -> Vec<Point3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut points: Vec<Point3<f64>> = rendering
        .hits()
        .iter()
        .step_by(3)
        .map(|h| {
            let (u, v) = (
                (h.pixel % camera.width) as f64,
                (h.pixel / camera.width) as f64,
            );
            let x = camera.backproject(u, v, h.depth);
            x + Vector3::new(
                rng.random_range(-0.01..0.01),
                rng.random_range(-0.01..0.01),
                rng.random_range(-0.01..0.01),
            )
        })
        .collect();
    points.extend([
        Point3::new(0.5, 0.0, 0.6),
        Point3::new(0.0, 0.0, 2.0),
        Point3::new(0.02, 0.01, 0.45),
    ]);
    points
}

fn brute_force_sdf_loss(sdf: &SdfGrid, points: &[Point3<f64>], pose: &Similarity) -> f64 {
    let sum: f64 = points
        .iter()
        .map(|x| {
            sdf.sample_inside(&pose.inverse_transform_point(x))
                .map_or(0.0, |s| (s.value * pose.scale).abs())
        })
        .sum();
    sum / points.len() as f64
}

/// Central differences of `f` along the position axes, three quaternion tangents and the scale, compared to
/// `gradient` relative to the norm of each parameter group.
fn check_pose_fd(
    pose: &Similarity,
    gradient: &PoseGradient,
    h: f64,
    tol: f64,
    f: impl Fn(&Similarity) -> f64,
) {
    let central = |plus: Similarity, minus: Similarity| (f(&plus) - f(&minus)) / (2.0 * h);
    let gp = gradient.position.norm();
    for a in 0..3 {
        let (mut plus, mut minus) = (*pose, *pose);
        plus.isometry.translation.vector[a] += h;
        minus.isometry.translation.vector[a] -= h;
        let fd = central(plus, minus);
        let err = (fd - gradient.position[a]).abs() / gp;
        println!(
            "position[{a}]: fd {fd:.8e} analytic {:.8e} (rel {err:.1e})",
            gradient.position[a]
        );
        assert!(err < tol);
    }
    let q = pose.isometry.rotation;
    let gq = gradient.orientation.norm();
    assert!(gradient.orientation.dot(&q.coords).abs() < 1e-9 * gq.max(1.0));
    for (i, tau) in tangents(&q).iter().enumerate() {
        let (mut plus, mut minus) = (*pose, *pose);
        plus.isometry.rotation =
            UnitQuaternion::from_quaternion(q.into_inner() + Quaternion::from(tau * h));
        minus.isometry.rotation =
            UnitQuaternion::from_quaternion(q.into_inner() - Quaternion::from(tau * h));
        let fd = central(plus, minus);
        let analytic = gradient.orientation.dot(tau);
        let err = (fd - analytic).abs() / gq;
        println!("orientation tangent {i}: fd {fd:.8e} analytic {analytic:.8e} (rel {err:.1e})");
        assert!(err < tol);
    }
    let (mut plus, mut minus) = (*pose, *pose);
    plus.scale += h;
    minus.scale -= h;
    let fd = central(plus, minus);
    let err = (fd - gradient.scale).abs() / gradient.scale.abs();
    println!(
        "scale: fd {fd:.8e} analytic {:.8e} (rel {err:.1e})",
        gradient.scale
    );
    assert!(err < tol);
}

#[test]
fn sdf_loss_value_and_gradients_match_finite_differences() {
    let camera = camera();
    let sdf = spec_sdf();
    let pose = pose();
    let points = observed_points(&render(), &camera);
    let (loss, grad_sdf) = sdf_loss(&sdf, &points, &pose).unwrap();
    assert_eq!(loss.points, points.len());
    assert_eq!(loss.inside, points.len() - 3);
    assert!((loss.loss - brute_force_sdf_loss(&sdf, &points, &pose)).abs() < 1e-12);
    assert!(loss.loss > 1e-3);
    // Exact gradient of a piecewise-trilinear function: agreement to ~1e-7 of the group norm.
    check_pose_fd(&pose, &loss.pose, 1e-7, 1e-5, |p| {
        sdf_loss(&sdf, &points, p).unwrap().0.loss
    });

    let mut order: Vec<usize> = (0..grad_sdf.len()).collect();
    order.sort_by(|&a, &b| grad_sdf[b].abs().total_cmp(&grad_sdf[a].abs()));
    for &k in order.iter().take(4) {
        let h = 1e-3f32;
        let (mut plus, mut minus) = (sdf.clone(), sdf.clone());
        plus.values_mut()[k] += h;
        minus.values_mut()[k] -= h;
        let step = (plus.values()[k] - minus.values()[k]) as f64;
        let fd = (sdf_loss(&plus, &points, &pose).unwrap().0.loss
            - sdf_loss(&minus, &points, &pose).unwrap().0.loss)
            / step;
        let analytic = grad_sdf[k] as f64;
        println!("sdf[{k}]: fd {fd:.8e} analytic {analytic:.8e}");
        assert!(
            (fd - analytic).abs() <= 1e-4 * analytic.abs(),
            "sdf[{k}]: {fd} vs {analytic}"
        );
    }
}

#[test]
fn weighted_accumulation_scales_and_adds() {
    let sdf = spec_sdf();
    let pose = pose();
    let points = observed_points(&render(), &camera());
    let (loss, grad) = sdf_loss(&sdf, &points, &pose).unwrap();
    let mut buffer = vec![0.5f32; grad.len()];
    let weighted = accumulate_sdf_loss(&sdf, &points, &pose, 3.0, &mut buffer).unwrap();
    assert_eq!(weighted.loss, loss.loss);
    assert!(
        (weighted.pose.position - loss.pose.position * 3.0).norm()
            < 1e-9 * loss.pose.position.norm()
    );
    assert!((weighted.pose.scale - 3.0 * loss.pose.scale).abs() < 1e-9 * loss.pose.scale.abs());
    for (b, g) in buffer.iter().zip(&grad) {
        assert!((b - (0.5 + 3.0 * g)).abs() < 1e-5);
    }
    assert!(accumulate_sdf_loss(&sdf, &points, &pose, 1.0, &mut buffer[..10]).is_err());
    let empty = sdf_loss(&sdf, &[], &pose).unwrap().0;
    assert_eq!((empty.loss, empty.points, empty.inside), (0.0, 0, 0));
    assert!(sdf_loss(&sdf, &[Point3::new(f64::NAN, 0.0, 0.0)], &pose).is_err());
    let bad = Similarity::new(pose.isometry, -1.0);
    assert!(sdf_loss(&sdf, &points, &bad).is_err());
}

/// Gradients w.r.t. the world-frame pose from camera-frame gradients, checked by finite differences of the
/// SDF loss as a function of `world_from_object`.
#[test]
fn chain_rule_to_world_matches_finite_differences() {
    let sdf = spec_sdf();
    let camera_pose = pose();
    let points = observed_points(&render(), &camera());
    let camera_from_world = Isometry3::from_parts(
        Translation3::new(0.3, -0.2, 1.1),
        UnitQuaternion::from_quaternion(Quaternion::new(0.7, -0.3, 0.5, 0.2)),
    );
    // The same object pose, expressed in the world.
    let world_from_object = Similarity::new(
        camera_from_world.inverse() * camera_pose.isometry,
        camera_pose.scale,
    );
    let rendered = camera_from_object(&camera_from_world, &world_from_object);
    assert!(
        (rendered.isometry.translation.vector - camera_pose.isometry.translation.vector).norm()
            < 1e-12
    );
    let (loss, _) = sdf_loss(&sdf, &points, &rendered).unwrap();
    let world_gradient = pose_gradient_to_world(&loss.pose, &camera_from_world);
    assert!(
        world_gradient
            .orientation
            .dot(&world_from_object.isometry.rotation.coords)
            .abs()
            < 1e-9
    );
    check_pose_fd(&world_from_object, &world_gradient, 1e-7, 1e-5, |w| {
        sdf_loss(&sdf, &points, &camera_from_object(&camera_from_world, w))
            .unwrap()
            .0
            .loss
    });
}

#[test]
fn points_outside_the_cube_pull_the_scale_up_when_asked() {
    // An object at the origin of the camera frame, 0.1 m half-side, and observed points beyond its cube
    // along +x (a fit that came out too small): ignored they give nothing; pulling, they give a loss and
    // a scale gradient that grows the object, and nothing reaches the shape.
    use sdfest::fit::losses::{OutsidePoints, accumulate_sdf_loss_with};
    let sdf = spec_sdf();
    let pose = Similarity::new(Isometry3::translation(0.0, 0.0, 1.0), 0.1);
    let points: Vec<Point3<f64>> = (0..20)
        .map(|i| Point3::new(0.12 + 0.002 * i as f64, 0.0, 1.0))
        .collect();
    let mut grad = vec![0.0f32; sdf.values().len()];
    let ignored =
        accumulate_sdf_loss_with(&sdf, &points, &pose, 1.0, OutsidePoints::Ignored, &mut grad)
            .unwrap();
    assert_eq!((ignored.loss, ignored.inside), (0.0, 0));
    let pulled = accumulate_sdf_loss_with(
        &sdf,
        &points,
        &pose,
        1.0,
        OutsidePoints::PullPose,
        &mut grad,
    )
    .unwrap();
    assert!(pulled.loss > 0.0);
    assert_eq!(pulled.inside, 0);
    assert!(pulled.pose.scale < 0.0, "{:?}", pulled.pose);
    assert!(grad.iter().all(|g| *g == 0.0));
}
