//! Pose and shape metrics against the cpas-toolbox test vectors of method §7, surface sampling, correctness
//! thresholds and aggregation.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sdfest::eval::pose::{
    CORRECT_5DEG_1CM, CORRECT_5DEG_1CM_F08, CORRECT_10DEG_2CM, CORRECT_10DEG_2CM_F06, DEGREE_SWEEP,
    FSCORE_SWEEP, POSITION_SWEEP_M,
};
use sdfest::eval::{
    AxisAngle, CorrectnessCounts, DistanceScale, EvalError, IndexedPoints, PointMetrics,
    PoseErrors, SymmetryAxis, ThresholdGrid, Thresholds, correct, cpas_criteria, diameter, fscore,
    mean_accuracy, mean_completeness, orientation_error, precision, recall, sample_outer_surface,
    sample_surface, symmetric_chamfer,
};
use sdfest::mesh::TriangleMesh;

const GT_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/reference/metric_test_gt.txt"
);
const REC_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/reference/metric_test_rec.txt"
);
const TOL: f64 = 1e-9;

fn load(path: &str) -> Vec<Point3<f64>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            assert_eq!(v.len(), 3, "{l}");
            Point3::new(v[0], v[1], v[2])
        })
        .collect()
}

fn close(actual: f64, expected: f64, tol: f64, what: &str) {
    assert!(
        (actual - expected).abs() <= tol,
        "{what}: {actual:.17} vs expected {expected:.17}"
    );
}

fn brute_nearest(from: &[Point3<f64>], to: &[Point3<f64>]) -> Vec<f64> {
    from.iter()
        .map(|p| {
            to.iter()
                .map(|q| (p - q).norm())
                .fold(f64::INFINITY, f64::min)
        })
        .collect()
}

#[test]
fn spec_vectors_point_metrics() {
    let gt = load(GT_PATH);
    let rec = load(REC_PATH);
    assert_eq!((gt.len(), rec.len()), (200, 150));
    let m = DistanceScale::Metric;

    close(
        mean_accuracy(&gt, &rec, m).unwrap(),
        0.007869757692603313,
        TOL,
        "accuracy",
    );
    close(
        mean_completeness(&gt, &rec, m).unwrap(),
        0.008715465895883947,
        TOL,
        "completeness",
    );
    close(
        symmetric_chamfer(&gt, &rec, m).unwrap(),
        0.008292611794243631,
        TOL,
        "chamfer",
    );
    close(
        precision(&gt, &rec, 0.01, m).unwrap(),
        0.8133333333333334,
        TOL,
        "precision",
    );
    close(recall(&gt, &rec, 0.01, m).unwrap(), 0.705, TOL, "recall");
    close(
        fscore(&gt, &rec, 0.01, m).unwrap(),
        0.7553018660812294,
        TOL,
        "fscore",
    );
    close(diameter(&gt).unwrap(), 0.15047701088907406, TOL, "diameter");

    // All at once: the same numbers.
    let all = PointMetrics::compute(&gt, &rec, &[0.005, 0.01, 0.02], m).unwrap();
    close(all.mean_accuracy, 0.007869757692603313, TOL, "accuracy");
    close(
        all.mean_completeness,
        0.008715465895883947,
        TOL,
        "completeness",
    );
    close(all.symmetric_chamfer, 0.008292611794243631, TOL, "chamfer");
    close(all.at_1cm.precision, 0.8133333333333334, TOL, "P@1cm");
    close(all.at_1cm.recall, 0.705, TOL, "R@1cm");
    close(all.at_1cm.fscore, 0.7553018660812294, TOL, "F@1cm");
    assert_eq!(all.at(0.01).unwrap(), &all.at_1cm);
    assert_eq!(all.thresholds.len(), 3);
    assert!(all.gt_diameter.is_none());
    // Precision and recall grow with the threshold.
    let p: Vec<f64> = all.thresholds.iter().map(|t| t.precision).collect();
    let r: Vec<f64> = all.thresholds.iter().map(|t| t.recall).collect();
    assert!(
        p[0] < p[1] && p[1] < p[2] && r[0] < r[1] && r[1] < r[2],
        "{p:?} {r:?}"
    );

    // Normalized: each mean divided by the diameter; thresholds in diameters; 1 cm entry stays metric.
    let d = 0.15047701088907406;
    let n = PointMetrics::compute(&gt, &rec, &[0.01 / d], DistanceScale::GtDiameter).unwrap();
    close(n.gt_diameter.unwrap(), d, TOL, "diameter");
    close(
        n.mean_accuracy,
        0.007869757692603313 / d,
        TOL,
        "normalized accuracy",
    );
    close(
        n.symmetric_chamfer,
        0.008292611794243631 / d,
        TOL,
        "normalized chamfer",
    );
    assert_eq!(n.at_1cm, all.at_1cm);
    close(
        n.thresholds[0].fscore,
        0.7553018660812294,
        TOL,
        "normalized fscore",
    );
}

