"""A tiny simulated dataset, stand-in segmenter scores, a P²Net trained for
one epoch and `p2net refine`'s files for every method: made once per test
session with the p2net binary ($P2NET_BIN, built by `cargo test`)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import p2net

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "examples", "python"))

import online  # noqa: E402  (examples/python/online.py)

SEED = 7
SEQUENCES = ("01", "02")  # refined; "00" trains the network
FRAMES = 6
METHODS = ("none", "temporal-vote", "knn-vote", "p2net")


def pytest_runtest_logreport(report):
    """A skipped test says so in scripts/test's summary: one line to
    $P2NET_SKIP_LOG (as p2net-testkit's `skip` writes), its group the
    reason's first word where that is one of the summary's groups
    (`pytest.skip("gpu: no adapter")`), else "python"."""
    log = os.environ.get("P2NET_SKIP_LOG")
    if not (report.skipped and log):
        return
    why = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    why = why.removeprefix("Skipped: ")
    group, _, rest = why.partition(": ")
    if group not in ("cpu-tier", "gpu", "data", "aarch64", "tool") or not rest:
        group, rest = "python", why
    with open(log, "a") as f:
        f.write(f"{group}\t{os.uname().machine}\t{report.nodeid}\t{' '.join(rest.split())}\n")


def p2net_bin():
    path = os.environ.get("P2NET_BIN", os.path.join(ROOT, "target", "release", "p2net"))
    if not os.path.isfile(path):
        pytest.fail(f"the p2net binary is not at {path}: run scripts/test (or cargo build --release -p p2net)")
    return path


def run(*args):
    out = subprocess.run([p2net_bin(), *map(str, args)], capture_output=True, text=True)
    assert out.returncode == 0, f"p2net {' '.join(map(str, args))} failed:\n{out.stdout}\n{out.stderr}"
    return out.stdout


class Sim:
    """Paths of the session's data."""

    def __init__(self, root):
        self.root = root
        self.dataset = os.path.join(root, "data")
        self.scores = os.path.join(root, "scores")
        self.run_dir = os.path.join(root, "run")

    def refined(self, method):
        return os.path.join(self.root, "refined", method)

    def seq(self, sequence):
        return os.path.join(self.dataset, "sequences", sequence)

    def frames(self, sequence):
        return online.frames(self.dataset, sequence)

    def poses(self, sequence):
        s = self.seq(sequence)
        return p2net.read_poses(os.path.join(s, "poses.txt"), os.path.join(s, "calib.txt"))

    def scan(self, sequence, frame):
        return p2net.read_scan(online.frame_path(self.dataset, sequence, "velodyne", frame, "bin"))

    def probs(self, sequence, frame):
        return p2net.read_scores(online.frame_path(self.scores, sequence, "scores", frame, "npy"))

    def cli_labels(self, method, sequence, frame):
        return p2net.read_labels(online.frame_path(self.refined(method), sequence, "predictions", frame, "label"))


@pytest.fixture(scope="session")
def sim(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("p2net"))
    s = Sim(root)
    run("simulate", "--out", s.dataset, "--sequences", "00-02", "--frames", FRAMES,
        "--beams", 16, "--azimuth-steps", 512, "--seed", 3)
    print(f"stand-in segmenter seed {SEED}")
    rng = np.random.default_rng(SEED)
    for sequence in ("00",) + SEQUENCES:
        for frame in s.frames(sequence):
            gt = p2net.read_labels(online.frame_path(s.dataset, sequence, "labels", frame, "label"))
            probs = online.stand_in_segmenter(s.scan(sequence, frame), gt, rng)
            p2net.write_scores(online.frame_path(s.scores, sequence, "scores", frame, "npy"), probs, "float16")
    run("train", "--dataset", s.dataset, "--scores", s.scores, "--train", "00", "--val", "",
        "--out", s.run_dir, "--epochs", 1, "--points", 2000, "--hidden", "32,64,32", "--seed", 1)
    for method in METHODS:
        run("refine", "--dataset", s.dataset, "--scores", s.scores, "--model", s.run_dir,
            "--sequences", ",".join(SEQUENCES), "--out", s.refined(method), "--method", method,
            "--write-scores")
    return s


def cli_eval(s, method):
    return json.loads(run("eval", "--dataset", s.dataset, "--predictions", s.refined(method),
                          "--sequences", ",".join(SEQUENCES), "--json"))
