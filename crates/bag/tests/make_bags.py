"""Test bags for p2net-bag, written by the Python packages users have
(mcap + mcap-ros2-support, rosbags), and a reader of the output bags.

    make_bags.py synthetic OUT.mcap EXPECTED_DIR --case CASE --compression zstd|lz4|none
                 --clouds N --points P --seed S [--q Q]
    make_bags.py kitti OUT.mcap --writer mcap_ros2|rosbags --seq DIR --scores DIR [--frames N]
    make_bags.py read OUT.mcap TOPIC --reader mcap_ros2|rosbags

`synthetic` writes, per cloud i, EXPECTED_DIR/NNNNNN.bin: the float32
x y z intensity of its finite points as the exporter must write them, and
EXPECTED_DIR/NNNNNN.n: the cloud's point count (NaN points included).
`read` prints one line per message of TOPIC: sec nanosec frame_id height
width point_count field:offset:datatype:count,... and the labels' sum.
"""

import argparse
import os
import sys
from pathlib import Path

import numpy as np

POINTCLOUD2_MSGDEF = """std_msgs/Header header
uint32 height
uint32 width
PointField[] fields
bool    is_bigendian
uint32  point_step
uint32  row_step
uint8[] data
bool is_dense
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: sensor_msgs/PointField
uint8 INT8    = 1
uint8 UINT8   = 2
uint8 INT16   = 3
uint8 UINT16  = 4
uint8 INT32   = 5
uint8 UINT32  = 6
uint8 FLOAT32 = 7
uint8 FLOAT64 = 8
string name
uint32 offset
uint8  datatype
uint32 count
"""

TFMESSAGE_MSGDEF = """geometry_msgs/TransformStamped[] transforms
================================================================================
MSG: geometry_msgs/TransformStamped
std_msgs/Header header
string child_frame_id
Transform transform
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Transform
Vector3 translation
Quaternion rotation
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
"""

DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
BASE_SEC = 1_700_000_000


def quat_from_matrix(m):
    """xyzw of a rotation matrix (Shepperd's method, float64)."""
    t = np.trace(m)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return [float(x), float(y), float(z), float(w)]


def stamp(ns):
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def tf_dict(parent, child, ns, matrix):
    return {
        "header": {"stamp": stamp(ns), "frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": dict(zip("xyz", map(float, matrix[:3, 3]))),
            "rotation": dict(zip("xyzw", quat_from_matrix(matrix[:3, :3]))),
        },
    }


def cloud_dict(ns, frame_id, height, width, fields, big, point_step, data, dense):
    return {
        "header": {"stamp": stamp(ns), "frame_id": frame_id},
        "height": height,
        "width": width,
        "fields": [{"name": n, "offset": o, "datatype": d, "count": c} for n, o, d, c in fields],
        "is_bigendian": big,
        "point_step": point_step,
        "row_step": point_step * width,
        "data": data,
        "is_dense": dense,
    }


def pack(columns, fields, point_step, n, big):
    """Packs columns (name -> array of n or n x count) at their offsets."""
    buf = np.zeros((n, point_step), dtype=np.uint8)
    order = ">" if big else "<"
    for name, offset, dt, count in fields:
        if name.startswith("_pad"):
            continue
        col = np.asarray(columns[name]).reshape(n, count)
        raw = col.astype(order + DTYPES[dt]).view(np.uint8).reshape(n, -1)
        buf[:, offset : offset + raw.shape[1]] = raw
    return buf.tobytes()


class McapRos2Out:
    """mcap-ros2-support's writer."""

    def __init__(self, path, compression):
        from mcap.writer import CompressionType
        from mcap_ros2.writer import Writer

        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        self.f = open(path, "wb")
        # Small chunks: a bag of many chunks, as long recordings are.
        self.w = Writer(self.f, chunk_size=256 * 1024, compression=kind[compression])
        self.cloud = self.w.register_msgdef("sensor_msgs/msg/PointCloud2", POINTCLOUD2_MSGDEF)
        self.tf = self.w.register_msgdef("tf2_msgs/msg/TFMessage", TFMESSAGE_MSGDEF)
        self.seq = 0

    def write(self, topic, kind, msg, ns):
        schema = self.cloud if kind == "cloud" else self.tf
        self.w.write_message(topic, schema, msg, log_time=ns, publish_time=ns, sequence=self.seq)
        self.seq += 1

    def close(self):
        self.w.add_metadata("p2net-test", {"writer": "mcap-ros2-support"})
        self.w.finish()
        self.f.close()


