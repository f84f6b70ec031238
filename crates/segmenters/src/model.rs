//! Architecture choice, frame preparation, run configuration and weights.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::store::{ModuleRecord, ModuleSnapshot, SafetensorsStore};

use burn::tensor::{Bytes, Device, Gradients, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Result, SegError};
use crate::nets::{IN_CHANNELS, Pn2Geometry, PointNet, PointNet2, PointNet2Config, PointNetConfig};

pub const CONFIG_FILE: &str = "config.json";
pub const METRICS_FILE: &str = "metrics.csv";
pub const LAST_WEIGHTS: &str = "last.safetensors";
pub const BEST_WEIGHTS: &str = "best.safetensors";
pub(crate) const STATE_DIR: &str = "state";
pub(crate) const STATE_MODEL: &str = "model.bpk";
pub(crate) const STATE_OPTIM: &str = "optim.bpk";
pub(crate) const STATE_PROGRESS: &str = "progress.json";
pub(crate) const METRICS_HEADER: &str = "epoch,loss,lr,val_miou,seconds";

/// Which network, with its shape.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "arch")]
pub enum ArchConfig {
    #[serde(rename = "pointnet")]
    PointNet(PointNetConfig),
    #[serde(rename = "pointnet2")]
    PointNet2(PointNet2Config),
}

impl ArchConfig {
    pub fn name(&self) -> &'static str {
        match self {
            ArchConfig::PointNet(_) => "pointnet",
            ArchConfig::PointNet2(_) => "pointnet2",
        }
    }

    /// The original PointNet segmentation network.
    pub fn pointnet(q: usize) -> ArchConfig {
        ArchConfig::PointNet(PointNetConfig::paper(q))
    }

    /// The PointNet++ SSG network of [`PointNet2Config::paper`].
    pub fn pointnet2(q: usize) -> ArchConfig {
        ArchConfig::PointNet2(PointNet2Config::paper(q))
    }

    /// A PointNet for CPU budgets: every width a quarter of the original
    /// (`p2net train-base --width 0.25`). With 8,192 points per step an
    /// epoch of 60 simulated frames takes about 10 s on 2 cores.
    pub fn pointnet_small(q: usize) -> ArchConfig {
        ArchConfig::PointNet(PointNetConfig::paper(q).scaled(0.25))
    }

    /// A PointNet++ for CPU budgets: the 3 finest levels, half the widths, a
    /// quarter of the centroids (`--levels 3 --width 0.5 --npoint-scale
    /// 0.25`). With 8,192 points per step an epoch of 60 simulated frames
    /// takes about 13 s on 2 cores.
    pub fn pointnet2_small(q: usize) -> ArchConfig {
        ArchConfig::PointNet2(
            PointNet2Config::paper(q)
                .with_levels(3)
                .scaled(0.5)
                .with_npoint_scale(0.25),
        )
    }

    pub fn q(&self) -> usize {
        match self {
            ArchConfig::PointNet(c) => c.q,
            ArchConfig::PointNet2(c) => c.q,
        }
    }

    pub fn validate(&self) -> Result<()> {
        match self {
            ArchConfig::PointNet(c) => c.validate(),
            ArchConfig::PointNet2(c) => c.validate(),
        }
        .map_err(SegError::Input)
    }

    /// The network input of the points of one frame: `[n, 4]` rows of
    /// `x, y, z, remission`, and for PointNet++ its sampling and grouping.
    pub fn prepare(&self, xyz: &[[f32; 3]], remission: &[f32]) -> Prepared {
        assert_eq!(xyz.len(), remission.len());
        let mut input = Vec::with_capacity(xyz.len() * IN_CHANNELS);
        for (p, r) in xyz.iter().zip(remission) {
            input.extend([p[0], p[1], p[2], *r]);
        }
        let geometry = match self {
            ArchConfig::PointNet(_) => None,
            ArchConfig::PointNet2(c) => Some(Pn2Geometry::build(c, xyz)),
        };
        Prepared {
            n: xyz.len(),
            input,
            geometry,
        }
    }

    /// A freshly initialised network, drawn from a ChaCha8 stream seeded
    /// with `seed` (see [`crate::nets::seeded_linear`]).
    pub fn init(&self, device: &Device, seed: u64) -> Net {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        match self {
            ArchConfig::PointNet(c) => Net::PointNet(PointNet::new(c, &mut rng, device)),
            ArchConfig::PointNet2(c) => Net::PointNet2(PointNet2::new(c, &mut rng, device)),
        }
    }
}

