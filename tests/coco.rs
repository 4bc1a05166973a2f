//! External detections in COCO format: the mask encodings against pycocotools' own output
//! (`tests/fixtures/coco/`, written by `make_coco_fixtures.py`), the matching of images to frames, overlap by
//! score, the category map, and the errors of bad files.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests and benches stop at the line that failed

mod common;

use std::path::{Path, PathBuf};

use sdfest::io::coco::{CategoryMap, CocoDetections, DEFAULT_MIN_SCORE, Segmentation};
use sdfest::io::{ReadOptions, Sequence, open_source};
use serde_json::{Value, json};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/coco")
        .join(name)
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn rows_to_mask(case: &Value) -> Vec<bool> {
    case["mask_rows"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|r| r.as_str().unwrap().chars().map(|c| c == '1'))
        .collect()
}

fn size(case: &Value) -> (u32, u32) {
    (
        case["width"].as_u64().unwrap() as u32,
        case["height"].as_u64().unwrap() as u32,
    )
}

#[test]
fn rle_decodes_exactly_as_pycocotools_encoded_it() {
    let cases = read_json(&fixture("masks.json"));
    let cases = cases.as_array().unwrap();
    assert!(cases.len() >= 10);
    for case in cases {
        let (w, h) = size(case);
        let expected = rows_to_mask(case);
        for key in ["rle_compressed", "rle_uncompressed"] {
            let seg = Segmentation::parse(&case[key], key).unwrap();
            let mask = seg.decode(w, h).unwrap();
            assert_eq!(mask, expected, "{} ({key})", case["name"]);
            let area = mask.iter().filter(|&&m| m).count() as u64;
            assert_eq!(area, case["area"].as_u64().unwrap(), "{}", case["name"]);
        }
    }
}

#[test]
fn polygons_rasterize_exactly_as_pycocotools_rasterizes_them() {
    let cases = read_json(&fixture("polygons.json"));
    let cases = cases.as_array().unwrap();
    assert!(cases.len() >= 20);
    for case in cases {
        let (w, h) = size(case);
        let seg = Segmentation::parse(&case["polygons"], "polygons").unwrap();
        let mask = seg.decode(w, h).unwrap();
        let expected = rows_to_mask(case);
        let differ = mask.iter().zip(&expected).filter(|(a, b)| a != b).count();
        assert_eq!(differ, 0, "{}: {differ} pixels differ", case["name"]);
    }
}

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop")
}

/// A copy of the sample without its masks and detections.
fn sample_without_masks(dir: &Path) -> PathBuf {
    let seq = common::copy_sample(dir);
    std::fs::remove_dir_all(seq.join("masks")).unwrap();
    std::fs::remove_file(seq.join("detections.jsonl")).unwrap();
    seq
}

fn with_coco(seq: &Path, coco: &Path) -> Result<Sequence, sdfest::io::SequenceError> {
    let options = ReadOptions::default();
    let detections = CocoDetections::read(coco, &CategoryMap::default(), DEFAULT_MIN_SCORE)?;
    let source = detections.attach(open_source(seq, &options)?)?;
    Sequence::from_source(source, options.missing_pose)
}

#[test]
fn the_sample_s_masks_come_back_from_its_coco_file() {
    let tmp = tempfile::tempdir().unwrap();
    let bare = sample_without_masks(tmp.path());
    let native = Sequence::open(sample(), &ReadOptions::default()).unwrap();
    let coco = with_coco(&bare, &fixture("tabletop_coco.json")).unwrap();
    assert_eq!(native.len(), coco.len());
    for i in 0..native.len() {
        let a = native.frame(i).unwrap().masks.unwrap();
        let b = coco.frame(i).unwrap().masks.unwrap();
        assert_eq!(a.labels, b.labels, "frame {i}");
        let cats = |m: &sdfest::io::InstanceMasks| {
            let mut v: Vec<(u16, String)> = m
                .instances
                .iter()
                .map(|x| (x.label, x.category.clone()))
                .collect();
            v.sort();
            v
        };
        assert_eq!(cats(&a), cats(&b), "frame {i}");
    }
}

#[test]
fn in_an_mcap_recording_the_trailing_digits_name_the_frame() {
    let mcap = Path::new(env!("CARGO_MANIFEST_DIR")).join("sequences/tabletop.mcap");
    let native = Sequence::open(sample(), &ReadOptions::default()).unwrap();
    let coco = with_coco(&mcap, &fixture("tabletop_coco.json")).unwrap();
    for i in [0, 7, 29] {
        assert_eq!(
            native.frame(i).unwrap().masks.unwrap().labels,
            coco.frame(i).unwrap().masks.unwrap().labels,
            "frame {i}"
        );
    }
}

/// The sample's frame-0 image record and a dataset around `annotations`.
fn dataset(annotations: Value, categories: Value) -> Value {
    json!({
        "images": [{"id": 1, "file_name": "000000.png", "height": 240, "width": 320}],
        "categories": categories,
        "annotations": annotations,
    })
}

