//! `--device gpu` (burn's wgpu backend) against `--device cpu` through the
//! binary: `p2net info --gpu`, one epoch of `train` with every head, of
//! `distill` and of `train-base` (PointNet, PointNet++) (the losses within
//! 1e-3, relative), `refine` and `predict` (labels equal on >= 99.9 % of
//! points) on a tiny simulated dataset. They run where the binary was built with
//! `--features p2net-models/gpu` and wgpu finds an adapter (Mesa's
//! lavapipe in CI: `scripts/test-gpu`); elsewhere they say skipped and
//! why, or fail where `P2NET_REQUIRE_GPU` is set.

mod support;

use std::path::{Path, PathBuf};

use support::{p2net, run_ok, s, write_noisy_scores};

/// The adapters `p2net info --gpu` lists, or why there are none.
fn adapters() -> Result<String, String> {
    let out = p2net().args(["info", "--gpu"]).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!stderr.contains("panicked"), "{stderr}");
    if out.status.success() {
        assert!(stdout.contains("wgpu adapter 0: "), "{stdout}");
        Ok(stdout)
    } else {
        // Either reason names what to do about it.
        assert!(
            stderr.contains("--features p2net-models/gpu")
                || stderr.contains("mesa-vulkan-drivers"),
            "{stderr}"
        );
        Err(stderr.trim().to_string())
    }
}

/// Whether the GPU tests run here: false after reporting the skip.
fn gpu_or_skip(test: &str) -> bool {
    match adapters() {
        Ok(list) => {
            eprintln!("{test}: {}", list.trim());
            true
        }
        Err(why) if std::env::var_os("P2NET_REQUIRE_GPU").is_some() => {
            panic!("P2NET_REQUIRE_GPU is set, but: {why}")
        }
        Err(why) => {
            p2net_testkit::skip(p2net_testkit::Group::Gpu, test, &why);
            false
        }
    }
}

/// `p2net info --gpu` lists adapters, or says which feature or driver is
/// missing (checked inside `adapters`), without a panic.
#[test]
fn info_gpu_lists_adapters_or_says_what_is_missing() {
    let _ = adapters();
}

/// The epochs' training losses of `metrics.csv`.
fn losses(run: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect()
}

/// Every label file under `out/sequences/SEQ/predictions`, in order.
fn labels(out: &Path, seq: &str) -> Vec<u32> {
    let dir = out.join("sequences").join(seq).join("predictions");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}", dir.display());
    files
        .iter()
        .flat_map(|f| {
            std::fs::read(f)
                .unwrap()
                .chunks_exact(4)
                .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect::<Vec<_>>()
        })
        .collect()
}

/// `p2net simulate` of `seqs` (16-beam, 512-step frames: tiny), then the
/// noisy segmenter's scores beside it: (dataset, scores).
fn tiny_dataset(root: &Path, seqs: &[&str], frames: &str, seed: u64) -> (PathBuf, PathBuf) {
    let (d, sc) = (root.join("data"), root.join("scores"));
    run_ok(p2net().args([
        "simulate",
        "--out",
        s(&d),
        "--sequences",
        &seqs.join(","),
        "--frames",
        frames,
        "--beams",
        "16",
        "--azimuth-steps",
        "512",
        "--seed",
        &seed.to_string(),
    ]));
    write_noisy_scores(&d, &sc, seqs, seed);
    (d, sc)
}

/// One epoch of `p2net train` on sequence 00 (validation 08).
fn train_one_epoch(d: &Path, sc: &Path, run: &Path, points: &str, head: &str, device: &str) {
    run_ok(&mut one_epoch("train", d, sc, run, points, head, device));
}

/// One epoch of `p2net <command>` (`train` or `distill`) on sequence 00,
/// validated on 08, with the given sample size, head and device.
fn one_epoch(
    command: &str,
    d: &Path,
    sc: &Path,
    run: &Path,
    points: &str,
    head: &str,
    device: &str,
) -> std::process::Command {
    let mut cmd = p2net();
    cmd.args([
        command,
        "--dataset",
        s(d),
        "--scores",
        s(sc),
        "--train",
        "00",
        "--val",
        "08",
        "--out",
        s(run),
        "--epochs",
        "1",
        "--points",
        points,
        "--seed",
        "1",
        "--head",
        head,
        "--device",
        device,
    ]);
    cmd
}

