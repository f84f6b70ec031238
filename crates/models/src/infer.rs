use std::time::Instant;

use burn::tensor::activation::{relu, softmax};
use burn::tensor::module::linear;
use burn::tensor::{Device, Distribution, Tensor, TensorData};

use crate::error::{ModelError, Result};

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

/// P²Net in eval form: BatchNorm folded into the preceding Linear, so a
/// forward pass is `Linear, ReLU, ..., Linear` with no normalisation and no
/// autodiff. Works in batches of [`FoldedNet::batch_rows`] points.
#[derive(Clone, Debug)]
pub struct FoldedNet {
    host: Vec<FoldedLayer>,
    device: Device,
    tensors: Vec<(Tensor<2>, Tensor<1>)>,
    batch_rows: usize,
}

impl FoldedNet {
    /// Rows per forward batch unless [`FoldedNet::with_batch_rows`] says
    /// otherwise (measured on a 2-core AVX-512 machine; larger batches give
    /// the same speed and more memory).
    pub const DEFAULT_BATCH_ROWS: usize = 16384;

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
            device,
            tensors,
            batch_rows: Self::DEFAULT_BATCH_ROWS,
        }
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
        FoldedNet::new(self.host.clone(), device).with_batch_rows(self.batch_rows)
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

    /// Output width q.
    pub fn num_classes(&self) -> usize {
        self.host.last().expect("at least one layer").d_out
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
            if probs {
                y = softmax(y, 1);
            }
            let data = y
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .map_err(|e| ModelError::Device(format!("reading results: {e:?}")))?;
            out.extend_from_slice(&data);
            start += rows;
        }
        Ok(out)
    }

    /// Reference forward pass on the host in f64 (slow; for tests).
    pub fn predict_logits_reference(&self, features: &[f32], n: usize) -> Vec<f32> {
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
        x.iter().map(|&v| v as f32).collect()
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
