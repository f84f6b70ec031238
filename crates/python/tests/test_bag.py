"""p2net.read_bag: the clouds of a ROS 2 bag (MCAP) written by
mcap-ros2-support (crates/bag/tests/make_bags.py), against the points the
writer put in: every layout case, stamps, errors."""

import os
import subprocess
import sys

import numpy as np
import pytest

import p2net

pytest.importorskip("mcap_ros2", reason="mcap-ros2-support is not installed")
pytest.importorskip("rosbags", reason="rosbags is not installed")

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
MAKE_BAGS = os.path.join(ROOT, "crates", "bag", "tests", "make_bags.py")
BASE_SEC = 1_700_000_000


def make_bag(tmp_path, case, compression="zstd", clouds=3, seed=1):
    bag = tmp_path / f"{case}.mcap"
    expected = tmp_path / f"{case}-expected"
    subprocess.run(
        [sys.executable, MAKE_BAGS, "synthetic", str(bag), str(expected), "--case", case,
         "--compression", compression, "--clouds", str(clouds), "--points", "700", "--seed", str(seed)],
        check=True,
        capture_output=True,
    )
    return bag, expected


@pytest.mark.parametrize(
    "case,compression",
    [("basic", "zstd"), ("basic", "lz4"), ("basic", "none"), ("float64", "zstd"),
     ("shuffled", "lz4"), ("bigendian", "zstd"), ("organized", "zstd")],
)
def test_read_bag_gives_the_points_written(tmp_path, case, compression):
    clouds = 2 if case == "organized" else 3
    bag, expected = make_bag(tmp_path, case, compression, clouds)
    got = list(p2net.read_bag(bag, "/points"))
    assert len(got) == clouds
    for i, (stamp, points) in enumerate(got):
        want = np.fromfile(expected / f"{i:06d}.bin", dtype="<f4").reshape(-1, 4)
        assert points.dtype == np.float32 and points.shape == want.shape
        assert np.array_equal(points, want), f"{case}: cloud {i}"
        # make_bags.py: cloud i at BASE_SEC + i s + 0.1 * (i % 10) s.
        assert stamp == pytest.approx(BASE_SEC + i + 0.1 * (i % 10), abs=1e-6)


def test_read_bag_feeds_the_online_refiner(tmp_path):
    bag, _ = make_bag(tmp_path, "basic")
    refiner = p2net.Refiner(method="temporal-vote")
    for stamp, points in p2net.read_bag(str(bag), "/points"):
        probs = np.full((len(points), 20), 0.05, dtype=np.float32)
        probs[:, 1] = 0.5
        labels, refined = refiner.push(points, probs, np.eye(4))
        assert labels.shape == (len(points),) and (labels == 10).all()  # train id 1 = car, raw id 10


def test_read_bag_errors_name_topic_and_message(tmp_path):
    bag, _ = make_bag(tmp_path, "basic")
    with pytest.raises(ValueError, match=r"/nope.*/points"):
        list(p2net.read_bag(bag, "/nope"))
    with pytest.raises(ValueError, match="TFMessage"):
        next(iter(p2net.read_bag(bag, "/tf")))
    noxyz, _ = make_bag(tmp_path, "noxyz")
    with pytest.raises(ValueError, match="message 0"):
        next(p2net.read_bag(noxyz, "/points"))
    with pytest.raises(OSError):
        p2net.read_bag(tmp_path / "missing.mcap", "/points")
    # Truncated: the clouds before the cut, then the error.
    long, _ = make_bag(tmp_path, "basic", "none", clouds=10, seed=2)
    cut = tmp_path / "cut.mcap"
    data = long.read_bytes()
    cut.write_bytes(data[: len(data) * 7 // 10])
    clouds = p2net.read_bag(cut, "/points")
    seen = 0
    with pytest.raises(ValueError, match="truncated"):
        for _ in clouds:
            seen += 1
    assert seen >= 1
