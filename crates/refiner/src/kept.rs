//! The skip rule decided before the features: a point the rule leaves to
//! its own scores needs no feature row, and no spatial or further
//! neighbours either, so those are searched and built for the other points
//! only (`--skip auto`: 40-60 % of a frame's points fewer).

use rayon::prelude::*;

use p2net_infer::SkipRule;
use p2net_temporal::{FeatureLayout, StreamStep, paper_row};

/// Points per rayon task.
const CHUNK: usize = 4096;

/// The points of the step's frame (ascending) that `rule` does not skip,
/// i.e. that the network scores. Decided on the previous-frame nearest
/// neighbours alone (`paper_row`: the very values `SkipRule::skips_row`
/// reads in a whole feature row), so the same points as the rule on the
/// whole matrix.
pub fn network_rows(rule: &SkipRule, step: &StreamStep) -> Vec<u32> {
    let current = &step.current;
    let corr = &step.correspondences;
    let (q, k) = (current.scores.q, corr.slots.len());
    let cols = FeatureLayout::paper(k).columns(q);
    let n = current.len();
    let own = &current.scores.data;
    (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .flat_map_iter(|c| {
            let mut row = vec![0.0f32; cols];
            (c * CHUNK..((c + 1) * CHUNK).min(n))
                .filter(move |&i| {
                    // Most points fail at their own confidence: no row needed.
                    if !rule.may_skip(&own[i * q..(i + 1) * q]) {
                        return true;
                    }
                    paper_row(current, corr, i, &mut row);
                    !rule.skips_row(&row, q, k)
                })
                .map(|i| i as u32)
        })
        .collect()
}
