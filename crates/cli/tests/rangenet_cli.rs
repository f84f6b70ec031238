//! `p2net refine --method rangenet-knn` on the real shared frames
//! (../shared/realdata, read in place): with 3D-MiniNet-tiny's scores and
//! its repository's settings it writes the labels of that repository's own
//! kNN post-processing (`3d-mininet-tiny/knn/`) on >= 99.9 % of every
//! frame's points; its flags are range-checked at parse time.

use std::path::Path;
use std::process::Command;

use p2net_kitti::{Dataset, read_labels, semantic_id};

fn p2net() -> Command {
    Command::new(env!("CARGO_BIN_EXE_p2net"))
}

/// `p2net refine` of sequences 00 and 01 with `flags`; the output root.
fn refine(kitti: &Path, scores: &Path, out: &Path, flags: &[&str]) {
    let o = p2net()
        .args(["refine", "--dataset"])
        .arg(kitti)
        .arg("--scores")
        .arg(scores)
        .args(["--sequences", "00,01", "--out"])
        .arg(out)
        .args(flags)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "p2net refine {flags:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    println!("{}", String::from_utf8_lossy(&o.stdout).trim());
}

#[test]
fn refine_rangenet_knn_reproduces_the_reference_labels() {
    let test = "refine_rangenet_knn_reproduces_the_reference_labels";
    let Some((kitti, mininet)) = p2net_testkit::mini_kitti_and_mininet(test) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("knn");
    refine(
        &kitti,
        &mininet.join("scores"),
        &out,
        &[
            "--method",
            "rangenet-knn",
            "--knn",
            "7",
            "--search",
            "7",
            "--sigma",
            "1.0",
            "--cutoff",
            "2.0",
        ],
    );
    let ds = Dataset::open(&kitti).unwrap();
    let mut worst = 1.0f64;
    let mut frames = 0;
    for id in ["00", "01"] {
        let seq = ds.sequence(id).unwrap();
        for &f in &seq.frames {
            let name = format!("sequences/{id}/predictions/{f:06}.label");
            let ours = read_labels(&out.join(&name), None).unwrap();
            let reference = read_labels(&mininet.join("knn").join(&name), None).unwrap();
            assert_eq!(ours.len(), reference.len(), "{name}");
            let same = ours
                .iter()
                .zip(&reference)
                .filter(|(a, b)| semantic_id(**a) == semantic_id(**b))
                .count();
            let agreement = same as f64 / ours.len() as f64;
            println!(
                "{name}: {:.4} % of {} points as the reference",
                100.0 * agreement,
                ours.len()
            );
            worst = worst.min(agreement);
            frames += 1;
        }
    }
    assert_eq!(frames, 20);
    assert!(worst >= 0.999, "worst frame {worst}");

    // The temporal version runs on the same frames and writes every frame.
    let out = tmp.path().join("temporal");
    refine(
        &kitti,
        &mininet.join("scores"),
        &out,
        &["--method", "rangenet-knn-temporal", "--prev", "2"],
    );
    for id in ["00", "01"] {
        for f in ds.sequence(id).unwrap().frames {
            assert!(
                out.join(format!("sequences/{id}/predictions/{f:06}.label"))
                    .is_file()
            );
        }
    }
}

#[test]
fn bad_rangenet_flags_exit_2_naming_the_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let cases: [(&[&str], &str); 9] = [
        (&["--search", "4"], "--search"),
        (&["--search", "0"], "odd integer"),
        (&["--knn", "0"], "--knn"),
        (&["--sigma", "0"], "--sigma"),
        (&["--cutoff=-1"], "--cutoff"),
        (&["--proj-h", "0"], "--proj-h"),
        (&["--fov-up", "91"], "--fov-up"),
        // Across flags: checked right after parsing, as clap does.
        (&["--fov-up", "-30"], "--fov-down"),
        (&["--knn", "26"], "--search 5 squared"),
    ];
    for (flags, expect) in cases {
        let o = p2net()
            .args(["refine", "--dataset", "d", "--scores", "s"])
            .args(["--sequences", "00", "--out"])
            .arg(&out)
            .args(["--method", "rangenet-knn"])
            .args(flags)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flags:?}: {stderr}");
        assert!(stderr.contains(expect), "{flags:?}: {stderr}");
        assert!(!out.exists(), "{flags:?} wrote something");
    }
    // The temporal version may take (1 + --prev) windows of neighbours.
    let o = p2net()
        .args(["refine", "--dataset", "d", "--scores", "s"])
        .args(["--sequences", "00", "--out"])
        .arg(&out)
        .args(["--method", "rangenet-knn-temporal", "--prev", "1"])
        .args(["--knn", "51"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("1 + --prev 1"), "{stderr}");
}
