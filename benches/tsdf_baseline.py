#!/usr/bin/env python3
"""TSDF-fusion baseline for sdfest: fuse each object's masked depth with Open3D (no shape prior) and score
the fused mesh against the ground truth with the same point metrics `sdfest eval` reports (method §7:
10,000 area-weighted points per mesh, symmetric chamfer = mean of accuracy and completeness, precision,
recall and F-score at 1 cm). Given sdfest run folders too (`--map`), their meshes are scored by the same
code in the same run, so the two rows compare like for like.

Input: sequences in the sdfest folder layout with masks and `groundtruth.json` (what `sdfest synth scene`
and `sdfest synth multiview` write); mask label = ground-truth object id.

    python3 -m venv ~/.cache/sdfest-tsdf-venv
    ~/.cache/sdfest-tsdf-venv/bin/pip install --only-binary :all: open3d==0.19.0
    ~/.cache/sdfest-tsdf-venv/bin/python benches/tsdf_baseline.py SEQ [SEQ ...] [--map RUN [RUN ...]] \
        [--voxel 0.003] [--json out.json]

Prints a Markdown table (per object and the means) and writes the records as JSON with `--json`.
"""

import argparse
import json
import math
import os
import sys

import numpy as np
import open3d as o3d

FSCORE_THRESHOLD_M = 0.01
POINTS = 10_000
MATCH_RADIUS_M = 0.15  # as sdfest eval: a prediction farther than this from a ground-truth object is not it


def quaternion_matrix(xyzw):
    x, y, z, w = xyzw
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_matrix(translation, xyzw):
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix(xyzw)
    m[:3, 3] = translation
    return m


def read_png16(path):
    img = o3d.io.read_image(path)
    a = np.asarray(img)
    if a.dtype != np.uint16:
        sys.exit(f"{path}: expected a 16-bit PNG, got {a.dtype}")
    return a


def read_sequence(folder):
    with open(os.path.join(folder, "camera.json")) as f:
        cam = json.load(f)
    poses = {}
    with open(os.path.join(folder, "poses.txt")) as f:
        for line in f:
            if line.startswith("#") or not line.strip():
                continue
            v = line.split()
            poses[int(v[0])] = pose_matrix([float(x) for x in v[1:4]], [float(x) for x in v[4:8]])
    with open(os.path.join(folder, "groundtruth.json")) as f:
        gt = json.load(f)
    frames = sorted(int(n.split(".")[0]) for n in os.listdir(os.path.join(folder, "depth")))
    return cam, poses, gt, frames


def sample(mesh, n, seed):
    if len(mesh.triangles) == 0:
        return None
    # Open3D samples with its own generator; seed it for reproducible figures.
    o3d.utility.random.seed(seed)
    return np.asarray(mesh.sample_points_uniformly(number_of_points=n).points)


def metrics(pred_points, gt_points):
    pred = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pred_points))
    gt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(gt_points))
    acc = np.asarray(pred.compute_point_cloud_distance(gt))
    comp = np.asarray(gt.compute_point_cloud_distance(pred))
    p = float((acc <= FSCORE_THRESHOLD_M).mean())
    r = float((comp <= FSCORE_THRESHOLD_M).mean())
    f = 0.0 if p + r == 0 else 2 * p * r / (p + r)
    return {
        "chamfer_m": float((acc.mean() + comp.mean()) / 2),
        "accuracy_m": float(acc.mean()),
        "completeness_m": float(comp.mean()),
        "precision_1cm": p,
        "recall_1cm": r,
        "fscore_1cm": f,
    }


def fuse(folder, cam, poses, frames, label, voxel):
    intrinsic = o3d.camera.PinholeCameraIntrinsic(
        cam["width"], cam["height"], cam["fx"], cam["fy"], cam["cx"], cam["cy"]
    )
    volume = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=voxel,
        sdf_trunc=4 * voxel,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
    )
    used = 0
    for n in frames:
        if n not in poses:
            continue
        depth = read_png16(os.path.join(folder, "depth", f"{n:06d}.png")).astype(np.float32)
        depth /= float(cam["depth_scale"])
        mask = read_png16(os.path.join(folder, "masks", f"{n:06d}.png"))
        depth[mask != label] = 0.0
        if not (depth > 0).any():
            continue
        color = o3d.geometry.Image(np.zeros((cam["height"], cam["width"], 3), dtype=np.uint8))
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, o3d.geometry.Image(depth), depth_scale=1.0, depth_trunc=10.0,
            convert_rgb_to_intensity=False,
        )
        # Open3D's extrinsic is camera_from_world; sdfest's poses are world_from_camera (OpenCV optical,
        # which is also Open3D's camera convention).
        volume.integrate(rgbd, intrinsic, np.linalg.inv(poses[n]))
        used += 1
    mesh = volume.extract_triangle_mesh()
    return mesh, used


