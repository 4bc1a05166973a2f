//! The renderer against the method §4.3 vectors, plus finite-difference checks of its gradients.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use common::{spec_sdf, tangents};

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector4};
use sdfest::geometry::{PinholeCamera, Similarity, opengl};
use sdfest::render::{ObjectGradients, RenderOptions, Rendering, render_depth};
use sdfest::shape::SdfGrid;

const REFERENCE_HITS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/reference/render_test_depth_hits.txt"
);

/// method §4.3 orientation in the OpenGL camera frame.
fn spec_q_gl() -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(0.9, 0.1, 0.2, 0.3))
}

/// method §4.3 pose (OpenGL: q = normalize(0.1,0.2,0.3,0.9), p = (0.02,−0.01,−0.6), inv_scale 10) in OpenCV.
fn spec_pose() -> Similarity {
    let gl = Isometry3::from_parts(Translation3::new(0.02, -0.01, -0.6), spec_q_gl());
    Similarity::new(opengl::flip_pose(&gl), 1.0 / 10.0)
}

/// The reference 640×480 camera (method §4.3), fx = fy = 320, cx = 320, cy = 240 with pixel centre 0.5.
fn spec_camera() -> PinholeCamera {
    PinholeCamera::new(640, 480, 320.0, 320.0, 319.5, 239.5)
}

const REFERENCE_THRESHOLD: f64 = 0.005;

/// `(row, col) -> depth` of the reference image.
fn reference_hits() -> HashMap<(u32, u32), f64> {
    let text = std::fs::read_to_string(REFERENCE_HITS).unwrap();
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (
                (f[0].parse().unwrap(), f[1].parse().unwrap()),
                f[2].parse().unwrap(),
            )
        })
        .collect()
}

fn hit_map(rendering: &Rendering, width: u32) -> HashMap<(u32, u32), (f64, u32)> {
    rendering
        .hits()
        .iter()
        .map(|h| ((h.pixel / width, h.pixel % width), (h.depth, h.steps)))
        .collect()
}

#[test]
fn spec_depth_image_matches_reference() {
    let camera = spec_camera();
    let rendering = render_depth(&spec_sdf(), &camera, &spec_pose(), REFERENCE_THRESHOLD).unwrap();
    let reference = reference_hits();
    let ours = hit_map(&rendering, camera.width);
    assert_eq!(reference.len(), 2297);
    let mut max_err: f64 = 0.0;
    for (pixel, depth) in &reference {
        let (d, _) = ours
            .get(pixel)
            .unwrap_or_else(|| panic!("reference hit {pixel:?} missed"));
        max_err = max_err.max((d - depth).abs());
    }
    for pixel in ours.keys() {
        assert!(reference.contains_key(pixel), "extra hit at {pixel:?}");
    }
    // SdfGrid stores f32: the largest deviation from the f64 reference is 2.9e-9 m and no pixel flips.
    println!("max |depth - reference| = {max_err:e} m");
    assert!(max_err <= 1e-8, "max depth error {max_err}");
    assert_eq!(rendering.hits().len(), 2297);
    assert_eq!(rendering.capped_rays, 0);
    let sum: f64 = rendering.hit_depths().sum();
    println!("sum depth = {sum:.15} (reference 1302.016614756506)");
    assert!((sum - 1302.016614756506).abs() < 1e-7, "sum {sum}");
    let rows = rendering.hits().iter().map(|h| h.pixel / 640);
    assert_eq!((rows.clone().min(), rows.max()), (Some(216), Some(265)));
    let cols = rendering.hits().iter().map(|h| h.pixel % 640);
    assert_eq!((cols.clone().min(), cols.max()), (Some(297), Some(360)));
    // Named pixels of method §4.3 (row, col).
    let named = [
        ((240, 320), 0.5464466305059935, Some(2)),
        ((250, 330), 0.55891957486316, Some(4)),
    ];
    let named2 = [
        ((255, 345), 0.5800882351019642, None),
        ((260, 311), 0.5533067634205499, None),
    ];
    for (pixel, depth, steps) in named.into_iter().chain(named2) {
        let (d, s) = ours[&pixel];
        assert!((d - depth).abs() < 1e-6, "{pixel:?}: {d} vs {depth}");
        if let Some(steps) = steps {
            assert_eq!(s, steps, "{pixel:?} steps");
        }
        assert!((rendering.depth.get(pixel.1, pixel.0) as f64 - depth).abs() < 1e-6);
    }
    for (v, u) in [(230, 300), (225, 290)] {
        assert_eq!(rendering.depth.get(u, v), 0.0);
    }
    // The traced region (projected cube) contains every hit and is much smaller than the image.
    let region = rendering.traced.unwrap();
    assert!(region.pixel_count() < 640 * 480 / 4);
}

