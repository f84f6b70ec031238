//! The inference front: a trained run loaded with a precision and a skip
//! setting ([`InferenceOptions`]), as one [`InferenceNet`] that `p2net
//! refine`, `p2net bench` and the online refiner all call.
//!
//! `RUN/calibration.json` ([`Calibration`], written by `p2net calibrate`)
//! holds what the fast settings need from data: the activation ranges of
//! the int8 form and the skip rule chosen on validation sequences. It names
//! the weights file it was made for and that file's checksum, so stale
//! calibration (after more training) is refused instead of used.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};
use crate::folded::{FoldedNet, OffloadedNet};
use crate::quant::{ActivationRanges, Kernel, QuantNet, Reduced};
use crate::rundir::{RunConfig, Which, read_json, write_json};
use crate::skip::SkipRule;

/// The calibration file of a run directory.
pub const CALIBRATION_FILE: &str = "calibration.json";

/// `--precision`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    /// The reference: float32 as trained (BatchNorm folded).
    #[default]
    Fp32,
    /// bf16 activations and weights, float32 sums (AMX where present).
    Bf16,
    /// int8 with per-channel scales from `p2net calibrate` (AMX where present).
    Int8,
    /// The fastest this CPU runs with AMX that the run was calibrated for:
    /// int8, else bf16, else float32.
    Auto,
}

impl Precision {
    pub fn name(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
            Precision::Int8 => "int8",
            Precision::Auto => "auto",
        }
    }
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Precision, String> {
        Ok(match s {
            "fp32" => Precision::Fp32,
            "bf16" => Precision::Bf16,
            "int8" => Precision::Int8,
            "auto" => Precision::Auto,
            other => return Err(format!("{other:?}: expected fp32, bf16, int8 or auto")),
        })
    }
}

/// `--skip`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum SkipMode {
    /// Every point goes through the network.
    #[default]
    Off,
    /// The rule recorded by `p2net calibrate` (none recorded: nothing skipped).
    Auto,
}

impl std::str::FromStr for SkipMode {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<SkipMode, String> {
        match s {
            "off" => Ok(SkipMode::Off),
            "auto" => Ok(SkipMode::Auto),
            other => Err(format!("{other:?}: expected auto or off")),
        }
    }
}

/// How a run is loaded for inference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct InferenceOptions {
    pub precision: Precision,
    pub skip: SkipMode,
}

/// One skip rule tried on the validation sequences.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkipTrial {
    pub rule: SkipRule,
    /// Validation mIoU (0..1) with the rule.
    pub miou: f64,
    /// Fraction of validation points it skips.
    pub skipped: f64,
    /// Fraction of validation points whose label equals the one with every
    /// point through the float32 network. Since calibration.json records
    /// `int8_agreement`, the trials are measured with int8 on the points the
    /// rule keeps (as `--precision auto` runs them); before, with float32.
    pub agreement: f64,
}

/// The skip rule chosen by `p2net calibrate`: the one that skips most
/// among those keeping validation mIoU within `tolerance` of running every
/// point and at least `min_agreement` of the labels unchanged (`rule` is
/// `None` when none does). mIoU alone is a noisy guide on a few validation
/// frames (on the demo's simulated data a rule within 0.1 points on
/// validation cost 0.45 on test while changing 4.5 % of labels); label
/// agreement is the steadier one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkipChoice {
    pub rule: Option<SkipRule>,
    /// Validation mIoU (0..1) with every point through the network (fp32).
    pub full_miou: f64,
    pub tolerance: f64,
    pub min_agreement: f64,
    pub trials: Vec<SkipTrial>,
}

impl SkipChoice {
    /// Picks from `trials` (validation mIoU `full_miou` without skipping).
    pub fn choose(
        full_miou: f64,
        tolerance: f64,
        min_agreement: f64,
        trials: Vec<SkipTrial>,
    ) -> SkipChoice {
        let rule = trials
            .iter()
            .filter(|t| t.miou >= full_miou - tolerance && t.agreement >= min_agreement)
            .max_by(|a, b| a.skipped.total_cmp(&b.skipped))
            .map(|t| t.rule);
        SkipChoice {
            rule,
            full_miou,
            tolerance,
            min_agreement,
            trials,
        }
    }

