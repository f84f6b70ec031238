//! The RangeNet++ kNN post-processing (Milioto et al., IROS 2019; the
//! `postproc/KNN.py` of lidar-bonnetal, vendored unchanged by 3D-MiniNet),
//! the field's standard single-frame refinement, and a temporal version
//! that also votes with the aligned previous frames.
//!
//! ## The single-frame method ([`rangenet_knn`]), as the reference does it
//!
//! 1. Spherical projection ([`RangeProjection`], `laserscan.py`): every
//!    point gets a pixel (row from its pitch over the vertical field of
//!    view, column from its yaw, floored and clamped into the image) and its
//!    range. Each pixel keeps the range of its closest point (the reference
//!    writes the points in order of decreasing depth); empty pixels hold -1.
//!    The arithmetic is float32 in the reference's order, so that points on
//!    a pixel border fall on the same side.
//! 2. Per pixel, the segmenter's label: the argmax over all q classes of the
//!    scores of the point that holds the pixel (the reference takes the
//!    network's argmax at the pixel; a per-point score file made from a
//!    range-image network gives every point of a pixel that pixel's row).
//! 3. For every point, the S x S window of the range image around its pixel
//!    (the reference unfolds with zero padding: outside the image a
//!    neighbour has range 0 and label 0; the image does not wrap around in
//!    yaw). Empty pixels count as infinitely far; the window's centre is the
//!    point itself (its own range, the pixel's label). A neighbour's
//!    distance is `|range - own range| * (1 - g)`, g the S x S Gaussian of
//!    `sigma` pixels normalised to sum 1 (nearer in the image weighs less,
//!    so it is "closer").
//! 4. The k smallest distances (on equal distances the earlier one in the
//!    window, row-major; the reference's `topk` leaves ties unspecified);
//!    a neighbour farther than `cutoff` votes for an extra "invalid" bin q
//!    (with `cutoff <= 0` there is no cut-off).
//! 5. The label is the class in `1..q-1` with the most votes, the first on
//!    ties: class 0 (unlabeled) and the invalid bin never win, and a point
//!    without any vote for a class in `1..q-1` gets class 1, as in the
//!    reference (`argmax` over `votes[1:-1]`, plus 1).
//!
//! One departure, only where `cutoff <= 0`: the reference then lets empty
//! pixels vote with the network's output there, which per-point scores do
//! not have; here they vote for class 0, i.e. not at all.
//!
//! ## The temporal version ([`RangenetKnnStream`])
//!
//! The same vote with more candidates. Each of the K previous frames is
//! moved into frame t with the poses (float64, `velo_t_from_velo_u`) and
//! projected into frame t's range image as a layer of its own (its closest
//! point per pixel, its label the segmenter's argmax in that frame: the raw
//! evidence, so that no frame's vote is counted twice through an earlier
//! refinement). A point's candidates are its S x S window in frame t's
//! image, then the same window in each previous frame's layer (t-1 first),
//! with the same distance and weights (a previous frame's centre pixel is a
//! real neighbour, not the point itself, so it gets the centre weight); the
//! k nearest of all of them vote as above. So the previous frames take part
//! only where they agree in range with the point, within the cut-off, and
//! compete with the frame's own neighbours for the k votes: a static
//! surface seen again gets more votes from it, a moving object's old
//! position (a different range at that pixel) none. Previous points outside
//! the vertical field of view are dropped instead of being clamped onto
//! the border rows (clamping is right for the frame's own points, which
//! must each get a pixel, but would stack a whole slice of an older scan
//! onto one row). At the start of a sequence only the frames that exist
//! vote (frame 0 gives the single-frame result).

use std::collections::VecDeque;

use glam::DMat4;
use p2net_kitti::Scores;
use rayon::prelude::*;

use crate::align::CHUNK;
use crate::{Result, TemporalError, transform_points};

/// The largest window side `S` (and image side) accepted.
pub const MAX_SEARCH: usize = 63;
/// The most neighbours `k` a vote takes.
pub const MAX_KNN: usize = 256;

/// The spherical (range-image) projection of a rotating LiDAR.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeProjection {
    /// Rows (one per laser for a 64-beam sensor).
    pub height: usize,
    /// Columns (azimuth bins over 360 degrees).
    pub width: usize,
    /// Upper edge of the vertical field of view, degrees.
    pub fov_up: f32,
    /// Lower edge of the vertical field of view, degrees (negative below
    /// the horizon).
    pub fov_down: f32,
}