/// dL/dq in the OpenGL parameterization from the OpenCV one: q_cv = L(i) q_gl ⇒ g_gl = L(i)ᵀ g_cv = i* ⊗ g_cv.
fn orientation_gradient_to_gl(g_cv: &Vector4<f64>) -> Vector4<f64> {
    let g = Quaternion::from(*g_cv);
    (Quaternion::new(0.0, -1.0, 0.0, 0.0) * g).coords
}

fn spec_gradients(options: RenderOptions) -> (Rendering, ObjectGradients) {
    let camera = spec_camera();
    let sdf = spec_sdf();
    let pose = spec_pose();
    let rendering = render_depth(&sdf, &camera, &pose, REFERENCE_THRESHOLD).unwrap();
    let ones = vec![1.0; rendering.hits().len()];
    let grads = rendering
        .backward(&sdf, &camera, &pose, &ones, &options)
        .unwrap();
    (rendering, grads)
}

fn assert_rel(name: &str, value: f64, expected: f64, rel: f64) {
    let err = (value - expected).abs() / expected.abs().max(1e-12);
    println!("{name}: {value:.10} vs {expected:.10} (rel {err:.1e})");
    assert!(
        err < rel,
        "{name}: {value} vs {expected} (relative error {err:e})"
    );
}

#[test]
fn spec_gradients_match_reference() {
    let (_, grads) = spec_gradients(RenderOptions::default());
    let pose = spec_pose();
    let g_p_gl = opengl::flip_vector(&grads.pose.position);
    let expected_p = Vector3::new(-186.3311201702, -94.0949908436, -1565.795589351);
    for a in 0..3 {
        assert_rel(&format!("g_p[{a}]"), g_p_gl[a], expected_p[a], 1e-7);
    }
    let g_q_gl = orientation_gradient_to_gl(&grads.pose.orientation);
    let expected_q = Vector4::new(-20.0860807944, -5.0946082565, 0.1245730977, 3.3223975571);
    for a in 0..4 {
        // Compare relative to the gradient norm: the z component is small.
        let err = (g_q_gl[a] - expected_q[a]).abs() / expected_q.norm();
        println!(
            "g_q[{a}]: {:.10} vs {:.10} (rel to norm {err:.1e})",
            g_q_gl[a], expected_q[a]
        );
        assert!(err < 1e-7);
    }
    // The orientation gradient is orthogonal to q (in both parameterizations).
    assert!(
        grads
            .pose
            .orientation
            .dot(&pose.isometry.rotation.coords)
            .abs()
            < 1e-9
    );
    assert!(g_q_gl.dot(&spec_q_gl().coords).abs() < 1e-9);
    let g_inv_scale = grads.pose.inv_scale(pose.scale);
    assert_rel("g_inv_scale", g_inv_scale, 9.61998525584925, 1e-7);
    // Chain rule between the two scale parameterizations: dL/ds = dL/dk · dk/ds with k = 1/s.
    assert_rel(
        "g_scale",
        grads.pose.scale,
        9.61998525584925 * (-1.0 / (pose.scale * pose.scale)),
        1e-7,
    );
    let sum: f64 = grads.sdf.iter().map(|&g| g as f64).sum();
    assert_rel("sum g_sdf (correct weights)", sum, 229.12540640718737, 1e-7);

    let (_, cuda) = spec_gradients(RenderOptions {
        cuda_sdf_gradient_bug: true,
    });
    let sum: f64 = cuda.sdf.iter().map(|&g| g as f64).sum();
    assert_rel("sum g_sdf (CUDA weights)", sum, 230.80893261396284, 1e-7);
    assert_eq!(cuda.pose, grads.pose);
}

