//! PointCloud2 to points and scores, and the refined cloud back to a
//! PointCloud2: fields read by name and offset, whatever their order,
//! datatype, padding and byte order.

use p2net_kitti::{Scan, Scores, are_probabilities, softmax_rows};

use crate::msg::{Datatype, Header, PointCloud2, PointField, encode_pointcloud2};

/// Where a cloud's per-point class scores are (`--score-fields`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ScoreFields {
    /// One float field per class: `PREFIX0`, `PREFIX1`, ... (`prob_0`..).
    Prefixed(String),
    /// One field with count q.
    Single(String),
}

impl Default for ScoreFields {
    fn default() -> ScoreFields {
        ScoreFields::Prefixed("prob_".into())
    }
}

impl std::str::FromStr for ScoreFields {
    type Err = std::convert::Infallible;

    /// `prob_*`: fields `prob_0`..; any other name: one field with count q.
    fn from_str(s: &str) -> Result<ScoreFields, Self::Err> {
        Ok(match s.strip_suffix('*') {
            Some(prefix) => ScoreFields::Prefixed(prefix.into()),
            None => ScoreFields::Single(s.into()),
        })
    }
}

impl std::fmt::Display for ScoreFields {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ScoreFields::Prefixed(p) => write!(f, "{p}*"),
            ScoreFields::Single(s) => f.write_str(s),
        }
    }
}

/// What is wrong with a cloud; [`crate::BagError`] adds file, topic and
/// message index.
#[derive(Debug, Clone, PartialEq)]
pub enum CloudProblem {
    NoCoordinate { axis: &'static str },
    Layout(String),
    NoScores { what: String },
    ScoreCount { found: usize },
}

type Getter = fn(&[u8]) -> f64;

/// One field's reader: the first element's value as f64 (exact for
/// every datatype but 64-bit integers, which PointField has none of).
#[derive(Clone, Copy)]
struct FieldReader {
    offset: usize,
    size: usize,
    get: Getter,
}

fn getter(dt: Datatype, big: bool) -> Getter {
    macro_rules! g {
        ($t:ty, $n:expr) => {
            if big {
                |b: &[u8]| <$t>::from_be_bytes(b[..$n].try_into().unwrap()) as f64
            } else {
                |b: &[u8]| <$t>::from_le_bytes(b[..$n].try_into().unwrap()) as f64
            }
        };
    }
    match dt {
        Datatype::Int8 => |b: &[u8]| b[0] as i8 as f64,
        Datatype::Uint8 => |b: &[u8]| b[0] as f64,
        Datatype::Int16 => g!(i16, 2),
        Datatype::Uint16 => g!(u16, 2),
        Datatype::Int32 => g!(i32, 4),
        Datatype::Uint32 => g!(u32, 4),
        Datatype::Float32 => g!(f32, 4),
        Datatype::Float64 => g!(f64, 8),
    }
}

/// Checks one field against the cloud's point_step and makes its reader.
fn field_reader(
    cloud: &PointCloud2,
    field: &PointField,
    element: u32,
) -> Result<FieldReader, CloudProblem> {
    let dt = Datatype::from_code(field.datatype).ok_or_else(|| {
        CloudProblem::Layout(format!(
            "field {:?} has datatype {}, not one of 1 (INT8) .. 8 (FLOAT64)",
            field.name, field.datatype
        ))
    })?;
    let size = dt.size();
    let offset = field.offset as usize + element as usize * size;
    let end = field.offset as usize + field.count.max(1) as usize * size;
    if end > cloud.point_step as usize {
        return Err(CloudProblem::Layout(format!(
            "point_step {} is smaller than its fields (field {:?} ends at byte {end})",
            cloud.point_step, field.name
        )));
    }
    Ok(FieldReader {
        offset,
        size,
        get: getter(dt, cloud.is_bigendian),
    })
}

/// Checks rows and steps against the data; the byte offset of each point
/// comes from [`point_offsets`].
fn check_extent(cloud: &PointCloud2) -> Result<(), CloudProblem> {
    let point_step = cloud.point_step as usize;
    let row_step = cloud.row_step as usize;
    if cloud.width as usize * point_step > row_step {
        return Err(CloudProblem::Layout(format!(
            "row_step {row_step} is smaller than width {} x point_step {point_step}",
            cloud.width
        )));
    }
    let need = cloud.height as usize * row_step;
    if cloud.data.len() < need {
        return Err(CloudProblem::Layout(format!(
            "data has {} bytes, height {} x row_step {row_step} needs {need}",
            cloud.data.len(),
            cloud.height
        )));
    }
    if point_step == 0 && cloud.points() > 0 {
        return Err(CloudProblem::Layout("point_step is 0".into()));
    }
    Ok(())
}

/// The byte offset of every point in row-major order (rows of organized
/// clouds may carry padding: row_step > width * point_step).
fn point_offsets(cloud: &PointCloud2) -> impl Iterator<Item = usize> + use<> {
    let (w, ps, rs) = (
        cloud.width as usize,
        cloud.point_step as usize,
        cloud.row_step as usize,
    );
    (0..cloud.height as usize).flat_map(move |r| (0..w).map(move |c| r * rs + c * ps))
}

/// A cloud's points: every point (NaN ones included, as the output cloud
/// keeps them), and which are finite (what the refiner and the `.bin` get).
#[derive(Clone, Debug, Default)]
pub struct CloudPoints {
    pub header: Header,
    /// x, y, z of every point, row-major (organized clouds flattened).
    pub xyz: Vec<[f32; 3]>,
    /// Intensity of every point; 0 where the cloud has no such field.
    pub intensity: Vec<f32>,
    /// Indices of the points with finite x, y, z and intensity.
    pub kept: Vec<u32>,
}

impl CloudPoints {
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }

