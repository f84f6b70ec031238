use burn::module::{Module, Param};
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use p2net_temporal::FeatureLayout;

use crate::engine::rundir::NetShape;
use crate::error::{ModelError, Result};
use crate::head::ScoreHead;
use crate::infer::{FoldedLayer, FoldedNet};
use crate::layers::norm_train;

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

    /// Whether the head pools score groups (trains on the CPU only).
    pub fn pools(self) -> bool {
        matches!(self, Head::Pool | Head::PoolResidual)
    }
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

/// The trainable P²Net: `layers[i]` is followed by `norms[i]` and a ReLU for
/// every layer but the last. Parameter names in the safetensors files are
/// `layers.{i}.weight` (`[in, out]`), `layers.{i}.bias`, `norms.{i}.gamma`,
/// `norms.{i}.beta`, `norms.{i}.running_mean`, `norms.{i}.running_var`.
#[derive(Module, Debug)]
pub struct P2Net {
    pub layers: Vec<Linear>,
    pub norms: Vec<BatchNorm>,
}

impl P2Net {
    /// A freshly initialised network: Linear weights and biases drawn from
    /// `U(-k, k)`, `k = 1 / sqrt(d_in)` (burn's and PyTorch's default), from
    /// a ChaCha8 stream seeded with `seed` (independent of burn's global
    /// RNG, so the same seed gives the same network in any thread).
    pub fn new(config: &NetConfig, device: &Device, seed: u64) -> Result<P2Net> {
        config.validate()?;
        let widths = config.widths();
        let n_layers = widths.len() - 1;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let layers = (0..n_layers)
            .map(|i| {
                let (d_in, d_out) = (widths[i], widths[i + 1]);
                let k = 1.0 / (d_in as f32).sqrt();
                let mut draw = |len: usize| -> Vec<f32> {
                    (0..len).map(|_| rng.random_range(-k..k)).collect()
                };
                let w = draw(d_in * d_out);
                let b = draw(d_out);
                // A residual or pool head starts as the identity on the
                // scores (the draws above still happen, so the hidden
                // layers are those of the same seed's direct network).
                let (w, b) = if i + 1 == n_layers && config.head != Head::Direct {
                    (vec![0.0; w.len()], vec![0.0; b.len()])
                } else {
                    (w, b)
                };
                let mut linear = LinearConfig::new(d_in, d_out).init(device);
                linear.weight = Param::from_tensor(Tensor::from_data(
                    TensorData::new(w, [d_in, d_out]),
                    device,
                ));
                linear.bias = Some(Param::from_tensor(Tensor::from_data(
                    TensorData::new(b, [d_out]),
                    device,
                )));
                linear
            })
            .collect();
        let norms = (0..n_layers - 1)
            .map(|i| BatchNormConfig::new(widths[i + 1]).init(device))
            .collect();
        Ok(P2Net { layers, norms })
    }

    /// Logits `[n, q]` for features `[n, F]`. BatchNorm uses batch
    /// statistics on an autodiff device (training; taken as matrix
    /// products, [`crate::layers`]) and the running ones otherwise. (On the
    /// CPU training does not come here but to the hand-written step.)
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        let mut x = x;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                let bn = &self.norms[i];
                x = relu(if x.device().is_autodiff() {
                    norm_train(bn, x)
                } else {
                    bn.forward(x)
                });
            }
        }
        x
    }

    /// The eval form: every BatchNorm (with its running statistics) folded
    /// into the Linear before it, on `device` (a plain, non-autodiff device
    /// is best; an autodiff one is replaced by its inner device), with the
    /// head of `config`.
    pub fn fold(&self, config: &NetConfig, device: &Device) -> FoldedNet {
        let net = self.valid();
        let last = net.layers.len() - 1;
        let mut folded = Vec::with_capacity(net.layers.len());
        for (i, layer) in net.layers.iter().enumerate() {
            let w = host(layer.weight.val());
            let [d_in, d_out] = layer.weight.val().dims();
            let b = match &layer.bias {
                Some(b) => host(b.val()),
                None => vec![0.0; d_out],
            };
            let (mut w, mut b): (Vec<f64>, Vec<f64>) = (
                w.iter().map(|&v| v as f64).collect(),
                b.iter().map(|&v| v as f64).collect(),
            );
            if i < last {
                let bn = &net.norms[i];
                let gamma = host(bn.gamma.val());
                let beta = host(bn.beta.val());
                let mean = host(bn.running_mean.value());
                let var = host(bn.running_var.value());
                for j in 0..d_out {
                    let s = gamma[j] as f64 / (var[j] as f64 + bn.epsilon).sqrt();
                    for r in 0..d_in {
                        w[r * d_out + j] *= s;
                    }
                    b[j] = (b[j] - mean[j] as f64) * s + beta[j] as f64;
                }
            }
            folded.push(FoldedLayer {
                d_in,
                d_out,
                weight: w.iter().map(|&v| v as f32).collect(),
                bias: b.iter().map(|&v| v as f32).collect(),
            });
        }
        FoldedNet::new(folded, device).with_head(config.score_head())
    }
}

impl P2Net {
    /// The network with a [`Head::PoolResidual`]'s correction (the last
    /// layer's outputs after the pool weights) multiplied by `weight`: the
    /// logits become the pool's plus `weight` times the correction. Other
    /// heads: unchanged.
    pub fn with_correction_weight(&self, config: &NetConfig, weight: f32) -> P2Net {
        let mut net = self.clone();
        let ScoreHead::Pool {
            columns,
            correction: true,
            ..
        } = config.score_head()
        else {
            return net;
        };
        let from = columns.len();
        let last = net.layers.last_mut().expect("a last layer");
        let weights = last.weight.val();
        let device = weights.device();
        let [d_in, d_out] = weights.dims();
        let mut w = host(weights);
        for row in w.chunks_exact_mut(d_out) {
            row[from..].iter_mut().for_each(|v| *v *= weight);
        }
        last.weight = Param::from_tensor(Tensor::from_data(
            TensorData::new(w, [d_in, d_out]),
            &device,
        ));
        if let Some(bias) = &last.bias {
            let mut b = host(bias.val());
            b[from..].iter_mut().for_each(|v| *v *= weight);
            last.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(b, [d_out]),
                &device,
            )));
        }
        net
    }
}

pub(crate) fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float tensor data")
}
