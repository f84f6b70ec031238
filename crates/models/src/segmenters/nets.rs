//! The two networks: PointNet (segmentation) and PointNet++ SSG
//! (segmentation), and their configurations.
//!
//! Input per point: `x, y, z, remission` (metres, Velodyne frame). One
//! frame is one batch: tensors are `[points, channels]`, BatchNorm
//! normalises over the points of the frame (the groups' points for the
//! set-abstraction MLPs).

use burn::module::Module;
use burn::nn::{BatchNorm, BatchNormConfig, Linear};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::layers::{frame_norm, norm_train, seeded_linear, seeded_linear_with};
use crate::segmenters::geom::{self, Tree};

/// Input channels per point: x, y, z, remission.
pub const IN_CHANNELS: usize = 4;

/// A shared MLP: Linear, BatchNorm, ReLU for every layer.
#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
    pub norms: Vec<BatchNorm>,
}

impl Mlp {
    /// `widths[0]` in, then one layer per further width.
    pub fn new(widths: &[usize], rng: &mut ChaCha8Rng, device: &Device) -> Mlp {
        let layers = widths
            .windows(2)
            .map(|w| seeded_linear(w[0], w[1], rng, device))
            .collect();
        let norms = widths[1..]
            .iter()
            .map(|&w| BatchNormConfig::new(w).init(device))
            .collect();
        Mlp { layers, norms }
    }

    /// Linear, BatchNorm, ReLU per layer. BatchNorm as burn's: batch
    /// statistics (and an update of the running ones) on an autodiff
    /// device, the running statistics otherwise; the batch statistics are
    /// computed by [`crate::layers::frame_stats`].
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let mut x = x;
        for (l, n) in self.layers.iter().zip(&self.norms) {
            let h = l.forward(x);
            x = relu(if h.device().is_autodiff() {
                norm_train(n, h)
            } else {
                n.forward(h)
            });
        }
        x
    }

    /// Like [`Mlp::forward`], but every BatchNorm normalises with the
    /// statistics of this batch (the frame) in training and at inference
    /// alike; the running statistics are not used.
    pub fn forward_frame_stats(&self, x: Tensor<2>) -> Tensor<2> {
        let mut x = x;
        for (l, n) in self.layers.iter().zip(&self.norms) {
            x = relu(frame_norm(n, l.forward(x)));
        }
        x
    }
}

/// The maximum over the rows of `[n, c]` as `[1, c]`: each column's first
/// largest row found on the host, then a `gather` of those rows, whose
/// backward sends the gradient to them alone (as max's does). burn's
/// `max_dim(0)` walks the columns with a stride (two orders of magnitude
/// slower for `n = 50,000`, `c = 1024`), and the element-wise maximum of
/// halves, used before, cost 41-48 ms forward and backward for `n = 8192`,
/// `c = 512` against 10-11 ms for this (a sixth of a PointNet training
/// step); the copy to the host is one pass over the tensor.
pub fn max_rows(x: Tensor<2>) -> Tensor<2> {
    let [n, c] = x.dims();
    if n <= 1 {
        return x;
    }
    let values: Vec<f32> = x
        .clone()
        .detach()
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float32 data after convert");
    let mut best = values[..c].to_vec();
    let mut at = vec![0i64; c];
    for (r, row) in values.chunks_exact(c).enumerate().skip(1) {
        for ((b, a), &v) in best.iter_mut().zip(at.iter_mut()).zip(row) {
            if v > *b {
                *b = v;
                *a = r as i64;
            }
        }
    }
    let index = Tensor::<2, Int>::from_data(TensorData::new(at, [1, c]), &x.device());
    x.gather(0, index)
}

fn scale(widths: &[usize], f: f64) -> Vec<usize> {
    widths
        .iter()
        .map(|&w| ((w as f64 * f).round() as usize).max(8))
        .collect()
}

// ---------------------------------------------------------------- PointNet

/// PointNet segmentation network: shared MLP `local` (paper: 64, 64) gives
/// per-point features, shared MLP `global` (64, 128, 1024) then a max-pool
/// over the frame gives the global feature, which is concatenated to every
/// point's local feature and fed to `head` (512, 256, 128) and a final
/// linear layer to `q` logits. (The input and feature transform nets of the
/// original are left out, as in the common SemanticKITTI baseline code.)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointNetConfig {
    pub q: usize,
    pub local: Vec<usize>,
    pub global: Vec<usize>,
    pub head: Vec<usize>,
}

