//! The residual head's prior ([`crate::Head::Residual`]): each point's own
//! log-probabilities, added to the network's output. One function, called
//! by every path that makes logits (training step, folded float32 network,
//! reduced-precision networks), so that they all add the same bits.

/// Scores below this count as this much: `ln(1e-4) = -9.2` bounds how far
/// a zero score pushes a class down, so that the network's correction can
/// still lift it where the temporal evidence says so.
pub const PRIOR_FLOOR: f32 = 1e-4;

/// `ln(max(p, PRIOR_FLOOR))`.
#[inline]
pub(crate) fn log_prior(p: f32) -> f32 {
    p.max(PRIOR_FLOOR).ln()
}

/// Adds the log prior of feature row `row(r)` (its `q` scores from column
/// `column` of `cols`) to row `r` of `logits` (`q` per row).
pub(crate) fn add_log_prior(
    logits: &mut [f32],
    q: usize,
    features: &[f32],
    cols: usize,
    column: usize,
    row: impl Fn(usize) -> usize,
) {
    for (r, out) in logits.chunks_exact_mut(q).enumerate() {
        let own = &features[row(r) * cols + column..][..q];
        for (o, &p) in out.iter_mut().zip(own) {
            *o += log_prior(p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adds_the_floored_log_of_each_rows_own_scores() {
        // Two rows of 3 feature columns: [x, p0, p1]; logits q = 2.
        let features = [9.0, 0.5, 0.0, -1.0, 1.0, 1e-9];
        let mut logits = [1.0, 2.0, 3.0, 4.0];
        add_log_prior(&mut logits, 2, &features, 3, 1, |r| r);
        let floor = (1e-4f32).ln();
        assert_eq!(logits, [1.0 + 0.5f32.ln(), 2.0 + floor, 3.0, 4.0 + floor]);
        // Rows picked from elsewhere: logits row 0 from feature row 1.
        let mut picked = [0.0, 0.0];
        add_log_prior(&mut picked, 2, &features, 3, 1, |_| 1);
        assert_eq!(picked, [0.0, floor]);
    }
}
