use std::io::Write;
use std::path::Path;

use half::f16;
use npyz::WriterBuilder;

use crate::{KittiError, Result, atomic_write};

/// Per-point class probabilities of one scan: `n` rows of `q` values in
/// train-id order, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Scores {
    pub n: usize,
    pub q: usize,
    pub data: Vec<f32>,
}

impl Scores {
    pub fn new(n: usize, q: usize, data: Vec<f32>) -> Scores {
        assert_eq!(data.len(), n * q, "scores data must hold n * q values");
        Scores { n, q, data }
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.q..(i + 1) * self.q]
    }

    /// The train id with the highest score among `classes` for each point
    /// (the first one on ties; [`argmax`] over a subset).
    pub fn argmax_among(&self, classes: &[usize]) -> Vec<usize> {
        (0..self.n)
            .map(|i| {
                let row = self.row(i);
                let mut best = classes[0];
                for &c in &classes[1..] {
                    if row[c] > row[best] {
                        best = c;
                    }
                }
                best
            })
            .collect()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScoreDtype {
    F32,
    F16,
}

/// How far a row's sum may be from 1 and still count as probabilities:
/// float16 rounding of 20 probabilities moves the sum by well under 1e-3.
pub const PROBABILITY_SUM_TOLERANCE: f32 = 1e-2;

/// Reads the class scores of one scan: an `.npy` of shape `N x q` (see
/// [`read_matrix`] for the dtypes accepted). If every row is a probability
/// distribution (each value in 0..=1, the row summing to 1 within
/// [`PROBABILITY_SUM_TOLERANCE`]) the values are used as they are;
/// otherwise the file is taken to hold logits and every row is replaced by
/// its softmax. The choice is per file, so the rows of one file are never
/// mixed. With `expected_rows` / `expected_q`, other shapes are refused.
pub fn read_scores(
    path: &Path,
    expected_rows: Option<usize>,
    expected_q: Option<usize>,
) -> Result<Scores> {
    let mut scores = read_npy(path, expected_rows, expected_q, |q, classes| {
        format!("{q} classes per point, but the label config has {classes} train ids")
    })?;
    if !are_probabilities(&scores) {
        crate::softmax_rows(&mut scores.data, scores.q);
    }
    Ok(scores)
}

/// Reads an `.npy` matrix of shape `N x C` as float32: float32, float16 or
/// float64 (converted; a float64 value beyond float32's range is refused),
/// either byte order, C or Fortran layout. Non-finite values are refused.
/// Values are returned as stored (no softmax): for features and other
/// matrices that are not class scores.
pub fn read_matrix(
    path: &Path,
    expected_rows: Option<usize>,
    expected_cols: Option<usize>,
) -> Result<Scores> {
    read_npy(path, expected_rows, expected_cols, |c, cols| {
        format!("{c} columns, expected {cols}")
    })
}

/// True when every row is a probability distribution.
pub fn are_probabilities(scores: &Scores) -> bool {
    scores.q > 0
        && scores.data.chunks_exact(scores.q).all(|row| {
            row.iter().all(|v| (0.0..=1.0).contains(v))
                && (row.iter().map(|v| *v as f64).sum::<f64>() - 1.0).abs()
                    <= PROBABILITY_SUM_TOLERANCE as f64
        })
}

/// The index of a row's largest value, the first on ties (0 for an empty
/// row): the one argmax over all classes.
#[inline]
pub fn argmax(row: &[f32]) -> usize {
    let mut best = 0;
    for c in 1..row.len() {
        if row[c] > row[best] {
            best = c;
        }
    }
    best
}

/// The valid train id (1..q: 0, unlabeled, is never chosen) with a row's
/// largest score, the first on ties: [`argmax`] of `row[1..]`, plus one.
#[inline]
pub fn valid_argmax(row: &[f32]) -> usize {
    1 + argmax(&row[1..])
}

/// Where the data of an `.npy` file starts: after the magic, the version,
/// the header length (2 bytes in version 1, 4 in versions 2 and 3) and the
/// header.
fn npy_data_offset(bytes: &[u8]) -> Option<usize> {
    let major = *bytes.get(6)?;
    let (len_bytes, fixed): (usize, usize) = if major == 1 { (2, 10) } else { (4, 12) };
    let raw = bytes.get(8..8 + len_bytes)?;
    let header_len = if len_bytes == 2 {
        u16::from_le_bytes([raw[0], raw[1]]) as usize
    } else {
        u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]) as usize
    };
    fixed.checked_add(header_len)
}

