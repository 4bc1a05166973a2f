#!/usr/bin/env python3
"""Drop test of the exported MJCF in MuJoCo.

    python tests/clients/drop_mujoco.py OUT [--max-move 0.01] [--max-sink 0.005] [--seconds 2]

Compiles OUT/scene.xml with mujoco.MjModel.from_xml_path (as written: its own gravity, timestep and
contact settings) and simulates 2 s.

Asserts:
  * the model compiles (mesh files found, mesh volumes/inertias valid);
  * gravity in the file points along -up (scene.json `up`, +z when null) and is not zero;
  * every scene.json object `<category>_<track_id>` is a body of that name with a free joint, mass > 0,
    positive principal inertia, and at least one colliding geom (contype or conaffinity != 0); its geoms
    that do not collide are not counted; a visual mesh geom named `*visual*` must not collide;
  * the world body has a colliding plane or box geom (the support);
  * each free body's position moves by at most --max-move (default 1 cm) between t = 0 and the end;
  * no object falls below the support: the lowest vertex of its colliding geoms (mesh vertices; corners
    of the local bounding box for primitives), sampled every 10 steps, never lies more than --max-sink
    (default 5 mm) below the support's top, also at t = 0;
  * pose (unless --no-pose-check): at t = 0 each object body's frame equals scene.json's
    world_from_object (translation within 1 mm, rotation within 0.1 degree; catches a wxyz/xyzw mix-up);
  * nothing becomes NaN, and MuJoCo raises no warning (mjData.warning counters).
Prints one row per object. Exit status 0 when all hold, 1 on a failed check, 2 on missing files or a model
that does not compile.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (  # noqa: E402
    sim_pose,
    SIM_SECONDS,
    load_scene_json,
    object_names,
    print_table,
    quat_xyzw_to_matrix,
    rotation_between_deg,
    up_axis,
)

try:
    import mujoco
except ImportError:  # pragma: no cover - depends on the environment
    print("drop_mujoco: cannot import mujoco; run tests/clients/install.sh", file=sys.stderr)
    sys.exit(2)

CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def geom_local_points(m, g: int) -> np.ndarray:
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
        mid = m.geom_dataid[g]
        adr, num = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
        return np.asarray(m.mesh_vert[adr:adr + num], dtype=float)
    aabb = m.geom_aabb[g]  # centre (3), half sizes (3) in the geom frame
    return aabb[:3] + CORNERS * aabb[3:]


def lowest(m, d, geoms, local, up) -> float:
    lows = []
    for g in geoms:
        pts = d.geom_xpos[g] + local[g] @ d.geom_xmat[g].reshape(3, 3).T
        lows.append(float(np.min(pts @ up)))
    return min(lows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--max-move", type=float, default=0.01, help="largest allowed body displacement, m")
    ap.add_argument("--max-sink", type=float, default=0.005, help="largest allowed depth below the support, m")
    ap.add_argument("--seconds", type=float, default=SIM_SECONDS)
    ap.add_argument("--no-pose-check", action="store_true", help="skip the MJCF-vs-scene.json pose check")
    args = ap.parse_args()
    out: Path = args.out

    scene = load_scene_json(out)
    up = up_axis(scene, "drop_mujoco")
    xml = out / "scene.xml"
    if not xml.is_file():
        print(f"drop_mujoco: FAIL: {xml} does not exist", file=sys.stderr)
        return 2
    try:
        m = mujoco.MjModel.from_xml_path(str(xml))
    except Exception as e:  # noqa: BLE001 - mujoco raises ValueError with the compiler's message
        print(f"drop_mujoco: FAIL: MuJoCo {mujoco.__version__} cannot compile {xml}: {e}", file=sys.stderr)
        return 2
    d = mujoco.MjData(m)
    failures: list[str] = []

    g = np.asarray(m.opt.gravity, dtype=float)
    if np.linalg.norm(g) < 1e-6:
        failures.append("gravity is zero in scene.xml")
    elif float(np.dot(g / np.linalg.norm(g), -up)) < np.cos(np.radians(0.5)):
        failures.append(f"gravity {g.tolist()} in scene.xml does not point along -up {up.round(4).tolist()}")

    def colliding(gid: int) -> bool:
        return bool(m.geom_contype[gid] or m.geom_conaffinity[gid])

    # the support: colliding plane / box geoms of the world body
    mujoco.mj_forward(m, d)
    support_tops = []
    for gid in range(m.ngeom):
        if m.geom_bodyid[gid] != 0 or not colliding(gid):
            continue
        xmat = d.geom_xmat[gid].reshape(3, 3)
        if m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_PLANE:
            normal = xmat[:, 2]
            if float(np.dot(normal, up)) < np.cos(np.radians(1.0)):
                failures.append(f"support plane geom {gid} normal {normal.round(4).tolist()} is not along up")
            support_tops.append(float(np.dot(d.geom_xpos[gid], up)))
        elif m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_BOX:
            pts = d.geom_xpos[gid] + (CORNERS * m.geom_size[gid]) @ xmat.T
            support_tops.append(float(np.max(pts @ up)))
    if not support_tops:
        failures.append("the world body has no colliding plane or box geom (no support)")
    top = max(support_tops) if support_tops else 0.0

    free_bodies = {}
    for j in range(m.njnt):
        if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            b = int(m.jnt_bodyid[j])
            free_bodies[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)] = b
    for name in object_names(scene):
        if name not in free_bodies:
            failures.append(f"{name}: no body `{name}` with a free joint in scene.xml")

    poses = {f"{o['category']}_{o['track_id']}": sim_pose(o, scene) for o in scene["objects"]}
    local = {gid: geom_local_points(m, gid) for gid in range(m.ngeom)}
    bodies = []
    for name, b in sorted(free_bodies.items(), key=lambda kv: kv[1]):
        geoms = [gid for gid in range(m.ngeom) if m.geom_bodyid[gid] == b]
        coll = [gid for gid in geoms if colliding(gid)]
        for gid in geoms:
            gname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, gid) or ""
            mname = (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_MESH, m.geom_dataid[gid]) or ""
                     if m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_MESH else "")
            if ("visual" in gname or "visual" in mname) and colliding(gid):
                failures.append(f"{name}: visual geom `{gname or mname}` collides (want contype=0 conaffinity=0)")
        if m.body_mass[b] <= 0:
            failures.append(f"{name}: mass {m.body_mass[b]} kg")
        if np.any(m.body_inertia[b] <= 0):
            failures.append(f"{name}: principal inertia {m.body_inertia[b].tolist()} not positive")
        if not coll:
            failures.append(f"{name}: no colliding geom")
            continue
        pose_err = None
        pose = poses.get(name)
        if not args.no_pose_check and pose is not None:
            t_err = float(np.linalg.norm(d.xpos[b] - np.asarray(pose["translation"], dtype=float)))
            r_err = rotation_between_deg(quat_xyzw_to_matrix(pose["rotation_xyzw"]), d.xmat[b].reshape(3, 3))
            pose_err = (t_err, r_err)
            if t_err > 1e-3 or r_err > 0.1:
                failures.append(f"{name}: body frame is {t_err * 1e3:.1f} mm / {r_err:.2f} deg from scene.json's "
                                "world_from_object (MJCF quat is w x y z)")
        bodies.append(dict(name=name, id=b, geoms=coll, p0=d.xpos[b].copy(), r0=d.xmat[b].reshape(3, 3).copy(),
                           low0=lowest(m, d, coll, local, up) - top, mass=float(m.body_mass[b]), pose_err=pose_err))
    for bd in bodies:
        bd["low_min"] = bd["low0"]

    steps = int(round(args.seconds / m.opt.timestep))
    for i in range(1, steps + 1):
        mujoco.mj_step(m, d)
        if i % 10 == 0 or i == steps:
            for bd in bodies:
                bd["low_min"] = min(bd["low_min"], lowest(m, d, bd["geoms"], local, up) - top)
    for w in range(len(d.warning)):
        if d.warning[w].number > 0:
            try:
                wname = mujoco.mjtWarning(w).name
            except ValueError:
                wname = str(w)
            failures.append(f"MuJoCo warning {wname} raised {d.warning[w].number} time(s)")

    rows = []
    for bd in bodies:
        pos = d.xpos[bd["id"]].copy()
        moved = float(np.linalg.norm(pos - bd["p0"]))
        rise = float(np.dot(pos - bd["p0"], up))
        rot = rotation_between_deg(bd["r0"], d.xmat[bd["id"]].reshape(3, 3))
        ok = True
        if not np.all(np.isfinite(pos)):
            failures.append(f"{bd['name']}: position became NaN/inf")
            ok = False
        if not moved <= args.max_move:
            failures.append(f"{bd['name']}: body moved {moved * 1e3:.1f} mm in {args.seconds:g} s "
                            f"(limit {args.max_move * 1e3:.1f} mm)")
            ok = False
        if bd["low0"] < -args.max_sink:
            failures.append(f"{bd['name']}: starts {-bd['low0'] * 1e3:.1f} mm below the support top")
            ok = False
        if bd["low_min"] < -args.max_sink:
            failures.append(f"{bd['name']}: went {-bd['low_min'] * 1e3:.1f} mm below the support top "
                            f"(limit {args.max_sink * 1e3:.1f} mm)")
            ok = False
        rows.append(dict(
            name=bd["name"], mass=f"{bd['mass']:.4f}", geoms=len(bd["geoms"]),
            start=" ".join(f"{v:+.3f}" for v in bd["p0"]), moved=f"{moved * 1e3:.2f}", rise=f"{rise * 1e3:+.2f}", rot=f"{rot:.2f}",
            gap0=f"{bd['low0'] * 1e3:+.2f}", gapmin=f"{bd['low_min'] * 1e3:+.2f}",
            pose="-" if bd["pose_err"] is None else f"{bd['pose_err'][0] * 1e3:.2f}/{bd['pose_err'][1]:.2f}", ok="ok" if ok else "FAIL"))
    print(f"MuJoCo {mujoco.__version__}: {len(bodies)} free bodies, support top at {top:+.4f} m along up "
          f"{up.round(4).tolist()}, gravity {np.round(g, 4).tolist()}, {steps} steps of {m.opt.timestep:g} s")
    print_table(rows, [("name", "object", 18), ("mass", "mass kg", 8), ("geoms", "hulls", 5),
                       ("start", "start (m)", 20), ("moved", "moved mm", 8), ("rise", "up mm", 6), ("rot", "rot deg", 7),
                       ("gap0", "gap0 mm", 8), ("gapmin", "min gap mm", 10), ("pose", "pose mm/deg", 11), ("ok", "", 4)])
    if failures:
        for f in failures:
            print(f"drop_mujoco: FAIL: {f}", file=sys.stderr)
        return 1
    print(f"drop_mujoco: OK ({len(bodies)} objects)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
