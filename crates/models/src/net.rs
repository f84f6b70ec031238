use burn::module::{Module, Param};
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use p2net_infer::{
    BATCH_NORM_EPSILON, FoldedNet, Head, NetConfig, Result, ScoreHead, TrainedLayer, TrainedNorm,
    fold_layers,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::layers::norm_train;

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

    /// The eval form ([`fold_layers`]: every BatchNorm, with its running
    /// statistics, folded into the Linear before it) with the head of
    /// `config`, on the host.
    pub fn fold(&self, config: &NetConfig) -> FoldedNet {
        let net = self.valid();
        let last = net.layers.len() - 1;
        let layers = net
            .layers
            .iter()
            .enumerate()
            .map(|(i, layer)| {
                let [d_in, d_out] = layer.weight.val().dims();
                TrainedLayer {
                    d_in,
                    d_out,
                    weight: host(layer.weight.val()),
                    bias: match &layer.bias {
                        Some(b) => host(b.val()),
                        None => vec![0.0; d_out],
                    },
                    norm: (i < last).then(|| {
                        let bn = &net.norms[i];
                        debug_assert_eq!(bn.epsilon, BATCH_NORM_EPSILON);
                        TrainedNorm {
                            gamma: host(bn.gamma.val()),
                            beta: host(bn.beta.val()),
                            running_mean: host(bn.running_mean.value()),
                            running_var: host(bn.running_var.value()),
                            epsilon: bn.epsilon,
                        }
                    }),
                }
            })
            .collect();
        FoldedNet::new(fold_layers(layers)).with_head(config.score_head())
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
