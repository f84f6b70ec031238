//! Bags written by the Python packages users have (`mcap-ros2-support`,
//! `rosbags`; `tests/make_bags.py`, run with `python3` from PATH) read,
//! exported, refined and read back. Without the packages the tests say
//! `skipped: WHY`, except under `CI=true`, where that is a failure.

use std::path::{Path, PathBuf};
use std::process::Command;

use p2net_bag::{
    BagError, BagReader, BagRecord, ExportOptions, ImportOptions, PointCloud2, PoseSource,
    RefineOptions, ScoreSource, export, import, info, refine,
};
use p2net_kitti::{Dataset, ScoreDtype, Scores, write_labels, write_scores};
use p2net_refiner::{
    Method, Refiner, RefinerError, RefinerOptions, SequenceFrame, preflight, refine_sequence,
};

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/make_bags.py");

/// Whether python3 has the packages; `false` (after saying why) skips.
fn have_python() -> bool {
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
        "p2net-bag tests",
        &format!(
            "python3 lacks numpy/mcap/mcap-ros2-support/rosbags (pip install -r crates/python/requirements-test.txt): {why}"
        ),
    );
    false
}

fn python(args: &[&str]) -> String {
    let out = Command::new("python3")
        .arg(SCRIPT)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "make_bags.py {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A synthetic bag of `case` and the directory of its expected `.bin`s.
fn synthetic(
    dir: &Path,
    case: &str,
    compression: &str,
    clouds: usize,
    seed: u64,
) -> (PathBuf, PathBuf) {
    let bag = dir.join(format!("{case}-{compression}.mcap"));
    let expected = dir.join(format!("{case}-{compression}-expected"));
    eprintln!("bag {case}, {compression} chunks, seed {seed}");
    python(&[
        "synthetic",
        s(&bag),
        s(&expected),
        "--case",
        case,
        "--compression",
        compression,
        "--clouds",
        &clouds.to_string(),
        "--points",
        "1500",
        "--seed",
        &seed.to_string(),
    ]);
    (bag, expected)
}

fn export_to(
    bag: &Path,
    out: &Path,
    topic: &str,
    sequence: &str,
) -> p2net_bag::Result<p2net_bag::ExportSummary> {
    let options = ExportOptions {
        topic: topic.into(),
        out: out.to_path_buf(),
        sequence: sequence.into(),
        poses: PoseSource::default(),
    };
    export(bag, &options, &mut ())
}

fn temporal_vote() -> Refiner {
    let options = RefinerOptions {
        method: Method::TemporalVote,
        ..RefinerOptions::default()
    };
    Refiner::load(None, options).unwrap()
}

fn refine_options(topic: &str) -> RefineOptions {
    RefineOptions {
        topic: topic.into(),
        ..RefineOptions::default()
    }
}

#[test]
fn every_layout_and_compression_exports_the_expected_points() {
    if !have_python() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        ("basic", "zstd"),
        ("basic", "lz4"),
        ("basic", "none"),
        ("float64", "zstd"),
        ("shuffled", "zstd"),
        ("bigendian", "zstd"),
        ("intensity_u16", "lz4"),
        ("organized", "zstd"),
    ];
    for (seed, (case, compression)) in cases.into_iter().enumerate() {
        let clouds = if case == "organized" { 2 } else { 3 };
        let (bag, expected) = synthetic(tmp.path(), case, compression, clouds, seed as u64 + 1);
        let out = tmp.path().join(format!("out-{case}-{compression}"));
        let summary = export_to(&bag, &out, "/points", "00").unwrap();
        assert_eq!(summary.frames, clouds, "{case}");
        assert!(!summary.truncated);
        let seq = out.join("sequences/00");
        for i in 0..clouds {
            let got = std::fs::read(seq.join(format!("velodyne/{i:06}.bin"))).unwrap();
            let want = std::fs::read(expected.join(format!("{i:06}.bin"))).unwrap();
            assert!(
                got == want,
                "{case} {compression}: cloud {i} differs ({} / {} bytes)",
                got.len(),
                want.len()
            );
        }
        let poses = p2net_kitti::read_poses(&seq.join("poses.txt")).unwrap();
        assert_eq!(poses.len(), clouds);
        assert_eq!(poses[0], glam::DMat4::IDENTITY);
        // map -> base_link moves 2 m a cloud in x (rotating 0.05 rad);
        // base_link -> velodyne is static.
        assert!(
            (poses[1].w_axis.x - 2.0).abs() < 0.2,
            "{case}: {:?}",
            poses[1]
        );
        let times = p2net_kitti::read_times(&seq.join("times.txt")).unwrap();
        assert_eq!(times.len(), clouds);
        assert!((times[1] - 1.1).abs() < 1e-9, "{times:?}");
        let info = info(&bag).unwrap();
        let layout = info.topic("/points").unwrap().cloud.clone().unwrap();
        assert_eq!(layout.big_endian, case == "bigendian");
        assert_eq!(layout.organized, case == "organized");
        assert_eq!(layout.dense, case != "organized");
        println!("{info}");
        if case == "organized" {
            // NaN points: left out of the .bin, kept in the refined cloud
            // with label 0 and confidence 0.
            assert!(summary.nan_points > 0);
            let refined = tmp.path().join("organized-refined.mcap");
            let mut refiner = temporal_vote();
            let r = refine(
                &bag,
                &refined,
                &mut refiner,
                &refine_options("/points"),
                &mut (),
            )
            .unwrap();
            assert_eq!(r.nan_points, summary.nan_points);
            let clouds = read_refined(&refined, "/points/refined");
            for (i, (labels, conf, n, height)) in clouds.into_iter().enumerate() {
                assert_eq!(n, 64 * 2048);
                assert_eq!(height, 64);
                assert_eq!(labels.len(), n);
                // This cloud's NaN points: its point count less its finite ones.
                let finite = std::fs::metadata(expected.join(format!("{i:06}.bin")))
                    .unwrap()
                    .len() as usize
                    / 16;
                let nan = n - finite;
                assert!(nan > 0);
                let zero = labels
                    .iter()
                    .zip(&conf)
                    .filter(|(l, c)| **l == 0 && **c == 0.0)
                    .count();
                assert!(
                    zero >= nan,
                    "cloud {i}: {zero} points with label 0 / confidence 0, {nan} NaN points"
                );
            }
        }
    }
}

