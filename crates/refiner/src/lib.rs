//! p2net-refiner: refine a LiDAR segmenter's class scores online, one frame
//! at a time, with P²Net or one of the baselines. This is the code path of
//! `p2net refine` (which loops over a [`Refiner`] with
//! [`refine_sequence`]) and of the Python package.
//!
//! Frames arrive in time order; the [`Refiner`] keeps the K previous
//! frames (their kd-trees and scores) itself. A frame is the scan (points
//! and remission in the LiDAR's own coordinates), the segmenter's class
//! probabilities (`N x q`, train-id order) and the pose `world_from_velo`
//! (use [`world_from_velo_kitti`] for a KITTI camera-frame pose plus
//! `Tr`). Bad input is a [`RefinerError`] naming the frame and what is
//! wrong, found before anything changes: the refiner stays usable.
//!
//! ```no_run
//! use p2net_kitti::{Scan, Scores};
//! use p2net_refiner::{InputFrame, Method, Refiner, RefinerOptions};
//!
//! # fn segmenter(scan: &Scan) -> Scores { unimplemented!() }
//! # fn next_scan() -> Option<(Scan, glam::DMat4)> { None }
//! let options = RefinerOptions { method: Method::P2net, ..RefinerOptions::default() };
//! let mut refiner = Refiner::load(Some("runs/p2net".as_ref()), options)?;
//! while let Some((scan, world_from_velo)) = next_scan() {
//!     let scores = segmenter(&scan);
//!     let refined = refiner.push(InputFrame::new(scan, scores, world_from_velo))?;
//!     println!("{} points, first label {}", refined.labels.len(), refined.labels[0]);
//! }
//! refiner.reset(); // the next sequence
//! # Ok::<(), p2net_refiner::RefinerError>(())
//! ```

pub mod bench;
mod calibrate;
mod error;
mod kept;
mod pose;
mod sequence;

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use glam::DMat4;
use p2net_infer::{
    FoldedNet, InferenceNet, InferenceOptions, ModelError, OffloadedNet, RunConfig, Which,
    load_inference,
};
use p2net_kitti::{LabelConfig, Scan, Scores};
use p2net_odometry::{FrameEstimate, Odometry, OdometryConfig};
use p2net_temporal::{
    CorrespondenceStream, DEFAULT_PREV, FeatureLayout, Features, Frame, KnnVote, RangenetKnn,
    RangenetKnnStream, StageTimes, knn_vote, rangenet_knn,
};

pub use calibrate::{CalibrateOptions, Calibrated, calibrate};
pub use error::{RefinerError, Result};
pub use kept::network_rows;
pub use pose::{check_rigid, world_from_velo_kitti};
pub use sequence::{SequenceFrame, ground_truth, preflight, prepare_sequence, refine_sequence};

/// How the scores are refined; the same choice as `p2net refine --method`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// The segmenter's own scores, unchanged.
    None,
    /// Scores averaged with the nearest neighbours' in the previous frames.
    TemporalVote,
    /// Single-frame 3D kNN vote (RangeNet++-style post-processing).
    KnnVote,
    /// The RangeNet++ kNN post-processing itself (range-image window vote,
    /// as the reference implementation).
    RangenetKnn,
    /// The RangeNet++ kNN vote with the aligned previous frames' range
    /// images as further windows (`p2net_temporal::RangenetKnnStream`).
    RangenetKnnTemporal,
    /// The trained P²Net.
    P2net,
}

impl Method {
    pub const ALL: [Method; 6] = [
        Method::None,
        Method::TemporalVote,
        Method::KnnVote,
        Method::RangenetKnn,
        Method::RangenetKnnTemporal,
        Method::P2net,
    ];

