//! What labelled scans look like in numbers (class shares, points per
//! frame, range and remission distributions), and the same numbers
//! measured on real KITTI frames, so that a simulated dataset can be put
//! beside real data (`p2net info`, the simulator's realism test).

use serde::Serialize;

use crate::{LabelConfig, RawToTrain, Scan};

/// The quantiles summarised: the deciles.
pub const DECILES: [f64; 9] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9];

/// Range histogram: 5 cm bins up to 200 m (quantiles to about a centimetre).
const RANGE_BIN_M: f64 = 0.05;
const RANGE_BINS: usize = 4000;
/// Remission histogram: bins of 0.001 over [0, 1].
const REMISSION_BINS: usize = 1000;

/// Points, classes, ranges and remissions of a set of frames, accumulated
/// frame by frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanStats {
    pub frames: u64,
    pub points: u64,
    /// Points per train id (labels not in the label map count as 0).
    pub class_points: Vec<u64>,
    range_hist: Vec<u64>,
    remission_hist: Vec<u64>,
    zero_remission: u64,
    within_5m: u64,
}

/// The numbers of [`ScanStats`], rounded for reading and for JSON: shares
/// in percent, ranges in metres.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatsSummary {
    pub frames: u64,
    pub points_per_frame: f64,
    /// (class name, percent of the points), in train-id order.
    pub class_shares: Vec<(String, f64)>,
    pub range_deciles_m: [f64; 9],
    pub within_5m_percent: f64,
    pub remission_deciles: [f64; 9],
    pub zero_remission_percent: f64,
}

impl ScanStats {
    pub fn new(num_classes: usize) -> ScanStats {
        ScanStats {
            frames: 0,
            points: 0,
            class_points: vec![0; num_classes.max(1)],
            range_hist: vec![0; RANGE_BINS],
            remission_hist: vec![0; REMISSION_BINS],
            zero_remission: 0,
            within_5m: 0,
        }
    }

    /// Adds one frame; `labels` (raw label words, one per point) may be
    /// absent for unlabelled data.
    pub fn add_frame(&mut self, scan: &Scan, labels: Option<&[u32]>, lut: &RawToTrain) {
        self.frames += 1;
        self.points += scan.len() as u64;
        for (p, &r) in scan.xyz.iter().zip(&scan.remission) {
            let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() as f64;
            self.within_5m += u64::from(range < 5.0);
            self.range_hist[bin(range / RANGE_BIN_M, RANGE_BINS)] += 1;
            self.zero_remission += u64::from(r == 0.0);
            self.remission_hist[bin(r as f64 * REMISSION_BINS as f64, REMISSION_BINS)] += 1;
        }
        lut.count_into(labels.unwrap_or(&[]), &mut self.class_points);
    }

    /// Adds everything `other` counted.
    pub fn merge(&mut self, other: &ScanStats) {
        self.frames += other.frames;
        self.points += other.points;
        self.zero_remission += other.zero_remission;
        self.within_5m += other.within_5m;
        add_into(&mut self.class_points, &other.class_points);
        add_into(&mut self.range_hist, &other.range_hist);
        add_into(&mut self.remission_hist, &other.remission_hist);
    }

    pub fn points_per_frame(&self) -> f64 {
        self.points as f64 / self.frames.max(1) as f64
    }

    /// Percent of the labelled points in train class `c`.
    pub fn class_percent(&self, c: usize) -> f64 {
        let all: u64 = self.class_points.iter().sum();
        percent(self.class_points.get(c).copied().unwrap_or(0), all)
    }

    pub fn range_deciles(&self) -> [f64; 9] {
        DECILES.map(|q| quantile(&self.range_hist, q) * RANGE_BIN_M)
    }

    pub fn remission_deciles(&self) -> [f64; 9] {
        DECILES.map(|q| quantile(&self.remission_hist, q) / REMISSION_BINS as f64)
    }

    pub fn within_5m_percent(&self) -> f64 {
        percent(self.within_5m, self.points)
    }

    pub fn zero_remission_percent(&self) -> f64 {
        percent(self.zero_remission, self.points)
    }

