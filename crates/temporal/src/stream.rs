use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use glam::DMat4;
use p2net_kitti::{Dataset, Scan, Scores, Sequence, SequencePoses};

use crate::features::{Features, build_features};
pub use crate::frame::{Correspondences, Frame, Slot};
use crate::io::{load_frame, validate_scan, validate_scores};
use crate::layout::FeatureLayout;
use crate::nn::{FrameTree, Neighbours};
use crate::ranked::{RankedNeighbours, nearest_excluding, nearest_others};
use crate::{Result, TemporalError, transform_points};

/// Wall time of each stage for one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Moving frame t's points into each previous frame.
    pub align: Duration,
    /// The nearest-neighbour stage: building frame t's kd-tree (it serves
    /// frames t+1 .. t+K) and the queries, which run at the same time.
    pub nn: Duration,
    /// Of `nn`: the tree build (overlaps the queries).
    pub nn_build: Duration,
    /// Of `nn`: the queries.
    pub nn_query: Duration,
    /// Of `nn`: a variant layout's further neighbours (after the queries).
    pub nn_variants: Duration,
    /// Filling the feature matrix.
    pub features: Duration,
    /// Deciding which points a skip rule leaves to their own scores
    /// (the refiner, before the features; 0 without a rule).
    pub skip: Duration,
}

/// The result of pushing frame t: the frame, its correspondences, times.
#[derive(Debug, Clone)]
pub struct StreamStep {
    pub current: Arc<Frame>,
    pub correspondences: Correspondences,
    pub times: StageTimes,
    /// The stream's layout (the correspondences have its variant
    /// neighbours once [`StreamStep::search_variants`] ran).
    pub layout: FeatureLayout,
}

impl StreamStep {
    /// Searches the layout's further neighbours for the points `rows` of
    /// frame t only (`None`: every point), replacing any searched before;
    /// the features are then built for these rows. Counted in `nn`.
    pub fn search_variants(&mut self, rows: Option<Arc<[u32]>>) {
        self.correspondences.rows = rows;
        add_variant_neighbours(
            &self.current,
            &mut self.correspondences,
            &self.layout,
            &mut self.times,
        );
    }

    /// The P²Net feature matrix of frame t.
    pub fn features(&self) -> Features {
        let mut out = Features::empty();
        build_features(&self.current, &self.correspondences, &mut out);
        out
    }

    /// [`StreamStep::features`] into a reused matrix (no allocation and no
    /// page faults once it has the size of a frame).
    pub fn features_into(&self, out: &mut Features) {
        build_features(&self.current, &self.correspondences, out);
    }

    /// [`crate::temporal_vote`] on this frame's correspondences.
    pub fn temporal_vote(&self, max_dist: f32) -> Scores {
        crate::baselines::temporal_vote(&self.current, &self.correspondences, max_dist)
    }
}

/// Finds frame t's neighbours in its previous frames (`(frame, frames_back)`
/// for t-1 .. t-K). A frame that appears in several slots is searched once;
/// the current frame in a slot (frame 0) gives every point itself.
/// With a variant `layout` (more neighbours, spatial ones) these are
/// searched too; `layout.prev` must be `previous.len()`.
pub fn correspond(
    current: &Arc<Frame>,
    previous: &[(Arc<Frame>, usize)],
    layout: &FeatureLayout,
    times: &mut StageTimes,
) -> Correspondences {
    assert_eq!(layout.prev, previous.len(), "one slot per previous frame");
    let sources: Vec<Option<(Arc<Frame>, usize)>> = previous
        .iter()
        .map(|(f, b)| (!Arc::ptr_eq(f, current)).then(|| (f.clone(), *b)))
        .collect();
    let (_, found) = search(
        current.world_from_velo,
        &current.scan.xyz,
        &sources,
        None,
        times,
    );
    let mut corr = assemble(current, &sources, found);
    add_variant_neighbours(current, &mut corr, layout, times);
    corr
}

