//! Layers shared by every network: seeded Linear initialisation and
//! BatchNorm with batch statistics taken as matrix products.
//!
//! burn's BatchNorm reduces over dimension 0 with a strided walk over the
//! columns, which on the CPU was measured several times slower than the
//! whole rest of a layer; a `ones[1, n] x [n, c]` product gives the same
//! column sums at the matmul rate. Every network here (P²Net, PointNet,
//! PointNet++) normalises through these functions.

use burn::module::Param;
use burn::nn::{BatchNorm, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A Linear layer with weights and bias drawn from `U(-k, k)`, `k = 1 /
/// sqrt(d_in)` (burn's and PyTorch's default) from `rng`, so that a seed
/// gives the same network whatever burn's global RNG did before.
pub fn seeded_linear(d_in: usize, d_out: usize, rng: &mut ChaCha8Rng, device: &Device) -> Linear {
    seeded_linear_with(d_in, d_out, 1.0 / (d_in as f32).sqrt(), true, rng, device)
}

/// A Linear layer drawn from `U(-k, k)`, with or without a bias.
pub fn seeded_linear_with(
    d_in: usize,
    d_out: usize,
    k: f32,
    bias: bool,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Linear {
    let w: Vec<f32> = (0..d_in * d_out).map(|_| rng.random_range(-k..k)).collect();
    let b: Vec<f32> = (0..d_out).map(|_| rng.random_range(-k..k)).collect();
    let mut linear = LinearConfig::new(d_in, d_out).init(device);
    linear.weight =
        Param::from_tensor(Tensor::from_data(TensorData::new(w, [d_in, d_out]), device));
    linear.bias =
        bias.then(|| Param::from_tensor(Tensor::from_data(TensorData::new(b, [d_out]), device)));
    linear
}

/// Column means and biased variances `[1, c]` of `[n, c]`, taken as
/// `ones[1, n] x [n, c]` products: burn's reductions over dimension 0 walk
/// the columns with a stride and were measured several times slower on the
/// CPU than the whole rest of the layer. Returns the centred input too.
pub fn frame_stats(x: Tensor<2>) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
    let [n, _] = x.dims();
    let ones = Tensor::<2>::ones([1, n], &x.device());
    let inv_n = 1.0 / n as f64;
    let mean = ones.clone().matmul(x.clone()).mul_scalar(inv_n);
    let xc = x - mean.clone();
    let var = ones.matmul(xc.clone() * xc.clone()).mul_scalar(inv_n);
    (xc, mean, var)
}

pub(crate) fn normalise(bn: &BatchNorm, xc: Tensor<2>, var: Tensor<2>) -> Tensor<2> {
    let [_, c] = xc.dims();
    let scale = bn.gamma.val().reshape([1, c]) / var.add_scalar(bn.epsilon).sqrt();
    xc * scale + bn.beta.val().reshape([1, c])
}

/// BatchNorm with the statistics of the batch itself (biased variance, as
/// BatchNorm normalises), on any device; running statistics untouched.
pub fn frame_norm(bn: &BatchNorm, x: Tensor<2>) -> Tensor<2> {
    let (xc, _, var) = frame_stats(x);
    normalise(bn, xc, var)
}

/// BatchNorm in training: batch statistics, and the running statistics
/// updated with burn's rule (`running * (1 - momentum) + batch * momentum`).
pub(crate) fn norm_train(bn: &BatchNorm, x: Tensor<2>) -> Tensor<2> {
    let [_, c] = x.dims();
    let device = x.device();
    let (xc, mean, var) = frame_stats(x);
    let m = bn.momentum;
    let rm = bn
        .running_mean
        .value_sync()
        .to_device(&device)
        .mul_scalar(1.0 - m)
        .add(mean.detach().reshape([c]).mul_scalar(m));
    let rv = bn
        .running_var
        .value_sync()
        .to_device(&device)
        .mul_scalar(1.0 - m)
        .add(var.clone().detach().reshape([c]).mul_scalar(m));
    bn.running_mean.update(rm.detach());
    bn.running_var.update(rv.detach());
    normalise(bn, xc, var)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::BatchNormConfig;

    #[test]
    fn frame_norm_matches_batch_norm_train() {
        let device = Device::flex();
        let (n, c) = (777usize, 6usize);
        let v: Vec<f32> = (0..n * c)
            .map(|i| ((i * 7919) % 1013) as f32 * 0.01 + (i % c) as f32)
            .collect();
        let x = Tensor::<2>::from_data(TensorData::new(v, [n, c]), &device);
        let mut bn = BatchNormConfig::new(c).init(&device);
        bn.gamma = Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![0.5f32, 1.0, 2.0, -1.0, 0.1, 3.0], [c]),
            &device,
        ));
        let a: Vec<f32> = frame_norm(&bn, x.clone())
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .unwrap();
        let b: Vec<f32> =
            burn::tensor::module::batch_norm_train(x, bn.gamma.val(), bn.beta.val(), bn.epsilon)
                .output
                .into_data()
                .convert::<f32>()
                .try_into_vec()
                .unwrap();
        for (p, q) in a.iter().zip(&b) {
            assert!((p - q).abs() < 1e-3, "{p} vs {q}");
        }
    }
}
