#!/usr/bin/env python3
"""LiDAR odometry against its peer, in one sitting: pip `kiss-icp` (1.3.0)
and `p2net odometry` on the same SemanticKITTI-layout scans, each compared
with the sequence's own poses (e.g. the SuMa poses of
../shared/realdata/mini-kitti) per consecutive pair, and timed per frame.

    python3 scripts/bench_odometry.py --dataset ../shared/realdata/mini-kitti \
        --sequences 00,01 --p2net target/release/p2net [--json out.json]

kiss-icp runs as its own KITTI reader does: KISS-ICP's defaults for a
100 m sensor, the 0.205 degree vertical-angle correction of KITTI's scans,
no deskewing (KITTI's scans have no per-point times); `p2net odometry
--kitti` is the same setting. Both get every scan of a sequence in order;
the first scan's time includes no warm-up for either. The reference poses
are read only to score the results.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


def read_poses(seq_dir):
    """world_from_velo per scan: Tr^-1 P Tr (FORMATS.md)."""
    tr = None
    with open(os.path.join(seq_dir, "calib.txt")) as f:
        for line in f:
            key, _, rest = line.partition(":")
            if key.strip() == "Tr":
                tr = np.eye(4)
                tr[:3, :4] = np.array(rest.split(), dtype=np.float64).reshape(3, 4)
    poses = np.loadtxt(os.path.join(seq_dir, "poses.txt")).reshape(-1, 3, 4)
    out = np.repeat(np.eye(4)[None], len(poses), axis=0)
    out[:, :3, :4] = poses
    return np.linalg.inv(tr) @ out @ tr


def rel_errors(est, ref):
    n = min(len(est), len(ref))
    trans, rot = [], []
    for t in range(n - 1):
        re = np.linalg.inv(est[t]) @ est[t + 1]
        rr = np.linalg.inv(ref[t]) @ ref[t + 1]
        e = np.linalg.inv(rr) @ re
        trans.append(float(np.linalg.norm(e[:3, 3])))
        # The angle from the skew part and the trace together: arccos of
        # the trace alone turns the reference's departure from
        # orthonormality (KITTI's Tr has 7 digits) into ~0.02 deg.
        r = e[:3, :3]
        s = np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
        c = (np.trace(r) - 1) / 2
        rot.append(float(np.degrees(np.arctan2(s, c))))
    return trans, rot


def summary(name, trans, rot, ms):
    return {
        "method": name,
        "trans_median_cm": 100 * float(np.median(trans)),
        "trans_max_cm": 100 * float(np.max(trans)),
        "rot_median_deg": float(np.median(rot)),
        "ms_per_frame": ms,
    }


def run_kiss(seq_dir):
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP
    from kiss_icp.pybind import kiss_icp_pybind

    config = KISSConfig()
    config.data.max_range = 100.0
    config.data.min_range = 0.0
    config.data.deskew = False
    config.mapping.voxel_size = config.data.max_range / 100.0
    odometry = KissICP(config=config)
    velo = os.path.join(seq_dir, "velodyne")
    files = sorted(f for f in os.listdir(velo) if f.endswith(".bin"))
    scans = [np.fromfile(os.path.join(velo, f), dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64) for f in files]
    poses, seconds = [], 0.0
    for scan in scans:
        t0 = time.perf_counter()
        corrected = np.asarray(kiss_icp_pybind._correct_kitti_scan(kiss_icp_pybind._Vector3dVector(scan)))
        odometry.register_frame(corrected, np.array([]))
        seconds += time.perf_counter() - t0
        poses.append(odometry.last_pose.copy())
    return np.array(poses), 1e3 * seconds / len(scans)


def run_p2net(binary, dataset, seq, workdir):
    out = os.path.join(workdir, f"p2net-{seq}")
    t0 = time.perf_counter()
    res = subprocess.run(
        [binary, "odometry", "--dataset", dataset, "--sequences", seq, "--out", out, "--kitti", "--json"],
        check=True, capture_output=True, text=True,
    )
    wall = time.perf_counter() - t0
    report = json.loads(res.stdout)
    seq_dir = os.path.join(out, "sequences", seq)
    return read_poses(seq_dir), report["sequences"][0]["ms_per_frame"], wall


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--sequences", default="00,01")
    ap.add_argument("--p2net", help="the p2net binary (left out: kiss-icp only)")
    ap.add_argument("--json")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as work:
        for seq in args.sequences.split(","):
            seq_dir = os.path.join(args.dataset, "sequences", seq)
            ref = read_poses(seq_dir)
            poses, ms = run_kiss(seq_dir)
            rows.append({"sequence": seq, **summary("kiss-icp 1.3.0 (pip)", *rel_errors(poses, ref), ms)})
            if args.p2net:
                poses, ms, _ = run_p2net(args.p2net, args.dataset, seq, work)
                rows.append({"sequence": seq, **summary("p2net odometry", *rel_errors(poses, ref), ms)})
    print("| sequence | method | rel. translation median / max (cm) | rotation median (deg) | ms per frame |")
    print("|---|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['sequence']} | {r['method']} | {r['trans_median_cm']:.2f} / {r['trans_max_cm']:.2f} | {r['rot_median_deg']:.4f} | {r['ms_per_frame']:.1f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"cpu": cpu_name(), "rows": rows}, f, indent=1)


def cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


if __name__ == "__main__":
    sys.exit(main())