#[test]
fn kd_tree_matches_brute_force_with_duplicate_coordinates() {
    // Points on the faces of a cube share coordinates exactly (a hard case for kd-tree splits), plus exact
    // duplicates.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut set = |n: usize| -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| {
                let mut p = [rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5, 0.0];
                p[2] = if i % 2 == 0 { 0.5 } else { -0.5 };
                p.rotate_left(i % 3);
                Point3::from(p)
            })
            .collect()
    };
    let mut gt = set(3000);
    gt.extend_from_within(0..500);
    let rec = set(2000);
    let tree = IndexedPoints::new(&gt, "gt").unwrap();
    assert_eq!(tree.points().len(), 3500);
    let fast = tree.nearest_distances(&rec);
    let slow = brute_nearest(&rec, &gt);
    for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
        assert!((a - b).abs() < 1e-15, "point {i}: {a} vs {b}");
    }
}

#[test]
fn hand_checkable_accuracy_and_normalization() {
    let gt = [
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(1.0, 1.0, 1.0),
        Point3::new(10.0, 10.0, 10.0),
    ];
    let rec = [Point3::new(0.1, 0.0, 0.0), Point3::new(1.0, 1.1, 1.0)];
    close(
        mean_accuracy(&gt, &rec, DistanceScale::Metric).unwrap(),
        0.1,
        1e-12,
        "accuracy",
    );
    close(
        mean_accuracy(&gt, &rec, DistanceScale::GtDiameter).unwrap(),
        0.0057735,
        1e-7,
        "normalized accuracy",
    );
    close(diameter(&gt).unwrap(), 300f64.sqrt(), 1e-12, "diameter");
    // Completeness: 0.1, ~0.1, and the far point to (1, 1.1, 1).
    let far = (Point3::new(10.0, 10.0, 10.0) - Point3::new(1.0, 1.1, 1.0)).norm();
    close(
        mean_completeness(&gt, &rec, DistanceScale::Metric).unwrap(),
        (0.1 + 0.1 + far) / 3.0,
        1e-12,
        "completeness",
    );
}

#[test]
fn thresholds_are_strict_and_fscore_vanishes_below_epsilon() {
    // Distances 0.5 (exactly representable, so is its square root) and 0.25.
    let gt = [Point3::origin()];
    let rec = [Point3::new(0.5, 0.0, 0.0), Point3::new(0.0, 0.25, 0.0)];
    let m = DistanceScale::Metric;
    assert_eq!(
        precision(&gt, &rec, 0.5, m).unwrap(),
        0.5,
        "d == τ does not count"
    );
    assert_eq!(precision(&gt, &rec, 0.5000001, m).unwrap(), 1.0);
    assert_eq!(recall(&gt, &rec, 0.25, m).unwrap(), 0.0);
    assert_eq!(recall(&gt, &rec, 0.2500001, m).unwrap(), 1.0);
    // P = R = 0 → F-score 0, not 0/0.
    let far = [Point3::new(5.0, 0.0, 0.0)];
    let pm = PointMetrics::compute(&[Point3::new(0.0, 0.2, 0.0)], &far, &[0.3], m).unwrap();
    assert_eq!(
        (pm.thresholds[0].precision, pm.thresholds[0].fscore),
        (0.0, 0.0)
    );
    assert_eq!(sdfest::eval::metrics::fscore_from(1.0, 0.5e-7), 0.0);
    close(
        sdfest::eval::metrics::fscore_from(0.5, 1.0),
        2.0 / 3.0,
        1e-15,
        "F",
    );
}