    /// The finite points as a scan (x, y, z, intensity as remission).
    pub fn scan(&self) -> Scan {
        if self.kept.len() == self.xyz.len() {
            return Scan {
                xyz: self.xyz.clone(),
                remission: self.intensity.clone(),
            };
        }
        Scan {
            xyz: self.kept.iter().map(|&i| self.xyz[i as usize]).collect(),
            remission: self
                .kept
                .iter()
                .map(|&i| self.intensity[i as usize])
                .collect(),
        }
    }
}

/// The names intensity goes by in drivers' clouds, in order of preference.
const INTENSITY_NAMES: [&str; 3] = ["intensity", "remission", "i"];

/// Reads x, y, z and intensity of every point.
pub fn cloud_points(cloud: &PointCloud2) -> Result<CloudPoints, CloudProblem> {
    check_extent(cloud)?;
    let mut axes = [None; 3];
    for (k, axis) in ["x", "y", "z"].into_iter().enumerate() {
        let f = cloud
            .field(axis)
            .ok_or(CloudProblem::NoCoordinate { axis })?;
        axes[k] = Some(field_reader(cloud, f, 0)?);
    }
    let [x, y, z] = axes.map(|a| a.expect("all three set"));
    let intensity = INTENSITY_NAMES
        .iter()
        .find_map(|n| cloud.field(n))
        .map(|f| field_reader(cloud, f, 0))
        .transpose()?;
    let n = cloud.points();
    let mut out = CloudPoints {
        header: cloud.header.clone(),
        xyz: Vec::with_capacity(n),
        intensity: Vec::with_capacity(n),
        kept: Vec::with_capacity(n),
    };
    let data = cloud.data;
    let read = |r: &FieldReader, at: usize| (r.get)(&data[at + r.offset..at + r.offset + r.size]);
    // Fast path: float32 coordinates in the host's (little-endian) order.
    let fast = !cloud.is_bigendian && is_f32(cloud);
    for (i, at) in point_offsets(cloud).enumerate() {
        let p = if fast {
            [x, y, z].map(|r| f32::from_le_bytes(data[at + r.offset..][..4].try_into().unwrap()))
        } else {
            [
                read(&x, at) as f32,
                read(&y, at) as f32,
                read(&z, at) as f32,
            ]
        };
        let v = intensity.as_ref().map_or(0.0, |r| read(r, at) as f32);
        if p.iter().all(|c| c.is_finite()) && v.is_finite() {
            out.kept.push(i as u32);
        }
        out.xyz.push(p);
        out.intensity.push(v);
    }
    Ok(out)
}

fn is_f32(cloud: &PointCloud2) -> bool {
    ["x", "y", "z"].iter().all(|n| {
        cloud
            .field(n)
            .is_some_and(|f| f.datatype == Datatype::Float32 as u8)
    })
}

