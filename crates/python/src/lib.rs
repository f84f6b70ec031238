//! `import p2net`: the online [`p2net_refiner::Refiner`], the SemanticKITTI
//! readers and writers of `p2net_kitti` and the official metric of
//! `p2net_metrics`, on numpy arrays. The Python layer
//! (`python/p2net/__init__.py`) re-exports this module `p2net._p2net`;
//! the signatures and docs an editor shows are in `__init__.pyi`.
//!
//! Errors: a file that cannot be read or written raises `OSError`, any
//! other bad input `ValueError`, with the message `p2net` prints.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use glam::DMat4;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods,
};
use p2net_kitti::{KittiError, LabelConfig, Scan, ScoreDtype, Scores};
use p2net_metrics::{ConfusionMatrix, EvalError, add_raw_labels};
use p2net_refiner::{InputFrame, Method, RefinerError, RefinerOptions, world_from_velo_kitti};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// One refined frame for Python: raw label ids and refined probabilities.
type Refined<'py> = (Bound<'py, PyArray1<u32>>, Bound<'py, PyArray2<f32>>);

fn value_error(msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(msg.to_string())
}

fn kitti_error(e: KittiError) -> PyErr {
    if e.is_io() {
        PyOSError::new_err(e.to_string())
    } else {
        value_error(e)
    }
}

fn refiner_error(e: RefinerError) -> PyErr {
    if e.is_io() {
        PyOSError::new_err(e.to_string())
    } else {
        value_error(e)
    }
}

fn eval_error(e: EvalError) -> PyErr {
    match e {
        EvalError::Kitti(k) => kitti_error(k),
        e => value_error(e),
    }
}

/// A float32 or float64 numpy array as float32 values in C order, with its
/// shape. `name` names the argument in errors.
fn floats(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(Vec<f32>, Vec<usize>)> {
    if let Ok(a) = obj.cast::<PyArrayDyn<f32>>() {
        let ro = a.readonly();
        return Ok((ro.as_array().iter().copied().collect(), a.shape().to_vec()));
    }
    if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        let ro = a.readonly();
        return Ok((
            ro.as_array().iter().map(|&v| v as f32).collect(),
            a.shape().to_vec(),
        ));
    }
    Err(value_error(format!(
        "{name}: expected a float32 or float64 numpy array, got {}",
        describe(obj)
    )))
}

/// A 4x4 (or 3x4, padded with `[0 0 0 1]`) float numpy array as a DMat4.
fn matrix(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<DMat4> {
    let (values, shape): (Vec<f64>, Vec<usize>) = if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        let ro = a.readonly();
        (ro.as_array().iter().copied().collect(), a.shape().to_vec())
    } else if let Ok(a) = obj.cast::<PyArrayDyn<f32>>() {
        let ro = a.readonly();
        (
            ro.as_array().iter().map(|&v| v as f64).collect(),
            a.shape().to_vec(),
        )
    } else {
        return Err(value_error(format!(
            "{name}: expected a 4x4 float64 numpy array, got {}",
            describe(obj)
        )));
    };
    if shape != [4, 4] && shape != [3, 4] {
        return Err(value_error(format!(
            "{name}: shape {shape:?}, expected (4, 4) or (3, 4)"
        )));
    }
    let mut rows = [[0.0f64; 4]; 4];
    rows[3] = [0.0, 0.0, 0.0, 1.0];
    for (i, v) in values.iter().enumerate() {
        rows[i / 4][i % 4] = *v;
    }
    Ok(DMat4::from_cols_array_2d(&rows).transpose())
}

