#!/usr/bin/env python3
"""Drop test of the exported URDFs in PyBullet (DIRECT mode, no GUI).

    python tests/clients/drop_pybullet.py OUT [--max-move 0.01] [--max-sink 0.005] [--seconds 2]

Loads OUT/scene.urdf with useFixedBase=True (the support plane) and every OUT/urdf/*.urdf at base position
(0, 0, 0) as a free body (flags=URDF_USE_INERTIA_FROM_FILE, so the file's inertia is what is simulated, not
Bullet's estimate from the collision shapes), sets gravity 9.81 m/s² along -up (scene.json `up`, +z when
null), and steps 2 s at 240 Hz.

Asserts:
  * every scene.json object `<category>_<track_id>` has OUT/urdf/<name>.urdf, and every URDF loads;
  * every object body is dynamic (mass > 0), keeps a positive inertia after loading (Bullet zeroes a
    tensor that breaks the triangle inequality A + B >= C, with only a b3Warning), and has at least one
    collision shape;
  * each object's base position (PyBullet's base frame = the URDF's inertial frame, i.e. the centre of
    mass) moves by at most --max-move (default 1 cm) between t = 0 and t = end;
  * no object falls below the plane: the lowest vertex of its collision meshes, sampled every 10 steps,
    never lies more than --max-sink (default 5 mm) below the top of the support's collision box; this is
    also checked at t = 0 (an object exported inside the table fails);
  * pose (unless --no-pose-check): at t = 0, PyBullet's world placement of every collision-mesh vertex
    equals scene.json's world_from_object applied to that OBJ vertex (within 1 mm), i.e. the URDF
    origins/rpy put the object where the map says (the hull OBJs are in the object frame, metres);
  * nothing becomes NaN.
Prints one row per object. Exit status 0 when all hold, 1 on a failed check, 2 on missing files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (  # noqa: E402
    sim_pose,
    GRAVITY,
    SIM_SECONDS,
    load_scene_json,
    obj_vertices,
    object_names,
    print_table,
    quat_xyzw_to_matrix,
    rotation_between_deg,
    up_axis,
)

try:
    import pybullet as p
except ImportError:  # pragma: no cover - depends on the environment
    print("drop_pybullet: cannot import pybullet; run tests/clients/install.sh", file=sys.stderr)
    sys.exit(2)

HZ = 240


def collision_points(body: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per collision shape of the base: (points in the shape frame, shape pos, shape rot) relative to the
    base (inertial) frame, from PyBullet's own view of the loaded body."""
    shapes = []
    for s in p.getCollisionShapeData(body, -1):
        geom, dims, fname, lpos, lorn = s[2], s[3], s[4], s[5], s[6]
        if geom == p.GEOM_MESH:
            path = Path(fname.decode() if isinstance(fname, bytes) else fname)
            if not path.is_file():
                raise RuntimeError(f"collision mesh {path} reported by PyBullet is not a readable file")
            pts = obj_vertices(path) * np.asarray(dims, dtype=float)
        elif geom == p.GEOM_BOX:
            h = np.asarray(dims, dtype=float) / 2
            pts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        elif geom == p.GEOM_SPHERE:
            r = dims[0]
            pts = np.vstack([np.eye(3) * r, -np.eye(3) * r])  # only used for the lowest point along an axis
        else:
            raise RuntimeError(f"unsupported collision geometry type {geom} (only mesh, box, sphere)")
        shapes.append((pts, np.asarray(lpos, dtype=float), quat_xyzw_to_matrix(lorn)))
    return shapes


