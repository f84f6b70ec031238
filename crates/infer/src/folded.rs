//! [`FoldedNet`]: P²Net in eval form on the host (BatchNorm folded into
//! the Linear before it), and [`fold_layers`], the one folding of trained
//! layers that every loader calls.

use crate::error::{ModelError, Result};
use crate::head::ScoreHead;

/// Sees each layer's activations of a row block (layer index, values).
type Observer<'a> = &'a mut dyn FnMut(usize, &[f32]);

/// BatchNorm's epsilon as burn's `BatchNormConfig` sets it by default (the
/// trained runs' normalisation; folding must use the same).
pub const BATCH_NORM_EPSILON: f64 = 1e-5;

/// One trained layer as its weights file holds it: a Linear (`weight`
/// row-major `[d_in, d_out]`, `bias`) and, for every layer but the last,
/// the BatchNorm after it.
#[derive(Clone, Debug)]
pub struct TrainedLayer {
    pub d_in: usize,
    pub d_out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub norm: Option<TrainedNorm>,
}

/// A BatchNorm's parameters and running statistics (`d_out` each).
#[derive(Clone, Debug)]
pub struct TrainedNorm {
    pub gamma: Vec<f32>,
    pub beta: Vec<f32>,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
    pub epsilon: f64,
}

/// Every BatchNorm folded into the Linear before it, in float64, rounded to
/// float32 once: `w' = w s`, `b' = (b - mean) s + beta`, `s = gamma /
/// sqrt(var + eps)`.
pub fn fold_layers(layers: Vec<TrainedLayer>) -> Vec<FoldedLayer> {
    layers
        .into_iter()
        .map(|l| {
            let (d_in, d_out) = (l.d_in, l.d_out);
            let mut w: Vec<f64> = l.weight.iter().map(|&v| v as f64).collect();
            let mut b: Vec<f64> = l.bias.iter().map(|&v| v as f64).collect();
            if let Some(bn) = &l.norm {
                for j in 0..d_out {
                    let s = bn.gamma[j] as f64 / (bn.running_var[j] as f64 + bn.epsilon).sqrt();
                    for r in 0..d_in {
                        w[r * d_out + j] *= s;
                    }
                    b[j] = (b[j] - bn.running_mean[j] as f64) * s + bn.beta[j] as f64;
                }
            }
            FoldedLayer {
                d_in,
                d_out,
                weight: w.iter().map(|&v| v as f32).collect(),
                bias: b.iter().map(|&v| v as f32).collect(),
            }
        })
        .collect()
}

