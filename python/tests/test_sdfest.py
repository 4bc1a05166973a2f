"""The Python package against the shipped sample, the CLI and the vendored metric vectors.

Run from anywhere: `pytest python/tests`. The CLI comparison runs the `sdfest` binary named by $SDFEST_BIN
(else $CARGO_TARGET_DIR/release/sdfest or target/release/sdfest).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sdfest

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "sequences" / "tabletop"
MODELS = REPO / "models"
VECTORS = REPO / "tests" / "fixtures" / "reference"


# The Python side's pose conversion, checked against the Rust reader's matrices below.
quaternion_matrix = sdfest.pose_matrix


@pytest.fixture(scope="module")
def mapper():
    return sdfest.Mapper(models=MODELS)


@pytest.fixture(scope="module")
def sample_scene(mapper):
    return mapper.map(sdfest.read_sequence(SAMPLE))


def test_reads_the_sample_lazily_as_numpy():
    seq = sdfest.read_sequence(SAMPLE)
    assert len(seq) == 30 and seq.format == "sdfest folder"
    camera = json.loads((SAMPLE / "camera.json").read_text())
    poses = [l.split() for l in (SAMPLE / "poses.txt").read_text().splitlines() if not l.startswith("#")]
    for i in [0, 17, -1]:
        f = seq[i]
        assert f.depth.dtype == np.float32 and f.depth.shape == (camera["height"], camera["width"])
        assert f.color.dtype == np.uint8 and f.color.shape == (camera["height"], camera["width"], 3)
        assert f.labels.dtype == np.uint16 and set(np.unique(f.labels)) == {0, 1, 2, 3, 4}
        assert [c for _, c, _ in f.instances] == ["bottle", "can", "camera", "bowl"]
        assert f.intrinsics == (camera["fx"], camera["fy"], camera["cx"], camera["cy"])
        line = poses[i]
        expected = quaternion_matrix([float(v) for v in line[1:4]], [float(v) for v in line[4:8]])
        np.testing.assert_allclose(f.world_from_camera, expected, atol=1e-9)
        # Depth in metres: the PNG's millimetres / 1000.
        assert 0.3 < np.median(f.depth[f.depth > 0]) < 2.0
    assert sum(1 for _ in seq) == 30
    with pytest.raises(IndexError):
        seq[30]


def cli_binary():
    candidates = [os.environ.get("SDFEST_BIN")]
    if os.environ.get("CARGO_TARGET_DIR"):
        candidates.append(str(Path(os.environ["CARGO_TARGET_DIR"]) / "release" / "sdfest"))
    candidates.append(str(REPO / "target" / "release" / "sdfest"))
    for c in candidates:
        if c and Path(c).is_file():
            return c
    return None


def test_maps_the_sample_as_the_cli_does(sample_scene, tmp_path):
    binary = cli_binary()
    if binary is None:
        pytest.skip("no sdfest binary: set SDFEST_BIN")
    out = tmp_path / "cli"
    subprocess.run(
        [binary, "map", str(SAMPLE), "--out", str(out), "--models", str(MODELS), "--no-mcap"],
        check=True,
        capture_output=True,
    )
    cli = json.loads((out / "scene.json").read_text())
    assert [o.category for o in sample_scene.objects] == [o["category"] for o in cli["objects"]]
    for o, c in zip(sample_scene.objects, cli["objects"]):
        t, q = c["world_from_object"]["translation"], c["world_from_object"]["rotation_xyzw"]
        np.testing.assert_allclose(o.world_from_object, quaternion_matrix(t, q), atol=1e-6)
        assert abs(o.scale - c["scale_m"]) < 1e-6
        np.testing.assert_allclose(o.latent, c["latent"], atol=1e-6)
        assert abs(o.log_aspect - c["log_aspect"]) < 1e-9
        assert o.vertices.shape[1] == 3 and o.faces.dtype == np.uint32
        assert o.faces.max() < len(o.vertices)


def test_writes_and_evaluates_the_run_folder(sample_scene, tmp_path):
    out = sample_scene.write(tmp_path / "run")
    for name in ["scene.json", "scene.glb", "scene.mcap", "scene.urdf", "scene.xml"]:
        assert (out / name).is_file(), name
    evaluation = sdfest.evaluate(out, SAMPLE / "groundtruth.json")
    assert len(evaluation["matched"]) == 4
    # A Scene directly: the same evaluation.
    direct = sdfest.evaluate(sample_scene, SAMPLE / "groundtruth.json")
    assert [m["position_error_m"] for m in direct["matched"]] == [
        m["position_error_m"] for m in evaluation["matched"]
    ]
    for m in evaluation["matched"]:
        assert m["position_error_m"] < 0.01 and m["orientation_error_deg"] < 5.0, m
    with pytest.raises(sdfest.SdfestError, match="force"):
        sample_scene.write(tmp_path / "run")
    # Never into the recording or the models, as `sdfest map` refuses.
    with pytest.raises(sdfest.SdfestError):
        sample_scene.write(SAMPLE / "run")
    assert not (SAMPLE / "run").exists()


def sample_views(label, frames):
    seq = sdfest.read_sequence(SAMPLE)
    views = [seq[i] for i in frames]
    return (
        [v.depth for v in views],
        [v.labels == label for v in views],
        [v.world_from_camera for v in views],
        views[0].intrinsics,
    )


def test_fits_one_object_from_numpy_arrays():
    # The can (label 2) from three views of the sample, as a multi-view evaluation script would pass them.
    depths, masks, poses, intrinsics = sample_views(2, [0, 10, 20])
    can = sdfest.fit(depths, masks, poses, intrinsics, "can", models=MODELS)
    assert can.vertices.shape[1] == 3
    gt = json.loads((SAMPLE / "groundtruth.json").read_text())
    gt_can = next(o for o in gt["objects"] if o["category"] == "can")
    t = np.asarray(gt_can["world_from_object"]["translation"])
    assert can.category == "can"
    assert np.linalg.norm(can.world_from_object[:3, 3] - t) < 0.02
    position, angle = sdfest.metrics.pose_errors(
        quaternion_matrix(t, gt_can["world_from_object"]["rotation_xyzw"]), can.world_from_object, "y"
    )
    assert position < 0.02 and angle < 10.0


def load_points(name):
    return np.loadtxt(VECTORS / name)


def test_metrics_match_the_vendored_vectors():
    gt, rec = load_points("metric_test_gt.txt"), load_points("metric_test_rec.txt")
    m = sdfest.metrics.point_metrics(gt, rec, thresholds=[0.005, 0.01, 0.02])
    assert m["mean_accuracy"] == pytest.approx(0.007869757692603313, abs=1e-9)
    assert m["mean_completeness"] == pytest.approx(0.008715465895883947, abs=1e-9)
    assert m["symmetric_chamfer"] == pytest.approx(0.008292611794243631, abs=1e-9)
    assert m["at_1cm"]["precision"] == pytest.approx(0.8133333333333334, abs=1e-9)
    assert m["at_1cm"]["recall"] == pytest.approx(0.705, abs=1e-9)
    assert m["at_1cm"]["fscore"] == pytest.approx(0.7553018660812294, abs=1e-9)
    assert sdfest.metrics.chamfer(gt, rec) == pytest.approx(0.008292611794243631, abs=1e-9)
    assert sdfest.metrics.fscore(gt, rec, 0.01) == pytest.approx(0.7553018660812294, abs=1e-9)
    n = sdfest.metrics.point_metrics(gt, rec, normalize=True)
    assert n["gt_diameter"] == pytest.approx(0.15047701088907406, abs=1e-9)
    # Orientation about the symmetry axis ignores a turn about it.
    turn = np.eye(4)
    turn[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    assert sdfest.metrics.pose_errors(np.eye(4), turn, "y")[1] == pytest.approx(0.0, abs=1e-9)
    assert sdfest.metrics.pose_errors(np.eye(4), turn, "none")[1] == pytest.approx(90.0, abs=1e-9)


def test_bad_input_raises_with_the_rust_message(tmp_path):
    with pytest.raises(sdfest.SdfestError, match="does/not/exist"):
        sdfest.read_sequence("does/not/exist")
    with pytest.raises(sdfest.SdfestError, match="missing_pose"):
        sdfest.read_sequence(SAMPLE, missing_pose="sometimes")
    (tmp_path / "bad.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 20)
    with pytest.raises(sdfest.SdfestError, match="bad.mcap"):
        sdfest.read_sequence(tmp_path / "bad.mcap")
    with pytest.raises(sdfest.SdfestError, match="rigid"):
        sdfest.metrics.pose_errors(np.eye(4), np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(sdfest.SdfestError, match=r"\(N, 3\)"):
        sdfest.metrics.point_metrics(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(sdfest.SdfestError, match="positive"):
        sdfest.metrics.point_metrics(np.zeros((4, 3)), np.zeros((4, 3)), thresholds=[float("inf")])
    depths, masks, poses, intrinsics = sample_views(2, [0, 10])
    with pytest.raises(sdfest.SdfestError, match="as many masks"):
        sdfest.fit(depths, masks[:1], poses, intrinsics, "can", models=MODELS)
    with pytest.raises(sdfest.SdfestError, match="spoon"):
        sdfest.fit(depths, masks, poses, intrinsics, "spoon", models=MODELS)
    bad_pose = [p.copy() for p in poses]
    bad_pose[1][0, 0] = np.nan
    with pytest.raises(sdfest.SdfestError, match="frame 1"):
        sdfest.fit(depths, masks, bad_pose, intrinsics, "can", models=MODELS)


def test_the_example_runs():
    done = subprocess.run(
        [sys.executable, str(REPO / "python" / "examples" / "multiview.py")],
        check=True,
        capture_output=True,
        text=True,
    )
    assert "can fitted at" in done.stdout


def test_fitting_releases_the_interpreter():
    # Another Python thread keeps running while the Rust side fits: the GIL is released.
    import threading

    depths, masks, poses, intrinsics = sample_views(2, [0, 10])
    state = {"count": 0, "stop": False}

    def spin():
        while not state["stop"]:
            state["count"] += 1

    worker = threading.Thread(target=spin)
    worker.start()
    try:
        before = state["count"]
        sdfest.fit(depths, masks, poses, intrinsics, "can", models=MODELS)
        during = state["count"] - before
    finally:
        state["stop"] = True
        worker.join()
    # Measured: about 11 million steps during the ~1 s fit. With the GIL held only the wrapper's few
    # milliseconds of Python would let the other thread run.
    assert during > 1_000_000, f"the other thread ran {during} steps during the fit"
