//! The whole `map` of a sensor-resolution scan, timed per stage, for the coarse-to-fine schedule and the
//! reference schedule (every hypothesis and the joint fit at full resolution) in the same run, each map
//! scored against the scene's ground truth:
//!
//! - a 640×480, 24-frame, 4-object tabletop orbit with the sensor model's depth noise and recorded masks,
//!   generated here by `synth` (scene seed [`SCENE_SEED`], held-out procedural shapes);
//! - the shipped sample `sequences/tabletop.mcap` (320×240, 4 objects), end to end (read, map, export).
//!
//! The schedules alternate within each run, so that both see the same machine state.
//!
//! ```sh
//! cargo bench --bench map_speed                 # 2 runs of each
//! cargo bench --bench map_speed -- --runs 3
//! ```
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)] // a bench stops at the line that failed
use std::path::{Path, PathBuf};
use std::time::Instant;

use sdfest::eval::Thresholds;
use sdfest::eval::scene::{SceneEvaluation, evaluate_scene_with};
use sdfest::export::scene_file::object_meshes;
use sdfest::io::{ReadOptions, Sequence};
use sdfest::map::{FitSchedule, MapSettings, Mapper, NoProgress};
use sdfest::records::GroundTruth;
use sdfest::shape::registry::ModelRegistry;
use sdfest::synth::scene::{Scene, SceneSpec};

/// Scene seed of the generated scan.
const SCENE_SEED: u64 = 3;
/// Frames of the generated scan.
const FRAMES: usize = 24;
/// Surface points per shape for the F-score.
const EVAL_POINTS: usize = 10_000;

struct Timing {
    detect: f64,
    track: f64,
    init: f64,
    fit: f64,
    export: f64,
    total: f64,
    objects: usize,
    ten_two: f64,
    five_one: f64,
    fscore: f64,
}

fn mean_fscore(evaluation: &SceneEvaluation) -> f64 {
    let f: Vec<f64> = evaluation
        .matched
        .iter()
        .filter_map(|m| m.shape.map(|s| s.fscore_1cm))
        .collect();
    f.iter().sum::<f64>() / f.len().max(1) as f64
}