    /// What the method does, in one line (`p2net refine --help`).
    pub fn description(self) -> &'static str {
        match self {
            Method::None => "The segmenter's own scores, unchanged",
            Method::TemporalVote => {
                "Scores averaged with the nearest neighbours' in the previous frames"
            }
            Method::KnnVote => "Single-frame 3D kNN vote (RangeNet++-style post-processing)",
            Method::RangenetKnn => {
                "The RangeNet++ kNN post-processing (range-image window vote; --knn, --search, \
                 --sigma, --cutoff)"
            }
            Method::RangenetKnnTemporal => {
                "The RangeNet++ kNN vote, the aligned previous frames (--prev) voting too"
            }
            Method::P2net => "The trained P²Net (--model)",
        }
    }

    /// The name on the command line (`temporal-vote`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Method::None => "none",
            Method::TemporalVote => "temporal-vote",
            Method::KnnVote => "knn-vote",
            Method::RangenetKnn => "rangenet-knn",
            Method::RangenetKnnTemporal => "rangenet-knn-temporal",
            Method::P2net => "p2net",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Method {
    type Err = RefinerError;

    fn from_str(s: &str) -> Result<Method> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| RefinerError::Option {
                what: "method".into(),
                msg: format!(
                    "unknown method {s:?} (expected one of {})",
                    Method::ALL.map(Method::name).join(", ")
                ),
            })
    }
}

/// Everything a [`Refiner`] is configured with (the `p2net refine` flags).
#[derive(Clone, Debug)]
pub struct RefinerOptions {
    pub method: Method,
    /// `cpu`: refining runs on the host (its SIMD tier from `p2net-cpu`);
    /// any other device is refused with a clear error.
    pub device: String,
    /// Which weights of the run directory (P²Net).
    pub weights: Which,
    /// Previous frames for temporal-vote and rangenet-knn-temporal (P²Net
    /// uses its model's K).
    pub prev: usize,
    /// temporal-vote: neighbours farther than this (metres) are left out.
    pub max_dist: f32,
    /// P²Net's precision and skip rule (`--precision`, `--skip`).
    pub fast: InferenceOptions,
    /// knn-vote's neighbours, cut-off and vote.
    pub knn: KnnVote,
    /// rangenet-knn's (and its temporal version's) neighbours, window,
    /// sigma, cut-off and range-image projection.
    pub rangenet: RangenetKnn,
    /// The label configuration: q, the scored classes and the raw ids the
    /// labels are written as.
    pub config: LabelConfig,
}

impl Default for RefinerOptions {
    fn default() -> RefinerOptions {
        RefinerOptions {
            method: Method::P2net,
            device: "cpu".into(),
            weights: Which::Best,
            prev: DEFAULT_PREV,
            max_dist: 0.5,
            fast: InferenceOptions::default(),
            knn: KnnVote::default(),
            rangenet: RangenetKnn::default(),
            config: LabelConfig::semantic_kitti(),
        }
    }
}

/// One frame as it arrives.
#[derive(Clone, Debug)]
pub struct InputFrame {
    /// Points and remission in the LiDAR's own coordinates.
    pub scan: Scan,
    /// The segmenter's class probabilities, `N x q`, train-id order.
    pub scores: Scores,
    /// The LiDAR's pose in its world (the first scan's Velodyne frame for
    /// SemanticKITTI); `None`: the refiner's own odometry estimates it
    /// from the scans (`p2net-odometry`; the world is then the first
    /// scan's frame). A sequence is pushed either all with poses or all
    /// without, between two resets.
    pub world_from_velo: Option<DMat4>,
    /// Names the frame in errors; `None`: "frame N of the stream".
    pub label: Option<String>,
}

impl InputFrame {
    pub fn new(scan: Scan, scores: Scores, world_from_velo: DMat4) -> InputFrame {
        InputFrame {
            scan,
            scores,
            world_from_velo: Some(world_from_velo),
            label: None,
        }
    }

    /// A frame whose pose the refiner's odometry estimates.
    pub fn without_pose(scan: Scan, scores: Scores) -> InputFrame {
        InputFrame {
            scan,
            scores,
            world_from_velo: None,
            label: None,
        }
    }

    pub fn with_label(mut self, label: impl Into<String>) -> InputFrame {
        self.label = Some(label.into());
        self
    }
}

/// The refinement of one frame.
#[derive(Clone, Debug)]
pub struct Refined {
    /// Refined class probabilities, `N x q`.
    pub probs: Scores,
    /// Per point, the argmax over the scored classes (train ids).
    pub train_ids: Vec<u32>,
    /// The same as raw SemanticKITTI ids (`learning_map_inv`), as written
    /// to `predictions/NNNNNN.label`.
    pub labels: Vec<u32>,
    /// Seconds the network took (0 for none and the baselines).
    pub network_seconds: f64,
    /// Points the skip rule left to their own scores (`--skip auto`).
    pub skipped: usize,
}

