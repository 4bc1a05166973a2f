"""The paper's metrics (method §7, the cpas-toolbox definitions), computed by the same Rust code as
`sdfest eval`:

- `point_metrics(gt, rec)`: mean accuracy (rec -> gt), mean completeness (gt -> rec), symmetric chamfer,
  precision / recall / F-score at 1 cm and at `thresholds`; points (N, 3) metres, or in units of the
  ground truth's diameter with `normalize=True`.
- `pose_errors(gt, pred, symmetry)`: position error (metres) and orientation error (degrees) of 4x4 poses,
  about the symmetry axis (`"y"` for bottles, bowls, cans, cups without handles) when there is one.
"""

from __future__ import annotations

import json
from typing import Any, Sequence

import numpy as np

from . import _sdfest

__all__ = ["point_metrics", "pose_errors", "chamfer", "fscore"]


def _points(a: Any, name: str) -> np.ndarray:
    p = np.ascontiguousarray(a, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise _sdfest.SdfestError(f"{name} must be an (N, 3) array, got shape {p.shape}")
    return p


def point_metrics(gt: Any, rec: Any, thresholds: Sequence[float] = (), normalize: bool = False) -> dict:
    """All point metrics of `rec` against `gt` as a dict: `mean_accuracy`, `mean_completeness`,
    `symmetric_chamfer`, `gt_diameter` (with `normalize`), `at_1cm` and `thresholds` (each with
    `threshold`, `precision`, `recall`, `fscore`)."""
    return json.loads(
        _sdfest.point_metrics(
            _points(gt, "gt"), _points(rec, "rec"), [float(t) for t in thresholds], normalize
        )
    )


def chamfer(gt: Any, rec: Any) -> float:
    """Symmetric chamfer distance, metres: the mean of accuracy and completeness."""
    return point_metrics(gt, rec)["symmetric_chamfer"]


def fscore(gt: Any, rec: Any, threshold: float = 0.01) -> float:
    """F-score at `threshold` metres."""
    return point_metrics(gt, rec, [threshold])["thresholds"][0]["fscore"]


def pose_errors(gt: Any, pred: Any, symmetry: str = "none") -> tuple:
    """(position error in metres, orientation error in degrees) of `pred` against `gt` (4x4 rigid
    transforms); `symmetry` is "none", "x", "y" or "z", the object's axis of rotational symmetry."""
    return _sdfest.pose_errors(
        np.ascontiguousarray(gt, dtype=np.float64),
        np.ascontiguousarray(pred, dtype=np.float64),
        symmetry,
    )