#[test]
fn diameter_is_exact_on_hard_and_easy_sets() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    // Sphere (nothing prunable), elongated box (most pruned), a line, a single point.
    let sphere: Vec<Point3<f64>> = (0..1500)
        .map(|_| {
            let v = Vector3::new(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            );
            Point3::from(v.normalize() * 0.07)
        })
        .collect();
    let slab: Vec<Point3<f64>> = (0..1500)
        .map(|_| {
            Point3::new(
                rng.random::<f64>() * 0.3,
                rng.random::<f64>() * 0.05,
                rng.random::<f64>() * 0.02,
            )
        })
        .collect();
    for set in [&sphere, &slab] {
        let brute = set
            .iter()
            .flat_map(|p| set.iter().map(move |q| (p - q).norm()))
            .fold(0.0, f64::max);
        assert_eq!(diameter(set).unwrap(), brute);
    }
    let line: Vec<Point3<f64>> = (0..10).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
    assert_eq!(diameter(&line).unwrap(), 9.0);
    assert_eq!(diameter(&[Point3::new(1.0, 2.0, 3.0)]).unwrap(), 0.0);
}

#[test]
fn bad_point_sets_are_errors() {
    let p = [Point3::origin()];
    let nan = [Point3::origin(), Point3::new(0.0, f64::NAN, 0.0)];
    let m = DistanceScale::Metric;
    assert!(matches!(
        mean_accuracy(&[], &p, m),
        Err(EvalError::EmptyPointSet {
            set: "ground-truth"
        })
    ));
    assert!(matches!(
        mean_accuracy(&p, &[], m),
        Err(EvalError::EmptyPointSet {
            set: "reconstructed"
        })
    ));
    assert_eq!(
        PointMetrics::compute(&p, &nan, &[], m).unwrap_err(),
        EvalError::NonFinitePoint {
            set: "reconstructed",
            index: 1
        }
    );
    assert!(diameter(&[]).is_err());
}

/// R_gt = from_quat(normalize(0.1, 0.2, 0.3, 0.9)) (xyzw), R_pred = R_gt·Ry(40°)·Rx(3°).
fn spec_rotations() -> (UnitQuaternion<f64>, UnitQuaternion<f64>) {
    let gt = UnitQuaternion::from_quaternion(Quaternion::new(0.9, 0.1, 0.2, 0.3));
    let pred = gt
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 40f64.to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 3f64.to_radians());
    (gt, pred)
}

#[test]
fn spec_vectors_orientation() {
    let (gt, pred) = spec_rotations();
    let deg = |axis, angle| orientation_error(&gt, &pred, axis, angle).to_degrees();
    for angle in [AxisAngle::Robust, AxisAngle::CpasUnclippedArccos] {
        close(
            deg(SymmetryAxis::Asymmetric, angle),
            40.10774786215068,
            TOL,
            "geodesic",
        );
        close(
            deg(SymmetryAxis::Y, angle),
            2.99999999999968,
            TOL,
            "about y",
        );
        close(deg(SymmetryAxis::X, angle), 40.0, TOL, "about x");
    }
    // The reference rounds the z case to 4 decimals; the exact value is the angle between e_z and Ry(40°)Rx(3°)e_z.
    let ez = (UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 40f64.to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 3f64.to_radians()))
        * Vector3::z();
    let exact_z = ez.z.acos().to_degrees();
    close(exact_z, 40.0935, 1e-4, "about z (reference rounding)");
    close(
        deg(SymmetryAxis::Z, AxisAngle::Robust),
        exact_z,
        TOL,
        "about z",
    );

    // Through camera_from_object poses.
    let iso = |q, t: [f64; 3]| Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), q);
    let e = PoseErrors::new(
        &iso(gt, [0.1, 0.2, 0.5]),
        &iso(pred, [0.1, 0.23, 0.46]),
        SymmetryAxis::Asymmetric,
        AxisAngle::Robust,
    );
    close(e.position_m, 0.05, 1e-15, "position");
    close(
        e.orientation_deg(),
        40.10774786215068,
        TOL,
        "geodesic via poses",
    );
    assert_eq!(e.fscore, None);
}

