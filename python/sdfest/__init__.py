"""sdfest from Python: read posed RGB-D recordings, map them into objects, fit one object to your own views,
and score the result with the paper's metrics.

    import sdfest
    seq = sdfest.read_sequence("sequences/tabletop")          # lazy: frames decode when indexed
    scene = sdfest.Mapper(models="models").map(seq)            # the models load once per Mapper
    for o in scene.objects:
        print(o.category, o.world_from_object[:3, 3], o.scale)
    scene.write("outputs/tabletop")                            # scene.json, scene.glb, scene.mcap, ...

Units are SI (metres, radians; angles reported by `metrics.pose_errors` are degrees, as named). Poses are
4x4 float64 arrays named by their frames (`world_from_camera`: camera OpenCV optical frame -> world).
Errors from the Rust side are raised as `SdfestError` with the Rust message.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Optional, Sequence as SequenceType, Union

import numpy as np

from . import _sdfest
from ._sdfest import SdfestError

__all__ = [
    "Frame",
    "MappedObject",
    "Mapper",
    "Scene",
    "SdfestError",
    "Sequence",
    "evaluate",
    "fit",
    "metrics",
    "pose_matrix",
    "read_sequence",
]
__version__ = _sdfest.__version__

PathLike = Union[str, "os.PathLike[str]"]


def _models_folder(models: Optional[PathLike]) -> str:
    """The models folder: `models`, else $SDFEST_MODELS, else ./models."""
    if models is not None:
        return os.fspath(models)
    return os.environ.get("SDFEST_MODELS", "models")


@dataclass(frozen=True)
class Frame:
    """One decoded frame. `depth` is float32 metres (H, W), 0 where invalid; `color` uint8 (H, W, 3) or None;
    `labels` uint16 (H, W), 0 = background, or None, with `instances` as (label, category, score);
    `world_from_camera` float64 (4, 4) or None; `intrinsics` (fx, fy, cx, cy) pixels with pixel centres
    at integers, and `width`, `height`."""

    index: int
    timestamp: float
    depth: np.ndarray
    color: Optional[np.ndarray]
    labels: Optional[np.ndarray]
    instances: list
    world_from_camera: Optional[np.ndarray]
    intrinsics: tuple
    width: int
    height: int


def _frame(f: Any) -> Frame:
    fx, fy, cx, cy, width, height = f.intrinsics
    return Frame(
        index=f.index,
        timestamp=f.timestamp,
        depth=f.depth,
        color=f.color,
        labels=f.labels,
        instances=list(f.instances),
        world_from_camera=f.world_from_camera,
        intrinsics=(fx, fy, cx, cy),
        width=width,
        height=height,
    )


class Sequence:
    """A recording opened with `read_sequence`: `len(seq)`, `seq[i]` and iteration decode frames one at a
    time, as the Rust `Sequence` does."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    def __len__(self) -> int:
        return len(self._inner)

    def __getitem__(self, i: int) -> Frame:
        return _frame(self._inner.frame(i))

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def describe(self) -> list:
        """What the recording holds (topics or files, frames, poses), as `sdfest inspect` lists it."""
        return self._inner.describe()

    @property
    def warnings(self) -> list:
        """What the reader found but could not use (counted, with the first frame numbers)."""
        return self._inner.warnings()

    @property
    def format(self) -> str:
        return self._inner.info()[0]

    @property
    def path(self) -> str:
        return self._inner.info()[1]

    def __repr__(self) -> str:
        fmt, path, raw, kept, skipped = self._inner.info()
        return f"Sequence({path!r}, {fmt}, {kept} frames, {skipped} skipped without a pose)"


def read_sequence(
    path: PathLike,
    *,
    missing_pose: str = "skip",
    depth_topic: Optional[str] = None,
    color_topic: Optional[str] = None,
    camera_info_topic: Optional[str] = None,
    color_camera_info_topic: Optional[str] = None,
    mask_topic: Optional[str] = None,
    detections_topic: Optional[str] = None,
    pose_topic: Optional[str] = None,
    pose_frame: Optional[str] = None,
    fixed_frame: Optional[str] = None,
) -> Sequence:
    """Opens a recording: an .mcap or .db3 file, a rosbag2 bag folder, an sdfest folder, a TUM RGB-D or
    Redwood folder, or a folder with one depth.png. Frames without a pose are skipped (`missing_pose=
    "skip"`), refused (`"error"`) or kept (`"keep"`). The topic options are those of `sdfest map`."""
    return Sequence(
        _sdfest.read_sequence(
            os.fspath(path),
            missing_pose=missing_pose,
            depth_topic=depth_topic,
            color_topic=color_topic,
            camera_info_topic=camera_info_topic,
            color_camera_info_topic=color_camera_info_topic,
            mask_topic=mask_topic,
            detections_topic=detections_topic,
            pose_topic=pose_topic,
            pose_frame=pose_frame,
            fixed_frame=fixed_frame,
        )
    )


