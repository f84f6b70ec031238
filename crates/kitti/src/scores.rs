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
    /// (the first one on ties).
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

/// Reads an `.npy` of shape `N x q`, float32 or float16 (either byte
/// order, C or Fortran layout). With `expected_rows` / `expected_q`, other
/// shapes are refused. Non-finite values are refused.
pub fn read_scores(
    path: &Path,
    expected_rows: Option<usize>,
    expected_q: Option<usize>,
) -> Result<Scores> {
    let err = |msg: String| KittiError::Scores {
        path: path.to_path_buf(),
        msg,
    };
    let bytes = std::fs::read(path).map_err(|e| KittiError::io(path, e))?;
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
    if let Some(classes) = expected_q
        && classes != q
    {
        return Err(err(format!(
            "{q} classes per point, but the label config has {classes} train ids"
        )));
    }
    let fortran = npy.order() == npyz::Order::Fortran;
    let dtype = match npy.dtype() {
        npyz::DType::Plain(t) => t.to_string(),
        other => return Err(err(format!("dtype {other:?}: expected float32 or float16"))),
    };
    let read_err = |e: std::io::Error| err(format!("data could not be read: {e}"));
    let flat: Vec<f32> = match &dtype[1..] {
        "f4" => npy.into_vec::<f32>().map_err(read_err)?,
        "f2" => npy
            .into_vec::<f16>()
            .map_err(read_err)?
            .into_iter()
            .map(f32::from)
            .collect(),
        _ => {
            return Err(err(format!(
                "dtype {dtype}: expected float32 (<f4) or float16 (<f2)"
            )));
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
