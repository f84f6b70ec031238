//! `p2net bag info | export | refine | import` on a bag that
//! mcap-ros2-support writes from the real KITTI frames of
//! `../shared/realdata` (read in place) with 3D-MiniNet-tiny's
//! probabilities as prob fields: the exported `.bin`s are the scans' bytes,
//! `bag refine` writes the labels that `p2net refine` writes on the exported
//! dataset, bit for bit, and `bag import` of those labels the same. Without
//! python3's mcap packages or the real frames: `skipped: WHY` (a failure
//! under `CI=true`).

use std::path::Path;
use std::process::{Command, Output};

use p2net_bag::{BagReader, BagRecord, PointCloud2};
use p2net_kitti::read_labels;

const MAKE_BAGS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../bag/tests/make_bags.py");
const TOPIC: &str = "/velodyne_points";
const FRAMES: usize = 4;

fn p2net(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(args: &[&str]) -> String {
    let o = p2net(args);
    assert!(
        o.status.success(),
        "p2net {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn err(args: &[&str]) -> String {
    let o = p2net(args);
    assert_eq!(o.status.code(), Some(1), "p2net {args:?} should fail");
    let stderr = String::from_utf8(o.stderr).unwrap();
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

fn have_python(test: &str) -> bool {
    let out = Command::new("python3")
        .args(["-c", "import numpy, mcap, mcap_ros2, rosbags"])
        .output();
    let why = match out {
        Ok(o) if o.status.success() => return true,
        Ok(o) => String::from_utf8_lossy(&o.stderr).trim().to_string(),
        Err(e) => format!("python3: {e}"),
    };
    p2net_testkit::must_have(
        p2net_testkit::Group::Tool,
        test,
        &format!("python3 lacks numpy/mcap/mcap-ros2-support/rosbags: {why}"),
    );
    false
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The `label` field of every message of `topic`.
fn bag_labels(bag: &Path, topic: &str) -> Vec<Vec<u32>> {
    let mut reader = BagReader::open(bag).unwrap();
    let mut out = Vec::new();
    while let Some(r) = reader.next() {
        let BagRecord::Message(m) = r.unwrap() else {
            continue;
        };
        if reader.channel(m.channel_id).unwrap().0.topic != topic {
            continue;
        }
        let c = PointCloud2::decode(&m.data).unwrap();
        let label = c.field("label").unwrap().offset as usize;
        let step = c.point_step as usize;
        out.push(
            c.data
                .chunks_exact(step)
                .map(|p| u32::from_le_bytes(p[label..label + 4].try_into().unwrap()))
                .collect(),
        );
    }
    out
}

#[test]
fn bag_export_refine_import_match_the_dataset_commands() {
    let test = "bag_export_refine_import_match_the_dataset_commands";
    let Some(real) = p2net_testkit::mini_kitti(test) else {
        return;
    };
    if !have_python(test) {
        return;
    }
    let kitti = real.join("sequences/00");
    let scores = real.join("../3d-mininet-tiny/scores");
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let bag = t.join("in.mcap");
    let made = Command::new("python3")
        .arg(MAKE_BAGS)
        .args([
            "kitti",
            s(&bag),
            "--writer",
            "mcap_ros2",
            "--seq",
            s(&kitti),
        ])
        .arg("--scores")
        .arg(scores.join("sequences/00/scores"))
        .args(["--frames", &FRAMES.to_string()])
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );

    let info = ok(&["bag", "info", s(&bag)]);
    assert!(
        info.contains(TOPIC) && info.contains("sensor_msgs/msg/PointCloud2"),
        "{info}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&ok(&["bag", "info", s(&bag), "--json"])).unwrap();
    let cloud = v["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["topic"] == TOPIC)
        .unwrap();
    assert_eq!(cloud["messages"], FRAMES);
    assert_eq!(cloud["cloud"]["fields"][0]["name"], "x");

    // Export: the scans' own bytes.
    let dataset = t.join("dataset");
    ok(&[
        "bag",
        "export",
        "--bag",
        s(&bag),
        "--points",
        TOPIC,
        "--out",
        s(&dataset),
    ]);
    for i in 0..FRAMES {
        let name = format!("velodyne/{i:06}.bin");
        let got = std::fs::read(dataset.join("sequences/00").join(&name)).unwrap();
        assert!(
            got == std::fs::read(kitti.join(&name)).unwrap(),
            "{name} differs"
        );
    }

    // `p2net refine` on the exported dataset against `bag refine`.
    let preds = t.join("preds");
    let method = ["--method", "temporal-vote"];
    ok(&[
        &["refine", "--dataset", s(&dataset), "--scores", s(&scores)],
        &["--sequences", "00", "--out", s(&preds)][..],
        &method,
    ]
    .concat());
    let refined = t.join("refined.mcap");
    let r = ok(&[
        &[
            "bag",
            "refine",
            "--bag",
            s(&bag),
            "--points",
            TOPIC,
            "--out",
            s(&refined),
        ][..],
        &method,
        &["--json"],
    ]
    .concat());
    let r: serde_json::Value = serde_json::from_str(&r).unwrap();
    assert_eq!(r["frames"], FRAMES);
    let got = bag_labels(&refined, "/velodyne_points/refined");
    assert_eq!(got.len(), FRAMES);
    for (i, labels) in got.iter().enumerate() {
        let file = preds.join(format!("sequences/00/predictions/{i:06}.label"));
        assert!(
            *labels == read_labels(&file, None).unwrap(),
            "frame {i}: bag refine differs from p2net refine"
        );
    }
    // The same with the scores from the folder instead of the fields.
    let from_dir = t.join("from-dir.mcap");
    ok(&[
        &[
            "bag",
            "refine",
            "--bag",
            s(&bag),
            "--points",
            TOPIC,
            "--out",
            s(&from_dir),
        ][..],
        &[
            "--scores",
            s(&scores),
            "--sequence",
            "00",
            "--out-topic",
            "/labels",
        ],
        &method,
    ]
    .concat());
    assert_eq!(bag_labels(&from_dir, "/labels"), got);

    // --poses odometry: export writes the odometry's poses, and `bag
    // refine` with them gives what `p2net refine` gives on that dataset.
    let odo = t.join("odometry");
    let odo_flags = ["--poses", "odometry"];
    let export = [
        "bag",
        "export",
        "--bag",
        s(&bag),
        "--points",
        TOPIC,
        "--out",
        s(&odo),
    ];
    ok(&[&export[..], &odo_flags].concat());
    let odo_preds = t.join("odo-preds");
    ok(&[
        &["refine", "--dataset", s(&odo), "--scores", s(&scores)],
        &["--sequences", "00", "--out", s(&odo_preds)][..],
        &method,
    ]
    .concat());
    let odo_bag = t.join("odometry.mcap");
    ok(&[
        &[
            "bag",
            "refine",
            "--bag",
            s(&bag),
            "--points",
            TOPIC,
            "--out",
            s(&odo_bag),
        ][..],
        &odo_flags,
        &method,
    ]
    .concat());
    for (i, labels) in bag_labels(&odo_bag, "/velodyne_points/refined")
        .iter()
        .enumerate()
    {
        let file = odo_preds.join(format!("sequences/00/predictions/{i:06}.label"));
        assert!(
            *labels == read_labels(&file, None).unwrap(),
            "odometry: frame {i} differs"
        );
    }
    let e = err(&[&export[..], &odo_flags, &["--fixed-frame", "map"]].concat());
    assert!(e.contains("--fixed-frame"), "{e}");

    // Import of p2net refine's labels: the same labels.
    let imported = t.join("imported.mcap");
    ok(&[
        "bag",
        "import",
        "--bag",
        s(&bag),
        "--points",
        TOPIC,
        "--predictions",
        s(&preds),
        "--out",
        s(&imported),
    ]);
    assert_eq!(bag_labels(&imported, "/velodyne_points/refined"), got);

    // Bad input: exit code 1, the message says what and where.
    let e = err(&[
        "bag",
        "export",
        "--bag",
        s(&bag),
        "--points",
        "/nope",
        "--out",
        s(&dataset),
    ]);
    assert!(e.contains("/nope") && e.contains(TOPIC), "{e}");
    let e = err(&[
        "bag",
        "export",
        "--bag",
        s(&bag),
        "--points",
        "/tf",
        "--out",
        s(&dataset),
    ]);
    assert!(e.contains("tf2_msgs/msg/TFMessage"), "{e}");
    let e = err(&[
        &[
            "bag",
            "refine",
            "--bag",
            s(&bag),
            "--points",
            TOPIC,
            "--out",
            s(&refined),
        ][..],
        &["--score-fields", "probs"],
        &method,
    ]
    .concat());
    assert!(e.contains("message 0") && e.contains("probs"), "{e}");
    let e = err(&["bag", "info", s(&t.join("missing.mcap"))]);
    assert!(e.contains("missing.mcap"), "{e}");
}