/// The further neighbours of a variant layout (nothing for the paper's):
/// per distinct searched frame its 2nd .. k-th nearest points, and frame
/// t's own nearest other points, of the points `corr.rows`. Counted in the
/// nn stage's time.
fn add_variant_neighbours(
    current: &Arc<Frame>,
    corr: &mut Correspondences,
    layout: &FeatureLayout,
    times: &mut StageTimes,
) {
    if layout.is_paper() {
        return;
    }
    let t0 = Instant::now();
    let rows = corr.rows.clone();
    let rows = rows.as_deref();
    let more = layout.neighbours - 1;
    let mut done: Vec<(Arc<Frame>, Arc<RankedNeighbours>)> = Vec::new();
    for slot in &mut corr.slots {
        if more == 0 {
            break;
        }
        if let Some((_, r)) = done.iter().find(|(f, _)| Arc::ptr_eq(f, &slot.frame)) {
            slot.more = Some(r.clone());
            continue;
        }
        let tree = &slot.frame.tree;
        let ranked = if Arc::ptr_eq(&slot.frame, current) {
            // Frame 0 as its own previous frame: the nearest is the point
            // itself, the next ones its nearest other points.
            nearest_others(tree, more, rows)
        } else {
            let to_u = tree.rotation() * slot.frame.velo_from_world * current.world_from_velo;
            let nearest = &slot.neighbours.index;
            match rows {
                None => {
                    let queries = transform_points(to_u, &current.scan.xyz);
                    nearest_excluding(tree, &queries, nearest, more)
                }
                Some(rows) => {
                    let xyz = &current.scan.xyz;
                    let points: Vec<[f32; 3]> = rows.iter().map(|&i| xyz[i as usize]).collect();
                    let queries = transform_points(to_u, &points);
                    let exclude: Vec<u32> = rows.iter().map(|&i| nearest[i as usize]).collect();
                    nearest_excluding(tree, &queries, &exclude, more)
                }
            }
        };
        let ranked = Arc::new(ranked);
        done.push((slot.frame.clone(), ranked.clone()));
        slot.more = Some(ranked);
    }
    if layout.spatial > 0 {
        corr.spatial = Some(Arc::new(nearest_others(
            &current.tree,
            layout.spatial,
            rows,
        )));
    }
    times.nn += t0.elapsed();
    times.nn_variants += t0.elapsed();
}

/// Per distinct searched frame, its neighbours.
type Found = Vec<(Arc<Frame>, Arc<Neighbours>)>;

/// The searches of one frame. `sources[j]`: previous frame t-1-j, `None`
/// for the frame itself. Distinct frames are searched once. With `build`,
/// the frame's own tree is built at the same time as the queries run
/// (`rayon::join`: the build's serial parts overlap the parallel queries).
/// Returns the tree (when built) and, per distinct source, its neighbours.
fn search(
    world_from_velo: DMat4,
    xyz: &[[f32; 3]],
    sources: &[Option<(Arc<Frame>, usize)>],
    build: Option<&str>,
    times: &mut StageTimes,
) -> (Option<Result<FrameTree>>, Found) {
    let t0 = Instant::now();
    let mut distinct: Vec<Arc<Frame>> = Vec::new();
    for (f, _) in sources.iter().flatten() {
        if !distinct.iter().any(|d| Arc::ptr_eq(d, f)) {
            distinct.push(f.clone());
        }
    }
    let queries: Vec<Vec<[f32; 3]>> = distinct
        .iter()
        .map(|f| transform_points(f.tree.rotation() * f.velo_from_world * world_from_velo, xyz))
        .collect();
    times.align += t0.elapsed();
    let t1 = Instant::now();
    let run_queries = || {
        distinct
            .iter()
            .zip(&queries)
            .map(|(f, q)| {
                let t = Instant::now();
                let nb = f.tree.nearest_all_prepared(q);
                (Arc::new(nb), t.elapsed())
            })
            .collect::<Vec<_>>()
    };
    let (tree, results) = match build {
        Some(label) => {
            let (tree, results) = rayon::join(
                || {
                    let t = Instant::now();
                    (FrameTree::build(xyz, label), t.elapsed())
                },
                run_queries,
            );
            times.nn_build += tree.1;
            (Some(tree.0), results)
        }
        None => (None, run_queries()),
    };
    times.nn_query += results.iter().map(|(_, d)| *d).sum::<Duration>();
    times.nn += t1.elapsed();
    let found = distinct
        .into_iter()
        .zip(results)
        .map(|(f, (nb, _))| (f, nb))
        .collect();
    (tree, found)
}

fn assemble(
    current: &Arc<Frame>,
    sources: &[Option<(Arc<Frame>, usize)>],
    found: Found,
) -> Correspondences {
    let mut identity: Option<Arc<Neighbours>> = None;
    let slots = sources
        .iter()
        .map(|src| match src {
            Some((f, back)) => Slot {
                frame: f.clone(),
                frames_back: *back,
                t_from_u: current.velo_from_world * f.world_from_velo,
                neighbours: found
                    .iter()
                    .find(|(g, _)| Arc::ptr_eq(f, g))
                    .unwrap()
                    .1
                    .clone(),
                more: None,
            },
            None => Slot {
                frame: current.clone(),
                frames_back: 0,
                t_from_u: DMat4::IDENTITY,
                neighbours: identity
                    .get_or_insert_with(|| Arc::new(Neighbours::identity(current.len())))
                    .clone(),
                more: None,
            },
        })
        .collect();
    Correspondences {
        slots,
        spatial: None,
        rows: None,
    }
}