/// The class scores of the `kept` points, `kept.len() x q`, from the
/// cloud's score fields; rows that are not probabilities (logits) get
/// their softmax, as `p2net_kitti::read_scores` does for a file.
pub fn cloud_scores(
    cloud: &PointCloud2,
    kept: &[u32],
    fields: &ScoreFields,
    q: usize,
) -> Result<Scores, CloudProblem> {
    let readers: Vec<FieldReader> = match fields {
        ScoreFields::Prefixed(prefix) => {
            let found: Vec<&PointField> = (0..)
                .map_while(|c| cloud.field(&format!("{prefix}{c}")))
                .collect();
            if found.is_empty() {
                return Err(CloudProblem::NoScores {
                    what: format!("{prefix}0..{prefix}{}", q.saturating_sub(1)),
                });
            }
            if found.len() != q {
                return Err(CloudProblem::ScoreCount { found: found.len() });
            }
            found
                .into_iter()
                .map(|f| field_reader(cloud, f, 0))
                .collect::<Result<_, _>>()?
        }
        ScoreFields::Single(name) => {
            let f = cloud.field(name).ok_or_else(|| CloudProblem::NoScores {
                what: format!("{name:?}"),
            })?;
            if f.count as usize != q {
                return Err(CloudProblem::ScoreCount {
                    found: f.count as usize,
                });
            }
            (0..f.count)
                .map(|e| field_reader(cloud, f, e))
                .collect::<Result<_, _>>()?
        }
    };
    let (w, ps, rs) = (
        cloud.width as usize,
        cloud.point_step as usize,
        cloud.row_step as usize,
    );
    let data = cloud.data;
    let mut values = Vec::with_capacity(kept.len() * q);
    // Fast path: float32 in the host's order, one after the other.
    let contiguous = !cloud.is_bigendian
        && readers
            .windows(2)
            .all(|p| p[1].offset == p[0].offset + 4 && p[0].size == 4)
        && readers.iter().all(|r| r.size == 4)
        && score_fields_f32(cloud, fields);
    for &i in kept {
        let i = i as usize;
        let at = (i / w.max(1)) * rs + (i % w.max(1)) * ps;
        if contiguous {
            let base = at + readers[0].offset;
            values.extend(
                data[base..base + 4 * q]
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes(b.try_into().unwrap())),
            );
        } else {
            values.extend(
                readers
                    .iter()
                    .map(|r| (r.get)(&data[at + r.offset..at + r.offset + r.size]) as f32),
            );
        }
    }
    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
        return Err(CloudProblem::Layout(format!(
            "score {} of point {} is not finite",
            k % q,
            kept[k / q]
        )));
    }
    let mut scores = Scores::new(kept.len(), q, values);
    if !are_probabilities(&scores) {
        softmax_rows(&mut scores.data, q);
    }
    Ok(scores)
}

fn score_fields_f32(cloud: &PointCloud2, fields: &ScoreFields) -> bool {
    let f32_code = Datatype::Float32 as u8;
    match fields {
        ScoreFields::Prefixed(p) => (0..)
            .map_while(|c| cloud.field(&format!("{p}{c}")))
            .all(|f| f.datatype == f32_code),
        ScoreFields::Single(n) => cloud.field(n).is_some_and(|f| f.datatype == f32_code),
    }
}

/// The fields of the refined cloud: x, y, z, intensity (float32), `label`
/// (uint32, raw SemanticKITTI id), `confidence` (float32), 24 bytes a point.
pub fn refined_fields() -> Vec<PointField> {
    let f = |name: &str, offset, datatype: Datatype| PointField {
        name: name.into(),
        offset,
        datatype: datatype as u8,
        count: 1,
    };
    vec![
        f("x", 0, Datatype::Float32),
        f("y", 4, Datatype::Float32),
        f("z", 8, Datatype::Float32),
        f("intensity", 12, Datatype::Float32),
        f("label", 16, Datatype::Uint32),
        f("confidence", 20, Datatype::Float32),
    ]
}

/// Encodes the refined cloud: every input point, the kept ones with their
/// label and confidence, the others (NaN) with label 0 and confidence 0.
/// An organized input stays organized (same height and width).
pub fn encode_refined(
    points: &CloudPoints,
    height: u32,
    width: u32,
    labels: &[u32],
    confidence: &[f32],
) -> Vec<u8> {
    debug_assert_eq!(labels.len(), points.kept.len());
    let n = points.len();
    let mut label_of = vec![0u32; n];
    let mut conf_of = vec![0f32; n];
    for (k, &i) in points.kept.iter().enumerate() {
        label_of[i as usize] = labels[k];
        conf_of[i as usize] = confidence[k];
    }
    let (height, width) = if height as usize * width as usize == n {
        (height, width)
    } else {
        (1, n as u32)
    };
    encode_pointcloud2(
        &points.header,
        height,
        width,
        &refined_fields(),
        24,
        points.kept.len() == n,
        |data| {
            for (i, out) in data.chunks_exact_mut(24).enumerate() {
                let p = points.xyz[i];
                out[0..4].copy_from_slice(&p[0].to_le_bytes());
                out[4..8].copy_from_slice(&p[1].to_le_bytes());
                out[8..12].copy_from_slice(&p[2].to_le_bytes());
                out[12..16].copy_from_slice(&points.intensity[i].to_le_bytes());
                out[16..20].copy_from_slice(&label_of[i].to_le_bytes());
                out[20..24].copy_from_slice(&conf_of[i].to_le_bytes());
            }
        },
    )
}
