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

use crate::frame::TrainFrame;
use crate::net::{P2Net, host};

/// Rows per work item of the element-wise passes.
const ROWS: usize = 256;

/// Activation buffers kept from one step to the next. A step needs about
/// `n x 4,000` floats of activations and gradients (~260 MB at 16,000
/// rows); allocated fresh, buffers that large are new memory maps whose
/// page faults and zeroing by the kernel come back every step.
static POOL: std::sync::Mutex<Vec<Vec<f32>>> = std::sync::Mutex::new(Vec::new());

/// A buffer of `len` floats from [`POOL`] (the smallest that fits), holding
/// whatever it held before: only for buffers the caller overwrites whole.
fn take(len: usize) -> Vec<f32> {
    let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
    let fit = (0..pool.len())
        .filter(|&i| pool[i].capacity() >= len)
        .min_by_key(|&i| pool[i].capacity());
    let mut v = fit.map(|i| pool.swap_remove(i)).unwrap_or_default();
    drop(pool);
    if v.len() >= len {
        v.truncate(len);
    } else {
        // Within the capacity when one fitted: no new memory.
        v.resize(len, 0.0);
    }
    v
}

/// Gives a buffer back to [`POOL`].
fn give(v: Vec<f32>) {
    POOL.lock().unwrap_or_else(|e| e.into_inner()).push(v);
}

/// `dst (m x n) = op(a) (m x k) * op(b) (k x n)`, all row-major; `a_t`:
/// `a` holds the transpose of `op(a)` (`k x m`), `b_t` likewise (`n x k`).
/// (unsafe: the one gemm call of the hand-written training step.)
#[allow(clippy::too_many_arguments, unsafe_code)]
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

/// Adds per-chunk column sums (f32 within a chunk of [`ROWS`] rows, so
/// that the loops vectorise; f64 across chunks, in a fixed order, so the
/// result does not depend on the thread count).
fn reduce(parts: Vec<(Vec<f32>, Vec<f32>)>, c: usize) -> (Vec<f64>, Vec<f64>) {
    let (mut s1, mut s2) = (vec![0.0f64; c], vec![0.0f64; c]);
    for (a, b) in parts {
        for j in 0..c {
            s1[j] += a[j] as f64;
            s2[j] += b[j] as f64;
        }
    }
    (s1, s2)
}

