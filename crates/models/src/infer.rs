use std::time::Instant;

use burn::tensor::activation::{relu, softmax};
use burn::tensor::module::linear;
use burn::tensor::{Device, Distribution, Tensor, TensorData};

use crate::error::{ModelError, Result};
use crate::head::ScoreHead;

/// Sees each layer's activations of a row block (layer index, values).
type Observer<'a> = &'a mut dyn FnMut(usize, &[f32]);
/// The device named on the command line: `cpu` (burn flex, AVX-512 matmul
/// kernels) or `cuda` (GPU 0; only when built with the `cuda` feature).
pub fn device_from_name(name: &str) -> Result<Device> {
    match name {
        "cpu" | "flex" => Ok(Device::flex()),
        "cuda" | "gpu" => cuda_device(),
        other => Err(ModelError::Device(format!(
            "unknown device {other:?} (expected cpu or cuda)"
        ))),
    }
}

#[cfg(feature = "cuda")]
fn cuda_device() -> Result<Device> {
    Ok(Device::cuda(0))
}

#[cfg(not(feature = "cuda"))]
fn cuda_device() -> Result<Device> {
    Err(ModelError::Device(
        "this p2net was built without CUDA; rebuild with `--features cuda`".into(),
    ))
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

/// P²Net in eval form: BatchNorm folded into the preceding Linear, so a
/// forward pass is `Linear, ReLU, ..., Linear` with no normalisation and no
/// autodiff. Works in batches of [`FoldedNet::batch_rows`] points.
#[derive(Clone, Debug)]
pub struct FoldedNet {
    host: Vec<FoldedLayer>,
    device: Device,
    tensors: Vec<(Tensor<2>, Tensor<1>)>,
    batch_rows: usize,
    /// Run on the host with fused kernels (the device is burn flex).
    host_path: bool,
    /// How the last layer's output becomes logits (the paper's direct
    /// output, a residual or a pool head).
    head: ScoreHead,
}

impl FoldedNet {
    /// Rows per forward batch unless [`FoldedNet::with_batch_rows`] says
    /// otherwise (measured on a 2-core AVX-512 machine; larger batches give
    /// the same speed and more memory).
    pub const DEFAULT_BATCH_ROWS: usize = 16384;

    /// Rows per block of the host path: every layer of a block runs while
    /// the block's activations stay in the core's L2 cache.
    pub const HOST_BLOCK_ROWS: usize = 256;

    pub fn new(layers: Vec<FoldedLayer>, device: &Device) -> FoldedNet {
        let device = device.clone().inner();
        let tensors = layers
            .iter()
            .map(|l| {
                let w = Tensor::<2>::from_data(
                    TensorData::new(l.weight.clone(), [l.d_in, l.d_out]),
                    &device,
                );
                let b = Tensor::<1>::from_data(TensorData::new(l.bias.clone(), [l.d_out]), &device);
                (w, b)
            })
            .collect();
        FoldedNet {
            host: layers,
            host_path: device == Device::flex(),
            device,
            tensors,
            batch_rows: Self::DEFAULT_BATCH_ROWS,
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

    /// Whether inference runs on the fused host path (burn's device is the
    /// flex CPU backend) rather than through burn tensors (e.g. CUDA).
    pub fn uses_host_path(&self) -> bool {
        self.host_path
    }

    /// Forces the burn-tensor path (for comparisons and tests).
    pub fn with_host_path(mut self, on: bool) -> FoldedNet {
        self.host_path = on && self.device == Device::flex();
        self
    }

    pub fn with_batch_rows(mut self, rows: usize) -> FoldedNet {
        self.batch_rows = rows.max(1);
        self
    }

    pub fn batch_rows(&self) -> usize {
        self.batch_rows
    }

    /// The same weights on another device.
    pub fn to_device(&self, device: &Device) -> FoldedNet {
        FoldedNet::new(self.host.clone(), device)
            .with_batch_rows(self.batch_rows)
            .with_head(self.head.clone())
    }

    pub fn device(&self) -> &Device {
        &self.device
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

    /// Logits of one batch already on the device.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.tensors.len() - 1;
        let mut x = x;
        for (i, (w, b)) in self.tensors.iter().enumerate() {
            x = linear(x, w.clone(), Some(b.clone()));
            if i < last {
                x = relu(x);
            }
        }
        x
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

    /// Raw logits, row-major `n x q`.
    pub fn predict_logits(&self, features: &[f32], n: usize, cols: usize) -> Result<Vec<f32>> {
        self.run(features, n, cols, false)
    }

    fn run(&self, features: &[f32], n: usize, cols: usize, probs: bool) -> Result<Vec<f32>> {
        self.check(features, n, cols)?;
        if self.host_path {
            return Ok(self.run_host(features, n, probs));
        }
        let q = self.num_classes();
        let mut out = Vec::with_capacity(n * q);
        let mut start = 0;
        while start < n {
            let rows = self.batch_rows.min(n - start);
            let x = Tensor::<2>::from_data(
                TensorData::new(
                    features[start * cols..(start + rows) * cols].to_vec(),
                    [rows, cols],
                ),
                &self.device,
            );
            let mut y = self.forward(x);
            if probs && self.head.is_direct() {
                y = softmax(y, 1);
            }
            let data = y
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .map_err(|e| ModelError::Device(format!("reading results: {e:?}")))?;
            if self.head.is_direct() {
                out.extend_from_slice(&data);
            } else {
                let at = &features[start * cols..];
                let mut logits = vec![0.0f32; rows * q];
                self.head.logits(&data, &mut logits, q, at, cols, |r| r);
                if probs {
                    crate::softmax::softmax_rows(&mut logits, q);
                }
                out.extend_from_slice(&logits);
            }
            start += rows;
        }
        Ok(out)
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
                        crate::softmax::softmax_rows(out, q);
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

/// The device's float32 matrix-multiply rate in GFLOP/s (2 FLOP per
/// multiply-add), best of `reps` products `[m, k] x [k, n]` after one warm-up.
pub fn measure_matmul_gflops(device: &Device, m: usize, k: usize, n: usize, reps: usize) -> f64 {
    let device = device.clone().inner();
    let a = Tensor::<2>::random([m, k], Distribution::Uniform(-1.0, 1.0), &device);
    let b = Tensor::<2>::random([k, n], Distribution::Uniform(-1.0, 1.0), &device);
    let flops = 2.0 * m as f64 * k as f64 * n as f64;
    let mut best = f64::INFINITY;
    for i in 0..reps + 1 {
        let t = Instant::now();
        let c = a.clone().matmul(b.clone());
        let _ = c.into_data();
        let dt = t.elapsed().as_secs_f64();
        if i > 0 {
            best = best.min(dt);
        }
    }
    flops / best / 1e9
}
