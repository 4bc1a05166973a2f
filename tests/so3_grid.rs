//! SO(3) grid and HEALPix against the reference vectors of method §2 and §10.
#![allow(clippy::unwrap_used, clippy::expect_used)]
// tests and benches stop at the line that failed

// The reference vectors are printed floats, some of which happen to be close to π/4 or π/8.
#![allow(clippy::approx_constant)]

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, FRAC_PI_8, PI};

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rand::SeedableRng;
use sdfest::geometry::healpix::{HealpixNest, ang2pix_nest, pix2ang_nest};
use sdfest::geometry::so3_grid::{
    DEFAULT_UPRIGHT_KAPPA, PriorError, So3Grid, apply_prior, geodesic_angle, hopf_coordinates,
    random_uniform_quaternion, softmax, uniform_quaternion_from_uniforms, upright_prior,
};

fn read_rows(name: &str) -> Vec<Vec<f64>> {
    let path = format!(
        "{}/tests/fixtures/reference/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect()
}

fn xyzw(x: f64, y: f64, z: f64, w: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z))
}

fn neg(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(-q.into_inner())
}

fn check_table(resolution: u32, file: &str, cells: usize) {
    let grid = So3Grid::new(resolution).unwrap();
    let rows = read_rows(file);
    assert_eq!(grid.len(), cells);
    assert_eq!(rows.len(), cells);
    for (i, row) in rows.iter().enumerate() {
        let q = grid.quaternion_xyzw(i);
        for c in 0..4 {
            assert!(
                (q[c] - row[c]).abs() < 1e-12,
                "resol {resolution} cell {i}: {q:?} vs {row:?}"
            );
        }
    }
}

#[test]
fn resolution1_table() {
    check_table(1, "so3grid_resol1_quats_xyzw.txt", 576);
}

#[test]
fn resolution2_table() {
    check_table(2, "so3grid_resol2_quats_xyzw.txt", 4608);
}

#[test]
fn cell_counts() {
    for (r, n, n1, n2) in [
        (0, 72, 6, 12),
        (1, 576, 12, 48),
        (2, 4608, 24, 192),
        (3, 36864, 48, 768),
    ] {
        let g = So3Grid::new(r).unwrap();
        assert_eq!((g.len(), g.s1_len(), g.s2_len()), (n, n1, n2));
    }
    assert!(So3Grid::new(6).is_err());
}

#[test]
fn spec_quaternions_resolution1() {
    let g = So3Grid::new(1).unwrap();
    let expected: [(usize, [f64; 4]); 11] = [
        (
            0,
            [
                0.10657418966918726,
                0.3514685749104462,
                0.45804276457963344,
                0.8095113394900795,
            ],
        ),
        (
            1,
            [
                0.11915356637362927,
                0.10566243270259357,
                0.3943375672974065,
                0.9050611918283638,
            ],
        ),
        (
            2,
            [
                0.11915356637362927,
                0.35355339059327384,
                0.2041241452319315,
                0.9050611918283638,
            ],
        ),
        (
            3,
            [
                0.12777796459674925,
                0.12426290634657428,
                0.16194257245384608,
                0.970570000101407,
            ],
        ),
        (
            47,
            [
                0.0753593322145436,
                0.6477702898153841,
                -0.4970516253862972,
                0.5724109576008406,
            ],
        ),
        (
            48,
            [
                0.3124597141037825,
                0.2209423826903946,
                0.533402096794177,
                0.7543444794845715,
            ],
        ),
        (
            100,
            [
                0.49705162538629694,
                -0.5724109576008407,
                0.07535933221454362,
                0.6477702898153843,
            ],
        ),
        (
            287,
            [
                0.5724109576008406,
                0.6477702898153843,
                0.49705162538629694,
                0.07535933221454369,
            ],
        ),
        (
            288,
            [
                0.8095113394900795,
                -0.4580427645796334,
                0.3514685749104463,
                -0.10657418966918729,
            ],
        ),
        (
            300,
            [
                0.8095113394900795,
                0.35146857491044636,
                0.45804276457963333,
                -0.10657418966918729,
            ],
        ),
        (
            575,
            [
                0.07535933221454384,
                -0.49705162538629694,
                0.6477702898153843,
                -0.5724109576008406,
            ],
        ),
    ];
    for (i, e) in expected {
        let q = g.quaternion_xyzw(i);
        for c in 0..4 {
            assert!((q[c] - e[c]).abs() < 1e-12, "cell {i}");
        }
    }
    let g2 = So3Grid::new(2).unwrap();
    let expected2: [(usize, [f64; 4]); 4] = [
        (
            0,
            [
                0.049952465064018244,
                0.4256058935456869,
                0.4853105088969783,
                0.762127341438005,
            ],
        ),
        (
            1,
            [
                0.05340143139838603,
                0.288675134594813,
                0.5,
                0.8147483990725419,
            ],
        ),
        (
            192,
            [
                0.14900269466536958,
                0.35861904335558226,
                0.5367113268875492,
                0.7490871313243821,
            ],
        ),
        (
            4607,
            [
                0.042217538383032924,
                -0.5035836844747371,
                0.5742271380422398,
                -0.6441151652612628,
            ],
        ),
    ];
    for (i, e) in expected2 {
        let q = g2.quaternion_xyzw(i);
        for c in 0..4 {
            assert!((q[c] - e[c]).abs() < 1e-12, "resol 2 cell {i}");
        }
    }
}

