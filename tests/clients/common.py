"""Helpers shared by the Python client checks (scene.json, the up axis, rotations, OBJ vertices, tables)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

GRAVITY = 9.81
SIM_SECONDS = 2.0


def load_scene_json(out: Path) -> dict:
    path = out / "scene.json"
    if not path.is_file():
        raise SystemExit(f"FAIL: {path} does not exist")
    scene = json.loads(path.read_text())
    if not isinstance(scene.get("objects"), list):
        raise SystemExit(f"FAIL: {path} has no `objects` list")
    return scene


def object_names(scene: dict) -> list[str]:
    return [f"{o['category']}_{o['track_id']}" for o in scene["objects"]]


def up_axis(scene: dict, who: str) -> np.ndarray:
    """The world up unit vector from scene.json; +z (with a note) when it is null or missing."""
    up = scene.get("up")
    plane = scene.get("support_plane")
    if up is None and plane is not None:
        up = plane.get("normal")
    if up is None:
        print(f"{who}: scene.json `up` is null; assuming +z", file=sys.stderr)
        return np.array([0.0, 0.0, 1.0])
    u = np.asarray(up, dtype=float)
    n = np.linalg.norm(u)
    if not np.isfinite(n) or n < 1e-9:
        raise SystemExit(f"FAIL: scene.json `up` is not a direction: {up}")
    return u / n


def quat_xyzw_to_matrix(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_between_deg(r0: np.ndarray, r1: np.ndarray) -> float:
    c = np.clip((np.trace(r0.T @ r1) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def obj_vertices(path: Path) -> np.ndarray:
    """The `v` lines of a Wavefront OBJ as an (n, 3) array."""
    verts = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(t) for t in line.split()[1:4]])
    return np.asarray(verts, dtype=float).reshape(-1, 3)


def print_table(rows: list[dict], columns: list[tuple[str, str, int]]) -> None:
    """rows: dicts; columns: (key, header, width)."""
    print("  ".join(f"{h:>{w}}" if i else f"{h:<{w}}" for i, (_, h, w) in enumerate(columns)))
    for r in rows:
        print("  ".join(f"{str(r.get(k, '-')):>{w}}" if i else f"{str(r.get(k, '-')):<{w}}"
                        for i, (k, _, w) in enumerate(columns)))


def sim_pose(obj: dict, scene: dict) -> dict | None:
    """The object's pose in the simulator files: scene.json's fitted `world_from_object` moved by
    `contact_shift_m` along the world up (the support normal) so that it rests on the support plane."""
    pose = obj.get("world_from_object")
    if pose is None:
        return None
    shift = float(obj.get("contact_shift_m", 0.0) or 0.0)
    up = scene.get("up") or (scene.get("support_plane") or {}).get("normal") or [0.0, 0.0, 1.0]
    t = [float(v) + shift * float(u) for v, u in zip(pose["translation"], up)]
    return {"translation": t, "rotation_xyzw": pose["rotation_xyzw"]}
