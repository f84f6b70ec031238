//! The numpy reference of the official metric (`evaluate_semantics_ref.py`
//! beside this file), for the tests that compare `p2net eval` with it or
//! check that the official flow accepts what the tool writes.

use std::path::{Path, PathBuf};
use std::process::Command;

fn config_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/semantic-kitti.yaml")
}

/// `{"miou", "acc", "iou": {name: value}}` of the predictions by the numpy
/// reference; None when python3 with numpy and yaml is not installed
/// (allowed only outside CI).
pub fn official_metric(
    dataset: &Path,
    predictions: &Path,
    sequences: &str,
) -> Option<serde_json::Value> {
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/evaluate_semantics_ref.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(dataset)
        .arg(predictions)
        .arg(sequences)
        .arg(config_path())
        .output();
    match out {
        Ok(out) if out.status.success() => Some(serde_json::from_slice(&out.stdout).unwrap()),
        other => {
            let why = match other {
                Ok(o) => String::from_utf8_lossy(&o.stderr).to_string(),
                Err(e) => e.to_string(),
            };
            assert!(
                std::env::var_os("CI").is_none(),
                "the numpy reference must run in CI (python3 -m pip install numpy pyyaml): {why}"
            );
            p2net_testkit::skip(
                p2net_testkit::Group::Tool,
                "the numpy reference evaluator",
                &format!("it does not run here (python3 -m pip install numpy pyyaml): {why}"),
            );
            None
        }
    }
}