/// A frame after the history stage, before the network: what
/// [`Scorer::finish`] turns into a [`Refined`].
#[derive(Debug)]
pub enum Prepared {
    /// Final scores (none and the baselines).
    Scores(Scores),
    /// The P²Net input.
    Features(Features),
    /// The P²Net input of the points the skip rule leaves to the network
    /// (`features.rows`); every other point keeps its own scores,
    /// `frame`'s.
    Kept {
        features: Features,
        frame: Arc<Frame>,
    },
}

/// The stateless second half of a [`Refiner`]: the network (P²Net) and the
/// labels. Cheap to clone and shareable between threads, so that the
/// network can run on one frame while the next is prepared.
#[derive(Clone, Debug)]
pub struct Scorer {
    net: Option<Arc<InferenceNet>>,
    classes: Vec<usize>,
    train_to_raw: Vec<u32>,
    q: usize,
    /// Feature matrices the network is done with, for the next frames: a
    /// fresh one of a 64-beam frame is ~120 MB, page-faulted in and zeroed
    /// by the kernel at every frame (a tenth of refine's time, perf).
    spare: Arc<std::sync::Mutex<Vec<Vec<f32>>>>,
}

/// Spare feature matrices kept: as many as frames can be in flight
/// (`refine_sequence` prepares up to two ahead of the network).
const SPARE_FEATURES: usize = 3;

impl Scorer {
    /// The one place where refined probabilities come from the network,
    /// with the number of points the skip rule left to their own scores.
    pub fn probabilities(&self, prepared: Prepared) -> Result<(Scores, usize)> {
        match prepared {
            Prepared::Scores(s) => Ok((s, 0)),
            Prepared::Features(f) => {
                let r = self.network_or_error()?.refine(&f.data, f.n, f.cols)?;
                self.give_back(f.data);
                Ok((Scores::new(f.n, self.q, r.probs), r.skipped))
            }
            Prepared::Kept { features, frame } => {
                let net = self.network_or_error()?;
                let own = &frame.scores;
                let r = match &features.rows {
                    Some(rows) => {
                        net.refine_rows(&features.data, features.cols, rows, &own.data)?
                    }
                    None => net.refine(&features.data, features.n, features.cols)?,
                };
                self.give_back(features.data);
                Ok((Scores::new(own.n, self.q, r.probs), r.skipped))
            }
        }
    }

    fn network_or_error(&self) -> Result<&InferenceNet> {
        self.net.as_deref().ok_or_else(|| RefinerError::Option {
            what: "scorer".into(),
            msg: "P²Net features but no network loaded".into(),
        })
    }

    /// A feature matrix's buffer back to the spares.
    fn give_back(&self, data: Vec<f32>) {
        let mut spare = self.spare.lock().unwrap_or_else(|e| e.into_inner());
        if spare.len() < SPARE_FEATURES {
            spare.push(data);
        }
    }

    /// A spare feature buffer (its values are overwritten), or a new one.
    fn take_spare(&self) -> Vec<f32> {
        let mut spare = self.spare.lock().unwrap_or_else(|e| e.into_inner());
        spare.pop().unwrap_or_default()
    }

    /// The P²Net network as loaded (precision, skip rule), if any.
    pub fn network(&self) -> Option<&InferenceNet> {
        self.net.as_deref()
    }

    /// Probabilities and labels of a prepared frame.
    pub fn finish(&self, prepared: Prepared) -> Result<Refined> {
        let t0 = std::time::Instant::now();
        let on_net = !matches!(prepared, Prepared::Scores(_));
        let (probs, skipped) = self.probabilities(prepared)?;
        let network_seconds = if on_net {
            t0.elapsed().as_secs_f64()
        } else {
            0.0
        };
        let train_ids: Vec<u32> = probs
            .argmax_among(&self.classes)
            .into_iter()
            .map(|c| c as u32)
            .collect();
        let labels = train_ids
            .iter()
            .map(|&c| self.train_to_raw[c as usize])
            .collect();
        Ok(Refined {
            probs,
            train_ids,
            labels,
            network_seconds,
            skipped,
        })
    }
}