#[test]
fn psi_values() {
    let g = So3Grid::new(1).unwrap();
    assert!((g.psi(0) - 0.2617993878).abs() < 1e-10);
    assert!((g.psi(1) - 0.7853981634).abs() < 1e-10);
    assert!((g.psi(2) - 1.3089969390).abs() < 1e-10);
    assert!((g.psi(11) - 6.0213859194).abs() < 1e-10);
    for k in 0..12 {
        assert!((g.psi(k) - (k as f64 * PI / 6.0 + PI / 12.0)).abs() < 1e-14);
    }
}

#[test]
fn nside2_centres() {
    let rows = read_rows("so3_nside2_nest_theta_phi.txt");
    assert_eq!(rows.len(), 48);
    for (j, row) in rows.iter().enumerate() {
        let (theta, phi) = pix2ang_nest(2, j as u64).unwrap();
        assert!(
            (theta - row[0]).abs() < 1e-12 && (phi - row[1]).abs() < 1e-12,
            "pixel {j}"
        );
        assert_eq!(ang2pix_nest(2, row[0], row[1]).unwrap(), j as u64);
    }
    let spec = [
        (1.2309594173407747, 0.7853981633974483),
        (0.8410686705679303, 1.1780972450961724),
        (0.8410686705679303, 0.39269908169872414),
        (0.4111378623223478, 0.7853981633974483),
    ];
    for (j, (t, p)) in spec.iter().enumerate() {
        let (theta, phi) = pix2ang_nest(2, j as u64).unwrap();
        assert!((theta - t).abs() < 1e-15 && (phi - p).abs() < 1e-15);
    }
}

#[test]
fn healpix_round_trips() {
    for nside in [1u64, 2, 4, 8, 16, 64] {
        let h = HealpixNest::new(nside).unwrap();
        let mut z_sum = 0.0;
        for pix in 0..h.npix() {
            let (theta, phi) = h.pix2ang(pix).unwrap();
            assert!(
                (0.0..=PI).contains(&theta) && (0.0..2.0 * PI).contains(&phi),
                "nside {nside} pix {pix}"
            );
            assert_eq!(h.ang2pix(theta, phi), pix, "nside {nside} pix {pix}");
            z_sum += theta.cos();
        }
        // Centres are symmetric about the equator.
        assert!(z_sum.abs() < 1e-9, "nside {nside}");
    }
}

#[test]
fn healpix_cells_are_equal_area() {
    // Monte-Carlo-free check: a fine uniform (z, φ) lattice lands equally often in every pixel.
    let h = HealpixNest::new(4).unwrap();
    let mut counts = vec![0usize; h.npix() as usize];
    let (nz, nphi) = (1200, 1200);
    for a in 0..nz {
        let z = -1.0 + (a as f64 + 0.5) * 2.0 / nz as f64;
        for b in 0..nphi {
            let phi = (b as f64 + 0.5) * 2.0 * PI / nphi as f64;
            counts[h.ang2pix(z.acos(), phi) as usize] += 1;
        }
    }
    let mean = (nz * nphi) as f64 / h.npix() as f64;
    for (pix, &c) in counts.iter().enumerate() {
        assert!(
            (c as f64 / mean - 1.0).abs() < 0.03,
            "pixel {pix}: {c} vs {mean}"
        );
    }
}

