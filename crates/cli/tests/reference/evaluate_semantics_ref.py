#!/usr/bin/env python3
"""An independent numpy implementation of the official SemanticKITTI
semantic metric (semantic-kitti-api evaluate_semantics.py, numpy backend,
after commit 77fdd9d), used by the tests to check `p2net eval`.

It follows the official flow step by step: the lookup table has
max(raw key) + 100 entries; labels and predictions are read as int32 and
masked with 0xFFFF; both are mapped through learning_map; one confusion
matrix conf[pred, gt] over all frames; the columns of ignored classes are
zeroed; IoU = tp / (tp + fp + fn + 1e-15); mIoU = mean over non-ignored
classes; acc = sum(tp) / (sum(tp + fp) over non-ignored + 1e-15).

Usage: evaluate_semantics_ref.py DATASET PREDICTIONS SEQ[,SEQ...] CONFIG.yaml
Prints one JSON object: {"miou", "acc", "iou": {name: value}}.
"""
import json
import os
import sys

import numpy as np
import yaml


def main():
    dataset, predictions, seqs, config_path = sys.argv[1:5]
    with open(config_path) as f:
        config = yaml.safe_load(f)
    class_strings = config["labels"]
    class_remap = config["learning_map"]
    class_inv_remap = config["learning_map_inv"]
    class_ignore = config["learning_ignore"]
    nr_classes = len(class_inv_remap)

    maxkey = max(class_remap.keys())
    remap_lut = np.zeros((maxkey + 100), dtype=np.int32)
    remap_lut[list(class_remap.keys())] = list(class_remap.values())

    ignore = [cl for cl, ign in class_ignore.items() if ign]
    include = np.array([n for n in range(nr_classes) if n not in ignore], dtype=np.int64)

    conf = np.zeros((nr_classes, nr_classes), dtype=np.int64)
    for seq in seqs.split(","):
        label_dir = os.path.join(dataset, "sequences", seq, "labels")
        pred_dir = os.path.join(predictions, "sequences", seq, "predictions")
        label_names = sorted(os.path.join(label_dir, n) for n in os.listdir(label_dir) if n.endswith(".label"))
        pred_names = sorted(os.path.join(pred_dir, n) for n in os.listdir(pred_dir) if n.endswith(".label"))
        assert len(label_names) == len(pred_names)
        for label_file, pred_file in zip(label_names, pred_names):
            label = np.fromfile(label_file, dtype=np.int32).reshape((-1)) & 0xFFFF
            label = remap_lut[label]
            pred = np.fromfile(pred_file, dtype=np.int32).reshape((-1)) & 0xFFFF
            pred = remap_lut[pred]
            assert label.shape == pred.shape
            idxs = np.stack([pred, label], axis=0)
            np.add.at(conf, tuple(idxs), 1)

    conf = conf.copy()
    conf[:, ignore] = 0
    tp = conf.diagonal()
    fp = conf.sum(axis=1) - tp
    fn = conf.sum(axis=0) - tp
    union = tp + fp + fn + 1e-15
    iou = tp / union
    iou_mean = (tp[include] / union[include]).mean()
    acc = tp.sum() / (tp[include].sum() + fp[include].sum() + 1e-15)
    names = {int(c): class_strings[class_inv_remap[c]] for c in include}
    print(json.dumps({"miou": float(iou_mean), "acc": float(acc),
                      "iou": {names[int(c)]: float(iou[c]) for c in include}}))


if __name__ == "__main__":
    main()