def world_points(body: int, shapes) -> np.ndarray:
    pos, orn = p.getBasePositionAndOrientation(body)
    r = quat_xyzw_to_matrix(orn)
    out = [np.asarray(pos) + (lpos + pts @ lrot.T) @ r.T for pts, lpos, lrot in shapes]
    return np.vstack(out) if out else np.zeros((0, 3))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--max-move", type=float, default=0.01, help="largest allowed base displacement, m")
    ap.add_argument("--max-sink", type=float, default=0.005, help="largest allowed depth below the plane, m")
    ap.add_argument("--seconds", type=float, default=SIM_SECONDS)
    ap.add_argument("--no-pose-check", action="store_true", help="skip the URDF-vs-scene.json pose check")
    args = ap.parse_args()
    out: Path = args.out

    scene = load_scene_json(out)
    up = up_axis(scene, "drop_pybullet")
    plane_urdf = out / "scene.urdf"
    urdfs = sorted((out / "urdf").glob("*.urdf"))
    if not plane_urdf.is_file():
        print(f"drop_pybullet: FAIL: {plane_urdf} does not exist", file=sys.stderr)
        return 2
    failures: list[str] = []
    poses = {f"{o['category']}_{o['track_id']}": sim_pose(o, scene) for o in scene["objects"]}
    have = {u.stem for u in urdfs}
    for name in object_names(scene):
        if name not in have:
            failures.append(f"{name}: no {out / 'urdf' / (name + '.urdf')}")
    if not urdfs:
        failures.append(f"no URDF in {out / 'urdf'}")

    p.connect(p.DIRECT)
    p.setGravity(*(-GRAVITY * up))
    p.setTimeStep(1.0 / HZ)
    try:
        plane = p.loadURDF(str(plane_urdf), useFixedBase=True)
    except p.error as e:
        print(f"drop_pybullet: FAIL: cannot load {plane_urdf}: {e}", file=sys.stderr)
        return 1
    plane_shapes = collision_points(plane)
    if not plane_shapes:
        print(f"drop_pybullet: FAIL: {plane_urdf} has no collision shape", file=sys.stderr)
        return 1
    plane_top = float(np.max(world_points(plane, plane_shapes) @ up))

    bodies = []
    for u in urdfs:
        try:
            b = p.loadURDF(str(u), basePosition=[0, 0, 0], useFixedBase=False, flags=p.URDF_USE_INERTIA_FROM_FILE)
        except p.error as e:
            failures.append(f"{u.stem}: PyBullet cannot load {u}: {e}")
            continue
        dyn = p.getDynamicsInfo(b, -1)
        mass, inertia = dyn[0], dyn[2]
        try:
            shapes = collision_points(b)
        except RuntimeError as e:
            failures.append(f"{u.stem}: {e}")
            continue
        if p.getNumJoints(b) != 0:
            failures.append(f"{u.stem}: expected one link, URDF has {p.getNumJoints(b)} joints")
        if mass <= 0:
            failures.append(f"{u.stem}: mass {mass} kg: PyBullet makes it static, the drop test means nothing")
        if mass > 0 and min(inertia) <= 0:
            # Bullet zeroes a tensor that breaks A + B >= C ("Bad inertia tensor properties" b3Warning)
            failures.append(f"{u.stem}: PyBullet principal inertia {inertia}: the URDF tensor was rejected")
        if not shapes:
            failures.append(f"{u.stem}: no collision shape")
            continue
        pos, orn = p.getBasePositionAndOrientation(b)
        pts0 = world_points(b, shapes)
        low = float(np.min(pts0 @ up)) - plane_top
        pose_err = None
        pose = poses.get(u.stem)
        if not args.no_pose_check and pose is not None:
            r = quat_xyzw_to_matrix(pose["rotation_xyzw"])
            t = np.asarray(pose["translation"], dtype=float)
            want = np.vstack([t + pts @ r.T for pts, _, _ in shapes])
            pose_err = float(np.max(np.linalg.norm(pts0 - want, axis=1)))
            if pose_err > 1e-3:
                failures.append(f"{u.stem}: PyBullet puts its collision meshes up to {pose_err * 1e3:.1f} mm from "
                                "where scene.json's world_from_object puts them (URDF origin xyz/rpy?)")
        bodies.append(dict(name=u.stem, id=b, shapes=shapes, mass=mass, p0=np.asarray(pos),
                           r0=quat_xyzw_to_matrix(orn), low0=low, low_min=low, n_shapes=len(shapes),
                           pose_err=pose_err))

    steps = int(round(args.seconds * HZ))
    for i in range(1, steps + 1):
        p.stepSimulation()
        if i % 10 == 0 or i == steps:
            for bd in bodies:
                bd["low_min"] = min(bd["low_min"], float(np.min(world_points(bd["id"], bd["shapes"]) @ up)) - plane_top)

    rows = []
    for bd in bodies:
        pos, orn = p.getBasePositionAndOrientation(bd["id"])
        pos = np.asarray(pos)
        moved = float(np.linalg.norm(pos - bd["p0"]))
        rise = float(np.dot(pos - bd["p0"], up))
        rot = rotation_between_deg(bd["r0"], quat_xyzw_to_matrix(orn))
        ok = True
        if not np.all(np.isfinite(pos)):
            failures.append(f"{bd['name']}: position became NaN/inf")
            ok = False
        if not moved <= args.max_move:
            failures.append(f"{bd['name']}: base moved {moved * 1e3:.1f} mm in {args.seconds:g} s "
                            f"(limit {args.max_move * 1e3:.1f} mm)")
            ok = False
        if bd["low0"] < -args.max_sink:
            failures.append(f"{bd['name']}: starts {-bd['low0'] * 1e3:.1f} mm below the plane top")
            ok = False
        if bd["low_min"] < -args.max_sink:
            failures.append(f"{bd['name']}: went {-bd['low_min'] * 1e3:.1f} mm below the plane top "
                            f"(limit {args.max_sink * 1e3:.1f} mm)")
            ok = False
        rows.append(dict(
            name=bd["name"], mass=f"{bd['mass']:.4f}", shapes=bd["n_shapes"],
            start=" ".join(f"{v:+.3f}" for v in bd["p0"]), moved=f"{moved * 1e3:.2f}", rise=f"{rise * 1e3:+.2f}", rot=f"{rot:.2f}",
            gap0=f"{bd['low0'] * 1e3:+.2f}", gapmin=f"{bd['low_min'] * 1e3:+.2f}",
            pose="-" if bd["pose_err"] is None else f"{bd['pose_err'] * 1e3:.3f}", ok="ok" if ok else "FAIL"))
    print(f"PyBullet {p.getAPIVersion()}: {len(bodies)} objects, plane top at {plane_top:+.4f} m along up "
          f"{up.round(4).tolist()}, {steps} steps of 1/{HZ} s")
    print_table(rows, [("name", "object", 18), ("mass", "mass kg", 8), ("shapes", "hulls", 5),
                       ("start", "start (m)", 20), ("moved", "moved mm", 8), ("rise", "up mm", 6), ("rot", "rot deg", 7),
                       ("gap0", "gap0 mm", 8), ("gapmin", "min gap mm", 10), ("pose", "pose err mm", 11), ("ok", "", 4)])
    p.disconnect()
    if failures:
        for f in failures:
            print(f"drop_pybullet: FAIL: {f}", file=sys.stderr)
        return 1
    print(f"drop_pybullet: OK ({len(bodies)} objects)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
