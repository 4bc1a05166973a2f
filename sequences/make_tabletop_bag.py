#!/usr/bin/env python3
"""Converts the shipped sample sequences/tabletop (sdfest folder layout) to sequences/tabletop_bag, a
rosbag2 bag folder as `ros2 bag record` writes one on ROS 2 Jazzy: MCAP storage split in two files with
lz4-compressed chunks, image_transport topics (PNG `compressed` color, `compressedDepth` 16UC1 depth, PNG
labels), CameraInfo (plumb_bob, no distortion), /tf (world -> camera_link per frame) and /tf_static
(camera_link -> camera_depth_optical_frame), and vision_msgs Detection2DArray with each label's category.

Everything is lossless, so `sdfest map` of the bag and of the folder see the same frames (tests/rosbag.rs).
Frames are stamped at 30 Hz from t = 1700000000 s (the folder has no stamps).

Run from the repository root:  python3 sequences/make_tabletop_bag.py
Needs: pip install mcap mcap-ros2-support lz4 rosbags numpy opencv-python-headless
"""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

ROOT = Path(__file__).resolve().parent
SOURCE = ROOT / "tabletop"
OUT = ROOT / "tabletop_bag"
T0_NS = 1_700_000_000_000_000_000
PERIOD_NS = 33_333_333
OPTICAL = "camera_depth_optical_frame"
# camera_link (x forward, y left, z up) -> optical frame (x right, y down, z forward).
LINK_FROM_OPTICAL_XYZW = np.array([-0.5, 0.5, -0.5, 0.5])
VISION_MSGS = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": "vision_msgs/ObjectHypothesis hypothesis\n"
    "geometry_msgs/PoseWithCovariance pose\n",
    "vision_msgs/msg/Detection2D": "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
    "vision_msgs/BoundingBox2D bbox\nstring id\n",
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
}
TYPES = [
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/msg/CameraInfo",
    "tf2_msgs/msg/TFMessage",
    "vision_msgs/msg/Detection2DArray",
]


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def qrot(q, v):
    p = qmul(qmul(q, np.array([*v, 0.0])), q * np.array([-1, -1, -1, 1]))
    return p[:3]


