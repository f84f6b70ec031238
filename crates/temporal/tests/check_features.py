#!/usr/bin/env python3
"""Outside check of a `p2net features` dump with numpy only: an independent
implementation of the P2Net feature (DESIGN.md, item 4) on a random subset
of rows, with exhaustive nearest-neighbour search.

    python3 check_features.py DATASET SCORES SEQ FRAME K DUMP.npy [ROWS]

Poses as SemanticKITTI's generate_sequential.py: T_i = inv(Tr) P_i Tr,
previous scans moved into frame t with inv(T_t) T_u (float64). Missing
previous frames (t - j < 0) are replaced by frame 0.
"""
import os
import sys

import numpy as np


def read_calib_tr(path):
    for line in open(path):
        key, _, rest = line.partition(":")
        if key.strip() == "Tr":
            m = np.eye(4)
            m[:3, :4] = np.array(rest.split(), dtype=np.float64).reshape(3, 4)
            return m
    raise SystemExit(f"{path}: no Tr")


def read_poses(path):
    out = []
    for line in open(path):
        if line.strip():
            m = np.eye(4)
            m[:3, :4] = np.array(line.split(), dtype=np.float64).reshape(3, 4)
            out.append(m)
    return out


def main():
    ds, scores_root, seq, frame, k, dump = sys.argv[1:7]
    rows = int(sys.argv[7]) if len(sys.argv) > 7 else 3000
    frame, k = int(frame), int(k)
    sdir = os.path.join(ds, "sequences", seq)
    tr = read_calib_tr(os.path.join(sdir, "calib.txt"))
    poses = [np.linalg.inv(tr) @ p @ tr for p in read_poses(os.path.join(sdir, "poses.txt"))]

    def scan(i):
        return np.fromfile(os.path.join(sdir, "velodyne", f"{i:06d}.bin"), np.float32).reshape(-1, 4)

    def scores(i):
        return np.load(os.path.join(scores_root, "sequences", seq, "scores", f"{i:06d}.npy")).astype(np.float32)

    cur = scan(frame)
    c_t = scores(frame)
    q = c_t.shape[1]
    feat = np.load(dump)
    n = cur.shape[0]
    assert feat.shape == (n, k * (q + 5) + q + 1), (feat.shape, n, q, k)
    assert feat.dtype == np.float32
    rng = np.random.default_rng(0)
    sel = rng.choice(n, size=min(rows, n), replace=False)
    p_t = cur[sel, :3].astype(np.float64)
    want = np.zeros((len(sel), feat.shape[1]), np.float64)
    tied = np.zeros(len(sel), bool)
    for j in range(1, k + 1):
        u = max(frame - j, 0)
        prev = scan(u)
        c_u = scores(u)
        t_from_u = np.linalg.inv(poses[frame]) @ poses[u]
        moved = prev[:, :3].astype(np.float64) @ t_from_u[:3, :3].T + t_from_u[:3, 3]
        if u == frame:
            moved = prev[:, :3].astype(np.float64)  # the frame itself
        best = np.empty(len(sel), np.int64)
        for a in range(0, len(sel), 256):
            d2 = ((p_t[a:a + 256, None, :] - moved[None, :, :]) ** 2).sum(-1)
            idx = np.argpartition(d2, 1, axis=1)[:, :2]
            dd = np.take_along_axis(d2, idx, 1)
            order = np.argsort(dd, axis=1)
            idx = np.take_along_axis(idx, order, 1)
            dd = np.take_along_axis(dd, order, 1)
            best[a:a + 256] = idx[:, 0]
            same = (prev[idx[:, 0]] == prev[idx[:, 1]]).all(1) & (c_u[idx[:, 0]] == c_u[idx[:, 1]]).all(1)
            tied[a:a + 256] |= (dd[:, 1] - dd[:, 0] < 1e-6 * (1 + dd[:, 0])) & ~same
        o = (j - 1) * (q + 5)
        dv = moved[best] - p_t
        want[:, o:o + 3] = dv
        want[:, o + 3] = prev[best, 3]
        want[:, o + 4] = np.sqrt((dv ** 2).sum(1))
        want[:, o + 5:o + 5 + q] = c_u[best]
    o = k * (q + 5)
    want[:, o] = cur[sel, 3]
    want[:, o + 1:] = c_t[sel]
    got = feat[sel].astype(np.float64)
    err = np.abs(got - want) / (1 + np.abs(want))
    ok = ~tied
    worst = err[ok].max()
    print(f"{len(sel)} rows checked ({tied.sum()} near ties left out), max relative error {worst:.3g}")
    if worst > 1e-5:
        r, c = np.unravel_index(np.argmax(np.where(ok[:, None], err, 0)), err.shape)
        raise SystemExit(f"MISMATCH at row {sel[r]} col {c}: got {got[r, c]} want {want[r, c]}")
    print("OK")


if __name__ == "__main__":
    main()
