"""p2net.calibrate from Python: the calibration `p2net calibrate` writes,
exactly, and then p2net.Refiner(precision="auto", skip="auto") gives
`p2net refine --precision auto --skip auto`'s labels exactly."""

import json
import os
import shutil

import numpy as np
import pytest

import online
import p2net
from conftest import SEQUENCES, run


def test_calibrate_then_fast_refiner_equal_the_cli(sim, tmp_path):
    cli_run = str(tmp_path / "cli-run")
    py_run = str(tmp_path / "py-run")
    shutil.copytree(sim.run_dir, cli_run)
    shutil.copytree(sim.run_dir, py_run)
    calibrate_on, refine_on = SEQUENCES
    cli = json.loads(run("calibrate", "--model", cli_run, "--dataset", sim.dataset,
                         "--scores", sim.scores, "--sequences", calibrate_on, "--json"))
    ours = p2net.calibrate(py_run, sim.dataset, sim.scores, sequences=[calibrate_on])
    assert ours == cli
    with open(os.path.join(py_run, "calibration.json")) as f:
        assert json.load(f) == cli
    assert ours["sequences"] == [calibrate_on] and ours["points"] > 0

    refined = str(tmp_path / "refined")
    run("refine", "--dataset", sim.dataset, "--scores", sim.scores, "--model", cli_run,
        "--sequences", refine_on, "--out", refined, "--precision", "auto", "--skip", "auto")
    refiner = p2net.Refiner(py_run, precision="auto", skip="auto")
    frames = 0
    for frame, _, labels, _ in online.refine_sequence(
        refiner, sim.dataset, refine_on, lambda f, pts: sim.probs(refine_on, f)
    ):
        cli_labels = p2net.read_labels(online.frame_path(refined, refine_on, "predictions", frame, "label"))
        np.testing.assert_array_equal(labels, cli_labels)
        frames += 1
    assert frames == len(sim.frames(refine_on))


def test_calibrate_errors(sim, tmp_path):
    with pytest.raises(ValueError, match="weights"):
        p2net.calibrate(sim.run_dir, sim.dataset, sim.scores, sequences=["01"], weights="first")
    # The session's run trained without validation sequences.
    with pytest.raises(ValueError, match="no sequences to calibrate on"):
        p2net.calibrate(sim.run_dir, sim.dataset, sim.scores)
    with pytest.raises(OSError):
        p2net.calibrate(str(tmp_path / "nothing"), sim.dataset, sim.scores, sequences=["01"])