#[test]
fn unclipped_arccos_reproduces_cpas_nan_and_robust_angle_does_not() {
    // Find rotations whose rotated y axis has a squared norm rounding above 1: cpas' arccos gives NaN.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut found_above = None;
    for _ in 0..100_000 {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
        ));
        let v = q * Vector3::y();
        if v.dot(&v) > 1.0 {
            found_above = Some(q);
            break;
        }
    }
    let q = found_above.expect("some rotation rounds |R e_y|² above 1");
    let reference = orientation_error(&q, &q, SymmetryAxis::Y, AxisAngle::CpasUnclippedArccos);
    assert!(reference.is_nan());
    assert_eq!(
        orientation_error(&q, &q, SymmetryAxis::Y, AxisAngle::Robust),
        0.0
    );
    // NaN passes every threshold (cpas `rad_error > rad_threshold` is false for NaN).
    let nan_errors = PoseErrors {
        position_m: 0.0,
        orientation_rad: reference,
        fscore: None,
    };
    assert!(correct(&nan_errors, &Thresholds::pose(0.0, 0.0)).unwrap());

    // A flipped axis: π with the robust angle, fails 20°.
    let flipped = q * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let robust = orientation_error(&q, &flipped, SymmetryAxis::Y, AxisAngle::Robust);
    close(robust, std::f64::consts::PI, 1e-7, "flipped");
}

#[test]
fn category_symmetries() {
    for c in ["can", "bowl", "bottle", "Bottle"] {
        assert_eq!(SymmetryAxis::for_category(c), Some(SymmetryAxis::Y), "{c}");
    }
    for c in ["mug", "laptop", "camera"] {
        assert_eq!(
            SymmetryAxis::for_category(c),
            Some(SymmetryAxis::Asymmetric),
            "{c}"
        );
    }
    assert_eq!(SymmetryAxis::for_category("chair"), None);
    assert_eq!(SymmetryAxis::Asymmetric.axis(), None);
    assert_eq!(SymmetryAxis::Z.axis(), Some(Vector3::z()));
}

fn errors(position_m: f64, orientation_deg: f64, fscore: Option<f64>) -> PoseErrors {
    PoseErrors {
        position_m,
        orientation_rad: orientation_deg * std::f64::consts::PI / 180.0,
        fscore,
    }
}

#[test]
fn correctness_thresholds() {
    // Exactly at the threshold passes (a value above it fails).
    assert!(correct(&errors(0.02, 10.0, None), &CORRECT_10DEG_2CM).unwrap());
    assert!(!correct(&errors(0.020001, 10.0, None), &CORRECT_10DEG_2CM).unwrap());
    assert!(!correct(&errors(0.01, 10.0001, None), &CORRECT_10DEG_2CM).unwrap());
    assert!(!correct(&errors(0.015, 3.0, None), &CORRECT_5DEG_1CM).unwrap());
    assert!(correct(&errors(0.01, 5.0, None), &CORRECT_5DEG_1CM).unwrap());
    // F-score: f < threshold fails, f == threshold passes.
    assert!(correct(&errors(0.01, 5.0, Some(0.6)), &CORRECT_10DEG_2CM_F06).unwrap());
    assert!(!correct(&errors(0.01, 5.0, Some(0.59)), &CORRECT_10DEG_2CM_F06).unwrap());
    assert!(!correct(&errors(0.01, 5.0, Some(0.79)), &CORRECT_5DEG_1CM_F08).unwrap());
    assert!(correct(&errors(0.01, 5.0, Some(0.8)), &CORRECT_5DEG_1CM_F08).unwrap());
    assert_eq!(
        correct(&errors(0.0, 0.0, None), &CORRECT_5DEG_1CM_F08),
        Err(EvalError::MissingFscore { threshold: 0.8 })
    );
    // No thresholds: always correct.
    assert!(correct(&errors(9.0, 180.0, Some(0.0)), &Thresholds::default()).unwrap());
}

