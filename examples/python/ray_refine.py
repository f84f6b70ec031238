"""Refine many sequences on many machines with Ray: one task per sequence.

    python examples/python/ray_refine.py --dataset DIR --scores DIR --sequences 00-10 \\
        --out DIR --model RUN [--method p2net] [--address auto]

Each task streams one sequence through its own p2net.Refiner (frames in
time order), writes OUT/sequences/XX/predictions/NNNNNN.label (every write
atomic: a file is whole or absent); a task that fails is retried (Ray's
max_retries) and rewrites its sequence from the start. The driver gathers
the official metric over all sequences (p2net.evaluate, as `p2net eval`). Ray only schedules: the
work is the same p2net.Refiner a single process uses, so the files equal
`p2net refine`'s. Without Ray, use `p2net refine --shard I/N` in a job array.
"""

import argparse
import os
import sys

import ray

import p2net

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import online  # noqa: E402  (frames(), frame_path(), refine_sequence())


@ray.remote(max_retries=3, retry_exceptions=True)
def refine_one(dataset, scores, out, sequence, run_dir, method, fail_marker=None):
    """Refines one sequence; returns (sequence, frames)."""
    if fail_marker is not None and not os.path.exists(fail_marker):
        # For the test of retries: the first attempt dies.
        open(fail_marker, "w").close()
        raise RuntimeError(f"injected failure in sequence {sequence}")
    refiner = p2net.Refiner(run_dir, method=method)

    def scores_of(frame, points):
        return p2net.read_scores(online.frame_path(scores, sequence, "scores", frame, "npy"),
                                 points=len(points), num_classes=refiner.num_classes)

    frames = 0
    for frame, _, labels, _ in online.refine_sequence(refiner, dataset, sequence, scores_of):
        p2net.write_labels(online.frame_path(out, sequence, "predictions", frame, "label"), labels)
        frames += 1
    return sequence, frames


def evaluate_files(dataset, out, sequences):
    """The official metric over every labelled frame (p2net.evaluate: one
    confusion matrix, as `p2net eval`), or None without ground truth."""
    gts, preds = [], []
    for sequence in sequences:
        for frame in online.frames(dataset, sequence):
            gt = online.frame_path(dataset, sequence, "labels", frame, "label")
            if not os.path.exists(gt):
                return None
            gts.append(p2net.read_labels(gt))
            preds.append(p2net.read_labels(online.frame_path(out, sequence, "predictions", frame, "label")))
    return p2net.evaluate(gts, preds)


def refine_all(dataset, scores, out, sequences, run_dir, method="p2net", fail_marker=None):
    """Fans the sequences out as Ray tasks (after ray.init()) and gathers
    the metric: {"sequences", "frames", "metric"} (metric: p2net.evaluate's
    dict, None without labels). `fail_marker`: the first task fails once."""
    tasks = [refine_one.remote(dataset, scores, out, s, run_dir, method,
                               fail_marker if i == 0 else None)
             for i, s in enumerate(sequences)]
    results = ray.get(tasks)
    return {"sequences": [s for s, _ in results], "frames": sum(n for _, n in results),
            "metric": evaluate_files(dataset, out, sequences)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--scores", required=True)
    ap.add_argument("--sequences", required=True, help="e.g. 00-10 or 04,05")
    ap.add_argument("--out", required=True)
    ap.add_argument("--model", help="run directory of `p2net train` (for --method p2net)")
    ap.add_argument("--method", default="p2net", choices=p2net.METHODS)
    ap.add_argument("--address", help="a running Ray cluster (default: start a local one)")
    ap.add_argument("--num-cpus", type=int, help="local cluster size")
    args = ap.parse_args(argv)
    sequences = []
    for part in args.sequences.split(","):
        a, _, b = part.partition("-")
        sequences += [f"{i:02d}" for i in range(int(a), int(b or a) + 1)]
    # Workers import this module and online.py: a local cluster's workers
    # inherit PYTHONPATH; for a remote one, ship this folder as the job's
    # runtime_env working_dir.
    here = os.path.dirname(os.path.abspath(__file__))
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [here, os.environ.get("PYTHONPATH")]))
    runtime_env = {"working_dir": here} if args.address else None
    ray.init(address=args.address, num_cpus=args.num_cpus, runtime_env=runtime_env)
    s = refine_all(args.dataset, args.scores, args.out, sequences, args.model, args.method)
    m = s["metric"]
    metric = "" if m is None else f": mIoU {100 * m['miou']:.2f} %, accuracy {100 * m['acc']:.2f} %"
    print(f"refined {s['frames']} frames of {','.join(s['sequences'])} with {args.method}{metric}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