/// The online refiner: push the frames of a sequence in time order, get
/// each frame's refined probabilities and labels; [`Refiner::reset`] before
/// the next sequence.
#[derive(Debug)]
pub struct Refiner {
    method: Method,
    options: RefinerOptions,
    q: usize,
    /// Previous frames considered (P²Net: the model's K).
    k: usize,
    /// The correspondences kept and the feature built (P²Net: the model's
    /// layout, read from its run's config; temporal-vote: the paper's).
    layout: FeatureLayout,
    /// The K previous frames (temporal-vote, P²Net).
    stream: Option<CorrespondenceStream>,
    /// The previous frames' points and labels (rangenet-knn-temporal).
    rangenet: Option<RangenetKnnStream>,
    scorer: Scorer,
    run_config: Option<RunConfig>,
    pushed: usize,
    /// The odometry of a sequence pushed without poses (built at its
    /// first frame); `Some` also fixes the sequence's mode: frames without
    /// poses until the next reset.
    odometry: Option<Odometry>,
    /// The pose of the last frame pushed (given or estimated).
    last_pose: Option<DMat4>,
    /// The odometry's estimate of the last frame (pushed without a pose).
    last_odometry: Option<FrameEstimate>,
    /// The history stage's times of the last frame (temporal-vote, P²Net).
    last_history: Option<StageTimes>,
    /// [`Refiner::last_times`].
    last_times: Option<FrameTimes>,
}

/// Where the time of the last refined frame went: the history stage
/// (aligning, nearest neighbours, features: `p2net bench`'s `align`, `nn`,
/// `features`) and the network (P²Net).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameTimes {
    pub history: StageTimes,
    pub network_seconds: f64,
}

impl Refiner {
    /// A refiner for `options.method`. P²Net loads its network from
    /// `run_dir` (a `p2net train` run directory, checked against the label
    /// config); the baselines need none.
    pub fn load(run_dir: Option<&Path>, options: RefinerOptions) -> Result<Refiner> {
        let net = match (options.method, run_dir) {
            (Method::P2net, None) => return Err(RefinerError::NeedsModel(Method::P2net)),
            (Method::P2net, Some(dir)) => Some(load_network(dir, &options)?),
            _ => None,
        };
        Refiner::build(options, net)
    }

    /// A P²Net refiner around a network in memory (e.g. during training)
    /// that takes the feature of `layout`.
    pub fn with_network(
        net: FoldedNet,
        layout: FeatureLayout,
        options: RefinerOptions,
    ) -> Result<Refiner> {
        let k = layout.prev;
        Refiner::with_inference_net(InferenceNet::from_fp32(net, k), layout, options)
    }

    /// [`Refiner::with_network`] at the precision and with the skip rule
    /// of an [`InferenceNet`] (e.g. one made with a calibration in memory).
    pub fn with_inference_net(
        net: InferenceNet,
        layout: FeatureLayout,
        options: RefinerOptions,
    ) -> Result<Refiner> {
        layout.validate()?;
        let cols = layout.columns(options.config.num_classes());
        if net.input_dim() != cols {
            return Err(RefinerError::Option {
                what: "network".into(),
                msg: format!(
                    "it takes {} feature columns, but the feature {layout:?} has {cols}",
                    net.input_dim()
                ),
            });
        }
        let mut refiner = Refiner::build(
            RefinerOptions {
                method: Method::P2net,
                ..options
            },
            None,
        )?;
        refiner.k = layout.prev;
        refiner.layout = layout;
        refiner.scorer.net = Some(Arc::new(net));
        refiner.reset();
        Ok(refiner)
    }

    /// P²Net's float32 layers run on another device from now on: `make`
    /// builds that network from the loaded one (`p2net refine --device gpu`:
    /// `p2net_models::DeviceNet`, burn's wgpu backend). The features, the
    /// skip rule, the head and the softmax stay on the host. Refused
    /// without a P²Net network, and for a reduced precision.
    pub fn offload_network(
        &mut self,
        make: impl FnOnce(&FoldedNet) -> std::result::Result<Arc<dyn OffloadedNet>, ModelError>,
    ) -> Result<()> {
        let net = self.scorer.network_or_error()?;
        let offloaded = make(net.fp32())?;
        let net = net.clone().with_offload(offloaded)?;
        self.scorer.net = Some(Arc::new(net));
        Ok(())
    }

