"""examples/python/ray_refine.py on a local Ray cluster (2 CPUs), two
simulated sequences: the files equal the single-process CLI's, a task that
fails is retried, and the gathered metric is `p2net eval`'s."""

import os

import numpy as np
import pytest
import ray

import online
import p2net
from conftest import ROOT, SEQUENCES, cli_eval


def test_ray_refine_equals_cli(sim, tmp_path):
    examples = os.path.join(ROOT, "examples", "python")
    # The local cluster's workers inherit this (they import ray_refine, online).
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [examples, os.environ.get("PYTHONPATH")]))
    import ray_refine

    out = str(tmp_path / "ray-out")
    marker = str(tmp_path / "failed-once")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        s = ray_refine.refine_all(sim.dataset, sim.scores, out, list(SEQUENCES), sim.run_dir,
                                  "p2net", fail_marker=marker)
    finally:
        ray.shutdown()
    assert os.path.exists(marker), "the injected failure did not happen"
    assert s["sequences"] == list(SEQUENCES)
    n = 0
    for sequence in SEQUENCES:
        for frame in sim.frames(sequence):
            got = p2net.read_labels(online.frame_path(out, sequence, "predictions", frame, "label"))
            np.testing.assert_array_equal(got, sim.cli_labels("p2net", sequence, frame))
            n += 1
    assert s["frames"] == n
    want = cli_eval(sim, "p2net")
    assert s["metric"]["miou"] == pytest.approx(want["miou"], abs=1e-12)
    assert s["metric"]["acc"] == pytest.approx(want["acc"], abs=1e-12)
