//! Helpers shared by the subcommands.

use std::path::{Path, PathBuf};

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use p2net_kitti::{Dataset, LabelConfig, Sequence};

/// The label config given with `--config`, or the official SemanticKITTI one
/// built into the binary.
pub fn label_config(path: Option<&Path>) -> Result<LabelConfig> {
    Ok(match path {
        Some(p) => LabelConfig::from_path(p)?,
        None => LabelConfig::semantic_kitti(),
    })
}

/// `--config PATH`, shared by every command that reads labels or scores.
#[derive(clap::Args, Debug, Clone)]
pub struct ConfigArg {
    /// Label configuration in semantic-kitti.yaml format [default: the official one, built in]
    #[arg(long, value_name = "YAML")]
    pub config: Option<PathBuf>,
}

impl ConfigArg {
    pub fn load(&self) -> Result<LabelConfig> {
        label_config(self.config.as_deref())
    }
}

/// `--shard I/N`: this job's part of `--sequences` (job arrays: SLURM,
/// Kubernetes jobs).
#[derive(clap::Args, Debug, Clone)]
pub struct ShardArg {
    /// Take only shard I of N of the sequences (0 <= I < N): those at
    /// positions I, I+N, I+2N, ... of --sequences
    #[arg(long, value_name = "I/N")]
    pub shard: Option<p2net_kitti::Shard>,
}

impl ShardArg {
    /// The sequences of `spec` this job works on (all without `--shard`).
    pub fn sequences(&self, spec: &str) -> Result<Vec<String>> {
        let ids = p2net_kitti::parse_sequence_list(spec)?;
        Ok(match &self.shard {
            Some(s) => s.select(&ids),
            None => ids,
        })
    }
}

/// A progress bar on stderr; indicatif draws nothing when stderr is not a
/// terminal, so logs and pipes stay clean.
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {per_sec} ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// The single sequence named by `--sequence` (a list with one entry).
pub fn one_sequence(ds: &Dataset, spec: &str) -> Result<Sequence> {
    let ids = p2net_kitti::parse_sequence_list(spec)?;
    anyhow::ensure!(ids.len() == 1, "--sequence takes one sequence, got {spec}");
    Ok(ds.sequence(&ids[0])?)
}
