//! The shape of a P²Net as `config.json` records it ([`NetConfig`], its
//! [`Head`]).

use serde::{Deserialize, Serialize};

use p2net_temporal::FeatureLayout;

use crate::error::{ModelError, Result};
use crate::head::ScoreHead;
use crate::shape::NetShape;

/// The shape of a P²Net: number of classes `q`, number of previous frames
/// `k`, the hidden widths (the paper's `128, 1024, 512, 256, 128` by
/// default), and the feature variant: `neighbours` nearest points per
/// previous frame (1, the paper) and `spatial` nearest other points of the
/// current frame (0, the paper); see [`FeatureLayout`]. The input width is
/// `(k * neighbours + spatial) * (q + 5) + q + 1` (`k * (q + 5) + q + 1` for
/// the paper). The two variant fields are left out of `config.json` when
/// they have the paper's values, so a paper run's config is what it was
/// before they existed, and such a config reads as the paper's feature.
/// `head` likewise: absent means the paper's direct output.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetConfig {
    pub q: usize,
    pub k: usize,
    pub hidden: Vec<usize>,
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub neighbours: usize,
    #[serde(default, skip_serializing_if = "is_zero")]
    pub spatial: usize,
    #[serde(default, skip_serializing_if = "Head::is_direct")]
    pub head: Head,
}

/// What the network's last layer gives.
///
/// A strong segmenter's scores are mostly right; a network that has to
/// rebuild them from scratch (the paper's `Direct` head) learns on the
/// frames it is trained on, where the segmenter is confident and right, to
/// copy them, and then overrides right scores on new frames. The
/// `Residual` head adds the network's output to the point's own
/// log-probabilities, `logits = ln(max(c_t, PRIOR_FLOOR)) + f(x)`, with
/// the last layer initialised to zero: an untrained network returns the
/// segmenter's scores exactly, and training learns a correction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Head {
    /// The paper's: the logits are the last layer's output.
    #[default]
    Direct,
    /// The last layer's output plus the log of the point's own scores.
    Residual,
    /// The last layer gives one weight per score group of the feature
    /// (each neighbour's and the point's own), the logits are the
    /// weighted sum of their logs ([`ScoreHead::Pool`]); zero weights at
    /// the start: the point's own scores.
    Pool,
    /// The pool plus a per-class correction (`q` more outputs added to
    /// the pooled logits, [`ScoreHead::Pool`] with `correction`), zero at
    /// the start. Behind a weak segmenter the correction learns its
    /// systematic confusions, which the pool cannot; behind a strong one,
    /// trained on frames unlike the test's, it learns their class
    /// frequencies and costs the classes rare there. So training weighs it
    /// by the one of [`Head::CORRECTION_WEIGHTS`] that does best on the
    /// validation sequences (0 without validation: nothing shows that it
    /// carries over), folded into the saved weights.
    PoolResidual,
}

impl Head {
    fn is_direct(&self) -> bool {
        *self == Head::Direct
    }

    pub fn name(self) -> &'static str {
        match self {
            Head::Direct => "direct",
            Head::Residual => "residual",
            Head::Pool => "pool",
            Head::PoolResidual => "pool-residual",
        }
    }

    /// The weights of a [`Head::PoolResidual`]'s correction tried on the
    /// validation sequences after every epoch, smallest first (a tie keeps
    /// the smaller).
    pub const CORRECTION_WEIGHTS: [f32; 3] = [0.0, 0.5, 1.0];
}

fn one() -> usize {
    1
}
fn is_one(v: &usize) -> bool {
    *v == 1
}
fn is_zero(v: &usize) -> bool {
    *v == 0
}

impl NetConfig {
    /// The paper's hidden widths.
    pub const PAPER_HIDDEN: [usize; 5] = [128, 1024, 512, 256, 128];

    /// The paper's network for `q` classes and `k` previous frames.
    pub fn paper(q: usize, k: usize) -> NetConfig {
        NetConfig {
            q,
            k,
            hidden: Self::PAPER_HIDDEN.to_vec(),
            neighbours: 1,
            spatial: 0,
            head: Head::Direct,
        }
    }

    /// The head at run time: where in the feature its scores are.
    pub fn score_head(&self) -> ScoreHead {
        let layout = self.layout();
        // c_t: after the K previous frames' nearest blocks and r_t (the
        // same in every layout, whose extra blocks come after).
        let own_column = layout.own_block(self.q) + 1;
        match self.head {
            Head::Direct => ScoreHead::Direct,
            Head::Residual => ScoreHead::Residual { column: own_column },
            Head::Pool | Head::PoolResidual => {
                let columns = layout.score_columns(self.q);
                let own = columns
                    .iter()
                    .position(|&c| c == own_column)
                    .expect("the own scores are a score group");
                ScoreHead::Pool {
                    columns,
                    own,
                    q: self.q,
                    correction: self.head == Head::PoolResidual,
                }
            }
        }
    }

    /// The feature the network takes.
    pub fn layout(&self) -> FeatureLayout {
        FeatureLayout {
            prev: self.k,
            neighbours: self.neighbours,
            spatial: self.spatial,
        }
    }

    /// `F`, the columns of [`NetConfig::layout`] (71 for the paper's q = 20,
    /// k = 2).
    pub fn input_dim(&self) -> usize {
        self.layout().columns(self.q)
    }

    /// All layer widths, input first, output (`q`) last.
    pub fn widths(&self) -> Vec<usize> {
        let mut w = vec![self.input_dim()];
        w.extend(&self.hidden);
        w.push(self.score_head().output_width(self.q));
        w
    }

    /// Multiply-adds per point of one forward pass (830,848 for the paper's
    /// network with q = 20, k = 2).
    pub fn macs_per_point(&self) -> u64 {
        self.widths().windows(2).map(|w| (w[0] * w[1]) as u64).sum()
    }

    /// Trainable parameters: every Linear's weights and biases and every
    /// BatchNorm's scale and shift (its running statistics are not trained).
    pub fn parameters(&self) -> u64 {
        let w = self.widths();
        let linear: u64 = w.windows(2).map(|p| (p[0] * p[1] + p[1]) as u64).sum();
        let norms: u64 = self.hidden.iter().map(|&h| 2 * h as u64).sum();
        linear + norms
    }

    pub fn validate(&self) -> Result<()> {
        if self.q < 2 {
            return Err(ModelError::Input(format!(
                "q = {} classes; P²Net needs at least 2",
                self.q
            )));
        }
        self.layout()
            .validate()
            .map_err(|e| ModelError::Input(e.to_string()))?;
        if self.hidden.contains(&0) {
            return Err(ModelError::Input(format!(
                "hidden widths {:?} contain 0",
                self.hidden
            )));
        }
        Ok(())
    }
}

impl NetShape for NetConfig {
    const COMMAND: &'static str = "train";
    fn q(&self) -> usize {
        self.q
    }
    fn check(&self) -> Result<()> {
        self.validate()
    }
    fn macs_per_point(&self) -> Option<u64> {
        Some(NetConfig::macs_per_point(self))
    }
    fn initial_is_baseline(&self) -> bool {
        self.head != Head::Direct
    }
}
