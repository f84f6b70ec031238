//! P²Net's training step on the CPU, forward and backward by hand.
//!
//! P²Net is a plain per-point MLP (Linear, BatchNorm, ReLU; a last Linear),
//! so its gradients have a closed form, and computing them directly takes
//! each activation through memory a few times instead of the dozen-odd
//! passes of burn's autodiff graph (broadcasts, reductions, transposes, each
//! with its backward), which dominated the step outside the matrix
//! products. Per BatchNorm layer: forward one pass for the column
//! statistics and one for normalise + ReLU; backward one pass for the
//! masked gradient with the gamma / beta sums and one for the input
//! gradient. The matrix products are the gemm kernels burn flex itself
//! uses, spread over the rayon threads. The Linear bias before a BatchNorm
//! is left out of the step (the batch mean removes it exactly, so its
//! gradient is zero) and added to the running mean, so the folded network
//! is the same. The gradients go to burn's Adam, so optimizer state,
//! checkpoints and resume are the engine's.

use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

use crate::net::{P2Net, host};
use crate::train::TrainFrame;

/// Rows per work item of the element-wise passes.
const ROWS: usize = 256;

/// `dst (m x n) = op(a) (m x k) * op(b) (k x n)`, all row-major; `a_t`:
/// `a` holds the transpose of `op(a)` (`k x m`), `b_t` likewise (`n x k`).
#[allow(clippy::too_many_arguments)]
fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
) {
    assert!(dst.len() >= m * n && a.len() >= m * k && b.len() >= k * n);
    let (a_cs, a_rs) = if a_t {
        (m as isize, 1)
    } else {
        (1, k as isize)
    };
    let (b_cs, b_rs) = if b_t {
        (k as isize, 1)
    } else {
        (1, n as isize)
    };
    // SAFETY: the strides describe the row-major buffers checked above;
    // dst does not alias a or b.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::Rayon(0),
        );
    }
}

/// Sums over the rows of `n x c` data of `f(row, column, value)` for two
/// quantities at once, in f64, reduced in a fixed order (deterministic).
fn column_sums2(
    data: &[f32],
    c: usize,
    f: impl Fn(usize, usize, f32) -> (f64, f64) + Sync,
) -> (Vec<f64>, Vec<f64>) {
    let parts: Vec<(Vec<f64>, Vec<f64>)> = data
        .par_chunks(ROWS * c)
        .enumerate()
        .map(|(chunk, block)| {
            let (mut s1, mut s2) = (vec![0.0f64; c], vec![0.0f64; c]);
            for (r, row) in block.chunks_exact(c).enumerate() {
                let i = chunk * ROWS + r;
                for (j, &v) in row.iter().enumerate() {
                    let (a, b) = f(i, j, v);
                    s1[j] += a;
                    s2[j] += b;
                }
            }
            (s1, s2)
        })
        .collect();
    let (mut s1, mut s2) = (vec![0.0f64; c], vec![0.0f64; c]);
    for (a, b) in parts {
        for j in 0..c {
            s1[j] += a[j];
            s2[j] += b[j];
        }
    }
    (s1, s2)
}

/// What one step computed: the loss, and per parameter its gradient.
pub(crate) struct StepGrads {
    pub loss: f64,
    /// Per layer: `[d_in, d_out]` weight gradient.
    pub weight: Vec<Vec<f32>>,
    /// The last layer's bias gradient.
    pub last_bias: Vec<f32>,
    /// Per BatchNorm: gamma and beta gradients.
    pub gamma: Vec<Vec<f32>>,
    pub beta: Vec<Vec<f32>>,
    /// Per BatchNorm: the batch mean (bias included) and biased variance.
    pub mean: Vec<Vec<f32>>,
    pub var: Vec<Vec<f32>>,
}