impl PointNetConfig {
    /// The original widths.
    pub fn paper(q: usize) -> PointNetConfig {
        PointNetConfig {
            q,
            local: vec![64, 64],
            global: vec![64, 128, 1024],
            head: vec![512, 256, 128],
        }
    }

    /// Every hidden width times `f` (at least 8), for CPU budgets.
    pub fn scaled(&self, f: f64) -> PointNetConfig {
        PointNetConfig {
            q: self.q,
            local: scale(&self.local, f),
            global: scale(&self.global, f),
            head: scale(&self.head, f),
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.q < 2 {
            return Err(format!("q = {} classes; need at least 2", self.q));
        }
        if self.local.is_empty() || self.global.is_empty() || self.head.is_empty() {
            return Err("PointNet needs at least one local, global and head layer".into());
        }
        if [&self.local, &self.global, &self.head]
            .iter()
            .any(|v| v.contains(&0))
        {
            return Err("a layer width is 0".into());
        }
        Ok(())
    }

    /// Multiply-adds per point of a forward pass (the global feature's
    /// share of the first head layer is once per frame and left out).
    pub fn macs_per_point(&self) -> u64 {
        let mut w = vec![IN_CHANNELS];
        w.extend(&self.local);
        let local_out = *w.last().unwrap();
        let mut g = vec![local_out];
        g.extend(&self.global);
        let mut h = vec![local_out];
        h.extend(&self.head);
        h.push(self.q);
        [w, g, h]
            .iter()
            .flat_map(|v| v.windows(2).map(|p| (p[0] * p[1]) as u64))
            .sum()
    }
}

/// The first head layer is split in two: `head_local` on the point's local
/// feature, normalised by `head_norm`, plus `head_global` on the frame's
/// global feature, added after the normalisation (`relu(bn(W_l f) + W_g g)`
/// instead of `relu(bn(W [f, g]))`). With one frame per batch the global
/// feature is the same for every point of the batch, so a BatchNorm over
/// `W [f, g]` would subtract its contribution away in training (batch
/// statistics) and add a frame-dependent offset at inference (running
/// statistics); the split keeps it a per-frame bias in both. It also saves
/// the `n x 1024` repeat and its multiply-adds.
///
/// Normalisation: training sees one frame per step, so BatchNorm's batch is
/// the points of one frame, and everything downstream of the global feature
/// carries a per-frame offset that batch statistics remove but running
/// statistics (an average over frames) do not: with running statistics at
/// inference the network measured 5-10 % point accuracy where the same
/// weights gave 60-80 % with the frame's statistics. So PointNet normalises
/// with the frame's own statistics in training and at inference (inference
/// runs on a random subset of tens of thousands of points, plenty for the
/// statistics); the running statistics are kept in the module but unused. `head` holds the remaining
/// head layers (`head[0]` wide input, e.g. 512 -> 256 -> 128).
#[derive(Module, Debug)]
pub struct PointNet {
    pub local: Mlp,
    pub global: Mlp,
    pub head_local: Linear,
    pub head_global: Linear,
    pub head_norm: BatchNorm,
    pub head: Mlp,
    pub out: Linear,
}

impl PointNet {
    pub fn new(c: &PointNetConfig, rng: &mut ChaCha8Rng, device: &Device) -> PointNet {
        let mut w = vec![IN_CHANNELS];
        w.extend(&c.local);
        let local_out = *w.last().unwrap();
        let mut g = vec![local_out];
        g.extend(&c.global);
        let global_out = *c.global.last().unwrap();
        let h0 = c.head[0];
        // U(-k, k) with k = 1 / sqrt(fan-in of the whole first head layer),
        // as for one Linear over the concatenation.
        let k = 1.0 / ((local_out + global_out) as f32).sqrt();
        let head_local = seeded_linear_with(local_out, h0, k, true, rng, device);
        let head_global = seeded_linear_with(global_out, h0, k, false, rng, device);
        let head_out = *c.head.last().unwrap();
        PointNet {
            local: Mlp::new(&w, rng, device),
            global: Mlp::new(&g, rng, device),
            head_local,
            head_global,
            head_norm: BatchNormConfig::new(h0).init(device),
            head: Mlp::new(&c.head, rng, device),
            out: seeded_linear(head_out, c.q, rng, device),
        }
    }

    /// Logits `[n, q]` of the points `[n, 4]` of one frame. Every
    /// BatchNorm uses the frame's own statistics (see [`PointNet`]).
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let local = self.local.forward_frame_stats(x);
        let global = max_rows(self.global.forward_frame_stats(local.clone()));
        let h = frame_norm(&self.head_norm, self.head_local.forward(local))
            + self.head_global.forward(global);
        let h = self.head.forward_frame_stats(relu(h));
        self.out.forward(h)
    }
}