/// Labels, confidences, point count and height of every message of `topic`.
fn read_refined(bag: &Path, topic: &str) -> Vec<(Vec<u32>, Vec<f32>, usize, u32)> {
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
        let names: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["x", "y", "z", "intensity", "label", "confidence"]);
        let at = |p: &[u8], o: usize| <[u8; 4]>::try_from(&p[o..o + 4]).unwrap();
        let labels = c
            .data
            .chunks_exact(24)
            .map(|p| u32::from_le_bytes(at(p, 16)))
            .collect();
        let conf = c
            .data
            .chunks_exact(24)
            .map(|p| f32::from_le_bytes(at(p, 20)))
            .collect();
        out.push((labels, conf, c.points(), c.height));
    }
    out
}

#[test]
fn bad_input_is_a_typed_error_naming_topic_and_message() {
    if !have_python() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let (basic, _) = synthetic(tmp.path(), "basic", "zstd", 3, 11);
    match export_to(&basic, &out, "/nope", "00") {
        Err(BagError::MissingTopic {
            pointcloud_topics, ..
        }) => assert_eq!(pointcloud_topics, ["/points"]),
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        export_to(&basic, &out, "/tf", "00"),
        Err(BagError::TopicType { .. })
    ));
    let (noxyz, _) = synthetic(tmp.path(), "noxyz", "zstd", 2, 12);
    match export_to(&noxyz, &out, "/points", "00") {
        Err(e @ BagError::NoCoordinate { .. }) => {
            assert!(e.to_string().contains("message 0"), "{e}");
        }
        other => panic!("{other:?}"),
    }
    let (small, _) = synthetic(tmp.path(), "smallstep", "zstd", 2, 13);
    match export_to(&small, &out, "/points", "00") {
        Err(BagError::CloudLayout { msg, index: 0, .. }) => {
            assert!(msg.contains("point_step"), "{msg}");
        }
        other => panic!("{other:?}"),
    }
    let (fewer, _) = synthetic(tmp.path(), "scorecount", "zstd", 2, 14);
    let mut refiner = temporal_vote();
    let refined = tmp.path().join("r.mcap");
    match refine(
        &fewer,
        &refined,
        &mut refiner,
        &refine_options("/points"),
        &mut (),
    ) {
        Err(BagError::ScoreCount {
            found: 19,
            expected: 20,
            index: 0,
            ..
        }) => {}
        other => panic!("{other:?}"),
    }
    assert!(!refined.exists(), "no output after an error");
    // A score file whose row count is not the cloud's.
    let scores = tmp.path().join("scores");
    for i in 0..3 {
        let n = if i == 1 { 999 } else { 1500 };
        let path = scores.join(format!("sequences/00/scores/{i:06}.npy"));
        write_scores(
            &path,
            &Scores::new(n, 20, vec![0.05; n * 20]),
            ScoreDtype::F32,
        )
        .unwrap();
    }
    let options = RefineOptions {
        scores: ScoreSource::Dir {
            root: scores.clone(),
            sequence: "00".into(),
        },
        ..refine_options("/points")
    };
    match refine(&basic, &refined, &mut refiner, &options, &mut ()) {
        Err(BagError::ScorePoints {
            index: 1,
            found: 999,
            expected: 1500,
            ..
        }) => {}
        other => panic!("{other:?}"),
    }
    // Poses: a fixed frame tf lacks.
    let options = ExportOptions {
        topic: "/points".into(),
        out: out.clone(),
        sequence: "00".into(),
        poses: PoseSource::default(),
    };
    let options = ExportOptions {
        poses: PoseSource::Tf {
            fixed_frame: Some("nowhere".into()),
        },
        ..options
    };
    match export(&basic, &options, &mut ()) {
        Err(BagError::NoTransform(t)) => assert_eq!((t.index, t.frame.as_str()), (0, "velodyne")),
        other => panic!("{other:?}"),
    }
    // Import: prediction files counted against the messages.
    let preds = tmp.path().join("preds");
    write_labels(
        &preds.join("sequences/00/predictions/000000.label"),
        &[0; 1500],
    )
    .unwrap();
    let options = ImportOptions {
        topic: "/points".into(),
        out_topic: None,
        predictions: preds,
        sequence: "00".into(),
    };
    assert!(matches!(
        import(&basic, &refined, &options, &mut ()),
        Err(BagError::PredictionCount {
            found: 1,
            expected: 3,
            ..
        })
    ));
}

