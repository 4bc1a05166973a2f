"""Type stubs of the Rust extension module (python/src/lib.rs). Use the wrappers in `sdfest` instead."""

from typing import Optional

import numpy as np
import numpy.typing as npt

__version__: str

class SdfestError(Exception):
    """An error reported by sdfest; the message is the Rust error's."""

class Frame:
    @property
    def index(self) -> int: ...
    @property
    def timestamp(self) -> float: ...
    @property
    def depth(self) -> npt.NDArray[np.float32]: ...
    @property
    def color(self) -> Optional[npt.NDArray[np.uint8]]: ...
    @property
    def labels(self) -> Optional[npt.NDArray[np.uint16]]: ...
    @property
    def instances(self) -> list[tuple[int, str, float]]: ...
    @property
    def world_from_camera(self) -> Optional[npt.NDArray[np.float64]]: ...
    @property
    def intrinsics(self) -> tuple[float, float, float, float, int, int]: ...

class Sequence:
    def __len__(self) -> int: ...
    def frame(self, i: int) -> Frame: ...
    def describe(self) -> list[str]: ...
    def warnings(self) -> list[str]: ...
    def info(self) -> tuple[str, str, int, int, int]: ...

class Scene:
    def scene_json(self) -> str: ...
    def mesh(self, k: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint32]]: ...
    def write(self, out: str, force: bool = False, mcap: bool = True) -> str: ...

class Mapper:
    def __init__(
        self,
        models: str,
        category: Optional[str] = None,
        views: Optional[int] = None,
        iterations: Optional[int] = None,
        initializer: Optional[str] = None,
        objectness: bool = True,
        far_field: float = 2.0,
    ) -> None: ...
    def map_sequence(self, sequence: Sequence, progress: bool = False) -> Scene: ...
    def map_frames(self, frames: list[dict], progress: bool = False) -> Scene: ...

def read_sequence(
    path: str,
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
) -> Sequence: ...
def fit(
    frames: list[dict],
    category: str,
    models: str,
    initializer: Optional[str] = None,
    iterations: Optional[int] = None,
) -> Scene: ...
def point_metrics(
    gt: npt.NDArray[np.float64],
    rec: npt.NDArray[np.float64],
    thresholds: list[float] = ...,
    normalize: bool = False,
) -> str: ...
def pose_errors(
    gt: npt.NDArray[np.float64], pred: npt.NDArray[np.float64], symmetry: str = "none"
) -> tuple[float, float]: ...
def evaluate(scene_dir: str, groundtruth: str, points: int = 2000, seed: int = 0) -> str: ...
