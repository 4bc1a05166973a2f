//! The synthetic world: scenes are deterministic, their ground truth reprojects onto the masks, the
//! multi-view protocol places the camera as method §8 says, and impossible scenes are clear errors.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

use std::path::Path;

use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use sdfest::geometry::{PinholeCamera, Similarity};
use sdfest::io::{ReadOptions, Sequence};
use sdfest::mesh::io::load_mesh;
use sdfest::records::groundtruth::GroundTruth;
use sdfest::synth::ShapeFamily;
use sdfest::synth::scene::{Scene, SceneError, SceneSpec};
use sdfest::synth::sensor::SensorModel;

fn small_spec(seed: u64) -> SceneSpec {
    SceneSpec {
        objects: 3,
        frames: 3,
        seed,
        camera: PinholeCamera::new(320, 240, 262.5, 262.5, 159.5, 119.5),
        ..SceneSpec::default()
    }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for entry in walk(dir) {
        let rel = entry.strip_prefix(dir).unwrap().display().to_string();
        out.push((rel, std::fs::read(&entry).unwrap()));
    }
    out.sort();
    out
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p))
        } else {
            out.push(p)
        }
    }
    out
}

#[test]
fn same_seed_gives_identical_output_and_another_seed_differs() {
    let tmp = tempfile::tempdir().unwrap();
    let write = |name: &str, seed: u64| {
        let scene = Scene::generate(&small_spec(seed)).unwrap();
        let dir = tmp.path().join(name);
        scene
            .write(
                Some(&dir),
                Some(&tmp.path().join(format!("{name}.mcap"))),
                &|_, _| {},
            )
            .unwrap();
        dir
    };
    let a = write("a", 5);
    let b = write("b", 5);
    let c = write("c", 6);
    assert_eq!(files(&a), files(&b));
    assert_eq!(
        std::fs::read(tmp.path().join("a.mcap")).unwrap(),
        std::fs::read(tmp.path().join("b.mcap")).unwrap()
    );
    assert_ne!(files(&a), files(&c));
    // The MCAP holds the same frames as the folder.
    let from_folder = Sequence::open(&a, &ReadOptions::default()).unwrap();
    let from_mcap = Sequence::open(tmp.path().join("a.mcap"), &ReadOptions::default()).unwrap();
    assert_eq!(from_folder.len(), from_mcap.len());
    for i in 0..from_folder.len() {
        let (f, m) = (from_folder.frame(i).unwrap(), from_mcap.frame(i).unwrap());
        assert_eq!(f.depth, m.depth);
        assert_eq!(
            f.masks.as_ref().unwrap().labels,
            m.masks.as_ref().unwrap().labels
        );
        let (pf, pm) = (f.world_from_camera.unwrap(), m.world_from_camera.unwrap());
        assert!((pf.translation.vector - pm.translation.vector).norm() < 1e-6);
    }
}

/// Z-buffer rasterization of triangle meshes (pixel centres, linear depth), independent of the ray caster.
fn rasterize(camera: &PinholeCamera, meshes: &[(u16, Vec<[Point3<f64>; 3]>)]) -> Vec<u16> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut zbuf = vec![f64::INFINITY; w * h];
    let mut labels = vec![0u16; w * h];
    for (label, tris) in meshes {
        for t in tris {
            if t.iter().any(|p| p.z <= 1e-3) {
                continue;
            }
            let q: Vec<(f64, f64, f64)> = t
                .iter()
                .map(|p| {
                    let uv = camera.project(p).unwrap();
                    (uv.x, uv.y, p.z)
                })
                .collect();
            let (u0, u1) = (
                q.iter().map(|p| p.0).fold(f64::INFINITY, f64::min),
                q.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max),
            );
            let (v0, v1) = (
                q.iter().map(|p| p.1).fold(f64::INFINITY, f64::min),
                q.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max),
            );
            let area =
                (q[1].0 - q[0].0) * (q[2].1 - q[0].1) - (q[2].0 - q[0].0) * (q[1].1 - q[0].1);
            if area.abs() < 1e-12 {
                continue;
            }
            for v in (v0.ceil().max(0.0) as usize)
                ..=(v1.floor().min(h as f64 - 1.0).max(-1.0) as i64).max(-1) as usize
            {
                for u in (u0.ceil().max(0.0) as usize)..=(u1.floor().min(w as f64 - 1.0)) as usize {
                    let (x, y) = (u as f64, v as f64);
                    let e = |a: usize, b: usize| {
                        (q[b].0 - q[a].0) * (y - q[a].1) - (q[b].1 - q[a].1) * (x - q[a].0)
                    };
                    let (w0, w1, w2) = (e(1, 2) / area, e(2, 0) / area, e(0, 1) / area);
                    if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                        continue;
                    }
                    let z = w0 * q[0].2 + w1 * q[1].2 + w2 * q[2].2;
                    if z < zbuf[v * w + u] {
                        zbuf[v * w + u] = z;
                        labels[v * w + u] = *label;
                    }
                }
            }
        }
    }
    labels
}