/// A rectangle as an uncompressed RLE of the 320×240 sample: columns `x0..x1`, rows `y0..y1`.
fn rect_rle(x0: u32, x1: u32, y0: u32, y1: u32) -> Value {
    let (w, h) = (320u32, 240u32);
    let mut counts = Vec::new();
    let mut current = false;
    let mut run = 0u32;
    for x in 0..w {
        for y in 0..h {
            let v = (x0..x1).contains(&x) && (y0..y1).contains(&y);
            if v != current {
                counts.push(run);
                current = v;
                run = 0;
            }
            run += 1;
        }
    }
    counts.push(run);
    json!({"size": [h, w], "counts": counts})
}

fn write(dir: &Path, name: &str, v: &Value) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, serde_json::to_string(v).unwrap()).unwrap();
    p
}

#[test]
fn overlapping_masks_go_to_the_higher_score() {
    let tmp = tempfile::tempdir().unwrap();
    let bare = sample_without_masks(tmp.path());
    let cats =
        json!([{"id": 1, "name": "cup"}, {"id": 2, "name": "bottle"}, {"id": 3, "name": "chair"}]);
    let anns = json!([
        {"image_id": 1, "category_id": 1, "score": 0.6, "segmentation": rect_rle(10, 50, 10, 50)},
        {"image_id": 1, "category_id": 2, "score": 0.9, "segmentation": rect_rle(30, 70, 30, 70)},
        // Entirely inside the bottle, lower score: gone.
        {"image_id": 1, "category_id": 1, "score": 0.7, "segmentation": rect_rle(40, 60, 40, 60)},
        {"image_id": 1, "category_id": 3, "score": 0.99, "segmentation": rect_rle(100, 120, 100, 120)},
        {"image_id": 1, "category_id": 2, "score": 0.2, "segmentation": rect_rle(200, 220, 100, 120)},
    ]);
    let path = write(tmp.path(), "d.json", &dataset(anns, cats));
    let d = CocoDetections::read(&path, &CategoryMap::default(), DEFAULT_MIN_SCORE).unwrap();
    assert_eq!(d.stats().kept, 3);
    assert_eq!(d.stats().unmapped.get("chair"), Some(&1));
    assert_eq!(d.stats().below_score, 1);
    let seq = Sequence::from_source(
        d.attach(open_source(&bare, &ReadOptions::default()).unwrap())
            .unwrap(),
        Default::default(),
    )
    .unwrap();
    let frame = seq.frame(0).unwrap();
    let m = frame.masks.unwrap();
    let at = |x: u32, y: u32| m.labels.get(x, y);
    let mug = m.instances.iter().find(|i| i.category == "mug").unwrap();
    let bottle = m.instances.iter().find(|i| i.category == "bottle").unwrap();
    assert_eq!(m.instances.len(), 2, "{:?}", m.instances);
    assert_eq!(at(35, 35), bottle.label, "the overlap is the bottle's");
    assert_eq!(at(15, 15), mug.label);
    assert_eq!(at(110, 110), 0, "a chair is not mapped");
    assert!((mug.score - 0.6).abs() < 1e-6);
    // Frames the file does not list have no detections, and the run is told.
    assert!(seq.frame(1).unwrap().masks.unwrap().instances.is_empty());
    assert!(
        seq.warnings()
            .iter()
            .any(|w| w.contains("29 of 30 frames have no image")),
        "{:?}",
        seq.warnings()
    );
}

#[test]
fn a_results_list_uses_coco_s_category_ids_and_numeric_stems() {
    let tmp = tempfile::tempdir().unwrap();
    let bare = sample_without_masks(tmp.path());
    // Ultralytics' save_json: image_id is the numeric stem, category_id COCO's (47 = cup).
    let results = json!([
        {"image_id": 3, "category_id": 47, "score": 0.8, "segmentation": rect_rle(10, 20, 10, 20), "bbox": [10, 10, 10, 10]},
        {"image_id": 3, "category_id": 62, "score": 0.8, "segmentation": rect_rle(40, 60, 10, 20)},
    ]);
    let path = write(tmp.path(), "r.json", &results);
    let seq = with_coco(&bare, &path).unwrap();
    let m = seq.frame(3).unwrap().masks.unwrap();
    assert_eq!(m.instances.len(), 1);
    assert_eq!(m.instances[0].category, "mug");
    assert_eq!(m.labels.get(15, 15), m.instances[0].label);
}

#[test]
fn a_category_map_file_replaces_the_default() {
    let tmp = tempfile::tempdir().unwrap();
    let map = tmp.path().join("map.toml");
    std::fs::write(&map, "\"wine glass\" = \"mug\"\nvase = \"bottle\"\n").unwrap();
    let m = CategoryMap::read(&map).unwrap();
    assert_eq!(m.get("Wine Glass"), Some("mug"));
    assert_eq!(m.get("cup"), None);
    std::fs::write(&map, "cup = 3\n").unwrap();
    let e = CategoryMap::read(&map).unwrap_err().to_string();
    assert!(e.contains("map.toml") && e.contains("'cup'"), "{e}");
}