/// Deterministic, uneven per-hit loss derivatives so that the backward pass is tested beyond `L = ΣD`.
fn uneven_weights(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| 1.0 + 0.5 * ((i as f64) * 12.9898).sin())
        .collect()
}

/// The function the analytic backward differentiates: one more sphere-tracing step at every hit with `t`
/// frozen at the forward value, `Σ w · d.z · (t + s · SDF(x_hit))`, evaluated with the public grid sampler.
fn frozen_step_loss(
    sdf: &SdfGrid,
    camera: &PinholeCamera,
    pose: &Similarity,
    rendering: &Rendering,
    w: &[f64],
) -> f64 {
    rendering
        .hits()
        .iter()
        .zip(w)
        .map(|(h, w)| {
            let d = camera
                .ray(
                    (h.pixel % camera.width) as f64,
                    (h.pixel / camera.width) as f64,
                )
                .normalize();
            let n = pose.inverse_transform_point(&Point3::from(d * h.t));
            w * d.z * (h.t + pose.scale * sdf.sample_extrapolated(&n).value)
        })
        .sum()
}

fn with_translation(pose: &Similarity, delta: Vector3<f64>) -> Similarity {
    let mut out = *pose;
    out.isometry.translation.vector += delta;
    out
}

fn with_rotation(pose: &Similarity, q: Quaternion<f64>) -> Similarity {
    let mut out = *pose;
    out.isometry.rotation = UnitQuaternion::from_quaternion(q);
    out
}

fn with_scale(pose: &Similarity, scale: f64) -> Similarity {
    Similarity::new(pose.isometry, scale)
}

/// Central finite differences of `f` along every pose parameter: position axes, three quaternion tangents,
/// scale. Returns (name, fd, analytic, norm of the analytic gradient of that parameter group).
fn pose_fd(
    pose: &Similarity,
    grads: &ObjectGradients,
    h_position: f64,
    h_rotation: f64,
    h_scale: f64,
    f: impl Fn(&Similarity) -> f64,
) -> Vec<(String, f64, f64, f64)> {
    let mut out = Vec::new();
    let (gp, gq) = (grads.pose.position.norm(), grads.pose.orientation.norm());
    for a in 0..3 {
        let mut e = Vector3::zeros();
        e[a] = h_position;
        let fd =
            (f(&with_translation(pose, e)) - f(&with_translation(pose, -e))) / (2.0 * h_position);
        out.push((format!("position[{a}]"), fd, grads.pose.position[a], gp));
    }
    let q = pose.isometry.rotation;
    for (i, tau) in tangents(&q).iter().enumerate() {
        let plus = with_rotation(pose, q.into_inner() + Quaternion::from(tau * h_rotation));
        let minus = with_rotation(pose, q.into_inner() - Quaternion::from(tau * h_rotation));
        let fd = (f(&plus) - f(&minus)) / (2.0 * h_rotation);
        out.push((
            format!("orientation tangent {i}"),
            fd,
            grads.pose.orientation.dot(tau),
            gq,
        ));
    }
    let s = pose.scale;
    let fd =
        (f(&with_scale(pose, s + h_scale)) - f(&with_scale(pose, s - h_scale))) / (2.0 * h_scale);
    out.push(("scale".into(), fd, grads.pose.scale, grads.pose.scale.abs()));
    out
}

/// Asserts `|fd − analytic| ≤ tol · group_norm` for every parameter (the group norm keeps components that are
/// nearly zero from demanding an impossible relative accuracy).
fn assert_fd(pairs: &[(String, f64, f64, f64)], tol: f64) {
    for (name, fd, analytic, norm) in pairs {
        let err = (fd - analytic).abs() / norm;
        println!("{name}: fd {fd:.8e} analytic {analytic:.8e} (rel {err:.1e})");
        assert!(
            err <= tol,
            "{name}: fd {fd} vs analytic {analytic} (relative error {err:e})"
        );
    }
}

