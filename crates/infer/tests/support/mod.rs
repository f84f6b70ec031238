//! Helpers shared by the integration tests of p2net-infer (and, by path, of p2net-models).
#![allow(dead_code)]

use p2net_infer::{FoldedLayer, FoldedNet};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A random folded network of the given widths (He-like weights, small
/// biases), drawn from `rng`.
pub fn random_folded_net(widths: &[usize], rng: &mut ChaCha8Rng) -> FoldedNet {
    let layers = widths
        .windows(2)
        .map(|w| {
            let (d_in, d_out) = (w[0], w[1]);
            let s = (2.0 / d_in as f32).sqrt();
            FoldedLayer {
                d_in,
                d_out,
                weight: (0..d_in * d_out).map(|_| rng.random_range(-s..s)).collect(),
                bias: (0..d_out).map(|_| rng.random_range(-0.1..0.1)).collect(),
            }
        })
        .collect();
    FoldedNet::new(layers)
}

/// The first index of a row's largest value.
pub fn argmax(row: &[f32]) -> usize {
    (0..row.len()).fold(0, |b, i| if row[i] > row[b] { i } else { b })
}