#[test]
fn ground_truth_reprojects_onto_the_masks() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = SceneSpec {
        sensor: SensorModel::exact(),
        ..small_spec(11)
    };
    let dir = tmp.path().join("seq");
    Scene::generate(&spec)
        .unwrap()
        .write(Some(&dir), None, &|_, _| {})
        .unwrap();
    let gt = GroundTruth::read(&dir.join("groundtruth.json")).unwrap();
    assert_eq!(gt.objects.len(), 3);
    let seq = Sequence::open(&dir, &ReadOptions::default()).unwrap();
    let meshes: Vec<_> = gt
        .objects
        .iter()
        .map(|o| {
            let mesh = load_mesh(&dir.join(&o.mesh)).unwrap();
            (o.id, mesh, o.world_from_object.to_isometry().unwrap())
        })
        .collect();
    let mut checked = 0;
    for i in 0..seq.len() {
        let frame = seq.frame(i).unwrap();
        let camera_from_world = frame.world_from_camera.unwrap().inverse();
        let posed: Vec<(u16, Vec<[Point3<f64>; 3]>)> = meshes
            .iter()
            .map(|(id, m, world_from_object)| {
                let camera_from_object =
                    Similarity::new(camera_from_world * world_from_object, 1.0);
                let tris = m
                    .triangles
                    .iter()
                    .map(|t| {
                        m.corners(t)
                            .unwrap()
                            .map(|p| camera_from_object.transform_point(&p))
                    })
                    .collect();
                (*id, tris)
            })
            .collect();
        let raster = rasterize(&frame.camera, &posed);
        let masks = frame.masks.unwrap().labels;
        for (id, _, _) in &meshes {
            let inter = raster
                .iter()
                .zip(&masks.data)
                .filter(|(a, b)| *a == id && *b == id)
                .count();
            let union = raster
                .iter()
                .zip(&masks.data)
                .filter(|(a, b)| *a == id || *b == id)
                .count();
            if union < 200 {
                continue;
            }
            let iou = inter as f64 / union as f64;
            assert!(iou >= 0.98, "frame {i}, object {id}: IoU {iou:.4}");
            checked += 1;
        }
    }
    assert!(checked >= 6, "only {checked} object views checked");
}

#[test]
fn objects_rest_on_the_table_without_overlap() {
    let scene = Scene::generate(&SceneSpec {
        objects: 5,
        ..small_spec(3)
    })
    .unwrap();
    for o in &scene.objects {
        let lowest = o
            .mesh
            .vertices
            .iter()
            .map(|v| (o.world_from_object * v).z)
            .fold(f64::INFINITY, f64::min);
        assert!(
            lowest.abs() < 1e-9,
            "{}: lowest point at z = {lowest}",
            o.family
        );
        let up = o.world_from_object.rotation * Vector3::y();
        assert!(
            (up - Vector3::z()).norm() < 1e-9,
            "object y axis must point up"
        );
    }
    for (i, a) in scene.objects.iter().enumerate() {
        for b in &scene.objects[i + 1..] {
            let (ta, tb) = (
                a.world_from_object.translation.vector,
                b.world_from_object.translation.vector,
            );
            assert!((ta.xy() - tb.xy()).norm() > 0.05);
        }
    }
}

