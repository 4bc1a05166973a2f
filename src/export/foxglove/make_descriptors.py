#!/usr/bin/env python3
"""Writes the protobuf schemas (serialized FileDescriptorSets) of the Foxglove messages that
`scene.mcap` uses, as MCAP's protobuf profile stores them in schema records, from the official
definitions in `foxglove-schemas-protobuf` (PyPI, MIT licence, Foxglove Technologies):

    pip install foxglove-schemas-protobuf mcap-protobuf-support
    python3 src/export/foxglove/make_descriptors.py

The Rust side only embeds these bytes (include_bytes!) and encodes the messages itself.
"""

import importlib
from pathlib import Path

from mcap_protobuf.schema import build_file_descriptor_set

HERE = Path(__file__).resolve().parent
MESSAGES = ["SceneUpdate", "FrameTransforms", "PointCloud", "CompressedImage", "CameraCalibration"]

for name in MESSAGES:
    module = importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2")
    fds = build_file_descriptor_set(getattr(module, name))
    (HERE / f"{name}.fds").write_bytes(fds.SerializeToString())
    print(name, len(fds.file), "files")