impl RangeProjection {
    /// The Velodyne HDL-64E of KITTI as RangeNet++ and 3D-MiniNet project
    /// it: 64 x 2048, +3 to -25 degrees.
    pub const HDL64: RangeProjection = RangeProjection {
        height: 64,
        width: 2048,
        fov_up: 3.0,
        fov_down: -25.0,
    };

    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(TemporalError::RangenetKnn(msg));
        if !(1..=1 << 16).contains(&self.height) || !(1..=1 << 16).contains(&self.width) {
            return bad(format!(
                "range image {} x {}: each side must be in 1..=65536",
                self.height, self.width
            ));
        }
        let in_range = |v: f32| v.is_finite() && (-90.0..=90.0).contains(&v);
        if !in_range(self.fov_up) || !in_range(self.fov_down) || self.fov_up <= self.fov_down {
            return bad(format!(
                "field of view {} .. {} degrees: need -90 <= down < up <= 90",
                self.fov_down, self.fov_up
            ));
        }
        Ok(())
    }

    /// Pixels in the image.
    pub fn pixels(&self) -> usize {
        self.height * self.width
    }

    /// The point's range and its (row, column) before clamping, in the
    /// reference's float32 arithmetic (`laserscan.py`,
    /// `do_range_projection`): yaw = -atan2(y, x), pitch = asin(z / range),
    /// column = floor(W (yaw / pi + 1) / 2), row = floor(H (1 - (pitch +
    /// |down|) / fov)). The constants are float64 in the reference and
    /// meet float32 arrays, so they are rounded to float32 first.
    fn raw_pixel(&self, p: &[f32; 3]) -> (f32, f32, f32) {
        let up = self.fov_up as f64 / 180.0 * std::f64::consts::PI;
        let down = self.fov_down as f64 / 180.0 * std::f64::consts::PI;
        let fov = (down.abs() + up.abs()) as f32;
        let [x, y, z] = *p;
        // numpy's norm over 3 values: the first, plus the pairwise sum of
        // the other two.
        let range = (x * x + (y * y + z * z)).sqrt();
        let yaw = -y.atan2(x);
        let pitch = (z / range).asin();
        let col = 0.5f32 * (yaw / std::f32::consts::PI + 1.0) * self.width as f32;
        let row = (1.0f32 - (pitch + down.abs() as f32) / fov) * self.height as f32;
        (range, row.floor(), col.floor())
    }

    /// The point's range and pixel (row-major index), clamped into the
    /// image as the reference does (a NaN, the sensor's origin, gives 0).
    pub fn project(&self, p: &[f32; 3]) -> (f32, usize) {
        let (range, row, col) = self.raw_pixel(p);
        let clamp = |v: f32, n: usize| v.min((n - 1) as f32).max(0.0) as usize;
        (
            range,
            clamp(row, self.height) * self.width + clamp(col, self.width),
        )
    }

    /// [`RangeProjection::project`] for a point that may lie outside the
    /// vertical field of view: `None` there instead of the border row.
    fn project_within(&self, p: &[f32; 3]) -> Option<(f32, usize)> {
        let (range, row, col) = self.raw_pixel(p);
        if !(row >= 0.0 && row < self.height as f32 && range.is_finite()) {
            return None;
        }
        let col = col.min((self.width - 1) as f32).max(0.0) as usize;
        Some((range, row as usize * self.width + col))
    }
}

impl Default for RangeProjection {
    fn default() -> Self {
        RangeProjection::HDL64
    }
}

/// A range image: per pixel the range of its closest point (-1: empty) and
/// that point's label.
#[derive(Debug, Clone)]
pub struct RangeImage {
    pub projection: RangeProjection,
    pub range: Vec<f32>,
    pub label: Vec<u32>,
}

/// Where the points of frame t fall in their own range image.
#[derive(Debug, Clone)]
pub struct ProjectedPoints {
    /// Each point's range (the reference's `unproj_range`).
    pub range: Vec<f32>,
    /// Each point's pixel, row-major.
    pub pixel: Vec<u32>,
}

impl RangeImage {
    fn empty(projection: RangeProjection) -> RangeImage {
        RangeImage {
            projection,
            range: vec![-1.0; projection.pixels()],
            label: vec![0; projection.pixels()],
        }
    }

    /// Writes a point: the closest one keeps the pixel.
    fn put(&mut self, pixel: usize, range: f32, label: u32) {
        let held = self.range[pixel];
        if held < 0.0 || range < held {
            self.range[pixel] = range;
            self.label[pixel] = label;
        }
    }