#[test]
fn impossible_scene_names_the_parameter() {
    let spec = SceneSpec {
        objects: 30,
        table_size_m: (0.4, 0.4),
        ..small_spec(1)
    };
    let e = Scene::generate(&spec)
        .err()
        .expect("30 objects cannot fit on a 0.4 m table");
    assert!(matches!(e, SceneError::CannotPlace { .. }));
    assert!(e.to_string().contains("--objects"), "{e}");
    let e = Scene::generate(&SceneSpec {
        frames: 0,
        ..small_spec(1)
    })
    .err()
    .unwrap();
    assert!(e.to_string().contains("frames"), "{e}");
}

#[test]
fn multiview_protocol_cameras_look_at_the_object_from_30_cm() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mesh = ShapeFamily::Mug.generate(&mut rng);
    let frames = sdfest::synth::multiview::render_views(&mesh, "mug", 3, &mut rng).unwrap();
    assert_eq!(frames.len(), 3);
    for f in &frames {
        let pose = f.world_from_camera.unwrap();
        assert!((pose.translation.vector.norm() - 0.3).abs() < 1e-12);
        // The object's centre (world origin) is on the optical axis.
        let c = pose.inverse() * Point3::origin();
        assert!(c.x.abs() < 1e-12 && c.y.abs() < 1e-12 && (c.z - 0.3).abs() < 1e-12);
        let (lo, hi) = f.depth.range().unwrap();
        assert!(lo > 0.2 && hi < 0.4, "depth {lo}..{hi}");
        let mask = &f.masks.as_ref().unwrap().labels;
        assert_eq!(
            mask.data.iter().filter(|&&l| l == 1).count(),
            f.depth.valid_count()
        );
    }
}

#[test]
fn distractors_are_rendered_but_never_masked_and_leave_the_objects_where_they_were() {
    let plain = Scene::generate(&small_spec(11)).unwrap();
    let clutter = Scene::generate(&SceneSpec {
        distractors: 5,
        table_size_m: (1.2, 0.9),
        ..small_spec(11)
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let plain = Scene::generate(&SceneSpec {
        table_size_m: (1.2, 0.9),
        ..plain.spec.clone()
    })
    .unwrap();
    assert_eq!(clutter.distractors.len(), 5);
    for (a, b) in plain.objects.iter().zip(&clutter.objects) {
        assert_eq!(a.world_from_object, b.world_from_object);
    }
    assert_eq!(plain.trajectory, clutter.trajectory);
    let objects = clutter.objects.len() as u16;
    let mut distractor_pixels = 0;
    for k in 0..clutter.spec.frames {
        let (frame, all) = clutter.render_frame_labelled(k);
        let masks = frame.masks.unwrap();
        assert!(masks.labels.data.iter().all(|&l| l <= objects));
        assert!(masks.instances.iter().all(|i| i.label <= objects));
        distractor_pixels += all.data.iter().filter(|&&l| l > objects).count();
    }
    assert!(distractor_pixels > 1000, "{distractor_pixels}");
    let gt = clutter.ground_truth("meshes");
    assert_eq!(gt.distractors.len(), 5);
    assert!(gt.distractors.iter().all(|d| d.id > objects));
}

#[test]
fn broadened_scenes_draw_some_variants_in_place_of_the_classic_shapes() {
    use sdfest::synth::scene::ShapeSource;
    let spec = SceneSpec {
        objects: 12,
        table_size_m: (2.0, 2.0),
        ..small_spec(5)
    };
    let classic = Scene::generate(&spec).unwrap();
    let broad = Scene::generate(&SceneSpec {
        shapes: ShapeSource::Broadened,
        ..spec
    })
    .unwrap();
    let differ = classic
        .objects
        .iter()
        .zip(&broad.objects)
        .filter(|(a, b)| {
            assert_eq!((a.family, a.shape_index), (b.family, b.shape_index));
            a.mesh.vertices.len() != b.mesh.vertices.len() || a.mesh.vertices != b.mesh.vertices
        })
        .count();
    // 35 % variants: of 12 objects, at least one and not all.
    assert!(differ > 0 && differ < 12, "{differ} of 12 differ");
}