/// Reads, maps, exports (to `out`) and evaluates one sequence; the total includes reading the recording.
fn run(mapper: &Mapper, input: &Path, truth: &GroundTruth, truth_dir: &Path, out: &Path) -> Timing {
    let started = Instant::now();
    let sequence = Sequence::open(input, &ReadOptions::default()).expect("sequence opens");
    let result = mapper.map(&sequence, &NoProgress).expect("map");
    let export_started = Instant::now();
    let _ = std::fs::remove_dir_all(out);
    std::fs::create_dir_all(out).expect("output folder");
    let (scene, _) =
        sdfest::export::write_map(out, &result, Some(&sequence), "bench").expect("export");
    let export = export_started.elapsed().as_secs_f64();
    let total = started.elapsed().as_secs_f64();
    let evaluation = evaluate_scene_with(
        &scene,
        &object_meshes(&result),
        truth,
        truth_dir,
        EVAL_POINTS,
        0,
    );
    let t = &result.timings;
    Timing {
        detect: t.detect_s,
        track: t.track_s,
        init: t.init_s,
        fit: t.fit_s,
        export,
        total,
        objects: result.objects.len(),
        ten_two: evaluation.correct_fraction(&Thresholds::pose(0.02, 10.0)),
        five_one: evaluation.correct_fraction(&Thresholds::pose(0.01, 5.0)),
        fscore: mean_fscore(&evaluation),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// Prints the table of one input: the median of each stage over the runs, per schedule, and the ratios.
fn report(title: &str, names: &[&str], timings: &[Vec<Timing>]) {
    println!("\n### {title}\n");
    println!(
        "| schedule | runs | read + detect (s) | track (s) | init (s) | fit (s) | fit per object (s) | export (s) | total (s) | 10° 2 cm | 5° 1 cm | mean F@1cm |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let med = |ts: &Vec<Timing>, f: &dyn Fn(&Timing) -> f64| median(ts.iter().map(f).collect());
    for (name, ts) in names.iter().zip(timings) {
        let objects = ts[0].objects.max(1) as f64;
        println!(
            "| {name} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.3} |",
            ts.len(),
            med(ts, &|t| t.detect),
            med(ts, &|t| t.track),
            med(ts, &|t| t.init),
            med(ts, &|t| t.fit),
            med(ts, &|t| t.fit) / objects,
            med(ts, &|t| t.export),
            med(ts, &|t| t.total),
            med(ts, &|t| t.ten_two),
            med(ts, &|t| t.five_one),
            med(ts, &|t| t.fscore),
        );
    }
    if let [new, reference] = timings {
        let ratio = |f: &dyn Fn(&Timing) -> f64| med(reference, f) / med(new, f);
        println!(
            "\nreference / coarse-to-fine: fit {:.1}×, total {:.1}×",
            ratio(&|t| t.fit),
            ratio(&|t| t.total)
        );
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let runs = args
        .iter()
        .position(|a| a == "--runs")
        .and_then(|i| args.get(i + 1))
        .and_then(|r| r.parse::<usize>().ok())
        .unwrap_or(2)
        .max(1);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = std::env::temp_dir().join(format!("sdfest-bench-map-speed-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);

    // The generated 640×480 scan: sensor noise on (the default sensor model), recorded masks.
    let spec = SceneSpec {
        seed: SCENE_SEED,
        frames: FRAMES,
        ..SceneSpec::default()
    };
    let scene = Scene::generate(&spec).expect("scene generates");
    let scan = tmp.join("scan");
    scene
        .write(Some(&scan), None, &|_, _| {})
        .expect("scene writes");
    let scan_truth = GroundTruth::read(&scan.join("groundtruth.json")).expect("ground truth");
    let sample = root.join("sequences/tabletop.mcap");
    let sample_truth =
        GroundTruth::read(&root.join("sequences/tabletop.groundtruth.json")).expect("ground truth");

    let registry = ModelRegistry::new(root.join("models"));
    let names = ["coarse-to-fine", "reference"];
    let mappers: Vec<Mapper> = [FitSchedule::default(), FitSchedule::Reference]
        .into_iter()
        .map(|schedule| {
            Mapper::new(
                &registry,
                MapSettings {
                    schedule,
                    ..MapSettings::default()
                },
            )
            .expect("models load")
        })
        .collect();
    let inputs: [(&str, PathBuf, &GroundTruth, PathBuf); 2] = [
        (
            "640×480, 24 frames, 4 objects (generated, seed 3)",
            scan.clone(),
            &scan_truth,
            scan.clone(),
        ),
        (
            "shipped sample (sequences/tabletop.mcap, 320×240)",
            sample,
            &sample_truth,
            root.join("sequences"),
        ),
    ];
    let mut tables: Vec<Vec<Vec<Timing>>> = (0..inputs.len())
        .map(|_| (0..mappers.len()).map(|_| Vec::new()).collect())
        .collect();
    for r in 0..runs {
        for (i, (title, input, truth, truth_dir)) in inputs.iter().enumerate() {
            for (k, mapper) in mappers.iter().enumerate() {
                let t = run(mapper, input, truth, truth_dir, &tmp.join("out"));
                eprintln!(
                    "run {}/{runs} {title} {}: fit {:.2} s, total {:.2} s",
                    r + 1,
                    names[k],
                    t.fit,
                    t.total
                );
                tables[i][k].push(t);
            }
        }
    }
    println!(
        "\n{} logical CPUs; medians of {runs} run(s) per schedule, alternating.",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    for ((title, ..), timings) in inputs.iter().zip(&tables) {
        report(title, &names, timings);
    }
    let _ = std::fs::remove_dir_all(&tmp);
}
