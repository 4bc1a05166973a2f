#!/usr/bin/env python3
"""Loads OUT/scene.glb with trimesh (as a real Python client would) and checks it against OUT/scene.json.

    python tests/clients/check_trimesh.py OUT [--no-pose-check]

Asserts:
  * trimesh.load(scene.glb, force='scene') succeeds and the graph has the root node `scene`;
  * for every object of scene.json, with name `<category>_<track_id>`:
      - a node `<name>`, a node `<name>-visual` carrying a non-empty triangle geometry (directly, or through
        the per-primitive child frames trimesh adds for a multi-primitive mesh),
      - at least one collision node `<name>-hull<k>-convcolonly` (whether such a node carries a mesh of its
        own is reported in the `hull meshes` column, not asserted: the hull mesh may be referenced only
        through the OMI_physics_shape extension, which trimesh does not read);
  * no object node in the glb that scene.json does not list;
  * pose (unless --no-pose-check): the world transform of node `<name>` equals
    world(`scene`) @ world_from_object (translation within 1 mm, rotation within 0.1 degree), and when
    scene.json has `up`, the root rotation maps it to glTF's +y.
Exit status 0 when all hold, 1 on a failed check, 2 when the files are missing or cannot be loaded.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import sim_pose  # noqa: E402

try:
    import trimesh
except ImportError:  # pragma: no cover - depends on the environment
    print("check_trimesh: cannot import trimesh; run tests/clients/install.sh", file=sys.stderr)
    sys.exit(2)

HULL_RE = re.compile(r"^(?P<name>.+)-hull(?P<k>\d+)-convcolonly$")


def quat_xyzw_to_matrix(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    n = np.sqrt(x * x + y * y + z * z + w * w)
    if n == 0:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_matrix(pose: dict) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = quat_xyzw_to_matrix(pose["rotation_xyzw"])
    t[:3, 3] = [float(v) for v in pose["translation"]]
    return t


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of a^T b for two 3x3 matrices, after removing any (uniform or not) column scale."""

    def unscale(m):
        return m / np.linalg.norm(m, axis=0, keepdims=True)

    r = unscale(a).T @ unscale(b)
    c = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def object_name(obj: dict) -> str:
    return f"{obj['category']}_{obj['track_id']}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="export folder with scene.glb and scene.json")
    ap.add_argument("--no-pose-check", action="store_true", help="skip the glb-vs-scene.json pose check")
    args = ap.parse_args()

    glb_path, json_path = args.out / "scene.glb", args.out / "scene.json"
    for p in (glb_path, json_path):
        if not p.is_file():
            print(f"check_trimesh: FAIL: {p} does not exist", file=sys.stderr)
            return 2
    scene_json = json.loads(json_path.read_text())
    objects = scene_json.get("objects")
    if not isinstance(objects, list):
        print("check_trimesh: FAIL: scene.json has no `objects` list", file=sys.stderr)
        return 2
    try:
        scene = trimesh.load(str(glb_path), force="scene")
    except Exception as e:  # noqa: BLE001 - report whatever the client raised
        print(f"check_trimesh: FAIL: trimesh could not load {glb_path}: {type(e).__name__}: {e}", file=sys.stderr)
        return 2

    graph = scene.graph
    nodes = set(graph.nodes)
    parents = graph.transforms.parents  # {child frame: parent frame}
    children: dict[str, list[str]] = {}
    for child, parent in parents.items():
        children.setdefault(parent, []).append(child)

    def geometry_of(node: str):
        """The triangle geometries at `node` or in the synthetic per-primitive frames trimesh adds below it."""
        found = []
        for frame in [node] + [c for c in children.get(node, []) if c.startswith(f"{node}_")]:
            _, geom_name = graph[frame]
            if geom_name is not None:
                found.append((geom_name, scene.geometry.get(geom_name)))
        return found

    failures: list[str] = []
    print(f"trimesh {trimesh.__version__}: {glb_path}: {len(nodes)} graph nodes, {len(scene.geometry)} geometries")
    if "scene" not in nodes:
        failures.append("no root node named `scene`")

    up = scene_json.get("up")
    root_world = graph["scene"][0] if "scene" in nodes else np.eye(4)
    if up is not None and not args.no_pose_check and "scene" in nodes:
        u = np.asarray(up, dtype=float)
        u = u / np.linalg.norm(u)
        mapped = root_world[:3, :3] @ u
        if np.linalg.norm(mapped - [0.0, 1.0, 0.0]) > 1e-3:
            failures.append(f"root `scene` maps up {u.round(4).tolist()} to {mapped.round(4).tolist()}, not +y")

    expected = {object_name(o): o for o in objects}
    print(f"{'object':<20} {'visual tris':>11} {'hulls':>5} {'hull meshes':>11} {'pose err mm':>11} {'rot err deg':>11}")
    for name, obj in expected.items():
        row_tris, row_hulls, row_hull_geoms, row_t, row_r = "-", 0, 0, "-", "-"
        if name not in nodes:
            failures.append(f"{name}: no node `{name}` in the glb")
        visual = f"{name}-visual"
        if visual not in nodes:
            failures.append(f"{name}: no visual node `{visual}`")
        else:
            geoms = geometry_of(visual)
            tris = sum(len(getattr(g, "faces", [])) for _, g in geoms if g is not None)
            row_tris = str(tris)
            if not geoms:
                failures.append(f"{name}: visual node `{visual}` has no geometry")
            elif tris == 0:
                failures.append(f"{name}: visual geometry of `{visual}` has no triangles")
        hulls = sorted(n for n in nodes if (m := HULL_RE.match(n)) and m.group("name") == name)
        row_hulls = len(hulls)
        if not hulls:
            failures.append(f"{name}: no collision node `{name}-hull<k>-convcolonly`")
        # Collision nodes may reference their hull mesh only through OMI_physics_shape (no `mesh` on the
        # node), so a missing geometry there is reported, not failed.
        row_hull_geoms = sum(1 for h in hulls if geometry_of(h))
        if not args.no_pose_check and name in nodes:
            try:
                want = root_world @ pose_matrix(sim_pose(obj, scene_json))
            except (KeyError, TypeError, ValueError) as e:
                failures.append(f"{name}: bad world_from_object in scene.json: {e}")
            else:
                got = graph[name][0]
                t_err = float(np.linalg.norm(got[:3, 3] - want[:3, 3]))
                r_err = rotation_angle_deg(got[:3, :3], want[:3, :3])
                row_t, row_r = f"{t_err * 1e3:.3f}", f"{r_err:.3f}"
                if t_err > 1e-3:
                    failures.append(f"{name}: node translation off by {t_err * 1e3:.2f} mm from scene.json")
                if r_err > 0.1:
                    failures.append(f"{name}: node rotation off by {r_err:.3f} deg from scene.json")
        print(f"{name:<20} {row_tris:>11} {row_hulls:>5} {row_hull_geoms:>11} {row_t:>11} {row_r:>11}")

    # object-looking nodes in the glb that scene.json does not know about
    extra = sorted(
        n[: -len("-visual")] for n in nodes if n.endswith("-visual") and n[: -len("-visual")] not in expected
    )
    for n in extra:
        failures.append(f"glb has object `{n}` that scene.json does not list")
    if "support_plane-colonly" in nodes:
        print("support_plane-colonly: present")

    if failures:
        for f in failures:
            print(f"check_trimesh: FAIL: {f}", file=sys.stderr)
        return 1
    print(f"check_trimesh: OK ({len(expected)} objects)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