/// Loss and gradients of `model` on `batch` (mean cross-entropy over the
/// rows with a label other than 0, BatchNorm with batch statistics).
pub(crate) fn gradients(model: &P2Net, batch: &TrainFrame) -> StepGrads {
    let n = batch.n;
    let last = model.layers.len() - 1;
    let weights: Vec<(Vec<f32>, usize, usize)> = model
        .layers
        .iter()
        .map(|l| {
            let [d_in, d_out] = l.weight.val().dims();
            (host(l.weight.val()), d_in, d_out)
        })
        .collect();
    let biases: Vec<Vec<f32>> = model
        .layers
        .iter()
        .map(|l| match &l.bias {
            Some(b) => host(b.val()),
            None => vec![0.0; l.weight.val().dims()[1]],
        })
        .collect();

    // Forward: acts[i] is the input of layer i; pre[i] its BatchNorm input.
    let mut acts: Vec<Vec<f32>> = Vec::with_capacity(last + 1);
    acts.push(batch.features.clone());
    let mut pre: Vec<Vec<f32>> = Vec::with_capacity(last);
    let mut norm: Vec<(Vec<f32>, Vec<f32>)> = Vec::with_capacity(last); // mean, inv_std
    let mut out = StepGrads {
        loss: 0.0,
        weight: vec![Vec::new(); last + 1],
        last_bias: Vec::new(),
        gamma: vec![Vec::new(); last],
        beta: vec![Vec::new(); last],
        mean: Vec::with_capacity(last),
        var: Vec::with_capacity(last),
    };
    for (i, bn) in model.norms.iter().enumerate() {
        let (w, d_in, c) = (&weights[i].0, weights[i].1, weights[i].2);
        let mut z = vec![0.0f32; n * c];
        matmul(n, c, d_in, &mut z, &acts[i], false, w, false);
        let (s1, s2) = column_sums2(&z, c, |_, _, v| (v as f64, v as f64 * v as f64));
        let mean: Vec<f64> = s1.iter().map(|s| s / n as f64).collect();
        let var: Vec<f64> = s2
            .iter()
            .zip(&mean)
            .map(|(s, m)| (s / n as f64 - m * m).max(0.0))
            .collect();
        let inv_std: Vec<f64> = var.iter().map(|v| 1.0 / (v + bn.epsilon).sqrt()).collect();
        let gamma = host(bn.gamma.val());
        let beta = host(bn.beta.val());
        let scale: Vec<f32> = (0..c)
            .map(|j| (gamma[j] as f64 * inv_std[j]) as f32)
            .collect();
        let shift: Vec<f32> = (0..c)
            .map(|j| (beta[j] as f64 - mean[j] * gamma[j] as f64 * inv_std[j]) as f32)
            .collect();
        let mut a = vec![0.0f32; n * c];
        a.par_chunks_mut(ROWS * c)
            .zip(z.par_chunks(ROWS * c))
            .for_each(|(a, z)| {
                for (ar, zr) in a.chunks_exact_mut(c).zip(z.chunks_exact(c)) {
                    for j in 0..c {
                        ar[j] = (zr[j] * scale[j] + shift[j]).max(0.0);
                    }
                }
            });
        out.mean.push(
            mean.iter()
                .zip(&biases[i])
                .map(|(m, b)| (m + *b as f64) as f32)
                .collect(),
        );
        out.var.push(var.iter().map(|&v| v as f32).collect());
        norm.push((
            mean.iter().map(|&m| m as f32).collect(),
            inv_std.iter().map(|&s| s as f32).collect(),
        ));
        pre.push(z);
        acts.push(a);
    }
    let (w_last, d_last, q) = (&weights[last].0, weights[last].1, weights[last].2);
    let mut g = vec![0.0f32; n * q];
    matmul(n, q, d_last, &mut g, &acts[last], false, w_last, false);

    // Softmax cross-entropy; g becomes d loss / d logits.
    let labelled = batch.labels.iter().filter(|&&l| l != 0).count().max(1) as f64;
    let nll: f64 = g
        .par_chunks_mut(q)
        .zip(batch.labels.par_iter())
        .map(|(row, &label)| {
            if label == 0 {
                row.fill(0.0);
                return 0.0;
            }
            for (v, b) in row.iter_mut().zip(&biases[last]) {
                *v += b;
            }
            let m = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut s = 0.0f64;
            for v in row.iter_mut() {
                *v = (*v - m).exp();
                s += *v as f64;
            }
            let p_label = row[label as usize] as f64 / s;
            let inv = (1.0 / (s * labelled)) as f32;
            for v in row.iter_mut() {
                *v *= inv;
            }
            row[label as usize] -= (1.0 / labelled) as f32;
            -p_label.max(f64::MIN_POSITIVE).ln()
        })
        .sum();
    out.loss = nll / labelled;

    // Backward.
    let mut dw = vec![0.0f32; d_last * q];
    matmul(d_last, q, n, &mut dw, &acts[last], true, &g, false);
    out.weight[last] = dw;
    let (db, _) = column_sums2(&g, q, |_, _, v| (v as f64, 0.0));
    out.last_bias = db.iter().map(|&v| v as f32).collect();
    let mut da = vec![0.0f32; n * d_last];
    matmul(n, d_last, q, &mut da, &g, false, w_last, true);
    drop(g);
    for i in (0..last).rev() {
        let (w, d_in, c) = (&weights[i].0, weights[i].1, weights[i].2);
        let z = pre.pop().expect("one per norm");
        let a = acts.pop().expect("one per layer");
        let (mean, inv_std) = &norm[i];
        let gamma = host(model.norms[i].gamma.val());
        // Masked gradient in place, with the beta and gamma sums.
        da.par_chunks_mut(ROWS * c)
            .zip(a.par_chunks(ROWS * c))
            .for_each(|(d, a)| {
                for (v, &av) in d.iter_mut().zip(a) {
                    if av <= 0.0 {
                        *v = 0.0;
                    }
                }
            });
        drop(a);
        let (dbeta, dgamma) = column_sums2(&da, c, |r, j, v| {
            let xhat = (z[r * c + j] - mean[j]) * inv_std[j];
            (v as f64, v as f64 * xhat as f64)
        });
        let inv_n = 1.0 / n as f64;
        let k1: Vec<f32> = (0..c).map(|j| gamma[j] * inv_std[j]).collect();
        let mb: Vec<f32> = dbeta.iter().map(|&v| (v * inv_n) as f32).collect();
        let mg: Vec<f32> = dgamma.iter().map(|&v| (v * inv_n) as f32).collect();
        da.par_chunks_mut(ROWS * c)
            .zip(z.par_chunks(ROWS * c))
            .for_each(|(d, z)| {
                for (dr, zr) in d.chunks_exact_mut(c).zip(z.chunks_exact(c)) {
                    for j in 0..c {
                        let xhat = (zr[j] - mean[j]) * inv_std[j];
                        dr[j] = k1[j] * (dr[j] - mb[j] - xhat * mg[j]);
                    }
                }
            });
        drop(z);
        out.beta[i] = dbeta.iter().map(|&v| v as f32).collect();
        out.gamma[i] = dgamma.iter().map(|&v| v as f32).collect();
        let mut dwi = vec![0.0f32; d_in * c];
        matmul(d_in, c, n, &mut dwi, &acts[i], true, &da, false);
        out.weight[i] = dwi;
        if i > 0 {
            let mut next = vec![0.0f32; n * d_in];
            matmul(n, d_in, c, &mut next, &da, false, w, true);
            da = next;
        }
    }
    out
}

