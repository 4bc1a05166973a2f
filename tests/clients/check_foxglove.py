"""Reads OUT/scene.mcap with the official Python `mcap` reader and decodes every message with the official
Foxglove protobuf classes (`foxglove-schemas-protobuf`): the expected topics and schemas (each schema
record byte-identical to the official FileDescriptorSet), one SceneUpdate entity per object of scene.json
with its pose within 1e-6, one camera transform, point cloud, calibration and color image per used frame.

    python tests/clients/check_foxglove.py OUT
"""

from __future__ import annotations

import math
import sys
from collections import defaultdict
from pathlib import Path

from common import load_scene_json
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader

CLASSES = {
    "foxglove.SceneUpdate": SceneUpdate,
    "foxglove.FrameTransforms": FrameTransforms,
    "foxglove.PointCloud": PointCloud,
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.CameraCalibration": CameraCalibration,
}
TOPICS = {
    "/sdfest/objects": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms",
    "/sdfest/points": "foxglove.PointCloud",
    "/sdfest/color": "foxglove.CompressedImage",
    "/sdfest/calibration": "foxglove.CameraCalibration",
}
TOLERANCE = 1e-6


def fail(message: str) -> None:
    raise SystemExit(f"FAIL: {message}")


def official_descriptor(cls) -> descriptor_pb2.FileDescriptorSet:
    """The FileDescriptorSet of `cls` and its dependencies, as MCAP's protobuf profile stores it."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen = set()

    def add(fd):
        if fd.name in seen:
            return
        for dep in fd.dependencies:
            add(dep)
        seen.add(fd.name)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        fds.file.append(proto)

    add(cls.DESCRIPTOR.file)
    return fds


def main(out: Path) -> None:
    scene = load_scene_json(out)
    path = out / "scene.mcap"
    if not path.is_file():
        fail(f"{path} does not exist")
    by_topic = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if schema.encoding != "protobuf" or channel.message_encoding != "protobuf":
                fail(f"{channel.topic}: encodings {schema.encoding}/{channel.message_encoding}")
            cls = CLASSES.get(schema.name)
            if cls is None:
                fail(f"{channel.topic}: unexpected schema {schema.name}")
            stored = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            if {p.name: p for p in stored.file} != {p.name: p for p in official_descriptor(cls).file}:
                fail(f"{schema.name}: the schema differs from foxglove-schemas-protobuf's")
            decoded = cls.FromString(message.data)
            by_topic[channel.topic].append((message.log_time, decoded))
    for topic, schema in TOPICS.items():
        if topic not in by_topic:
            fail(f"no messages on {topic} ({schema}); topics: {sorted(by_topic)}")

    # The objects: one entity each, pose as scene.json says.
    updates = by_topic["/sdfest/objects"]
    if len(updates) != 1:
        fail(f"{len(updates)} scene updates, expected 1")
    entities = {e.id: e for e in updates[0][1].entities}
    objects = scene["objects"]
    if len(entities) != len(objects):
        fail(f"{len(entities)} entities for {len(objects)} objects")
    for o in objects:
        name = f"{o['category']}_{o['track_id']}"
        e = entities.get(name)
        if e is None:
            fail(f"no entity {name} (entities: {sorted(entities)})")
        if e.frame_id != "world" or len(e.triangles) != 1:
            fail(f"{name}: frame '{e.frame_id}', {len(e.triangles)} triangle lists")
        tri = e.triangles[0]
        p, q = tri.pose.position, tri.pose.orientation
        t, r = o["world_from_object"]["translation"], o["world_from_object"]["rotation_xyzw"]
        dt = max(abs(a - b) for a, b in zip([p.x, p.y, p.z], t))
        # q and -q are one rotation.
        dq = min(
            max(abs(a - b) for a, b in zip([q.x, q.y, q.z, q.w], r)),
            max(abs(a + b) for a, b in zip([q.x, q.y, q.z, q.w], r)),
        )
        if dt > TOLERANCE or dq > TOLERANCE:
            fail(f"{name}: pose off by {dt} m, {dq} in the quaternion")
        if len(tri.indices) % 3 or not tri.points or max(tri.indices) >= len(tri.points):
            fail(f"{name}: {len(tri.points)} points, {len(tri.indices)} indices")
        meta = {kv.key: kv.value for kv in e.metadata}
        if meta.get("category") != o["category"] or not e.texts:
            fail(f"{name}: metadata {meta}, {len(e.texts)} labels")
    print(f"  {len(entities)} entities, poses within {TOLERANCE} of scene.json")

    # Per used frame: a transform, a point cloud, a calibration and a color image, at one stamp each.
    stamps = {}
    for topic in ["/tf", "/sdfest/points", "/sdfest/calibration", "/sdfest/color"]:
        times = [t for t, _ in by_topic[topic]]
        if times != sorted(set(times)):
            fail(f"{topic}: log times not strictly increasing")
        stamps[topic] = times
    if len({tuple(v) for v in stamps.values()}) != 1:
        fail(f"per-frame topics differ in stamps: { {k: len(v) for k, v in stamps.items()} }")
    used = {v for o in objects for v in o["views_used"]}
    if len(stamps["/tf"]) < len(used):
        fail(f"{len(stamps['/tf'])} frames for {len(used)} used views")
    for _, m in by_topic["/tf"]:
        (tf,) = m.transforms
        if tf.parent_frame_id != "world" or tf.child_frame_id != "camera":
            fail(f"transform {tf.parent_frame_id} -> {tf.child_frame_id}")
        q = tf.rotation
        if abs(math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2) - 1) > 1e-9:
            fail("camera rotation is not a unit quaternion")
    for _, m in by_topic["/sdfest/points"]:
        names = [f.name for f in m.fields]
        if names[:3] != ["x", "y", "z"] or m.point_stride == 0 or len(m.data) % m.point_stride:
            fail(f"point cloud fields {names}, stride {m.point_stride}, {len(m.data)} bytes")
        if not m.data:
            fail("an empty point cloud")
    for _, m in by_topic["/sdfest/color"]:
        if m.format != "jpeg" or not m.data.startswith(b"\xff\xd8"):
            fail(f"color image format {m.format}")
    for _, m in by_topic["/sdfest/calibration"]:
        if len(m.K) != 9 or m.width == 0 or m.K[0] <= 0:
            fail(f"calibration {m.width}x{m.height}, K {list(m.K)}")
    overlays = [t for t in by_topic if t.startswith("/sdfest/overlay/")]
    print(
        f"  {len(stamps['/tf'])} frames with transform, point cloud, calibration and color; "
        f"{len(overlays)} overlay topics"
    )
    print("PASS: foxglove (scene.mcap read by mcap + foxglove-schemas-protobuf)")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(f"usage: {sys.argv[0]} OUT")
    main(Path(sys.argv[1]))
