"""Online refinement from Python: a stand-in segmenter (numpy only) scores
each scan as it arrives, p2net.Refiner refines it with the previous frames.

    python examples/python/online.py DATASET SEQUENCE OUT [RUN_DIR] [--method p2net]

reads DATASET/sequences/SEQUENCE/{velodyne,labels,poses.txt,calib.txt},
writes OUT/sequences/SEQUENCE/{scores,predictions}/ and prints the official
metric of the segmenter and of the refinement. Replace `stand_in_segmenter`
with your network (PyTorch, JAX, ...): it gets the (N, 4) points and returns
(N, q) class probabilities in train-id order.
"""

import argparse
import os
import sys

import numpy as np

import p2net


def frames(dataset, sequence):
    """The frame numbers of a sequence, in time order."""
    velodyne = os.path.join(dataset, "sequences", sequence, "velodyne")
    return sorted(int(f[:-4]) for f in os.listdir(velodyne) if f.endswith(".bin"))


def frame_path(root, sequence, sub, frame, ext):
    return os.path.join(root, "sequences", sequence, sub, f"{frame:06d}.{ext}")


def train_ids_of(raw_labels, q=20):
    """Raw SemanticKITTI ids -> train ids, with the official label map."""
    table = {0: 0, 1: 0, 10: 1, 11: 2, 13: 5, 15: 3, 16: 5, 18: 4, 20: 5, 30: 6, 31: 7,
             32: 8, 40: 9, 44: 10, 48: 11, 49: 12, 50: 13, 51: 14, 52: 0, 60: 9,
             70: 15, 71: 16, 72: 17, 80: 18, 81: 19, 99: 0, 252: 1, 253: 7, 254: 6,
             255: 8, 256: 5, 257: 5, 258: 4, 259: 5}
    lut = np.zeros(1 << 16, dtype=np.int64)
    for raw, train in table.items():
        lut[raw] = train
    return lut[raw_labels & 0xFFFF]


def stand_in_segmenter(points, gt_raw, rng, q=20, wrong=0.4):
    """A deliberately inconsistent single-frame "segmenter": every point
    independently gets a wrong top class with probability `wrong` (so the
    mistakes change from frame to frame), the true class a weaker share.
    It peeks at the ground truth, standing in for a real network."""
    n = len(points)
    gt = train_ids_of(gt_raw, q)
    top = np.where((gt == 0) | (rng.random(n) < wrong), rng.integers(1, q, n), gt)
    probs = rng.uniform(0.0, 0.3, (n, q)) / q
    probs[np.arange(n), top] += 0.5
    probs[np.arange(n), gt] += np.where(gt != 0, 0.2 * rng.random(n), 0.0)
    return (probs / probs.sum(axis=1, keepdims=True)).astype(np.float32)


def refine_sequence(refiner, dataset, sequence, scores_of):
    """Pushes every frame of a sequence through `refiner`, one at a time;
    `scores_of(frame, points)` gives the segmenter's probabilities. Yields
    (frame, probs, labels, refined_probs)."""
    seq = os.path.join(dataset, "sequences", sequence)
    poses = p2net.read_poses(os.path.join(seq, "poses.txt"), os.path.join(seq, "calib.txt"))
    refiner.reset()
    for frame in frames(dataset, sequence):
        points = p2net.read_scan(frame_path(dataset, sequence, "velodyne", frame, "bin"))
        probs = scores_of(frame, points)
        labels, refined = refiner.push(points, probs, poses[frame])
        yield frame, probs, labels, refined


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("sequence")
    ap.add_argument("out")
    ap.add_argument("run_dir", nargs="?")
    ap.add_argument("--method", default="p2net", choices=p2net.METHODS)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    print(f"stand-in segmenter seed {args.seed}")

    def segmenter(frame, points):
        gt = p2net.read_labels(frame_path(args.dataset, args.sequence, "labels", frame, "label"))
        probs = stand_in_segmenter(points, gt, rng)
        p2net.write_scores(frame_path(args.out, args.sequence, "scores", frame, "npy"), probs)
        return probs

    refiner = p2net.Refiner(args.run_dir, method=args.method)
    gts, before, after = [], [], []
    for frame, probs, labels, _ in refine_sequence(refiner, args.dataset, args.sequence, segmenter):
        p2net.write_labels(frame_path(args.out, args.sequence, "predictions", frame, "label"), labels)
        gts.append(p2net.read_labels(frame_path(args.dataset, args.sequence, "labels", frame, "label")))
        own = np.argmax(probs[:, 1:], axis=1) + 1  # the segmenter's own argmax, train ids 1..19
        before.append(np.array([0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70,
                                71, 72, 80, 81], dtype=np.uint32)[own])
        after.append(labels)
    m0 = p2net.evaluate(gts, before)["miou"]
    m1 = p2net.evaluate(gts, after)["miou"]
    print(f"{len(gts)} frames: mIoU {100 * m0:.2f} % (segmenter) -> {100 * m1:.2f} % ({args.method})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
