//! What P²Net's last layer gives, at run time ([`ScoreHead`], the form of
//! a [`crate::Head`] on a feature layout): the network's output turned
//! into class logits. One implementation, called by every path that makes
//! logits (the training step, the folded float32 network, the
//! reduced-precision networks), so that they all compute the same bits.

/// Scores below this count as this much: `ln(1e-4) = -9.2` bounds how far
/// a zero score pushes a class down, so that the network can still lift it
/// where the temporal evidence says so.
pub const PRIOR_FLOOR: f32 = 1e-4;

/// `ln(max(p, PRIOR_FLOOR))`.
#[inline]
pub(crate) fn log_score(p: f32) -> f32 {
    p.max(PRIOR_FLOOR).ln()
}

/// `dst[i] = log_score(src[i])`: the log the head applies to a score group.
type LogScores = fn(&[f32], &mut [f32]);

/// [`log_score`] of every value (the reference: `f32::ln`).
fn log_scores(src: &[f32], dst: &mut [f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = log_score(s);
    }
}

/// The network's output as class logits.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum ScoreHead {
    /// The output is the logits (`q` wide; the paper).
    #[default]
    Direct,
    /// The output (`q` wide) plus the log of the point's own scores, the
    /// feature columns `column..column + q`.
    Residual { column: usize },
    /// A per-point log-linear pool of every score group of the feature
    /// (each neighbour's and the point's own): the output is one weight
    /// per group (`columns.len()` wide), the logits are
    /// `sum_j (w_j + [j == own]) ln max(c_j, PRIOR_FLOOR)`. Only weights,
    /// no per-class terms: the network can trust or distrust each source of
    /// evidence, but cannot learn a class prior of the training sequences
    /// (which a residual or direct head does, and which then costs every
    /// class that is rarer there than where it refines).
    ///
    /// With `correction`, `q` more outputs follow the weights and are
    /// added to the pooled logits: a per-class correction, which can learn
    /// a segmenter's systematic confusions (and the class frequencies of
    /// the training sequences); training scales it by the weight that does
    /// best on validation ([`crate::Head::PoolResidual`]).
    Pool {
        columns: Vec<usize>,
        own: usize,
        q: usize,
        correction: bool,
    },
}

impl ScoreHead {
    /// The width of the network's output for `q` classes.
    pub fn output_width(&self, q: usize) -> usize {
        match self {
            ScoreHead::Pool {
                columns,
                correction,
                ..
            } => columns.len() + if *correction { q } else { 0 },
            _ => q,
        }
    }

    /// Whether the output is `q` wide and becomes the logits in place
    /// ([`ScoreHead::logits_in_place`]): the direct and residual heads.
    pub fn in_place(&self) -> bool {
        !matches!(self, ScoreHead::Pool { .. })
    }

    /// The number of classes of a network whose last layer is
    /// `output_width` wide.
    pub fn num_classes(&self, output_width: usize) -> usize {
        match self {
            ScoreHead::Pool { q, .. } => *q,
            _ => output_width,
        }
    }

    /// Whether the output already is the logits (nothing to add).
    pub fn is_direct(&self) -> bool {
        *self == ScoreHead::Direct
    }

    /// Class logits (`rows x q`) of the network's output `net` (`rows x
    /// output_width`) for feature rows `row(0..rows)` of `features` (`cols`
    /// wide). For [`ScoreHead::Direct`] a copy.
    pub fn logits(
        &self,
        net: &[f32],
        logits: &mut [f32],
        q: usize,
        features: &[f32],
        cols: usize,
        row: impl Fn(usize) -> usize,
    ) {
        self.logits_by(net, logits, q, features, cols, row, log_scores);
    }

    /// [`ScoreHead::logits`] with the vectorised log of the reduced-precision
    /// path (`crate::ln`: within 2 ulp of `f32::ln`, the same bits on every
    /// CPU tier).
    pub fn logits_fast(
        &self,
        net: &[f32],
        logits: &mut [f32],
        q: usize,
        features: &[f32],
        cols: usize,
        row: impl Fn(usize) -> usize,
    ) {
        self.logits_by(
            net,
            logits,
            q,
            features,
            cols,
            row,
            crate::ln::log_scores_fast,
        );
    }