/// One frame made ready for the network.
#[derive(Clone, Debug)]
pub struct Prepared {
    pub n: usize,
    /// Row-major `n x 4`.
    pub input: Vec<f32>,
    pub geometry: Option<Pn2Geometry>,
}

/// A network of either architecture.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum Net {
    PointNet(PointNet),
    PointNet2(PointNet2),
}

impl Net {
    /// Logits `[n, q]`. BatchNorm uses batch statistics on an autodiff
    /// device and the running ones otherwise.
    pub fn forward(&self, p: &Prepared, device: &Device) -> Tensor<2> {
        let x =
            Tensor::<2>::from_data(TensorData::new(p.input.clone(), [p.n, IN_CHANNELS]), device);
        match self {
            Net::PointNet(m) => m.forward(x),
            Net::PointNet2(m) => m.forward(
                x,
                p.geometry
                    .as_ref()
                    .expect("PointNet++ input prepared without geometry"),
            ),
        }
    }

    /// Without autodiff, for inference.
    pub fn valid(&self) -> Net {
        match self {
            Net::PointNet(m) => Net::PointNet(m.valid()),
            Net::PointNet2(m) => Net::PointNet2(m.valid()),
        }
    }

    pub fn num_params(&self) -> usize {
        match self {
            Net::PointNet(m) => m.num_params(),
            Net::PointNet2(m) => m.num_params(),
        }
    }

    pub(crate) fn step(self, optim: &mut ModuleOptimizer, lr: f64, grads: Gradients) -> Net {
        match self {
            Net::PointNet(m) => {
                let g = GradientsParams::from_grads(grads, &m);
                Net::PointNet(optim.step(lr, m, g))
            }
            Net::PointNet2(m) => {
                let g = GradientsParams::from_grads(grads, &m);
                Net::PointNet2(optim.step(lr, m, g))
            }
        }
    }

    /// Weights as safetensors bytes.
    pub fn to_safetensors(&self) -> std::result::Result<Vec<u8>, String> {
        let mut store = SafetensorsStore::from_bytes(None);
        match self {
            Net::PointNet(m) => m.save_into(&mut store),
            Net::PointNet2(m) => m.save_into(&mut store),
        }
        .map_err(|e| e.to_string())?;
        store.get_bytes().map_err(|e| e.to_string())
    }

    /// A network of shape `arch` with the weights of safetensors bytes;
    /// every parameter must be there and fit.
    pub fn from_safetensors(
        arch: &ArchConfig,
        bytes: Vec<u8>,
        device: &Device,
    ) -> std::result::Result<Net, String> {
        let mut net = arch.init(device, 0);
        let mut store = SafetensorsStore::from_bytes(Some(bytes));
        let result = match &mut net {
            Net::PointNet(m) => m.load_from(&mut store),
            Net::PointNet2(m) => m.load_from(&mut store),
        }
        .map_err(|e| e.to_string())?;
        if !result.errors.is_empty() || !result.missing.is_empty() {
            return Err(format!(
                "weights do not fit the network: errors {:?}, missing {:?}",
                result.errors, result.missing
            ));
        }
        Ok(net)
    }

    pub(crate) fn state_bytes(&self) -> std::result::Result<Vec<u8>, String> {
        let rec = match self {
            Net::PointNet(m) => m.clone().into_record(),
            Net::PointNet2(m) => m.clone().into_record(),
        };
        rec.into_bytes()
            .map(|b| b.to_vec())
            .map_err(|e| format!("{e:?}"))
    }

    pub(crate) fn load_state(self, bytes: Vec<u8>) -> std::result::Result<Net, String> {
        let record =
            ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|e| format!("{e:?}"))?;
        Ok(match self {
            Net::PointNet(m) => {
                Net::PointNet(m.try_load_record(record).map_err(|e| format!("{e:?}"))?)
            }
            Net::PointNet2(m) => {
                Net::PointNet2(m.try_load_record(record).map_err(|e| format!("{e:?}"))?)
            }
        })
    }
}