    /// The chosen rule's trial.
    pub fn chosen(&self) -> Option<&SkipTrial> {
        let rule = self.rule?;
        self.trials.iter().find(|t| t.rule == rule)
    }
}

/// `RUN/calibration.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub p2net_version: String,
    /// The weights file it was made for (`best.safetensors` / `last.safetensors`).
    pub weights: String,
    /// FNV-1a 64 of that file's bytes, hex.
    pub weights_checksum: String,
    pub sequences: Vec<String>,
    pub frames: usize,
    pub points: u64,
    pub ranges: ActivationRanges,
    /// Fraction of the calibration points whose int8 label (every point
    /// through the network) equals float32's; absent in files from before
    /// it was measured.
    #[serde(default)]
    pub int8_agreement: Option<f64>,
    /// The largest int8 activation that agreement (and the skip trials'
    /// agreements) were measured with: [`crate::ACTIVATION_MAX`] (127)
    /// since int8 activations became 7-bit; absent in older files, which
    /// measured them with 8-bit activations (their ranges still apply).
    #[serde(default)]
    pub int8_activation_max: Option<u8>,
    pub skip: SkipChoice,
}

/// FNV-1a 64 of a file's bytes, as 16 hex digits.
pub fn file_checksum(path: &Path) -> Result<String> {
    let bytes = p2net_kitti::read_file(path)?;
    let mut h: u64 = 0xcbf29ce484222325;
    for b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    Ok(format!("{h:016x}"))
}

impl Calibration {
    pub fn path(run_dir: &Path) -> PathBuf {
        run_dir.join(CALIBRATION_FILE)
    }

    /// Writes `RUN/calibration.json` atomically.
    pub fn save(&self, run_dir: &Path) -> Result<()> {
        write_json(&Self::path(run_dir), self)
    }

    /// The run's calibration for the weights `which`: `Ok(None)` when the
    /// run has none; an error when it is unreadable or made for other
    /// weights (stale).
    pub fn load(run_dir: &Path, which: Which) -> Result<Option<Calibration>> {
        let path = Self::path(run_dir);
        if !path.is_file() {
            return Ok(None);
        }
        let cal: Calibration = read_json(&path)?;
        if cal.weights != which.file_name() {
            return Err(ModelError::bad_format(
                &path,
                format!(
                    "made for {}, but {} are loaded: run `p2net calibrate` with these weights",
                    cal.weights,
                    which.file_name()
                ),
            ));
        }
        let now = file_checksum(&run_dir.join(which.file_name()))?;
        if now != cal.weights_checksum {
            return Err(ModelError::bad_format(
                &path,
                format!(
                    "made for other weights ({} has changed since): run `p2net calibrate` again",
                    which.file_name()
                ),
            ));
        }
        Ok(Some(cal))
    }
}

/// The network of a run as inference uses it: float32, bf16 or int8, with
/// or without a skip rule.
#[derive(Clone, Debug)]
pub struct InferenceNet {
    fp32: FoldedNet,
    quant: Option<QuantNet>,
    /// The float32 layers on another device (`--device gpu`), if any.
    offload: Option<std::sync::Arc<dyn OffloadedNet>>,
    skip: Option<SkipRule>,
    q: usize,
    k: usize,
    /// What `auto` settled on and why, for the user.
    notes: Vec<String>,
}

/// Refined probabilities of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Refinement {
    /// Row-major `n x q`.
    pub probs: Vec<f32>,
    /// Points that kept their own scores (skip rule).
    pub skipped: usize,
    /// Points int8 ran again in bf16 (near ties, [`QuantNet::RECHECK_MARGIN`]).
    pub rechecked: usize,
}