/// One folded layer: `y = x W + b`, `W` row-major `[d_in, d_out]`.
#[derive(Clone, Debug)]
pub struct FoldedLayer {
    pub d_in: usize,
    pub d_out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl FoldedLayer {
    /// `dst = input W + b` for `rows` rows (row-major), one single-threaded
    /// gemm into `dst` pre-filled with the bias.
    ///
    /// # Panics
    /// When `input` holds fewer than `rows x d_in` or `dst` other than
    /// `rows x d_out` values.
    pub(crate) fn affine_into(&self, input: &[f32], rows: usize, dst: &mut [f32]) {
        assert!(input.len() >= rows * self.d_in && dst.len() == rows * self.d_out);
        for row in dst.chunks_exact_mut(self.d_out) {
            row.copy_from_slice(&self.bias);
        }
        // SAFETY: dst is rows x d_out, input at least rows x d_in (asserted),
        // weight d_in x d_out, all row-major; dst and input are distinct
        // (one is borrowed mutably).
        unsafe {
            gemm::gemm(
                rows,
                self.d_out,
                self.d_in,
                dst.as_mut_ptr(),
                1,
                self.d_out as isize,
                true,
                input.as_ptr(),
                1,
                self.d_in as isize,
                self.weight.as_ptr(),
                1,
                self.d_out as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    }
}

/// Whether a `--device` name is the host's: `cpu`, or burn's name for it,
/// `flex` (every other name is a device the network's layers can go to).
pub fn is_host_device(name: &str) -> bool {
    matches!(name, "cpu" | "flex")
}

/// A folded network's layers run on another device (a GPU through burn,
/// `p2net_models::DeviceNet`): the last layer's outputs (before the head),
/// row-major `n x output_width`, of the `n x cols` feature matrix. The
/// head and the softmax stay on the host ([`FoldedNet::proba_from_outputs`]).
pub trait OffloadedNet: Send + Sync + std::fmt::Debug {
    fn forward(&self, features: &[f32], n: usize, cols: usize) -> Result<Vec<f32>>;
    /// Where it runs, for the user: e.g. `wgpu (llvmpipe (LLVM 15.0.6, 256 bits))`.
    fn device_name(&self) -> String;
}

/// P²Net in eval form: BatchNorm folded into the preceding Linear, so a
/// forward pass is `Linear, ReLU, ..., Linear` with no normalisation: row
/// blocks of [`FoldedNet::HOST_BLOCK_ROWS`] spread over the rayon threads,
/// each block taken through all layers while it stays in L2, one
/// single-threaded gemm per layer into a buffer pre-filled with the bias,
/// ReLU in place.
#[derive(Clone, Debug)]
pub struct FoldedNet {
    host: Vec<FoldedLayer>,
    /// How the last layer's output becomes logits (the paper's direct
    /// output, a residual or a pool head).
    head: ScoreHead,
}

impl FoldedNet {
    /// Rows per block of the host path: every layer of a block runs while
    /// the block's activations stay in the core's L2 cache.
    pub const HOST_BLOCK_ROWS: usize = 256;

    pub fn new(layers: Vec<FoldedLayer>) -> FoldedNet {
        FoldedNet {
            host: layers,
            head: ScoreHead::Direct,
        }
    }

    /// The network with `head` on its last layer (see [`ScoreHead`]).
    pub fn with_head(mut self, head: ScoreHead) -> FoldedNet {
        self.head = head;
        self
    }

    /// See [`FoldedNet::with_head`].
    pub fn head(&self) -> &ScoreHead {
        &self.head
    }

    /// The width of the last layer's output (q, or a pool's weights).
    pub fn output_width(&self) -> usize {
        self.host.last().expect("at least one layer").d_out
    }

    pub fn layers(&self) -> &[FoldedLayer] {
        &self.host
    }

    /// Input width F.
    pub fn input_dim(&self) -> usize {
        self.host[0].d_in
    }

    /// The number of classes q of the logits.
    pub fn num_classes(&self) -> usize {
        self.head.num_classes(self.output_width())
    }

    fn check(&self, features: &[f32], n: usize, cols: usize) -> Result<()> {
        if cols != self.input_dim() {
            return Err(ModelError::Input(format!(
                "feature matrix has {cols} columns, the network takes {} \
                 (K * (q + 5) + q + 1: are q and --prev the model's?)",
                self.input_dim()
            )));
        }
        if features.len() != n * cols {
            return Err(ModelError::Input(format!(
                "feature matrix of {} floats is not {n} x {cols}",
                features.len()
            )));
        }
        Ok(())
    }

    /// Softmax probabilities, row-major `n x q`, for a row-major `n x F`
    /// feature matrix.
    pub fn predict_proba(&self, features: &[f32], n: usize, cols: usize) -> Result<Vec<f32>> {
        self.run(features, n, cols, true)
    }

    /// Softmax probabilities, row-major `n x q`, from the last layer's
    /// outputs `net` (`n x output_width`, row-major) computed elsewhere
    /// (an [`OffloadedNet`]): the head and the softmax of
    /// [`FoldedNet::predict_proba`] on the host.
    pub fn proba_from_outputs(
        &self,
        net: &[f32],
        features: &[f32],
        n: usize,
        cols: usize,
    ) -> Result<Vec<f32>> {
        self.check(features, n, cols)?;
        let (q, w) = (self.num_classes(), self.output_width());
        if net.len() != n * w {
            return Err(ModelError::Input(format!(
                "{} network outputs for {n} rows of {w}",
                net.len()
            )));
        }
        let mut out = vec![0.0f32; n * q];
        self.head.logits(net, &mut out, q, features, cols, |r| r);
        p2net_kitti::softmax_rows(&mut out, q);
        Ok(out)
    }

    /// Raw logits, row-major `n x q`.
    pub fn predict_logits(&self, features: &[f32], n: usize, cols: usize) -> Result<Vec<f32>> {
        self.run(features, n, cols, false)
    }

    fn run(&self, features: &[f32], n: usize, cols: usize, probs: bool) -> Result<Vec<f32>> {
        self.check(features, n, cols)?;
        Ok(self.run_host(features, n, probs))
    }

    /// The host path: row blocks of [`FoldedNet::HOST_BLOCK_ROWS`] spread
    /// over the rayon threads; per block and layer one single-threaded gemm
    /// into a buffer pre-filled with the bias, then ReLU in place.
    fn run_host(&self, features: &[f32], n: usize, probs: bool) -> Vec<f32> {
        use rayon::prelude::*;
        let q = self.num_classes();
        let cols = self.input_dim();
        let block = Self::HOST_BLOCK_ROWS;
        let widest = self.host.iter().map(|l| l.d_out).max().unwrap_or(1);
        let w = self.output_width();
        let mut out = vec![0.0f32; n * q];
        out.par_chunks_mut(block * q)
            .zip(features.par_chunks(block * cols))
            .for_each_init(
                || {
                    let pooled = if self.head.in_place() { 0 } else { block * w };
                    (
                        vec![0.0f32; block * widest],
                        vec![0.0f32; block * widest],
                        vec![0.0f32; pooled],
                    )
                },
                |(a, b, g), (out, x)| {
                    let rows = x.len() / cols;
                    if self.head.in_place() {
                        self.block_forward(x, rows, a, b, out, None);
                        self.head.logits_in_place(out, q, x, cols, |r| r);
                    } else {
                        self.block_forward(x, rows, a, b, &mut g[..rows * w], None);
                        self.head.logits(&g[..rows * w], out, q, x, cols, |r| r);
                    }
                    if probs {
                        p2net_kitti::softmax_rows(out, q);
                    }
                },
            );
        out
    }

    /// The largest value of every hidden layer's output channel (after
    /// ReLU) over the `n` rows of `features`: `max[layer][channel]`.
    pub fn hidden_maxima(&self, features: &[f32], n: usize) -> Result<Vec<Vec<f32>>> {
        use rayon::prelude::*;
        let cols = self.input_dim();
        self.check(features, n, cols)?;
        let q = self.output_width();
        let block = Self::HOST_BLOCK_ROWS;
        let widest = self.host.iter().map(|l| l.d_out).max().unwrap_or(1);
        let hidden = self.host.len() - 1;
        let zeros = || -> Vec<Vec<f32>> {
            self.host[..hidden]
                .iter()
                .map(|l| vec![0.0; l.d_out])
                .collect()
        };
        let merge = |mut a: Vec<Vec<f32>>, b: Vec<Vec<f32>>| {
            for (x, y) in a.iter_mut().zip(b) {
                for (u, v) in x.iter_mut().zip(y) {
                    *u = u.max(v);
                }
            }
            a
        };
        Ok(features
            .par_chunks(block * cols)
            .fold(
                || {
                    (
                        zeros(),
                        vec![0.0f32; block * widest],
                        vec![0.0f32; block * widest],
                        vec![0.0f32; block * q],
                    )
                },
                |(mut max, mut a, mut b, mut out), x| {
                    let rows = x.len() / cols;
                    let mut observe = |layer: usize, values: &[f32]| {
                        if layer < hidden {
                            let m = &mut max[layer];
                            for row in values.chunks_exact(m.len()) {
                                for (u, &v) in m.iter_mut().zip(row) {
                                    *u = u.max(v);
                                }
                            }
                        }
                    };
                    self.block_forward(x, rows, &mut a, &mut b, &mut out, Some(&mut observe));
                    (max, a, b, out)
                },
            )
            .map(|(max, ..)| max)
            .reduce(zeros, merge))
    }

    fn block_forward(
        &self,
        x: &[f32],
        rows: usize,
        a: &mut [f32],
        b: &mut [f32],
        out: &mut [f32],
        mut observe: Option<Observer<'_>>,
    ) {
        let last = self.host.len() - 1;
        for (i, l) in self.host.iter().enumerate() {
            // Layer i reads x (i = 0) or the buffer layer i-1 wrote, and
            // writes the other buffer (or `out` for the last layer).
            let (input, scratch): (&[f32], &mut [f32]) = match (i == 0, i % 2 == 1) {
                (true, _) => (x, &mut *a),
                (false, true) => (&*a, &mut *b),
                (false, false) => (&*b, &mut *a),
            };
            let dst: &mut [f32] = if i == last {
                &mut out[..rows * l.d_out]
            } else {
                &mut scratch[..rows * l.d_out]
            };
            l.affine_into(input, rows, dst);
            if i < last {
                for v in dst.iter_mut() {
                    *v = v.max(0.0);
                }
            }
            if let Some(f) = observe.as_mut() {
                f(i, dst);
            }
        }
    }

    /// Reference forward pass on the host in f64 (slow; for tests), the
    /// head in f64 too.
    pub fn predict_logits_reference(&self, features: &[f32], n: usize) -> Vec<f32> {
        let cols = self.input_dim();
        let mut x: Vec<f64> = features.iter().map(|&v| v as f64).collect();
        let last = self.host.len() - 1;
        for (i, l) in self.host.iter().enumerate() {
            let mut y = vec![0.0f64; n * l.d_out];
            for r in 0..n {
                for j in 0..l.d_out {
                    let mut s = l.bias[j] as f64;
                    for c in 0..l.d_in {
                        s += x[r * l.d_in + c] * l.weight[c * l.d_out + j] as f64;
                    }
                    y[r * l.d_out + j] = if i < last { s.max(0.0) } else { s };
                }
            }
            x = y;
        }
        let (q, w) = (self.num_classes(), self.output_width());
        x.chunks_exact(w)
            .enumerate()
            .flat_map(|(r, y)| {
                self.head
                    .logits_f64(y, q, &features[r * cols..(r + 1) * cols])
            })
            .map(|v| v as f32)
            .collect()
    }
}