#[test]
fn a_truncated_bag_keeps_the_clouds_before_the_cut() {
    if !have_python() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let (bag, expected) = synthetic(tmp.path(), "basic", "none", 40, 21);
    let bytes = std::fs::read(&bag).unwrap();
    let cut = tmp.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let info = info(&cut).unwrap();
    assert!(info.truncated);
    assert!(info.to_string().contains("TRUNCATED"));
    let out = tmp.path().join("out");
    let summary = export_to(&cut, &out, "/points", "00").unwrap();
    assert!(summary.truncated);
    assert!(
        summary.frames > 10 && summary.frames < 40,
        "{}",
        summary.frames
    );
    for i in 0..summary.frames {
        let got = std::fs::read(out.join(format!("sequences/00/velodyne/{i:06}.bin"))).unwrap();
        assert!(
            got == std::fs::read(expected.join(format!("{i:06}.bin"))).unwrap(),
            "cloud {i}"
        );
    }
    // Refine writes what was read, and says so.
    let mut refiner = temporal_vote();
    let r = refine(
        &cut,
        &tmp.path().join("r.mcap"),
        &mut refiner,
        &refine_options("/points"),
        &mut (),
    )
    .unwrap();
    assert!(r.truncated);
    // Cut inside the header: an error, not a panic.
    std::fs::write(&cut, &bytes[..20]).unwrap();
    assert!(matches!(
        export_to(&cut, &out, "/points", "00"),
        Err(BagError::Truncated { .. })
    ));
    std::fs::write(&cut, b"not an mcap file at all").unwrap();
    assert!(export_to(&cut, &out, "/points", "00").is_err());
}