    /// A frame's own image: every point gets a pixel (clamped).
    pub fn of_frame(
        projection: RangeProjection,
        xyz: &[[f32; 3]],
        labels: &[u32],
    ) -> (RangeImage, ProjectedPoints) {
        assert_eq!(xyz.len(), labels.len());
        let (range, pixel): (Vec<f32>, Vec<u32>) = xyz
            .par_iter()
            .with_min_len(CHUNK)
            .map(|p| {
                let (r, px) = projection.project(p);
                (r, px as u32)
            })
            .unzip();
        let mut image = RangeImage::empty(projection);
        for ((&r, &px), &l) in range.iter().zip(&pixel).zip(labels) {
            image.put(px as usize, r, l);
        }
        (image, ProjectedPoints { range, pixel })
    }

    /// An image of points already moved into the frame's coordinates
    /// (a previous frame's layer): points outside the field of view are
    /// dropped.
    pub fn of_points_within(
        projection: RangeProjection,
        xyz: &[[f32; 3]],
        labels: &[u32],
    ) -> RangeImage {
        assert_eq!(xyz.len(), labels.len());
        let mut image = RangeImage::empty(projection);
        for (p, &l) in xyz.iter().zip(labels) {
            if let Some((r, px)) = projection.project_within(p) {
                image.put(px, r, l);
            }
        }
        image
    }
}

/// Per point, the argmax over all q classes (the first on ties), as the
/// reference's `proj_output.argmax(dim=0)`.
pub fn argmax_labels(scores: &Scores) -> Vec<u32> {
    scores
        .data
        .par_chunks_exact(scores.q.max(1))
        .with_min_len(CHUNK)
        .map(|row| p2net_kitti::argmax(row) as u32)
        .collect()
}

/// The RangeNet++ kNN's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangenetKnn {
    /// Neighbours that vote (`knn`).
    pub k: usize,
    /// Side of the range-image window searched (`search`, odd).
    pub search: usize,
    /// Width in pixels of the Gaussian that weighs the window (`sigma`).
    pub sigma: f32,
    /// Neighbours farther than this (weighted range difference, metres)
    /// vote for nothing (`cutoff`; <= 0: no cut-off).
    pub cutoff: f32,
    pub projection: RangeProjection,
}

impl Default for RangenetKnn {
    /// RangeNet++'s published settings: k = 5, 5 x 5 window, sigma 1,
    /// cut-off 1 m, the HDL-64 image.
    fn default() -> Self {
        RangenetKnn {
            k: 5,
            search: 5,
            sigma: 1.0,
            cutoff: 1.0,
            projection: RangeProjection::HDL64,
        }
    }
}

impl RangenetKnn {
    /// 3D-MiniNet's settings (its `arch_cfg.yaml`): k = 7, 7 x 7, sigma 1,
    /// cut-off 2 m, 64 x 2048.
    pub fn mininet() -> RangenetKnn {
        RangenetKnn {
            k: 7,
            search: 7,
            sigma: 1.0,
            cutoff: 2.0,
            projection: RangeProjection::HDL64,
        }
    }

    /// Checks the parameters for a vote over `layers` windows (1 for the
    /// single-frame method, 1 + K for the temporal one).
    pub fn validate(&self, layers: usize) -> Result<()> {
        let bad = |msg: String| Err(TemporalError::RangenetKnn(msg));
        self.projection.validate()?;
        if self.search.is_multiple_of(2) || !(1..=MAX_SEARCH).contains(&self.search) {
            return bad(format!(
                "search window {}: must be odd, in 1..={MAX_SEARCH}",
                self.search
            ));
        }
        let candidates = layers * self.search * self.search;
        if !(1..=MAX_KNN.min(candidates)).contains(&self.k) {
            return bad(format!(
                "k = {}: must be in 1..={} ({candidates} candidates in {layers} window(s) of {} x {}, at most {MAX_KNN})",
                self.k,
                MAX_KNN.min(candidates),
                self.search,
                self.search
            ));
        }
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return bad(format!("sigma {}: must be a finite number > 0", self.sigma));
        }
        if !self.cutoff.is_finite() {
            return bad(format!("cut-off {}: must be finite", self.cutoff));
        }
        Ok(())
    }

    /// `1 - g` over the window, row-major, g the normalised Gaussian
    /// (`get_gaussian_kernel` of the reference, in float32).
    pub fn inverse_gaussian(&self) -> Vec<f32> {
        let s = self.search;
        let mean = (s as f32 - 1.0) / 2.0;
        let variance = (self.sigma as f64).powi(2);
        let scale = (1.0 / (2.0 * std::f64::consts::PI * variance)) as f32;
        let two_var = (2.0 * variance) as f32;
        let g: Vec<f32> = (0..s * s)
            .map(|i| {
                let (y, x) = ((i / s) as f32, (i % s) as f32);
                let d2 = (x - mean).powi(2) + (y - mean).powi(2);
                scale * (-d2 / two_var).exp()
            })
            .collect();
        let sum: f32 = g.iter().sum();
        g.iter().map(|v| 1.0 - v / sum).collect()
    }
}