/// Frames of a sequence pushed in order; each frame's kd-tree is built once
/// and kept while the frame is among the K previous ones.
#[derive(Debug)]
pub struct CorrespondenceStream {
    k: usize,
    layout: FeatureLayout,
    /// Most recent first, at most K.
    ring: VecDeque<Arc<Frame>>,
    q: Option<usize>,
    pushed: usize,
}

impl CorrespondenceStream {
    /// The paper's correspondences with `k` previous frames.
    pub fn new(k: usize) -> Result<CorrespondenceStream> {
        CorrespondenceStream::with_layout(FeatureLayout::paper(k))
    }

    /// The correspondences of a feature `layout` (its K previous frames,
    /// and a variant's further neighbours).
    pub fn with_layout(layout: FeatureLayout) -> Result<CorrespondenceStream> {
        layout.validate()?;
        let k = layout.prev;
        Ok(CorrespondenceStream {
            k,
            layout,
            ring: VecDeque::with_capacity(k + 1),
            q: None,
            pushed: 0,
        })
    }

    pub fn k(&self) -> usize {
        self.k
    }

    pub fn layout(&self) -> FeatureLayout {
        self.layout
    }

    /// Frames pushed so far.
    pub fn pushed(&self) -> usize {
        self.pushed
    }

    /// Pushes the next frame of the sequence (the first push is frame 0).
    pub fn push(
        &mut self,
        label: impl Into<String>,
        world_from_velo: DMat4,
        scan: Scan,
        scores: Scores,
    ) -> Result<StreamStep> {
        let mut step = self.push_nearest(label, world_from_velo, scan, scores)?;
        step.search_variants(None);
        Ok(step)
    }

    /// [`CorrespondenceStream::push`] with the previous-frame nearest
    /// neighbours only: a variant layout's further neighbours are left to
    /// [`StreamStep::search_variants`] (e.g. for the points a skip rule
    /// leaves to the network).
    pub fn push_nearest(
        &mut self,
        label: impl Into<String>,
        world_from_velo: DMat4,
        scan: Scan,
        scores: Scores,
    ) -> Result<StreamStep> {
        let label = label.into();
        if let Some(q) = self.q
            && scores.q != q
        {
            return Err(TemporalError::Scores {
                what: label,
                msg: format!(
                    "{} classes per point, but the earlier frames have {q}",
                    scores.q
                ),
            });
        }
        validate_scan(&label, &scan)?;
        validate_scores(&label, scan.len(), None, &scores)?;
        let mut times = StageTimes::default();
        // Before the start: the earliest frame (still in the ring, nothing
        // was dropped yet), or frame 0 itself (`None`).
        let sources: Vec<Option<(Arc<Frame>, usize)>> = (1..=self.k)
            .map(|j| match self.ring.get(j - 1) {
                Some(f) => Some((f.clone(), j)),
                None => self.ring.back().map(|f| (f.clone(), self.ring.len())),
            })
            .collect();
        let (tree, found) = search(
            world_from_velo,
            &scan.xyz,
            &sources,
            Some(&label),
            &mut times,
        );
        let tree = tree.expect("built")?;
        let current = Arc::new(Frame {
            label,
            world_from_velo,
            velo_from_world: world_from_velo.inverse(),
            scan,
            scores,
            tree,
        });
        let correspondences = assemble(&current, &sources, found);
        self.q = Some(current.scores.q);
        self.ring.push_front(current.clone());
        self.ring.truncate(self.k);
        self.pushed += 1;
        Ok(StreamStep {
            current,
            correspondences,
            times,
            layout: self.layout,
        })
    }
}

/// The streaming P²Net feature builder: push the frames of a sequence in
/// order, get each frame's feature matrix.
#[derive(Debug)]
pub struct FeatureStream {
    inner: CorrespondenceStream,
    last: Option<StreamStep>,
}

impl FeatureStream {
    /// `k` previous frames (the paper: 2). Panics if `k == 0`; see
    /// [`FeatureStream::try_new`].
    pub fn new(k: usize) -> FeatureStream {
        FeatureStream::try_new(k).expect("K must be at least 1")
    }

    pub fn try_new(k: usize) -> Result<FeatureStream> {
        FeatureStream::with_layout(FeatureLayout::paper(k))
    }

    /// The features of `layout` (the paper's or a variant's).
    pub fn with_layout(layout: FeatureLayout) -> Result<FeatureStream> {
        Ok(FeatureStream {
            inner: CorrespondenceStream::with_layout(layout)?,
            last: None,
        })
    }