/// A real KITTI sequence of `../shared/realdata` as a bag (`writer`:
/// mcap_ros2 or rosbags), 3D-MiniNet's probabilities as prob fields, the
/// poses on /tf: exported to the same bytes; `bag refine` gives the
/// labels the Refiner gives on the exported dataset; both packages read
/// the output back.
fn real_bag(writer: &str, sequence: &str, frames: usize) {
    let Some((kitti_root, mininet)) =
        p2net_testkit::mini_kitti_and_mininet(&format!("real_bag {writer} {sequence}"))
    else {
        return;
    };
    let kitti = kitti_root.join("sequences").join(sequence);
    let scores_root = mininet.join("scores");
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join(format!("{writer}.mcap"));
    let scores = scores_root.join("sequences").join(sequence).join("scores");
    python(&[
        "kitti",
        s(&bag),
        "--writer",
        writer,
        "--seq",
        s(&kitti),
        "--scores",
        s(&scores),
        "--frames",
        &frames.to_string(),
    ]);
    let topic = "/velodyne_points";
    let out = tmp.path().join("dataset");
    let summary = export_to(&bag, &out, topic, sequence).unwrap();
    assert_eq!(summary.frames, frames);
    for i in 0..frames {
        let name = format!("velodyne/{i:06}.bin");
        let got = std::fs::read(out.join("sequences").join(sequence).join(&name)).unwrap();
        assert!(
            got == std::fs::read(kitti.join(&name)).unwrap(),
            "{writer}: {name} differs"
        );
    }
    // Poses from the odometry instead of /tf: within 0.2 m of tf's.
    let odo = tmp.path().join("odometry");
    let options = ExportOptions {
        topic: topic.into(),
        out: odo.clone(),
        sequence: sequence.into(),
        poses: PoseSource::Odometry,
    };
    export(&bag, &options, &mut ()).unwrap();
    let read = |root: &Path| {
        p2net_kitti::read_poses(&root.join("sequences").join(sequence).join("poses.txt")).unwrap()
    };
    let (from_tf, from_odometry) = (read(&out), read(&odo));
    assert_eq!(from_odometry.len(), frames);
    for (i, (a, b)) in from_tf.iter().zip(&from_odometry).enumerate() {
        let d = (a.w_axis.truncate() - b.w_axis.truncate()).length();
        assert!(d < 0.2, "{writer}: frame {i}: odometry {d:.3} m from tf");
    }
    // The Refiner on the exported dataset (what `p2net refine` runs).
    let mut refiner = temporal_vote();
    let ds = Dataset::open(&out).unwrap();
    let score_ds = Dataset::new(&scores_root);
    let (seq, poses) = preflight(&ds, &score_ds, sequence, 20, false).unwrap();
    let mut expected = Vec::new();
    refine_sequence(
        &mut refiner,
        &seq,
        &poses,
        &score_ds,
        1,
        |f: SequenceFrame| {
            expected.push(f.refined.unwrap().labels);
            Ok::<(), RefinerError>(())
        },
    )
    .unwrap();
    let refined = tmp.path().join("refined.mcap");
    let r = refine(
        &bag,
        &refined,
        &mut refiner,
        &refine_options(topic),
        &mut (),
    )
    .unwrap();
    assert_eq!(r.frames, frames);
    let got = read_refined(&refined, "/velodyne_points/refined");
    assert_eq!(got.len(), frames);
    for (i, ((labels, conf, _, _), want)) in got.iter().zip(&expected).enumerate() {
        assert!(
            labels == want,
            "{writer}: frame {i}: labels differ from the Refiner's on the dataset"
        );
        assert!(conf.iter().all(|c| *c > 0.0 && *c <= 1.0));
    }
    // Every input message is still there.
    let before = info(&bag).unwrap();
    let after = info(&refined).unwrap();
    for t in &before.topics {
        assert_eq!(
            after.topic(&t.topic).unwrap().messages,
            t.messages,
            "{}",
            t.topic
        );
    }
    // Both packages read the output: stamps, frame ids, fields, counts.
    for reader in ["mcap_ros2", "rosbags"] {
        let text = python(&[
            "read",
            s(&refined),
            "/velodyne_points/refined",
            "--reader",
            reader,
        ]);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), frames, "{reader}: {text}");
        let stamps = python(&["read", s(&bag), topic, "--reader", reader]);
        for (i, (line, src)) in lines.iter().zip(stamps.lines()).enumerate() {
            let w: Vec<&str> = line.split(' ').collect();
            let v: Vec<&str> = src.split(' ').collect();
            assert_eq!(w[..3], v[..3], "{reader}: stamp / frame_id of {i}");
            assert_eq!(w[5], got[i].0.len().to_string(), "{reader}: points of {i}");
            assert_eq!(
                w[6],
                "x:0:7:1,y:4:7:1,z:8:7:1,intensity:12:7:1,label:16:6:1,confidence:20:7:1"
            );
            let sum: u64 = got[i].0.iter().map(|&l| l as u64).sum();
            assert_eq!(w[7], sum.to_string(), "{reader}: labels of {i}");
        }
    }
}