// -------------------------------------------------------------- PointNet++

/// One set-abstraction level: `npoint` centroids by farthest point sampling
/// (fewer if the level below has fewer points), groups of `nsample` points
/// within `radius` metres by ball query, a shared MLP on `[features,
/// (xyz - centroid) / radius]` and a max-pool over each group.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SaLevel {
    pub npoint: usize,
    pub radius: f32,
    pub nsample: usize,
    pub mlp: Vec<usize>,
}

/// PointNet++ SSG segmentation network: set-abstraction levels, then one
/// feature-propagation MLP per level (coarsest first) on `[3-NN
/// inverse-distance interpolated coarse features, skip features of the
/// finer level]`, then `head` and a final linear layer to `q` logits. The
/// level-0 features are the input channels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointNet2Config {
    pub q: usize,
    pub levels: Vec<SaLevel>,
    /// `fp[0]` belongs to the coarsest level, the last one ends at the
    /// input points.
    pub fp: Vec<Vec<usize>>,
    pub head: Vec<usize>,
}

impl PointNet2Config {
    /// The original ScanNet SSG network (4 levels: 32-32-64, 64-64-128,
    /// 128-128-256, 256-256-512; FP 256-256, 256-256, 256-128,
    /// 128-128-128; head 128), with centroid counts and radii for LiDAR
    /// scans of tens of thousands of points (metres).
    pub fn paper(q: usize) -> PointNet2Config {
        PointNet2Config {
            q,
            levels: vec![
                SaLevel {
                    npoint: 4096,
                    radius: 1.0,
                    nsample: 32,
                    mlp: vec![32, 32, 64],
                },
                SaLevel {
                    npoint: 1024,
                    radius: 2.0,
                    nsample: 32,
                    mlp: vec![64, 64, 128],
                },
                SaLevel {
                    npoint: 256,
                    radius: 4.0,
                    nsample: 32,
                    mlp: vec![128, 128, 256],
                },
                SaLevel {
                    npoint: 64,
                    radius: 8.0,
                    nsample: 32,
                    mlp: vec![256, 256, 512],
                },
            ],
            fp: vec![
                vec![256, 256],
                vec![256, 256],
                vec![256, 128],
                vec![128, 128, 128],
            ],
            head: vec![128],
        }
    }

    /// Only the first `levels` set-abstraction levels (and the matching
    /// feature-propagation layers, the finest ones).
    pub fn with_levels(&self, levels: usize) -> PointNet2Config {
        let levels = levels.clamp(1, self.levels.len());
        let drop = self.levels.len() - levels;
        PointNet2Config {
            q: self.q,
            levels: self.levels[..levels].to_vec(),
            fp: self.fp[drop..].to_vec(),
            head: self.head.clone(),
        }
    }

    /// Every hidden width times `f` (at least 8).
    pub fn scaled(&self, f: f64) -> PointNet2Config {
        PointNet2Config {
            q: self.q,
            levels: self
                .levels
                .iter()
                .map(|l| SaLevel {
                    mlp: scale(&l.mlp, f),
                    ..l.clone()
                })
                .collect(),
            fp: self.fp.iter().map(|v| scale(v, f)).collect(),
            head: scale(&self.head, f),
        }
    }

    /// Centroid counts times `f` (at least 1).
    pub fn with_npoint_scale(&self, f: f64) -> PointNet2Config {
        let mut c = self.clone();
        for l in &mut c.levels {
            l.npoint = ((l.npoint as f64 * f).round() as usize).max(1);
        }
        c
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.q < 2 {
            return Err(format!("q = {} classes; need at least 2", self.q));
        }
        if self.levels.is_empty() {
            return Err("PointNet++ needs at least one set-abstraction level".into());
        }
        if self.fp.len() != self.levels.len() {
            return Err(format!(
                "{} feature-propagation layers for {} levels",
                self.fp.len(),
                self.levels.len()
            ));
        }
        for l in &self.levels {
            if l.npoint == 0 || l.nsample == 0 || l.mlp.is_empty() || l.mlp.contains(&0) {
                return Err(format!("bad set-abstraction level {l:?}"));
            }
            if !(l.radius.is_finite() && l.radius > 0.0) {
                return Err(format!("bad radius {}", l.radius));
            }
        }
        if self.fp.iter().any(|v| v.is_empty() || v.contains(&0)) || self.head.contains(&0) {
            return Err("a layer width is 0".into());
        }
        Ok(())
    }
}

