//! The safetensors container (8-byte little-endian header length, a JSON
//! header, then the tensor data), parsed with checks before a framework
//! sees it, and rewritten canonically so that the same weights always give
//! the same bytes.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde_json::Value;

use crate::{KittiError, Result};

/// safetensors' own limit on the JSON header.
pub const MAX_HEADER_BYTES: u64 = 100 << 20;

/// One tensor's entry in the header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    pub dtype: String,
    pub shape: Vec<u64>,
    /// Byte range in the data section, `begin..end`.
    pub begin: u64,
    pub end: u64,
}

/// A checked header: every tensor's range lies in the data section, fits
/// its dtype and shape, and the ranges tile the data without gaps or
/// overlaps.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SafetensorsHeader {
    pub metadata: BTreeMap<String, String>,
    pub tensors: BTreeMap<String, TensorInfo>,
    /// Where the data section starts in the file.
    pub data_start: usize,
}

fn dtype_bytes(dtype: &str) -> Option<u64> {
    Some(match dtype {
        "BOOL" | "U8" | "I8" | "F8_E5M2" | "F8_E4M3" => 1,
        "U16" | "I16" | "F16" | "BF16" => 2,
        "U32" | "I32" | "F32" => 4,
        "U64" | "I64" | "F64" => 8,
        _ => return None,
    })
}

/// Parses and checks the header of safetensors `bytes`; `path` names the
/// file in errors. Nothing is allocated from the sizes the header claims:
/// they are compared with the bytes actually present first.
pub fn parse_safetensors_header(path: &Path, bytes: &[u8]) -> Result<SafetensorsHeader> {
    let err = |msg: String| KittiError::Safetensors {
        path: path.to_path_buf(),
        msg,
    };
    let Some(len) = bytes.get(..8) else {
        return Err(err(format!(
            "{} bytes, shorter than the 8-byte header length",
            bytes.len()
        )));
    };
    let header_len = u64::from_le_bytes(len.try_into().unwrap());
    let available = bytes.len() as u64 - 8;
    if header_len > available || header_len > MAX_HEADER_BYTES {
        return Err(err(format!(
            "the header claims {header_len} bytes, but the file has {available} after the length (limit {MAX_HEADER_BYTES})"
        )));
    }
    let data_start = 8 + header_len as usize;
    let text = std::str::from_utf8(&bytes[8..data_start])
        .map_err(|_| err("the header is not UTF-8".into()))?;
    let json: Value =
        serde_json::from_str(text).map_err(|e| err(format!("the header is not JSON: {e}")))?;
    let Value::Object(entries) = json else {
        return Err(err("the header is not a JSON object".into()));
    };
    let data_len = available - header_len;
    let mut metadata = BTreeMap::new();
    let mut tensors = BTreeMap::new();
    for (name, entry) in entries {
        if name == "__metadata__" {
            let Value::Object(m) = entry else {
                return Err(err("__metadata__ is not an object".into()));
            };
            for (k, v) in m {
                let Value::String(v) = v else {
                    return Err(err(format!("metadata {k:?} is not a string")));
                };
                metadata.insert(k, v);
            }
            continue;
        }
        let bad = |what: &str| err(format!("tensor {name:?}: {what}"));
        let dtype = entry
            .get("dtype")
            .and_then(Value::as_str)
            .ok_or_else(|| bad("no dtype"))?
            .to_string();
        let item = dtype_bytes(&dtype).ok_or_else(|| bad(&format!("unknown dtype {dtype}")))?;
        let shape = entry
            .get("shape")
            .and_then(Value::as_array)
            .ok_or_else(|| bad("no shape"))?
            .iter()
            .map(Value::as_u64)
            .collect::<Option<Vec<u64>>>()
            .ok_or_else(|| bad("shape is not a list of sizes"))?;
        let offsets = entry
            .get("data_offsets")
            .and_then(Value::as_array)
            .and_then(|o| match o.as_slice() {
                [a, b] => Some((a.as_u64()?, b.as_u64()?)),
                _ => None,
            })
            .ok_or_else(|| bad("data_offsets is not [begin, end]"))?;
        let (begin, end) = offsets;
        if begin > end || end > data_len {
            return Err(bad(&format!(
                "data_offsets [{begin}, {end}] outside the {data_len} data bytes"
            )));
        }
        let size = shape
            .iter()
            .try_fold(item, |acc, d| acc.checked_mul(*d))
            .ok_or_else(|| bad("shape overflows"))?;
        if size != end - begin {
            return Err(bad(&format!(
                "shape {shape:?} of {dtype} needs {size} bytes, data_offsets give {}",
                end - begin
            )));
        }
        tensors.insert(
            name,
            TensorInfo {
                dtype,
                shape,
                begin,
                end,
            },
        );
    }
    let mut ranges: Vec<(u64, u64)> = tensors.values().map(|t| (t.begin, t.end)).collect();
    ranges.sort_unstable();
    let mut at = 0;
    for (begin, end) in ranges {
        if begin != at {
            return Err(err(format!(
                "tensor data is not contiguous: a range starts at {begin}, expected {at}"
            )));
        }
        at = end;
    }
    if at != data_len {
        return Err(err(format!(
            "the tensors cover {at} of the {data_len} data bytes"
        )));
    }
    Ok(SafetensorsHeader {
        metadata,
        tensors,
        data_start,
    })
}

/// The same tensors and metadata in one canonical byte layout: metadata
/// keys and tensors in name order, the data laid out in that order, the
/// header padded with spaces to a multiple of 8. Serialisers that keep
/// metadata in a hash map (burn's) otherwise give different bytes for the
/// same weights, so a run's checksum would not be reproducible.
pub fn canonical_safetensors(path: &Path, bytes: &[u8]) -> Result<Vec<u8>> {
    let header = parse_safetensors_header(path, bytes)?;
    let quote = |s: &str| serde_json::to_string(s).expect("strings serialise");
    let mut json = String::from("{");
    if !header.metadata.is_empty() {
        json.push_str("\"__metadata__\":{");
        for (k, (key, value)) in header.metadata.iter().enumerate() {
            if k > 0 {
                json.push(',');
            }
            write!(json, "{}:{}", quote(key), quote(value)).unwrap();
        }
        json.push('}');
    }
    let data = &bytes[header.data_start..];
    let mut out_data = Vec::with_capacity(data.len());
    for (name, t) in &header.tensors {
        if json.len() > 1 {
            json.push(',');
        }
        let begin = out_data.len();
        out_data.extend_from_slice(&data[t.begin as usize..t.end as usize]);
        let shape: Vec<String> = t.shape.iter().map(u64::to_string).collect();
        write!(
            json,
            "{}:{{\"dtype\":{},\"shape\":[{}],\"data_offsets\":[{begin},{}]}}",
            quote(name),
            quote(&t.dtype),
            shape.join(","),
            out_data.len()
        )
        .unwrap();
    }
    json.push('}');
    while !json.len().is_multiple_of(8) {
        json.push(' ');
    }
    let mut out = Vec::with_capacity(8 + json.len() + out_data.len());
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(json.as_bytes());
    out.extend_from_slice(&out_data);
    Ok(out)
}