#[test]
fn real_kitti_bag_from_mcap_ros2_support() {
    if have_python() {
        real_bag("mcap_ros2", "00", 10);
    }
}

#[test]
fn real_kitti_bag_from_rosbags() {
    if have_python() {
        real_bag("rosbags", "01", 10);
    }
}

/// The child of [`memory_stays_flat_with_the_bag_s_length`]: with
/// `P2NET_BAG_MEMORY_CHILD=export|refine` and `P2NET_BAG_MEMORY_BAG`,
/// `P2NET_BAG_MEMORY_OUT`, one pass over the bag, then its peak RSS
/// (VmHWM) printed; without them, nothing.
#[test]
fn memory_child() {
    let Ok(mode) = std::env::var("P2NET_BAG_MEMORY_CHILD") else {
        return;
    };
    let bag = PathBuf::from(std::env::var("P2NET_BAG_MEMORY_BAG").unwrap());
    let out = PathBuf::from(std::env::var("P2NET_BAG_MEMORY_OUT").unwrap());
    let frames = if mode == "export" {
        export_to(&bag, &out, "/points", "00").unwrap().frames
    } else {
        let mut refiner = temporal_vote();
        refine(
            &bag,
            &out,
            &mut refiner,
            &refine_options("/points"),
            &mut (),
        )
        .unwrap()
        .frames
    };
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let hwm = status.lines().find(|l| l.starts_with("VmHWM:")).unwrap();
    let kb: u64 = hwm.split_whitespace().nth(1).unwrap().parse().unwrap();
    println!("P2NET_BAG_MEMORY frames {frames} peak_kb {kb}");
}

/// Peak RSS (kB) of a child process doing one `mode` pass over `bag`.
fn child_peak_kb(mode: &str, bag: &Path, out: &Path) -> u64 {
    let o = Command::new(std::env::current_exe().unwrap())
        .args(["memory_child", "--exact", "--nocapture", "--test-threads=1"])
        .env("P2NET_BAG_MEMORY_CHILD", mode)
        .env("P2NET_BAG_MEMORY_BAG", bag)
        .env("P2NET_BAG_MEMORY_OUT", out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // The harness prints its "test memory_child ... " on the same line.
    let line = stdout
        .lines()
        .find_map(|l| l.split_once("P2NET_BAG_MEMORY").map(|(_, rest)| rest))
        .unwrap_or_else(|| panic!("no peak in the child's output: {stdout}"));
    println!("{mode} {}: {line}", bag.display());
    let words: Vec<&str> = line.split_whitespace().collect();
    let at = words.iter().position(|w| *w == "peak_kb").unwrap();
    words[at + 1].parse().unwrap()
}

/// Streamed: export and refine of 1,000 small clouds peak within 10 % or
/// 8 MB of the same on 100 clouds.
#[test]
fn memory_stays_flat_with_the_bag_s_length() {
    if std::env::var("P2NET_BAG_MEMORY_CHILD").is_ok() || !have_python() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let mut bags = Vec::new();
    for clouds in [100usize, 1000] {
        let bag = tmp.path().join(format!("{clouds}.mcap"));
        let expected = tmp.path().join(format!("{clouds}-expected"));
        python(&[
            "synthetic",
            s(&bag),
            s(&expected),
            "--case",
            "basic",
            "--compression",
            "zstd",
            "--clouds",
            &clouds.to_string(),
            "--points",
            "600",
            "--seed",
            "31",
        ]);
        bags.push(bag);
    }
    for mode in ["export", "refine"] {
        let out = |i: usize| {
            tmp.path().join(format!(
                "{mode}-{i}{}",
                if mode == "refine" { ".mcap" } else { "" }
            ))
        };
        let small = child_peak_kb(mode, &bags[0], &out(0));
        let large = child_peak_kb(mode, &bags[1], &out(1));
        let allowed = (small + small / 10).max(small + 8 * 1024);
        println!(
            "{mode}: peak RSS {small} kB with 100 clouds, {large} kB with 1,000 (allowed {allowed})"
        );
        assert!(
            large <= allowed,
            "{mode}: {large} kB with 1,000 clouds against {small} kB with 100"
        );
    }
}
