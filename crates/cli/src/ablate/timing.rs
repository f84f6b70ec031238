//! The time per frame of every row of the ablation, all in one sitting
//! ([`super::TIMING`]).

use anyhow::{Context, Result};
use p2net_kitti::{Dataset, LabelConfig, parse_sequence_list};
use p2net_models::{InferenceOptions, Which, load_inference};
use p2net_temporal::bench::{BenchOptions, BenchReport, Stage, bench_sequence, median};
use p2net_temporal::{
    DEFAULT_PREV, FeatureLayout, Features, KnnVote, RangenetKnn, RangenetKnnStream, StreamStep,
    knn_vote, rangenet_knn,
};

use super::{Args, Paths, Variant};
use crate::common::one_sequence;
use p2net_refiner::bench::{P2netStage, refine_total};

/// A baseline on each frame's correspondences.
struct VoteStage {
    method: &'static str,
    knn: KnnVote,
    /// rangenet-knn-temporal's previous frames.
    rangenet: RangenetKnnStream,
}

impl Stage for VoteStage {
    fn name(&self) -> &str {
        "vote"
    }
    fn run(
        &mut self,
        step: &StreamStep,
        _features: &Features,
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        let f = &step.current;
        match self.method {
            "temporal-vote" => {
                std::hint::black_box(
                    step.temporal_vote(p2net_refiner::RefinerOptions::default().max_dist),
                );
            }
            "rangenet-knn" => {
                std::hint::black_box(rangenet_knn(
                    &f.scan.xyz,
                    &f.scores,
                    self.rangenet.params(),
                )?);
            }
            "rangenet-knn-temporal" => {
                std::hint::black_box(self.rangenet.push(
                    f.world_from_velo,
                    &f.scan.xyz,
                    &f.scores,
                )?);
            }
            _ => {
                std::hint::black_box(knn_vote(f, &self.knn));
            }
        }
        Ok(())
    }
}

/// The median over frames of a per-frame sum of stages.
fn median_sum(r: &BenchReport, stages: &[&str], with_build: bool) -> Result<f64> {
    let at: Vec<usize> = stages
        .iter()
        .map(|s| {
            r.stages
                .iter()
                .position(|x| x == s)
                .with_context(|| format!("internal: no stage {s}"))
        })
        .collect::<Result<_>>()?;
    let per_frame: Vec<f64> = r
        .per_frame
        .iter()
        .map(|t| {
            at.iter().map(|&i| t.ms[i]).sum::<f64>() + if with_build { t.nn_build_ms } else { 0.0 }
        })
        .collect();
    Ok(median(&per_frame))
}

/// ms per frame and parameters of a row ([`TIMING`]), and its feature.
pub(super) fn time_row(
    args: &Args,
    p: &Paths,
    config: &LabelConfig,
    v: &Variant,
    poses: Option<&str>,
) -> Result<(f64, u64, Option<FeatureLayout>)> {
    let q = config.num_classes();
    let ds = Dataset::open(&args.dataset)?;
    let ds = match poses.map(std::path::PathBuf::from) {
        Some(p) if p.is_dir() => ds.with_poses(p2net_kitti::PosesAt::Dir(p)),
        Some(p) => ds.with_poses(p2net_kitti::PosesAt::File(p)),
        None => ds,
    };
    let scores = Dataset::open(&args.scores)?;
    let test = parse_sequence_list(&args.test)?;
    let seq = one_sequence(&ds, &test[0])?;
    let poses = seq.poses()?;
    let opts = |layout| BenchOptions {
        q,
        layout,
        max_frames: Some(args.bench_frames),
    };
    let vote = |method| -> Result<Box<dyn Stage>> {
        Ok(Box::new(VoteStage {
            method,
            knn: KnnVote::default(),
            rangenet: RangenetKnnStream::new(RangenetKnn::default(), DEFAULT_PREV)?,
        }))
    };
    Ok(match v {
        Variant::Baseline("none") => (0.0, 0, None),
        Variant::Baseline(m) => {
            let layout = FeatureLayout::paper(if *m == "temporal-vote" {
                DEFAULT_PREV
            } else {
                1
            });
            let r = bench_sequence(
                &seq,
                &poses,
                Some(&scores),
                opts(layout),
                &mut [vote(m)?],
                |_| {},
            )?;
            let ms = match *m {
                "temporal-vote" => median_sum(&r, &["align", "nn", "vote"], false)?,
                // The range image needs no kd-tree.
                "rangenet-knn" | "rangenet-knn-temporal" => median_sum(&r, &["vote"], false)?,
                _ => median_sum(&r, &["vote"], true)?,
            };
            (ms, 0, None)
        }
        Variant::P2net { name, .. } => {
            let (rc, net) = load_inference(
                &p.run(name),
                Which::Best,
                q,
                &config.fingerprint(),
                &InferenceOptions::default(),
            )?;
            let stage: Box<dyn Stage> =
                Box::new(P2netStage::reference(net, config, Default::default()));
            let r = bench_sequence(
                &seq,
                &poses,
                Some(&scores),
                opts(rc.net.layout()),
                &mut [stage],
                |_| {},
            )?;
            let ms = refine_total(&r, "p2net", false).context("internal: no p2net stage")?;
            (ms, rc.net.parameters(), Some(rc.net.layout()))
        }
    })
}