def header(ns, frame):
    return {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": frame}


def main():
    ts = get_typestore(Stores.ROS2_HUMBLE)
    vision = {}
    for name, text in VISION_MSGS.items():
        vision.update(get_types_from_msg(text, name))
    ts.register(vision)
    defs = {t: ts.generate_msgdef(t, ros_version=2)[0] for t in TYPES}

    camera = json.loads((SOURCE / "camera.json").read_text())
    poses = {}
    for line in (SOURCE / "poses.txt").read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        f, *v = line.split()
        poses[int(f)] = np.array([float(x) for x in v])
    detections = {}
    for line in (SOURCE / "detections.jsonl").read_text().splitlines():
        d = json.loads(line)
        detections[d["frame"]] = d["instances"]
    frames = sorted(poses)
    if OUT.exists():
        shutil.rmtree(OUT)
    OUT.mkdir()
    k = [camera["fx"], 0.0, camera["cx"], 0.0, camera["fy"], camera["cy"], 0.0, 0.0, 1.0]
    optical_from_link = LINK_FROM_OPTICAL_XYZW * np.array([-1, -1, -1, 1])
    counts, types, names = {}, {}, []
    halves = [frames[: len(frames) // 2], frames[len(frames) // 2 :]]
    for part, part_frames in enumerate(halves):
        name = f"tabletop_bag_{part}.mcap"
        names.append(name)
        with open(OUT / name, "wb") as f:
            writer = Writer(f, chunk_size=256 * 1024, compression=CompressionType.LZ4)
            schemas = {}

            def write(topic, ty, ns, value):
                if ty not in schemas:
                    schemas[ty] = writer.register_msgdef(ty, defs[ty])
                writer.write_message(topic, schemas[ty], value, log_time=ns, publish_time=ns)
                counts[topic] = counts.get(topic, 0) + 1
                types[topic] = ty

            if part == 0:
                ns = T0_NS - 1
                write(
                    "/tf_static",
                    "tf2_msgs/msg/TFMessage",
                    ns,
                    {
                        "transforms": [
                            {
                                "header": header(ns, "camera_link"),
                                "child_frame_id": OPTICAL,
                                "transform": {
                                    "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
                                    "rotation": dict(zip("xyzw", LINK_FROM_OPTICAL_XYZW.tolist())),
                                },
                            }
                        ]
                    },
                )
            for i in part_frames:
                ns = T0_NS + i * PERIOD_NS
                t, q = poses[i][:3], poses[i][3:]
                # world_from_link = world_from_optical * optical_from_link (no translation between them).
                q_link = qmul(q, optical_from_link)
                write(
                    "/tf",
                    "tf2_msgs/msg/TFMessage",
                    ns,
                    {
                        "transforms": [
                            {
                                "header": header(ns, "world"),
                                "child_frame_id": "camera_link",
                                "transform": {
                                    "translation": dict(zip("xyz", t.tolist())),
                                    "rotation": dict(zip("xyzw", q_link.tolist())),
                                },
                            }
                        ]
                    },
                )
                write(
                    "/camera/depth/camera_info",
                    "sensor_msgs/msg/CameraInfo",
                    ns,
                    {
                        "header": header(ns, OPTICAL),
                        "height": camera["height"],
                        "width": camera["width"],
                        "distortion_model": "plumb_bob",
                        "d": [0.0] * 5,
                        "k": k,
                        "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                        "p": [k[0], 0, k[2], 0, 0, k[4], k[5], 0, 0, 0, 1.0, 0],
                        "binning_x": 0,
                        "binning_y": 0,
                        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
                    },
                )
                stem = f"{i:06d}.png"
                color = (SOURCE / "rgb" / stem).read_bytes()
                write(
                    "/camera/color/image_raw/compressed",
                    "sensor_msgs/msg/CompressedImage",
                    ns,
                    {"header": header(ns, OPTICAL), "format": "rgb8; png compressed bgr8", "data": color},
                )
                depth = cv2.imread(str(SOURCE / "depth" / stem), cv2.IMREAD_UNCHANGED)
                assert depth.dtype == np.uint16 and camera["depth_scale"] == 1000.0
                ok, png = cv2.imencode(".png", depth)
                assert ok
                config = np.array([0], "<i4").tobytes() + np.array([0.0, 0.0], "<f4").tobytes()
                write(
                    "/camera/depth/image_rect_raw/compressedDepth",
                    "sensor_msgs/msg/CompressedImage",
                    ns,
                    {"header": header(ns, OPTICAL), "format": "16UC1; compressedDepth png", "data": config + png.tobytes()},
                )
                masks = (SOURCE / "masks" / stem).read_bytes()
                write(
                    "/camera/instances/image/compressed",
                    "sensor_msgs/msg/CompressedImage",
                    ns,
                    {"header": header(ns, OPTICAL), "format": "mono16; png compressed", "data": masks},
                )
                dets = []
                for inst in detections.get(i, []):
                    dets.append(
                        {
                            "header": header(ns, OPTICAL),
                            "results": [
                                {
                                    "hypothesis": {"class_id": inst["category"], "score": inst["score"]},
                                    "pose": {
                                        "pose": {
                                            "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                                            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                                        },
                                        "covariance": [0.0] * 36,
                                    },
                                }
                            ],
                            "bbox": {"center": {"position": {"x": 0.0, "y": 0.0}, "theta": 0.0}, "size_x": 0.0, "size_y": 0.0},
                            "id": str(inst["label"]),
                        }
                    )
                write(
                    "/camera/instances/detections",
                    "vision_msgs/msg/Detection2DArray",
                    ns,
                    {"header": header(ns, OPTICAL), "detections": dets},
                )
            writer.finish()
    lines = [
        "rosbag2_bagfile_information:",
        "  version: 5",
        "  storage_identifier: mcap",
        f"  duration:\n    nanoseconds: {(len(frames) - 1) * PERIOD_NS + 1}",
        f"  starting_time:\n    nanoseconds_since_epoch: {T0_NS - 1}",
        f"  message_count: {sum(counts.values())}",
        "  topics_with_message_count:",
    ]
    for topic in sorted(counts):
        lines += [
            "    - topic_metadata:",
            f"        name: {topic}",
            f"        type: {types[topic]}",
            "        serialization_format: cdr",
            '        offered_qos_profiles: ""',
            f"      message_count: {counts[topic]}",
        ]
    lines += ['  compression_format: ""', '  compression_mode: ""', "  relative_file_paths:"]
    lines += [f"    - {n}" for n in names]
    lines += ["  ros_distro: jazzy"]
    (OUT / "metadata.yaml").write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}: {len(frames)} frames in {len(names)} files, {sum(counts.values())} messages")


if __name__ == "__main__":
    main()
