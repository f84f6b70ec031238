//! What the tests share about the tests that cannot run here: the one skip
//! notice, the CPU-tier check and where the real KITTI frames are.
//!
//! A test (or one part of a test) that cannot run calls [`skip`], which
//!
//! - writes `skipped: <test>: <why>` straight to the process's stderr (file
//!   descriptor 2, not the `eprintln!` the test harness captures), so that
//!   whoever runs `cargo test` sees it, and
//! - appends one line, `<group>\t<arch>\t<test>\t<why>`, to the file that
//!   `P2NET_SKIP_LOG` names (`scripts/test` sets it and ends with a summary
//!   of those lines, grouped; `scripts/lib/test-summary`).
//!
//! A test must never return early without it. Under `CI=true` a skip of
//! something the machine has (a CPU tier it runs but a kernel refuses, the
//! real frames that must be present) is a failure instead ([`must_have`]).

use std::io::Write;
use std::path::PathBuf;

use p2net_cpu::CpuTier;

/// Why a test cannot run, as `scripts/test`'s summary groups it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Group {
    /// The CPU lacks a SIMD tier or one of its kernels' features.
    CpuTier,
    /// No GPU adapter, or a build without the `gpu` feature.
    Gpu,
    /// Real data that is not on this machine.
    Data,
    /// A program the test runs is missing (the numpy reference).
    Tool,
}

impl Group {
    /// The name in the skip log and the summary.
    pub fn name(self) -> &'static str {
        match self {
            Group::CpuTier => "cpu-tier",
            Group::Gpu => "gpu",
            Group::Data => "data",
            Group::Tool => "tool",
        }
    }
}

/// Whether this runs in CI (`CI=true`), where a skip of something the
/// machine has is a failure.
pub fn in_ci() -> bool {
    std::env::var("CI").as_deref() == Ok("true")
}

/// Reports that `test` (or a part of it) cannot run here, and why: on the
/// process's stderr (not captured) and in `P2NET_SKIP_LOG` when set.
pub fn skip(group: Group, test: &str, why: &str) {
    let why = why.replace(['\n', '\t'], " ");
    let _ = writeln!(std::io::stderr(), "skipped: {test}: {why}");
    if let Some(log) = std::env::var_os("P2NET_SKIP_LOG") {
        let line = format!(
            "{}\t{}\t{test}\t{why}\n",
            group.name(),
            std::env::consts::ARCH
        );
        // One write of one short line to a file opened for appending: the
        // lines of tests running in parallel do not interleave.
        let written = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .and_then(|mut f| f.write_all(line.as_bytes()));
        if let Err(e) = written {
            panic!("P2NET_SKIP_LOG {}: {e}", PathBuf::from(log).display());
        }
    }
}

/// [`skip`] for something this machine has but the test cannot use: a
/// failure (a panic naming `test` and `why`) under `CI=true`.
pub fn must_have(group: Group, test: &str, why: &str) {
    assert!(!in_ci(), "{test}: in CI this must run here, but: {why}");
    skip(group, test, why);
}

/// For tests of one tier: `Some(tier)` where this CPU runs it; otherwise
/// `None`, after [`skip`] with `this CPU has no <tier> tier (needs ...;
/// has: ...)`.
pub fn tier_or_skip(tier: CpuTier, test: &str) -> Option<CpuTier> {
    if tier.supported() {
        return Some(tier);
    }
    skip(
        Group::CpuTier,
        test,
        &format!(
            "this CPU has no {tier} tier (needs {}; has: {})",
            tier.needs(),
            p2net_cpu::features().names().join(" ")
        ),
    );
    None
}

/// The folder beside the repository that holds the real data:
/// `../shared/realdata` (every crate is `crates/NAME`, so `../../..` from
/// its manifest is the folder that holds the repository). KITTI is CC
/// BY-NC-SA: the tests read it in place and never copy it into the
/// repository.
fn realdata() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/realdata")
}

/// `dir` when `present`, else `None` after [`skip`] (group `data`); in CI
/// (`CI=true`) an absent folder is a failure, so that the real-frame tests
/// cannot go missing unnoticed.
fn data_or_skip(test: &str, dir: PathBuf, present: bool) -> Option<PathBuf> {
    if present {
        return Some(dir);
    }
    assert!(
        !in_ci(),
        "{test}: the real data must be present in CI: {} is missing",
        dir.display()
    );
    skip(Group::Data, test, &format!("{} is not here", dir.display()));
    None
}

/// The real KITTI frames' dataset root (`realdata/mini-kitti`: 10
/// labelled scans of sequences 00 and 01 in SemanticKITTI layout), or
/// `None` after reporting the skip where it is absent (a user's clone).
pub fn mini_kitti(test: &str) -> Option<PathBuf> {
    let root = realdata().join("mini-kitti");
    let present = root.join("sequences").is_dir();
    data_or_skip(test, root, present)
}

/// The real frames and 3D-MiniNet-tiny's folder beside them (its
/// `scores/` and its own kNN labels `knn/`), or `None` after reporting the
/// skip.
pub fn mini_kitti_and_mininet(test: &str) -> Option<(PathBuf, PathBuf)> {
    let kitti = mini_kitti(test)?;
    let mininet = realdata().join("3d-mininet-tiny");
    let present =
        mininet.join("knn/sequences").is_dir() && mininet.join("scores/sequences").is_dir();
    data_or_skip(test, mininet, present).map(|m| (kitti, m))
}
