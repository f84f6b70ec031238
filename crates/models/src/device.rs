//! burn devices: the one named on the command line, and its measured
//! matrix-multiply rate (the training engine's matmul fraction).

use std::time::Instant;

use burn::tensor::{Device, Distribution, Tensor};

use crate::{ModelError, Result};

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