#[test]
fn index_round_trips() {
    for r in 0..=2 {
        let g = So3Grid::new(r).unwrap();
        for i in 0..g.len() {
            let q = g.quaternion(i);
            assert_eq!(g.index_of(&q), i, "resol {r} cell {i}");
            assert_eq!(g.index_of(&neg(&q)), i, "resol {r} cell {i} negated");
            assert_eq!(g.index_of_xyzw(g.quaternion_xyzw(i)).unwrap(), i);
        }
    }
}

#[test]
fn spec_quaternion_to_index() {
    let s = FRAC_PI_8.sin();
    let c = FRAC_PI_8.cos();
    type Case = ([f64; 4], (f64, f64, f64), usize, usize);
    let cases: [Case; 7] = [
        ([0.0, 0.0, 0.0, 1.0], (0.0, 0.0, 0.0), 3, 15),
        ([1.0, 0.0, 0.0, 0.0], (PI, 0.0, 0.0), 291, 2319),
        ([0.0, 1.0, 0.0, 0.0], (0.0, PI, 0.0), 32, 128),
        ([0.0, 0.0, 1.0, 0.0], (0.0, PI, 0.0), 32, 128),
        ([0.0, 0.0, s, c], (0.0, FRAC_PI_4, FRAC_PI_2), 6, 26),
        ([0.5, 0.5, 0.5, 0.5], (FRAC_PI_2, FRAC_PI_2, 0.0), 163, 1228),
        (
            [-0.5, 0.5, -0.5, 0.5],
            (3.0 * FRAC_PI_2, FRAC_PI_2, 0.0),
            451,
            3532,
        ),
    ];
    let g1 = So3Grid::new(1).unwrap();
    let g2 = So3Grid::new(2).unwrap();
    for (q, (psi, theta, phi), i1, i2) in cases {
        let uq = xyzw(q[0], q[1], q[2], q[3]);
        let (p, t, f) = hopf_coordinates(&uq);
        assert!(
            (p - psi).abs() < 1e-12 && (t - theta).abs() < 1e-12 && (f - phi).abs() < 1e-12,
            "{q:?}"
        );
        assert_eq!(g1.index_of(&uq), i1, "{q:?} resol 1");
        assert_eq!(g2.index_of(&uq), i2, "{q:?} resol 2");
        assert_eq!(g1.index_of(&neg(&uq)), i1, "-{q:?} resol 1");
        assert_eq!(g2.index_of(&neg(&uq)), i2, "-{q:?} resol 2");
    }
}

#[test]
fn spec_random_pairs() {
    let pairs: [([f64; 4], usize, usize); 10] = [
        (
            [
                -0.393941433984,
                0.019705204014,
                0.439800337160,
                -0.806844170183,
            ],
            57,
            614,
        ),
        (
            [
                -0.060933465011,
                -0.858702720707,
                0.286183869989,
                -0.420732150960,
            ],
            45,
            374,
        ),
        (
            [
                0.439130853407,
                -0.152857791921,
                0.129714425699,
                -0.875769808112,
            ],
            495,
            3901,
        ),
        (
            [
                -0.352291901577,
                0.540840435459,
                -0.022489262653,
                -0.763463340653,
            ],
            53,
            596,
        ),
        (
            [
                -0.846881005627,
                0.030898509823,
                -0.359430194125,
                -0.390701650817,
            ],
            194,
            1545,
        ),
        (
            [
                -0.465047747141,
                0.730222056307,
                -0.054030266995,
                0.497581221120,
            ],
            449,
            3525,
        ),
        (
            [
                -0.251243188283,
                0.355892714655,
                0.836603446144,
                -0.332132368035,
            ],
            138,
            937,
        ),
        (
            [
                -0.308578555660,
                0.418267291007,
                -0.781857524747,
                -0.344282673477,
            ],
            129,
            1093,
        ),
        (
            [
                0.429633754887,
                0.585894291839,
                0.276168502784,
                -0.629184927921,
            ],
            462,
            3771,
        ),
        (
            [
                -0.324219459831,
                0.532911595317,
                -0.162791875157,
                0.764451292645,
            ],
            499,
            3917,
        ),
    ];
    let g1 = So3Grid::new(1).unwrap();
    let g2 = So3Grid::new(2).unwrap();
    for (q, i1, i2) in pairs {
        let neg_q = [-q[0], -q[1], -q[2], -q[3]];
        assert_eq!(g1.index_of_xyzw(q).unwrap(), i1, "{q:?}");
        assert_eq!(g2.index_of_xyzw(q).unwrap(), i2, "{q:?}");
        assert_eq!(g1.index_of_xyzw(neg_q).unwrap(), i1, "-{q:?}");
        assert_eq!(g2.index_of_xyzw(neg_q).unwrap(), i2, "-{q:?}");
    }
    assert!(g1.index_of_xyzw([0.0; 4]).is_err());
    assert!(g1.index_of_xyzw([f64::NAN, 0.0, 0.0, 1.0]).is_err());
}