/// Column sums and sums of squares of `n x c` data.
fn column_moments(data: &[f32], c: usize) -> (Vec<f64>, Vec<f64>) {
    let parts = data
        .par_chunks(ROWS * c)
        .map(|block| {
            let (mut s1, mut s2) = (vec![0.0f32; c], vec![0.0f32; c]);
            for row in block.chunks_exact(c) {
                // Zipped, not indexed: no bounds checks, so it vectorises.
                for ((a, b), &v) in s1.iter_mut().zip(s2.iter_mut()).zip(row) {
                    *a += v;
                    *b += v * v;
                }
            }
            (s1, s2)
        })
        .collect();
    reduce(parts, c)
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
        let mut z = take(n * c);
        matmul(n, c, d_in, &mut z, &acts[i], false, w, false);
        let (s1, s2) = column_moments(&z, c);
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
        let mut a = take(n * c);
        a.par_chunks_mut(ROWS * c)
            .zip(z.par_chunks(ROWS * c))
            .for_each(|(a, z)| {
                for (ar, zr) in a.chunks_exact_mut(c).zip(z.chunks_exact(c)) {
                    for ((a, &z), (&k, &b)) in ar.iter_mut().zip(zr).zip(scale.iter().zip(&shift)) {
                        *a = (z * k + b).max(0.0);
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
    let mut g = take(n * q);
    matmul(n, q, d_last, &mut g, &acts[last], false, w_last, false);

    // Softmax cross-entropy, each labelled point weighted by its class's
    // weight (1 without class weights) and the sum divided by the weights'
    // sum, as burn's weighted loss; g becomes d loss / d logits.
    let weight = |label: u32| -> f64 {
        batch
            .class_weights
            .as_ref()
            .map_or(1.0, |w| w[label as usize] as f64)
    };
    // (Unweighted, a sum of ones: the count, exactly.)
    let labelled: f64 = batch
        .labels
        .iter()
        .filter(|&&l| l != 0)
        .map(|&l| weight(l))
        .sum();
    let labelled = if labelled > 0.0 { labelled } else { 1.0 };
    let cols = batch.cols;
    // The network's output is `q` wide (the last layer's width); the
    // logits `classes` wide (the same but for a pool head).
    let head = &batch.head;
    let classes = head.num_classes(q);
    let soft = batch.soft.as_ref();
    if let Some(st) = soft {
        assert!(
            st.q == classes && st.probs.len() == batch.n * classes,
            "soft targets of {} classes for {} rows, the network has {classes}",
            st.q,
            batch.n
        );
    }
    let nll: f64 = g
        .par_chunks_mut(q)
        .zip(batch.labels.par_iter())
        .enumerate()
        .map_init(
            || vec![0.0f32; classes],
            |logits, (i, (row, &label))| {
                if label == 0 {
                    row.fill(0.0);
                    return 0.0;
                }
                let w = weight(label);
                for (v, b) in row.iter_mut().zip(&biases[last]) {
                    *v += b;
                }
                // The head's log scores are constant inputs: for a
                // residual head d loss / d output = d loss / d logits.
                let x = &batch.features[i * cols..(i + 1) * cols];
                let pooled = !head.in_place();
                if pooled {
                    head.logits(row, logits, classes, x, cols, |_| 0);
                } else {
                    head.logits_in_place(row, classes, x, cols, |_| 0);
                }
                let out: &mut [f32] = if pooled { logits } else { row };
                let m = out.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let mut s = 0.0f64;
                for v in out.iter_mut() {
                    *v = (*v - m).exp();
                    s += *v as f64;
                }
                let p_label = out[label as usize] as f64 / s;
                let inv = (w / (s * labelled)) as f32;
                // With soft targets (`p2net distill`) the target is
                // (1 - a) onehot(label) + a teacher, and the gradient
                // softmax - target as before.
                let mut soft_nll = 0.0f64;
                let alpha = soft.map_or(0.0, |s| s.weight as f64);
                let teacher = soft.map(|st| &st.probs[i * classes..(i + 1) * classes]);
                if let Some(t) = teacher {
                    for (&v, &tc) in out.iter().zip(t) {
                        if tc > 0.0 {
                            soft_nll -= tc as f64 * (v as f64 / s).max(f64::MIN_POSITIVE).ln();
                        }
                    }
                }
                for v in out.iter_mut() {
                    *v *= inv;
                }
                out[label as usize] -= ((1.0 - alpha) * w / labelled) as f32;
                if let Some(t) = teacher {
                    let a = (alpha * w / labelled) as f32;
                    for (v, &tc) in out.iter_mut().zip(t) {
                        *v -= a * tc;
                    }
                }
                if pooled {
                    head.backward_row(logits, x, row);
                }
                -w * ((1.0 - alpha) * p_label.max(f64::MIN_POSITIVE).ln() - alpha * soft_nll)
            },
        )
        .collect::<Vec<f64>>()
        // Summed in row order: the same bits whatever the threads did.
        .iter()
        .sum();
    out.loss = nll / labelled;

    // Backward.
    let mut dw = vec![0.0f32; d_last * q];
    matmul(d_last, q, n, &mut dw, &acts[last], true, &g, false);
    out.weight[last] = dw;
    let (db, _) = column_moments(&g, q);
    out.last_bias = db.iter().map(|&v| v as f32).collect();
    let mut da = take(n * d_last);
    matmul(n, d_last, q, &mut da, &g, false, w_last, true);
    give(g);
    for i in (0..last).rev() {
        let (w, d_in, c) = (&weights[i].0, weights[i].1, weights[i].2);
        let z = pre.pop().expect("one per norm");
        let a = acts.pop().expect("one per layer");
        let (mean, inv_std) = &norm[i];
        let gamma = host(model.norms[i].gamma.val());
        // The ReLU mask applied in place, with the beta and gamma sums.
        let parts = da
            .par_chunks_mut(ROWS * c)
            .zip(a.par_chunks(ROWS * c))
            .zip(z.par_chunks(ROWS * c))
            .map(|((d, a), z)| {
                let (mut sb, mut sg) = (vec![0.0f32; c], vec![0.0f32; c]);
                for ((dr, ar), zr) in d
                    .chunks_exact_mut(c)
                    .zip(a.chunks_exact(c))
                    .zip(z.chunks_exact(c))
                {
                    let sums = sb.iter_mut().zip(sg.iter_mut());
                    let stats = mean.iter().zip(inv_std);
                    for (((d, (&a, &z)), (b, g)), (&m, &s)) in
                        dr.iter_mut().zip(ar.iter().zip(zr)).zip(sums).zip(stats)
                    {
                        let v = if a > 0.0 { *d } else { 0.0 };
                        *d = v;
                        *b += v;
                        *g += v * (z - m) * s;
                    }
                }
                (sb, sg)
            })
            .collect();
        give(a);
        let (dbeta, dgamma) = reduce(parts, c);
        let inv_n = 1.0 / n as f64;
        let k1: Vec<f32> = (0..c).map(|j| gamma[j] * inv_std[j]).collect();
        let mb: Vec<f32> = dbeta.iter().map(|&v| (v * inv_n) as f32).collect();
        let mg: Vec<f32> = dgamma.iter().map(|&v| (v * inv_n) as f32).collect();
        da.par_chunks_mut(ROWS * c)
            .zip(z.par_chunks(ROWS * c))
            .for_each(|(d, z)| {
                for (dr, zr) in d.chunks_exact_mut(c).zip(z.chunks_exact(c)) {
                    let coef = k1.iter().zip(&mb).zip(&mg);
                    let stats = mean.iter().zip(inv_std);
                    for (((d, &z), ((&k, &b), &g)), (&m, &s)) in
                        dr.iter_mut().zip(zr).zip(coef).zip(stats)
                    {
                        let xhat = (z - m) * s;
                        *d = k * (*d - b - xhat * g);
                    }
                }
            });
        give(z);
        out.beta[i] = dbeta.iter().map(|&v| v as f32).collect();
        out.gamma[i] = dgamma.iter().map(|&v| v as f32).collect();
        let mut dwi = vec![0.0f32; d_in * c];
        matmul(d_in, c, n, &mut dwi, &acts[i], true, &da, false);
        out.weight[i] = dwi;
        if i > 0 {
            let mut next = take(n * d_in);
            matmul(n, d_in, c, &mut next, &da, false, w, true);
            give(std::mem::replace(&mut da, next));
        }
    }
    give(da);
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
    let mut g = gradients(&model, batch);
    let plain = device.clone().inner();
    let mut grads = GradientsParams::new();
    let last = model.layers.len() - 1;
    for (i, layer) in model.layers.iter().enumerate() {
        let [d_in, d_out] = layer.weight.val().dims();
        grads.register(
            layer.weight.id,
            Tensor::<2>::from_data(
                TensorData::new(std::mem::take(&mut g.weight[i]), [d_in, d_out]),
                &plain,
            ),
        );
        if i == last
            && let Some(b) = &layer.bias
        {
            grads.register(
                b.id,
                Tensor::<1>::from_data(
                    TensorData::new(std::mem::take(&mut g.last_bias), [d_out]),
                    &plain,
                ),
            );
        }
    }
    for (i, bn) in model.norms.iter().enumerate() {
        let c = g.gamma[i].len();
        grads.register(
            bn.gamma.id,
            Tensor::<1>::from_data(
                TensorData::new(std::mem::take(&mut g.gamma[i]), [c]),
                &plain,
            ),
        );
        grads.register(
            bn.beta.id,
            Tensor::<1>::from_data(TensorData::new(std::mem::take(&mut g.beta[i]), [c]), &plain),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Head, NetConfig};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn close(what: &str, a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len(), "{what}");
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 2e-3 * scale,
                "{what}[{i}]: by hand {x}, burn autodiff {y} (scale {scale})"
            );
        }
    }

    /// The hand-written loss and gradients equal burn's autodiff of the
    /// same network (burn BatchNorm in training mode, cross-entropy with
    /// train id 0 ignored) on a random batch, and so do the running
    /// statistics after the step.
    #[test]
    fn gradients_match_burn_autodiff() {
        matches_burn_autodiff(None, Head::Direct);
    }

    /// The same with class weights (burn's weighted cross-entropy: the sum
    /// of weighted losses over the sum of the weights).
    #[test]
    fn weighted_gradients_match_burn_autodiff() {
        matches_burn_autodiff(Some(vec![1.0, 0.25, 3.0, 1.5, 0.6]), Head::Direct);
    }

    /// The same with a residual head's prior: burn's loss of the network's
    /// output plus the log of the point's own scores (the network's last
    /// layer random, not the residual head's zeros, so that every layer
    /// gets a gradient).
    #[test]
    fn residual_gradients_match_burn_autodiff() {
        matches_burn_autodiff(Some(vec![1.0, 0.25, 3.0, 1.5, 0.6]), Head::Residual);
    }

    /// The same with a pool head (its logits built from burn tensors by
    /// hand in the reference).
    #[test]
    fn pool_gradients_match_burn_autodiff() {
        matches_burn_autodiff(Some(vec![1.0, 0.25, 3.0, 1.5, 0.6]), Head::Pool);
    }

    /// The same with a pool plus a correction.
    #[test]
    fn pool_residual_gradients_match_burn_autodiff() {
        matches_burn_autodiff(None, Head::PoolResidual);
    }

    /// With a teacher's soft targets (`p2net distill`), unweighted and with
    /// class weights.
    #[test]
    fn soft_target_gradients_match_burn_autodiff() {
        matches_burn_autodiff_with(None, Head::PoolResidual, Some(0.4));
        matches_burn_autodiff_with(Some(vec![0.3, 1.0, 2.0, 0.5, 1.5]), Head::Direct, Some(0.7));
    }

    fn matches_burn_autodiff(class_weights: Option<Vec<f32>>, head: Head) {
        matches_burn_autodiff_with(class_weights, head, None);
    }

    fn matches_burn_autodiff_with(class_weights: Option<Vec<f32>>, head: Head, soft: Option<f32>) {
        let seed = 7;
        println!("seed {seed}, class weights {class_weights:?}, head {head:?}, soft {soft:?}");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let config = NetConfig {
            q: 5,
            k: 1,
            hidden: vec![16, 24, 8],
            neighbours: 1,
            spatial: 0,
            head,
        };
        let (n, cols) = (700, config.input_dim());
        // (Negative "scores" exercise the prior's floor.)
        let batch = TrainFrame {
            n,
            cols,
            features: (0..n * cols).map(|_| rng.random_range(-2.0..2.0)).collect(),
            labels: (0..n).map(|_| rng.random_range(0..5u32)).collect(),
            class_weights: class_weights.as_deref().map(Into::into),
            head: config.score_head(),
            soft: soft.map(|weight| {
                let mut r = ChaCha8Rng::seed_from_u64(9);
                let probs = (0..n)
                    .flat_map(|_| {
                        let raw: Vec<f32> = (0..5).map(|_| r.random_range(0.0f32..1.0)).collect();
                        let sum: f32 = raw.iter().sum();
                        raw.into_iter().map(move |v| v / sum)
                    })
                    .collect();
                crate::SoftTargets {
                    probs,
                    q: 5,
                    weight,
                }
            }),
        };
        let ad = Device::flex().autodiff();
        // A random last layer instead of the residual and pool heads'
        // zeros, so that every layer gets a gradient.
        let random_last = |mut net: P2Net| {
            let last = net.layers.len() - 1;
            let [d_in, d_out] = net.layers[last].weight.val().dims();
            let mut r = ChaCha8Rng::seed_from_u64(5);
            let w: Vec<f32> = (0..d_in * d_out)
                .map(|_| r.random_range(-0.3..0.3))
                .collect();
            net.layers[last].weight = burn::module::Param::from_tensor(Tensor::from_data(
                TensorData::new(w, [d_in, d_out]),
                &ad,
            ));
            net
        };
        let model = random_last(P2Net::new(&config, &ad, 3).unwrap());
        let ours = gradients(&model, &batch);
        // Buffers come back from the pool holding an earlier step's values:
        // a step of another size in between, then this one again, must
        // give the same bits (every pooled buffer is overwritten whole).
        let other = TrainFrame {
            n: n + 37,
            cols,
            features: (0..(n + 37) * cols)
                .map(|_| rng.random_range(-9.0..9.0))
                .collect(),
            labels: (0..n + 37).map(|_| rng.random_range(0..5u32)).collect(),
            class_weights: None,
            head: config.score_head(),
            soft: None,
        };
        let _ = gradients(&model, &other);
        let again = gradients(&model, &batch);
        assert_eq!(again.loss.to_bits(), ours.loss.to_bits());
        for (a, b) in again.weight.iter().zip(&ours.weight) {
            assert!(a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
        assert_eq!(again.gamma, ours.gamma);
        assert_eq!(again.beta, ours.beta);

        let x = Tensor::<2>::from_data(TensorData::new(batch.features.clone(), [n, cols]), &ad);
        let reference = random_last(P2Net::new(&config, &ad, 3).unwrap());
        // The forward pass through burn's own BatchNorm (training mode),
        // the head and the loss as every other device trains them.
        let mut h = x;
        let last = reference.layers.len() - 1;
        for (i, layer) in reference.layers.iter().enumerate() {
            h = layer.forward(h);
            if i < last {
                h = burn::tensor::activation::relu(reference.norms[i].forward(h));
            }
        }
        let loss = crate::train::loss_of_outputs(h, &batch, &ad);
        let loss_value = loss.clone().into_scalar::<f32>() as f64;
        let grads = GradientsParams::from_grads(loss.backward(), &reference);
        assert!(
            (ours.loss - loss_value).abs() < 1e-4 * loss_value,
            "{} vs {loss_value}",
            ours.loss
        );
        for (i, layer) in reference.layers.iter().enumerate() {
            let g = host(grads.get::<2>(layer.weight.id).unwrap());
            close(&format!("layer {i} weight"), &ours.weight[i], &g);
        }
        let b = reference.layers[last].bias.as_ref().unwrap();
        close(
            "last bias",
            &ours.last_bias,
            &host(grads.get::<1>(b.id).unwrap()),
        );
        for (i, bn) in reference.norms.iter().enumerate() {
            close(
                &format!("norm {i} gamma"),
                &ours.gamma[i],
                &host(grads.get::<1>(bn.gamma.id).unwrap()),
            );
            close(
                &format!("norm {i} beta"),
                &ours.beta[i],
                &host(grads.get::<1>(bn.beta.id).unwrap()),
            );
            // burn's running mean after one step from 0: momentum x batch mean.
            let rm = host(bn.running_mean.value_sync());
            let want: Vec<f32> = ours.mean[i]
                .iter()
                .map(|m| m * bn.momentum as f32)
                .collect();
            close(&format!("norm {i} running mean"), &want, &rm);
        }
    }
}