/// The backward pass is the exact derivative of the frozen-t one-step function (method §4.2), for every pose
/// parameter and for SDF voxels, on the reference scene and with uneven per-hit weights.
#[test]
fn backward_is_exact_derivative_of_the_frozen_step() {
    let camera = spec_camera();
    let sdf = spec_sdf();
    let pose = spec_pose();
    let rendering = render_depth(&sdf, &camera, &pose, REFERENCE_THRESHOLD).unwrap();
    let w = uneven_weights(rendering.hits().len());
    let grads = rendering
        .backward(&sdf, &camera, &pose, &w, &RenderOptions::default())
        .unwrap();
    let pairs = pose_fd(&pose, &grads, 1e-7, 1e-6, 1e-8, |p| {
        frozen_step_loss(&sdf, &camera, p, &rendering, &w)
    });
    // Piecewise-trilinear function, central differences: measured agreement ≤ 3e-7 of the group norm.
    assert_fd(&pairs, 1e-5);

    // SDF voxels with the largest gradients, plus one that no hit touches.
    let mut order: Vec<usize> = (0..grads.sdf.len()).collect();
    order.sort_by(|&a, &b| grads.sdf[b].abs().total_cmp(&grads.sdf[a].abs()));
    let untouched = (0..grads.sdf.len()).find(|&i| grads.sdf[i] == 0.0).unwrap();
    for &k in order.iter().take(4).chain([untouched].iter()) {
        let h = 1e-3f32;
        let mut plus = sdf.clone();
        plus.values_mut()[k] += h;
        let mut minus = sdf.clone();
        minus.values_mut()[k] -= h;
        let fd = (frozen_step_loss(&plus, &camera, &pose, &rendering, &w)
            - frozen_step_loss(&minus, &camera, &pose, &rendering, &w))
            / (2.0 * h as f64);
        let analytic = grads.sdf[k] as f64;
        println!("sdf[{k}]: fd {fd:.8e} analytic {analytic:.8e}");
        // Linear in each voxel value: only f32 rounding of the perturbed values and the gradient remain.
        assert!(
            (fd - analytic).abs() <= 1e-4 * analytic.abs().max(1e-2),
            "sdf[{k}]: {fd} vs {analytic}"
        );
    }
}

/// Where the first-order approximation is accurate (rays nearly normal to the surface, no silhouette
/// pixels, tight threshold), the analytic gradient matches finite differences of the rendered Σ depth.
///
/// The approximation assumes |∇SDF| = 1. The test field is `0.99 ×` a sphere distance so that sphere tracing
/// converges monotonically from the front (with |∇SDF| ≥ 1 a step can overshoot into the surface and stop
/// there, which makes the rendered depth non-smooth in the SDF values); the exact derivative of the surface
/// depth is then `1/0.99` times the analytic one, which the comparison accounts for.
#[test]
fn backward_matches_finite_differences_of_rendered_depth() {
    const SLOPE: f64 = 0.99;
    // Narrow field of view (±2.4 mm at 0.55 m) centred on a 5 cm sphere that sits off the object origin, so
    // that rotations move it along the view axis. Every pixel hits; incidence stays within 0.05 rad.
    let camera = PinholeCamera::new(40, 30, 8000.0, 8000.0, 19.5, 14.5);
    let sdf = SdfGrid::from_fn(64, |p| {
        SLOPE * ((p - Point3::new(0.2, 0.0, 0.0)).norm() - 0.5)
    });
    let pose = Similarity::new(
        Isometry3::from_parts(
            Translation3::new(-0.02, 0.0, 0.6),
            UnitQuaternion::identity(),
        ),
        0.1,
    );
    let threshold = 1e-9;
    let render_sum = |sdf: &SdfGrid, p: &Similarity| -> f64 {
        let r = render_depth(sdf, &camera, p, threshold).unwrap();
        assert_eq!(r.hits().len(), camera.pixel_count());
        r.hit_depths().sum()
    };
    let rendering = render_depth(&sdf, &camera, &pose, threshold).unwrap();
    let ones = vec![1.0; rendering.hits().len()];
    let grads = rendering
        .backward(&sdf, &camera, &pose, &ones, &RenderOptions::default())
        .unwrap();
    let pairs: Vec<_> = pose_fd(&pose, &grads, 1e-5, 1e-4, 1e-5, |p| render_sum(&sdf, p))
        .into_iter()
        .map(|(name, fd, analytic, norm)| (name, fd * SLOPE, analytic, norm))
        .collect();
    // Remaining differences: 1/cos of the incidence angle (≤ 1.3e-3) and the trilinear field's gradient
    // varying within a cell.
    assert_fd(&pairs, 5e-3);
    let mut order: Vec<usize> = (0..grads.sdf.len()).collect();
    order.sort_by(|&a, &b| grads.sdf[b].abs().total_cmp(&grads.sdf[a].abs()));
    for &k in order.iter().take(3) {
        let h = 1e-5f32;
        let mut plus = sdf.clone();
        plus.values_mut()[k] += h;
        let mut minus = sdf.clone();
        minus.values_mut()[k] -= h;
        let step = (plus.values()[k] - minus.values()[k]) as f64;
        let fd = SLOPE * (render_sum(&plus, &pose) - render_sum(&minus, &pose)) / step;
        let analytic = grads.sdf[k] as f64;
        let err = (fd - analytic).abs() / analytic.abs();
        println!("sdf[{k}]: fd·slope {fd:.8e} analytic {analytic:.8e} (rel {err:.1e})");
        assert!(err <= 5e-3, "sdf[{k}]: {fd} vs {analytic}");
    }
}

