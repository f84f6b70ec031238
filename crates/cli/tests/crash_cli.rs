//! Crash safety: `p2net simulate`, `predict`, `train` and `refine` killed
//! with SIGKILL at seeded random moments leave only whole, valid files
//! (atomic writes; a leftover hidden `.NAME.PID.tmp` is never an output),
//! and a rerun (`--resume` for training) finishes with outputs equal to an
//! uninterrupted run's, bit for bit. Tiny simulated data (16 beams) keeps
//! it quick.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use p2net_kitti::{
    parse_safetensors_header, read_calib, read_labels, read_matrix, read_poses, read_scan,
    read_times,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SEED: u64 = 15;

/// Output files by path relative to the output root.
type Files = BTreeMap<PathBuf, Vec<u8>>;
const KILLS: usize = 5;

fn p2net(args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_p2net"));
    cmd.args(args);
    cmd
}

fn run_ok(mut cmd: Command) {
    let out = cmd.output().expect("run p2net");
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn is_temp(p: &Path) -> bool {
    let name = p.file_name().unwrap().to_string_lossy();
    name.starts_with('.') && name.ends_with(".tmp")
}

/// Every output file under `dir` (relative path -> bytes), temporary files
/// left out.
fn tree(dir: &Path) -> Files {
    fn walk(root: &Path, dir: &Path, out: &mut Files) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else if !is_temp(&p) {
                let rel = p.strip_prefix(root).unwrap().to_path_buf();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// A file a killed run left behind must be whole: it parses as what its
/// name says it is.
fn assert_whole(path: &Path) {
    let name = path.file_name().unwrap().to_string_lossy().to_string();
    let ok = match path.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "bin" => read_scan(path).map(|_| ()).map_err(|e| e.to_string()),
        "label" => read_labels(path, None)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "npy" => read_matrix(path, None, None)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "safetensors" => parse_safetensors_header(path, &std::fs::read(path).unwrap())
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "json" => serde_json::from_slice::<serde_json::Value>(&std::fs::read(path).unwrap())
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "csv" => {
            let text = std::fs::read_to_string(path).unwrap();
            let fields = text.lines().next().map_or(0, |l| l.split(',').count());
            if text.ends_with('\n') && text.lines().all(|l| l.split(',').count() == fields) {
                Ok(())
            } else {
                Err(format!("torn csv: {text:?}"))
            }
        }
        "txt" => match name.as_str() {
            "poses.txt" => read_poses(path).map(|_| ()).map_err(|e| e.to_string()),
            "calib.txt" => read_calib(path).map(|_| ()).map_err(|e| e.to_string()),
            "times.txt" => read_times(path).map(|_| ()).map_err(|e| e.to_string()),
            _ => Ok(()),
        },
        // burn's own training-state records: written atomically like the
        // rest, read back by the resume below.
        _ => Ok(()),
    };
    if let Err(e) = ok {
        panic!("{} is not whole after a kill: {e}", path.display());
    }
}

/// Starts `cmd`, kills it with SIGKILL after `delay`, reaps it.
fn kill_after(mut cmd: Command, delay: Duration) -> bool {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while start.elapsed() < delay {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    true
}

struct Case<'a> {
    name: &'a str,
    /// The command writing into the given output.
    command: &'a dyn Fn(&Path) -> Command,
    /// The rerun after a kill (the same command, or `--resume`).
    rerun: &'a dyn Fn(&Path) -> Command,
    /// Outputs compared after the rerun (training state and timings are
    /// not outputs); `None` compares every file.
    compare: Option<&'a dyn Fn(&Files) -> Files>,
    /// Files present after a kill must already equal the reference's
    /// (true where every file is written once, with its final content).
    final_when_written: bool,
}

fn check(case: &Case, work: &Path, rng: &mut ChaCha8Rng) -> PathBuf {
    let reference = work.join(format!("{}-ref", case.name));
    let start = Instant::now();
    run_ok((case.command)(&reference));
    let took = start.elapsed();
    let want = tree(&reference);
    assert!(!want.is_empty());
    let select = |t: &Files| match case.compare {
        Some(f) => f(t),
        None => t.clone(),
    };
    for k in 0..KILLS {
        let out = work.join(format!("{}-kill{k}", case.name));
        let delay = took.mul_f64(rng.random_range(0.05..0.95));
        let killed = kill_after((case.command)(&out), delay);
        println!(
            "{}: killed after {delay:?} of {took:?} (finished first: {})",
            case.name, !killed
        );
        for (rel, bytes) in tree(&out) {
            assert_whole(&out.join(&rel));
            if case.final_when_written {
                assert_eq!(
                    Some(&bytes),
                    want.get(&rel),
                    "{}: {} differs from the uninterrupted run's",
                    case.name,
                    rel.display()
                );
            }
        }
        run_ok((case.rerun)(&out));
        let got = select(&tree(&out));
        let expected = select(&want);
        assert_eq!(
            got.keys().collect::<Vec<_>>(),
            expected.keys().collect::<Vec<_>>(),
            "{}: other files after the rerun",
            case.name
        );
        for (rel, bytes) in &expected {
            assert!(
                got[rel] == *bytes,
                "{}: {} after kill + rerun differs from the uninterrupted run's",
                case.name,
                rel.display()
            );
        }
    }
    reference
}

#[test]
fn sigkill_leaves_whole_files_and_a_rerun_finishes_the_same() {
    println!("seed {SEED}, {KILLS} kills per command");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let tmp = tempfile::tempdir().unwrap();
    let work = tmp.path();

    let simulate = |out: &Path| {
        p2net(&[
            "simulate",
            "--out",
            s(out),
            "--sequences",
            "00,01",
            "--frames",
            "6",
            "--beams",
            "16",
            "--azimuth-steps",
            "256",
            "--seed",
            "4",
        ])
    };
    let data = check(
        &Case {
            name: "simulate",
            command: &simulate,
            rerun: &simulate,
            compare: None,
            final_when_written: true,
        },
        work,
        &mut rng,
    );

    let base = work.join("pointnet");
    run_ok(p2net(&[
        "train-base",
        "--arch",
        "pointnet",
        "--dataset",
        s(&data),
        "--train",
        "00",
        "--val",
        "01",
        "--out",
        s(&base),
        "--points",
        "1024",
        "--epochs",
        "1",
        "--width",
        "0.25",
    ]));
    let predict = |out: &Path| {
        p2net(&[
            "predict",
            "--model",
            s(&base),
            "--dataset",
            s(&data),
            "--sequences",
            "00,01",
            "--out",
            s(out),
        ])
    };
    let scores = check(
        &Case {
            name: "predict",
            command: &predict,
            rerun: &predict,
            compare: None,
            final_when_written: true,
        },
        work,
        &mut rng,
    );

    let train_args = |out: &Path| {
        vec![
            "train".to_string(),
            "--dataset".into(),
            s(&data).into(),
            "--scores".into(),
            s(&scores).into(),
            "--train".into(),
            "00".into(),
            "--val".into(),
            "01".into(),
            "--out".into(),
            s(out).into(),
            "--epochs".into(),
            "4".into(),
            "--points".into(),
            "1500".into(),
            "--hidden".into(),
            "32,32".into(),
            "--seed".into(),
            "2".into(),
        ]
    };
    let train = |out: &Path| {
        let a = train_args(out);
        p2net(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    // Killed before it wrote config.json there is no run to resume.
    let resume = |out: &Path| {
        let mut cmd = train(out);
        if out.join("config.json").is_file() {
            cmd.arg("--resume");
        }
        cmd
    };
    let outputs = |t: &Files| {
        t.iter()
            .filter(|(rel, _)| rel.extension().is_none_or(|e| e != "bpk"))
            .map(|(rel, bytes)| {
                // metrics.csv: the columns that do not measure time (epoch,
                // loss, lr, val_miou; then seconds, points/s, matmul fraction).
                let bytes = if rel.ends_with("metrics.csv") {
                    String::from_utf8_lossy(bytes)
                        .lines()
                        .map(|l| l.split(',').take(4).collect::<Vec<_>>().join(",") + "\n")
                        .collect::<String>()
                        .into_bytes()
                } else {
                    bytes.clone()
                };
                (rel.clone(), bytes)
            })
            .collect()
    };
    let run = check(
        &Case {
            name: "train",
            command: &train,
            rerun: &resume,
            compare: Some(&outputs),
            final_when_written: false,
        },
        work,
        &mut rng,
    );

    let refine = |out: &Path| {
        p2net(&[
            "refine",
            "--model",
            s(&run),
            "--dataset",
            s(&data),
            "--scores",
            s(&scores),
            "--sequences",
            "00,01",
            "--out",
            s(out),
            "--write-scores",
        ])
    };
    check(
        &Case {
            name: "refine",
            command: &refine,
            rerun: &refine,
            compare: None,
            final_when_written: true,
        },
        work,
        &mut rng,
    );
}