/// The k nearest candidates so far, nearest first; on equal distances the
/// earlier candidate stays ahead.
struct Nearest {
    dist: Vec<f32>,
    label: Vec<u32>,
    k: usize,
}

impl Nearest {
    fn new(k: usize) -> Nearest {
        Nearest {
            dist: Vec::with_capacity(k + 1),
            label: Vec::with_capacity(k + 1),
            k,
        }
    }

    fn clear(&mut self) {
        self.dist.clear();
        self.label.clear();
    }

    fn offer(&mut self, d: f32, label: u32) {
        if self.dist.len() == self.k && d >= self.dist[self.k - 1] {
            return;
        }
        let at = self.dist.partition_point(|&e| e <= d);
        self.dist.insert(at, d);
        self.label.insert(at, label);
        self.dist.truncate(self.k);
        self.label.truncate(self.k);
    }
}

/// What a vote reads: the window weights and the images.
struct VoteSetup<'a> {
    params: &'a RangenetKnn,
    weights: Vec<f32>,
    q: usize,
    /// Frame t's image, then the previous frames' layers.
    layers: Vec<&'a RangeImage>,
}

impl VoteSetup<'_> {
    /// The label of one point of frame t: its range and its pixel.
    fn vote(&self, range: f32, pixel: usize, nearest: &mut Nearest, counts: &mut [u32]) -> u32 {
        let proj = &self.params.projection;
        let (s, pad) = (self.params.search, self.params.search / 2);
        let center = (s * s - 1) / 2;
        let (row, col) = ((pixel / proj.width) as isize, (pixel % proj.width) as isize);
        nearest.clear();
        for (layer, image) in self.layers.iter().enumerate() {
            for (i, &w) in self.weights.iter().enumerate() {
                let y = row + (i / s) as isize - pad as isize;
                let x = col + (i % s) as isize - pad as isize;
                let inside =
                    (0..proj.height as isize).contains(&y) && (0..proj.width as isize).contains(&x);
                // Zero padding outside the image: range 0, label 0.
                let (nb_range, nb_label) = if inside {
                    let at = y as usize * proj.width + x as usize;
                    (image.range[at], image.label[at])
                } else {
                    (0.0, 0)
                };
                let nb_range = if layer == 0 && i == center {
                    range
                } else if nb_range < 0.0 {
                    f32::INFINITY
                } else {
                    nb_range
                };
                nearest.offer((nb_range - range).abs() * w, nb_label);
            }
        }
        counts.fill(0);
        let invalid = self.q;
        for (&d, &l) in nearest.dist.iter().zip(&nearest.label) {
            let cut = self.params.cutoff > 0.0 && d > self.params.cutoff;
            counts[if cut { invalid } else { l as usize }] += 1;
        }
        first_max_between(counts, 1, self.q) as u32
    }

    /// The labels of all points of frame t.
    fn vote_all(&self, points: &ProjectedPoints) -> Vec<u32> {
        let mut out = vec![0u32; points.range.len()];
        out.par_chunks_mut(CHUNK)
            .zip(points.range.par_chunks(CHUNK))
            .zip(points.pixel.par_chunks(CHUNK))
            .for_each(|((out, range), pixel)| {
                let mut nearest = Nearest::new(self.params.k);
                let mut counts = vec![0u32; self.q + 1];
                for ((o, &r), &px) in out.iter_mut().zip(range).zip(pixel) {
                    *o = self.vote(r, px as usize, &mut nearest, &mut counts);
                }
            });
        out
    }
}