fn read_npy(
    path: &Path,
    expected_rows: Option<usize>,
    expected_cols: Option<usize>,
    cols_msg: impl Fn(usize, usize) -> String,
) -> Result<Scores> {
    let err = |msg: String| KittiError::Scores {
        path: path.to_path_buf(),
        msg,
    };
    let bytes = crate::read_file(path)?;
    let npy =
        npyz::NpyFile::new(&bytes[..]).map_err(|e| err(format!("not a valid .npy file: {e}")))?;
    let shape = npy.shape().to_vec();
    if shape.len() != 2 {
        return Err(err(format!(
            "shape {shape:?}: expected 2 dimensions (points x classes)"
        )));
    }
    let (n, q) = (shape[0] as usize, shape[1] as usize);
    if let Some(rows) = expected_rows
        && rows != n
    {
        return Err(err(format!("{n} rows, but the scan has {rows} points")));
    }
    if let Some(cols) = expected_cols
        && cols != q
    {
        return Err(err(cols_msg(q, cols)));
    }
    let fortran = npy.order() == npyz::Order::Fortran;
    let dtype = match npy.dtype() {
        npyz::DType::Plain(t) => t.to_string(),
        other => {
            return Err(err(format!(
                "dtype {other:?}: expected float32, float16 or float64"
            )));
        }
    };
    let (order, kind) = dtype.split_at(1);
    let item_bytes = match kind {
        "f4" => 4,
        "f2" => 2,
        "f8" => 8,
        _ => 0,
    };
    if item_bytes == 0 || !matches!(order, "<" | ">") {
        return Err(err(format!(
            "dtype {dtype}: expected float32 (<f4, >f4), float16 (<f2, >f2) or float64 (<f8, >f8)"
        )));
    }
    // Checked before any value is read, so that a header claiming a huge
    // shape allocates nothing.
    let claimed = (n as u64)
        .checked_mul(q as u64)
        .and_then(|v| v.checked_mul(item_bytes));
    let present = npy_data_offset(&bytes)
        .and_then(|o| bytes.len().checked_sub(o))
        .unwrap_or(0) as u64;
    if claimed != Some(present) {
        return Err(err(format!(
            "the header claims {n} x {q} values of {item_bytes} bytes, but the file holds {present} bytes of data"
        )));
    }
    let read_err = |e: std::io::Error| err(format!("data could not be read: {e}"));
    let flat: Vec<f32> = match kind {
        "f4" => npy.into_vec::<f32>().map_err(read_err)?,
        "f2" => npy
            .into_vec::<f16>()
            .map_err(read_err)?
            .into_iter()
            .map(f32::from)
            .collect(),
        _ => {
            let wide = npy.into_vec::<f64>().map_err(read_err)?;
            if let Some(k) = wide
                .iter()
                .position(|v| v.is_finite() && v.abs() > f32::MAX as f64)
            {
                return Err(err(format!(
                    "value {} at point {}, class {} is beyond float32's range",
                    wide[k],
                    k / q.max(1),
                    k % q.max(1)
                )));
            }
            wide.into_iter().map(|v| v as f32).collect()
        }
    };
    if flat.len() != n * q {
        return Err(err(format!("{} values for shape {n} x {q}", flat.len())));
    }
    let data = if fortran {
        let mut data = vec![0.0; n * q];
        for c in 0..q {
            for i in 0..n {
                data[i * q + c] = flat[c * n + i];
            }
        }
        data
    } else {
        flat
    };
    if let Some(k) = data.iter().position(|v| !v.is_finite()) {
        return Err(err(format!(
            "non-finite value {} at point {}, class {}",
            data[k],
            k / q.max(1),
            k % q.max(1)
        )));
    }
    Ok(Scores { n, q, data })
}

pub fn write_scores(path: &Path, scores: &Scores, dtype: ScoreDtype) -> Result<()> {
    let shape = [scores.n as u64, scores.q as u64];
    atomic_write(path, |w: &mut dyn Write| {
        match dtype {
            ScoreDtype::F32 => {
                let mut out = npyz::WriteOptions::<f32>::new()
                    .default_dtype()
                    .shape(&shape)
                    .writer(w)
                    .begin_nd()?;
                out.extend(scores.data.iter().copied())?;
                out.finish()?;
            }
            ScoreDtype::F16 => {
                let mut out = npyz::WriteOptions::<f16>::new()
                    .default_dtype()
                    .shape(&shape)
                    .writer(w)
                    .begin_nd()?;
                out.extend(scores.data.iter().map(|v| f16::from_f32(*v)))?;
                out.finish()?;
            }
        }
        Ok(())
    })
}