/// Raw label ids (uint32, or any integer array with values in 0..2^32).
fn labels(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<u32>> {
    if let Ok(a) = obj.cast::<PyArrayDyn<u32>>() {
        return Ok(a.readonly().as_array().iter().copied().collect());
    }
    macro_rules! try_int {
        ($t:ty) => {
            if let Ok(a) = obj.cast::<PyArrayDyn<$t>>() {
                let ro = a.readonly();
                return ro
                    .as_array()
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| {
                        u32::try_from(v).map_err(|_| {
                            value_error(format!("{name}: entry {i} = {v} is not a uint32 label"))
                        })
                    })
                    .collect();
            }
        };
    }
    try_int!(i64);
    try_int!(i32);
    try_int!(u64);
    try_int!(i16);
    Err(value_error(format!(
        "{name}: expected an integer numpy array of raw label ids, got {}",
        describe(obj)
    )))
}

fn describe(obj: &Bound<'_, PyAny>) -> String {
    if let Ok(a) = obj.cast::<numpy::PyUntypedArray>() {
        format!("an array of dtype {}", a.dtype())
    } else {
        obj.get_type()
            .name()
            .map_or_else(|_| "an object".into(), |n| n.to_string())
    }
}

/// `weights="best"` or `"last"`.
fn which(weights: &str) -> PyResult<p2net_infer::Which> {
    weights
        .parse()
        .map_err(|e| value_error(format!("weights: {e}")))
}

fn label_config(config: Option<PathBuf>) -> PyResult<LabelConfig> {
    match config {
        Some(p) => LabelConfig::from_path(&p).map_err(kitti_error),
        None => Ok(LabelConfig::semantic_kitti()),
    }
}

fn scan_from(values: Vec<f32>, shape: &[usize], name: &str) -> PyResult<Scan> {
    if shape.len() != 2 || (shape[1] != 4 && shape[1] != 3) {
        return Err(value_error(format!(
            "{name}: shape {shape:?}, expected (N, 4) (x, y, z, remission) or (N, 3)"
        )));
    }
    let c = shape[1];
    let xyz = values.chunks_exact(c).map(|r| [r[0], r[1], r[2]]).collect();
    let remission = if c == 4 {
        values.chunks_exact(4).map(|r| r[3]).collect()
    } else {
        vec![0.0; shape[0]]
    };
    Ok(Scan { xyz, remission })
}

fn scores_from(values: Vec<f32>, shape: &[usize], name: &str) -> PyResult<Scores> {
    if shape.len() != 2 {
        return Err(value_error(format!(
            "{name}: shape {shape:?}, expected (N, q) class probabilities"
        )));
    }
    Ok(Scores::new(shape[0], shape[1], values))
}

fn scores_array<'py>(py: Python<'py>, s: Scores) -> Bound<'py, PyArray2<f32>> {
    Array2::from_shape_vec((s.n, s.q), s.data)
        .expect("n x q values")
        .into_pyarray(py)
}

/// The online refiner (see `p2net.Refiner` in `__init__.pyi`).
#[pyclass(name = "Refiner", module = "p2net")]
struct PyRefiner {
    inner: Mutex<p2net_refiner::Refiner>,
}

impl PyRefiner {
    fn lock(&self) -> std::sync::MutexGuard<'_, p2net_refiner::Refiner> {
        // A panic inside a push leaves no half-made state worth refusing.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[pymethods]
impl PyRefiner {
    #[new]
    // The keyword arguments of the Python constructor, one per option.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (run_dir=None, method="p2net", device="cpu", weights="best", prev=2, max_dist=0.5, config=None, precision="fp32", skip="off"))]
    fn new(
        py: Python<'_>,
        run_dir: Option<PathBuf>,
        method: &str,
        device: &str,
        weights: &str,
        prev: usize,
        max_dist: f32,
        config: Option<PathBuf>,
        precision: &str,
        skip: &str,
    ) -> PyResult<PyRefiner> {
        let method: Method = method.parse().map_err(refiner_error)?;
        let fast = p2net_infer::InferenceOptions {
            precision: precision
                .parse()
                .map_err(|e| value_error(format!("precision: {e}")))?,
            skip: skip
                .parse()
                .map_err(|e| value_error(format!("skip: {e}")))?,
        };
        let weights = which(weights)?;
        let options = RefinerOptions {
            method,
            device: device.to_string(),
            weights,
            prev,
            max_dist,
            config: label_config(config)?,
            fast,
            ..RefinerOptions::default()
        };
        let refiner = py
            .detach(|| p2net_refiner::Refiner::load(run_dir.as_deref(), options))
            .map_err(refiner_error)?;
        Ok(PyRefiner {
            inner: Mutex::new(refiner),
        })
    }

