"""Type stubs of p2net (the Rust extension p2net._p2net)."""

from os import PathLike
from typing import Any, Dict, Iterator, Literal, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, PathLike]
_Floats = Union[npt.NDArray[np.float32], npt.NDArray[np.float64]]
_Ints = npt.NDArray[np.integer]
Method = Literal[
    "none", "temporal-vote", "knn-vote", "rangenet-knn", "rangenet-knn-temporal", "p2net"
]

__version__: str
METHODS: Tuple[str, ...]

class Refiner:
    """The online refiner: push the frames of a sequence in time order.

    ``Refiner(run_dir, method="p2net")`` loads the network of a ``p2net
    train`` run directory (checked against the label config); the baselines
    ``none``, ``temporal-vote``, ``knn-vote``, ``rangenet-knn`` and
    ``rangenet-knn-temporal`` need no run directory (the two rangenet-knn
    methods run with RangeNet++'s defaults, k = 5 in a 5 x 5 window of the
    HDL-64's 64 x 2048 range image, sigma 1, cut-off 1 m, and return their
    labels' one-hot as ``probs``). The
    refiner keeps the K previous frames itself; call :meth:`reset` before
    the next sequence. The same options as ``p2net refine``.

    Raises ``OSError`` when the run directory cannot be read, ``ValueError``
    for a bad option or a run made for another label config.
    """

    def __init__(
        self,
        run_dir: Optional[_Path] = None,
        method: Method = "p2net",
        device: str = "cpu",
        weights: Literal["best", "last"] = "best",
        prev: int = 2,
        max_dist: float = 0.5,
        config: Optional[_Path] = None,
        precision: Literal["fp32", "bf16", "int8", "auto"] = "fp32",
        skip: Literal["off", "auto"] = "off",
    ) -> None:
        """``precision`` and ``skip`` are ``p2net refine``'s ``--precision`` /
        ``--skip`` (P²Net only): int8 and ``skip="auto"`` use the run's
        ``calibration.json`` from ``p2net calibrate``; ``"auto"`` picks int8
        or bf16 on Intel AMX, else fp32."""
        ...
    def push(
        self,
        points: _Floats,
        probs: _Floats,
        pose: Optional[_Floats] = None,
        tr: Optional[_Floats] = None,
    ) -> Tuple[npt.NDArray[np.uint32], npt.NDArray[np.float32]]:
        """Refines the next frame; returns ``(labels, probs)``.

        - ``points``: ``(N, 4)`` x, y, z, remission in the LiDAR's own
          coordinates (``(N, 3)``: remission 0), float32 or float64;
        - ``probs``: ``(N, q)`` the segmenter's class probabilities in
          train-id order, float32 or float64;
        - ``pose``: ``(4, 4)`` or ``(3, 4)`` ``world_from_velo``, the LiDAR's
          pose in its world; with ``tr`` (KITTI ``calib.txt`` Tr,
          cam_from_velo) ``pose`` is the camera pose of ``poses.txt``
          instead and ``world_from_velo = inv(tr) @ pose @ tr``; ``None``:
          the refiner's LiDAR odometry estimates it from ``points`` (the
          world is then the first scan's frame; ``pose()`` returns the
          estimate). A sequence is pushed all with poses or all without
          until ``reset()``.

        ``labels`` are raw SemanticKITTI ids (uint32, as written to
        ``predictions/NNNNNN.label``), ``probs`` the refined ``(N, q)``
        float32 probabilities. Raises ``ValueError`` for a frame without
        points, wrong q, non-finite values or a pose that is not rigid; the
        refiner is unchanged then and takes the next frame.
        """
    def timing(self) -> Optional[Dict[str, float]]:
        """Milliseconds the last ``push`` spent per stage, as ``p2net bench``
        names them: ``align``, ``nn`` (of it ``nn_build`` and ``nn_query``,
        which overlap), ``skip`` (deciding which points the skip rule leaves
        to their own scores), ``features``, ``network``. ``None`` before the first
        push and for the methods without a history stage (none, knn-vote,
        rangenet-knn and its temporal version)."""
    def pose(self) -> Optional[npt.NDArray[np.float64]]:
        """The last pushed frame's ``(4, 4)`` ``world_from_velo``: the one
        given, or the odometry's estimate; ``None`` before the first push."""
    def reset(self) -> None:
        """Forgets the previous frames and the odometry's map: the next push
        starts a new sequence."""
    @property
    def method(self) -> str: ...
    @property
    def num_classes(self) -> int:
        """q: the label config's train ids."""
    @property
    def prev_frames(self) -> int:
        """Previous frames used (0 for none, knn-vote and rangenet-knn)."""
    @property
    def pushed(self) -> int:
        """Frames pushed since the last reset."""