class RosbagsOut:
    """rosbags' rosbag2 writer (MCAP storage): a bag directory; the .mcap
    inside is renamed to PATH."""

    def __init__(self, path):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        self.dir = self.path.with_suffix(".rosbag2")
        self.ts = get_typestore(Stores.ROS2_HUMBLE)
        self.w = Writer(self.dir, version=9, storage_plugin=StoragePlugin.MCAP)
        self.w.open()
        self.conns = {}

    def _conn(self, topic, msgtype):
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
        return self.conns[topic]

    def write(self, topic, kind, msg, ns):
        T = self.ts.types
        Time = T["builtin_interfaces/msg/Time"]
        Header = T["std_msgs/msg/Header"]
        hdr = lambda h: Header(stamp=Time(**h["stamp"]), frame_id=h["frame_id"])
        if kind == "cloud":
            PF = T["sensor_msgs/msg/PointField"]
            m = T["sensor_msgs/msg/PointCloud2"](
                header=hdr(msg["header"]),
                height=msg["height"],
                width=msg["width"],
                fields=[PF(**f) for f in msg["fields"]],
                is_bigendian=msg["is_bigendian"],
                point_step=msg["point_step"],
                row_step=msg["row_step"],
                data=np.frombuffer(msg["data"], dtype=np.uint8),
                is_dense=msg["is_dense"],
            )
            msgtype = "sensor_msgs/msg/PointCloud2"
        else:
            G = lambda n: T["geometry_msgs/msg/" + n]
            m = T["tf2_msgs/msg/TFMessage"](
                transforms=[
                    G("TransformStamped")(
                        header=hdr(t["header"]),
                        child_frame_id=t["child_frame_id"],
                        transform=G("Transform")(
                            translation=G("Vector3")(**t["transform"]["translation"]),
                            rotation=G("Quaternion")(**t["transform"]["rotation"]),
                        ),
                    )
                    for t in msg["transforms"]
                ]
            )
            msgtype = "tf2_msgs/msg/TFMessage"
        self.w.write(self._conn(topic, msgtype), ns, self.ts.serialize_cdr(m, msgtype))

    def close(self):
        self.w.close()
        inner = list(self.dir.glob("*.mcap"))
        os.replace(inner[0], self.path)


def synthetic(a):
    rng = np.random.default_rng(a.seed)
    print(f"make_bags synthetic case={a.case} seed={a.seed}", file=sys.stderr)
    out = McapRos2Out(a.out, a.compression)
    exp = Path(a.expected)
    exp.mkdir(parents=True, exist_ok=True)
    q = a.q
    static = np.eye(4)
    static[:3, 3] = [0.5, 0.0, 1.8]
    out.write("/tf_static", "tf", {"transforms": [tf_dict("base_link", "velodyne", 0, static)]}, 0)
    for i in range(a.clouds):
        ns = (BASE_SEC + i) * 1_000_000_000 + 100_000_000 * (i % 10)
        pose = np.eye(4)
        pose[:3, 3] = [2.0 * i, 0.1 * i, 0.0]
        c, s = np.cos(0.05 * i), np.sin(0.05 * i)
        pose[:2, :2] = [[c, -s], [s, c]]
        out.write("/tf", "tf", {"transforms": [tf_dict("map", "base_link", ns, pose)]}, ns)
        height, width = (64, 2048) if a.case == "organized" else (1, a.points)
        n = height * width
        xyz = rng.uniform(-40, 40, size=(n, 3))
        inten = rng.uniform(0, 1, size=n)
        probs = rng.dirichlet(np.ones(q), size=n)
        big = a.case == "bigendian"
        xyz_dt = 8 if a.case == "float64" else 7
        fields = [("x", 0, xyz_dt, 1), ("y", 0, xyz_dt, 1), ("z", 0, xyz_dt, 1), ("intensity", 0, 7, 1)]
        fields += [(f"prob_{c}", 0, 7, 1) for c in range(q)]
        if a.case == "scorecount":
            fields = fields[:-1]
        if a.case == "noxyz":
            fields = [f for f in fields if f[0] != "z"]
        if a.case == "intensity_u16":
            fields[3] = ("intensity", 0, 4, 1)
            inten = rng.integers(0, 65535, size=n)
        if a.case in ("shuffled", "smallstep"):
            order = rng.permutation(len(fields))
            fields = [fields[k] for k in order]
        # Offsets in field order, each aligned, with 2 bytes of padding
        # between fields in the shuffled case.
        off = 0
        placed = []
        for name, _, dt, count in fields:
            size = int(np.dtype(DTYPES[dt]).itemsize)
            off = (off + size - 1) // size * size
            placed.append((name, off, dt, count))
            off += size * count + (2 if a.case == "shuffled" else 0)
        point_step = off + (6 if a.case == "shuffled" else 0)
        fields = placed
        cols = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "intensity": inten}
        for c in range(q):
            cols[f"prob_{c}"] = probs[:, c]
        dense = True
        if a.case == "organized":
            nan = rng.uniform(size=n) < 0.1
            for k in "xyz":
                cols[k] = np.where(nan, np.nan, cols[k])
            dense = False
        data = pack(cols, fields, point_step, n, big)
        if a.case == "smallstep":
            point_step -= 4
            data = data[: point_step * n]
        msg = cloud_dict(ns, "velodyne", height, width, fields, big, point_step, data, dense)
        out.write("/points", "cloud", msg, ns)
        # What the exporter must write: float32 of the (float64) values.
        keep = np.isfinite(cols["x"])
        rows = np.stack([cols[k].astype(np.float64 if xyz_dt == 8 else np.float32) for k in "xyz"], 1)
        expected = np.concatenate(
            [rows.astype(np.float32), np.asarray(inten, dtype=np.float64).astype(np.float32)[:, None]], 1
        )[keep]
        expected.astype("<f4").tofile(exp / f"{i:06d}.bin")
        (exp / f"{i:06d}.n").write_text(str(n))
    out.close()