    /// Refines the next frame: `(labels, probs)`. `pose=None`: the
    /// refiner's LiDAR odometry estimates it from the points (see `pose()`).
    #[pyo3(signature = (points, probs, pose=None, tr=None))]
    fn push<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
        probs: &Bound<'py, PyAny>,
        pose: Option<&Bound<'py, PyAny>>,
        tr: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Refined<'py>> {
        let (pv, ps) = floats(points, "points")?;
        let scan = scan_from(pv, &ps, "points")?;
        let (sv, ss) = floats(probs, "probs")?;
        let scores = scores_from(sv, &ss, "probs")?;
        let input = match pose {
            Some(pose) => {
                let mut world_from_velo = matrix(pose, "pose")?;
                if let Some(tr) = tr {
                    world_from_velo = world_from_velo_kitti(world_from_velo, matrix(tr, "tr")?);
                }
                InputFrame::new(scan, scores, world_from_velo)
            }
            None if tr.is_some() => {
                return Err(value_error(
                    "tr: given without a pose (it converts a camera-frame pose)",
                ));
            }
            None => InputFrame::without_pose(scan, scores),
        };
        let refined = py
            .detach(|| self.lock().push(input))
            .map_err(refiner_error)?;
        Ok((
            Array1::from(refined.labels).into_pyarray(py),
            scores_array(py, refined.probs),
        ))
    }

    /// Milliseconds the last ``push`` spent per stage, as ``p2net bench``
    /// names them: ``align``, ``nn`` (of it ``nn_build`` and
    /// ``nn_query``, which overlap), ``skip`` (deciding which points the
    /// skip rule leaves to their own scores), ``features`` and
    /// ``network``; ``None``
    /// before the first push and for the methods without a history stage.
    fn timing<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(t) = self.lock().last_times() else {
            return Ok(None);
        };
        let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
        let d = PyDict::new(py);
        d.set_item("align", ms(t.history.align))?;
        d.set_item("nn", ms(t.history.nn))?;
        d.set_item("nn_build", ms(t.history.nn_build))?;
        d.set_item("nn_query", ms(t.history.nn_query))?;
        d.set_item("skip", ms(t.history.skip))?;
        d.set_item("features", ms(t.history.features))?;
        d.set_item("network", t.network_seconds * 1e3)?;
        Ok(Some(d))
    }

    /// The last pushed frame's pose (`world_from_velo`, 4 x 4): the one
    /// given, or the odometry's estimate; `None` before the first push.
    fn pose<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        let p = self.lock().pose()?;
        let rows = Array2::from_shape_vec((4, 4), p.transpose().to_cols_array().to_vec())
            .expect("16 values");
        Some(rows.into_pyarray(py))
    }

    /// Forgets the previous frames and the odometry's map (a new sequence
    /// starts).
    fn reset(&self) {
        self.lock().reset();
    }

    #[getter]
    fn method(&self) -> String {
        self.lock().method().name().to_string()
    }

    #[getter]
    fn num_classes(&self) -> usize {
        self.lock().num_classes()
    }

    #[getter]
    fn prev_frames(&self) -> usize {
        self.lock().prev_frames()
    }

    #[getter]
    fn pushed(&self) -> usize {
        self.lock().pushed()
    }

    fn __repr__(&self) -> String {
        let r = self.lock();
        format!(
            "p2net.Refiner(method={:?}, num_classes={}, prev_frames={}, pushed={})",
            r.method().name(),
            r.num_classes(),
            r.prev_frames(),
            r.pushed()
        )
    }
}

