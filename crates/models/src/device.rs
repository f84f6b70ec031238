//! burn devices: the one named on the command line, and its measured
//! matrix-multiply rate (the training engine's matmul fraction).

use std::time::Instant;

use burn::tensor::{Device, Distribution, Tensor};

use crate::{ModelError, Result};

/// The device named on the command line: `cpu` (burn flex, AVX-512 matmul
/// kernels), `cuda` (GPU 0; only when built with the `cuda` feature) or
/// `wgpu` (burn's wgpu backend; only with the `gpu` feature). `gpu` is CUDA
/// where built with it, else wgpu.
pub fn device_from_name(name: &str) -> Result<Device> {
    match name {
        "cpu" | "flex" => Ok(Device::flex()),
        "cuda" => cuda_device(),
        "wgpu" => wgpu_device(),
        "gpu" if cfg!(feature = "cuda") => cuda_device(),
        "gpu" => wgpu_device(),
        other => Err(ModelError::Device(format!(
            "unknown device {other:?} (expected cpu, cuda, wgpu or gpu)"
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

/// burn's wgpu device: the best adapter (a real GPU before lavapipe);
/// `CUBECL_WGPU_DEFAULT_DEVICE=Cpu` picks the software one. Lazy: the adapter
/// is opened on first use.
#[cfg(feature = "gpu")]
fn wgpu_device() -> Result<Device> {
    Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))
}

#[cfg(not(feature = "gpu"))]
fn wgpu_device() -> Result<Device> {
    Err(ModelError::Device(
        "this p2net was built without wgpu; rebuild with `--features p2net-models/gpu`".into(),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A device this build lacks is a clear error naming the feature that
    /// brings it; an unknown name lists the known ones.
    #[test]
    fn devices_by_name() {
        assert!(device_from_name("cpu").is_ok());
        let err = |name: &str| device_from_name(name).unwrap_err().to_string();
        if !cfg!(feature = "gpu") {
            for name in ["wgpu", "gpu"] {
                if name == "gpu" && cfg!(feature = "cuda") {
                    continue;
                }
                let e = err(name);
                assert!(e.contains("--features p2net-models/gpu"), "{name}: {e}");
            }
        }
        if !cfg!(feature = "cuda") {
            assert!(err("cuda").contains("--features cuda"));
        }
        let e = err("tpu");
        assert!(e.contains("\"tpu\"") && e.contains("wgpu"), "{e}");
    }
}
