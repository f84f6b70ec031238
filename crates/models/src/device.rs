//! burn devices: the one named on the command line, and its measured
//! matrix-multiply rate (the training engine's matmul fraction).

use std::time::Instant;

use burn::tensor::{Device, Distribution, Tensor, TensorData};

use crate::{FoldedLayer, FoldedNet, ModelError, OffloadedNet, Result};

/// The device named on the command line: `cpu` (burn flex, AVX-512 matmul
/// kernels), `cuda` (GPU 0; only when built with the `cuda` feature) or
/// `wgpu` (burn's wgpu backend; only with the `gpu` feature). `gpu` is CUDA
/// where built with it, else wgpu.
pub fn device_from_name(name: &str) -> Result<Device> {
    match name {
        host if crate::is_host_device(host) => Ok(Device::flex()),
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
/// `CUBECL_WGPU_DEFAULT_DEVICE=Cpu` picks the software one. The adapters
/// are listed first: opening a wgpu device without one would panic inside
/// burn, on first use (an error naming the driver instead).
#[cfg(feature = "gpu")]
fn wgpu_device() -> Result<Device> {
    wgpu_adapters()?;
    Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))
}

#[cfg(not(feature = "gpu"))]
fn wgpu_device() -> Result<Device> {
    Err(ModelError::Device(
        "this p2net was built without wgpu; rebuild with `--features p2net-models/gpu`".into(),
    ))
}

/// The adapters burn's wgpu backend sees, each by its name (`p2net info
/// --gpu`; a real GPU is listed before Mesa's software Vulkan, lavapipe).
/// Opens every adapter. An error without the `gpu` feature, and when no
/// adapter is found (naming the driver to install).
pub fn wgpu_adapters() -> Result<Vec<String>> {
    wgpu_adapter_names().and_then(|names| {
        if names.is_empty() {
            Err(ModelError::Device(
                "burn's wgpu backend found no adapter: no GPU driver and no Vulkan driver \
                 (for Mesa's software one, lavapipe: `apt-get install mesa-vulkan-drivers`)"
                    .into(),
            ))
        } else {
            Ok(names)
        }
    })
}

#[cfg(feature = "gpu")]
fn wgpu_adapter_names() -> Result<Vec<String>> {
    Ok(Device::enumerate(burn::tensor::DeviceType::Wgpu)
        .iter()
        .map(device_label)
        .collect())
}

#[cfg(not(feature = "gpu"))]
fn wgpu_adapter_names() -> Result<Vec<String>> {
    wgpu_device().map(|_| Vec::new())
}

/// A device as the user reads it: its own name where it reports one
/// (`llvmpipe (LLVM 15.0.6, 256 bits)` for lavapipe), else burn's.
fn device_label(device: &Device) -> String {
    #[cfg(feature = "gpu")]
    if let Some(id) = device.identity() {
        return id.name;
    }
    format!("{device:?}")
}

/// A folded P²Net's layers on a burn device (`p2net refine --device gpu`):
/// the weights uploaded per call (a few hundred kB), the feature rows in
/// blocks of [`DeviceNet::BLOCK_ROWS`], `x W + b` and ReLU per layer. The
/// head and the softmax stay on the host ([`OffloadedNet`]).
#[derive(Debug)]
pub struct DeviceNet {
    layers: Vec<FoldedLayer>,
    device: Device,
    label: String,
}

impl DeviceNet {
    /// Feature rows per upload: 65,536 rows of the paper's 71 columns are
    /// 18.6 MB, the widest hidden layer (256) 67 MB on the device.
    pub const BLOCK_ROWS: usize = 65_536;

    /// `net`'s layers on the device named as on the command line (`gpu`,
    /// `wgpu`, `cuda`, `cpu`: see [`device_from_name`]).
    pub fn new(net: &FoldedNet, device_name: &str) -> Result<DeviceNet> {
        let device = device_from_name(device_name)?;
        let label = format!("{device_name}: {}", device_label(&device));
        Ok(DeviceNet {
            layers: net.layers().to_vec(),
            device,
            label,
        })
    }
}

impl OffloadedNet for DeviceNet {
    fn forward(&self, features: &[f32], n: usize, cols: usize) -> Result<Vec<f32>> {
        let d_in = self.layers.first().map_or(0, |l| l.d_in);
        if cols != d_in || features.len() != n * cols {
            return Err(ModelError::Input(format!(
                "feature matrix of {} floats as {n} x {cols}; the network takes {d_in} columns",
                features.len()
            )));
        }
        let width = self.layers.last().map_or(0, |l| l.d_out);
        let weights: Vec<(Tensor<2>, Tensor<2>)> = self
            .layers
            .iter()
            .map(|l| {
                (
                    Tensor::from_data(
                        TensorData::new(l.weight.clone(), [l.d_in, l.d_out]),
                        &self.device,
                    ),
                    Tensor::from_data(TensorData::new(l.bias.clone(), [1, l.d_out]), &self.device),
                )
            })
            .collect();
        let last = weights.len() - 1;
        let mut out = Vec::with_capacity(n * width);
        for block in features.chunks(Self::BLOCK_ROWS * cols) {
            let rows = block.len() / cols;
            let mut x =
                Tensor::<2>::from_data(TensorData::new(block.to_vec(), [rows, cols]), &self.device);
            for (i, (w, b)) in weights.iter().enumerate() {
                x = x.matmul(w.clone()) + b.clone();
                if i < last {
                    x = burn::tensor::activation::relu(x);
                }
            }
            let values = x.into_data().try_into_vec::<f32>().map_err(|e| {
                ModelError::Device(format!(
                    "reading the network's outputs back from {}: {e:?}",
                    self.label
                ))
            })?;
            out.extend_from_slice(&values);
        }
        Ok(out)
    }

    fn device_name(&self) -> String {
        self.label.clone()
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