#[pyfunction]
fn read_scan<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let scan = py
        .detach(|| p2net_kitti::read_scan(&path))
        .map_err(kitti_error)?;
    let mut v = Vec::with_capacity(scan.len() * 4);
    for (p, r) in scan.xyz.iter().zip(&scan.remission) {
        v.extend_from_slice(&[p[0], p[1], p[2], *r]);
    }
    Ok(Array2::from_shape_vec((scan.len(), 4), v)
        .expect("n x 4")
        .into_pyarray(py))
}

#[pyfunction]
fn write_scan(py: Python<'_>, path: PathBuf, points: &Bound<'_, PyAny>) -> PyResult<()> {
    let (v, s) = floats(points, "points")?;
    if s.len() != 2 || s[1] != 4 {
        return Err(value_error(format!(
            "points: shape {s:?}, expected (N, 4) (x, y, z, remission)"
        )));
    }
    let scan = scan_from(v, &s, "points")?;
    py.detach(|| p2net_kitti::write_scan(&path, &scan))
        .map_err(kitti_error)
}

#[pyfunction]
#[pyo3(signature = (path, points=None))]
fn read_labels<'py>(
    py: Python<'py>,
    path: PathBuf,
    points: Option<usize>,
) -> PyResult<Bound<'py, PyArray1<u32>>> {
    let l = py
        .detach(|| p2net_kitti::read_labels(&path, points))
        .map_err(kitti_error)?;
    Ok(Array1::from(l).into_pyarray(py))
}

#[pyfunction]
fn write_labels(py: Python<'_>, path: PathBuf, labels: &Bound<'_, PyAny>) -> PyResult<()> {
    let l = self::labels(labels, "labels")?;
    py.detach(|| p2net_kitti::write_labels(&path, &l))
        .map_err(kitti_error)
}

#[pyfunction]
#[pyo3(signature = (path, points=None, num_classes=None))]
fn read_scores<'py>(
    py: Python<'py>,
    path: PathBuf,
    points: Option<usize>,
    num_classes: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let s = py
        .detach(|| p2net_kitti::read_scores(&path, points, num_classes))
        .map_err(kitti_error)?;
    Ok(scores_array(py, s))
}

#[pyfunction]
#[pyo3(signature = (path, probs, dtype="float32"))]
fn write_scores(
    py: Python<'_>,
    path: PathBuf,
    probs: &Bound<'_, PyAny>,
    dtype: &str,
) -> PyResult<()> {
    let dtype = match dtype {
        "float32" | "f32" => ScoreDtype::F32,
        "float16" | "f16" => ScoreDtype::F16,
        d => {
            return Err(value_error(format!(
                "dtype: {d:?} is neither \"float32\" nor \"float16\""
            )));
        }
    };
    let (v, s) = floats(probs, "probs")?;
    let scores = scores_from(v, &s, "probs")?;
    if let Some(k) = scores.data.iter().position(|v| !v.is_finite()) {
        return Err(value_error(format!(
            "{}: non-finite score {} at point {}, class {}",
            path.display(),
            scores.data[k],
            k / scores.q.max(1),
            k % scores.q.max(1)
        )));
    }
    py.detach(|| p2net_kitti::write_scores(&path, &scores, dtype))
        .map_err(kitti_error)
}

/// `world_from_velo` of every scan (poses.txt brought into Velodyne
/// coordinates with calib.txt's Tr), or the camera poses as they are in
/// the file when `calib` is None.
#[pyfunction]
#[pyo3(signature = (path, calib=None))]
fn read_poses<'py>(
    py: Python<'py>,
    path: PathBuf,
    calib: Option<PathBuf>,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let poses = py
        .detach(|| -> Result<Vec<DMat4>, KittiError> {
            let cam = p2net_kitti::read_poses(&path)?;
            Ok(match calib {
                Some(c) => {
                    let tr = p2net_kitti::read_calib(&c)?.cam_from_velo();
                    let sp = p2net_kitti::SequencePoses::new(tr, &cam);
                    (0..sp.len()).map(|i| sp.world_from_velo(i)).collect()
                }
                None => cam,
            })
        })
        .map_err(kitti_error)?;
    Ok(stack(&poses).into_pyarray(py))
}