fn error_of(tmp: &Path, file: &Value) -> String {
    let bare = tmp.join("seq");
    if !bare.exists() {
        sample_without_masks(tmp);
    }
    let path = write(tmp, "bad.json", file);
    let err = match with_coco(&bare, &path) {
        Err(e) => e.to_string(),
        // Mask problems that need the frame (its size) surface when the frame is loaded.
        Ok(seq) => seq
            .frame(0)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default(),
    };
    assert!(err.contains("bad.json"), "names the file: {err}");
    err
}

#[test]
fn bad_files_get_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let cats = json!([{"id": 1, "name": "cup"}]);
    // An image that is not a frame of the sequence.
    let mut d = dataset(json!([]), cats.clone());
    d["images"][0]["file_name"] = json!("rgb/000999.png");
    let e = error_of(tmp.path(), &d);
    assert!(
        e.contains("000999") && e.contains("matches no frame"),
        "{e}"
    );
    // RLE counts that do not cover the size.
    let mut rle = rect_rle(10, 20, 10, 20);
    rle["counts"][0] = json!(rle["counts"][0].as_u64().unwrap() - 1);
    let e = error_of(
        tmp.path(),
        &dataset(
            json!([{"image_id": 1, "category_id": 1, "segmentation": rle}]),
            cats.clone(),
        ),
    );
    assert!(e.contains("annotations[0]") && e.contains("76799"), "{e}");
    // An RLE of another image size.
    let small = json!({"size": [24, 32], "counts": [768]});
    let e = error_of(
        tmp.path(),
        &dataset(
            json!([{"image_id": 1, "category_id": 1, "segmentation": small}]),
            cats.clone(),
        ),
    );
    assert!(e.contains("32x24") && e.contains("320x240"), "{e}");
    // A polygon outside the image.
    let poly = json!([[10.0, 10.0, 400.0, 10.0, 50.0, 60.0]]);
    let e = error_of(
        tmp.path(),
        &dataset(
            json!([{"image_id": 1, "category_id": 1, "segmentation": poly}]),
            cats.clone(),
        ),
    );
    assert!(e.contains("vertex 1") && e.contains("outside"), "{e}");
    // A category the file does not declare, and a damaged compressed RLE.
    let e = error_of(
        tmp.path(),
        &dataset(
            json!([{"image_id": 1, "category_id": 5, "segmentation": rect_rle(0, 1, 0, 1)}]),
            cats.clone(),
        ),
    );
    assert!(e.contains("category_id 5"), "{e}");
    let e = error_of(
        tmp.path(),
        &dataset(
            json!([{"image_id": 1, "category_id": 1, "segmentation": {"size": [240, 320], "counts": "0P"}}]),
            cats.clone(),
        ),
    );
    assert!(e.contains("ends inside a count"), "{e}");
    let e = error_of(tmp.path(), &json!({"images": 3}));
    assert!(e.contains("'images' must be a list"), "{e}");
}

fn objects_of(scene: &Path) -> Vec<(String, Vec<f64>, f64)> {
    let s = read_json(scene);
    s["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            let t = o["world_from_object"]["translation"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            (
                o["category"].as_str().unwrap().to_string(),
                t,
                o["scale_m"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn map_with_coco_masks_gives_the_map_of_the_native_masks() {
    let tmp = tempfile::tempdir().unwrap();
    let bare = sample_without_masks(tmp.path());
    let run = |args: &[&str], out: &Path| {
        let o = common::sdfest()
            .arg("map")
            .args(args)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let native_out = tmp.path().join("native");
    let coco_out = tmp.path().join("coco");
    run(&[sample().to_str().unwrap()], &native_out);
    let fixture = fixture("tabletop_coco.json");
    run(
        &[bare.to_str().unwrap(), "--coco", fixture.to_str().unwrap()],
        &coco_out,
    );
    let a = objects_of(&native_out.join("scene.json"));
    let b = objects_of(&coco_out.join("scene.json"));
    assert_eq!(a.len(), 4);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.0, y.0);
        let d: f64 = x.1.iter().zip(&y.1).map(|(p, q)| (p - q).powi(2)).sum();
        assert!(d.sqrt() < 1e-6, "{x:?} vs {y:?}");
        assert!((x.2 - y.2).abs() < 1e-6, "{x:?} vs {y:?}");
    }
    // Without the file, the bare copy falls back to the embedded detector: a different map.
    let mut args = vec![bare.to_str().unwrap(), "--coco"];
    let missing = tmp.path().join("missing.json");
    args.push(missing.to_str().unwrap());
    let o = common::sdfest()
        .arg("map")
        .args(&args)
        .arg("--out")
        .arg(tmp.path().join("never"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.json"));
    assert!(!tmp.path().join("never").exists());
}