def pose_matrix(translation: SequenceType[float], xyzw: SequenceType[float]) -> np.ndarray:
    """The 4x4 float64 transform of a translation (metres) and a unit quaternion [x, y, z, w], as
    `scene.json` and `groundtruth.json` store poses."""
    x, y, z, w = xyzw
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = translation
    return m


@dataclass(frozen=True)
class MappedObject:
    """A fitted object. `world_from_object` float64 (4, 4) (object frame: y up, centred); `scale` metres
    (half the side of the SDF cube); `latent` float32 shape code; `log_aspect` the log ratio of height to
    width that the decoded latent is stretched by (0: the latent's own shape); `extents` metres of the
    mesh's box in the object frame; `vertices` float64 (N, 3) metres in the object frame and `faces`
    uint32 (M, 3); `residuals` one dict per view (frame, depth loss, SDF loss, inliers, ...); `record`
    the whole `scene.json` entry."""

    category: str
    track_id: int
    world_from_object: np.ndarray
    scale: float
    latent: np.ndarray
    log_aspect: float
    extents: np.ndarray
    score: float
    vertices: np.ndarray
    faces: np.ndarray
    residuals: list
    record: dict = field(repr=False)


class Scene:
    """The result of a map: `objects` (`MappedObject`), `skipped` tracks, `warnings`, `timings` (seconds
    per stage), `record` (the `scene.json` dict); `write(out_dir)` writes the run folder."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.record: dict = json.loads(inner.scene_json())
        objects = []
        for k, o in enumerate(self.record["objects"]):
            vertices, faces = inner.mesh(k)
            t = o["world_from_object"]
            objects.append(
                MappedObject(
                    category=o["category"],
                    track_id=o["track_id"],
                    world_from_object=pose_matrix(t["translation"], t["rotation_xyzw"]),
                    scale=o["scale_m"],
                    latent=np.asarray(o["latent"], dtype=np.float32),
                    log_aspect=float(o.get("log_aspect", 0.0)),
                    extents=np.asarray(o["extents_m"], dtype=np.float64),
                    score=o["score"],
                    vertices=vertices,
                    faces=faces,
                    residuals=o["residuals"],
                    record=o,
                )
            )
        self.objects: list = objects

    @property
    def skipped(self) -> list:
        return self.record["skipped"]

    @property
    def warnings(self) -> list:
        return self.record["warnings"]

    @property
    def timings(self) -> dict:
        return self.record["timings"]

    def write(self, out_dir: PathLike, *, force: bool = False, mcap: bool = True) -> Path:
        """Writes the run folder as `sdfest map` does (scene.json, scene.glb, scene.mcap unless `mcap=False`,
        URDF/MJCF sidecars, overlays), under a temporary name renamed when complete; `force` replaces a
        folder an earlier run wrote."""
        return Path(self._inner.write(os.fspath(out_dir), force=force, mcap=mcap))

    def __repr__(self) -> str:
        cats = ", ".join(o.category for o in self.objects)
        return f"Scene({len(self.objects)} objects: {cats})"


def _frame_input(
    depth: Any,
    world_from_camera: Any,
    intrinsics: SequenceType[float],
    color: Any = None,
    labels: Any = None,
    instances: SequenceType = (),
    timestamp: float = 0.0,
) -> dict:
    return {
        "depth": np.ascontiguousarray(depth, dtype=np.float32),
        "color": None if color is None else np.ascontiguousarray(color, dtype=np.uint8),
        "labels": None if labels is None else np.ascontiguousarray(labels, dtype=np.uint16),
        "instances": [(int(l), str(c), float(s)) for l, c, s in instances],
        "world_from_camera": np.ascontiguousarray(world_from_camera, dtype=np.float64),
        "intrinsics": tuple(float(x) for x in intrinsics),
        "timestamp": float(timestamp),
    }


class Mapper:
    """Loads the per-category models once (`models`: the models folder, default $SDFEST_MODELS or ./models)
    and maps recordings with the settings of `sdfest map`: `category` fixes the category of objects found
    without one, `views` the views per object, `iterations` the joint fit's iterations, `initializer`
    'auto', 'network' or 'grid', `objectness` the classifier for tracks without a category, `far_field`
    the depth (metres) beyond which nothing is used."""

    def __init__(
        self,
        models: Optional[PathLike] = None,
        *,
        category: Optional[str] = None,
        views: Optional[int] = None,
        iterations: Optional[int] = None,
        initializer: Optional[str] = None,
        objectness: bool = True,
        far_field: float = 2.0,
    ) -> None:
        self._inner = _sdfest.Mapper(
            _models_folder(models),
            category=category,
            views=views,
            iterations=iterations,
            initializer=initializer,
            objectness=objectness,
            far_field=far_field,
        )

    def map(
        self,
        recording: Union[PathLike, Sequence, SequenceType[dict]],
        *,
        progress: bool = False,
        **reading: Any,
    ) -> Scene:
        """Maps a recording: a path (opened as `sdfest map` opens it, with `reading` the options of
        `read_sequence`, e.g. `depth_topic`), a `Sequence`, or a list of frames as dicts with `depth` (H, W)
        metres, `world_from_camera` (4, 4), `intrinsics` (fx, fy, cx, cy), and optional `color` (H, W, 3),
        `labels` (H, W) with `instances` [(label, category, score)], `timestamp`. The interpreter is
        released while it runs; `progress` prints the stages on standard error."""
        if isinstance(recording, (str, os.PathLike)):
            # As the command line: frames without a pose are kept, and the pipeline skips them (a single
            # unposed frame defines the world).
            reading.setdefault("missing_pose", "keep")
            recording = read_sequence(recording, **reading)
        elif reading:
            raise SdfestError(f"reading options {sorted(reading)} apply to a path, not to {type(recording).__name__}")
        if isinstance(recording, Sequence):
            return Scene(self._inner.map_sequence(recording._inner, progress=progress))
        frames = [_frame_input(**f) for f in recording]
        return Scene(self._inner.map_frames(frames, progress=progress))


def fit(
    depths: SequenceType[Any],
    masks: SequenceType[Any],
    world_from_cameras: SequenceType[Any],
    intrinsics: Union[SequenceType[float], SequenceType[SequenceType[float]]],
    category: str,
    *,
    models: Optional[PathLike] = None,
    init: Optional[str] = None,
    iterations: Optional[int] = None,
) -> MappedObject:
    """Fits one object of `category` to your own views (the multi-view protocol of method §8): `depths`
    (H, W) metres, boolean `masks` (H, W) of the object, `world_from_cameras` (4, 4) and `intrinsics`
    (fx, fy, cx, cy), one per view or one for all. `init` is the initializer ('auto', 'network', 'grid').
    Raises `SdfestError` when no object can be fitted."""
    n = len(depths)
    if not (len(masks) == len(world_from_cameras) == n) or n == 0:
        raise SdfestError(
            f"fit needs as many masks and poses as depths (got {n} depths, {len(masks)} masks, "
            f"{len(world_from_cameras)} poses)"
        )
    if len(intrinsics) == 4 and np.isscalar(intrinsics[0]):
        intrinsics = [intrinsics] * n
    frames = [
        _frame_input(
            depth=d,
            world_from_camera=p,
            intrinsics=k,
            labels=np.asarray(m, dtype=bool).astype(np.uint16),
            instances=[(1, category, 1.0)],
            timestamp=float(i),
        )
        for i, (d, m, p, k) in enumerate(zip(depths, masks, world_from_cameras, intrinsics))
    ]
    scene = Scene(
        _sdfest.fit(
            frames,
            category,
            _models_folder(models),
            initializer=init,
            iterations=iterations,
        )
    )
    if not scene.objects:
        reasons = "; ".join(s.get("reason", "") for s in scene.skipped) or "no track"
        raise SdfestError(f"no {category} could be fitted to the views: {reasons}")
    return scene.objects[0]


def evaluate(
    scene: Union[Scene, PathLike], groundtruth: PathLike, *, points: int = 2000, seed: int = 0
) -> dict:
    """Compares a map (a `Scene`, or a run folder with its scene.json) with a groundtruth.json as `sdfest
    eval` does: per-object pose and shape errors, the paper's correctness criteria. Returns the
    `metrics.json` record as a dict. A `Scene` is written to a temporary run folder first (its meshes are
    what the shape metrics sample)."""
    if isinstance(scene, Scene):
        import tempfile

        with tempfile.TemporaryDirectory(prefix="sdfest-eval-") as tmp:
            run = scene.write(Path(tmp) / "run", mcap=False)
            return evaluate(run, groundtruth, points=points, seed=seed)
    return json.loads(_sdfest.evaluate(os.fspath(scene), os.fspath(groundtruth), points=points, seed=seed))


from . import metrics  # noqa: E402  (uses _sdfest, imported above)