    fn build(options: RefinerOptions, net: Option<(RunConfig, InferenceNet)>) -> Result<Refiner> {
        let q = options.config.num_classes();
        let layout = match (&net, options.method) {
            (Some((rc, _)), _) => rc.net.layout(),
            (None, Method::TemporalVote) => FeatureLayout::paper(options.prev),
            _ => FeatureLayout::paper(0),
        };
        let k = layout.prev;
        if options.method == Method::TemporalVote && k == 0 {
            return Err(RefinerError::Option {
                what: "prev".into(),
                msg: "temporal-vote needs at least 1 previous frame".into(),
            });
        }
        if options.max_dist.is_nan() || options.max_dist < 0.0 {
            return Err(RefinerError::Option {
                what: "max_dist".into(),
                msg: format!("{} is not a distance in metres (>= 0)", options.max_dist),
            });
        }
        let rangenet = match options.method {
            Method::RangenetKnn => {
                options.rangenet.validate(1)?;
                None
            }
            Method::RangenetKnnTemporal => {
                Some(RangenetKnnStream::new(options.rangenet, options.prev)?)
            }
            _ => None,
        };
        let (run_config, net) = match net {
            Some((rc, n)) => (Some(rc), Some(Arc::new(n))),
            None => (None, None),
        };
        let scorer = Scorer {
            net,
            classes: options.config.scored_classes(),
            train_to_raw: (0..q).map(|c| options.config.train_to_raw(c)).collect(),
            q,
            spare: Default::default(),
        };
        let mut refiner = Refiner {
            method: options.method,
            options,
            q,
            k,
            layout,
            stream: None,
            rangenet,
            scorer,
            run_config,
            pushed: 0,
            odometry: None,
            last_pose: None,
            last_odometry: None,
            last_history: None,
            last_times: None,
        };
        refiner.reset();
        Ok(refiner)
    }

    pub fn method(&self) -> Method {
        self.method
    }

    /// Classes per point (the label config's train ids).
    pub fn num_classes(&self) -> usize {
        self.q
    }

    /// Previous frames used (0 for none, knn-vote and rangenet-knn).
    pub fn prev_frames(&self) -> usize {
        match self.method {
            Method::RangenetKnnTemporal => self.options.prev,
            _ => self.k,
        }
    }

    /// The feature P²Net takes (its run's layout); the paper's for the
    /// baselines.
    pub fn layout(&self) -> FeatureLayout {
        self.layout
    }

    pub fn options(&self) -> &RefinerOptions {
        &self.options
    }

    /// The run's config (P²Net loaded from a run directory).
    pub fn run_config(&self) -> Option<&RunConfig> {
        self.run_config.as_ref()
    }

    /// Frames pushed since the last reset.
    pub fn pushed(&self) -> usize {
        self.pushed
    }

    /// The network half, to run on another thread (see [`Scorer`]).
    pub fn scorer(&self) -> Scorer {
        self.scorer.clone()
    }

    /// Forgets the previous frames: the next push starts a new sequence.
    pub fn reset(&mut self) {
        self.stream = (self.k > 0)
            .then(|| CorrespondenceStream::with_layout(self.layout).expect("a checked layout"));
        if let Some(r) = self.rangenet.as_mut() {
            r.reset();
        }
        self.pushed = 0;
        self.odometry = None;
        self.last_pose = None;
        self.last_odometry = None;
        self.last_history = None;
        self.last_times = None;
    }

    /// The pose (`world_from_velo`) of the last frame pushed: the one
    /// given, or the odometry's estimate; `None` before the first frame.
    pub fn pose(&self) -> Option<DMat4> {
        self.last_pose
    }

    /// The odometry's estimate of the last frame, with its flags, when it
    /// was pushed without a pose.
    pub fn last_odometry(&self) -> Option<&FrameEstimate> {
        self.last_odometry.as_ref()
    }

