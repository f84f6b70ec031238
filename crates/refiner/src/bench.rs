//! P²Net as stages of `p2net_temporal::bench` (`p2net bench`, `p2net
//! ablate`'s timing): the fp32 reference and a fast setting on the same
//! frames, the labels each gives, and how often the fast setting's labels
//! equal the reference's ([`Agreement`]). A fast setting with a skip rule
//! runs as the [`crate::Refiner`] does: the rule first, then the further
//! neighbours and features of the points left to the network only.

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::Arc;
use std::time::Instant;

use p2net_infer::{InferenceNet, SkipRule};
use p2net_kitti::{LabelConfig, Scores};
use p2net_temporal::bench::{BenchReport, Stage, median};
use p2net_temporal::{Features, StreamStep};

use crate::kept::network_rows;

type StageError = Box<dyn std::error::Error + Send + Sync>;

/// What the P²Net stages of one bench run saw: the reference's labels of
/// the current frame and, over all frames, the fast stage's points, how
/// many of its labels equal the reference's, and how many points it
/// skipped or rechecked.
#[derive(Debug, Default)]
pub struct Agreement {
    pub reference: Vec<usize>,
    pub points: u64,
    pub same: u64,
    pub skipped: u64,
    pub rechecked: u64,
    /// Per frame, the fast stage's parts with a skip rule (ms): the rule,
    /// the further neighbours, the features, the network.
    pub parts_ms: Vec<[f64; 4]>,
}

/// The fast setting of a bench run beside the fp32 reference.
#[derive(Clone, Debug, PartialEq)]
pub struct FastReport {
    /// [`InferenceNet::precision_name`].
    pub precision: String,
    pub skip: Option<SkipRule>,
    /// Fraction of points whose label equals the reference's.
    pub agreement: f64,
    pub skipped_fraction: f64,
    pub rechecked_fraction: f64,
    /// With a skip rule: the medians of [`Agreement::parts_ms`] (the fast
    /// stage then searches the further neighbours and builds the features
    /// of the points it scores itself: [`refine_total`]).
    pub parts_ms: Option<[f64; 4]>,
}

impl Agreement {
    /// The fast network `net`'s report from what its stage saw.
    pub fn report(&self, net: &InferenceNet) -> FastReport {
        self.report_as(net.precision_name(), net.skip_rule())
    }

    /// The same, for a network described as `precision` with `skip`.
    pub fn report_as(&self, precision: String, skip: Option<SkipRule>) -> FastReport {
        let points = self.points.max(1) as f64;
        FastReport {
            precision,
            skip,
            agreement: self.same as f64 / points,
            skipped_fraction: self.skipped as f64 / points,
            rechecked_fraction: self.rechecked as f64 / points,
            parts_ms: (!self.parts_ms.is_empty()).then(|| {
                let part =
                    |k: usize| median(&self.parts_ms.iter().map(|p| p[k]).collect::<Vec<_>>());
                [part(0), part(1), part(2), part(3)]
            }),
        }
    }
}

/// The P²Net network on the frame's features, then the labels (argmax over
/// the scored classes): the reference (fp32, every point, stage `p2net`)
/// or a fast setting (stage `p2net_fast`), both recording into one
/// [`Agreement`], or the fp32 network on another device (stage
/// `p2net_gpu`, into an [`Agreement`] of its own). The reference stage must
/// come first.
pub struct P2netStage {
    name: &'static str,
    net: InferenceNet,
    classes: Vec<usize>,
    reference: bool,
    /// Where this stage counts its points (the reference: its labels).
    seen: Rc<RefCell<Agreement>>,
    /// Where the reference stage's labels are (the same as `seen` but for
    /// an offloaded stage, which counts on its own).
    against: Rc<RefCell<Agreement>>,
    /// The fast stage's feature matrix, reused from frame to frame.
    features: Features,
}