impl InferenceNet {
    /// `fp32` at `options`, with the run's calibration (if any).
    pub fn new(
        fp32: FoldedNet,
        k: usize,
        calibration: Option<&Calibration>,
        options: &InferenceOptions,
    ) -> Result<InferenceNet> {
        let q = fp32.num_classes();
        let mut notes = Vec::new();
        // The CPU tier (P2NET_CPU honoured); a tier this CPU lacks is
        // refused here, before any work.
        let tier = p2net_cpu::selected().map_err(|e| ModelError::Device(e.to_string()))?;
        let kernel8 = Kernel::for_tier(tier, Reduced::Int8);
        let kernel16 = Kernel::for_tier(tier, Reduced::Bf16);
        // int8 beats fp32 on every SIMD kernel (AVX2 too); bf16 only on AMX.
        let fast8 = kernel8 != Kernel::Portable;
        let amx16 = kernel16 == Kernel::Amx;
        let precision = match options.precision {
            Precision::Auto if fast8 && calibration.is_some() => Precision::Int8,
            Precision::Auto if amx16 => {
                if fast8 {
                    notes.push(
                        "auto: bf16 (the run has no calibration.json for int8: `p2net calibrate`)"
                            .into(),
                    );
                }
                Precision::Bf16
            }
            Precision::Auto if fast8 => {
                notes.push(
                    "auto: fp32 (the run has no calibration.json for int8: `p2net calibrate`)"
                        .into(),
                );
                Precision::Fp32
            }
            Precision::Auto => {
                notes.push(format!(
                    "auto: fp32 (CPU tier {tier}: no SIMD int8 kernel; AVX2 or better has one)"
                ));
                Precision::Fp32
            }
            p => p,
        };
        let quant = match precision {
            Precision::Fp32 | Precision::Auto => None,
            Precision::Bf16 => Some(QuantNet::bf16(&fp32, kernel16)),
            Precision::Int8 => {
                let cal = calibration.ok_or_else(|| {
                    ModelError::Input(
                        "--precision int8 needs the run's calibration.json: run `p2net calibrate \
                         --model RUN --dataset D --scores S` first (or use bf16 / auto)"
                            .into(),
                    )
                })?;
                if cal.int8_activation_max != Some(crate::ACTIVATION_MAX) {
                    notes.push(
                        "int8: calibration.json's agreements were measured with 8-bit \
                         activations (int8 is 7-bit now; its ranges still apply): run \
                         `p2net calibrate` again to measure them anew"
                            .into(),
                    );
                }
                Some(QuantNet::int8(&fp32, &cal.ranges, kernel8)?)
            }
        };
        if let Some(qn) = &quant
            && qn.kernel() == Kernel::Portable
        {
            notes.push(format!(
                "{}: CPU tier {tier} has no SIMD kernel for it, running the portable kernel (slow)",
                qn.precision().name()
            ));
        } else if let Some(qn) = &quant
            && qn.precision() == Reduced::Bf16
            && qn.kernel() != Kernel::Amx
        {
            notes.push(format!(
                "bf16: no bf16 hardware (CPU tier {tier}), computed in float32 on {} (fp32 is faster here)",
                qn.kernel().name()
            ));
        }
        let skip = match options.skip {
            SkipMode::Off => None,
            SkipMode::Auto => match calibration {
                None => {
                    notes.push(
                        "skip auto: the run has no calibration.json, nothing is skipped".into(),
                    );
                    None
                }
                Some(cal) => {
                    if cal.skip.rule.is_none() {
                        notes.push(
                            "skip auto: no rule kept validation mIoU, nothing is skipped".into(),
                        );
                    }
                    cal.skip.rule
                }
            },
        };
        Ok(InferenceNet {
            fp32,
            quant,
            offload: None,
            skip,
            q,
            k,
            notes,
        })
    }