/// The index of the first largest count in `lo..hi` (the reference's
/// `votes[1:-1].argmax() + 1`).
fn first_max_between(counts: &[u32], lo: usize, hi: usize) -> usize {
    let mut best = lo;
    for c in lo + 1..hi {
        if counts[c] > counts[best] {
            best = c;
        }
    }
    best
}

/// The RangeNet++ kNN post-processing of one frame: per point, the train id
/// voted (never 0). `xyz` in the sensor's own coordinates, `scores` `N x q`.
pub fn rangenet_knn(xyz: &[[f32; 3]], scores: &Scores, params: &RangenetKnn) -> Result<Vec<u32>> {
    rangenet_knn_with(xyz, scores, &[], params)
}

/// The vote of frame t with previous frames' layers (already moved into
/// frame t, each with its per-point labels).
fn rangenet_knn_with(
    xyz: &[[f32; 3]],
    scores: &Scores,
    previous: &[RangeImage],
    params: &RangenetKnn,
) -> Result<Vec<u32>> {
    params.validate(1 + previous.len())?;
    check_frame(xyz, scores)?;
    let labels = argmax_labels(scores);
    let (image, points) = RangeImage::of_frame(params.projection, xyz, &labels);
    let mut layers = vec![&image];
    layers.extend(previous);
    let setup = VoteSetup {
        params,
        weights: params.inverse_gaussian(),
        q: scores.q,
        layers,
    };
    Ok(setup.vote_all(&points))
}

fn check_frame(xyz: &[[f32; 3]], scores: &Scores) -> Result<()> {
    let bad = |msg: String| Err(TemporalError::RangenetKnn(msg));
    if scores.n != xyz.len() {
        return bad(format!("{} points but {} score rows", xyz.len(), scores.n));
    }
    if scores.q < 2 {
        return bad(format!("{} classes: the vote needs at least 2", scores.q));
    }
    Ok(())
}

/// A previous frame as the temporal vote keeps it.
#[derive(Debug, Clone)]
struct PastFrame {
    world_from_velo: DMat4,
    xyz: Vec<[f32; 3]>,
    labels: Vec<u32>,
}

/// The temporal RangeNet++ kNN (module docs): push the frames of a
/// sequence in order, [`RangenetKnnStream::reset`] before the next one.
#[derive(Debug, Clone)]
pub struct RangenetKnnStream {
    params: RangenetKnn,
    prev: usize,
    history: VecDeque<PastFrame>,
}

impl RangenetKnnStream {
    /// A stream that votes with the `prev` previous frames.
    pub fn new(params: RangenetKnn, prev: usize) -> Result<RangenetKnnStream> {
        if prev == 0 {
            return Err(TemporalError::BadPrev(prev));
        }
        params.validate(1 + prev)?;
        Ok(RangenetKnnStream {
            params,
            prev,
            history: VecDeque::with_capacity(prev + 1),
        })
    }

    pub fn params(&self) -> &RangenetKnn {
        &self.params
    }

    /// Forgets the previous frames.
    pub fn reset(&mut self) {
        self.history.clear();
    }

    /// Labels frame t (train ids) and keeps it for the next frames.
    pub fn push(
        &mut self,
        world_from_velo: DMat4,
        xyz: &[[f32; 3]],
        scores: &Scores,
    ) -> Result<Vec<u32>> {
        check_frame(xyz, scores)?;
        let velo_from_world = world_from_velo.inverse();
        let layers: Vec<RangeImage> = self
            .history
            .iter()
            .rev()
            .map(|past| {
                let moved = transform_points(velo_from_world * past.world_from_velo, &past.xyz);
                RangeImage::of_points_within(self.params.projection, &moved, &past.labels)
            })
            .collect();
        let labels = rangenet_knn_with(xyz, scores, &layers, &self.params)?;
        self.remember(world_from_velo, xyz, scores);
        Ok(labels)
    }

    /// Keeps a frame for the next frames without labelling it.
    pub fn observe(
        &mut self,
        world_from_velo: DMat4,
        xyz: &[[f32; 3]],
        scores: &Scores,
    ) -> Result<()> {
        check_frame(xyz, scores)?;
        self.remember(world_from_velo, xyz, scores);
        Ok(())
    }

    fn remember(&mut self, world_from_velo: DMat4, xyz: &[[f32; 3]], scores: &Scores) {
        if self.history.len() == self.prev {
            self.history.pop_front();
        }
        self.history.push_back(PastFrame {
            world_from_velo,
            xyz: xyz.to_vec(),
            labels: argmax_labels(scores),
        });
    }
}