#[test]
fn spacing_statistics() {
    let g = So3Grid::new(1).unwrap();
    let s = g.spacing();
    let (min, max, mean) = (s.min.to_degrees(), s.max.to_degrees(), s.mean.to_degrees());
    assert!((min - 27.84).abs() < 0.005, "min {min}");
    assert!((max - 30.00).abs() < 0.005, "max {max}");
    assert!((mean - 29.26).abs() < 0.005, "mean {mean}");
}

#[test]
fn neighbours_are_symmetric_with_expected_counts() {
    for r in 0..=2 {
        let g = So3Grid::new(r).unwrap();
        let n1 = g.s1_len();
        let mut histogram = std::collections::BTreeMap::new();
        for a in 0..g.len() {
            let na = g.neighbours(a);
            assert!(!na.contains(&a));
            assert!(na.windows(2).all(|w| w[0] < w[1]), "sorted, unique");
            for &b in na {
                assert!(
                    g.neighbours(b).contains(&a),
                    "resol {r}: {b} in N({a}) but not {a} in N({b})"
                );
            }
            *histogram.entry(na.len()).or_insert(0usize) += 1;
        }
        println!("resol {r}: neighbour count histogram {histogram:?}");
        if r >= 1 {
            // Pixels with 8 (7) HEALPix neighbours give 9·3 − 1 = 26 (8·3 − 1 = 23) cells; the 4 south-pole
            // pixels' cells touch all 4·n1 south-pole cells as well.
            let regular =
                histogram.get(&26).copied().unwrap_or(0) + histogram.get(&23).copied().unwrap_or(0);
            assert_eq!(regular, g.len() - 4 * n1, "resol {r}");
            assert_eq!(
                histogram.get(&23).copied().unwrap_or(0),
                24 * n1,
                "resol {r}"
            );
        }
        // The south-pole cells, e.g. pixel 8·nside² (face 8, ix = iy = 0) at any ψ, form a clique.
        let (n_s2, nside2) = (g.s2_len(), g.s2_len() / 12);
        let south: Vec<usize> = (0..n1)
            .flat_map(|k| (8..12).map(move |f| k * n_s2 + f * nside2))
            .collect();
        for &a in &south {
            for &b in &south {
                assert!(a == b || g.neighbours(a).contains(&b), "resol {r}: {a} {b}");
            }
        }
    }
}

/// Bisects the geodesic from `a` to `b` (in different cells, close together) down to a pair of rotations
/// ~1e-13 rad apart in different cells.
fn boundary_pair(
    g: &So3Grid,
    mut a: UnitQuaternion<f64>,
    mut b: UnitQuaternion<f64>,
) -> (usize, usize) {
    let ca = g.index_of(&a);
    let mut cb = g.index_of(&b);
    for _ in 0..40 {
        let m = UnitQuaternion::new_normalize(a.into_inner() + b.into_inner());
        let cm = g.index_of(&m);
        if cm != ca {
            b = m;
            cb = cm;
        } else {
            a = m;
        }
    }
    (ca, cb)
}

