//! `p2net info` on a small dataset written here, and its flags for
//! inconsistent data.

use std::process::Command;

use glam::DMat4;
use p2net_kitti::{
    Calib, Dataset, Scan, frame_file_name, write_calib, write_labels, write_poses, write_scan,
};

fn dataset(dir: &std::path::Path, frames: u32) -> Dataset {
    let ds = Dataset::new(dir);
    let seq = ds.sequence_dir("03");
    for f in 0..frames {
        let n = 10 + f as usize;
        let scan = Scan {
            xyz: vec![[1.0, 2.0, 3.0]; n],
            remission: vec![0.5; n],
        };
        write_scan(&seq.join("velodyne").join(frame_file_name(f, "bin")), &scan).unwrap();
        // Half cars, half road.
        let labels: Vec<u32> = (0..n).map(|i| if i % 2 == 0 { 10 } else { 40 }).collect();
        write_labels(
            &seq.join("labels").join(frame_file_name(f, "label")),
            &labels,
        )
        .unwrap();
    }
    write_poses(
        &seq.join("poses.txt"),
        &vec![DMat4::IDENTITY; frames as usize],
    )
    .unwrap();
    write_calib(
        &seq.join("calib.txt"),
        &Calib::new(DMat4::from_rotation_x(0.5), [[0.0; 12]; 4]),
    )
    .unwrap();
    ds
}

fn info(ds: &Dataset) -> (bool, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args(["info", "--json", "--dataset"])
        .arg(&ds.root)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!stderr.contains("panicked"), "{stderr}");
    (
        out.status.success(),
        serde_json::from_slice(&out.stdout).unwrap(),
        stderr,
    )
}

#[test]
fn info_counts_frames_points_and_classes() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), 3);
    let (ok, v, err) = info(&ds);
    assert!(ok, "{err}");
    let s = &v["sequences"][0];
    assert_eq!(s["id"], "03");
    assert_eq!(s["frames"], 3);
    assert_eq!(
        (
            s["points_min"].as_u64(),
            s["points_median"].as_u64(),
            s["points_max"].as_u64()
        ),
        (Some(10), Some(11), Some(12))
    );
    // 33 points: 17 cars (train id 1), 16 road (train id 9).
    assert_eq!(s["label_histogram"][1], 17);
    assert_eq!(s["label_histogram"][9], 16);
    assert_eq!(v["problems"], 0);

    // The comparison with real KITTI: every point is at (1, 2, 3), 3.74 m
    // away, with remission 0.5.
    let st = &v["scan_statistics"];
    assert_eq!(st["frames"], 3);
    assert_eq!(st["points_per_frame"], 11.0);
    let range = st["range_deciles_m"].as_array().unwrap();
    assert_eq!(range.len(), 9);
    assert!(
        range
            .iter()
            .all(|d| (d.as_f64().unwrap() - 3.74).abs() < 0.06),
        "{range:?}"
    );
    assert_eq!(st["within_5m_percent"], 100.0);
    let remission = st["remission_deciles"].as_array().unwrap();
    assert!(
        remission
            .iter()
            .all(|d| (d.as_f64().unwrap() - 0.5).abs() < 0.002),
        "{remission:?}"
    );
    assert_eq!(st["zero_remission_percent"], 0.0);
    assert_eq!(st["class_shares"][1], serde_json::json!(["car", 51.52]));
    let real = &v["real_kitti"];
    assert_eq!(real["points_per_frame"], 123128.0);
    assert_eq!(real["range_deciles_m"].as_array().unwrap().len(), 9);
    assert!(
        real["class_shares"]
            .as_array()
            .unwrap()
            .contains(&serde_json::json!(["car", 2.3]))
    );
}

#[test]
fn info_text_puts_the_dataset_beside_real_kitti() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), 3);
    let out = Command::new(env!("CARGO_BIN_EXE_p2net"))
        .args(["info", "--dataset"])
        .arg(&ds.root)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("scans beside real KITTI"), "{text}");
    assert!(
        text.contains("| points per frame | 11 | 123128 |"),
        "{text}"
    );
    assert!(text.contains("real KITTI  2.30 %"), "{text}");
}

#[test]
fn info_flags_inconsistencies_and_fails() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), 3);
    let seq = ds.sequence_dir("03");
    write_labels(&seq.join("labels/000001.label"), &[10; 3]).unwrap();
    write_poses(&seq.join("poses.txt"), &[DMat4::IDENTITY; 2]).unwrap();
    std::fs::write(seq.join("velodyne/000002.bin"), [0u8; 20]).unwrap();
    let (ok, v, err) = info(&ds);
    assert!(!ok);
    assert!(err.contains("problem"), "{err}");
    let problems: Vec<String> = v["sequences"][0]["problems"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect();
    let all = problems.join("\n");
    assert!(
        all.contains("000001.label") && all.contains("3 labels"),
        "{all}"
    );
    assert!(all.contains("2 poses for 3 scans"), "{all}");
    assert!(
        all.contains("000002.bin") && all.contains("multiple of 16"),
        "{all}"
    );
}

/// `p2net info --cpu` names the tier and the int8 kernel it picks: the
/// native one, the portable kernel under `P2NET_CPU=scalar`, and a tier
/// this CPU lacks is refused with the reason (`neon` on x86, `avx2` on
/// aarch64).
#[test]
fn info_cpu_names_the_tier_and_its_kernels() {
    use p2net_models::{Kernel, Reduced};
    let run = |tier: Option<&str>| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_p2net"));
        cmd.args(["info", "--cpu"]);
        match tier {
            Some(t) => cmd.env("P2NET_CPU", t),
            None => cmd.env_remove("P2NET_CPU"),
        };
        cmd.env_remove("P2NET_NO_AMX");
        cmd.output().unwrap()
    };
    let native = run(None);
    assert!(native.status.success());
    let text = String::from_utf8_lossy(&native.stdout);
    let want = format!("kernels: int8 {}", Kernel::best(Reduced::Int8).name());
    assert!(text.contains(&want), "{text}");
    assert!(
        text.contains(&format!("cpu tier {}", p2net_cpu::native())),
        "{text}"
    );
    let scalar = run(Some("scalar"));
    assert!(scalar.status.success());
    let text = String::from_utf8_lossy(&scalar.stdout);
    assert!(text.contains("kernels: int8 portable"), "{text}");
    let lacking = if p2net_cpu::CpuTier::Neon.supported() {
        "avx2"
    } else {
        "neon"
    };
    let refused = run(Some(lacking));
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains(&format!(
            "P2NET_CPU={lacking}: this CPU has no {lacking} tier"
        )),
        "{err}"
    );
}
