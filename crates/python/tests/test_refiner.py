"""p2net.Refiner from Python: the online loop of examples/python/online.py
gives `p2net refine`'s files exactly; float32/float64; KITTI poses with Tr;
every error path; the GIL is released while it computes."""

import os
import threading

import numpy as np
import pytest

import online
import p2net
from conftest import METHODS, SEQUENCES


@pytest.mark.parametrize("method", METHODS)
def test_online_loop_equals_cli_files(sim, method):
    refiner = p2net.Refiner(sim.run_dir, method=method)
    for sequence in SEQUENCES:
        frames = 0
        for frame, _, labels, probs in online.refine_sequence(
            refiner, sim.dataset, sequence, lambda f, pts, s=sequence: sim.probs(s, f)
        ):
            assert labels.dtype == np.uint32 and probs.dtype == np.float32
            np.testing.assert_array_equal(labels, sim.cli_labels(method, sequence, frame))
            cli_probs = p2net.read_scores(
                online.frame_path(sim.refined(method), sequence, "scores", frame, "npy"))
            np.testing.assert_array_equal(probs, cli_probs)
            frames += 1
        assert frames == len(sim.frames(sequence))


def test_float64_inputs_and_camera_pose_with_tr(sim):
    sequence = SEQUENCES[0]
    seq = sim.seq(sequence)
    cam = p2net.read_poses(os.path.join(seq, "poses.txt"))
    tr = p2net.read_calib(os.path.join(seq, "calib.txt"))
    # world_from_velo = inv(Tr) @ P @ Tr, computed here in numpy.
    np.testing.assert_allclose(sim.poses(sequence), np.linalg.inv(tr) @ cam @ tr, atol=1e-9)
    a = p2net.Refiner(sim.run_dir)
    b = p2net.Refiner(sim.run_dir)
    for frame in sim.frames(sequence):
        pts, probs = sim.scan(sequence, frame), sim.probs(sequence, frame)
        la, pa = a.push(pts, probs, sim.poses(sequence)[frame])
        lb, pb = b.push(pts.astype(np.float64), probs.astype(np.float64), cam[frame], tr=tr[:3])
        np.testing.assert_array_equal(la, lb)
        np.testing.assert_allclose(pa, pb, atol=1e-5)
        np.testing.assert_array_equal(la, sim.cli_labels("p2net", sequence, frame))
    assert a.pushed == len(sim.frames(sequence)) and a.prev_frames == 2 and a.num_classes == 20


def bad_frames(pts, probs, pose):
    scale = pose.copy()
    scale[:3, :3] *= 2.0
    nan_pts = pts.copy()
    nan_pts[3, 1] = np.nan
    inf_probs = probs.copy()
    inf_probs[2, 5] = np.inf
    return {
        "no points": (pts[:0], probs[:0], pose, "no points"),
        "wrong q": (pts, probs[:, :19], pose, "19 classes per point, but the label config has 20"),
        "rows": (pts, probs[:-1], pose, "score rows"),
        "nan point": (nan_pts, probs, pose, "non-finite"),
        "inf score": (pts, inf_probs, pose, "non-finite score"),
        "scaled pose": (pts, probs, scale, "not a rigid transform"),
        "pose shape": (pts, probs, pose[:2], "shape"),
        "points shape": (pts[:, :2], probs, pose, "shape"),
        "int points": (pts.astype(np.int32), probs, pose, "float32 or float64"),
        "list pose": (pts, probs, pose.tolist(), "numpy array"),
    }


@pytest.mark.parametrize("method", ["temporal-vote", "p2net"])
def test_errors_are_value_errors_and_the_refiner_stays_usable(sim, method):
    sequence = SEQUENCES[1]
    poses = sim.poses(sequence)
    r = p2net.Refiner(sim.run_dir, method=method)
    for frame in sim.frames(sequence):
        pts, probs = sim.scan(sequence, frame), sim.probs(sequence, frame)
        for name, (bp, bq, bpose, msg) in bad_frames(pts, probs, poses[frame]).items():
            with pytest.raises(ValueError, match=msg):
                r.push(bp, bq, bpose)
        assert r.pushed == frame, name
        labels, _ = r.push(pts, probs, poses[frame])
        np.testing.assert_array_equal(labels, sim.cli_labels(method, sequence, frame))
    r.reset()
    assert r.pushed == 0