#[test]
fn neighbours_cover_every_cell_boundary() {
    // Any two cells found on either side of a boundary point (rotations 1e-10 rad apart) are neighbours.
    for r in [1, 2] {
        let g = So3Grid::new(r).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7 + r as u64);
        let mut crossings = 0;
        for _ in 0..20_000 {
            let a = random_uniform_quaternion(&mut rng);
            let step = UnitQuaternion::from_scaled_axis(
                random_uniform_quaternion(&mut rng).scaled_axis() * 0.05,
            );
            let b = a * step;
            if g.index_of(&a) == g.index_of(&b) {
                continue;
            }
            let (ca, cb) = boundary_pair(&g, a, b);
            crossings += 1;
            assert!(
                g.neighbours(ca).contains(&cb),
                "resol {r}: {ca} | {cb} at {:?}",
                a.coords
            );
        }
        assert!(
            crossings > 1000,
            "resol {r}: only {crossings} boundary crossings tested"
        );
    }
}

#[test]
fn containing_cell_of_random_rotations() {
    // method §9.14: the containing cell is not always the one with the nearest centre. Away from the twisted
    // south-pole cells the nearest centre is still the containing cell or a neighbour of it.
    let g = So3Grid::new(1).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (mut not_nearest, mut not_neighbour, mut worst) = (0, 0, 0.0f64);
    let n = 5000;
    for _ in 0..n {
        let q = random_uniform_quaternion(&mut rng);
        let cell = g.index_of(&q);
        let distance = |c: usize| geodesic_angle(&g.quaternion(c), &q);
        let nearest = (0..g.len())
            .min_by(|&a, &b| distance(a).total_cmp(&distance(b)))
            .unwrap();
        worst = worst.max(distance(cell));
        if nearest != cell {
            not_nearest += 1;
            if !g.neighbours(cell).contains(&nearest) {
                not_neighbour += 1;
                let (_, theta, _) = hopf_coordinates(&q);
                assert!(theta > 2.0, "{:?}: θ = {theta}", q.coords);
            }
        }
    }
    println!(
        "of {n} rotations: containing cell not the nearest centre {not_nearest}, nearest not a neighbour \
         {not_neighbour}; largest distance to the containing cell's centre {:.1}°",
        worst.to_degrees()
    );
    assert!(not_neighbour * 50 < n);
}

#[test]
fn geodesic_angle_properties() {
    let a = xyzw(0.1, 0.2, 0.3, 0.9);
    let b = a * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.7);
    assert!((geodesic_angle(&a, &b) - 0.7).abs() < 1e-12);
    assert!((geodesic_angle(&a, &neg(&b)) - 0.7).abs() < 1e-12);
    assert!((geodesic_angle(&neg(&a), &b) - 0.7).abs() < 1e-12);
    assert!(geodesic_angle(&a, &a).abs() < 1e-12);
    let c = a * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI);
    assert!((geodesic_angle(&a, &c) - PI).abs() < 1e-12);
}

#[test]
fn prior_application() {
    let p = [0.5, 0.3, 0.2];
    let out = apply_prior(&p, &[1.0, 1.0, 2.0], None).unwrap();
    let expected = [0.5 / 1.2, 0.3 / 1.2, 0.4 / 1.2];
    for i in 0..3 {
        assert!((out[i] - expected[i]).abs() < 1e-15);
    }
    let out = apply_prior(&p, &[1.0, 1.0, 2.0], Some(&[1.0, 3.0, 2.0])).unwrap();
    let expected = [0.5 / 0.8, 0.1 / 0.8, 0.2 / 0.8];
    for i in 0..3 {
        assert!((out[i] - expected[i]).abs() < 1e-15);
    }
    // A uniform prior leaves the probabilities unchanged.
    let out = apply_prior(&p, &[3.0; 3], Some(&[0.1; 3])).unwrap();
    for i in 0..3 {
        assert!((out[i] - p[i]).abs() < 1e-15);
    }
    assert_eq!(
        apply_prior(&p, &[1.0; 2], None),
        Err(PriorError::LengthMismatch {
            what: "prior",
            expected: 3,
            found: 2
        })
    );
    assert!(matches!(
        apply_prior(&p, &[1.0, -1.0, 1.0], None),
        Err(PriorError::BadWeight {
            what: "prior",
            index: 1,
            ..
        })
    ));
    assert!(matches!(
        apply_prior(&[0.5, f64::NAN, 0.2], &[1.0; 3], None),
        Err(PriorError::BadWeight {
            what: "probabilities",
            index: 1,
            ..
        })
    ));
    assert!(matches!(
        apply_prior(&p, &[1.0; 3], Some(&[1.0, f64::INFINITY, 1.0])),
        Err(PriorError::BadWeight {
            what: "train prior",
            index: 1,
            ..
        })
    ));
    assert_eq!(
        apply_prior(&p, &[1.0; 3], Some(&[1.0, 0.0, 1.0])),
        Err(PriorError::ZeroTrainPrior { index: 1 })
    );
    assert_eq!(
        apply_prior(&[1.0, 0.0, 0.0], &[0.0, 1.0, 1.0], None),
        Err(PriorError::AllZero)
    );
}

