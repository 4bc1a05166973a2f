"""The multi-view protocol in three lines: fit one object to your own views and score it.

    python python/examples/multiview.py            # from the repository root, after `pip install ./python`

Here the views are three frames of the shipped sample (the can, label 2); an evaluation script passes its
own depth images, masks, poses and intrinsics the same way.
"""

import json
from pathlib import Path

import numpy as np

import sdfest

repo = Path(__file__).resolve().parents[2]
seq = sdfest.read_sequence(repo / "sequences/tabletop")
views = [seq[i] for i in (0, 10, 20)]
depths, masks, poses = [v.depth for v in views], [v.labels == 2 for v in views], [v.world_from_camera for v in views]

# The three lines:
can = sdfest.fit(depths, masks, poses, views[0].intrinsics, "can", models=repo / "models")
gt = next(o for o in json.loads((repo / "sequences/tabletop/groundtruth.json").read_text())["objects"] if o["category"] == "can")
position_m, angle_deg = sdfest.metrics.pose_errors(sdfest.pose_matrix(gt["world_from_object"]["translation"], gt["world_from_object"]["rotation_xyzw"]), can.world_from_object, "y")

print(f"can fitted at {np.round(can.world_from_object[:3, 3], 4)} m, scale {can.scale:.4f} m")
print(f"against the ground truth: {position_m * 1000:.1f} mm, {angle_deg:.1f} deg (about the can's axis)")