fn stack(m: &[DMat4]) -> Array3<f64> {
    let mut v = Vec::with_capacity(m.len() * 16);
    for p in m {
        // Row-major, as numpy users write matrices.
        v.extend_from_slice(&p.transpose().to_cols_array());
    }
    Array3::from_shape_vec((m.len(), 4, 4), v).expect("m x 4 x 4")
}

/// `Tr` (cam_from_velo, 4x4) of a calib.txt.
#[pyfunction]
fn read_calib<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let c = py
        .detach(|| p2net_kitti::read_calib(&path))
        .map_err(kitti_error)?;
    let m = stack(&[c.cam_from_velo()]);
    Ok(m.index_axis_move(numpy::ndarray::Axis(0), 0)
        .into_pyarray(py))
}

/// The official metric over frames of raw labels.
#[pyfunction]
#[pyo3(signature = (gt_labels, pred_labels, config=None))]
fn evaluate<'py>(
    py: Python<'py>,
    gt_labels: &Bound<'py, PyAny>,
    pred_labels: &Bound<'py, PyAny>,
    config: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let config = label_config(config)?;
    let frames = |obj: &Bound<'py, PyAny>, name: &str| -> PyResult<Vec<Vec<u32>>> {
        if obj.cast::<numpy::PyUntypedArray>().is_ok() {
            return Ok(vec![labels(obj, name)?]);
        }
        let mut out = Vec::new();
        for (i, item) in obj
            .try_iter()
            .map_err(|_| {
                value_error(format!(
                    "{name}: expected a label array or a list of label arrays (one per frame)"
                ))
            })?
            .enumerate()
        {
            out.push(labels(&item?, &format!("{name}[{i}]"))?);
        }
        Ok(out)
    };
    let gt = frames(gt_labels, "gt_labels")?;
    let pred = frames(pred_labels, "pred_labels")?;
    if gt.len() != pred.len() {
        return Err(value_error(format!(
            "{} ground-truth frames but {} predicted frames",
            gt.len(),
            pred.len()
        )));
    }
    let q = config.num_classes();
    let lut = config.raw_to_train();
    let (conf, points) = py
        .detach(|| -> Result<(ConfusionMatrix, u64), EvalError> {
            let mut conf = ConfusionMatrix::new(q);
            let mut points = 0;
            for (i, (g, p)) in gt.iter().zip(&pred).enumerate() {
                points += add_raw_labels(
                    &mut conf,
                    &lut,
                    g,
                    p,
                    Path::new(&format!("gt_labels[{i}]")),
                    Path::new(&format!("pred_labels[{i}]")),
                )?;
            }
            Ok((conf, points))
        })
        .map_err(eval_error)?;
    let report = conf.report(&config.learning_ignore);
    let out = PyDict::new(py);
    out.set_item("miou", report.miou)?;
    out.set_item("acc", report.acc)?;
    let iou = PyDict::new(py);
    for &c in &report.scored {
        iou.set_item(config.class_name(c), report.iou[c])?;
    }
    out.set_item("iou", iou)?;
    out.set_item("frames", gt.len())?;
    out.set_item("points", points)?;
    let m: Vec<u64> = (0..q)
        .flat_map(|p| (0..q).map(move |g| (p, g)))
        .map(|(p, g)| conf.get(p, g))
        .collect();
    out.set_item(
        "confusion",
        Array2::from_shape_vec((q, q), m)
            .expect("q x q")
            .into_pyarray(py),
    )?;
    Ok(out)
}