class BagClouds(Iterator[Tuple[float, npt.NDArray[np.float32]]]):
    """What :func:`read_bag` returns: an iterator over a topic's clouds."""

    def __iter__(self) -> "BagClouds": ...
    def __next__(self) -> Tuple[float, npt.NDArray[np.float32]]: ...

def read_bag(path: _Path, topic: str) -> BagClouds:
    """The clouds of a ``sensor_msgs/msg/PointCloud2`` topic of a ROS 2 bag
    (MCAP), streamed in file order: ``(stamp, points)`` per message, the
    header stamp in seconds and the finite points as ``(N, 4)`` float32
    x, y, z, intensity (0 where the cloud has none; NaN points left out, as
    ``p2net bag export`` writes them). Any field datatype, order, padding
    and byte order, organized or not; zstd, lz4 or uncompressed chunks. A
    topic that is not in the bag (the message lists its PointCloud2 topics),
    one of another type, a cloud without x/y/z or a truncated file raise
    ``ValueError`` naming the topic and message index; ``OSError`` when the
    file cannot be read."""

def read_scan(path: _Path) -> npt.NDArray[np.float32]:
    """A ``velodyne/NNNNNN.bin``: ``(N, 4)`` float32 x, y, z, remission."""

def write_scan(path: _Path, points: _Floats) -> None:
    """Writes ``(N, 4)`` points as a ``.bin`` (atomically)."""

def read_labels(path: _Path, points: Optional[int] = None) -> npt.NDArray[np.uint32]:
    """A ``.label`` file: ``(N,)`` uint32 (raw id in the low 16 bits);
    with ``points``, any other count is an error."""

def write_labels(path: _Path, labels: _Ints) -> None:
    """Writes raw label ids as a ``.label`` file (atomically)."""

def read_scores(
    path: _Path, points: Optional[int] = None, num_classes: Optional[int] = None
) -> npt.NDArray[np.float32]:
    """A scores ``.npy`` (float32 or float16, ``N x q``) as float32, checked
    (shape, finite values)."""

def write_scores(
    path: _Path, probs: _Floats, dtype: Literal["float32", "float16"] = "float32"
) -> None:
    """Writes ``(N, q)`` probabilities as ``.npy`` (atomically)."""

def read_poses(path: _Path, calib: Optional[_Path] = None) -> npt.NDArray[np.float64]:
    """``poses.txt`` as ``(M, 4, 4)`` float64. With ``calib`` (the
    sequence's ``calib.txt``): ``world_from_velo`` of every scan
    (``inv(Tr) @ P @ Tr``, ready for :meth:`Refiner.push`); without: the
    camera poses as in the file."""

def read_calib(path: _Path) -> npt.NDArray[np.float64]:
    """``Tr`` (cam_from_velo) of a ``calib.txt``, ``(4, 4)`` float64."""

def calibrate(
    run_dir: _Path,
    dataset: _Path,
    scores: _Path,
    sequences: Optional[Sequence[str]] = None,
    weights: str = "best",
    frame_stride: int = 1,
    tolerance: float = 0.1,
    min_agreement: float = 0.998,
    config: Optional[_Path] = None,
) -> Dict[str, Any]:
    """Calibrates a trained run for ``precision="int8"`` and ``skip="auto"``
    (the code of ``p2net calibrate``) on labelled sequences (default: the
    run's validation sequences), every ``frame_stride``-th frame: the int8
    activation ranges and the loosest skip rule that keeps mIoU within
    ``tolerance`` points of float32 on every point and at least
    ``min_agreement`` of its labels. Writes ``RUN/calibration.json`` and
    returns it as a dict.
    """

def evaluate(
    gt_labels: Union[_Ints, Sequence[_Ints]],
    pred_labels: Union[_Ints, Sequence[_Ints]],
    config: Optional[_Path] = None,
) -> Dict[str, Any]:
    """The official SemanticKITTI metric (the code of ``p2net eval``).

    Ground truth and predictions are raw label ids, one array or a list of
    arrays (one per frame, paired by position, equal lengths). Returns
    ``{"miou", "acc", "iou": {name: IoU}, "frames", "points", "confusion"}``
    with fractions in 0..1; ``confusion[pred, gt]`` in train ids. ``config``:
    a semantic-kitti.yaml-format label config (default: the official one).
    """
