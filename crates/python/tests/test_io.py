"""Readers, writers and p2net.evaluate against the CLI and by hand."""

import os

import numpy as np
import pytest

import p2net
from conftest import METHODS, SEQUENCES, cli_eval


def test_round_trips(tmp_path):
    rng = np.random.default_rng(1)
    print("seed 1")
    pts = rng.normal(size=(100, 4)).astype(np.float32)
    p2net.write_scan(tmp_path / "a.bin", pts)
    np.testing.assert_array_equal(p2net.read_scan(tmp_path / "a.bin"), pts)
    # The official reader's view of the file.
    np.testing.assert_array_equal(np.fromfile(tmp_path / "a.bin", np.float32).reshape(-1, 4), pts)
    labels = rng.integers(0, 1 << 31, 100).astype(np.uint32)
    p2net.write_labels(tmp_path / "a.label", labels)
    np.testing.assert_array_equal(p2net.read_labels(tmp_path / "a.label", points=100), labels)
    np.testing.assert_array_equal(np.fromfile(tmp_path / "a.label", np.uint32), labels)
    probs = rng.dirichlet(np.ones(20), 100)
    p2net.write_scores(tmp_path / "a.npy", probs)  # float64 in, float32 on disk
    assert np.load(tmp_path / "a.npy").dtype == np.float32
    np.testing.assert_array_equal(p2net.read_scores(tmp_path / "a.npy"), probs.astype(np.float32))
    p2net.write_scores(tmp_path / "h.npy", probs, dtype="float16")
    np.testing.assert_array_equal(p2net.read_scores(tmp_path / "h.npy", 100, 20),
                                  probs.astype(np.float16).astype(np.float32))
    np.save(tmp_path / "np.npy", probs.astype(np.float32))
    np.testing.assert_array_equal(p2net.read_scores(tmp_path / "np.npy"), probs.astype(np.float32))


def test_file_errors(tmp_path):
    with pytest.raises(OSError, match="missing.bin"):
        p2net.read_scan(tmp_path / "missing.bin")
    (tmp_path / "odd.bin").write_bytes(b"\0" * 17)
    with pytest.raises(ValueError, match="not a multiple of 16"):
        p2net.read_scan(tmp_path / "odd.bin")
    p2net.write_labels(tmp_path / "l.label", np.zeros(5, np.uint32))
    with pytest.raises(ValueError, match="5 labels, but the scan has 6"):
        p2net.read_labels(tmp_path / "l.label", points=6)
    with pytest.raises(ValueError, match="not a uint32 label"):
        p2net.write_labels(tmp_path / "neg.label", np.array([-1, 2]))
    np.save(tmp_path / "q.npy", np.zeros((4, 3), np.float32))
    with pytest.raises(ValueError, match="q.npy"):
        p2net.read_scores(tmp_path / "q.npy", num_classes=20)
    with pytest.raises(ValueError, match="non-finite"):
        p2net.write_scores(tmp_path / "n.npy", np.full((2, 20), np.nan))
    (tmp_path / "poses.txt").write_text("1 0 0\n")
    with pytest.raises(ValueError, match="poses.txt"):
        p2net.read_poses(tmp_path / "poses.txt")
    (tmp_path / "a-file").write_text("")
    with pytest.raises(OSError, match="a-file"):
        p2net.write_labels(tmp_path / "a-file" / "x.label", np.zeros(1, np.uint32))


@pytest.mark.parametrize("method", METHODS)
def test_evaluate_equals_p2net_eval(sim, method):
    gts, preds = [], []
    for sequence in SEQUENCES:
        for frame in sim.frames(sequence):
            gts.append(p2net.read_labels(os.path.join(sim.seq(sequence), "labels", f"{frame:06d}.label")))
            preds.append(sim.cli_labels(method, sequence, frame))
    got = p2net.evaluate(gts, preds)
    want = cli_eval(sim, method)
    assert got["miou"] == pytest.approx(want["miou"], abs=1e-12)
    assert got["acc"] == pytest.approx(want["acc"], abs=1e-12)
    assert got["iou"] == pytest.approx(want["iou"], abs=1e-12)
    assert got["frames"] == want["frames"]


def test_evaluate_by_hand():
    # Raw ids: 10 car, 40 road, 0 unlabeled, 52 other-structure (ignored).
    gt = np.array([10, 10, 40, 40, 0, 40], np.uint32)
    pred = np.array([10, 40, 40, 0, 10, 40], np.uint32)
    r = p2net.evaluate(gt, pred)
    # car: tp 1, fp 0 (the point with GT 0 is dropped), fn 1 -> 1/2.
    # road: tp 2, fp 1, fn 1 (predicted 0 is a false negative) -> 2/4.
    assert r["iou"]["car"] == pytest.approx(0.5)
    assert r["iou"]["road"] == pytest.approx(0.5)
    assert r["miou"] == pytest.approx(1.0 / 19)
    # acc: tp 3 over valid points predicted as a scored class (4).
    assert r["acc"] == pytest.approx(3 / 4)
    assert r["confusion"][9, 1] == 1 and r["confusion"][0, 9] == 1
    # Instance bits are ignored; a list of frames is one confusion matrix.
    r2 = p2net.evaluate([gt[:3] | (7 << 16), gt[3:]], [pred[:3], pred[3:]])
    assert r2["miou"] == r["miou"] and r2["frames"] == 2
    with pytest.raises(ValueError, match="points predicted"):
        p2net.evaluate(gt, pred[:-1])
    with pytest.raises(ValueError, match="outside the label config"):
        p2net.evaluate(gt, np.array([10, 10, 40, 40, 0, 400], np.uint32))
    with pytest.raises(ValueError, match="ground-truth frames"):
        p2net.evaluate([gt, gt], [pred])