/// The one epoch's losses of two runs (CPU first) within 1e-3, relative.
fn assert_same_loss(test: &str, what: &str, cpu_run: &Path, gpu_run: &Path) {
    let (cpu, gpu) = (losses(cpu_run), losses(gpu_run));
    eprintln!("{test}: {what}: loss cpu {cpu:?}, gpu {gpu:?}");
    assert_eq!(cpu.len(), 1);
    assert_eq!(gpu.len(), 1);
    let rel = (cpu[0] - gpu[0]).abs() / cpu[0].abs();
    assert!(rel <= 1e-3, "{what}: {cpu:?} vs {gpu:?} ({rel:e})");
}

/// The labels of the CPU and of the GPU equal on >= 99.9 % of points.
fn assert_labels_agree(test: &str, what: &str, cpu: &[u32], gpu: &[u32]) {
    assert_eq!(cpu.len(), gpu.len(), "{what}");
    let equal = cpu.iter().zip(gpu).filter(|(a, b)| a == b).count();
    eprintln!(
        "{test}: {what}: labels equal on {equal} of {} points",
        cpu.len()
    );
    assert!(
        equal as f64 >= 0.999 * cpu.len() as f64,
        "{what}: {equal} of {} labels equal",
        cpu.len()
    );
}

/// `p2net refine` of sequence `seq` with `run` at `precision` on `device`,
/// into `out`.
fn refine(
    data: (&Path, &Path),
    run: &Path,
    seq: &str,
    precision: &str,
    device: &str,
    out: &Path,
) -> std::process::Command {
    let mut cmd = p2net();
    cmd.args([
        "refine",
        "--dataset",
        s(data.0),
        "--scores",
        s(data.1),
        "--model",
        s(run),
        "--sequences",
        seq,
        "--precision",
        precision,
        "--device",
        device,
        "--out",
        s(out),
    ]);
    cmd
}

#[test]
fn train_and_refine_on_gpu_match_the_cpu() {
    let test = "gpu_cli::train_and_refine_on_gpu_match_the_cpu";
    if !gpu_or_skip(test) {
        return;
    }
    let seed = 1;
    eprintln!("{test}: seed {seed}");
    let tmp = tempfile::tempdir().unwrap();
    let (d, sc) = tiny_dataset(tmp.path(), &["00", "08"], "6", seed);
    // Every head: the pool-residual one is train's default with validation.
    for head in ["direct", "residual", "pool-residual"] {
        let mut runs = Vec::new();
        for device in ["cpu", "gpu"] {
            let run = tmp.path().join(format!("run-{head}-{device}"));
            train_one_epoch(&d, &sc, &run, "2048", head, device);
            runs.push(run);
        }
        assert_same_loss(test, &format!("--head {head}"), &runs[0], &runs[1]);
    }
    // distill: the loss with a teacher's soft targets (the direct run).
    let teacher = tmp.path().join("run-direct-cpu");
    let mut runs = Vec::new();
    for device in ["cpu", "gpu"] {
        let run = tmp.path().join(format!("student-{device}"));
        let mut cmd = one_epoch("distill", &d, &sc, &run, "2048", "pool-residual", device);
        run_ok(cmd.args(["--teacher", s(&teacher)]));
        runs.push(run);
    }
    assert_same_loss(test, "distill", &runs[0], &runs[1]);
    // refine with the CPU-trained direct run: fp32 on the host against
    // the network on the GPU.
    let run = tmp.path().join("run-direct-cpu");
    let mut outs = Vec::new();
    for device in ["cpu", "gpu"] {
        let out = tmp.path().join(format!("refined-{device}"));
        let (_, stderr) = run_ok(&mut refine((&d, &sc), &run, "08", "fp32", device, &out));
        eprintln!("{test}: refine --device {device}: {}", stderr.trim());
        outs.push(labels(&out, "08"));
    }
    assert_labels_agree(test, "refine", &outs[0], &outs[1]);
    let gpu = &outs[1];
    // --precision auto on the device is its fp32: the same labels.
    let out = tmp.path().join("refined-gpu-auto");
    let (_, stderr) = run_ok(&mut refine((&d, &sc), &run, "08", "auto", "gpu", &out));
    assert!(stderr.contains("fp32 there"), "{stderr}");
    assert_eq!(&labels(&out, "08"), gpu);
    // bench times the network on the device beside the CPU's fp32 one,
    // with the same labels.
    let (stdout, _) = run_ok(&mut bench((&d, &sc), &run, "gpu"));
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    eprintln!("{test}: bench --device gpu: {}", v["device"]);
    assert!(v["stages_ms"]["p2net_gpu"].as_f64().unwrap() > 0.0, "{v}");
    assert!(
        v["device"]["precision"]
            .as_str()
            .unwrap()
            .starts_with("fp32 (gpu"),
        "{v}"
    );
    assert!(v["device"]["agreement"].as_f64().unwrap() >= 0.999, "{v}");
    assert!(v["device"]["refine_total"].as_f64().unwrap() > 0.0, "{v}");
}