    /// Refines the next frame.
    pub fn push(&mut self, frame: InputFrame) -> Result<Refined> {
        let prepared = self.prepare(frame)?;
        let refined = self.scorer.finish(prepared)?;
        self.last_times = self.last_history.map(|history| FrameTimes {
            history,
            network_seconds: refined.network_seconds,
        });
        Ok(refined)
    }

    /// Where the time of the last [`Refiner::push`] went; `None` for the
    /// methods without a history stage (none, knn-vote, rangenet-knn and
    /// its temporal version) and before the first push.
    pub fn last_times(&self) -> Option<FrameTimes> {
        self.last_times
    }

    /// The first half of [`Refiner::push`]: checks the frame, adds it to
    /// the history and builds what the [`Scorer`] needs.
    pub fn prepare(&mut self, frame: InputFrame) -> Result<Prepared> {
        Ok(self.advance(frame, true)?.expect("refined"))
    }

    /// Adds a frame to the history without refining it (a frame that later
    /// frames look back to, e.g. when only every n-th frame is scored).
    pub fn observe(&mut self, frame: InputFrame) -> Result<()> {
        self.advance(frame, false).map(|_| ())
    }

    fn advance(&mut self, frame: InputFrame, refine: bool) -> Result<Option<Prepared>> {
        let what = frame
            .label
            .clone()
            .unwrap_or_else(|| format!("frame {} of the stream", self.pushed));
        self.check(&what, &frame)?;
        let world_from_velo = self.frame_pose(&what, &frame)?;
        let InputFrame { scan, scores, .. } = frame;
        let prepared = match (self.method, self.stream.as_mut()) {
            (Method::None, _) => Prepared::Scores(scores),
            (Method::KnnVote, _) => {
                if refine {
                    let f = Frame::new(what, world_from_velo, scan, scores)?;
                    Prepared::Scores(knn_vote(&f, &self.options.knn))
                } else {
                    Prepared::Scores(Scores::new(0, self.q, Vec::new()))
                }
            }
            (Method::RangenetKnn, _) => {
                if refine {
                    let labels = rangenet_knn(&scan.xyz, &scores, &self.options.rangenet)?;
                    Prepared::Scores(one_hot(&labels, self.q))
                } else {
                    Prepared::Scores(Scores::new(0, self.q, Vec::new()))
                }
            }
            (Method::RangenetKnnTemporal, _) => {
                let stream = self.rangenet.as_mut().expect("built with its stream");
                if refine {
                    let labels = stream.push(world_from_velo, &scan.xyz, &scores)?;
                    Prepared::Scores(one_hot(&labels, self.q))
                } else {
                    stream.observe(world_from_velo, &scan.xyz, &scores)?;
                    Prepared::Scores(Scores::new(0, self.q, Vec::new()))
                }
            }
            (Method::TemporalVote, Some(stream)) => {
                let step = stream.push(what, world_from_velo, scan, scores)?;
                self.last_history = Some(step.times);
                Prepared::Scores(step.temporal_vote(self.options.max_dist))
            }
            (Method::P2net, Some(stream)) => {
                // The variant neighbours are searched only for a frame that
                // is refined, and with a skip rule only for the points it
                // leaves to the network (decided first, [`network_rows`]).
                let mut step = stream.push_nearest(what, world_from_velo, scan, scores)?;
                if refine {
                    let rule = self.scorer.net.as_ref().and_then(|n| n.skip_rule());
                    let t0 = Instant::now();
                    let rows = rule.map(|rule| Arc::from(network_rows(&rule, &step)));
                    step.times.skip = t0.elapsed();
                    let kept = rows.is_some();
                    step.search_variants(rows);
                    let mut f = Features::empty();
                    f.data = self.scorer.take_spare();
                    let t1 = Instant::now();
                    step.features_into(&mut f);
                    step.times.features = t1.elapsed();
                    self.last_history = Some(step.times);
                    if kept {
                        Prepared::Kept {
                            features: f,
                            frame: step.current,
                        }
                    } else {
                        Prepared::Features(f)
                    }
                } else {
                    self.last_history = Some(step.times);
                    Prepared::Scores(Scores::new(0, self.q, Vec::new()))
                }
            }
            (m, None) => unreachable!("{m} always has a history"),
        };
        self.pushed += 1;
        Ok(refine.then_some(prepared))
    }