    /// The numbers rounded: points per frame to 1, shares to 0.01, ranges to 1 cm,
    /// remissions to 0.001.
    pub fn summary(&self, config: &LabelConfig) -> StatsSummary {
        StatsSummary {
            frames: self.frames,
            points_per_frame: self.points_per_frame().round(),
            class_shares: (0..self.class_points.len())
                .map(|c| (config.class_name(c), round(self.class_percent(c), 100.0)))
                .collect(),
            range_deciles_m: self.range_deciles().map(|v| round(v, 100.0)),
            within_5m_percent: round(self.within_5m_percent(), 100.0),
            remission_deciles: self.remission_deciles().map(|v| round(v, 1000.0)),
            zero_remission_percent: round(self.zero_remission_percent(), 100.0),
        }
    }
}

fn bin(x: f64, n: usize) -> usize {
    (x.max(0.0) as usize).min(n - 1)
}

fn add_into(a: &mut Vec<u64>, b: &[u64]) {
    if a.len() < b.len() {
        a.resize(b.len(), 0);
    }
    a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
}

fn percent(n: u64, all: u64) -> f64 {
    100.0 * n as f64 / all.max(1) as f64
}

fn round(v: f64, per_unit: f64) -> f64 {
    (v * per_unit).round() / per_unit
}

/// The `q` quantile of a histogram, in bin units, linear within the bin.
fn quantile(hist: &[u64], q: f64) -> f64 {
    let total: u64 = hist.iter().sum();
    if total == 0 {
        return 0.0;
    }
    let target = q * total as f64;
    let mut below = 0u64;
    for (i, &n) in hist.iter().enumerate() {
        if n > 0 && (below + n) as f64 >= target {
            return i as f64 + (target - below as f64) / n as f64;
        }
        below += n;
    }
    hist.len() as f64
}

/// Real KITTI scans in the numbers of [`StatsSummary`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RealReference {
    /// Which frames were measured.
    pub source: &'static str,
    /// Which frames the class shares are of.
    pub class_source: &'static str,
    pub frames: u64,
    pub points_per_frame: f64,
    /// (class name, percent of the labelled points), classes of 0.05 % or more.
    pub class_shares: &'static [(&'static str, f64)],
    pub range_deciles_m: [f64; 9],
    pub within_5m_percent: f64,
    pub remission_deciles: [f64; 9],
    pub zero_remission_percent: f64,
}

impl RealReference {
    /// The share of class `name` in percent (0 for a class not listed).
    pub fn class_percent(&self, name: &str) -> f64 {
        self.class_shares
            .iter()
            .find(|(n, _)| *n == name)
            .map_or(0.0, |(_, v)| *v)
    }
}

/// Class shares of 110 real SemanticKITTI frames (sequences 00-10, 10
/// frames each), as given in issue 11; the rest are below 0.05 %. Moving
/// cars are counted as cars.
pub const KITTI_110_CLASS_SHARES: &[(&str, f64)] = &[
    ("road", 28.5),
    ("vegetation", 19.5),
    ("terrain", 15.6),
    ("sidewalk", 13.8),
    ("building", 7.4),
    ("unlabeled", 4.7),
    ("fence", 3.7),
    ("car", 2.3),
    ("parking", 1.2),
    ("other-ground", 1.1),
    ("trunk", 0.8),
    ("pole", 0.5),
    ("truck", 0.4),
    ("other-vehicle", 0.3),
    ("traffic-sign", 0.2),
    ("person", 0.1),
];

/// The 20 real frames beside the repository (`../shared/realdata/mini-kitti`:
/// SemanticKITTI sequences 00 and 01, 10 labelled scans each), measured with
/// [`ScanStats`] over all their points and rounded as [`ScanStats::summary`]
/// rounds (the realdata test of p2net-sim recomputes them). The class shares
/// are those of the 110 frames ([`KITTI_110_CLASS_SHARES`]), which stand for
/// KITTI better than 20 frames of two sequences do.
pub const REAL_KITTI: RealReference = RealReference {
    source: "20 real SemanticKITTI frames of sequences 00 and 01",
    class_source: "110 real SemanticKITTI frames of sequences 00-10",
    frames: 20,
    points_per_frame: 123128.0,
    class_shares: KITTI_110_CLASS_SHARES,
    range_deciles_m: [5.14, 6.05, 7.07, 8.74, 10.75, 13.21, 16.94, 23.34, 36.79],
    within_5m_percent: 8.16,
    remission_deciles: [0.001, 0.17, 0.231, 0.271, 0.3, 0.32, 0.349, 0.379, 0.43],
    zero_remission_percent: 10.78,
};