def gt_mesh(folder, obj):
    mesh = o3d.io.read_triangle_mesh(os.path.join(folder, obj["mesh"]))
    p = obj["world_from_object"]
    mesh.transform(pose_matrix(p["translation"], p["rotation_xyzw"]))
    return mesh


def sdfest_meshes(run):
    with open(os.path.join(run, "scene.json")) as f:
        scene = json.load(f)
    out = []
    for o in scene["objects"]:
        if not o.get("mesh"):
            continue
        mesh = o3d.io.read_triangle_mesh(os.path.join(run, o["mesh"]))
        p = o["world_from_object"]
        mesh.transform(pose_matrix(p["translation"], p["rotation_xyzw"]))
        out.append((o["category"], np.array(p["translation"]), mesh))
    return out


def scene_name(folder):
    """The sequence's name: its folder, or the folder above a folder named `sequence` (protocol layout)."""
    folder = os.path.normpath(folder)
    base = os.path.basename(folder)
    return os.path.basename(os.path.dirname(folder)) if base == "sequence" else base


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sequences", nargs="+")
    ap.add_argument("--map", nargs="*", default=[], help="sdfest run folders, one per sequence, same order")
    ap.add_argument("--voxel", type=float, default=0.003, help="TSDF voxel size, metres")
    ap.add_argument("--json", help="write the records here")
    args = ap.parse_args()
    if args.map and len(args.map) != len(args.sequences):
        sys.exit("--map needs one run folder per sequence")
    records = []
    for k, folder in enumerate(args.sequences):
        cam, poses, gt, frames = read_sequence(folder)
        predicted = sdfest_meshes(args.map[k]) if args.map else []
        for obj in gt["objects"]:
            truth = gt_mesh(folder, obj)
            gt_points = sample(truth, POINTS, 0)
            fused, used = fuse(folder, cam, poses, frames, obj["id"], args.voxel)
            rec = {"sequence": folder, "id": obj["id"], "category": obj["category"], "frames": used}
            pts = sample(fused, POINTS, 1)
            rec["tsdf"] = None if pts is None else metrics(pts, gt_points)
            if rec["tsdf"] is not None:
                rec["tsdf"]["closed"] = bool(fused.is_watertight())
            if args.map:
                centre = np.array(obj["world_from_object"]["translation"])
                near = [
                    (np.linalg.norm(c - centre), m)
                    for cat, c, m in predicted
                    if cat == obj["category"] and np.linalg.norm(c - centre) <= MATCH_RADIUS_M
                ]
                if near:
                    mesh = min(near, key=lambda x: x[0])[1]
                    rec["sdfest"] = metrics(sample(mesh, POINTS, 1), gt_points)
                    rec["sdfest"]["closed"] = bool(mesh.is_watertight())
                else:
                    rec["sdfest"] = None
            records.append(rec)
    rows = ["tsdf"] + (["sdfest"] if args.map else [])
    print("| sequence | id | category | method | CD (mm) | P@1cm | R@1cm | F@1cm | closed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in records:
        for m in rows:
            x = r.get(m)
            if x is None:
                print(f"| {scene_name(r['sequence'])} | {r['id']} | {r['category']} | {m} | – | – | – | – | – |")
                continue
            print(
                f"| {scene_name(r['sequence'])} | {r['id']} | {r['category']} | {m} | {x['chamfer_m'] * 1e3:.2f} | "
                f"{x['precision_1cm']:.3f} | {x['recall_1cm']:.3f} | {x['fscore_1cm']:.3f} | {x['closed']} |"
            )
    print()
    print("| method | objects | missing | mean CD (mm) | mean P@1cm | mean R@1cm | mean F@1cm | closed |")
    print("|---|---|---|---|---|---|---|---|")
    for m in rows:
        xs = [r[m] for r in records if r.get(m) is not None]
        miss = sum(1 for r in records if r.get(m) is None)
        if not xs:
            print(f"| {m} | 0 | {miss} | – | – | – | – | – |")
            continue
        mean = lambda key: sum(x[key] for x in xs) / len(xs)  # noqa: E731
        print(
            f"| {m} | {len(xs)} | {miss} | {mean('chamfer_m') * 1e3:.2f} | {mean('precision_1cm'):.3f} | "
            f"{mean('recall_1cm'):.3f} | {mean('fscore_1cm'):.3f} | {sum(x['closed'] for x in xs)} / {len(xs)} |"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(records, f, indent=1)


if __name__ == "__main__":
    main()