#[test]
fn softmax_then_prior_on_grid() {
    let g = So3Grid::new(1).unwrap();
    let logits: Vec<f64> = (0..g.len())
        .map(|i| (i as f64 * 0.37).sin() * 5.0)
        .collect();
    let p = softmax(&logits);
    assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    let argmax = |v: &[f64]| (0..v.len()).max_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap();
    assert_eq!(argmax(&p), argmax(&logits));
    let post = apply_prior(&p, &vec![1.0; g.len()], None).unwrap();
    for i in 0..g.len() {
        assert!((post[i] - p[i]).abs() < 1e-15);
    }
}

#[test]
fn upright_prior_prefers_upright_cells() {
    let g = So3Grid::new(1).unwrap();
    let up = Vector3::new(0.0, 1.0, 0.0);
    let w = upright_prior(&g, &up, DEFAULT_UPRIGHT_KAPPA).unwrap();
    assert_eq!(w.len(), g.len());
    for (i, &wi) in w.iter().enumerate() {
        let tilt = (g.quaternion(i) * Vector3::y()).angle(&up);
        let expected = (DEFAULT_UPRIGHT_KAPPA * (tilt.cos() - 1.0)).exp();
        assert!((wi - expected).abs() < 1e-12 && wi > 0.0 && wi <= 1.0);
    }
    // The most upright cell outweighs an upside-down one by e^(2κ) at least roughly.
    let best = (0..g.len()).max_by(|&a, &b| w[a].total_cmp(&w[b])).unwrap();
    let worst = (0..g.len()).min_by(|&a, &b| w[a].total_cmp(&w[b])).unwrap();
    assert!((g.quaternion(best) * Vector3::y()).angle(&up) < 0.3);
    assert!((g.quaternion(worst) * Vector3::y()).angle(&up) > PI - 0.3);
    // Direction length does not matter; κ = 0 is uniform; bad inputs are errors.
    assert_eq!(
        upright_prior(&g, &(up * 3.0), DEFAULT_UPRIGHT_KAPPA).unwrap(),
        w
    );
    assert!(
        upright_prior(&g, &up, 0.0)
            .unwrap()
            .iter()
            .all(|&v| v == 1.0)
    );
    assert!(matches!(
        upright_prior(&g, &Vector3::zeros(), 1.0),
        Err(PriorError::BadUpDirection { .. })
    ));
    assert!(matches!(
        upright_prior(&g, &up, -1.0),
        Err(PriorError::BadConcentration { .. })
    ));
    assert!(matches!(
        upright_prior(&g, &up, f64::NAN),
        Err(PriorError::BadConcentration { .. })
    ));
}

#[test]
fn shoemake_quaternions() {
    let q = uniform_quaternion_from_uniforms(0.3, 0.1, 0.7);
    let a = 0.7f64.sqrt();
    let b = 0.3f64.sqrt();
    let t = 2.0 * PI;
    let e = [
        a * (t * 0.1).sin(),
        a * (t * 0.1).cos(),
        b * (t * 0.7).sin(),
        b * (t * 0.7).cos(),
    ];
    assert!((q.i - e[0]).abs() < 1e-15 && (q.j - e[1]).abs() < 1e-15);
    assert!((q.k - e[2]).abs() < 1e-15 && (q.w - e[3]).abs() < 1e-15);
    // Uniformity: every cell of the equal-volume grid receives about the same count.
    let g = So3Grid::new(0).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let n = 72_000;
    let mut counts = vec![0usize; g.len()];
    for _ in 0..n {
        counts[g.index_of(&random_uniform_quaternion(&mut rng))] += 1;
    }
    let mean = n as f64 / g.len() as f64;
    for (i, &c) in counts.iter().enumerate() {
        // 1000 expected per cell, σ ≈ 32; 5σ bound.
        assert!((c as f64 - mean).abs() < 160.0, "cell {i}: {c}");
    }
}