/// The sampling and grouping of one frame for a PointNet++ (computed on the
/// CPU before the network runs; no gradients flow through it).
#[derive(Clone, Debug)]
pub struct Pn2Geometry {
    /// Points per level: `sizes[0]` = input points, `sizes[l + 1]` = centroids
    /// of level `l`.
    pub sizes: Vec<usize>,
    pub levels: Vec<LevelGeometry>,
}

#[derive(Clone, Debug)]
pub struct LevelGeometry {
    pub nsample: usize,
    /// `m x nsample` indices into the level below.
    pub group: Vec<u32>,
    /// `m x nsample x 3`: `(xyz - centroid) / radius`.
    pub rel: Vec<f32>,
    /// 3-NN interpolation from this level's centroids to the level below.
    pub interp: geom::Interp,
}

impl Pn2Geometry {
    /// FPS (starting at point 0), ball queries and 3-NN interpolation
    /// weights for every level.
    pub fn build(c: &PointNet2Config, xyz: &[[f32; 3]]) -> Pn2Geometry {
        let mut sizes = vec![xyz.len()];
        let mut levels = Vec::with_capacity(c.levels.len());
        let mut below: Vec<[f32; 3]> = xyz.to_vec();
        for l in &c.levels {
            let idx = geom::farthest_point_sampling(&below, l.npoint, 0);
            let centers: Vec<[f32; 3]> = idx.iter().map(|&i| below[i as usize]).collect();
            let tree = Tree::new(&below);
            let group = geom::ball_query_with(&tree, &centers, l.radius, l.nsample);
            let inv = 1.0 / l.radius;
            let mut rel = Vec::with_capacity(group.len() * 3);
            for (g, &j) in group.iter().enumerate() {
                let c = centers[g / l.nsample];
                let p = below[j as usize];
                rel.extend([
                    (p[0] - c[0]) * inv,
                    (p[1] - c[1]) * inv,
                    (p[2] - c[2]) * inv,
                ]);
            }
            let interp = geom::three_nn_interp(&centers, &below);
            sizes.push(centers.len());
            levels.push(LevelGeometry {
                nsample: l.nsample,
                group,
                rel,
                interp,
            });
            below = centers;
        }
        Pn2Geometry { sizes, levels }
    }
}

#[derive(Module, Debug)]
pub struct PointNet2 {
    pub sa: Vec<Mlp>,
    pub fp: Vec<Mlp>,
    pub head: Mlp,
    pub out: Linear,
}

fn int_tensor(v: &[u32], device: &Device) -> Tensor<1, Int> {
    Tensor::<1, Int>::from_data(
        TensorData::new(v.iter().map(|&i| i as i64).collect::<Vec<_>>(), [v.len()]),
        device,
    )
}

impl PointNet2 {
    pub fn new(c: &PointNet2Config, rng: &mut ChaCha8Rng, device: &Device) -> PointNet2 {
        // Feature widths per level: level 0 = input channels.
        let mut feat = vec![IN_CHANNELS];
        let mut sa = Vec::new();
        for l in &c.levels {
            let mut w = vec![feat.last().unwrap() + 3];
            w.extend(&l.mlp);
            feat.push(*w.last().unwrap());
            sa.push(Mlp::new(&w, rng, device));
        }
        // Feature propagation, coarsest first: interpolated (current) +
        // skip (the finer level's SA output).
        let mut fp = Vec::new();
        let mut cur = *feat.last().unwrap();
        for (i, widths) in c.fp.iter().enumerate() {
            let finer = c.levels.len() - 1 - i;
            let mut w = vec![cur + feat[finer]];
            w.extend(widths);
            cur = *w.last().unwrap();
            fp.push(Mlp::new(&w, rng, device));
        }
        let mut h = vec![cur];
        h.extend(&c.head);
        let head_out = *h.last().unwrap();
        PointNet2 {
            sa,
            fp,
            head: Mlp::new(&h, rng, device),
            out: seeded_linear(head_out, c.q, rng, device),
        }
    }