def kitti(a):
    seq, scores = Path(a.seq), Path(a.scores)
    lines = (seq / "poses.txt").read_text().split("\n")
    poses = [np.vstack([np.array(l.split(), float).reshape(3, 4), [0, 0, 0, 1]]) for l in lines if l.strip()]
    calib = {}
    for l in (seq / "calib.txt").read_text().splitlines():
        if ":" in l:
            k, v = l.split(":", 1)
            calib[k] = np.array(v.split(), float)
    tr = np.vstack([calib["Tr"].reshape(3, 4), [0, 0, 0, 1]])
    times = [float(t) for t in (seq / "times.txt").read_text().split()]
    out = McapRos2Out(a.out, "zstd") if a.writer == "mcap_ros2" else RosbagsOut(a.out)
    for i in range(a.frames):
        ns = BASE_SEC * 1_000_000_000 + int(round(times[i] * 1e9))
        # world_from_velo = Tr^-1 P Tr (FORMATS.md section 6), on /tf as map -> velodyne.
        world_from_velo = np.linalg.inv(tr) @ poses[i] @ tr
        out.write("/tf", "tf", {"transforms": [tf_dict("map", "velodyne", ns, world_from_velo)]}, ns)
        pts = np.fromfile(seq / "velodyne" / f"{i:06d}.bin", dtype="<f4").reshape(-1, 4)
        prob = np.load(scores / f"{i:06d}.npy").astype(np.float32)
        q = prob.shape[1]
        fields = [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("intensity", 12, 7, 1)]
        fields += [(f"prob_{c}", 16 + 4 * c, 7, 1) for c in range(q)]
        data = np.concatenate([pts, prob], 1).astype("<f4").tobytes()
        msg = cloud_dict(ns, "velodyne", 1, len(pts), fields, False, 16 + 4 * q, data, True)
        out.write("/velodyne_points", "cloud", msg, ns)
    out.close()


def read(a):
    if a.reader == "mcap_ros2":
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with open(a.bag, "rb") as f:
            r = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, _, m in r.iter_decoded_messages(topics=[a.topic]):
                emit(m, channel.message_encoding)
    else:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        with AnyReader([Path(a.bag)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
            conns = [c for c in r.connections if c.topic == a.topic]
            for conn, _, raw in r.messages(connections=conns):
                emit(r.deserialize(raw, conn.msgtype), conn.message_encoding if hasattr(conn, "message_encoding") else "cdr")


def emit(m, enc):
    fields = ",".join(f"{f.name}:{f.offset}:{f.datatype}:{f.count}" for f in m.fields)
    data = np.frombuffer(bytes(m.data), dtype=np.uint8).reshape(-1, m.point_step)
    labels = data[:, 16:20].copy().view("<u4").ravel()
    print(
        m.header.stamp.sec,
        m.header.stamp.nanosec,
        m.header.frame_id,
        m.height,
        m.width,
        m.height * m.width,
        fields,
        int(labels.astype(np.uint64).sum()),
    )


def main():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("synthetic")
    s.add_argument("out")
    s.add_argument("expected")
    s.add_argument("--case", default="basic")
    s.add_argument("--compression", default="zstd")
    s.add_argument("--clouds", type=int, default=3)
    s.add_argument("--points", type=int, default=1000)
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--q", type=int, default=20)
    k = sub.add_parser("kitti")
    k.add_argument("out")
    k.add_argument("--writer", default="mcap_ros2")
    k.add_argument("--seq", required=True)
    k.add_argument("--scores", required=True)
    k.add_argument("--frames", type=int, default=10)
    r = sub.add_parser("read")
    r.add_argument("bag")
    r.add_argument("topic")
    r.add_argument("--reader", default="mcap_ros2")
    a = p.parse_args()
    {"synthetic": synthetic, "kitti": kitti, "read": read}[a.cmd](a)


if __name__ == "__main__":
    main()