/// Calibrates a trained run for ``precision="int8"`` / ``skip="auto"`` on
/// labelled sequences (``p2net calibrate``): writes ``RUN/calibration.json``
/// and returns it as a dict. ``sequences=None``: the run's validation ones.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (run_dir, dataset, scores, sequences=None, weights="best", frame_stride=1, tolerance=0.1, min_agreement=0.998, config=None))]
fn calibrate<'py>(
    py: Python<'py>,
    run_dir: PathBuf,
    dataset: PathBuf,
    scores: PathBuf,
    sequences: Option<Vec<String>>,
    weights: &str,
    frame_stride: usize,
    tolerance: f64,
    min_agreement: f64,
    config: Option<PathBuf>,
) -> PyResult<Bound<'py, PyAny>> {
    let options = p2net_refiner::CalibrateOptions {
        weights: which(weights)?,
        sequences,
        frame_stride,
        tolerance,
        min_agreement,
        config: label_config(config)?,
        poses_at: None,
    };
    let done = py
        .detach(|| p2net_refiner::calibrate(&run_dir, &dataset, &scores, &options, &mut |_, _| {}))
        .map_err(refiner_error)?;
    let text = serde_json::to_string(&done.calibration).map_err(value_error)?;
    py.import("json")?.call_method1("loads", (text,))
}

/// `p2net.read_bag(path, topic)`: the clouds of a PointCloud2 topic of a
/// ROS 2 bag (MCAP), streamed.
#[pyclass(name = "BagClouds", module = "p2net")]
struct PyBagClouds {
    inner: Mutex<p2net_bag::Clouds>,
}

fn bag_error(e: p2net_bag::BagError) -> PyErr {
    match e {
        p2net_bag::BagError::Io { .. } => PyOSError::new_err(e.to_string()),
        p2net_bag::BagError::Kitti(k) => kitti_error(k),
        e => value_error(e),
    }
}

#[pymethods]
impl PyBagClouds {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    /// `(stamp, points)`: the header stamp in seconds and the finite
    /// points as `(N, 4)` float32 x, y, z, intensity (0 without one).
    fn __next__<'py>(&self, py: Python<'py>) -> PyResult<Option<(f64, Bound<'py, PyArray2<f32>>)>> {
        let next = py.detach(|| {
            let mut clouds = self.inner.lock().unwrap_or_else(|e| e.into_inner());
            clouds.next().map(|c| {
                c.map(|p| {
                    let scan = p.scan();
                    let mut v = Vec::with_capacity(scan.len() * 4);
                    for (q, r) in scan.xyz.iter().zip(&scan.remission) {
                        v.extend_from_slice(&[q[0], q[1], q[2], *r]);
                    }
                    (p.header.stamp.seconds(), scan.len(), v)
                })
            })
        });
        match next {
            None => Ok(None),
            Some(Err(e)) => Err(bag_error(e)),
            Some(Ok((stamp, n, v))) => Ok(Some((
                stamp,
                Array2::from_shape_vec((n, 4), v)
                    .expect("n x 4")
                    .into_pyarray(py),
            ))),
        }
    }
}

#[pyfunction]
fn read_bag(path: PathBuf, topic: &str) -> PyResult<PyBagClouds> {
    let clouds = p2net_bag::Clouds::open(&path, topic).map_err(bag_error)?;
    Ok(PyBagClouds {
        inner: Mutex::new(clouds),
    })
}

#[pymodule]
fn _p2net(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyRefiner>()?;
    m.add_class::<PyBagClouds>()?;
    m.add_function(wrap_pyfunction!(read_bag, m)?)?;
    m.add_function(wrap_pyfunction!(read_scan, m)?)?;
    m.add_function(wrap_pyfunction!(write_scan, m)?)?;
    m.add_function(wrap_pyfunction!(read_labels, m)?)?;
    m.add_function(wrap_pyfunction!(write_labels, m)?)?;
    m.add_function(wrap_pyfunction!(read_scores, m)?)?;
    m.add_function(wrap_pyfunction!(write_scores, m)?)?;
    m.add_function(wrap_pyfunction!(read_poses, m)?)?;
    m.add_function(wrap_pyfunction!(read_calib, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