    /// Logits `[n, q]` of the points `[n, 4]` of one frame whose sampling
    /// and grouping is `g`.
    pub fn forward(&self, x: Tensor<2>, g: &Pn2Geometry) -> Tensor<2> {
        let device = x.device();
        let mut feats = vec![x];
        for (l, (mlp, lg)) in self.sa.iter().zip(&g.levels).enumerate() {
            let m = g.sizes[l + 1];
            let k = lg.nsample;
            let below = feats[l].clone();
            let grouped = below.select(0, int_tensor(&lg.group, &device));
            let rel = Tensor::<2>::from_data(TensorData::new(lg.rel.clone(), [m * k, 3]), &device);
            let h = mlp.forward(Tensor::cat(vec![grouped, rel], 1));
            let [_, c] = h.dims();
            let pooled = h.reshape([m, k, c]).max_dim(1).reshape([m, c]);
            feats.push(pooled);
        }
        let levels = g.levels.len();
        let mut cur = feats[levels].clone();
        for (i, mlp) in self.fp.iter().enumerate() {
            let level = levels - 1 - i; // interpolate from level+1 to level
            let lg = &g.levels[level];
            let n = g.sizes[level];
            let [_, c] = cur.dims();
            let picked = cur.select(0, int_tensor(&lg.interp.index, &device));
            let w = Tensor::<2>::from_data(
                TensorData::new(lg.interp.weight.clone(), [n * 3, 1]),
                &device,
            );
            let interp = (picked * w).reshape([n, 3, c]).sum_dim(1).reshape([n, c]);
            cur = mlp.forward(Tensor::cat(vec![interp, feats[level].clone()], 1));
        }
        self.out.forward(self.head.forward(cur))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn training_forward_updates_running_stats_like_burn() {
        let device = Device::flex();
        let ad = device.clone().autodiff();
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        let mlp = Mlp::new(&[3, 4], &mut rng, &ad);
        let v: Vec<f32> = (0..300).map(|i| (i % 17) as f32 * 0.3 - 1.0).collect();
        let x = Tensor::<2>::from_data(TensorData::new(v, [100, 3]), &ad);
        let ours = mlp.forward(x.clone());
        let rm: Vec<f32> = mlp.norms[0]
            .running_mean
            .value_sync()
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .unwrap();
        // burn's own BatchNorm on a copy with the initial running stats.
        let reference = Mlp::new(
            &[3, 4],
            &mut <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1),
            &ad,
        );
        let theirs = relu(reference.norms[0].forward(reference.layers[0].forward(x)));
        let rm_ref: Vec<f32> = reference.norms[0]
            .running_mean
            .value_sync()
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .unwrap();
        assert!(rm.iter().any(|v| v.abs() > 1e-4));
        for (a, b) in rm.iter().zip(&rm_ref) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        let a: Vec<f32> = ours.into_data().convert::<f32>().try_into_vec().unwrap();
        let b: Vec<f32> = theirs.into_data().convert::<f32>().try_into_vec().unwrap();
        for (p, q) in a.iter().zip(&b) {
            assert!((p - q).abs() < 1e-3, "{p} vs {q}");
        }
    }

    #[test]
    fn max_rows_equals_max_dim() {
        let device = Device::flex();
        for n in [1usize, 2, 3, 7, 64, 1001] {
            let c = 5;
            let v: Vec<f32> = (0..n * c)
                .map(|i| ((i * 7919) % 1013) as f32 - 500.0)
                .collect();
            let x = Tensor::<2>::from_data(TensorData::new(v, [n, c]), &device);
            let a = max_rows(x.clone()).into_data();
            let b = x.max_dim(0).into_data();
            assert_eq!(a, b, "n = {n}");
        }
    }

    /// The gradient of `max_rows` reaches each column's largest row only,
    /// with the column's upstream gradient (brute force over the rows).
    #[test]
    fn max_rows_gradient_goes_to_each_largest_row() {
        let device = Device::flex().autodiff();
        let (n, c) = (37usize, 6usize);
        let v: Vec<f32> = (0..n * c)
            .map(|i| ((i * 7919) % 1009) as f32 * 0.01 - 5.0)
            .collect();
        let x = Tensor::<2>::from_data(TensorData::new(v.clone(), [n, c]), &device).require_grad();
        let up: Vec<f32> = (0..c).map(|j| 1.0 + j as f32).collect();
        let w = Tensor::<2>::from_data(TensorData::new(up.clone(), [1, c]), &device);
        let grads = (max_rows(x.clone()) * w).sum().backward();
        let g: Vec<f32> = x
            .grad(&grads)
            .unwrap()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap();
        for j in 0..c {
            let top = (0..n).fold(0, |b, r| if v[r * c + j] > v[b * c + j] { r } else { b });
            for r in 0..n {
                let want = if r == top { up[j] } else { 0.0 };
                assert_eq!(g[r * c + j], want, "row {r} column {j}");
            }
        }
    }
}