    #[allow(clippy::too_many_arguments)]
    fn logits_by(
        &self,
        net: &[f32],
        logits: &mut [f32],
        q: usize,
        features: &[f32],
        cols: usize,
        row: impl Fn(usize) -> usize,
        ln: LogScores,
    ) {
        let w = self.output_width(q);
        debug_assert_eq!(net.len() / w, logits.len() / q);
        match self {
            ScoreHead::Direct | ScoreHead::Residual { .. } => {
                logits.copy_from_slice(net);
                self.logits_in_place_by(logits, q, features, cols, row, ln);
            }
            ScoreHead::Pool {
                columns,
                own,
                correction,
                ..
            } => {
                // One call of `ln` per row over the span of its score
                // groups (the columns between them, a few geometric ones,
                // are logged too and not read): per group, the calls cost
                // more than the vectorised logs.
                let from = columns.iter().copied().min().unwrap_or(0);
                let to = columns.iter().map(|&c| c + q).max().unwrap_or(0);
                let mut logs = vec![0.0f32; to.saturating_sub(from)];
                for (r, (out, g)) in logits
                    .chunks_exact_mut(q)
                    .zip(net.chunks_exact(w))
                    .enumerate()
                {
                    let x = &features[row(r) * cols..][..cols];
                    if *correction {
                        out.copy_from_slice(&g[columns.len()..]);
                    } else {
                        out.fill(0.0);
                    }
                    ln(&x[from..to], &mut logs);
                    for (j, (&c, &gj)) in columns.iter().zip(g).enumerate() {
                        let weight = gj + if j == *own { 1.0 } else { 0.0 };
                        for (o, &l) in out.iter_mut().zip(&logs[c - from..][..q]) {
                            *o += weight * l;
                        }
                    }
                }
            }
        }
    }

    /// [`ScoreHead::logits`] where the output is `q` wide (direct and
    /// residual heads), in place.
    pub fn logits_in_place(
        &self,
        out: &mut [f32],
        q: usize,
        features: &[f32],
        cols: usize,
        row: impl Fn(usize) -> usize,
    ) {
        self.logits_in_place_by(out, q, features, cols, row, log_scores);
    }

    /// [`ScoreHead::logits_in_place`] with the vectorised log, as
    /// [`ScoreHead::logits_fast`].
    pub fn logits_in_place_fast(
        &self,
        out: &mut [f32],
        q: usize,
        features: &[f32],
        cols: usize,
        row: impl Fn(usize) -> usize,
    ) {
        self.logits_in_place_by(out, q, features, cols, row, crate::ln::log_scores_fast);
    }

    fn logits_in_place_by(
        &self,
        out: &mut [f32],
        q: usize,
        features: &[f32],
        cols: usize,
        row: impl Fn(usize) -> usize,
        ln: LogScores,
    ) {
        match self {
            ScoreHead::Direct => {}
            ScoreHead::Residual { column } => {
                let mut logs = vec![0.0f32; q];
                for (r, out) in out.chunks_exact_mut(q).enumerate() {
                    ln(&features[row(r) * cols + column..][..q], &mut logs);
                    for (o, &l) in out.iter_mut().zip(&logs) {
                        *o += l;
                    }
                }
            }
            ScoreHead::Pool { .. } => unreachable!("a pool's output is not q wide"),
        }
    }

    /// The gradient of the loss with respect to the network's output of
    /// one row, from its gradient with respect to the logits (`dlogits`,
    /// `q`) and its feature row `x`, into `dnet` (`output_width`).
    pub fn backward_row(&self, dlogits: &[f32], x: &[f32], dnet: &mut [f32]) {
        match self {
            ScoreHead::Direct | ScoreHead::Residual { .. } => dnet.copy_from_slice(dlogits),
            ScoreHead::Pool {
                columns,
                correction,
                ..
            } => {
                let q = dlogits.len();
                if *correction {
                    dnet[columns.len()..].copy_from_slice(dlogits);
                }
                for (d, &c) in dnet.iter_mut().zip(columns) {
                    *d = dlogits
                        .iter()
                        .zip(&x[c..c + q])
                        .map(|(&g, &p)| g * log_score(p))
                        .sum();
                }
            }
        }
    }