/// Clipping the traced region to the image changes nothing: a wider camera whose extra columns sit to the left
/// sees the same rays for the shared pixels, with the object fully inside its image.
#[test]
fn bounding_box_clipping_is_exact() {
    let sdf = spec_sdf();
    let narrow = spec_camera();
    // Shift the object so that the left image border cuts it.
    let mut pose = spec_pose();
    pose.isometry.translation.vector.x -= 0.62;
    let wide = PinholeCamera::new(1280, 480, 320.0, 320.0, 319.5 + 640.0, 239.5);
    let a = render_depth(&sdf, &narrow, &pose, REFERENCE_THRESHOLD).unwrap();
    let b = render_depth(&sdf, &wide, &pose, REFERENCE_THRESHOLD).unwrap();
    assert_eq!(a.traced.unwrap().u_min, 0);
    assert!(b.traced.unwrap().u_min > 0);
    let shared: Vec<_> = b
        .hits()
        .iter()
        .filter(|h| h.pixel % 1280 >= 640)
        .map(|h| {
            (
                (h.pixel / 1280) * 640 + h.pixel % 1280 - 640,
                h.depth,
                h.steps,
            )
        })
        .collect();
    let ours: Vec<_> = a
        .hits()
        .iter()
        .map(|h| (h.pixel, h.depth, h.steps))
        .collect();
    assert!(!ours.is_empty() && ours.len() < 2297);
    assert_eq!(ours, shared);
}

/// A camera inside the cube (corners behind the camera plane) traces the whole image. A plane SDF (linear,
/// so exact at any resolution, here R = 2) 0.5 m in front: every pixel hits at depth 0.5 m minus at most the
/// relative threshold.
#[test]
fn camera_inside_cube_traces_full_image_at_resolution_two() {
    let camera = PinholeCamera::new(64, 48, 32.0, 32.0, 31.5, 23.5);
    // Plane at normalized object z = 0.4, positive on the camera side.
    let sdf = SdfGrid::from_fn(2, |p| 0.4 - p.z);
    assert_eq!(sdf.resolution(), 2);
    let pose = Similarity::new(Isometry3::translation(0.0, 0.0, 0.3), 0.5);
    let threshold = 1e-4;
    let r = render_depth(&sdf, &camera, &pose, threshold).unwrap();
    let full = r.traced.unwrap();
    assert_eq!(full.pixel_count(), camera.pixel_count());
    assert_eq!(r.hits().len(), camera.pixel_count());
    for h in r.hits() {
        assert!(
            h.depth <= 0.5 + 1e-12 && h.depth > 0.5 - threshold * h.t,
            "depth {}",
            h.depth
        );
    }
}

/// The cube entirely behind the camera or outside the view traces nothing.
#[test]
fn invisible_objects_trace_nothing() {
    let sdf = spec_sdf();
    let camera = spec_camera();
    let behind = Similarity::new(Isometry3::translation(0.0, 0.0, -1.0), 0.1);
    let r = render_depth(&sdf, &camera, &behind, REFERENCE_THRESHOLD).unwrap();
    assert!(r.traced.is_none() && r.hits().is_empty());
    let aside = Similarity::new(Isometry3::translation(5.0, 0.0, 1.0), 0.1);
    let r = render_depth(&sdf, &camera, &aside, REFERENCE_THRESHOLD).unwrap();
    assert!(r.traced.is_none() && r.hits().is_empty());
    assert!(r.depth.data.iter().all(|&d| d == 0.0));
}