impl P2netStage {
    /// The fp32 reference stage, named `p2net` (what [`refine_total`] adds).
    pub fn reference(
        net: InferenceNet,
        config: &LabelConfig,
        seen: Rc<RefCell<Agreement>>,
    ) -> P2netStage {
        P2netStage {
            name: "p2net",
            net,
            classes: config.scored_classes(),
            reference: true,
            against: seen.clone(),
            seen,
            features: Features::empty(),
        }
    }

    /// A fast setting's stage, named `p2net_fast`.
    pub fn fast(
        net: InferenceNet,
        config: &LabelConfig,
        seen: Rc<RefCell<Agreement>>,
    ) -> P2netStage {
        P2netStage {
            reference: false,
            name: "p2net_fast",
            ..P2netStage::reference(net, config, seen)
        }
    }

    /// The fp32 network with its layers on another device
    /// ([`InferenceNet::with_offload`]), named `p2net_gpu`: its labels
    /// against the reference's (`against`), counted into its own `seen`.
    pub fn offloaded(
        net: InferenceNet,
        config: &LabelConfig,
        against: Rc<RefCell<Agreement>>,
        seen: Rc<RefCell<Agreement>>,
    ) -> P2netStage {
        P2netStage {
            reference: false,
            name: "p2net_gpu",
            against,
            ..P2netStage::reference(net, config, seen)
        }
    }
}

impl Stage for P2netStage {
    fn name(&self) -> &str {
        self.name
    }
    fn run(&mut self, step: &StreamStep, features: &Features) -> Result<(), StageError> {
        let q = self.net.num_classes();
        let r = match self.net.skip_rule().filter(|_| !self.reference) {
            None => self.net.refine(&features.data, features.n, features.cols)?,
            Some(rule) => {
                // The Refiner's way (`Refiner::push`): the rule on the
                // previous-frame neighbours, then the rest for the points
                // the network scores.
                let t0 = Instant::now();
                let mut own = step.clone();
                let rows: Arc<[u32]> = network_rows(&rule, &own).into();
                let t1 = Instant::now();
                own.search_variants(Some(rows.clone()));
                let t2 = Instant::now();
                own.features_into(&mut self.features);
                let t3 = Instant::now();
                let f = &self.features;
                let r = self
                    .net
                    .refine_rows(&f.data, f.cols, &rows, &step.current.scores.data)?;
                let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
                let parts = [ms(t0, t1), ms(t1, t2), ms(t2, t3), ms(t3, Instant::now())];
                self.seen.borrow_mut().parts_ms.push(parts);
                r
            }
        };
        let labels = Scores::new(step.current.len(), q, r.probs).argmax_among(&self.classes);
        if self.reference {
            self.seen.borrow_mut().reference = labels;
        } else {
            let same = labels
                .iter()
                .zip(&self.against.borrow().reference)
                .filter(|(a, b)| a == b)
                .count();
            let mut seen = self.seen.borrow_mut();
            seen.points += labels.len() as u64;
            seen.skipped += r.skipped as u64;
            seen.rechecked += r.rechecked as u64;
            seen.same += same as u64;
        }
        Ok(())
    }
}

/// Median over frames of align + nn + features + the named network stage:
/// everything from a loaded frame to its labels. With `own_rows` (a fast
/// stage with a skip rule, [`FastReport::parts_ms`]) the stage searched the
/// further neighbours and built the features it needs itself: align + the
/// previous-frame part of nn + the stage.
pub fn refine_total(r: &BenchReport, network: &str, own_rows: bool) -> Option<f64> {
    let at = |name: &str| r.stages.iter().position(|s| s == name);
    let (a, n, f, p) = (at("align")?, at("nn")?, at("features")?, at(network)?);
    let per_frame: Vec<f64> = r
        .per_frame
        .iter()
        .map(|t| {
            if own_rows {
                t.ms[a] + (t.ms[n] - t.nn_variants_ms) + t.ms[p]
            } else {
                t.ms[a] + t.ms[n] + t.ms[f] + t.ms[p]
            }
        })
        .collect();
    Some(median(&per_frame))
}