    /// [`ScoreHead::logits`] in float64 (the reference of the tests).
    pub fn logits_f64(&self, net: &[f64], q: usize, x: &[f32]) -> Vec<f64> {
        let ln = |p: f32| log_score(p) as f64;
        match self {
            ScoreHead::Direct => net.to_vec(),
            ScoreHead::Residual { column } => (0..q).map(|c| net[c] + ln(x[column + c])).collect(),
            ScoreHead::Pool {
                columns,
                own,
                correction,
                ..
            } => (0..q)
                .map(|c| {
                    let pooled: f64 = columns
                        .iter()
                        .enumerate()
                        .map(|(j, &col)| {
                            (net[j] + if j == *own { 1.0 } else { 0.0 }) * ln(x[col + c])
                        })
                        .sum();
                    pooled
                        + if *correction {
                            net[columns.len() + c]
                        } else {
                            0.0
                        }
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn residual_adds_the_floored_log_of_each_rows_own_scores() {
        // Two rows of 3 feature columns: [x, p0, p1]; logits q = 2.
        let features = [9.0, 0.5, 0.0, -1.0, 1.0, 1e-9];
        let head = ScoreHead::Residual { column: 1 };
        let mut logits = [1.0, 2.0, 3.0, 4.0];
        head.logits_in_place(&mut logits, 2, &features, 3, |r| r);
        let floor = (1e-4f32).ln();
        assert_eq!(logits, [1.0 + 0.5f32.ln(), 2.0 + floor, 3.0, 4.0 + floor]);
        let mut copy = [0.0; 4];
        head.logits(&[1.0, 2.0, 3.0, 4.0], &mut copy, 2, &features, 3, |r| r);
        assert_eq!(copy, logits);
        // Rows picked from elsewhere: logits row 0 from feature row 1.
        let mut picked = [0.0, 0.0];
        head.logits_in_place(&mut picked, 2, &features, 3, |_| 1);
        assert_eq!(picked, [0.0, floor]);
    }

    /// By hand: two score groups (columns 0 and 3 of a 5-wide row), q = 2,
    /// the own group second.
    #[test]
    fn pool_weighs_each_groups_log_scores() {
        let x = [0.25, 0.75, 7.0, 0.5, 0.5];
        let head = ScoreHead::Pool {
            columns: vec![0, 3],
            own: 1,
            q: 2,
            correction: false,
        };
        let (l25, l75, l5) = (0.25f32.ln(), 0.75f32.ln(), 0.5f32.ln());
        // Zero weights: the own scores' logs.
        let mut logits = [0.0; 2];
        head.logits(&[0.0, 0.0], &mut logits, 2, &x, 5, |r| r);
        assert_eq!(logits, [l5, l5]);
        head.logits(&[2.0, -0.5], &mut logits, 2, &x, 5, |r| r);
        let want = [2.0 * l25 + 0.5 * l5, 2.0 * l75 + 0.5 * l5];
        for (a, b) in logits.iter().zip(&want) {
            assert!((a - b).abs() < 1e-6, "{logits:?} vs {want:?}");
        }
        let f64s = head.logits_f64(&[2.0, -0.5], 2, &x);
        assert!((f64s[0] - want[0] as f64).abs() < 1e-5);
        // The gradient: d logit_c / d w_j = ln c_j[c].
        let mut d = [0.0; 2];
        head.backward_row(&[1.0, -2.0], &x, &mut d);
        assert!((d[0] - (l25 - 2.0 * l75)).abs() < 1e-6);
        assert!((d[1] - (l5 - 2.0 * l5)).abs() < 1e-6);
    }

    /// The same pool with a correction: its two outputs after the weights
    /// are added to the logits, and receive the logits' gradient.
    #[test]
    fn a_corrected_pool_adds_its_last_outputs() {
        let x = [0.25, 0.75, 7.0, 0.5, 0.5];
        let head = ScoreHead::Pool {
            columns: vec![0, 3],
            own: 1,
            q: 2,
            correction: true,
        };
        assert_eq!(head.output_width(2), 4);
        assert!(!head.in_place());
        let (l25, l75, l5) = (0.25f32.ln(), 0.75f32.ln(), 0.5f32.ln());
        let mut logits = [0.0; 2];
        head.logits(&[2.0, -0.5, 0.125, -3.0], &mut logits, 2, &x, 5, |r| r);
        let want = [2.0 * l25 + 0.5 * l5 + 0.125, 2.0 * l75 + 0.5 * l5 - 3.0];
        for (a, b) in logits.iter().zip(&want) {
            assert!((a - b).abs() < 1e-6, "{logits:?} vs {want:?}");
        }
        let f64s = head.logits_f64(&[2.0, -0.5, 0.125, -3.0], 2, &x);
        assert!((f64s[1] - want[1] as f64).abs() < 1e-5);
        let mut d = [0.0; 4];
        head.backward_row(&[1.0, -2.0], &x, &mut d);
        assert!((d[0] - (l25 - 2.0 * l75)).abs() < 1e-6);
        assert_eq!(&d[2..], &[1.0, -2.0]);
    }
}
