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
//! With `--baseline-binary PATH --baseline-root DIR`, the same two inputs are also mapped by whole
//! `sdfest map` processes, alternating an older build (`PATH`, run in `DIR`, its checkout, so that it
//! loads its own models) with this build's binary (run in this repository): wall time of the process and
//! the stage times it prints, each output scored by this build's evaluation. BENCHMARKS.md says how the
//! build of the commit at which #16 was filed is made.
//!
//! ```sh
//! cargo bench --bench map_speed                 # 2 runs of each
//! cargo bench --bench map_speed -- --runs 3
//! cargo bench --bench map_speed -- --runs 2 --baseline-binary OLD/sdfest --baseline-root OLD_CHECKOUT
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

/// One `sdfest map` process: its wall time, the stage times its summary line printed (detect, track,
/// init, fit, export, total; `None` when it printed none) and its output's accuracy, when this build
/// reads its `scene.json`.
struct ProcessRun {
    wall: f64,
    stages: Option<[f64; 6]>,
    accuracy: Result<(f64, f64, f64), String>,
}

/// The stage times of a summary line `time: detect A s, track B s, init C s, fit D s, export E s
/// (total F s)`.
fn parse_summary(text: &str) -> Option<[f64; 6]> {
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with("time:"))?;
    let numbers: Vec<f64> = line
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .filter_map(|w| w.parse::<f64>().ok())
        .collect();
    numbers.try_into().ok()
}

/// Runs `binary map input --out out` in `cwd` and scores what it wrote.
fn run_process(
    binary: &Path,
    cwd: &Path,
    input: &Path,
    out: &Path,
    truth: &GroundTruth,
    truth_dir: &Path,
) -> ProcessRun {
    let _ = std::fs::remove_dir_all(out);
    let started = Instant::now();
    let output = std::process::Command::new(binary)
        .current_dir(cwd)
        .arg("map")
        .arg(input)
        .arg("--out")
        .arg(out)
        .output()
        .expect("binary runs");
    let wall = started.elapsed().as_secs_f64();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        output.status.success(),
        "{} map {} failed:\n{text}",
        binary.display(),
        input.display()
    );
    let accuracy = sdfest::records::SceneFile::read(&out.join("scene.json"))
        .map_err(|e| e.to_string())
        .map(|scene| {
            let evaluation = evaluate_scene_with(&scene, out, truth, truth_dir, EVAL_POINTS, 0);
            (
                evaluation.correct_fraction(&Thresholds::pose(0.02, 10.0)),
                evaluation.correct_fraction(&Thresholds::pose(0.01, 5.0)),
                mean_fscore(&evaluation),
            )
        });
    ProcessRun {
        wall,
        stages: parse_summary(&text),
        accuracy,
    }
}

/// Prints the table of whole processes of one input, per binary, and the ratios baseline / this build.
fn report_processes(title: &str, names: &[String], runs: &[Vec<ProcessRun>]) {
    println!("\n### {title}: whole `sdfest map` processes\n");
    println!(
        "| binary | runs | process wall (s) | read + detect (s) | track (s) | init (s) | fit (s) | export (s) | total printed (s) | 10° 2 cm | 5° 1 cm | mean F@1cm |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let stage = |rs: &Vec<ProcessRun>, k: usize| -> Option<f64> {
        let v: Vec<f64> = rs.iter().filter_map(|r| r.stages.map(|s| s[k])).collect();
        (!v.is_empty()).then(|| median(v))
    };
    let cell = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.2}"));
    for (name, rs) in names.iter().zip(runs) {
        let accuracy = match &rs[0].accuracy {
            Ok((a, b, f)) => format!("{a:.2} | {b:.2} | {f:.3}"),
            Err(e) => format!("– | – | – ({e})"),
        };
        println!(
            "| {name} | {} | {:.2} | {} | {} | {} | {} | {} | {} | {accuracy} |",
            rs.len(),
            median(rs.iter().map(|r| r.wall).collect()),
            cell(stage(rs, 0)),
            cell(stage(rs, 1)),
            cell(stage(rs, 2)),
            cell(stage(rs, 3)),
            cell(stage(rs, 4)),
            cell(stage(rs, 5)),
        );
    }
    if let [baseline, current] = runs {
        let wall = median(baseline.iter().map(|r| r.wall).collect())
            / median(current.iter().map(|r| r.wall).collect());
        let fit = stage(baseline, 3)
            .zip(stage(current, 3))
            .map_or("–".to_string(), |(b, c)| format!("{:.1}×", b / c));
        println!("\nbaseline / this build: process wall {wall:.1}×, fit {fit}");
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
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .map(PathBuf::from)
    };
    let baseline = flag("--baseline-binary").map(|binary| {
        let root =
            flag("--baseline-root").expect("--baseline-root DIR goes with --baseline-binary");
        (binary, root)
    });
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
    if let Some((binary, baseline_root)) = &baseline {
        let current = PathBuf::from(env!("CARGO_BIN_EXE_sdfest"));
        let binaries: [(&Path, &Path); 2] = [(binary, baseline_root), (&current, root)];
        let labels = vec![
            format!("baseline ({})", binary.display()),
            "this build".to_string(),
        ];
        for (title, input, truth, truth_dir) in &inputs {
            let mut runs_of: Vec<Vec<ProcessRun>> = vec![Vec::new(), Vec::new()];
            for r in 0..runs {
                for (k, (bin, cwd)) in binaries.iter().enumerate() {
                    let run =
                        run_process(bin, cwd, input, &tmp.join("process-out"), truth, truth_dir);
                    eprintln!(
                        "process run {}/{runs} {title} {}: wall {:.2} s",
                        r + 1,
                        labels[k],
                        run.wall
                    );
                    runs_of[k].push(run);
                }
            }
            report_processes(title, &labels, &runs_of);
        }
    }
    let _ = std::fs::remove_dir_all(&tmp);
}