/// The base segmenters on the GPU: one epoch of `train-base` of PointNet
/// and PointNet++ on each device (losses within 1e-3, relative), then
/// `predict` with the CPU-trained runs on each device (labels equal on >=
/// 99.9 % of points).
#[test]
fn base_segmenters_on_gpu_match_the_cpu() {
    let test = "gpu_cli::base_segmenters_on_gpu_match_the_cpu";
    if !gpu_or_skip(test) {
        return;
    }
    let seed = 1;
    eprintln!("{test}: seed {seed}");
    let tmp = tempfile::tempdir().unwrap();
    let (d, _) = tiny_dataset(tmp.path(), &["00", "08"], "3", seed);
    // Few points: PointNet++ epoch on lavapipe is ~25 s even so.
    for (arch, points) in [("pointnet", "1024"), ("pointnet2", "512")] {
        let mut runs = Vec::new();
        for device in ["cpu", "gpu"] {
            let run = tmp.path().join(format!("{arch}-{device}"));
            run_ok(
                p2net()
                    .args(["train-base", "--arch", arch, "--dataset", s(&d)])
                    .args([
                        "--train",
                        "00",
                        "--val",
                        "08",
                        "--val-stride",
                        "3",
                        "--out",
                        s(&run),
                        "--epochs",
                        "1",
                        "--points",
                        points,
                        "--width",
                        "0.25",
                        "--seed",
                        &seed.to_string(),
                        "--device",
                        device,
                    ]),
            );
            runs.push(run);
        }
        assert_same_loss(
            test,
            &format!("train-base --arch {arch}"),
            &runs[0],
            &runs[1],
        );
        let mut predicted = Vec::new();
        for device in ["cpu", "gpu"] {
            let out = tmp.path().join(format!("scores-{arch}-{device}"));
            run_ok(
                p2net()
                    .args(["predict", "--model", s(&runs[0]), "--dataset", s(&d)])
                    .args(["--sequences", "08", "--out", s(&out), "--device", device]),
            );
            predicted.push(labels(&out, "08"));
        }
        let what = format!("predict --arch {arch}");
        assert_labels_agree(test, &what, &predicted[0], &predicted[1]);
    }
}

/// `p2net bench` of sequence 08 with `run` on `device`, as JSON.
fn bench(data: (&Path, &Path), run: &Path, device: &str) -> std::process::Command {
    let mut cmd = p2net();
    cmd.args(["bench", "--dataset", s(data.0), "--scores", s(data.1)])
        .args(["--sequence", "08", "--frames", "3", "--model", s(run)])
        .args(["--device", device, "--json"]);
    cmd
}

/// Without a device, `refine --device` (and `bench --device`) fail cleanly;
/// with one, a reduced precision there is refused with the reason. A method
/// without a network says it runs on the CPU.
#[test]
fn refine_on_a_device_refuses_reduced_precision() {
    let tmp = tempfile::tempdir().unwrap();
    let (d, sc) = tiny_dataset(tmp.path(), &["00", "08"], "3", 2);
    let run = tmp.path().join("run");
    train_one_epoch(&d, &sc, &run, "512", "direct", "cpu");
    let out = tmp.path().join("x");
    let err = support::run_err(&mut refine((&d, &sc), &run, "00", "bf16", "gpu", &out));
    assert!(
        err.contains("--features p2net-models/gpu")
            || err.contains("mesa-vulkan-drivers")
            || (err.contains("bf16") && err.contains("fp32")),
        "{err}"
    );
    // A method without a network runs on the CPU, saying so; a device the
    // build or machine lacks is an error for it too (demo and ablate pass
    // --device to every method).
    let mut cmd = p2net();
    cmd.args(["refine", "--dataset", s(&d), "--scores", s(&sc)])
        .args(["--sequences", "00", "--method", "temporal-vote"])
        .args(["--device", "gpu", "--out", s(&out)]);
    match adapters() {
        Ok(_) => {
            let (_, stderr) = run_ok(&mut cmd);
            assert!(stderr.contains("runs on the CPU"), "{stderr}");
        }
        Err(_) => {
            let err = support::run_err(&mut cmd);
            assert!(
                err.contains("--features p2net-models/gpu") || err.contains("mesa-vulkan-drivers"),
                "{err}"
            );
        }
    }
    // bench --device too: a device it cannot open is an error naming why
    // (with one, the GPU test above runs it).
    if adapters().is_err() {
        let err = support::run_err(&mut bench((&d, &sc), &run, "gpu"));
        assert!(
            err.contains("--features p2net-models/gpu") || err.contains("mesa-vulkan-drivers"),
            "{err}"
        );
    }
}