#[test]
fn threshold_sweeps() {
    let criteria = cpas_criteria();
    let names: Vec<&str> = criteria.iter().map(|g| g.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "correct_position",
            "correct_degree",
            "correct_fscore",
            "correct_10deg2cm",
            "correct_5deg1cm",
            "correct_10deg2cm06",
            "correct_5deg1cm08"
        ]
    );
    let lens: Vec<usize> = criteria.iter().map(ThresholdGrid::len).collect();
    assert_eq!(lens, [11, 21, 21, 1, 1, 1, 1]);
    assert_eq!(POSITION_SWEEP_M[3], 0.015);
    assert_eq!(DEGREE_SWEEP[20], 20.0);
    assert_eq!(FSCORE_SWEEP[12], 0.6);
    assert!(!criteria[0].needs_fscore() && criteria[2].needs_fscore());

    // 1.2 cm, 3.5°, F 0.62.
    let e = errors(0.012, 3.5, Some(0.62));
    let position = criteria[0].evaluate(&e).unwrap();
    let expected: Vec<bool> = POSITION_SWEEP_M.iter().map(|&t| t >= 0.015).collect();
    assert_eq!(position, expected);
    let degree = criteria[1].evaluate(&e).unwrap();
    assert_eq!(degree.iter().position(|&c| c), Some(4));
    assert!(degree[4..].iter().all(|&c| c));
    let f = criteria[2].evaluate(&e).unwrap();
    assert_eq!(f.iter().filter(|&&c| c).count(), 13, "0, 0.05, …, 0.6 pass");

    // A 2-D grid: position slowest, F-score fastest.
    let grid = ThresholdGrid {
        name: "grid".into(),
        position_m: vec![Some(0.01), Some(0.02)],
        orientation_deg: vec![None],
        fscore: vec![Some(0.5), Some(0.7), None],
    };
    assert_eq!(
        grid.cells()[1],
        Thresholds {
            position_m: Some(0.01),
            orientation_deg: None,
            fscore: Some(0.7)
        }
    );
    assert_eq!(
        grid.evaluate(&e).unwrap(),
        [false, false, false, true, false, true]
    );
}

#[test]
fn aggregation_is_instance_weighted() {
    let mut counts =
        CorrectnessCounts::new(ThresholdGrid::single("correct_5deg1cm", CORRECT_5DEG_1CM));
    for e in [
        errors(0.005, 1.0, None),
        errors(0.05, 1.0, None),
        errors(0.005, 9.0, None),
    ] {
        counts.add("mug", &e).unwrap();
    }
    counts.add("can", &errors(0.001, 2.0, None)).unwrap();
    assert_eq!(counts.categories().collect::<Vec<_>>(), ["can", "mug"]);
    assert_eq!(counts.category("mug").unwrap().fractions(), [1.0 / 3.0]);
    assert_eq!(counts.category("can").unwrap().fractions(), [1.0]);
    // 2 correct of 4 samples, not the mean of category fractions (2/3).
    assert_eq!(counts.all().fractions(), [0.5]);
    assert_eq!(counts.all().total, 4);
    assert!(counts.category("bowl").is_none());

    // A missing F-score is an error and counts nothing.
    let mut f = CorrectnessCounts::new(ThresholdGrid::single("f", CORRECT_5DEG_1CM_F08));
    assert!(f.add("mug", &errors(0.0, 0.0, None)).is_err());
    assert_eq!(f.all().total, 0);
    assert!(f.all().fractions()[0].is_nan());
}

/// Two triangles in z = 0 with areas 1 and 3.
fn two_triangles() -> TriangleMesh {
    TriangleMesh {
        vertices: vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(2.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(10.0, 0.0, 0.0),
            Point3::new(13.0, 0.0, 0.0),
            Point3::new(10.0, 2.0, 0.0),
        ],
        triangles: vec![[0, 1, 2], [3, 4, 5]],
        normals: vec![],
    }
}

/// A union with embedded faces, like the procedural shapes: the box [-1, 1]³ and the box [0.5, 1.5] ×
/// [-0.5, 0.5]² pushed into it (no coincident faces).
fn overlapping_boxes() -> TriangleMesh {
    let mut mesh = sdfest::synth::primitives::rounded_box(Vector3::new(1.0, 1.0, 1.0), 0.0, 1);
    let mut other = sdfest::synth::primitives::rounded_box(Vector3::new(0.5, 0.5, 0.5), 0.0, 1);
    other.map_vertices(|p| p + Vector3::new(1.0, 0.0, 0.0));
    mesh.append(&other);
    mesh
}

