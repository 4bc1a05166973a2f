#!/usr/bin/env python3
"""Draws a picture of a run's scene.mcap from what the file holds, as Foxglove's 3D panel shows it: the
point clouds of the used frames placed by their camera transforms, the fitted objects' triangle lists in
their category colours with their labels, and the camera path. Reads the file with the official `mcap`
reader and Foxglove's protobuf classes; draws with numpy and Pillow (a z-buffered point splat, no GPU).

    python3 docs/render_scene_mcap.py OUT/scene.mcap docs/scene_mcap.png

Needs: pip install mcap foxglove-schemas-protobuf numpy pillow
"""

import sys
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from PIL import Image, ImageDraw

WIDTH, HEIGHT = 960, 640
FOCAL = 900.0
BACKGROUND = (24, 26, 32)


def rotation(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def read(path):
    transforms, clouds, update = {}, [], None
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema.name == "foxglove.FrameTransforms":
                (t,) = FrameTransforms.FromString(message.data).transforms
                transforms[message.log_time] = (
                    rotation(t.rotation),
                    np.array([t.translation.x, t.translation.y, t.translation.z]),
                )
            elif schema.name == "foxglove.PointCloud":
                clouds.append((message.log_time, PointCloud.FromString(message.data)))
            elif schema.name == "foxglove.SceneUpdate":
                update = SceneUpdate.FromString(message.data)
    return transforms, clouds, update


def main(path, out):
    transforms, clouds, update = read(path)
    points, colors = [], []
    for t, cloud in clouds:
        r, p = transforms[t]
        raw = np.frombuffer(cloud.data, dtype=np.uint8).reshape(-1, cloud.point_stride)
        xyz = raw[:, :12].copy().view(np.float32).reshape(-1, 3).astype(np.float64)
        points.append(xyz @ r.T + p)
        colors.append(raw[:, 12:15].astype(np.float64))
    points, colors = np.concatenate(points), np.concatenate(colors)
    cam_path = np.array([p for _, (_, p) in sorted(transforms.items())])

    # Objects: vertices in the world, shaded by their normals.
    obj_pts, obj_cols, labels = [], [], []
    light = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    for e in update.entities:
        tri = e.triangles[0]
        r = rotation(tri.pose.orientation)
        p = np.array([tri.pose.position.x, tri.pose.position.y, tri.pose.position.z])
        v = np.array([[q.x, q.y, q.z] for q in tri.points]) @ r.T + p
        idx = np.array(tri.indices).reshape(-1, 3)
        n = np.zeros_like(v)
        fn = np.cross(v[idx[:, 1]] - v[idx[:, 0]], v[idx[:, 2]] - v[idx[:, 0]])
        for k in range(3):
            np.add.at(n, idx[:, k], fn)
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        base = np.array([tri.color.r, tri.color.g, tri.color.b]) * 255
        shade = 0.35 + 0.65 * np.clip(np.abs(n @ light), 0, 1)
        obj_pts.append(v)
        obj_cols.append(shade[:, None] * base[None, :])
        t = e.texts[0]
        labels.append((np.array([t.pose.position.x, t.pose.position.y, t.pose.position.z]), t.text))
    obj_pts, obj_cols = np.concatenate(obj_pts), np.concatenate(obj_cols)

    # The up direction: the normal of the plane of the camera path (an orbit around the objects).
    target = obj_pts.mean(axis=0)
    up = np.cross(cam_path[-1] - cam_path[0], cam_path[len(cam_path) // 2] - cam_path[0])
    if np.linalg.norm(up) < 1e-9:
        up = np.array([0.0, 0.0, 1.0])
    up /= np.linalg.norm(up)
    if np.dot(up, cam_path.mean(axis=0) - target) < 0:
        up = -up
    # Behind and above the first camera, so that the path around the objects is in view.
    eye = target + 1.6 * (cam_path[0] - target) + 0.5 * up
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    view = np.stack([right, down, forward])

    def project(x):
        c = (x - eye) @ view.T
        z = c[:, 2]
        return FOCAL * c[:, 0] / z + WIDTH / 2, FOCAL * c[:, 1] / z + HEIGHT / 2, z

    image = np.zeros((HEIGHT, WIDTH, 3)) + BACKGROUND
    depth = np.full((HEIGHT, WIDTH), np.inf)
    for pts, cols, radius in [(points, colors * 0.8, 1), (obj_pts, obj_cols, 1)]:
        u, v, z = project(pts)
        order = np.argsort(-z)
        for du in range(-radius, radius + 1):
            for dv in range(-radius, radius + 1):
                uu = np.round(u[order]).astype(int) + du
                vv = np.round(v[order]).astype(int) + dv
                ok = (z[order] > 0.05) & (uu >= 0) & (uu < WIDTH) & (vv >= 0) & (vv < HEIGHT)
                uu, vv, zz, cc = uu[ok], vv[ok], z[order][ok], cols[order][ok]
                closer = zz < depth[vv, uu]
                depth[vv[closer], uu[closer]] = zz[closer]
                image[vv[closer], uu[closer]] = cc[closer]
    picture = Image.fromarray(image.clip(0, 255).astype(np.uint8))
    draw = ImageDraw.Draw(picture)
    u, v, z = project(cam_path)
    path_px = [(a, b) for a, b, c in zip(u, v, z) if c > 0.05]
    draw.line(path_px, fill=(255, 220, 80), width=2)
    for a, b in path_px:
        draw.ellipse([a - 3, b - 3, a + 3, b + 3], outline=(255, 220, 80))
    for at, text in labels:
        (a,), (b,), (c,) = project(at[None, :])
        if c > 0.05:
            draw.text((a - 20, b - 18), text, fill=(255, 255, 255))
    draw.text((10, 10), f"{Path(path).name}: {len(clouds)} frames, {len(update.entities)} objects", fill=(200, 200, 200))
    picture.save(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(f"usage: {sys.argv[0]} SCENE.mcap OUT.png")
    main(sys.argv[1], sys.argv[2])