    /// The float32 network as it is, every point through it.
    pub fn from_fp32(fp32: FoldedNet, k: usize) -> InferenceNet {
        InferenceNet {
            q: fp32.num_classes(),
            fp32,
            quant: None,
            offload: None,
            skip: None,
            k,
            notes: Vec::new(),
        }
    }

    /// The float32 network's layers run by `net` (another device) instead
    /// of the host; the skip rule, the head and the softmax stay on the
    /// host. Refused for a reduced-precision network (those are the host's
    /// kernels) and for an offloaded network of other widths.
    pub fn with_offload(mut self, net: std::sync::Arc<dyn OffloadedNet>) -> Result<InferenceNet> {
        if let Some(q) = &self.quant {
            return Err(ModelError::Input(format!(
                "--precision {} runs on the CPU's kernels; on {} P²Net runs in fp32 \
                 (--precision fp32 or auto)",
                q.precision().name(),
                net.device_name()
            )));
        }
        let probe = net.forward(&vec![0.0; self.input_dim()], 1, self.input_dim())?;
        if probe.len() != self.fp32.output_width() {
            return Err(ModelError::Input(format!(
                "the network on {} gives {} outputs per row, the run's {}",
                net.device_name(),
                probe.len(),
                self.fp32.output_width()
            )));
        }
        self.offload = Some(net);
        Ok(self)
    }

    /// "fp32", "int8 (AMX)", "int8 (AVX2, recheck fp32)", "bf16 (portable)".
    pub fn precision_name(&self) -> String {
        if let Some(net) = &self.offload {
            return format!("fp32 ({})", net.device_name());
        }
        match &self.quant {
            None => "fp32".into(),
            Some(q) => match q.recheck_precision() {
                Some(r) if r != "bf16" => format!(
                    "{} ({}, recheck {r})",
                    q.precision().name(),
                    q.kernel().describe()
                ),
                _ => format!("{} ({})", q.precision().name(), q.kernel().describe()),
            },
        }
    }

    pub fn skip_rule(&self) -> Option<SkipRule> {
        self.skip
    }