#[test]
fn outer_sampling_skips_faces_embedded_in_another_part() {
    let mesh = overlapping_boxes();
    let all = sample_surface(&mesh, 4000, 3).unwrap();
    let outer = sample_outer_surface(&mesh, 4000, 3).unwrap();
    assert_eq!(outer.len(), 4000);
    // The boxes' edges are rounded by 0.1 mm.
    const EDGE: f64 = 1e-3;
    let inside_union = |p: &Point3<f64>| {
        let in_big = p.coords.iter().all(|c| c.abs() < 1.0 - EDGE);
        let in_small =
            (p.x - 1.0).abs() < 0.5 - EDGE && p.y.abs() < 0.5 - EDGE && p.z.abs() < 0.5 - EDGE;
        in_big || in_small
    };
    assert!(!outer.iter().any(inside_union));
    // Plain sampling lands on the embedded faces: area 4 (the small box's inner face and half its sides, the
    // big box's face patch inside the small one) of 30.
    let embedded = all.iter().filter(|p| inside_union(p)).count() as f64 / all.len() as f64;
    assert!((embedded - 4.0 / 30.0).abs() < 0.02, "{embedded}");
    // Still uniform by area on the union's boundary: the protruding part (x > 1) holds 3 of its 26.
    let protruding = outer.iter().filter(|p| p.x > 1.0 + EDGE).count() as f64 / outer.len() as f64;
    assert!((protruding - 3.0 / 26.0).abs() < 0.02, "{protruding}");
}

#[test]
fn outer_sampling_errors_on_inward_faces() {
    let mut mesh = overlapping_boxes();
    for t in &mut mesh.triangles {
        t.swap(1, 2);
    }
    assert!(matches!(
        sample_outer_surface(&mesh, 100, 0),
        Err(EvalError::NoOuterSurface { .. })
    ));
}

#[test]
fn sampling_is_area_uniform() {
    let mesh = two_triangles();
    let n = 40_000;
    let points = sample_surface(&mesh, n, 0).unwrap();
    assert_eq!(points.len(), n);
    let (small, large): (Vec<&Point3<f64>>, Vec<_>) = points.iter().partition(|p| p.x < 5.0);
    // 3σ of a binomial with p = 3/4 is 0.0065.
    let share = large.len() as f64 / n as f64;
    assert!(
        (share - 0.75).abs() < 0.0065,
        "share of the large triangle {share}"
    );
    // Every point inside its triangle (z = 0, barycentric in range).
    for p in &small {
        assert!(
            p.z == 0.0 && p.x >= 0.0 && p.y >= 0.0 && p.x / 2.0 + p.y <= 1.0 + 1e-12,
            "{p}"
        );
    }
    for p in &large {
        let (u, v) = ((p.x - 10.0) / 3.0, p.y / 2.0);
        assert!(
            p.z == 0.0 && u >= 0.0 && v >= 0.0 && u + v <= 1.0 + 1e-12,
            "{p}"
        );
    }
    // Uniform inside the triangle: the mean is the centroid, and the half nearest the right-angle corner
    // (u + v < 1/√2) holds half the area.
    let mean = small.iter().map(|p| p.coords).sum::<Vector3<f64>>() / small.len() as f64;
    assert!(
        (mean - Vector3::new(2.0 / 3.0, 1.0 / 3.0, 0.0)).norm() < 0.02,
        "{mean}"
    );
    let inner = small
        .iter()
        .filter(|p| p.x / 2.0 + p.y < std::f64::consts::FRAC_1_SQRT_2)
        .count() as f64
        / small.len() as f64;
    assert!((inner - 0.5).abs() < 0.03, "inner half {inner}");
}

#[test]
fn sampling_is_deterministic_per_seed() {
    let mesh = two_triangles();
    let a = sample_surface(&mesh, 1000, 7).unwrap();
    assert_eq!(a, sample_surface(&mesh, 1000, 7).unwrap());
    assert_ne!(a, sample_surface(&mesh, 1000, 8).unwrap());
    assert!(sample_surface(&mesh, 0, 7).unwrap().is_empty());
}