    pub fn k(&self) -> usize {
        self.inner.k()
    }

    /// The next frame's features (copies the scan and scores; see
    /// [`FeatureStream::push_owned`]).
    pub fn push(
        &mut self,
        world_from_velo: DMat4,
        scan: &Scan,
        scores: &Scores,
    ) -> Result<Features> {
        self.push_owned(world_from_velo, scan.clone(), scores.clone())
    }

    pub fn push_owned(
        &mut self,
        world_from_velo: DMat4,
        scan: Scan,
        scores: Scores,
    ) -> Result<Features> {
        let label = format!("frame {} of the stream", self.inner.pushed());
        self.push_labelled(label, world_from_velo, scan, scores)
    }

    /// As [`FeatureStream::push_owned`], with the frame named in errors.
    pub fn push_labelled(
        &mut self,
        label: impl Into<String>,
        world_from_velo: DMat4,
        scan: Scan,
        scores: Scores,
    ) -> Result<Features> {
        self.last = None;
        let mut step = self.inner.push(label, world_from_velo, scan, scores)?;
        let t0 = Instant::now();
        let features = step.features();
        step.times.features = t0.elapsed();
        self.last = Some(step);
        Ok(features)
    }

    /// As [`FeatureStream::push_labelled`], filling a reused matrix (no
    /// allocation once it has a frame's size).
    pub fn push_into(
        &mut self,
        label: impl Into<String>,
        world_from_velo: DMat4,
        scan: Scan,
        scores: Scores,
        out: &mut Features,
    ) -> Result<()> {
        self.last = None;
        let mut step = self.inner.push(label, world_from_velo, scan, scores)?;
        let t0 = Instant::now();
        step.features_into(out);
        step.times.features = t0.elapsed();
        self.last = Some(step);
        Ok(())
    }

    /// The last pushed frame with its correspondences and stage times.
    pub fn last_step(&self) -> Option<&StreamStep> {
        self.last.as_ref()
    }
}

/// Loads frame `frame` of a sequence and its K previous frames and returns
/// its correspondences (one-off; for whole sequences use a stream). Scores
/// come from `scores` (`SCORES/sequences/XX/scores/NNNNNN.npy`), or are
/// uniform when `None`. "Previous" means the previous scans in the
/// sequence's frame list (frame numbers t-1, t-2 in SemanticKITTI).
/// `layout`: the K previous frames and a variant's further neighbours.
pub fn step_for_frame(
    seq: &Sequence,
    poses: &SequencePoses,
    scores: Option<&Dataset>,
    frame: u32,
    layout: &FeatureLayout,
    q: usize,
) -> Result<StreamStep> {
    layout.validate()?;
    let k = layout.prev;
    let pos =
        seq.frames
            .iter()
            .position(|&f| f == frame)
            .ok_or_else(|| TemporalError::NoSuchFrame {
                sequence: seq.id.clone(),
                frame,
                first: seq.frames[0],
                last: *seq.frames.last().unwrap(),
            })?;
    let mut times = StageTimes::default();
    let mut loaded: Vec<(usize, Arc<Frame>)> = Vec::new();
    let mut get = |p: usize, times: &mut StageTimes| -> Result<Arc<Frame>> {
        if let Some((_, f)) = loaded.iter().find(|(q, _)| *q == p) {
            return Ok(f.clone());
        }
        let fno = seq.frames[p];
        let (scan, sc) = load_frame(seq, scores, fno, q)?;
        let t0 = Instant::now();
        let f = Arc::new(Frame::new(
            format!("{}", seq.scan_path(fno).display()),
            poses.world_from_velo(fno as usize),
            scan,
            sc,
        )?);
        times.nn_build += t0.elapsed();
        loaded.push((p, f.clone()));
        Ok(f)
    };
    let current = get(pos, &mut times)?;
    let mut previous = Vec::with_capacity(k);
    for j in 1..=k {
        let p = pos.saturating_sub(j);
        previous.push((get(p, &mut times)?, pos - p));
    }
    let correspondences = correspond(&current, &previous, layout, &mut times);
    Ok(StreamStep {
        current,
        correspondences,
        times,
        layout: *layout,
    })
}

/// The P²Net feature matrix of one frame of a sequence (see
/// [`step_for_frame`]).
pub fn features_for_frame(
    seq: &Sequence,
    poses: &SequencePoses,
    scores: Option<&Dataset>,
    frame: u32,
    layout: &FeatureLayout,
    q: usize,
) -> Result<Features> {
    Ok(step_for_frame(seq, poses, scores, frame, layout, q)?.features())
}
