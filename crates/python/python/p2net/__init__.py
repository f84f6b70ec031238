"""p2net: refine a LiDAR segmenter's per-point class scores with P²Net.

The online :class:`Refiner` takes one frame at a time (points, the
segmenter's class probabilities, the pose) and keeps the previous frames
itself; the readers and writers handle the SemanticKITTI files, and
:func:`evaluate` is the official SemanticKITTI metric (the code of
``p2net eval``). Everything runs in Rust with the GIL released.

Errors: a file that cannot be read or written raises ``OSError``, any other
bad input ``ValueError``, with the message the ``p2net`` command prints.
"""

from ._p2net import (
    Refiner,
    __version__,
    calibrate,
    evaluate,
    read_bag,
    read_calib,
    read_labels,
    read_poses,
    read_scan,
    read_scores,
    write_labels,
    write_scan,
    write_scores,
)

METHODS = ("none", "temporal-vote", "knn-vote", "p2net")

__all__ = [
    "METHODS",
    "Refiner",
    "__version__",
    "calibrate",
    "evaluate",
    "read_bag",
    "read_calib",
    "read_labels",
    "read_poses",
    "read_scan",
    "read_scores",
    "write_labels",
    "write_scan",
    "write_scores",
]