#[test]
fn sampling_rejects_bad_meshes() {
    assert_eq!(
        sample_surface(&TriangleMesh::default(), 10, 0),
        Err(EvalError::EmptyMesh)
    );
    let mut degenerate = two_triangles();
    degenerate.triangles = vec![[0, 0, 1], [3, 4, 3]];
    assert!(matches!(
        sample_surface(&degenerate, 10, 0),
        Err(EvalError::ZeroAreaMesh { .. })
    ));
    let mut bad_index = two_triangles();
    bad_index.triangles.push([0, 1, 9]);
    assert_eq!(
        sample_surface(&bad_index, 10, 0),
        Err(EvalError::VertexIndexOutOfRange {
            triangle: 2,
            vertex: 9,
            vertex_count: 6
        })
    );
    let mut nan = two_triangles();
    nan.vertices[4].y = f64::NAN;
    assert_eq!(
        sample_surface(&nan, 10, 0),
        Err(EvalError::NonFiniteVertex { vertex: 4 })
    );
    // A degenerate triangle among good ones is never sampled.
    let mut mixed = two_triangles();
    mixed.vertices.push(Point3::new(50.0, 0.0, 0.0));
    mixed.triangles.insert(1, [6, 6, 6]);
    assert!(
        sample_surface(&mixed, 2000, 1)
            .unwrap()
            .iter()
            .all(|p| p.x < 20.0)
    );
}

#[test]
fn sampled_surfaces_compare_as_expected() {
    // A unit square sampled twice: near-zero distances; the same square shifted 5 mm: accuracy ≈ 5 mm.
    let square = TriangleMesh {
        vertices: vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.1, 0.0, 0.0),
            Point3::new(0.1, 0.1, 0.0),
            Point3::new(0.0, 0.1, 0.0),
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        normals: vec![],
    };
    let gt = sample_surface(&square, 20_000, 1).unwrap();
    let rec = sample_surface(&square, 20_000, 2).unwrap();
    let m = PointMetrics::compute(&gt, &rec, &[], DistanceScale::Metric).unwrap();
    assert!(m.symmetric_chamfer < 5e-4, "{}", m.symmetric_chamfer);
    assert!(m.at_1cm.fscore > 0.999);
    let shifted: Vec<Point3<f64>> = rec
        .iter()
        .map(|p| p + Vector3::new(0.0, 0.0, 0.005))
        .collect();
    let s = PointMetrics::compute(&gt, &shifted, &[0.004, 0.006], DistanceScale::Metric).unwrap();
    assert!(
        (s.mean_accuracy - 0.005).abs() < 3e-4,
        "{}",
        s.mean_accuracy
    );
    assert_eq!(s.thresholds[0].fscore, 0.0);
    assert!(s.thresholds[1].fscore > 0.9);
}

#[test]
fn detection_counts_ignore_the_category_and_count_it_apart() {
    use sdfest::eval::scene::detection_counts;
    let sample = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop");
    let truth =
        sdfest::records::groundtruth::GroundTruth::read(&sample.join("groundtruth.json")).unwrap();
    let object = |i: usize, category: &str, dx: f64| {
        let g = &truth.objects[i];
        let mut pose = g.world_from_object;
        pose.translation[0] += dx;
        sdfest::export::SceneObject {
            track_id: i,
            category: category.into(),
            world_from_object: pose,
            scale_m: g.scale,
            latent: vec![0.0; 8],
            log_aspect: 0.0,
            extents_m: g.extents,
            mesh: None,
            score: 1.0,
            normalized_residual: 0.1,
            category_residuals: Vec::new(),
            class_probabilities: None,
            views_used: vec![0],
            residuals: Vec::new(),
            final_loss: 0.0,
            support_gap_m: None,
            init: sdfest::records::scene::InitRecord {
                method: "grid".into(),
                seed_frame: 0,
                peak_probability: 0.5,
                hypotheses: 1,
                start_prototype: None,
            },
            timings: Default::default(),
        }
    };
    // Object 0 found with its category, object 1 found as a mug, a prediction 1 m from anything.
    let objects = vec![
        object(0, &truth.objects[0].category, 0.01),
        object(1, "mug", -0.02),
        object(2, "laptop", 1.0),
    ];
    let scene = sdfest::export::SceneFile {
        schema: sdfest::export::SCENE_SCHEMA.into(),
        version: sdfest::export::SCENE_VERSION,
        source: String::new(),
        frames: 1,
        up: None,
        support_plane: None,
        objects,
        skipped: Vec::new(),
        warnings: Vec::new(),
        timings: Default::default(),
    };
    let d = detection_counts(&scene, &truth);
    assert_eq!(
        (d.predictions, d.objects, d.found, d.right_category),
        (3, 4, 2, 1)
    );
    assert!((d.precision() - 2.0 / 3.0).abs() < 1e-12);
    assert!((d.recall() - 0.5).abs() < 1e-12);
    assert!((d.category_accuracy() - 0.5).abs() < 1e-12);
}