/// A field that is tiny and positive almost everywhere (negative only at one corner vertex) with threshold 0:
/// rays towards that corner creep forward by 1e-9 and the step cap stops them; the capped rays are reported.
/// A field that is positive everywhere is culled without tracing: no hit is possible.
#[test]
fn step_cap_stops_degenerate_fields() {
    let camera = PinholeCamera::new(16, 12, 16.0, 16.0, 7.5, 5.5);
    let pose = Similarity::new(Isometry3::translation(0.0, 0.0, 1.0), 0.5);
    let mut sdf = SdfGrid::from_fn(8, |_| 1e-9);
    let r = render_depth(&sdf, &camera, &pose, 0.0).unwrap();
    assert!(r.hits().is_empty() && r.traced.is_none() && r.sdf_evaluations == 0);
    let last = sdf.values().len() - 1;
    sdf.values_mut()[last] = -1.0;
    let r = render_depth(&sdf, &camera, &pose, 0.0).unwrap();
    assert!(r.hits().is_empty());
    assert!(r.capped_rays > 0);
}

#[test]
fn invalid_inputs_are_errors() {
    let sdf = spec_sdf();
    let camera = spec_camera();
    let pose = spec_pose();
    assert!(render_depth(&sdf, &camera, &with_scale(&pose, 0.0), REFERENCE_THRESHOLD).is_err());
    assert!(
        render_depth(
            &sdf,
            &camera,
            &with_scale(&pose, f64::NAN),
            REFERENCE_THRESHOLD
        )
        .is_err()
    );
    assert!(render_depth(&sdf, &camera, &pose, -1.0).is_err());
    assert!(
        render_depth(
            &sdf,
            &camera,
            &with_translation(&pose, Vector3::new(f64::NAN, 0.0, 0.0)),
            0.005
        )
        .is_err()
    );
    let bad_camera = PinholeCamera::new(0, 480, 320.0, 320.0, 319.5, 239.5);
    assert!(render_depth(&sdf, &bad_camera, &pose, REFERENCE_THRESHOLD).is_err());
    let r = render_depth(&sdf, &camera, &pose, REFERENCE_THRESHOLD).unwrap();
    let options = RenderOptions::default();
    assert!(
        r.backward(&sdf, &camera, &pose, &[1.0; 3], &options)
            .is_err()
    );
    let ones = vec![1.0; r.hits().len()];
    let moved = with_translation(&pose, Vector3::new(0.0, 0.0, 0.01));
    assert!(r.backward(&sdf, &camera, &moved, &ones, &options).is_err());
    let small = SdfGrid::from_fn(8, |p| p.coords.norm() - 0.5);
    assert!(r.backward(&small, &camera, &pose, &ones, &options).is_err());
    let mut buffer = vec![0.0f32; 10];
    assert!(
        r.accumulate_backward(&sdf, &camera, &pose, &ones, &options, &mut buffer)
            .is_err()
    );
}

/// `accumulate_backward` adds into the caller's buffer and equals `backward`.
#[test]
fn accumulate_backward_adds() {
    let sdf = spec_sdf();
    let camera = spec_camera();
    let pose = spec_pose();
    let r = render_depth(&sdf, &camera, &pose, REFERENCE_THRESHOLD).unwrap();
    let ones = vec![1.0; r.hits().len()];
    let options = RenderOptions::default();
    let full = r.backward(&sdf, &camera, &pose, &ones, &options).unwrap();
    let mut buffer = vec![1.0f32; sdf.values().len()];
    let pose_grad = r
        .accumulate_backward(&sdf, &camera, &pose, &ones, &options, &mut buffer)
        .unwrap();
    assert_eq!(pose_grad, full.pose);
    for (a, b) in buffer.iter().zip(&full.sdf) {
        assert!((*a - (1.0 + *b)).abs() <= 1e-6);
    }
}