/// Training settings (the paper's Table II: PointNet 50,000 points, lr
/// 0.01; PointNet++ 45,000 points, lr 0.003; 47 epochs; lr decay 0.9 per
/// epoch). Adam with burn's defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    pub epochs: usize,
    /// Points sampled per frame and step (all of a frame if it has fewer);
    /// also the number of points the network takes at inference.
    pub points: usize,
    pub lr: f64,
    pub lr_decay: f64,
    pub seed: u64,
    /// Validate on every `val_stride`-th frame of the validation sequences.
    #[serde(default = "one")]
    pub val_stride: usize,
    /// Frames prepared ahead of the network by the loader thread.
    #[serde(default = "two")]
    pub prefetch: usize,
}

fn one() -> usize {
    1
}
fn two() -> usize {
    2
}

impl TrainSettings {
    /// The paper's settings for an architecture (`"pointnet"` or
    /// `"pointnet2"`).
    pub fn paper(arch: &str) -> TrainSettings {
        let (points, lr) = if arch == "pointnet2" {
            (45_000, 0.003)
        } else {
            (50_000, 0.01)
        };
        TrainSettings {
            epochs: 47,
            points,
            lr,
            lr_decay: 0.9,
            seed: 0,
            val_stride: 1,
            prefetch: 2,
        }
    }

    /// `lr * lr_decay ^ epoch` (epochs from 0).
    pub fn lr_at(&self, epoch: usize) -> f64 {
        self.lr * self.lr_decay.powi(epoch as i32)
    }
}

/// Everything that defines a run; `RUN/config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SegRunConfig {
    pub p2net_version: String,
    pub net: ArchConfig,
    pub train: TrainSettings,
    /// `LabelConfig::fingerprint()` of the label configuration trained
    /// under.
    pub label_config_fingerprint: String,
    pub train_sequences: Vec<String>,
    pub val_sequences: Vec<String>,
    /// The training dataset (recorded, not compared on resume).
    #[serde(default)]
    pub dataset: PathBuf,
}

impl SegRunConfig {
    /// Refuses a run made for another number of classes or another label
    /// configuration.
    pub fn check_compatible(&self, path: &Path, q: usize, fingerprint: &str) -> Result<()> {
        if self.net.q() != q {
            return Err(SegError::Mismatch {
                path: path.to_path_buf(),
                what: "q (number of classes)".into(),
                expected: q.to_string(),
                found: self.net.q().to_string(),
            });
        }
        if self.label_config_fingerprint != fingerprint {
            return Err(SegError::Mismatch {
                path: path.to_path_buf(),
                what: "label-config fingerprint".into(),
                expected: fingerprint.into(),
                found: self.label_config_fingerprint.clone(),
            });
        }
        Ok(())
    }

    /// What a resumed run must share with the one on disk: everything but
    /// the number of epochs, the prefetch depth and the dataset path.
    pub(crate) fn check_resumable(&self, path: &Path, wanted: &SegRunConfig) -> Result<()> {
        self.check_compatible(path, wanted.net.q(), &wanted.label_config_fingerprint)?;
        let mismatch = |what: &str, expected: String, found: String| SegError::Mismatch {
            path: path.to_path_buf(),
            what: what.into(),
            expected,
            found,
        };
        if self.net != wanted.net {
            return Err(mismatch(
                "network",
                format!("{:?}", wanted.net),
                format!("{:?}", self.net),
            ));
        }
        let (mut a, mut b) = (self.train.clone(), wanted.train.clone());
        (a.epochs, b.epochs, a.prefetch, b.prefetch) = (0, 0, 0, 0);
        if a != b {
            return Err(mismatch(
                "training settings",
                format!("{b:?}"),
                format!("{a:?}"),
            ));
        }
        if self.train_sequences != wanted.train_sequences
            || self.val_sequences != wanted.val_sequences
        {
            return Err(mismatch(
                "sequences (train / val)",
                format!(
                    "{} / {}",
                    wanted.train_sequences.join(","),
                    wanted.val_sequences.join(",")
                ),
                format!(
                    "{} / {}",
                    self.train_sequences.join(","),
                    self.val_sequences.join(",")
                ),
            ));
        }
        Ok(())
    }
}