def test_construction_errors(sim, tmp_path):
    with pytest.raises(OSError, match="config.json"):
        p2net.Refiner(str(tmp_path / "no-run"))
    with pytest.raises(ValueError, match="unknown method"):
        p2net.Refiner(sim.run_dir, method="median")
    with pytest.raises(ValueError, match="needs a model"):
        p2net.Refiner(None, method="p2net")
    with pytest.raises(ValueError, match="weights"):
        p2net.Refiner(sim.run_dir, weights="first")
    with pytest.raises(ValueError, match="refining runs on the CPU"):
        p2net.Refiner(sim.run_dir, device="tpu")
    with pytest.raises(ValueError, match="refining runs on the CPU"):
        p2net.Refiner(sim.run_dir, device="cuda")
    # A label config with other names: the run was trained under another.
    import shutil
    yaml = os.path.join(os.path.dirname(__file__), "..", "..", "..", "config", "semantic-kitti.yaml")
    other = tmp_path / "other.yaml"
    shutil.copy(yaml, other)
    other.write_text(other.read_text().replace('10: "car"', '10: "automobile"'))
    with pytest.raises(ValueError, match="fingerprint"):
        p2net.Refiner(sim.run_dir, config=str(other))
    assert "temporal-vote" in repr(p2net.Refiner(method="temporal-vote"))
    # The fast path's options: int8 needs `p2net calibrate` (this run has none).
    with pytest.raises(ValueError, match="p2net calibrate"):
        p2net.Refiner(sim.run_dir, precision="int8")
    with pytest.raises(ValueError, match="precision"):
        p2net.Refiner(sim.run_dir, precision="fp16")
    with pytest.raises(ValueError, match="skip"):
        p2net.Refiner(sim.run_dir, skip="sometimes")


def test_bf16_labels_are_close_to_fp32(sim):
    sequence = SEQUENCES[0]
    refiner = p2net.Refiner(sim.run_dir, precision="bf16", skip="auto")
    same = total = 0
    for frame, _, labels, _ in online.refine_sequence(
        refiner, sim.dataset, sequence, lambda f, pts: sim.probs(sequence, f)
    ):
        cli = sim.cli_labels("p2net", sequence, frame)
        same += int((labels == cli).sum())
        total += len(cli)
    assert total > 0 and same / total >= 0.99, same / total


def test_the_gil_is_released_while_it_computes():
    seed = 4
    print(f"seed {seed}")
    rng = np.random.default_rng(seed)
    n = 300_000
    pts = np.concatenate([rng.uniform(-50, 50, (n, 3)), rng.uniform(0, 1, (n, 1))], axis=1).astype(np.float32)
    probs = rng.dirichlet(np.ones(20), n).astype(np.float32)
    r = p2net.Refiner(method="knn-vote")
    counter = [0]
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            counter[0] += 1

    t = threading.Thread(target=spin)
    t.start()
    try:
        before = counter[0]
        r.push(pts, probs, np.eye(4))
        during = counter[0] - before
    finally:
        stop.set()
        t.join()
    # With the GIL held for the whole push the other thread could not run
    # (a few switches at the call's edges at most).
    assert during > 1000, f"the other thread ran {during} times during push"


def test_timing_of_the_last_push(sim):
    sequence = SEQUENCES[0]
    refiner = p2net.Refiner(sim.run_dir, method="p2net")
    assert refiner.timing() is None
    for frame, _, _, _ in online.refine_sequence(
        refiner, sim.dataset, sequence, lambda f, pts: sim.probs(sequence, f)
    ):
        t = refiner.timing()
        assert set(t) == {
            "align", "nn", "nn_build", "nn_query", "skip", "features", "network"
        }
        assert all(v >= 0.0 for v in t.values()), t
        assert t["network"] > 0.0 and t["nn"] > 0.0 and t["features"] > 0.0, t
    refiner.reset()
    assert refiner.timing() is None
    # The baselines without a history stage have no timing.
    none = p2net.Refiner(None, method="none")
    frame = sim.frames(sequence)[0]
    pts = sim.scan(sequence, frame)
    none.push(pts, sim.probs(sequence, frame), np.eye(4))
    assert none.timing() is None


def test_push_without_poses_tracks_them_with_the_odometry(sim):
    sequence = SEQUENCES[0]
    truth = sim.poses(sequence)
    r = p2net.Refiner(method="temporal-vote")
    assert r.pose() is None
    errors = []
    for frame in sim.frames(sequence):
        r.push(sim.scan(sequence, frame), sim.probs(sequence, frame))
        est = r.pose()
        assert est.shape == (4, 4) and est.dtype == np.float64
        # The odometry's world is the first scan's frame.
        expected = np.linalg.inv(truth[0]) @ truth[frame]
        errors.append(np.linalg.norm(est[:3, 3] - expected[:3, 3]))
    print("odometry position errors (m):", np.round(errors, 3))
    assert max(errors) < 0.2, errors
    # A sequence is pushed all with poses or all without.
    frame = sim.frames(sequence)[0]
    with pytest.raises(ValueError, match="pose given after frames without one"):
        r.push(sim.scan(sequence, frame), sim.probs(sequence, frame), truth[frame])
    with pytest.raises(ValueError, match="tr: given without a pose"):
        r.push(sim.scan(sequence, frame), sim.probs(sequence, frame), tr=np.eye(4)[:3])
    r.reset()
    assert r.pose() is None
    r.push(sim.scan(sequence, frame), sim.probs(sequence, frame), truth[frame])
    np.testing.assert_array_equal(r.pose(), truth[frame])