/// One Adam step of `model` on `batch` with the hand-computed gradients;
/// the BatchNorm running statistics move as burn's BatchNorm moves them.
pub(crate) fn step(
    model: P2Net,
    batch: &TrainFrame,
    optim: &mut ModuleOptimizer,
    lr: f64,
    device: &Device,
) -> (P2Net, f64) {
    let g = gradients(&model, batch);
    let plain = device.clone().inner();
    let mut grads = GradientsParams::new();
    let last = model.layers.len() - 1;
    for (i, layer) in model.layers.iter().enumerate() {
        let [d_in, d_out] = layer.weight.val().dims();
        grads.register(
            layer.weight.id,
            Tensor::<2>::from_data(TensorData::new(g.weight[i].clone(), [d_in, d_out]), &plain),
        );
        if i == last
            && let Some(b) = &layer.bias
        {
            grads.register(
                b.id,
                Tensor::<1>::from_data(TensorData::new(g.last_bias.clone(), [d_out]), &plain),
            );
        }
    }
    for (i, bn) in model.norms.iter().enumerate() {
        let c = g.gamma[i].len();
        grads.register(
            bn.gamma.id,
            Tensor::<1>::from_data(TensorData::new(g.gamma[i].clone(), [c]), &plain),
        );
        grads.register(
            bn.beta.id,
            Tensor::<1>::from_data(TensorData::new(g.beta[i].clone(), [c]), &plain),
        );
        let m = bn.momentum;
        let update = |state: &burn::module::RunningState<Tensor<1>>, batch: &[f32]| {
            let old = state.value_sync();
            let dev = old.device();
            let fresh = Tensor::<1>::from_data(TensorData::new(batch.to_vec(), [c]), &dev);
            state.update(old.mul_scalar(1.0 - m).add(fresh.mul_scalar(m)).detach());
        };
        update(&bn.running_mean, &g.mean[i]);
        update(&bn.running_var, &g.var[i]);
    }
    (optim.step(lr, model, grads), g.loss)
}