    /// Everything the history stage could refuse, checked before it changes.
    fn check(&self, what: &str, frame: &InputFrame) -> Result<()> {
        let (scan, scores) = (&frame.scan, &frame.scores);
        let err_shape = |msg: String| RefinerError::Shape {
            what: what.to_string(),
            msg,
        };
        if scan.is_empty() {
            return Err(RefinerError::EmptyFrame { what: what.into() });
        }
        if scan.remission.len() != scan.xyz.len() {
            return Err(err_shape(format!(
                "{} points but {} remission values",
                scan.xyz.len(),
                scan.remission.len()
            )));
        }
        if scores.q != self.q {
            return Err(RefinerError::WrongClasses {
                what: what.into(),
                got: scores.q,
                expected: self.q,
            });
        }
        if scores.n != scan.len() || scores.data.len() != scores.n * scores.q {
            return Err(err_shape(format!(
                "{} score rows ({} values), but the scan has {} points",
                scores.n,
                scores.data.len(),
                scan.len()
            )));
        }
        if let Some(i) = scan.xyz.iter().zip(&scan.remission).position(|(p, r)| {
            !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite() && r.is_finite())
        }) {
            return Err(RefinerError::NonFinite {
                what: what.into(),
                msg: format!(
                    "point {i} has a non-finite value ({:?}, remission {})",
                    scan.xyz[i], scan.remission[i]
                ),
            });
        }
        if let Some(k) = scores.data.iter().position(|v| !v.is_finite()) {
            return Err(RefinerError::NonFinite {
                what: what.into(),
                msg: format!(
                    "non-finite score {} at point {}, class {}",
                    scores.data[k],
                    k / scores.q,
                    k % scores.q
                ),
            });
        }
        if self.pushed > 0 && frame.world_from_velo.is_some() == self.odometry.is_some() {
            return Err(RefinerError::PoseMode {
                what: what.into(),
                given: frame.world_from_velo.is_some(),
            });
        }
        match &frame.world_from_velo {
            Some(pose) => check_rigid(what, pose),
            None => Ok(()),
        }
    }

    /// The frame's pose: the one given, or the odometry's (after
    /// [`Refiner::check`], so that a refused frame leaves the map as it
    /// was).
    fn frame_pose(&mut self, what: &str, frame: &InputFrame) -> Result<DMat4> {
        let pose = match frame.world_from_velo {
            Some(pose) => pose,
            None => {
                let odometry = match self.odometry.as_mut() {
                    Some(o) => o,
                    None => self
                        .odometry
                        .insert(Odometry::new(OdometryConfig::default())?),
                };
                let estimate = odometry.register(&frame.scan.xyz, None, what)?;
                let pose = estimate.world_from_sensor;
                self.last_odometry = Some(estimate);
                pose
            }
        };
        self.last_pose = Some(pose);
        Ok(pose)
    }
}

/// The rangenet-knn methods give labels, not probabilities: each point's
/// probabilities are its label's one-hot (the label never is class 0).
fn one_hot(labels: &[u32], q: usize) -> Scores {
    let mut data = vec![0.0f32; labels.len() * q];
    for (row, &l) in data.chunks_exact_mut(q).zip(labels) {
        row[l as usize] = 1.0;
    }
    Scores::new(labels.len(), q, data)
}

/// The one place where a trained P²Net is loaded for refinement.
fn load_network(run_dir: &Path, options: &RefinerOptions) -> Result<(RunConfig, InferenceNet)> {
    check_device(&options.device)?;
    let q = options.config.num_classes();
    Ok(load_inference(
        run_dir,
        options.weights,
        q,
        &options.config.fingerprint(),
        &options.fast,
    )?)
}

/// Refining runs on the host: `cpu` (or burn's name for it, `flex`).
fn check_device(device: &str) -> Result<()> {
    match device {
        host if p2net_infer::is_host_device(host) => Ok(()),
        other => Err(RefinerError::Option {
            what: "device".into(),
            msg: format!(
                "{other:?}: refining runs on the CPU (`cpu`) here; `p2net refine --device \
                 gpu` (a build with --features p2net-models/gpu) runs P²Net's layers on a GPU"
            ),
        }),
    }
}
