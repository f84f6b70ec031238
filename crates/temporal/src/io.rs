use p2net_kitti::{Dataset, Scan, Scores, Sequence, read_scores};

use crate::{Result, TemporalError};

/// A scan that can be searched: at least one point, one remission per
/// point, all values finite.
pub fn validate_scan(what: &str, scan: &Scan) -> Result<()> {
    if scan.is_empty() {
        return Err(TemporalError::EmptyFrame {
            what: what.to_string(),
        });
    }
    if scan.remission.len() != scan.xyz.len() {
        return Err(TemporalError::Scan {
            what: what.to_string(),
            msg: format!(
                "{} points but {} remission values",
                scan.xyz.len(),
                scan.remission.len()
            ),
        });
    }
    if let Some(i) = scan.xyz.iter().zip(&scan.remission).position(|(p, r)| {
        !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite() && r.is_finite())
    }) {
        return Err(TemporalError::Scan {
            what: what.to_string(),
            msg: format!(
                "point {i} has a non-finite value ({:?}, remission {})",
                scan.xyz[i], scan.remission[i]
            ),
        });
    }
    Ok(())
}

/// Scores that fit a scan of `points` points: `points x q` values (q as
/// the label config says, when given), all finite. `what` names the source.
pub fn validate_scores(what: &str, points: usize, q: Option<usize>, scores: &Scores) -> Result<()> {
    let err = |msg: String| TemporalError::Scores {
        what: what.to_string(),
        msg,
    };
    if scores.n != points {
        return Err(err(format!(
            "{} score rows, but the scan has {points} points",
            scores.n
        )));
    }
    if scores.q == 0 {
        return Err(err("0 classes per point".into()));
    }
    if let Some(q) = q
        && scores.q != q
    {
        return Err(err(format!(
            "{} classes per point, but the label config has {q} train ids",
            scores.q
        )));
    }
    if scores.data.len() != scores.n * scores.q {
        return Err(err(format!(
            "{} values for shape {} x {}",
            scores.data.len(),
            scores.n,
            scores.q
        )));
    }
    if let Some(k) = scores.data.iter().position(|v| !v.is_finite()) {
        return Err(err(format!(
            "non-finite value {} at point {}, class {}",
            scores.data[k],
            k / scores.q,
            k % scores.q
        )));
    }
    Ok(())
}

/// Every class equally likely (1/q): the stand-in when no scores are given.
pub fn uniform_scores(n: usize, q: usize) -> Scores {
    Scores::new(n, q, vec![1.0 / q as f32; n * q])
}

/// Reads a frame's scan and its scores (`SCORES/sequences/XX/scores/
/// NNNNNN.npy`, checked: `N x q` for the scan's N points and the config's
/// q, finite), or uniform scores when `scores` is `None`. Errors name the
/// file.
pub fn load_frame(
    seq: &Sequence,
    scores: Option<&Dataset>,
    frame: u32,
    q: usize,
) -> Result<(Scan, Scores)> {
    let path = seq.scan_path(frame);
    let scan = seq.read_scan(frame)?;
    validate_scan(&path.display().to_string(), &scan)?;
    let sc = match scores {
        Some(root) => {
            let path = root.frame_path(&seq.id, "scores", frame, "npy");
            if !path.is_file() {
                return Err(TemporalError::NotFound {
                    path,
                    reason: format!(
                        "no scores for frame {frame} of sequence {} (expected this .npy file)",
                        seq.id
                    ),
                });
            }
            read_scores(&path, Some(scan.len()), Some(q))?
        }
        None => uniform_scores(scan.len(), q),
    };
    Ok((scan, sc))
}