    /// What `auto` chose and other remarks for the user.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    pub fn fp32(&self) -> &FoldedNet {
        &self.fp32
    }

    pub fn input_dim(&self) -> usize {
        self.fp32.input_dim()
    }

    pub fn num_classes(&self) -> usize {
        self.q
    }

    /// Refined probabilities of one frame's feature matrix (`n x cols`):
    /// skipped rows keep their own scores `c_t`, the others go through the
    /// network.
    pub fn refine(&self, features: &[f32], n: usize, cols: usize) -> Result<Refinement> {
        let Some(rule) = self.skip else {
            let (probs, rechecked) = self.scores_of_rows(features, n, cols, None)?;
            return Ok(Refinement {
                probs,
                skipped: 0,
                rechecked,
            });
        };
        self.check_matrix(features, n, cols)?;
        let q = self.q;
        let mask = rule.mask(features, cols, q, self.k);
        let keep: Vec<u32> = (0..n as u32).filter(|&i| !mask[i as usize]).collect();
        let (net, rechecked) = self.scores_of_rows(features, n, cols, Some(&keep))?;
        let own = self.k * (q + 5) + 1;
        let mut probs = vec![0.0f32; n * q];
        for (i, skipped) in mask.iter().enumerate() {
            if *skipped {
                probs[i * q..(i + 1) * q].copy_from_slice(&features[i * cols + own..][..q]);
            }
        }
        scatter_rows(&mut probs, &keep, &net, q);
        Ok(Refinement {
            probs,
            skipped: n - keep.len(),
            rechecked,
        })
    }

    /// [`InferenceNet::refine`] with the skip rule decided before the
    /// features were built (`SkipRule::skips_row` on each point's
    /// previous-frame blocks, e.g. `p2net_refiner::network_rows`): `features`
    /// holds only the rows `rows` (ascending) of the frame's matrix, which
    /// the network scores whatever the rule; every other point keeps its
    /// own scores, row i of `own` (the frame's `n x q` segmenter scores).
    /// Gives what `refine` gives on the whole matrix.
    pub fn refine_rows(
        &self,
        features: &[f32],
        cols: usize,
        rows: &[u32],
        own: &[f32],
    ) -> Result<Refinement> {
        let q = self.q;
        let n = own.len() / q;
        if own.len() != n * q || rows.last().is_some_and(|&r| r as usize >= n) {
            return Err(ModelError::Input(format!(
                "{} rows of a frame of {} scores of {q} classes",
                rows.len(),
                own.len()
            )));
        }
        let (net, rechecked) = self.scores_of_rows(features, rows.len(), cols, None)?;
        let mut probs = own.to_vec();
        scatter_rows(&mut probs, rows, &net, q);
        Ok(Refinement {
            probs,
            skipped: n - rows.len(),
            rechecked,
        })
    }

    fn check_matrix(&self, features: &[f32], n: usize, cols: usize) -> Result<()> {
        if cols != self.input_dim() || features.len() != n * cols {
            return Err(ModelError::Input(format!(
                "feature matrix of {} floats as {n} x {cols}; the network takes {} columns",
                features.len(),
                self.input_dim()
            )));
        }
        Ok(())
    }

    /// The network's probabilities of the listed rows (every row: `None`)
    /// at this net's precision, and how many int8 ran again (near ties).
    fn scores_of_rows(
        &self,
        features: &[f32],
        n: usize,
        cols: usize,
        rows: Option<&[u32]>,
    ) -> Result<(Vec<f32>, usize)> {
        let fp32 = |x: &[f32], n: usize| -> Result<Vec<f32>> {
            match &self.offload {
                None => self.fp32.predict_proba(x, n, cols),
                Some(net) => {
                    self.check_matrix(x, n, cols)?;
                    let out = net.forward(x, n, cols)?;
                    self.fp32.proba_from_outputs(&out, x, n, cols)
                }
            }
        };
        match (&self.quant, rows) {
            // The reduced-precision net reads the listed rows in place.
            (Some(quant), _) => quant.predict_proba_counted(features, n, cols, rows),
            (None, None) => Ok((fp32(features, n)?, 0)),
            // Only `refine` lists rows here, after its own check_matrix.
            (None, Some(keep)) => {
                let mut packed = Vec::with_capacity(keep.len() * cols);
                for &i in keep {
                    let i = i as usize;
                    packed.extend_from_slice(&features[i * cols..(i + 1) * cols]);
                }
                Ok((fp32(&packed, keep.len())?, 0))
            }
        }
    }

    /// [`InferenceNet::refine`]'s probabilities.
    pub fn predict_proba(&self, features: &[f32], n: usize, cols: usize) -> Result<Vec<f32>> {
        Ok(self.refine(features, n, cols)?.probs)
    }
}

/// Loads a trained run for inference at `options`: the checks of
/// [`crate::load_model`], then the run's calibration (refused when stale).
pub fn load_inference(
    run_dir: &Path,
    which: Which,
    q: usize,
    fingerprint: &str,
    options: &InferenceOptions,
) -> Result<(RunConfig, InferenceNet)> {
    let (config, fp32) = crate::run::load_model(run_dir, which, q, fingerprint)?;
    let calibration = match Calibration::load(run_dir, which) {
        Ok(c) => c,
        // Stale or broken calibration only matters to settings that use it.
        Err(_) if options.precision == Precision::Fp32 && options.skip == SkipMode::Off => None,
        Err(e) => return Err(e),
    };
    let net = InferenceNet::new(fp32, config.net.k, calibration.as_ref(), options)?;
    Ok((config, net))
}

/// Row r of `net` (`q` probabilities) into row `rows[r]` of `probs`.
fn scatter_rows(probs: &mut [f32], rows: &[u32], net: &[f32], q: usize) {
    for (r, &i) in rows.iter().enumerate() {
        let i = i as usize;
        probs[i * q..(i + 1) * q].copy_from_slice(&net[r * q..(r + 1) * q]);
    }
}