/// Which weights of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Which {
    /// Best validation mIoU (`best.safetensors`).
    Best,
    /// Last finished epoch (`last.safetensors`).
    Last,
}

impl Which {
    pub fn file_name(self) -> &'static str {
        match self {
            Which::Best => BEST_WEIGHTS,
            Which::Last => LAST_WEIGHTS,
        }
    }
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| SegError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| SegError::file(path, format!("bad JSON: {e}")))
}

pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| SegError::file(path, format!("cannot serialise: {e}")))?;
    text.push('\n');
    p2net_kitti::atomic_write_bytes(path, text.as_bytes())?;
    Ok(())
}

/// `RUN/config.json` of a `p2net train-base` run.
pub fn load_run_config(run_dir: &Path) -> Result<SegRunConfig> {
    let path = run_dir.join(CONFIG_FILE);
    if !path.is_file() {
        return Err(SegError::file(
            &path,
            "not found: is this a `p2net train-base` run directory?",
        ));
    }
    read_json(&path)
}

pub(crate) fn save_weights(net: &Net, path: &Path) -> Result<()> {
    let bytes = net
        .to_safetensors()
        .map_err(|e| SegError::file(path, format!("cannot serialise weights: {e}")))?;
    let bytes = p2net_kitti::canonical_safetensors(path, &bytes)?;
    p2net_kitti::atomic_write_bytes(path, &bytes)?;
    Ok(())
}

pub(crate) fn load_weights(arch: &ArchConfig, path: &Path, device: &Device) -> Result<Net> {
    if !path.is_file() {
        return Err(SegError::file(path, "weights not found"));
    }
    let bytes = p2net_kitti::read_file(path)?;
    p2net_kitti::parse_safetensors_header(path, &bytes)?;
    Net::from_safetensors(arch, bytes, device).map_err(|e| SegError::file(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::SaLevel;

    fn host(t: Tensor<2>) -> Vec<f32> {
        t.into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()
    }

    #[test]
    fn safetensors_round_trip_gives_identical_outputs() {
        let device = Device::flex();
        let ad = device.clone().autodiff();
        let pts: Vec<[f32; 3]> = (0..300)
            .map(|i| {
                let t = i as f32 * 0.37;
                [t.sin() * 10.0, t.cos() * 8.0, (t * 0.1).sin()]
            })
            .collect();
        let rem: Vec<f32> = (0..300).map(|i| (i % 7) as f32 / 7.0).collect();
        let archs = [
            ArchConfig::PointNet(PointNetConfig::paper(5).scaled(0.125)),
            ArchConfig::PointNet2(PointNet2Config {
                q: 5,
                levels: vec![SaLevel {
                    npoint: 40,
                    radius: 3.0,
                    nsample: 8,
                    mlp: vec![8, 16],
                }],
                fp: vec![vec![16]],
                head: vec![8],
            }),
        ];
        for arch in archs {
            let p = arch.prepare(&pts, &rem);
            // One training-mode forward moves the BatchNorm running stats
            // away from their initial values.
            let net = arch.init(&ad, 3);
            let _ = net.forward(&p, &ad);
            let valid = net.valid();
            let bytes = valid.to_safetensors().unwrap();
            let back = Net::from_safetensors(&arch, bytes, &device).unwrap();
            let a = host(valid.forward(&p, &device));
            let b = host(back.forward(&p, &device));
            assert_eq!(a.len(), 300 * 5);
            assert_eq!(a, b, "{}", arch.name());
            // Training state bytes round trip too.
            let state = valid.state_bytes().unwrap();
            let again = arch.init(&device, 4).load_state(state).unwrap();
            assert_eq!(a, host(again.forward(&p, &device)));
            // A fresh network differs.
            let fresh = arch.init(&device, 5);
            assert_ne!(a, host(fresh.forward(&p, &device)));
            // Wrong shape is refused.
            let wrong = match &arch {
                ArchConfig::PointNet(c) => ArchConfig::PointNet(c.scaled(2.0)),
                ArchConfig::PointNet2(c) => ArchConfig::PointNet2(c.scaled(2.0)),
            };
            assert!(
                Net::from_safetensors(&wrong, valid.to_safetensors().unwrap(), &device).is_err()
            );
        }
    }
}
